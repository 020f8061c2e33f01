//! The proposed strategy in both planning modes reproduces, to 1e-9, the settled costs the
//! first version of the project computed on the bench's 1200 s synthetic route (true PLF 0.92,
//! predicted 0.98) — before the planning pipeline and the trip loop were written once for
//! the cloud, the bus and the simulator. A change of behaviour shows here first.

use ems_sim::{run_strategy, PlannerConfig, PlanningMode, Scenario, SimConfig, Strategy};
use hess_model::{BusModel, DriveCycle, SyntheticCycleParams};

fn settled(mode: PlanningMode) -> f64 {
    let cycle = DriveCycle::synthetic(&SyntheticCycleParams {
        duration_s: 1200.0,
        ..Default::default()
    })
    .unwrap();
    let cfg = SimConfig {
        planner: PlannerConfig {
            mode,
            ..PlannerConfig::default()
        },
        ..SimConfig::default()
    };
    let scenario = Scenario::new(cycle, 0.92, 0.98);
    run_strategy(Strategy::Proposed, &BusModel::default(), &scenario, &cfg)
        .unwrap()
        .trip
        .settled_usd
}

fn assert_pinned(got: f64, pinned: f64) {
    assert!(
        (got - pinned).abs() <= 1e-9 * pinned.abs(),
        "settled {got:.15} USD, pinned {pinned:.15} USD"
    );
}

#[test]
fn receding_planning_reproduces_the_pinned_cost() {
    assert_pinned(settled(PlanningMode::Receding), 3.488438503224673);
}

#[test]
fn shared_table_planning_reproduces_the_pinned_cost() {
    assert_pinned(settled(PlanningMode::Shared), 3.488424882662855);
}
