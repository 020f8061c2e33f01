//! `ems-lab`: the research command-line tool. Each subcommand reproduces one
//! part of the paper's experiments from embedded synthetic defaults, or from
//! real data given by path.

mod predictors;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "ems-lab", version, about = "Cloud-planned EMS for hybrid city buses: research tool")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Evaluate the four passenger-load-factor predictors (Table 5, Fig. 19-21).
    Predictors(predictors::PredictorsArgs),
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Predictors(args) => predictors::run(args),
    };
    if let Err(err) = result {
        eprintln!("error: {err:#}");
        std::process::exit(1);
    }
}
