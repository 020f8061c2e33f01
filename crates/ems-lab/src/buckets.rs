//! `ems-lab buckets`: how much a trip loses when the cloud answers it from the table of a
//! neighbouring condition — the measurement the shared table cache's bucket widths are
//! chosen from.
//!
//! The cloud shares one full-trip value table among the buses whose condition (PLF, battery
//! SOH, battery SOC) falls in the same bucket, solved at the bucket's centre; a bus is then
//! planned on a table up to half a bucket away from its own condition. For each dimension
//! this runs the proposed strategy (shared mode, prediction exact) on tables solved at the
//! trip's own condition and at offsets from it, and reports the settled cost lost. The
//! fourth dimension of the key, the charge-sustaining target (the SOC_sc a trip started
//! with), is measured the same way. A bucket
//! of width `w` costs at most the loss at `w/2`, so the widest width whose half-offset loses
//! no more than the tolerance is the one to configure.

use std::path::PathBuf;

use anyhow::{Context, Result};
use ems_plan::TableBuckets;
use ems_sim::{
    run_proposed_on_table, PlannerConfig, PlanningMode, Scenario, SimConfig, TableCondition,
};
use hess_model::{BusModel, DriveCycle, SyntheticCycleParams};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde::Serialize;

/// Options of `ems-lab buckets`.
#[derive(clap::Args)]
pub struct BucketsArgs {
    /// Drive cycle CSV (`time_s,speed_mps[,grade_rad]`); default: the synthetic city-bus route.
    #[arg(long)]
    cycle: Option<PathBuf>,
    /// Largest acceptable loss of a trip's settled cost, percent.
    #[arg(long, default_value_t = 0.05, value_parser = tolerance)]
    tolerance_pct: f64,
    /// Print one JSON object on stdout instead of tables.
    #[arg(long)]
    json: bool,
}

fn tolerance(s: &str) -> std::result::Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("`{s}` is not a number"))?;
    if v.is_finite() && v > 0.0 && v <= 100.0 {
        Ok(v)
    } else {
        Err(format!("{v} must be a percentage in (0, 100]"))
    }
}

/// One dimension of the table-cache key.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
enum Dimension {
    Plf,
    Soh,
    SocBat,
    /// The charge-sustaining target: the SOC_sc the trip started with.
    SocScTarget,
}

impl Dimension {
    const ALL: [Dimension; 4] = [
        Dimension::Plf,
        Dimension::Soh,
        Dimension::SocBat,
        Dimension::SocScTarget,
    ];

    fn name(self) -> &'static str {
        match self {
            Dimension::Plf => "plf",
            Dimension::Soh => "soh",
            Dimension::SocBat => "soc_bat",
            Dimension::SocScTarget => "soc_sc_target",
        }
    }

    /// Conditions the loss is measured around (the others at the default trip's).
    fn bases(self) -> &'static [f64] {
        match self {
            Dimension::Plf => &[0.2, 0.5, 0.9],
            Dimension::Soh => &[1.0, 0.98, 0.95, 0.9, 0.7, 0.4],
            Dimension::SocBat => &[0.3, 0.6, 0.85],
            Dimension::SocScTarget => &[0.65, 0.8, 0.9],
        }
    }

    /// Offsets of the table's condition from the trip's (half a bucket of twice the width).
    fn offsets(self) -> &'static [f64] {
        match self {
            Dimension::Plf => &[0.005, 0.01, 0.02, 0.05, 0.1],
            Dimension::Soh => &[0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.2],
            Dimension::SocBat => &[0.0125, 0.025, 0.05, 0.1, 0.2],
            Dimension::SocScTarget => &[0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.2],
        }
    }

    /// The range a condition of this dimension stays in.
    fn range(self) -> (f64, f64) {
        match self {
            Dimension::Plf | Dimension::Soh => (0.0, 1.0),
            Dimension::SocBat => (0.1, 0.9),
            Dimension::SocScTarget => (0.5, 0.99),
        }
    }

    /// The trip of base value `x` and the exact table condition of that trip.
    fn trip(self, cycle: &DriveCycle, x: f64) -> Scenario {
        let mut s = Scenario::new(cycle.clone(), 0.5, 0.5);
        match self {
            Dimension::Plf => {
                s.true_plf = x;
                s.predicted_plf = x;
            }
            Dimension::Soh => s.soh = x,
            Dimension::SocBat => s.start.soc_bat = x,
            Dimension::SocScTarget => s.start.soc_sc = x,
        }
        s
    }

    fn shifted(self, c: TableCondition, by: f64) -> Option<TableCondition> {
        let (lo, hi) = self.range();
        let mut c = c;
        let v = match self {
            Dimension::Plf => &mut c.plf,
            Dimension::Soh => &mut c.soh,
            Dimension::SocBat => &mut c.soc_bat,
            Dimension::SocScTarget => &mut c.soc_sc_target,
        };
        *v += by;
        (lo..=hi).contains(v).then_some(c)
    }
}

/// The loss at one offset, over every base and both signs.
#[derive(Debug, Clone, Serialize)]
struct OffsetLoss {
    offset: f64,
    /// Largest loss of settled cost, percent (negative: the neighbour's table did better).
    max_loss_pct: f64,
    /// Mean loss, percent.
    mean_loss_pct: f64,
    /// Largest loss around each base, percent (`None` where no shifted table is in range).
    max_loss_pct_by_base: Vec<Option<f64>>,
    runs: usize,
}

#[derive(Debug, Clone, Serialize)]
struct DimensionReport {
    dimension: Dimension,
    bases: Vec<f64>,
    /// Settled cost of each base trip on its own table, USD.
    base_cost_usd: Vec<f64>,
    losses: Vec<OffsetLoss>,
    /// The widest bucket (twice the largest offset) whose loss stays within the tolerance;
    /// `None` if even the smallest offset loses more.
    recommended_width: Option<f64>,
}

/// One trip planned on its bucket's table under the default widths.
#[derive(Debug, Clone, Serialize)]
struct DefaultProbe {
    dimension: Dimension,
    /// The trip's value of the dimension.
    value: f64,
    /// The value the bucket's table was solved for.
    centre: f64,
    /// Settled cost lost against the trip's own table, percent.
    loss_pct: f64,
}

#[derive(Debug, Clone, Serialize)]
struct Report {
    cycle: String,
    steps: usize,
    tolerance_pct: f64,
    dimensions: Vec<DimensionReport>,
    /// The default widths (`ems_plan::TableBuckets::default()`) checked on trips off the
    /// bucket centres: every dimension bucketed at once, as the cloud does.
    default_buckets: TableBuckets,
    default_probes: Vec<DefaultProbe>,
    default_max_loss_pct: f64,
}

impl Dimension {
    /// Trips off the default buckets' centres (new batteries among them).
    fn probes(self) -> &'static [f64] {
        match self {
            Dimension::Plf => &[0.05, 0.15, 0.35, 0.55, 0.75, 0.95],
            Dimension::Soh => &[1.0, 0.9995, 0.995, 0.98, 0.93, 0.85, 0.7, 0.5],
            Dimension::SocBat => &[0.25, 0.5, 0.7, 0.9],
            Dimension::SocScTarget => &[0.555, 0.574, 0.585, 0.62, 0.77, 0.87, 0.93],
        }
    }

    fn value(self, c: &TableCondition) -> f64 {
        match self {
            Dimension::Plf => c.plf,
            Dimension::Soh => c.soh,
            Dimension::SocBat => c.soc_bat,
            Dimension::SocScTarget => c.soc_sc_target,
        }
    }
}

pub fn run(args: BucketsArgs) -> Result<()> {
    let cycle = match &args.cycle {
        Some(p) => DriveCycle::load_csv(p).with_context(|| format!("--cycle {}", p.display()))?,
        None => DriveCycle::synthetic(&SyntheticCycleParams::default())?,
    };
    let model = BusModel::default();
    let cfg = SimConfig {
        planner: PlannerConfig {
            mode: PlanningMode::Shared,
            ..PlannerConfig::default()
        },
        ..SimConfig::default()
    };
    // Every (dimension, base, signed offset) run, 0 offset first for each base.
    let mut jobs = Vec::new();
    for d in Dimension::ALL {
        for (b, &x) in d.bases().iter().enumerate() {
            jobs.push((d, b, x, 0.0));
            for &o in d.offsets() {
                jobs.push((d, b, x, o));
                jobs.push((d, b, x, -o));
            }
        }
    }
    let bar = if args.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(jobs.len() as u64)
    };
    if let Ok(style) =
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} trips")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    let costs: Vec<Option<f64>> = jobs
        .par_iter()
        .map(|&(d, _, x, o)| {
            let trip = d.trip(&cycle, x);
            let own = trip.condition(trip.predicted_plf);
            let out = match d.shifted(own, o) {
                Some(table) => run_proposed_on_table(&model, &trip, &cfg, table)
                    .map(|r| Some(r.trip.settled_usd)),
                None => Ok(None),
            };
            bar.inc(1);
            out
        })
        .collect::<Result<_, _>>()?;
    bar.finish_and_clear();

    let mut dimensions = Vec::new();
    for d in Dimension::ALL {
        let bases = d.bases().to_vec();
        let base_cost = |b: usize| {
            jobs.iter()
                .zip(&costs)
                .find(|((jd, jb, _, o), _)| *jd == d && *jb == b && *o == 0.0)
                .and_then(|(_, c)| *c)
        };
        let base_cost_usd: Vec<f64> = (0..bases.len())
            .map(|b| base_cost(b).context("a base trip did not run"))
            .collect::<Result<_>>()?;
        let mut losses = Vec::new();
        for &o in d.offsets() {
            let by_base: Vec<(usize, f64)> = jobs
                .iter()
                .zip(&costs)
                .filter(|((jd, _, _, jo), _)| *jd == d && jo.abs() == o)
                .filter_map(|((_, b, _, _), c)| {
                    c.map(|c| (*b, (c - base_cost_usd[*b]) / base_cost_usd[*b] * 100.0))
                })
                .collect();
            let pct: Vec<f64> = by_base.iter().map(|&(_, p)| p).collect();
            let max_loss_pct_by_base = (0..bases.len())
                .map(|b| {
                    by_base
                        .iter()
                        .filter(|&&(bb, _)| bb == b)
                        .map(|&(_, p)| p)
                        .reduce(f64::max)
                })
                .collect();
            losses.push(OffsetLoss {
                offset: o,
                max_loss_pct: pct.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                mean_loss_pct: pct.iter().sum::<f64>() / pct.len().max(1) as f64,
                max_loss_pct_by_base,
                runs: pct.len(),
            });
        }
        let recommended_width = losses
            .iter()
            .take_while(|l| l.max_loss_pct <= args.tolerance_pct)
            .last()
            .map(|l| 2.0 * l.offset);
        dimensions.push(DimensionReport {
            dimension: d,
            bases,
            base_cost_usd,
            losses,
            recommended_width,
        });
    }
    // The defaults, on trips between centres.
    let buckets = TableBuckets::default();
    let target_range = (
        cfg.planner.dp.grid.soc_sc_min,
        cfg.planner.dp.grid.soc_sc_max,
    );
    let probe_jobs: Vec<(Dimension, f64)> = Dimension::ALL
        .iter()
        .flat_map(|&d| d.probes().iter().map(move |&x| (d, x)))
        .collect();
    let default_probes: Vec<DefaultProbe> = probe_jobs
        .par_iter()
        .map(|&(d, x)| {
            let trip = d.trip(&cycle, x);
            let own = trip.condition(trip.predicted_plf);
            let (_, centre) = buckets.bucket(own, target_range);
            let cost =
                |c| run_proposed_on_table(&model, &trip, &cfg, c).map(|r| r.trip.settled_usd);
            let (own_usd, centre_usd) = (cost(own)?, cost(centre)?);
            Ok(DefaultProbe {
                dimension: d,
                value: x,
                centre: d.value(&centre),
                loss_pct: (centre_usd - own_usd) / own_usd * 100.0,
            })
        })
        .collect::<Result<_, ems_sim::SimError>>()?;
    let default_max_loss_pct = default_probes
        .iter()
        .map(|p| p.loss_pct)
        .fold(f64::NEG_INFINITY, f64::max);
    let report = Report {
        cycle: cycle.name().to_owned(),
        steps: cycle.steps(),
        tolerance_pct: args.tolerance_pct,
        dimensions,
        default_buckets: buckets,
        default_probes,
        default_max_loss_pct,
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    println!(
        "Cost a trip loses on a neighbouring condition's table ({}, {} steps; proposed strategy, shared tables, exact prediction)",
        report.cycle, report.steps
    );
    for d in &report.dimensions {
        println!(
            "\n{} (around {:?}; own-table settled cost {:?} USD)",
            d.dimension.name(),
            d.bases,
            d.base_cost_usd
                .iter()
                .map(|c| (c * 1e4).round() / 1e4)
                .collect::<Vec<_>>()
        );
        println!(
            "{:>8} {:>14} {:>14} {:>5}  max loss % around each base",
            "offset", "max loss %", "mean loss %", "runs"
        );
        for l in &d.losses {
            let by_base: Vec<String> = l
                .max_loss_pct_by_base
                .iter()
                .map(|p| p.map_or_else(|| "-".to_owned(), |p| format!("{p:.5}")))
                .collect();
            println!(
                "{:>8} {:>14.5} {:>14.5} {:>5}  {}",
                l.offset,
                l.max_loss_pct,
                l.mean_loss_pct,
                l.runs,
                by_base.join(" / ")
            );
        }
        match d.recommended_width {
            Some(w) => println!(
                "widest bucket within {} %: {w} (the trip is at most {} from the centre)",
                report.tolerance_pct,
                w / 2.0
            ),
            None => println!(
                "even the smallest offset loses more than {} %",
                report.tolerance_pct
            ),
        }
    }
    let b = &report.default_buckets;
    println!(
        "\nDefault buckets (PLF {}, SOH {} in ln(1 - SOH), battery SOC {}, target {} ({} below {})), trips off the centres:",
        b.plf, b.soh_wear_ln, b.soc_bat, b.soc_sc_target, ems_plan::FINE_TARGET_BUCKET, b.soc_sc_target_fine_below
    );
    println!(
        "{:>14} {:>8} {:>10} {:>10}",
        "dimension", "trip", "centre", "loss %"
    );
    for p in &report.default_probes {
        println!(
            "{:>14} {:>8} {:>10.5} {:>10.5}",
            p.dimension.name(),
            p.value,
            p.centre,
            p.loss_pct
        );
    }
    println!(
        "largest loss {:.5} % ({} the {} % tolerance)",
        report.default_max_loss_pct,
        if report.default_max_loss_pct <= report.tolerance_pct {
            "within"
        } else {
            "OVER"
        },
        report.tolerance_pct
    );
    Ok(())
}
