//! Every kernel gives the exhaustive value table bit for bit: the certified
//! window's convexity certificate never drops a better control, on synthetic
//! routes, on adversarial profiles, and (with `EMS_DATA_DIR`) on every real
//! drive cycle, at three loads and on both grids.

use std::sync::Arc;

use ems_dp::{
    solve_with, DpConfig, DpError, DpGrid, DpProblem, DpSetup, Kernel, Parallelism, SolveOptions,
    ValueTable,
};
use hess_model::{BusModel, DriveCycle, SyntheticCycleParams};

const PLFS: [f64; 3] = [0.0, 0.5, 1.0];

fn grids() -> [DpConfig; 2] {
    [
        DpConfig::default(),
        DpConfig {
            grid: DpGrid {
                soc_sc_points: 201,
                ..DpGrid::default()
            },
            ..Default::default()
        },
    ]
}

fn problem<'a>(model: &'a BusModel, demand: &'a [f64]) -> DpProblem<'a> {
    DpProblem {
        model,
        p_demand_w: demand,
        soc_bat: 0.6,
        q_loss: 2e-5,
        soc_sc_target: 0.8,
    }
}

fn opts(kernel: Kernel) -> SolveOptions {
    SolveOptions {
        kernel,
        ..Default::default()
    }
}

/// Index and the two values of the first cell where the tables differ in any bit.
fn first_difference(a: &ValueTable, b: &ValueTable) -> Option<(usize, usize, f64, f64)> {
    (0..=a.steps()).find_map(|k| {
        let (ra, rb) = (a.values_row(k).unwrap(), b.values_row(k).unwrap());
        ra.iter()
            .zip(rb)
            .position(|(x, y)| x.to_bits() != y.to_bits())
            .map(|i| (k, i, ra[i], rb[i]))
    })
}

/// Solves with every kernel this CPU runs and checks each table against the
/// exhaustive one. Returns the certified kernels' share of sides scanned in full.
fn assert_kernels_agree(model: &BusModel, demand: &[f64], cfg: &DpConfig, case: &str) -> Vec<f64> {
    let p = problem(model, demand);
    let reference = solve_with(&p, cfg, &opts(Kernel::Exhaustive)).unwrap();
    assert_eq!(
        reference.stats().sides,
        0,
        "{case}: exhaustive has no window"
    );
    let mut shares = Vec::new();
    for kernel in Kernel::available().into_iter().skip(1) {
        let t = solve_with(&p, cfg, &opts(kernel)).unwrap();
        if let Some((k, i, a, b)) = first_difference(&reference, &t) {
            panic!(
                "{case}, {} states: {} differs from exhaustive at step {k}, state {i}: {b:e} vs {a:e}",
                cfg.grid.soc_sc_points,
                kernel.name()
            );
        }
        // The stored policy too: every kernel picks the same first optimal control.
        for k in 0..reference.steps() {
            let (ra, rb) = (reference.policy_row(k).unwrap(), t.policy_row(k).unwrap());
            if let Some(i) = ra.iter().zip(rb).position(|(x, y)| x != y) {
                panic!(
                    "{case}: {} stores control {} at step {k}, state {i}; exhaustive {}",
                    kernel.name(),
                    rb[i],
                    ra[i]
                );
            }
        }
        let s = t.stats();
        assert_eq!(s.kernel, kernel);
        assert_eq!(s.states, reference.stats().states, "{case}");
        assert!(s.sides_scanned <= s.sides && s.evaluations <= reference.stats().evaluations);
        shares.push(s.full_scan_share());
    }
    shares
}

fn synthetic(seed: u64, duration_s: f64) -> DriveCycle {
    DriveCycle::synthetic(&SyntheticCycleParams {
        seed,
        duration_s,
        ..Default::default()
    })
    .unwrap()
}

#[test]
fn certified_tables_are_bit_identical_on_synthetic_routes() {
    let model = BusModel::default();
    // A few hundred steps: every kernel path (windows, walks, both sides,
    // full scans) is exercised many thousand times; full length adds nothing.
    for seed in [1, 7, 2014, 31_337] {
        let cycle = synthetic(seed, 300.0);
        for plf in PLFS {
            let demand = model.vehicle.demand_profile_w(&cycle, plf);
            for cfg in grids() {
                assert_kernels_agree(&model, &demand, &cfg, &format!("seed {seed}, PLF {plf}"));
            }
        }
    }
}

/// Speed profiles that stress the certificate: no motion, constant motion,
/// speed jumps (accelerations no pack can serve: infeasible states), and an
/// acceleration that flips sign every second.
fn adversarial_cycles() -> Vec<DriveCycle> {
    let n = 240;
    let speeds: [(&str, Vec<f64>); 4] = [
        ("zero", vec![0.0; n]),
        ("constant", vec![11.0; n]),
        (
            "spikes",
            (0..n)
                .map(|k| if k % 37 == 20 { 16.0 } else { 2.0 })
                .collect(),
        ),
        (
            "alternating",
            (0..n).map(|k| if k % 2 == 0 { 5.0 } else { 9.0 }).collect(),
        ),
    ];
    speeds
        .into_iter()
        .map(|(name, v)| DriveCycle::from_speeds(name, v).unwrap())
        .collect()
}

#[test]
fn certified_tables_are_bit_identical_on_adversarial_profiles() {
    let model = BusModel::default();
    for cycle in adversarial_cycles() {
        for plf in PLFS {
            let demand = model.vehicle.demand_profile_w(&cycle, plf);
            for cfg in grids() {
                assert_kernels_agree(
                    &model,
                    &demand,
                    &cfg,
                    &format!("{}, PLF {plf}", cycle.name()),
                );
            }
        }
    }
    // Demands set directly: exactly zero, a constant, ±300 kW alternating
    // each step, and ±2 MW spikes on a 40 kW base (beyond both stores).
    let n = 200;
    let demands: [(&str, Vec<f64>); 4] = [
        ("0 W", vec![0.0; n]),
        ("150 kW", vec![150e3; n]),
        (
            "±300 kW",
            (0..n)
                .map(|k| if k % 2 == 0 { 300e3 } else { -300e3 })
                .collect(),
        ),
        (
            "±2 MW spikes",
            (0..n)
                .map(|k| match k % 23 {
                    5 => 2e6,
                    14 => -2e6,
                    _ => 40e3,
                })
                .collect(),
        ),
    ];
    for (name, demand) in demands {
        for cfg in grids() {
            assert_kernels_agree(&model, &demand, &cfg, name);
        }
    }
}

#[test]
fn parallel_states_give_the_serial_table() {
    let model = BusModel::default();
    let demand = model.vehicle.demand_profile_w(&synthetic(5, 200.0), 1.0);
    let p = problem(&model, &demand);
    let cfg = DpConfig::default();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(3)
        .build()
        .unwrap();
    for kernel in Kernel::available() {
        let serial = solve_with(&p, &cfg, &opts(kernel)).unwrap();
        let parallel = pool
            .install(|| {
                solve_with(
                    &p,
                    &cfg,
                    &SolveOptions {
                        kernel,
                        parallelism: Parallelism::States,
                    },
                )
            })
            .unwrap();
        assert_eq!(first_difference(&serial, &parallel), None, "{kernel:?}");
    }
}

#[test]
fn the_certificate_spares_most_of_the_work() {
    let model = BusModel::default();
    let demand = model.vehicle.demand_profile_w(&synthetic(2014, 300.0), 1.0);
    let t = solve_with(
        &problem(&model, &demand),
        &DpConfig::default(),
        &opts(Kernel::Certified),
    )
    .unwrap();
    let s = t.stats();
    // Counted work, not time: the study saw ~1 % of sides scanned and ~6 %
    // of the exhaustive evaluations; the bounds leave room for other routes.
    assert!(s.sides > s.states, "{s:?}");
    assert!(s.full_scan_share() < 0.05, "{s:?}");
    assert!(s.states_scanned * 50 < s.states, "{s:?}");
    assert!(s.battery_rows < demand.len(), "{s:?}");
}

#[test]
fn auto_is_the_best_available_kernel() {
    let best = *Kernel::available().last().unwrap();
    assert_eq!(Kernel::Auto.resolve(), best);
    assert_eq!(Kernel::default(), Kernel::Auto);
    assert_eq!(Kernel::Exhaustive.name(), "exhaustive");
    assert_eq!(Kernel::Certified.name(), "certified");
    assert_eq!(Kernel::CertifiedAvx512.name(), "certified-avx512");
    let model = BusModel::default();
    let demand = [50e3; 10];
    let t = ems_dp::solve(&problem(&model, &demand), &DpConfig::default()).unwrap();
    assert_eq!(t.stats().kernel, best);
    if !Kernel::available().contains(&Kernel::CertifiedAvx512) {
        let e = solve_with(
            &problem(&model, &demand),
            &DpConfig::default(),
            &opts(Kernel::CertifiedAvx512),
        )
        .unwrap_err();
        assert!(
            matches!(
                e,
                DpError::BadConfig {
                    field: "kernel",
                    ..
                }
            ),
            "{e}"
        );
    }
}

#[test]
fn a_setup_is_shared_and_checked() {
    fn send_sync<T: Send + Sync>() {}
    send_sync::<DpSetup>();
    send_sync::<ValueTable>();
    let model = BusModel::default();
    let cfg = DpConfig::default();
    // (That the shared setup is built once is a unit test of the crate: here other
    // tests' grids may push it out of the process's cache at any time.)
    let a = DpSetup::shared(&model, &cfg).unwrap();
    let b = DpSetup::shared(&model.clone(), &cfg).unwrap();
    assert!(b.fits(&model, &cfg));
    let demand = [80e3; 20];
    let t = a
        .solve(&problem(&model, &demand), &cfg, &SolveOptions::default())
        .unwrap();
    assert!(Arc::ptr_eq(t.setup(), &a));
    assert!(a.memory_bytes() > 0 && t.memory_bytes() > 0);
    // Another grid, or another bus, is not this setup's problem.
    let coarse = DpConfig {
        grid: DpGrid {
            soc_sc_points: 101,
            ..DpGrid::default()
        },
        ..Default::default()
    };
    let e = a
        .solve(&problem(&model, &demand), &coarse, &SolveOptions::default())
        .unwrap_err();
    assert!(matches!(e, DpError::BadConfig { .. }), "{e}");
    let mut params = model.params().clone();
    params.cost.w_sc_usd_per_soc *= 2.0;
    let other = BusModel::new(params).unwrap();
    let e = a
        .solve(&problem(&other, &demand), &cfg, &SolveOptions::default())
        .unwrap_err();
    assert!(matches!(e, DpError::BadInput { field: "model", .. }), "{e}");
}

/// Every `*_cycle.csv` in `$EMS_DATA_DIR` × PLF {0, 0.5, 1} × both grids.
/// Run with `EMS_DATA_DIR=/work/shared/data cargo test -p ems-dp --release -- --include-ignored`.
#[test]
#[ignore = "needs EMS_DATA_DIR"]
fn certified_tables_are_bit_identical_on_every_real_cycle() {
    let dir = std::env::var("EMS_DATA_DIR")
        .expect("EMS_DATA_DIR must name the folder of the real drive cycles");
    let mut paths: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{dir}: {e}"))
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.ends_with("_cycle.csv"))
        })
        .collect();
    paths.sort();
    assert!(!paths.is_empty(), "no *_cycle.csv in {dir}");
    let model = BusModel::default();
    for path in &paths {
        let cycle =
            DriveCycle::load_csv(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        for plf in PLFS {
            let demand = model.vehicle.demand_profile_w(&cycle, plf);
            for cfg in grids() {
                let shares = assert_kernels_agree(
                    &model,
                    &demand,
                    &cfg,
                    &format!("{}, PLF {plf}", cycle.name()),
                );
                eprintln!(
                    "{} PLF {plf} {}x{}: identical; sides scanned in full {:?}",
                    cycle.name(),
                    cfg.grid.soc_sc_points,
                    cfg.grid.control_levels,
                    shares
                );
            }
        }
    }
}
