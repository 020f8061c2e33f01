//! The service on its store, against both backends (`sqlite::NAME` on a temporary file,
//! `postgres::NAME` on a fresh database of `EMS_TEST_DATABASE_URL`, ignored without it):
//! restarts keep routes and versions, plans carry the versions they were made on, trip
//! reports are idempotent, the plan log fills, vehicle types change the plan, bounds answer
//! a clear 409.

mod common;

use std::time::Duration;

use common::{plan_request, small_config, wait_until, TestServer};
use ems_cloud::Config;
use ems_store::scratch::ScratchDatabase;
use serde_json::{json, Value};

fn on(db: &ScratchDatabase) -> Config {
    Config {
        database_url: db.url.clone(),
        ..small_config()
    }
}

async fn put_json(srv: &TestServer, path: &str, body: &Value) -> (u16, Value) {
    let r = srv
        .client
        .put(srv.url(path))
        .json(body)
        .send()
        .await
        .unwrap();
    let s = r.status().as_u16();
    (s, r.json().await.unwrap_or(Value::Null))
}

fn speeds(top: f64, n: usize) -> Value {
    let v: Vec<f64> = (0..n)
        .map(|k| {
            top * (std::f64::consts::PI * k as f64 / (n - 1) as f64)
                .sin()
                .abs()
        })
        .collect();
    json!({ "speed_mps": v })
}

fn trip(id: &str, settled: f64) -> Value {
    json!({
        "bus_id": "bus-7", "trip_id": id, "route_id": "synthetic-1",
        "trip_start": "2014-11-03T08:00:00+08:00", "from_s": 0.0, "to_s": 1314.0,
        "cost": {"aging_usd": 1.0, "electric_usd": 0.5, "penalty_usd": 0.0},
        "settled_usd": settled, "fallback_s": 12.0, "rejected_plans": {"stale": 2},
        "plans_installed": 21, "observed_plf": 0.55
    })
}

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

both_backends! {
    a_restarted_service_answers_plans_for_its_stored_routes(db) {
        let srv = TestServer::start(on(&db)).await;
        assert_eq!(put_json(&srv, "/v1/routes/loop-9", &speeds(9.0, 300)).await.0, 200);
        let (s, v) = put_json(&srv, "/v1/routes/loop-9", &speeds(7.0, 300)).await;
        assert_eq!((s, v["version"].as_u64()), (200, Some(2)));
        // The same profile again keeps its version (PUT is idempotent).
        assert_eq!(put_json(&srv, "/v1/routes/loop-9", &speeds(7.0, 300)).await.1["version"], 2);
        srv.stop().await.unwrap();

        let srv = TestServer::start(on(&db)).await;
        let mut req = plan_request("bus-1", 10.0, 0.8);
        req["route_id"] = json!("loop-9");
        // The whole horizon, to see the stored profile's length.
        req["full_horizon"] = json!(true);
        let (status, _, plan) = srv.post("/v1/plan", &req).await;
        assert_eq!(status, 200, "{plan}");
        assert_eq!(plan["route_version"], 2);
        assert_eq!(plan["p_demand_ref_w"].as_array().unwrap().len(), 299 - 10);
        let (_, versions) = srv.get("/v1/routes/loop-9/versions").await;
        let v: Vec<u64> = versions["versions"].as_array().unwrap().iter().map(|v| v["version"].as_u64().unwrap()).collect();
        assert_eq!(v, [1, 2]);
        assert_eq!(versions["versions"][0]["source"], "api");
        // The next upload continues from the stored version.
        assert_eq!(put_json(&srv, "/v1/routes/loop-9", &speeds(8.0, 300)).await.1["version"], 3);
        srv.stop().await.unwrap();
    }

    a_changed_route_file_gets_a_new_version_and_an_unchanged_one_keeps_its_own(db) {
        let dir = tempfile::tempdir().unwrap();
        let write = |top: f64| {
            let mut csv = String::from("time_s,speed_mps\n");
            for k in 0..200 {
                csv.push_str(&format!("{k},{}\n", top * ((k as f64) / 20.0).sin().abs()));
            }
            std::fs::write(dir.path().join("file-route.csv"), csv).unwrap();
        };
        let config = || Config { routes_dir: Some(dir.path().to_path_buf()), ..on(&db) };
        write(6.0);
        let srv = TestServer::start(config()).await;
        assert_eq!(srv.get("/v1/routes/file-route").await.1["summary"]["version"], 1);
        // An admin overwrites it through the API.
        assert_eq!(put_json(&srv, "/v1/routes/file-route", &speeds(3.0, 100)).await.1["version"], 2);
        srv.stop().await.unwrap();
        // Restart with the file unchanged: the file's profile differs from the newest (the
        // upload), so it is stored again as version 3 — never back to 1.
        let srv = TestServer::start(config()).await;
        assert_eq!(srv.get("/v1/routes/file-route").await.1["summary"]["version"], 3);
        srv.stop().await.unwrap();
        // Unchanged again: keeps 3. Changed: 4.
        let srv = TestServer::start(config()).await;
        assert_eq!(srv.get("/v1/routes/file-route").await.1["summary"]["version"], 3);
        srv.stop().await.unwrap();
        write(8.0);
        let srv = TestServer::start(config()).await;
        assert_eq!(srv.get("/v1/routes/file-route").await.1["summary"]["version"], 4);
        // The built-in route keeps version 1 over all these restarts.
        assert_eq!(srv.get("/v1/routes/synthetic-1").await.1["summary"]["version"], 1);
        srv.stop().await.unwrap();
    }

    trip_reports_are_idempotent_per_bus_and_trip(db) {
        let srv = TestServer::start(on(&db)).await;
        let (s, _, v) = srv.post("/v1/trips", &trip("t-1", 3.25)).await;
        assert_eq!((s, v["created"].as_bool()), (201, Some(true)), "{v}");
        let (s, _, v) = srv.post("/v1/trips", &trip("t-1", 3.25)).await;
        assert_eq!((s, v["created"].as_bool()), (200, Some(false)), "{v}");
        let (s, _, v) = srv.post("/v1/trips", &trip("t-1", 9.0)).await;
        assert_eq!((s, v["error"]["code"].as_str()), (409, Some("conflict")), "{v}");
        let mut bad = trip("t-2", 1.0);
        bad["observed_plf"] = json!(1.5);
        let (s, _, v) = srv.post("/v1/trips", &bad).await;
        assert_eq!((s, v["error"]["field"].as_str()), (422, Some("observed_plf")), "{v}");
        srv.stop().await.unwrap();
        let srv = TestServer::start(on(&db)).await;
        let (s, v) = srv.get("/v1/trips?bus_id=bus-7").await;
        assert_eq!(s, 200);
        let trips = v["trips"].as_array().unwrap();
        assert_eq!(trips.len(), 1);
        assert_eq!(trips[0]["report"], trip("t-1", 3.25));
        assert_eq!(srv.get("/v1/trips?limit=0").await.0, 422);
        assert_eq!(srv.get("/v1/trips?since=yesterday").await.0, 422);
        srv.stop().await.unwrap();
    }

    plans_are_logged_with_the_versions_they_were_made_on(db) {
        let srv = TestServer::start(on(&db)).await;
        for bus in ["bus-a", "bus-b", "bus-a"] {
            assert_eq!(srv.post("/v1/plan", &plan_request(bus, 30.0, 0.8)).await.0, 200);
        }
        wait_until("three plans in the log", || srv.state.metrics.plan_log_written.get() >= 3).await;
        let (s, v) = srv.get("/v1/plans?bus_id=bus-a").await;
        assert_eq!(s, 200, "{v}");
        let plans = v["plans"].as_array().unwrap();
        assert_eq!(plans.len(), 2);
        let p = &plans[0];
        assert_eq!((p["route_id"].as_str(), p["route_version"].as_u64()), (Some("synthetic-1"), Some(1)));
        assert_eq!(p["vehicle_type"], "paper-bus");
        assert_eq!(p["soc_sc"], 0.8);
        assert_eq!(p["plf_source"], "predicted");
        assert!(p["latency_ms"].as_f64().unwrap() > 0.0);
        assert!(p["rule"]["slope"].as_f64().is_some(), "{p}");
        srv.stop().await.unwrap();
    }

    a_vehicle_type_is_planned_with_its_own_model(db) {
        let srv = TestServer::start(on(&db)).await;
        let heavy = json!({"vehicle": {"empty_mass_kg": 18000.0}});
        let (s, v) = put_json(&srv, "/v1/vehicle-types/heavy", &heavy).await;
        assert_eq!(s, 200, "{v}");
        assert_eq!(v["summary"]["version"], 1);
        assert_eq!(v["params"]["vehicle"]["empty_mass_kg"], 18000.0);
        let (s, v) = put_json(&srv, "/v1/vehicle-types/broken", &json!({"vehicle": {"empty_mass_kg": -1.0}})).await;
        assert_eq!((s, v["error"]["field"].as_str()), (422, Some("params")), "{v}");
        let light = srv.post("/v1/plan", &plan_request("bus-1", 30.0, 0.8)).await.2;
        let mut req = plan_request("bus-2", 30.0, 0.8);
        req["vehicle_type"] = json!("heavy");
        let (s, _, heavy_plan) = srv.post("/v1/plan", &req).await;
        assert_eq!(s, 200, "{heavy_plan}");
        let demand = |p: &Value| p["p_demand_ref_w"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap().max(0.0)).sum::<f64>();
        assert!(demand(&heavy_plan) > 1.1 * demand(&light), "a heavier bus draws more");
        assert_eq!(srv.state.metrics.dp_solves.get(), 2, "one table per vehicle type");
        req["vehicle_type"] = json!("no-such-type");
        let (s, _, v) = srv.post("/v1/plan", &req).await;
        assert_eq!((s, v["error"]["field"].as_str()), (404, Some("vehicle_type")), "{v}");
        srv.stop().await.unwrap();
        let srv = TestServer::start(on(&db)).await;
        let (_, list) = srv.get("/v1/vehicle-types").await;
        let names: Vec<&str> = list["vehicle_types"].as_array().unwrap().iter().map(|t| t["name"].as_str().unwrap()).collect();
        assert_eq!(names, ["heavy", "paper-bus"]);
        srv.stop().await.unwrap();
    }

    the_route_bounds_answer_409_naming_the_bound(db) {
        let srv = TestServer::start(Config { max_routes: 2, ..on(&db) }).await;
        // synthetic-1 is the first.
        assert_eq!(put_json(&srv, "/v1/routes/second", &speeds(5.0, 50)).await.0, 200);
        let (s, v) = put_json(&srv, "/v1/routes/third", &speeds(5.0, 50)).await;
        assert_eq!((s, v["error"]["code"].as_str()), (409, Some("limit_exceeded")), "{v}");
        assert!(v["error"]["message"].as_str().unwrap().contains("at most 2"), "{v}");
        assert_eq!(srv.get("/v1/routes/third").await.0, 404);
        // Replacing a stored route is fine.
        assert_eq!(put_json(&srv, "/v1/routes/second", &speeds(6.0, 50)).await.0, 200);
        srv.stop().await.unwrap();
    }

    the_model_trained_at_start_is_registered_and_kept_across_restarts(db) {
        let config = || Config { plf_kind: ems_cloud::PlfKind::Average, ..on(&db) };
        let srv = TestServer::start_with(config(), false).await;
        srv.state.train_predictor().await.unwrap();
        let (s, v) = srv.get("/v1/models").await;
        assert_eq!(s, 200, "{v}");
        let m = &v["models"][0];
        assert_eq!((m["version"].as_u64(), m["active"].as_bool(), m["kind"].as_str()), (Some(1), Some(true), Some("average")));
        assert!(m["metrics"]["holdout_rmse_pp"].as_f64().unwrap() > 0.0, "{m}");
        assert_eq!(srv.post("/v1/plan", &plan_request("bus-1", 0.0, 0.8)).await.2["model_version"], 1);
        srv.stop().await.unwrap();
        let srv = TestServer::start_with(config(), false).await;
        srv.state.train_predictor().await.unwrap();
        let (_, v) = srv.get("/v1/models").await;
        assert_eq!(v["models"].as_array().unwrap().len(), 1, "the same model, not a new version");
        let (_, _, plan) = srv.post("/v1/plan", &plan_request("bus-1", 0.0, 0.8)).await;
        assert_eq!(plan["model_version"], 1);
        tokio::time::sleep(Duration::from_millis(1)).await;
        srv.stop().await.unwrap();
    }
}
