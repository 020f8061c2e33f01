//! Quick interleaved timing of the kernels on the bench route (1200 s, PLF 1),
//! one thread: `cargo run --release -p ems-dp --example kernels -- [rounds]`.
//! The full benchmark is `ems-lab bench`.

use std::time::Instant;

use ems_dp::{solve_with, DpConfig, DpGrid, DpProblem, DpSetup, Kernel, SolveOptions};
use hess_model::{BusModel, DriveCycle, SyntheticCycleParams};

/// CPU time of this thread, ms (Linux: /proc/thread-self/schedstat), so that
/// time the machine gave to other processes is not counted (with `CPU_TIME`
/// set; wall time otherwise, as `ems-lab bench`).
fn cpu_ms() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    Some(s.split_whitespace().next()?.parse::<f64>().ok()? / 1e6)
}

fn now_ms(t0: Instant) -> f64 {
    if std::env::var_os("CPU_TIME").is_some() {
        if let Some(ms) = cpu_ms() {
            return ms;
        }
    }
    t0.elapsed().as_secs_f64() * 1e3
}

fn main() {
    let rounds: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(9);
    let model = BusModel::default();
    let cycle = DriveCycle::synthetic(&SyntheticCycleParams {
        duration_s: 1200.0,
        ..Default::default()
    })
    .expect("synthetic cycle");
    let demand = model.vehicle.demand_profile_w(&cycle, 1.0);
    let p = DpProblem {
        model: &model,
        p_demand_w: &demand,
        soc_bat: 0.6,
        q_loss: 2e-5,
        soc_sc_target: 0.8,
    };
    {
        let t = ems_dp::solve(&p, &DpConfig::default()).expect("solve");
        let mut ms: Vec<f64> = (0..35)
            .map(|r| {
                let t0 = Instant::now();
                let x = 0.6 + 0.3 * f64::from(r) / 35.0;
                std::hint::black_box(t.roll_out(0, x, demand.len()).expect("roll-out"));
                t0.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        ms.sort_by(f64::total_cmp);
        println!(
            "roll-out: median {:.2} ms, min {:.2} ms; table {} bytes, setup {} bytes",
            ms[17],
            ms[0],
            t.memory_bytes(),
            t.setup().memory_bytes()
        );
    }
    for ns in [551, 201] {
        let cfg = DpConfig {
            grid: DpGrid {
                soc_sc_points: ns,
                ..DpGrid::default()
            },
            ..Default::default()
        };
        let t0 = Instant::now();
        let setup = DpSetup::new(&model, &cfg).expect("setup");
        let setup_ms = t0.elapsed().as_secs_f64() * 1e3;
        let only = std::env::args().nth(2);
        let kernels: Vec<Kernel> = Kernel::available()
            .into_iter()
            .filter(|k| only.as_deref().is_none_or(|o| o == k.name()))
            .collect();
        let mut ms = vec![Vec::new(); kernels.len()];
        for r in 0..rounds {
            for o in 0..kernels.len() {
                let k = (o + r) % kernels.len();
                let opts = SolveOptions {
                    kernel: kernels[k],
                    ..Default::default()
                };
                let t0 = Instant::now();
                let c0 = now_ms(t0);
                let t = setup.solve(&p, &cfg, &opts).expect("solve");
                ms[k].push(now_ms(t0) - c0);
                std::hint::black_box(t);
            }
        }
        println!("{ns} x 201 x {}: setup {setup_ms:.1} ms", demand.len());
        for (k, v) in kernels.iter().zip(&mut ms) {
            v.sort_by(f64::total_cmp);
            let t = solve_with(
                &p,
                &cfg,
                &SolveOptions {
                    kernel: *k,
                    ..Default::default()
                },
            )
            .expect("solve");
            let s = t.stats();
            println!(
                "  {:<18} median {:7.2} ms  min {:7.2} ms  full-scan share {:.4}  states scanned {:.4}  evals {}  rows {}",
                k.name(),
                v[v.len() / 2],
                v[0],
                s.full_scan_share(),
                s.states_scanned as f64 / s.states as f64,
                s.evaluations,
                s.battery_rows
            );
        }
    }
}
