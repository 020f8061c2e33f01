//! `ems-lab bench`: times the DP backward pass on this machine.

use std::time::Instant;

use anyhow::{Context, Result};
use ems_dp::{
    solve, DpConfig, DpGrid, DpProblem, DpSetup, Kernel, Parallelism, SolveOptions, ValueTable,
};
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

/// One (kernel, grid, threading) case of the backward pass.
#[derive(Serialize)]
struct Case {
    /// `exhaustive`, `certified` or `certified-avx512`.
    kernel: &'static str,
    steps: usize,
    states: usize,
    controls: usize,
    threads: usize,
    /// `serial`: one solve on one thread. `side_by_side`: `threads` serial
    /// solves at once on a pool of `threads` (what the cloud does); the times
    /// are per solve, `solves_per_s` the pool's throughput. `parallel_states`:
    /// one solve whose steps are split over the pool (`Parallelism::States`).
    mode: &'static str,
    median_ms: f64,
    min_ms: f64,
    solves_per_s: f64,
    /// Largest |difference| of the table from the exhaustive one (must be 0).
    max_value_diff: f64,
    /// Share of window sides whose certificate failed (scanned in full).
    full_scan_share: f64,
    /// Share of the exhaustive kernel's cost evaluations this kernel made.
    evaluations_share: f64,
    /// Median over the rounds of (exhaustive round time / this kernel's round
    /// time): the kernels of a round ran back to back, so this ratio is far
    /// less sensitive to other load on the machine than a ratio of medians.
    speedup_vs_exhaustive: f64,
}

/// What a solve builds once per (model, grid, dt) and what one table holds.
#[derive(Serialize)]
struct SetupCase {
    states: usize,
    controls: usize,
    /// Building the `DpSetup` (grids, supercapacitor table, certificate data), ms.
    setup_ms: f64,
    setup_bytes: usize,
    /// `ValueTable::memory_bytes` of the bench route's table.
    table_bytes: usize,
    /// Distinct demands of the route (battery sides computed and stored).
    battery_rows: usize,
    /// Per-solve split of the certified (`Kernel::Auto`) solve, median over
    /// the repeats, ms: terminal row + table allocation, battery sides,
    /// backward recursion.
    terminal_ms: f64,
    battery_ms: f64,
    backward_ms: f64,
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
    setup: Vec<SetupCase>,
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

/// How the solves of one case use the pool.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Mode {
    Serial,
    SideBySide,
    ParallelStates,
}

impl Mode {
    fn name(self) -> &'static str {
        match self {
            Mode::Serial => "serial",
            Mode::SideBySide => "side_by_side",
            Mode::ParallelStates => "parallel_states",
        }
    }
}

fn options(kernel: Kernel) -> SolveOptions {
    SolveOptions {
        kernel,
        parallelism: Parallelism::Serial,
    }
}

/// Runs one round of a case on the current pool: the time of each solve, ms,
/// and the wall time of the round, s.
fn time_solves(
    setup: &std::sync::Arc<DpSetup>,
    problem: &DpProblem<'_>,
    cfg: &DpConfig,
    kernel: Kernel,
    mode: Mode,
) -> Result<(Vec<f64>, f64)> {
    let timed = |opts: SolveOptions| -> Result<f64> {
        let t0 = Instant::now();
        let t = setup.solve(problem, cfg, &opts)?;
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        drop(t);
        Ok(ms)
    };
    let t0 = Instant::now();
    let times = match mode {
        Mode::Serial => vec![timed(options(kernel))?],
        Mode::ParallelStates => vec![timed(SolveOptions {
            kernel,
            parallelism: Parallelism::States,
        })?],
        Mode::SideBySide => {
            // One serial solve per worker, all at once.
            use rayon::prelude::*;
            (0..rayon::current_num_threads())
                .into_par_iter()
                .with_max_len(1)
                .map(|_| timed(options(kernel)))
                .collect::<Result<Vec<_>>>()?
        }
    };
    Ok((times, t0.elapsed().as_secs_f64()))
}

/// Largest |a − b| over both tables (0 where both are ∞).
fn max_value_diff(a: &ValueTable, b: &ValueTable) -> f64 {
    (0..=a.steps())
        .flat_map(|k| {
            let (ra, rb) = (
                a.values_row(k).unwrap_or(&[]),
                b.values_row(k).unwrap_or(&[]),
            );
            ra.iter().zip(rb).map(|(x, y)| {
                if x.to_bits() == y.to_bits() {
                    0.0
                } else {
                    (x - y).abs()
                }
            })
        })
        .fold(0.0, f64::max)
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
    let grids = [
        DpGrid::default(),
        DpGrid {
            soc_sc_points: 201,
            ..DpGrid::default()
        },
    ];
    // The exhaustive reference first: the paired speed-ups divide by it.
    let kernels = Kernel::available();
    debug_assert_eq!(kernels[0], Kernel::Exhaustive);
    let mut cases = Vec::new();
    let mut setups = Vec::new();
    for grid in &grids {
        let cfg = DpConfig {
            grid: grid.clone(),
            ..Default::default()
        };
        let t0 = Instant::now();
        let setup = DpSetup::new(&model, &cfg)?;
        let setup_ms = t0.elapsed().as_secs_f64() * 1e3;
        let reference = setup.solve(&problem, &cfg, &options(Kernel::Exhaustive))?;
        let tables: Vec<ValueTable> = kernels
            .iter()
            .map(|&k| setup.solve(&problem, &cfg, &options(k)))
            .collect::<Result<_, _>>()?;
        let mut split: Vec<ems_dp::SolveTimes> = (0..args.repeats)
            .map(|_| {
                setup
                    .solve(&problem, &cfg, &options(Kernel::Auto))
                    .map(|t| t.stats().times)
            })
            .collect::<Result<_, _>>()?;
        let median = |split: &mut Vec<ems_dp::SolveTimes>, f: fn(&ems_dp::SolveTimes) -> f64| {
            split.sort_by(|a, b| f(a).total_cmp(&f(b)));
            f(&split[split.len() / 2])
        };
        setups.push(SetupCase {
            states: grid.soc_sc_points,
            controls: grid.control_levels,
            setup_ms,
            setup_bytes: setup.memory_bytes(),
            table_bytes: reference.memory_bytes(),
            battery_rows: reference.stats().battery_rows,
            terminal_ms: median(&mut split, |t| t.terminal_ms),
            battery_ms: median(&mut split, |t| t.battery_ms),
            backward_ms: median(&mut split, |t| t.backward_ms),
        });
        let mut modes = vec![(1, Mode::Serial)];
        if all > 1 {
            modes.push((all, Mode::SideBySide));
            modes.push((all, Mode::ParallelStates));
        }
        for (threads, mode) in modes {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .context("building the thread pool")?;
            // Rounds interleave the kernels, rotating their order, so a change
            // of machine load hits them alike.
            let mut ms = vec![Vec::new(); kernels.len()];
            let mut wall = vec![Vec::new(); kernels.len()];
            for round in 0..=args.repeats as usize {
                for o in 0..kernels.len() {
                    let k = (o + round) % kernels.len();
                    let (times, pair_s) =
                        pool.install(|| time_solves(&setup, &problem, &cfg, kernels[k], mode))?;
                    // Round 0 warms caches and the pool: untimed.
                    if round > 0 {
                        ms[k].extend(times);
                        wall[k].push(pair_s);
                    }
                }
            }
            for (k, &kernel) in kernels.iter().enumerate() {
                let v = &mut ms[k];
                v.sort_by(f64::total_cmp);
                let solves = if mode == Mode::SideBySide { threads } else { 1 };
                let s = tables[k].stats();
                let mut paired: Vec<f64> =
                    wall[0].iter().zip(&wall[k]).map(|(e, t)| e / t).collect();
                paired.sort_by(f64::total_cmp);
                let wall_s: f64 = wall[k].iter().sum();
                cases.push(Case {
                    kernel: kernel.name(),
                    steps: demand.len(),
                    states: grid.soc_sc_points,
                    controls: grid.control_levels,
                    threads,
                    mode: mode.name(),
                    median_ms: v[v.len() / 2],
                    min_ms: v[0],
                    solves_per_s: f64::from(args.repeats) * solves as f64 / wall_s,
                    max_value_diff: max_value_diff(&reference, &tables[k]),
                    full_scan_share: s.full_scan_share(),
                    evaluations_share: s.evaluations as f64
                        / reference.stats().evaluations.max(1) as f64,
                    speedup_vs_exhaustive: paired[paired.len() / 2],
                });
            }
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
        setup: setups,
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
            "{:>16} {:>6} {:>7} {:>9} {:>8} {:>15} {:>10} {:>8} {:>8} {:>8} {:>9} {:>10}",
            "kernel",
            "steps",
            "states",
            "controls",
            "threads",
            "mode",
            "median_ms",
            "min_ms",
            "solves/s",
            "speedup",
            "max_diff",
            "full_scan"
        );
        for c in &report.dp {
            println!(
                "{:>16} {:>6} {:>7} {:>9} {:>8} {:>15} {:>10.1} {:>8.1} {:>8.1} {:>8.2} {:>9.1e} {:>10.4}",
                c.kernel,
                c.steps,
                c.states,
                c.controls,
                c.threads,
                c.mode,
                c.median_ms,
                c.min_ms,
                c.solves_per_s,
                c.speedup_vs_exhaustive,
                c.max_value_diff,
                c.full_scan_share
            );
        }
        for s in &report.setup {
            println!(
                "setup {} x {}: {:.1} ms, {} bytes shared; one table {} bytes ({} battery rows); \
                 solve split: terminal {:.1} ms, battery {:.1} ms, backward {:.1} ms",
                s.states,
                s.controls,
                s.setup_ms,
                s.setup_bytes,
                s.table_bytes,
                s.battery_rows,
                s.terminal_ms,
                s.battery_ms,
                s.backward_ms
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
