//! The bus's built-in fallback (issue 15): the rule it ships with is still the rule the DP
//! yields at PLF 0.5 on the reference route (the paper's pure rule-based strategy), and a trip
//! that never hears from the cloud — the shared trip loop with no plan at all — holds its
//! SOC_sc and costs no more than that strategy in `ems-lab reproduce`.

use ems_onboard::{ControllerConfig, Rule};
use ems_plant::{Plant, PlantState, TripCost};
use ems_sim::{nominal_rule, run_strategy, Scenario, SimConfig, Strategy};
use ems_trip::{LogicalTime, Recording, Replay, TripProbe, TripSpec};
use hess_model::{BusModel, DriveCycle, SyntheticCycleParams, SETTLEMENT_POWER_W};

/// The reference route: the embedded synthetic route `ems-lab reproduce` runs on by default.
fn reference_route() -> DriveCycle {
    DriveCycle::synthetic(&SyntheticCycleParams::default()).unwrap()
}

#[test]
fn built_in_rule_is_still_the_dp_rule() {
    let model = BusModel::default();
    let cfg = SimConfig::default();
    assert_eq!(cfg.nominal_plf, 0.5);
    let scenario = Scenario::new(reference_route(), 0.5, 0.5);
    let dp = nominal_rule(&model, &scenario, &cfg).unwrap();
    let built_in = Rule::DEFAULT;
    // The constant is the fit rounded to 4 digits of slope and 1 W of intercept; a change of
    // the physics, the cost model or the DP moves the fit by far more.
    assert!(
        (dp.slope - built_in.slope).abs() < 1e-3,
        "the DP's rule at PLF 0.5 is now {dp:?}, the built-in rule {built_in:?}: update \
         Rule::DEFAULT and its provenance"
    );
    assert!(
        (dp.intercept_w - built_in.intercept_w).abs() < 100.0,
        "the DP's rule at PLF 0.5 is now {dp:?}, the built-in rule {built_in:?}: update \
         Rule::DEFAULT and its provenance"
    );
    assert_eq!(ControllerConfig::default().default_rule, built_in);
}

/// The trip loop on the reference route at `plf` with no plan ever arriving, the bus's default
/// controller, settled to the start SOC_sc.
fn no_cloud_trip(plf: f64) -> TripCost {
    let model = BusModel::default();
    let route = reference_route();
    let actual = model.vehicle.demand_profile_w(&route, plf);
    let start = PlantState::TRIP_START;
    let q_loss = model.cost.aging().q_loss_from_soh(1.0);
    let mut plant = Plant::new(model, start, q_loss, route.dt_s());
    let spec = TripSpec {
        bus_id: "no-cloud".into(),
        route_id: route.name().into(),
        trip_start: String::new(),
        soh: 1.0,
        observed_plf: None,
        soc_sc_target: start.soc_sc,
        first_step: 0,
        last_step: actual.len(),
        dt_s: route.dt_s(),
        poll_every_steps: 60,
        controller: ControllerConfig::default(),
        route_version: None,
        route_steps: Some(route.steps()),
    };
    let log = ems_trip::run_ready(ems_trip::drive(
        &spec,
        &actual,
        &mut plant,
        &mut Replay::new(Recording::default()),
        &mut LogicalTime,
        &TripProbe::default(),
    ))
    .unwrap();
    assert_eq!(log.plans_installed, 0);
    assert_eq!(log.fallback_s, actual.len() as f64 * route.dt_s());
    plant.trip_cost(start.soc_sc, SETTLEMENT_POWER_W)
}

#[test]
fn a_bus_without_cloud_holds_its_charge_and_costs_no_more_than_the_pure_rule() {
    let model = BusModel::default();
    let cfg = SimConfig::default();
    // The paper's two scenarios (ems-lab reproduce's defaults), the nominal load and the ends.
    for plf in [0.0, 0.32, 0.5, 0.92, 1.0] {
        let trip = no_cloud_trip(plf);
        let scenario = Scenario::new(reference_route(), plf, plf);
        let rule_based = run_strategy(Strategy::RuleBased, &model, &scenario, &cfg)
            .unwrap()
            .trip;
        eprintln!(
            "PLF {plf:.2}: no cloud SOC_sc {:.3} -> {:.3} (min {:.3}), settled {:.4} USD; \
             pure rule-based {:.4} USD",
            trip.soc_sc_start,
            trip.soc_sc_end,
            trip.soc_sc_min,
            trip.settled_usd,
            rule_based.settled_usd
        );
        assert!(
            (trip.soc_sc_end - trip.soc_sc_start).abs() <= 0.10,
            "PLF {plf}: SOC_sc {} -> {} before settlement",
            trip.soc_sc_start,
            trip.soc_sc_end
        );
        assert!(
            trip.settled_usd <= 1.02 * rule_based.settled_usd,
            "PLF {plf}: no cloud {} USD, pure rule-based {} USD",
            trip.settled_usd,
            rule_based.settled_usd
        );
        // The guard holds: the battery is never saturated on this route.
        assert!(trip.soc_sc_min >= 0.51 - 1e-9, "PLF {plf}: {trip:?}");
        assert!(trip.peak_c_rate <= 3.0 && trip.peak_charge_c_rate <= 1.0);
    }
}
