//! `ems-lab reproduce`: the paper's EMS experiments (Table 4, §4.1, §4.2, §4.5)
//! on one drive cycle, as tables, JSON and SVG figures.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use ems_sim::experiments::{reproduce, ComparisonReport, ReproduceReport};
use ems_sim::SimConfig;
use hess_model::{BusModel, DriveCycle, SyntheticCycleParams};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use serde_json::json;

/// Options of `ems-lab reproduce`. Without options it runs on the embedded
/// synthetic route with the paper's peak (true 0.92, predicted 0.98) and
/// off-peak (true 0.32, predicted 0.24) load factors.
#[derive(clap::Args)]
pub struct ReproduceArgs {
    /// Drive cycle CSV (`time_s,speed_mps[,grade_rad]`); default: the synthetic city-bus route.
    #[arg(long)]
    cycle: Option<PathBuf>,
    /// True PLF of a comparison scenario (fraction 0..1); repeat, paired in order with --predicted-plf.
    #[arg(long = "true-plf")]
    true_plf: Vec<f64>,
    /// Predicted PLF of a comparison scenario (fraction 0..1); repeat, one per --true-plf.
    #[arg(long = "predicted-plf")]
    predicted_plf: Vec<f64>,
    /// Scenario file: one `true_plf,predicted_plf` pair per line (# comments allowed).
    #[arg(long)]
    scenarios: Option<PathBuf>,
    /// Data directory (boardings, weather, calendar): take true PLF from the data and
    /// predicted PLF from a GBDT trained on the days before --date.
    #[arg(long)]
    data_dir: Option<PathBuf>,
    /// Bus line of the boardings file in --data-dir.
    #[arg(long, default_value_t = 11)]
    line: u32,
    /// Date (YYYY-MM-DD) whose hours are compared, with --data-dir.
    #[arg(long)]
    date: Option<String>,
    /// Hours of --date to compare, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "8,12")]
    hours: Vec<u8>,
    /// Print one JSON object on stdout and nothing else there.
    #[arg(long)]
    json: bool,
    /// Write SVG figures into this directory.
    #[arg(long)]
    plot: Option<PathBuf>,
}

fn check_plf(name: &str, v: f64) -> Result<f64> {
    if v.is_finite() && (0.0..=1.0).contains(&v) {
        Ok(v)
    } else {
        bail!("{name} {v}: must be a fraction in [0, 1]")
    }
}

fn read_scenarios(path: &PathBuf) -> Result<Vec<(f64, f64)>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading scenario file {}", path.display()))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || line.starts_with("true_plf") {
            continue;
        }
        let parts: Vec<&str> = line.split(',').map(str::trim).collect();
        let [t, p] = parts[..] else {
            bail!(
                "{} line {}: expected `true_plf,predicted_plf`, got `{line}`",
                path.display(),
                i + 1
            );
        };
        let parse = |s: &str, what: &str| -> Result<f64> {
            let v: f64 = s.parse().map_err(|_| {
                anyhow::anyhow!(
                    "{} line {}: {what} `{s}` is not a number",
                    path.display(),
                    i + 1
                )
            })?;
            check_plf(what, v).with_context(|| format!("{} line {}", path.display(), i + 1))
        };
        out.push((parse(t, "true_plf")?, parse(p, "predicted_plf")?));
    }
    if out.is_empty() {
        bail!("{}: no scenarios", path.display());
    }
    Ok(out)
}

/// Which scenario pairs to compare, and where the PLFs came from.
fn scenario_pairs(args: &ReproduceArgs) -> Result<(Vec<(f64, f64)>, serde_json::Value)> {
    if args.true_plf.len() != args.predicted_plf.len() {
        bail!(
            "--true-plf given {} times but --predicted-plf {} times: give them in pairs",
            args.true_plf.len(),
            args.predicted_plf.len()
        );
    }
    let sources = [
        !args.true_plf.is_empty(),
        args.scenarios.is_some(),
        args.data_dir.is_some(),
    ];
    if sources.iter().filter(|s| **s).count() > 1 {
        bail!("give scenarios one way: --true-plf/--predicted-plf pairs, --scenarios FILE, or --data-dir with --date");
    }
    if let Some(dir) = &args.data_dir {
        let date_s = args
            .date
            .as_deref()
            .context("--data-dir needs --date YYYY-MM-DD (the day whose hours are compared)")?;
        let date = chrono::NaiveDate::parse_from_str(date_s, "%Y-%m-%d")
            .with_context(|| format!("--date `{date_s}`: expected YYYY-MM-DD"))?;
        if args.hours.is_empty() {
            bail!("--hours: give at least one hour");
        }
        let data = plf::Dataset::load_dir(dir, args.line)
            .with_context(|| format!("loading data from {}", dir.display()))?;
        let hours = plf::peak_offpeak(&data, date, &args.hours).context("predicting PLF")?;
        let pairs = hours
            .iter()
            .map(|h| (h.true_plf, h.predicted_plf))
            .collect();
        let src = json!({"data_dir": dir.display().to_string(), "line": args.line, "date": date_s,
            "hours": hours.iter().map(|h| json!({"hour": h.hour, "true_plf": h.true_plf, "predicted_plf": h.predicted_plf})).collect::<Vec<_>>()});
        return Ok((pairs, src));
    }
    if args.date.is_some() {
        bail!("--date needs --data-dir");
    }
    if let Some(path) = &args.scenarios {
        return Ok((
            read_scenarios(path)?,
            json!({"scenario_file": path.display().to_string()}),
        ));
    }
    if !args.true_plf.is_empty() {
        let pairs = args
            .true_plf
            .iter()
            .zip(&args.predicted_plf)
            .map(|(&t, &p)| {
                Ok((
                    check_plf("--true-plf", t)?,
                    check_plf("--predicted-plf", p)?,
                ))
            })
            .collect::<Result<_>>()?;
        return Ok((pairs, json!("command line")));
    }
    // The paper's Table 6: peak (08:00) and off-peak (12:00) on 2014-12-15.
    Ok((
        vec![(0.92, 0.98), (0.32, 0.24)],
        json!("paper Table 6 defaults"),
    ))
}

#[derive(Serialize)]
struct StrategyJson {
    cost_usd: f64,
    raw_cost_usd: f64,
    settlement_usd: f64,
    aging_usd: f64,
    electric_usd: f64,
    penalty_usd: f64,
    end_soc_sc: f64,
    soc_sc_min: f64,
    soc_sc_max: f64,
    peak_c_rate: f64,
    vs_optimal_pct: f64,
    plans: usize,
}

fn strategies_json(c: &ComparisonReport) -> BTreeMap<&'static str, StrategyJson> {
    c.results
        .iter()
        .map(|r| {
            let total = r.trip.cost + r.trip.settlement;
            (
                r.strategy.name(),
                StrategyJson {
                    cost_usd: r.trip.settled_usd,
                    raw_cost_usd: r.trip.cost.total_usd(),
                    settlement_usd: r.trip.settlement.total_usd(),
                    aging_usd: total.aging_usd,
                    electric_usd: total.electric_usd,
                    penalty_usd: total.penalty_usd,
                    end_soc_sc: r.trip.soc_sc_end,
                    soc_sc_min: r.trip.soc_sc_min,
                    soc_sc_max: r.trip.soc_sc_max,
                    peak_c_rate: r.trip.peak_c_rate,
                    vs_optimal_pct: c.vs_optimal_pct(r),
                    plans: r.plans,
                },
            )
        })
        .collect()
}

fn to_json(r: &ReproduceReport, plf_source: serde_json::Value) -> serde_json::Value {
    json!({
        "cycle": {"name": r.cycle.name, "steps": r.cycle.steps, "distance_m": r.cycle.distance_m},
        "rules": r.rules,
        "loading_effect": {
            "cost_planned_at_true_usd": r.loading_effect.cost_planned_right_usd,
            "cost_planned_at_zero_usd": r.loading_effect.cost_planned_wrong_usd,
            "extra_cost_pct": r.loading_effect.extra_cost_pct,
        },
        "aging_effect": {
            "cost_planned_at_true_soh_usd": r.aging_effect.cost_planned_right_usd,
            "cost_planned_at_zero_soh_usd": r.aging_effect.cost_planned_wrong_usd,
            "extra_cost_pct": r.aging_effect.extra_cost_pct,
        },
        "comparison": r.comparison.iter().map(|c| json!({
            "true_plf": c.true_plf, "predicted_plf": c.predicted_plf, "strategies": strategies_json(c),
        })).collect::<Vec<_>>(),
        "plf_source": plf_source,
    })
}

fn print_tables(r: &ReproduceReport) {
    println!(
        "Cycle {}: {} steps, {:.2} km",
        r.cycle.name,
        r.cycle.steps,
        r.cycle.distance_m / 1000.0
    );
    println!("\nTable 4 - rule P_sc = a * P_demand + b fitted to the full-trip DP");
    println!(
        "{:>8} {:>9} {:>12} {:>7}",
        "PLF (%)", "slope a", "b (W)", "R^2"
    );
    for p in &r.rules {
        println!(
            "{:>8.0} {:>9.4} {:>12.0} {:>7.4}",
            p.plf * 100.0,
            p.fit.rule.slope,
            p.fit.rule.intercept_w,
            p.fit.r2
        );
    }
    println!("\nLoading effect (§4.2, run at PLF 100 %): planned at 100 % {:.4} USD, planned at 0 % {:.4} USD, +{:.2} %",
        r.loading_effect.cost_planned_right_usd, r.loading_effect.cost_planned_wrong_usd, r.loading_effect.extra_cost_pct);
    println!("Aging effect (§4.1, run at SOH 100 %): planned at SOH 100 % {:.4} USD, planned at SOH 0 % {:.4} USD, +{:.2} %",
        r.aging_effect.cost_planned_right_usd, r.aging_effect.cost_planned_wrong_usd, r.aging_effect.extra_cost_pct);
    for c in &r.comparison {
        println!("\nComparison (§4.5): true PLF {:.0} %, predicted {:.0} %  (costs settled to SOC_sc 80 %)", c.true_plf * 100.0, c.predicted_plf * 100.0);
        print_comparison(c);
    }
}

/// The §4.5 table of one comparison (settled costs, split, SOC, C-rate, vs optimal).
pub(crate) fn print_comparison(c: &ComparisonReport) {
    println!(
        "{:>13} {:>9} {:>9} {:>9} {:>9} {:>9} {:>10} {:>7} {:>10}",
        "strategy",
        "cost USD",
        "raw USD",
        "aging",
        "electric",
        "penalty",
        "end SOCsc",
        "peak C",
        "vs DP (%)"
    );
    for s in &c.results {
        let t = s.trip.cost + s.trip.settlement;
        println!(
            "{:>13} {:>9.4} {:>9.4} {:>9.4} {:>9.4} {:>9.4} {:>10.4} {:>7.3} {:>+10.3}",
            s.strategy.name(),
            s.trip.settled_usd,
            s.trip.cost.total_usd(),
            t.aging_usd,
            t.electric_usd,
            t.penalty_usd,
            s.trip.soc_sc_end,
            s.trip.peak_c_rate,
            c.vs_optimal_pct(s)
        );
    }
}

pub fn run(args: ReproduceArgs) -> Result<()> {
    let (pairs, plf_source) = scenario_pairs(&args)?;
    let cycle = match &args.cycle {
        Some(p) => DriveCycle::load_csv(p)?,
        None => DriveCycle::synthetic(&SyntheticCycleParams::default())?,
    };
    let model = BusModel::default();
    let cfg = SimConfig::default();
    let total = 3 + 4 * pairs.len() as u64;
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} {msg} [{elapsed}]")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let progress = |msg: &str| {
        bar.set_message(msg.to_string());
        bar.inc(1);
    };
    let report = reproduce(&model, &cycle, &pairs, &cfg, &progress)?;
    bar.finish_and_clear();
    if args.json {
        println!("{}", serde_json::to_string(&to_json(&report, plf_source))?);
    } else {
        print_tables(&report);
    }
    if let Some(dir) = &args.plot {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let mut written = Vec::new();
        for c in &report.comparison {
            let name = format!(
                "comparison_true{:.0}_pred{:.0}.svg",
                c.true_plf * 100.0,
                c.predicted_plf * 100.0
            );
            let path = dir.join(name);
            let runs: Vec<(&str, &ems_sim::StrategyResult)> =
                c.results.iter().map(|r| (r.strategy.name(), r)).collect();
            crate::plots::strategy_figure(
                &path,
                &format!(
                    "{}: true PLF {:.0} %, predicted {:.0} %",
                    report.cycle.name,
                    c.true_plf * 100.0,
                    c.predicted_plf * 100.0
                ),
                &runs,
            )?;
            written.push(path);
        }
        let effects = [
            (
                "loading_effect.svg",
                "Loading effect: DP planned at PLF 100 % vs 0 %, run at 100 %",
                &report.loading_effect,
                ["planned at PLF 100 %", "planned at PLF 0 %"],
            ),
            (
                "aging_effect.svg",
                "Aging effect: DP planned at SOH 100 % vs 0 %, run at 100 %",
                &report.aging_effect,
                ["planned at SOH 100 %", "planned at SOH 0 %"],
            ),
        ];
        for (file, title, e, names) in effects {
            let path = dir.join(file);
            let runs: Vec<(&str, &ems_sim::StrategyResult)> =
                names.iter().copied().zip(e.runs.iter()).collect();
            crate::plots::strategy_figure(&path, title, &runs)?;
            written.push(path);
        }
        for p in written {
            eprintln!("wrote {}", p.display());
        }
    }
    Ok(())
}
