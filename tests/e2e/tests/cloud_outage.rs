//! The cloud stops mid-trip and comes back on the same port: every bus keeps
//! SOC_sc inside [0.50, 1.00], runs the pure rule meanwhile, and receives
//! plans again within one poll period of the restart.

use std::sync::Arc;
use std::time::Duration;

use ems_bus::{run_trip, BusConfig, BusProbe, CloudClient, PlantState, Stats};
use ems_e2e::{short_route, small_config, TestCloud};

const BUSES: usize = 3;
const POLL_S: f64 = 60.0;

async fn wait_until(probe: &BusProbe, t_s: f64) {
    // Bounded: the trip is 600 simulated s at 100x, about 6 s of wall time.
    for _ in 0..2_000 {
        if probe.sim_s() >= t_s || probe.is_done() {
            return;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    panic!("the bus never reached t = {t_s} s");
}

/// Simulated seconds allowed for answers in flight and for sampling the
/// buses' clocks around the stop and the restart.
const MARGIN_S: f64 = 10.0;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn buses_ride_out_a_cloud_restart_on_the_pure_rule() {
    let route = short_route(11, 600.0);
    let mut cloud = TestCloud::start(small_config(), vec![("short-11".into(), route.clone())])
        .await
        .unwrap();
    let client = CloudClient::new(&cloud.url(), Duration::from_secs(2)).unwrap();

    let stats = Arc::new(Stats::new());
    let mut buses = Vec::new();
    for i in 0..BUSES {
        let cfg = BusConfig {
            bus_id: format!("outage-{i}"),
            route_id: "short-11".into(),
            // 50x: 10 simulated seconds are 200 ms of wall time, so the margins
            // below absorb scheduling delays on a loaded CI machine.
            time_scale: 50.0,
            seed: 100 + i as u64,
            actual_plf: 0.3 + 0.2 * i as f64,
            start: PlantState {
                soc_sc: 0.70 + 0.05 * i as f64,
                ..PlantState::TRIP_START
            },
            plan_grace_s: 0.9,
            ..BusConfig::default()
        };
        let probe = Arc::new(BusProbe::default());
        let (route, client, stats, p) =
            (route.clone(), client.clone(), stats.clone(), probe.clone());
        let task = tokio::spawn(async move { run_trip(&cfg, &route, &client, stats, p).await });
        buses.push((probe, task));
    }

    let lead = &buses[0].0;
    wait_until(lead, 130.0).await;
    let stopped_at: Vec<f64> = buses.iter().map(|(p, _)| p.sim_s()).collect();
    cloud.stop().await.unwrap();
    wait_until(lead, 330.0).await;
    cloud.restart().await.unwrap();
    let restarted_at: Vec<f64> = buses.iter().map(|(p, _)| p.sim_s()).collect();

    for (i, (_, task)) in buses.into_iter().enumerate() {
        let r = task.await.unwrap().unwrap();
        let (stop, restart) = (stopped_at[i], restarted_at[i]);
        assert!(
            r.cost.soc_sc_min >= 0.50 - 1e-9 && r.cost.soc_sc_max <= 1.00,
            "bus {i} left the SC window: {r:#?}"
        );
        assert_eq!(r.to_s, route.steps() as f64, "bus {i} finished its trip");
        // No plan while the cloud was away (a few seconds for answers in flight at the stop).
        assert!(
            !r.log
                .plans_installed_at_s
                .iter()
                .any(|&t| t > stop + MARGIN_S && t < restart),
            "bus {i} got a plan from a stopped cloud: stop {stop}, restart {restart}, {:?}",
            r.log.plans_installed_at_s
        );
        // The last plan expired during the outage (it is valid for PLAN_VALID_FOR_S from its
        // poll): the pure rule ran from then until the restart.
        let in_fallback_at_restart = r
            .log
            .fallback_spans_s
            .iter()
            .any(|s| s[0] <= restart && s[1] >= restart);
        assert!(
            in_fallback_at_restart,
            "bus {i} not in fallback at the restart ({restart}): {:?}",
            r.log.fallback_spans_s
        );
        assert!(
            r.log.fallback_s >= restart - stop - ems_api::PLAN_VALID_FOR_S - MARGIN_S,
            "bus {i}: {} s of fallback only",
            r.log.fallback_s
        );
        assert!(
            r.errors.connect + r.errors.timeout > 0 && r.plans_failed > 0,
            "bus {i}: {r:#?}"
        );
        // Back on plans within one poll period of the restart.
        let back = r
            .log
            .plans_installed_at_s
            .iter()
            .copied()
            .find(|&t| t >= restart);
        let back = back
            .unwrap_or_else(|| panic!("bus {i} never got a plan after the restart at {restart}"));
        assert!(
            back <= restart + POLL_S + MARGIN_S,
            "bus {i}: first plan at {back}, restart at {restart}"
        );
        assert!(
            r.log
                .fallback_spans_s
                .iter()
                .any(|s| s[1] <= back + 1.0 && s[1] >= restart),
            "fallback ends with the plan"
        );
    }
    cloud.stop().await.unwrap();
}
