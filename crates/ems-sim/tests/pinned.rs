//! The proposed strategy in both planning modes reproduces the settled costs pinned on the
//! bench's 1200 s synthetic route (true PLF 0.92, predicted 0.98). A change of behaviour
//! shows here first. The costs were first pinned by the project's first version; they moved
//! twice, deliberately: the onboard guard range that keeps SOC_sc at 0.51 (3.488134 →
//! 3.488439 USD receding, 3.488140 → 3.488425 shared), then plans on the wire at whole watts
//! (~1e-8 of the cost, hence the tolerance of 1e-7).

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
        (got - pinned).abs() <= 1e-7 * pinned.abs(),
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
