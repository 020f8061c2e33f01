//! A small fleet against the cloud, authenticated with a fleet token: every request
//! answered, no errors, every trip reported to the cloud and stored once, and the JSON report
//! has the documented shape.

use ems_bus::{run_fleet, FleetConfig, ReportTally, Token};
use ems_e2e::{short_route, small_config, TestCloud};

const FLEET_TOKEN: &str = "small-fleet-token";

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_small_fleet_runs_without_errors() {
    let mut tokens = ems_cloud::Tokens::default();
    tokens.add(ems_cloud::Role::Fleet, FLEET_TOKEN);
    let config = ems_cloud::Config {
        tokens,
        ..small_config()
    };
    let mut cloud = TestCloud::start(config, vec![("short-9".into(), short_route(9, 400.0))])
        .await
        .unwrap();
    let cfg = FleetConfig {
        server: cloud.url(),
        buses: 6,
        routes: vec!["short-9".into()],
        time_scale: 100.0,
        duration_s: 180.0,
        progress: false,
        token: Token::new(FLEET_TOKEN),
        ..FleetConfig::default()
    };
    let report = run_fleet(cfg).await.unwrap();
    let stored = cloud
        .state()
        .unwrap()
        .store
        .trips(&ems_store::RecordQuery {
            bus_id: None,
            since_ms: None,
            limit: 1000,
        })
        .await
        .unwrap();
    cloud.stop().await.unwrap();

    // Every trip's report reached the cloud, once.
    let n = report.trips.len() as u64;
    assert!(n >= 6, "{report}");
    assert_eq!(
        report.trip_reports,
        ReportTally {
            sent: n,
            failed: 0,
            unsent: 0
        }
    );
    assert_eq!(stored.len() as u64, n);
    let mut ids: Vec<_> = stored.iter().map(|t| (&t.bus_id, &t.trip_id)).collect();
    ids.sort();
    ids.dedup();
    assert_eq!(ids.len() as u64, n, "one report per (bus, trip)");

    assert_eq!(report.errors.total(), 0, "{:?}", report.errors);
    // The cloud's plans are valid: the buses' acceptance check refuses none of them.
    assert_eq!(report.rejected_plans.total(), 0, "{report}");
    assert_eq!(report.buses, 6);
    // Three polls per bus in 180 s, one more for each trip that ended and began again.
    assert!(report.plans >= 18, "{report}");
    assert!(report.plans_per_s > 0.0);
    assert!(report.latency_ms.p50 > 0.0 && report.latency_ms.p50 <= report.latency_ms.p99);
    assert!(report.latency_ms.p99 <= report.latency_ms.max);
    assert!(
        report.soc_sc_min >= 0.5 - 1e-9 && report.soc_sc_max <= 1.0,
        "{report}"
    );
    // The onboard guard range holds: no bus reaches the 0.50 floor, whatever its plans asked
    // (the battery, far from its 3 C, never forces the SC past the 0.51 guard).
    assert!(report.soc_sc_min >= 0.51 - 1e-9, "{report}");
    assert!(report.cost_usd_mean > 0.0 && report.cost_usd_mean.is_finite());
    let simulated: f64 = report.trips.iter().map(|t| t.to_s - t.from_s).sum();
    assert_eq!(
        simulated,
        6.0 * 180.0,
        "every bus drives its whole duration"
    );

    let json = serde_json::to_value(&report).unwrap();
    for key in [
        "buses",
        "duration_s",
        "plans",
        "plans_per_s",
        "latency_ms",
        "errors",
        "polls_failed",
        "polls_failed_max_per_bus",
        "buses_with_failed_polls",
        "fallback_s_total",
        "rejected_plans",
        "cost_usd_mean",
        "soc_sc_min",
        "soc_sc_max",
        "trip_reports",
    ] {
        assert!(json.get(key).is_some(), "missing {key}: {json}");
    }
    assert_eq!(json.as_object().unwrap().len(), 15);
    assert_eq!(
        (report.polls_failed, report.buses_with_failed_polls),
        (0, 0),
        "{report}"
    );
}
