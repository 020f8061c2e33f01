//! Criterion bench of the backward pass: the default grid and 201 × 201, on
//! 1200 steps of the synthetic city-bus cycle at PLF 1, every kernel this CPU
//! runs, one solve on one thread; and the certified kernel with its steps
//! split over all cores (`Parallelism::States`). The setup is built once, as
//! a service does, so the times are those of the solve alone.

use criterion::{criterion_group, criterion_main, Criterion};
use ems_dp::{DpConfig, DpGrid, DpProblem, DpSetup, Kernel, Parallelism, SolveOptions};
use hess_model::{BusModel, DriveCycle, SyntheticCycleParams};

fn bench_dp(c: &mut Criterion) {
    let model = BusModel::default();
    let cycle = DriveCycle::synthetic(&SyntheticCycleParams {
        duration_s: 1200.0,
        ..Default::default()
    })
    .expect("default synthetic cycle");
    let demand = model.vehicle.demand_profile_w(&cycle, 1.0);
    let problem = DpProblem {
        model: &model,
        p_demand_w: &demand,
        soc_bat: 0.6,
        q_loss: 2e-5,
        soc_sc_target: 0.8,
    };
    let grids = [
        ("551x201", DpGrid::default()),
        (
            "201x201",
            DpGrid {
                soc_sc_points: 201,
                ..DpGrid::default()
            },
        ),
    ];
    let all = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(all)
        .build()
        .expect("thread pool");
    let mut group = c.benchmark_group("dp_1200_steps");
    group.sample_size(10);
    for (name, grid) in &grids {
        let cfg = DpConfig {
            grid: grid.clone(),
            ..Default::default()
        };
        let setup = DpSetup::new(&model, &cfg).expect("setup");
        for kernel in Kernel::available() {
            let opts = SolveOptions {
                kernel,
                parallelism: Parallelism::Serial,
            };
            group.bench_function(format!("{name}_{}_1t", kernel.name()), |b| {
                b.iter(|| setup.solve(&problem, &cfg, &opts).expect("solve"))
            });
        }
        if all > 1 {
            let opts = SolveOptions {
                kernel: Kernel::Auto,
                parallelism: Parallelism::States,
            };
            group.bench_function(
                format!("{name}_{}_{all}t_states", Kernel::Auto.name()),
                |b| b.iter(|| pool.install(|| setup.solve(&problem, &cfg, &opts).expect("solve"))),
            );
        }
    }
    group.finish();
}

criterion_group!(benches, bench_dp);
criterion_main!(benches);
