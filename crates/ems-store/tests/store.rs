//! The store's contract, run against both backends: every test below exists once as
//! `sqlite::NAME` (a file in a temporary directory) and once as `postgres::NAME` (a fresh
//! database on the server of `EMS_TEST_DATABASE_URL`; ignored without it, and failing, not
//! passing, when run without it: `.ci/run` starts a scratch server and runs them).

use ems_store::scratch::ScratchDatabase;
use ems_store::{
    Limits, NewModel, PlanLogEntry, RecordQuery, RouteProfile, RouteSource, Store, StoreError,
    TripInsert, TripProgressRecord, TripRecord,
};

fn profile(speeds: &[f64]) -> RouteProfile {
    RouteProfile {
        speed_mps: speeds.to_vec(),
        grade_rad: vec![0.0; speeds.len()],
    }
}

async fn open(db: &ScratchDatabase, limits: Limits) -> Store {
    Store::open(&db.url, limits).await.expect("the store opens")
}

/// Generates `sqlite::$name` and `postgres::$name` from one body taking a scratch database.
macro_rules! both_backends {
    ($($name:ident($db:ident) $body:block)*) => {
        mod sqlite {
            use super::*;
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn $name() {
                    let $db = ScratchDatabase::sqlite();
                    $body
                }
            )*
        }
        mod postgres {
            use super::*;
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                #[ignore = "needs EMS_TEST_DATABASE_URL"]
                async fn $name() {
                    let $db = ScratchDatabase::postgres().await;
                    $body
                }
            )*
        }
    };
}

fn plan(i: u32, bus: &str, at_ms: i64) -> PlanLogEntry {
    PlanLogEntry {
        plan_id: format!("{bus}-{i}"),
        bus_id: bus.into(),
        issued_at_ms: at_ms,
        route_id: "r".into(),
        route_version: 2,
        vehicle_type: "paper-bus".into(),
        vehicle_type_version: 1,
        model_version: 3,
        position_s: f64::from(i) * 60.0,
        soc_bat: 0.6,
        soc_sc: 0.8,
        soh: 0.95,
        predicted_plf: 0.42,
        plf_used: 0.42,
        plf_source: "predicted".into(),
        rule_slope: i.is_multiple_of(2).then_some(0.9),
        rule_intercept_w: i.is_multiple_of(2).then_some(-20_000.0),
        rule_source: if i.is_multiple_of(2) {
            "fitted"
        } else {
            "unavailable"
        }
        .into(),
        expected_cost_usd: 1.25,
        latency_ms: 1.5,
        // Entries with and without the trip's progress (an older client sends none).
        trip_start: i
            .is_multiple_of(3)
            .then(|| "2014-11-03T08:00:00+08:00".into()),
        trip_progress: i.is_multiple_of(3).then_some(TripProgressRecord {
            fallback_s: f64::from(i),
            rejected_plans: u64::from(i) + 1,
            plans_installed: 2 * u64::from(i),
            cost_usd: 0.125 * f64::from(i),
        }),
    }
}

fn trip(bus: &str, id: &str, at_ms: i64, settled: f64) -> TripRecord {
    TripRecord {
        bus_id: bus.into(),
        trip_id: id.into(),
        received_at_ms: at_ms,
        route_id: "r".into(),
        trip_start: "2014-11-03T08:00:00+08:00".into(),
        from_s: 0.0,
        to_s: 1314.0,
        aging_usd: 1.0,
        electric_usd: 0.5,
        penalty_usd: 0.0,
        settled_usd: settled,
        fallback_s: 3.0,
        rejected_plans: 1,
        observed_plf: Some(0.6),
        body: format!("{{\"settled_usd\":{settled}}}"),
    }
}

fn model(predictor: &str) -> NewModel {
    NewModel {
        name: format!("model {predictor}"),
        kind: "average".into(),
        line: 11,
        trained_from: "2014-08-01".into(),
        trained_to: "2014-10-31".into(),
        metrics: serde_json::json!({"holdout_rmse_pp": 3.5}),
        predictor: predictor.into(),
    }
}

both_backends! {
    migrations_apply_once_and_reopening_changes_nothing(db) {
        let store = open(&db, Limits::default()).await;
        assert_eq!(store.applied_migrations().await.unwrap(), [1, 2, 3]);
        assert!(store.ping().await);
        store.close().await;
        let again = open(&db, Limits::default()).await;
        assert_eq!(again.applied_migrations().await.unwrap(), [1, 2, 3]);
    }

    route_versions_only_increase_and_an_unchanged_profile_keeps_its_version(db) {
        let store = open(&db, Limits::default()).await;
        let a = profile(&[0.0, 1.0, 2.0]);
        let b = profile(&[0.0, 3.0, 0.0]);
        let v1 = store.put_route("r", &a, RouteSource::File, 10).await.unwrap();
        assert_eq!((v1.version, v1.written), (1, true));
        let same = store.put_route("r", &a, RouteSource::File, 20).await.unwrap();
        assert_eq!((same.version, same.written, same.created_at_ms), (1, false, 10));
        let v2 = store.put_route("r", &b, RouteSource::Api, 30).await.unwrap();
        assert_eq!((v2.version, v2.written), (2, true));
        store.close().await;
        // After a restart the file's profile (now older than the newest) is version 3.
        let store = open(&db, Limits::default()).await;
        let v3 = store.put_route("r", &a, RouteSource::File, 40).await.unwrap();
        assert_eq!((v3.version, v3.written), (3, true));
        let versions: Vec<u64> = store.route_versions("r").await.unwrap().iter().map(|v| v.version).collect();
        assert_eq!(versions, [1, 2, 3]);
        assert_eq!(store.route("r", Some(2)).await.unwrap().unwrap().profile, b);
        let newest = store.route("r", None).await.unwrap().unwrap();
        assert_eq!((newest.version, newest.source, newest.profile), (3, RouteSource::File, a));
        assert!(store.route("nope", None).await.unwrap().is_none());
        let latest = store.latest_routes().await.unwrap();
        assert_eq!(latest.len(), 1);
        assert_eq!(store.latest_route_versions().await.unwrap(), [("r".to_owned(), 3)]);
    }

    route_bounds_refuse_a_new_route_or_a_larger_total_and_name_the_bound(db) {
        let limits = Limits { max_routes: 2, max_route_bytes: 200, ..Limits::default() };
        let store = open(&db, limits).await;
        store.put_route("a", &profile(&[1.0, 2.0]), RouteSource::Api, 1).await.unwrap();
        store.put_route("b", &profile(&[1.0, 2.0]), RouteSource::Api, 1).await.unwrap();
        let e = store.put_route("c", &profile(&[1.0, 2.0]), RouteSource::Api, 1).await.unwrap_err();
        assert!(matches!(e, StoreError::LimitExceeded { what: "routes", used: 2, limit: 2 }), "{e}");
        // Replacing a stored route is not a new one.
        store.put_route("b", &profile(&[1.0, 5.0]), RouteSource::Api, 2).await.unwrap();
        let big = profile(&[12.345_678_9; 20]);
        let e = store.put_route("b", &big, RouteSource::Api, 3).await.unwrap_err();
        assert!(matches!(e, StoreError::LimitExceeded { limit: 200, .. }), "{e}");
        assert_eq!(store.route_versions("b").await.unwrap().len(), 2, "a refused write stores nothing");
    }

    vehicle_types_are_versioned_and_bounded_like_routes(db) {
        let limits = Limits { max_vehicle_types: 1, ..Limits::default() };
        let store = open(&db, limits).await;
        let v1 = store.put_vehicle_type("paper-bus", "{\"a\":1}", 5).await.unwrap();
        assert_eq!((v1.version, v1.written), (1, true));
        assert!(!store.put_vehicle_type("paper-bus", "{\"a\":1}", 6).await.unwrap().written);
        assert_eq!(store.put_vehicle_type("paper-bus", "{\"a\":2}", 7).await.unwrap().version, 2);
        let e = store.put_vehicle_type("other", "{}", 8).await.unwrap_err();
        assert!(matches!(e, StoreError::LimitExceeded { what: "vehicle types", .. }), "{e}");
        let all = store.latest_vehicle_types().await.unwrap();
        assert_eq!((all.len(), all[0].version, all[0].params.as_str()), (1, 2, "{\"a\":2}"));
    }

    models_are_numbered_deduplicated_and_one_is_active(db) {
        let store = open(&db, Limits::default()).await;
        assert!(store.active_model().await.unwrap().is_none());
        let m1 = store.register_model(&model("p1"), true, 1).await.unwrap();
        assert_eq!((m1.version, m1.active, m1.written), (1, true, true));
        let again = store.register_model(&model("p1"), true, 2).await.unwrap();
        assert_eq!((again.version, again.written), (1, false));
        let m2 = store.register_model(&model("p2"), false, 3).await.unwrap();
        assert_eq!((m2.version, m2.active), (2, false));
        assert_eq!(store.active_model().await.unwrap().unwrap().predictor, "p1");
        store.activate_model(2, 4).await.unwrap();
        let active = store.active_model().await.unwrap().unwrap();
        assert_eq!((active.info.version, active.predictor.as_str()), (2, "p2"));
        assert_eq!(active.info.metrics["holdout_rmse_pp"], 3.5);
        let all = store.models().await.unwrap();
        assert_eq!(all.iter().map(|m| (m.version, m.active)).collect::<Vec<_>>(), [(1, false), (2, true)]);
        assert!(matches!(store.activate_model(9, 5).await, Err(StoreError::NotFound(_))));
    }

    the_plan_log_takes_batches_and_answers_newest_first(db) {
        let store = open(&db, Limits::default()).await;
        let batch: Vec<_> = (0..50).map(|i| plan(i, if i < 30 { "bus-a" } else { "bus-b" }, 1_000 + i64::from(i))).collect();
        store.append_plans(&batch).await.unwrap();
        // A batch re-sent after a failed acknowledgement does not double anything.
        store.append_plans(&batch[..10]).await.unwrap();
        let all = store.plans(&RecordQuery { limit: 1000, ..Default::default() }).await.unwrap();
        assert_eq!(all.len(), 50);
        assert_eq!(all[0], batch[49]);
        let a = store.plans(&RecordQuery { bus_id: Some("bus-a".into()), since_ms: Some(1_020), limit: 5 }).await.unwrap();
        assert_eq!(a.iter().map(|p| p.plan_id.as_str()).collect::<Vec<_>>(), ["bus-a-29", "bus-a-28", "bus-a-27", "bus-a-26", "bus-a-25"]);
        assert_eq!(a[1].rule_slope, Some(0.9));
        assert_eq!(a[0].rule_slope, None);
        // The trip's progress comes back as it went in, all four counters or none.
        assert_eq!(a[2].plan_id, "bus-a-27");
        assert_eq!(a[2], batch[27]);
        assert_eq!(a[2].trip_progress.map(|p| p.rejected_plans), Some(28));
        assert_eq!((a[0].trip_start.as_deref(), a[0].trip_progress), (None, None));
    }

    trip_reports_are_stored_once_per_bus_and_trip(db) {
        let store = open(&db, Limits::default()).await;
        assert_eq!(store.put_trip(&trip("bus-a", "t1", 10, 3.5)).await.unwrap(), TripInsert::Created);
        assert_eq!(store.put_trip(&trip("bus-a", "t1", 11, 3.5)).await.unwrap(), TripInsert::Duplicate);
        assert_eq!(store.put_trip(&trip("bus-b", "t1", 12, 3.5)).await.unwrap(), TripInsert::Created);
        let e = store.put_trip(&trip("bus-a", "t1", 13, 9.9)).await.unwrap_err();
        assert!(matches!(e, StoreError::Conflict(_)), "{e}");
        let a = store.trips(&RecordQuery { bus_id: Some("bus-a".into()), limit: 10, ..Default::default() }).await.unwrap();
        assert_eq!(a, [trip("bus-a", "t1", 10, 3.5)]);
        assert_eq!(store.trips(&RecordQuery { limit: 10, ..Default::default() }).await.unwrap().len(), 2);
    }

    the_prune_removes_old_telemetry_and_superseded_versions_only(db) {
        let store = open(&db, Limits::default()).await;
        store.append_plans(&[plan(1, "b", 100), plan(2, "b", 900)]).await.unwrap();
        store.put_trip(&trip("b", "old", 100, 1.0)).await.unwrap();
        store.put_trip(&trip("b", "new", 900, 1.0)).await.unwrap();
        store.put_route("r", &profile(&[1.0, 2.0]), RouteSource::Api, 100).await.unwrap();
        store.put_route("r", &profile(&[1.0, 3.0]), RouteSource::Api, 200).await.unwrap();
        store.put_route("lonely", &profile(&[1.0, 3.0]), RouteSource::Api, 100).await.unwrap();
        let counts = store.prune(500).await.unwrap();
        assert_eq!((counts.plans, counts.trips, counts.old_versions), (1, 1, 1));
        assert_eq!(store.route_versions("r").await.unwrap().iter().map(|v| v.version).collect::<Vec<_>>(), [2]);
        assert_eq!(store.route_versions("lonely").await.unwrap().len(), 1, "the newest version stays however old");
        assert_eq!(store.plans(&RecordQuery { limit: 10, ..Default::default() }).await.unwrap().len(), 1);
    }

    two_writers_on_one_database_never_share_a_version(db) {
        // Two stores on one database stand for two replicas (or two processes).
        let (one, two) = (open(&db, Limits::default()).await, open(&db, Limits::default()).await);
        let mut tasks = tokio::task::JoinSet::new();
        for i in 0..20 {
            let store = if i % 2 == 0 { one.clone() } else { two.clone() };
            tasks.spawn(async move {
                store.put_route("shared", &profile(&[0.0, f64::from(i)]), RouteSource::Api, 1).await.map(|r| r.version)
            });
        }
        let mut versions = Vec::new();
        while let Some(v) = tasks.join_next().await {
            versions.push(v.unwrap().unwrap());
        }
        versions.sort_unstable();
        assert_eq!(versions, (1..=20).collect::<Vec<u64>>());
    }
}
