//! `ems-lab bench`: times the DP backward pass on this machine.

use std::time::Instant;

use anyhow::{Context, Result};
use ems_dp::{solve, DpConfig, DpGrid, DpProblem};
use hess_model::{BusModel, DriveCycle, SyntheticCycleParams};
use serde::Serialize;

/// Options of `ems-lab bench`.
#[derive(clap::Args)]
pub struct BenchArgs {
    /// Print one JSON object on stdout instead of a table.
    #[arg(long)]
    json: bool,
    /// Timed repetitions of each case (the median and minimum are reported).
    #[arg(long, default_value_t = 7, value_parser = clap::value_parser!(u32).range(1..=1000))]
    repeats: u32,
    /// Steps of the demand profile.
    #[arg(long, default_value_t = 1200, value_parser = clap::value_parser!(u64).range(2..=100_000))]
    steps: u64,
}

#[derive(Serialize)]
struct Case {
    steps: usize,
    states: usize,
    controls: usize,
    threads: usize,
    median_ms: f64,
    min_ms: f64,
}

/// A forward roll-out of the default table: what one cached cloud plan costs.
#[derive(Serialize)]
struct RolloutCase {
    steps: usize,
    states: usize,
    controls: usize,
    median_ms: f64,
    min_ms: f64,
}

/// What a bus achieves with each cloud planning mode: the proposed strategy in
/// closed loop (true PLF 0.92, predicted 0.98) on the bench's route.
#[derive(Serialize)]
struct PlanningCase {
    receding_usd: f64,
    shared_table_usd: f64,
    diff_pct: f64,
}

#[derive(Serialize)]
struct Report {
    dp: Vec<Case>,
    rollout: RolloutCase,
    planning: PlanningCase,
    machine: Machine,
}

#[derive(Serialize)]
struct Machine {
    cpus: usize,
    cpu_model: String,
}

fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}

pub fn run(args: BenchArgs) -> Result<()> {
    let model = BusModel::default();
    let cycle = DriveCycle::synthetic(&SyntheticCycleParams {
        duration_s: args.steps as f64,
        ..Default::default()
    })?;
    let demand = model.vehicle.demand_profile_w(&cycle, 1.0);
    let problem = DpProblem::standard(&model, &demand);
    let all = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let mut threads = vec![1];
    if all > 1 {
        threads.push(all);
    }
    let grids = [
        DpGrid::default(),
        DpGrid {
            soc_sc_points: 201,
            ..DpGrid::default()
        },
    ];
    let mut cases = Vec::new();
    for &t in &threads {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build()
            .context("building the thread pool")?;
        for grid in &grids {
            let cfg = DpConfig {
                grid: grid.clone(),
                ..Default::default()
            };
            // One untimed run warms caches and the pool.
            pool.install(|| solve(&problem, &cfg))?;
            let mut ms: Vec<f64> = (0..args.repeats)
                .map(|_| {
                    let t0 = Instant::now();
                    let r = pool.install(|| solve(&problem, &cfg));
                    let dt = t0.elapsed().as_secs_f64() * 1e3;
                    r.map(|_| dt)
                })
                .collect::<Result<_, _>>()?;
            ms.sort_by(f64::total_cmp);
            cases.push(Case {
                steps: demand.len(),
                states: grid.soc_sc_points,
                controls: grid.control_levels,
                threads: t,
                median_ms: ms[ms.len() / 2],
                min_ms: ms[0],
            });
        }
    }
    let cfg = DpConfig::default();
    let table = solve(&problem, &cfg)?;
    let reps = (args.repeats * 5).max(5);
    let mut ms: Vec<f64> = (0..reps)
        .map(|r| {
            let t0 = Instant::now();
            // Vary the start state so no run is a repeat of the previous one.
            let x = 0.6 + 0.3 * f64::from(r) / f64::from(reps);
            let plan = table.roll_out(0, x, demand.len());
            plan.map(|_| t0.elapsed().as_secs_f64() * 1e3)
        })
        .collect::<Result<_, _>>()?;
    ms.sort_by(f64::total_cmp);
    let rollout = RolloutCase {
        steps: demand.len(),
        states: cfg.grid.soc_sc_points,
        controls: cfg.grid.control_levels,
        median_ms: ms[ms.len() / 2],
        min_ms: ms[0],
    };
    let cost = |mode| -> Result<f64> {
        let cfg = ems_sim::SimConfig {
            planner: ems_sim::PlannerConfig {
                mode,
                ..Default::default()
            },
            ..Default::default()
        };
        let scenario = ems_sim::Scenario::new(cycle.clone(), 0.92, 0.98);
        Ok(
            ems_sim::run_strategy(ems_sim::Strategy::Proposed, &model, &scenario, &cfg)?
                .trip
                .settled_usd,
        )
    };
    let receding_usd = cost(ems_sim::PlanningMode::Receding)?;
    let shared_table_usd = cost(ems_sim::PlanningMode::Shared)?;
    let planning = PlanningCase {
        receding_usd,
        shared_table_usd,
        // A route that never moves costs nothing either way.
        diff_pct: if shared_table_usd == receding_usd {
            0.0
        } else {
            (shared_table_usd - receding_usd) / receding_usd * 100.0
        },
    };
    let report = Report {
        dp: cases,
        rollout,
        planning,
        machine: Machine {
            cpus: all,
            cpu_model: cpu_model(),
        },
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "machine: {} ({} CPUs)",
            report.machine.cpu_model, report.machine.cpus
        );
        println!(
            "{:>6} {:>7} {:>9} {:>8} {:>10} {:>8}",
            "steps", "states", "controls", "threads", "median_ms", "min_ms"
        );
        for c in &report.dp {
            println!(
                "{:>6} {:>7} {:>9} {:>8} {:>10.1} {:>8.1}",
                c.steps, c.states, c.controls, c.threads, c.median_ms, c.min_ms
            );
        }
        let r = &report.rollout;
        println!(
            "roll-out of {} steps from a {} x {} table: median {:.2} ms, min {:.2} ms",
            r.steps, r.states, r.controls, r.median_ms, r.min_ms
        );
        let p = &report.planning;
        println!(
            "proposed strategy, settled cost: receding {:.4} USD, shared table {:.4} USD ({:+.3} %)",
            p.receding_usd, p.shared_table_usd, p.diff_pct
        );
    }
    Ok(())
}
