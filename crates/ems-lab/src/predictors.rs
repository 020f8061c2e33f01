//! `ems-lab predictors`: evaluation of the PLF predictors (owned by the plf work).

#[derive(clap::Args)]
pub struct PredictorsArgs {}

pub fn run(_args: PredictorsArgs) -> anyhow::Result<()> {
    anyhow::bail!("predictors: under construction")
}
