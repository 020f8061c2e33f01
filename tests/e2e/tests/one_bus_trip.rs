//! One bus drives a whole (short) trip against the cloud; its cost matches the
//! same trip simulated in-process by `ems-sim`'s proposed strategy.
//!
//! Apples to apples: the same route, the same actual demand (no traffic
//! variation, actual PLF 0.7 against the predicted 0.5), the same start state
//! and battery, the same DP grid, and the shared-table planning mode the cloud
//! uses. What remains different is only what the network adds.

use std::sync::Arc;
use std::time::Duration;

use ems_bus::{run_trip, BusConfig, BusProbe, CloudClient, PlantState, Stats, TrafficParams};
use ems_e2e::{short_route, small_config, TestCloud, PREDICTED_PLF};
use ems_sim::{run_strategy, PlanningMode, Scenario, SimConfig, Strategy};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bus_trip_costs_what_the_in_process_simulation_says() {
    let route = short_route(7, 400.0);
    let config = small_config();
    let mut cloud = TestCloud::start(config.clone(), vec![("short-7".into(), route.clone())])
        .await
        .unwrap();

    let bus = BusConfig {
        bus_id: "e2e-1".into(),
        route_id: "short-7".into(),
        // 25x: a tick is 40 ms of wall time, ample for a cached plan even on a
        // loaded 2-core CI machine.
        time_scale: 25.0,
        actual_plf: 0.7,
        start: PlantState {
            soc_bat: 0.60,
            soc_sc: 0.80,
        },
        soh: 1.0,
        traffic: TrafficParams::none(),
        // Wait up to 36 ms of a tick for each fresh plan.
        plan_grace_s: 0.9,
        ..BusConfig::default()
    };
    let client = CloudClient::new(&cloud.url(), Duration::from_secs(5)).unwrap();
    // Warm the shared value table so the first answer, like every later one,
    // is a roll-out that fits inside a tick.
    let warm = ems_api::PlanRequest {
        bus_id: "warm-up".into(),
        route_id: "short-7".into(),
        trip_start: bus.trip_start.clone(),
        position_s: 0.0,
        soc_bat: 0.6,
        soc_sc: 0.8,
        soh: 1.0,
        observed_plf: None,
        soc_sc_target: Some(0.8),
    };
    client.plan(&warm).await.expect("warm-up plan");

    let report = run_trip(
        &bus,
        &route,
        &client,
        Arc::new(Stats::new()),
        Arc::new(BusProbe::default()),
    )
    .await
    .unwrap();
    cloud.stop().await.unwrap();

    let sim_cfg = SimConfig {
        dp: config.dp_config(),
        planning: PlanningMode::SharedTable,
        ..SimConfig::default()
    };
    let scenario = Scenario::new(route.clone(), 0.7, PREDICTED_PLF);
    let sim = run_strategy(
        Strategy::Proposed,
        &hess_model::BusModel::default(),
        &scenario,
        &sim_cfg,
    )
    .unwrap();

    let steps = route.steps() as f64;
    assert_eq!(
        report.to_s - report.from_s,
        steps,
        "the whole trip is driven"
    );
    let polls = (route.steps() as u64).div_ceil(60);
    assert_eq!(
        report.plans_received, polls,
        "one plan per poll: {report:#?}"
    );
    assert_eq!(report.errors.total(), 0);
    assert!(
        report.fallback_s <= 2.0,
        "plans arrive within their tick: {report:#?}"
    );
    assert_eq!(report.predicted_plf, Some(PREDICTED_PLF));
    let rel = (report.settled_usd - sim.settled_usd).abs() / sim.settled_usd;
    eprintln!(
        "bus settled {:.6} USD, simulated {:.6} USD, fallback {} s",
        report.settled_usd, sim.settled_usd, report.fallback_s
    );
    assert!(
        rel < 0.01,
        "bus settled {:.6} USD vs simulated {:.6} USD ({:.3} %)",
        report.settled_usd,
        sim.settled_usd,
        100.0 * rel
    );
    let rel_raw = (report.cost.total_usd - sim.raw.total_usd()).abs() / sim.raw.total_usd();
    assert!(
        rel_raw < 0.01,
        "raw cost {:.6} vs {:.6}",
        report.cost.total_usd,
        sim.raw.total_usd()
    );
    assert!((report.soc_sc_min - sim.soc_sc_min).abs() < 0.01);
}
