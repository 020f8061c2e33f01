//! One bus drives a whole (short) trip against the cloud over HTTP; the same trip run in
//! process by the simulator's trip loop with the plans the bus received is identical — cost
//! to 1e-9 — because it *is* the same loop (`ems-trip`), and the plans it was given came from
//! the same pipeline (`ems-plan`) the simulator's proposed strategy calls.
//!
//! The bus runs in logical time (`wait_for_plans`): each poll tick waits for its answer, so
//! the trip does not depend on how fast a loaded machine answers.

use std::sync::Arc;
use std::time::Duration;

use ems_bus::{
    run_trip_recording, BusConfig, BusProbe, CloudClient, PlantState, Stats, TrafficParams,
};
use ems_e2e::{short_route, small_config, TestCloud, PREDICTED_PLF};
use ems_plan::{BusState, PlanInput, PlanMeta, Planner, Route, TableCondition, TableSource};
use ems_plant::Plant;
use ems_trip::{LogicalTime, Replay, TripProbe, TripSpec};
use hess_model::BusModel;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bus_trip_over_http_is_the_simulated_trip_given_the_same_plans() {
    let route = short_route(7, 400.0);
    let config = small_config();
    let mut cloud = TestCloud::start(config.clone(), vec![("short-7".into(), route.clone())])
        .await
        .unwrap();

    let bus = BusConfig {
        bus_id: "e2e-1".into(),
        route_id: "short-7".into(),
        time_scale: 50.0,
        wait_for_plans: true,
        actual_plf: 0.7,
        start: PlantState::TRIP_START,
        soh: 1.0,
        traffic: TrafficParams::none(),
        ..BusConfig::default()
    };
    let client = CloudClient::new(&cloud.url(), Duration::from_secs(30)).unwrap();
    let (report, recording) = run_trip_recording(
        &bus,
        &route,
        &client,
        Arc::new(Stats::new()),
        Arc::new(BusProbe::default()),
    )
    .await
    .unwrap();
    cloud.stop().await.unwrap();

    let steps = route.steps();
    assert_eq!(
        report.to_s - report.from_s,
        steps as f64,
        "the whole trip is driven"
    );
    let polls = (steps as u64).div_ceil(60);
    assert_eq!(
        report.plans_received, polls,
        "one plan per poll: {report:#?}"
    );
    assert_eq!(report.log.plans_installed, polls);
    assert_eq!(report.errors.total(), 0);
    assert_eq!(report.log.fallback_s, 0.0, "a plan at every poll tick");
    assert_eq!(report.log.predicted_plf, Some(PREDICTED_PLF));

    // The simulator's loop, given the plans the bus took at the ticks it took them.
    let model = BusModel::default();
    let actual = model.vehicle.demand_profile_w(&route, bus.actual_plf);
    let q_loss = model.cost.aging().q_loss_from_soh(bus.soh);
    let mut plant = Plant::new(model.clone(), bus.start, q_loss, route.dt_s());
    let spec = TripSpec {
        bus_id: "replay".into(),
        route_id: bus.route_id.clone(),
        trip_start: String::new(),
        soh: bus.soh,
        observed_plf: None,
        soc_sc_target: bus.target_soc_sc(),
        first_step: 0,
        last_step: steps,
        dt_s: route.dt_s(),
        poll_every_steps: 60,
        controller: bus.controller.clone(),
        route_version: None,
        route_steps: Some(route.steps()),
    };
    let plans: Vec<_> = recording.plans().cloned().collect();
    let log = ems_trip::run_ready(ems_trip::drive(
        &spec,
        &actual,
        &mut plant,
        &mut Replay::new(recording),
        &mut LogicalTime,
        &TripProbe::default(),
    ))
    .unwrap();
    let sim = plant.trip_cost(bus.target_soc_sc(), bus.settle_power_w);
    eprintln!(
        "bus settled {:.9} USD, replayed {:.9} USD",
        report.cost.settled_usd, sim.settled_usd
    );
    assert!(
        (report.cost.settled_usd - sim.settled_usd).abs() <= 1e-9,
        "bus {} vs replay {}",
        report.cost.settled_usd,
        sim.settled_usd
    );
    assert_eq!(report.cost, sim, "every figure of the trip is the same");
    assert_eq!(report.log.plans_installed_at_s, log.plans_installed_at_s);

    // And those plans are what the pipeline makes in process: the first poll, recomputed by
    // `ems-plan` from the same condition (the cloud's bucket centres), is the plan received.
    let first = &plans[0];
    let s = &first.solver;
    let mut planner_cfg = config.planner_config();
    planner_cfg.mode = s.mode;
    let planner = Planner::new(model, planner_cfg).unwrap();
    let route = Route {
        id: "short-7".into(),
        version: 1,
        cycle: route,
    };
    let table = planner
        .solve_full_trip(
            &route,
            TableCondition {
                plf: s.plf_planned,
                soh: s.soh_planned,
                soc_bat: s.soc_bat_planned,
                soc_sc_target: s.soc_sc_target,
            },
        )
        .unwrap();
    let start = PlantState::TRIP_START;
    let planned = planner
        .plan(
            &PlanInput {
                route: &route,
                start_step: 0,
                state: BusState {
                    soc_bat: start.soc_bat,
                    soc_sc: start.soc_sc,
                    soh: bus.soh,
                },
                soc_sc_target: bus.target_soc_sc(),
                plf: s.plf_planned,
                previous_rule: None,
            },
            TableSource::Table(&table),
        )
        .unwrap();
    // The same plan on the wire: the samples sent, at the wire's resolution.
    let wire = planned.response(
        &planner,
        PlanMeta {
            plan_id: first.plan_id.clone(),
            issued_at: first.issued_at.clone(),
            predicted_plf: first.predicted_plf,
            plf_model: first.plf_model.clone(),
            plf_source: first.plf_source,
            table_reused: first.solver.table_reused,
            model_version: first.model_version,
            full_horizon: false,
        },
    );
    assert_eq!(wire.p_sc_ref_w, first.p_sc_ref_w);
    assert_eq!(wire.p_bat_ref_w, first.p_bat_ref_w);
    assert_eq!(wire.p_demand_ref_w, first.p_demand_ref_w);
    assert_eq!(planned.rule, first.rule);
}
