//! Plans over HTTP: round trip, fleet sharing, modes, saturation, shutdown.

mod common;

use std::sync::Arc;
use std::time::Duration;

use common::{plan_request, small_config, wait_until, SolveGate, TestServer};
use ems_cloud::{Config, PlanningMode};
use serde_json::{json, Value};

fn floats(v: &Value, key: &str) -> Vec<f64> {
    v[key]
        .as_array()
        .unwrap_or_else(|| panic!("{key} missing"))
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// Checks a plan's arrays: `expected_steps` samples, whole watts, the battery's exactly the
/// difference of the other two; `soc_sc_ref` (one more sample) only when `with_soc`.
fn assert_valid_plan(v: &Value, expected_steps: usize, with_soc: bool) {
    let dem = floats(v, "p_demand_ref_w");
    let bat = floats(v, "p_bat_ref_w");
    let sc = floats(v, "p_sc_ref_w");
    assert_eq!(dem.len(), expected_steps);
    assert_eq!((bat.len(), sc.len()), (dem.len(), dem.len()));
    for k in 0..dem.len() {
        assert_eq!(bat[k] + sc[k], dem[k], "step {k}");
        assert_eq!((dem[k].fract(), sc[k].fract()), (0.0, 0.0), "step {k}");
    }
    if !with_soc {
        assert!(v.get("soc_sc_ref").is_none(), "soc_sc_ref sent unasked");
        return;
    }
    let soc = floats(v, "soc_sc_ref");
    assert_eq!(soc.len(), dem.len() + 1);
    for (k, s) in soc.iter().enumerate() {
        assert!(
            (0.50..=1.00).contains(s),
            "soc_sc_ref[{k}] = {s} outside the window"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_plan_round_trip_balances_power_and_keeps_soc_sc_in_the_window() {
    let srv = TestServer::start(small_config()).await;
    let (status, _, v) = srv
        .post("/v1/plan", &plan_request("bus-1", 100.7, 0.8))
        .await;
    assert_eq!(status, 200, "{v}");
    // What the controller reads: the 90 s of the plan's validity.
    assert_valid_plan(&v, 90, false);
    assert_eq!(v["start_position_s"], 100.0);
    assert_eq!(v["valid_for_s"], 90.0);
    assert_eq!(v["dt_s"], 1.0);
    assert_eq!(v["predicted_plf"], 0.5);
    assert_eq!(v["plf_source"], "predicted");
    assert_eq!(v["rule_source"], "fitted");
    assert_eq!(v["rule"]["soc_sc_low"], 0.51);
    assert_eq!(v["rule"]["soc_sc_high"], 0.99);
    assert!(v["rule"]["slope"].as_f64().unwrap().is_finite());
    assert_eq!(v["solver"]["mode"], "shared");
    assert_eq!(v["solver"]["soc_sc_points"], 111);
    assert_eq!(v["solver"]["horizon_steps"], 1314);
    let c = &v["cost"];
    let sum = c["aging_usd"].as_f64().unwrap()
        + c["electric_usd"].as_f64().unwrap()
        + c["penalty_usd"].as_f64().unwrap();
    assert!((sum - c["total_usd"].as_f64().unwrap()).abs() < 1e-9);

    // The whole horizon on request, and the SOC_sc trajectory.
    let mut full = plan_request("bus-1", 100.7, 0.8);
    full["full_horizon"] = json!(true);
    let (status, _, v) = srv.post("/v1/plan", &full).await;
    assert_eq!(status, 200, "{v}");
    assert_valid_plan(&v, 1200, true);

    // Near the trip's end the horizon is clipped.
    let (status, _, v) = srv
        .post("/v1/plan", &plan_request("bus-1", 1300.0, 0.8))
        .await;
    assert_eq!(status, 200, "{v}");
    assert_valid_plan(&v, 14, false);
    full["position_s"] = json!(1300.0);
    let (status, _, v) = srv.post("/v1/plan", &full).await;
    assert_eq!(status, 200, "{v}");
    assert_valid_plan(&v, 14, true);
    srv.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn observed_plf_replaces_the_prediction() {
    let srv = TestServer::start(small_config()).await;
    let mut req = plan_request("bus-1", 0.0, 0.8);
    req["observed_plf"] = json!(0.9);
    let (status, _, v) = srv.post("/v1/plan", &req).await;
    assert_eq!(status, 200, "{v}");
    assert_eq!(v["plf_source"], "observed");
    assert_eq!(v["predicted_plf"], 0.5);
    assert!((v["solver"]["plf_planned"].as_f64().unwrap() - 0.9).abs() < 1e-9);
    srv.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_buses_in_the_same_condition_cause_one_solve() {
    let srv = std::sync::Arc::new(TestServer::start(small_config()).await);
    let gate = SolveGate::install_closed(&srv);
    // The first bus starts the solve, which the gate holds; the second asks meanwhile (the
    // route has no table yet, so no neighbour answers) and must join that one solve.
    let (ra, rb) = (
        plan_request("bus-a", 10.0, 0.80),
        plan_request("bus-b", 250.0, 0.72),
    );
    let s2 = srv.clone();
    let a = tokio::spawn(async move { s2.post("/v1/plan", &ra).await });
    wait_for_queue_depth(&srv, 1).await;
    let s3 = srv.clone();
    let b = tokio::spawn(async move { s3.post("/v1/plan", &rb).await });
    wait_until("both requests waiting for the one solve", || {
        srv.state.metrics.cache_waiting.get() >= 2
    })
    .await;
    gate.open();
    let (a, b) = (a.await.unwrap(), b.await.unwrap());
    assert_eq!((a.0, b.0), (200, 200), "{} / {}", a.2, b.2);
    // Later: an immediate hit. SOH 0.902 falls in the same 0.01 bucket.
    let mut req = plan_request("bus-c", 500.0, 0.9);
    req["soh"] = json!(0.902);
    let (status, _, c) = srv.post("/v1/plan", &req).await;
    assert_eq!(status, 200);
    assert_eq!(c["solver"]["table_reused"], true);
    let reused = [&a.2, &b.2]
        .iter()
        .filter(|v| v["solver"]["table_reused"] == true)
        .count();
    assert_eq!(reused, 1, "exactly one of the concurrent pair solved");
    assert_eq!(srv.state.metrics.dp_solves.get(), 1);
    let text = srv.metrics_text().await;
    assert!(text.contains("ems_dp_solves_total 1"), "{text}");
    assert!(text.contains("ems_table_cache_hits_total 2"), "{text}");
    assert!(text.contains("ems_table_cache_misses_total 1"), "{text}");
    // A different condition solves again (in the background: the nearest
    // table of the route answers meanwhile).
    let mut req = plan_request("bus-d", 0.0, 0.8);
    req["soh"] = json!(0.5);
    assert_eq!(srv.post("/v1/plan", &req).await.0, 200);
    wait_until("the background solve", || {
        srv.state.metrics.dp_solves.get() >= 2
    })
    .await;
    assert_eq!(srv.state.metrics.dp_solves.get(), 2);
    // So does another charge-sustaining target; the same target again does not.
    let mut req = plan_request("bus-e", 0.0, 0.7);
    req["soc_sc_target"] = json!(0.7);
    let (status, _, e) = srv.post("/v1/plan", &req).await;
    assert_eq!(status, 200, "{e}");
    assert_eq!(srv.state.metrics.dp_solves.get(), 3);
    assert!(
        (e["solver"]["soc_sc_target"].as_f64().unwrap() - 0.7).abs() < 1e-9,
        "{e}"
    );
    req["bus_id"] = json!("bus-f");
    req["soc_sc_target"] = json!(0.702);
    assert_eq!(srv.post("/v1/plan", &req).await.0, 200);
    assert_eq!(srv.state.metrics.dp_solves.get(), 3);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_new_neighbouring_condition_is_answered_at_once_and_solved_behind() {
    let srv = TestServer::start(small_config()).await;
    let gate = SolveGate::install_closed(&srv);
    gate.open();
    let (status, _, a) = srv.post("/v1/plan", &plan_request("bus-a", 0.0, 0.8)).await;
    assert_eq!(status, 200, "{a}");
    assert_eq!(srv.state.metrics.dp_solves.get(), 1);
    // SOH 0.5: another bucket. Its solve is held at the gate, so an answer can only come
    // from the first table: the bus does not wait for its own.
    let first_soh = a["solver"]["soh_planned"].as_f64().unwrap();
    gate.close();
    let mut req = plan_request("bus-b", 100.0, 0.75);
    req["soh"] = json!(0.5);
    let (status, _, b) = srv.post("/v1/plan", &req).await;
    assert_eq!(status, 200, "{b}");
    assert_valid_plan(&b, 90, false);
    assert_eq!(b["solver"]["table_reused"], true);
    assert_eq!(
        b["solver"]["soh_planned"].as_f64().unwrap(),
        first_soh,
        "{b}"
    );
    assert_eq!(srv.state.metrics.cache_neighbour_hits.get(), 1);
    assert_eq!(
        srv.state.metrics.dp_solves.get(),
        1,
        "the new solve is held"
    );
    // Released, its own table arrives behind it, and the next bus with SOH 0.5 uses it.
    gate.open();
    wait_until("the background solve", || {
        srv.state.metrics.dp_solves.get() >= 2
    })
    .await;
    req["bus_id"] = json!("bus-c");
    let mut exact = false;
    for _ in 0..3000 {
        let (status, _, c) = srv.post("/v1/plan", &req).await;
        assert_eq!(status, 200, "{c}");
        let planned = c["solver"]["soh_planned"].as_f64().unwrap();
        if planned != first_soh {
            assert!((planned - 0.5).abs() < 0.1, "{c}");
            exact = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert!(exact, "the exact table never replaced the neighbour");
    srv.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn receding_mode_answers_the_same_shape() {
    let srv = TestServer::start(Config {
        planning: PlanningMode::Receding,
        ..small_config()
    })
    .await;
    let (status, _, v) = srv
        .post("/v1/plan", &plan_request("bus-1", 60.0, 0.75))
        .await;
    assert_eq!(status, 200, "{v}");
    assert_valid_plan(&v, 90, false);
    assert_eq!(v["solver"]["mode"], "receding");
    assert_eq!(v["solver"]["horizon_steps"], 1200);
    assert_eq!(v["solver"]["table_reused"], false);
    // Every receding plan is a solve of its own.
    assert_eq!(
        srv.post("/v1/plan", &plan_request("bus-2", 60.0, 0.75))
            .await
            .0,
        200
    );
    assert_eq!(srv.state.metrics.dp_solves.get(), 2);
    srv.stop().await.unwrap();
}

async fn wait_for_queue_depth(srv: &TestServer, depth: i64) {
    wait_until(&format!("queue depth {depth}"), || {
        srv.state.metrics.queue_depth.get() >= depth
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_queue_answers_503_with_retry_after_at_once() {
    let srv = std::sync::Arc::new(
        TestServer::start(Config {
            queue_bound: 1,
            ..small_config()
        })
        .await,
    );
    let gate = SolveGate::install_closed(&srv);
    let s2 = srv.clone();
    let held =
        tokio::spawn(async move { s2.post("/v1/plan", &plan_request("bus-a", 0.0, 0.8)).await });
    wait_for_queue_depth(&srv, 1).await;
    // Another condition needs another solve: refused while the held one is still at the gate
    // (a refusal that waited for the queue could not answer before the gate opens).
    let mut req = plan_request("bus-b", 0.0, 0.8);
    req["soh"] = json!(0.4);
    let (status, headers, v) = srv.post("/v1/plan", &req).await;
    assert_eq!(status, 503, "{v}");
    assert_eq!(v["error"]["code"], "overloaded");
    assert_eq!(headers.get("retry-after").unwrap(), "1");
    assert_eq!(srv.state.metrics.dp_solves.get(), 0, "still held");
    // The held one completes normally.
    gate.open();
    let (status, _, _) = held.await.unwrap();
    assert_eq!(status, 200);
    assert!(srv
        .metrics_text()
        .await
        .contains("ems_rejected_overload_total 1"));
}

/// One worker, and one solve measured so admission knows the solve time; returns it, ms.
async fn one_worker_with_a_measured_solve(mode: PlanningMode) -> (Arc<TestServer>, f64) {
    let srv = Arc::new(
        TestServer::start(Config {
            workers: 1,
            planning: mode,
            ..small_config()
        })
        .await,
    );
    let (status, _, v) = srv.post("/v1/plan", &plan_request("bus-0", 0.0, 0.8)).await;
    assert_eq!(status, 200, "{v}");
    let solve_ms = srv.state.planner.admission().mean_solve_s().unwrap() * 1e3;
    (srv, solve_ms)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_solve_that_would_finish_after_the_deadline_is_refused_at_once() {
    let (srv, solve_ms) = one_worker_with_a_measured_solve(PlanningMode::Shared).await;
    let gate = SolveGate::install_closed(&srv);
    let s2 = srv.clone();
    // Other charge-sustaining targets: no neighbouring table can answer them meanwhile.
    let mut held_req = plan_request("bus-a", 0.0, 0.8);
    held_req["soc_sc_target"] = json!(0.7);
    let held = tokio::spawn(async move { s2.post("/v1/plan", &held_req).await });
    wait_for_queue_depth(&srv, 1).await;
    // One solve ahead on the one worker: this one would finish after 2 solve times, and
    // the client waits at most one.
    let mut req = plan_request("bus-b", 0.0, 0.8);
    req["soc_sc_target"] = json!(0.6);
    let deadline = format!("{}", solve_ms.floor().max(1.0));
    let (status, headers, v) = srv.post_with_deadline("/v1/plan", &req, &deadline).await;
    assert_eq!(status, 503, "{v}");
    assert_eq!(v["error"]["code"], "overloaded");
    assert!(v["error"]["message"].as_str().unwrap().contains("deadline"));
    let retry: u32 = headers["retry-after"].to_str().unwrap().parse().unwrap();
    assert!(retry >= 1);
    // A client that waits long enough is queued behind the held one.
    let s3 = srv.clone();
    let queued =
        tokio::spawn(async move { s3.post_with_deadline("/v1/plan", &req, "600000").await });
    wait_for_queue_depth(&srv, 2).await;
    gate.open();
    assert_eq!(held.await.unwrap().0, 200);
    assert_eq!(queued.await.unwrap().0, 200);
    let text = srv.metrics_text().await;
    assert!(text.contains("ems_rejected_deadline_total 1"), "{text}");
    assert!(text.contains("ems_rejected_overload_total 0"), "{text}");
    // The refusal's own time is measured (how fast "not now" comes).
    assert!(text.contains("ems_plan_refusal_seconds_count 1"), "{text}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_receding_solve_whose_client_gave_up_in_the_queue_is_not_run() {
    let (srv, solve_ms) = one_worker_with_a_measured_solve(PlanningMode::Receding).await;
    let gate = SolveGate::install_closed(&srv);
    let s2 = srv.clone();
    let held =
        tokio::spawn(async move { s2.post("/v1/plan", &plan_request("bus-a", 10.0, 0.8)).await });
    wait_for_queue_depth(&srv, 1).await;
    // Admitted (two solve times fit in its deadline with room), then held past it behind
    // the gate.
    let deadline_ms = (3.0 * solve_ms).ceil() as u64 + 2000;
    let (status, _, v) = srv
        .post_with_deadline(
            "/v1/plan",
            &plan_request("bus-b", 20.0, 0.8),
            &deadline_ms.to_string(),
        )
        .await;
    assert_eq!(status, 504, "{v}");
    gate.open();
    assert_eq!(held.await.unwrap().0, 200);
    wait_until("the late solve dropped", || {
        srv.state.metrics.dropped_late.get() == 1
    })
    .await;
    // The first request's solve and the held one's: the late one never ran.
    assert_eq!(srv.state.metrics.dp_solves.get(), 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_malformed_deadline_header_is_a_400_naming_it() {
    let srv = TestServer::start(small_config()).await;
    for bad in ["soon", "0", "-5", "1.5"] {
        let (status, _, v) = srv
            .post_with_deadline("/v1/plan", &plan_request("bus-a", 0.0, 0.8), bad)
            .await;
        assert_eq!(status, 400, "{bad}: {v}");
        assert_eq!(v["error"]["field"], ems_api::DEADLINE_HEADER, "{bad}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plans_are_gzipped_for_clients_that_accept_it() {
    let srv = TestServer::start(small_config()).await;
    let raw = reqwest::Client::builder().no_gzip().build().unwrap();
    let r = raw
        .post(srv.url("/v1/plan"))
        .header("accept-encoding", "gzip")
        .json(&plan_request("bus-a", 0.0, 0.8))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["content-encoding"], "gzip");
    let gz = r.bytes().await.unwrap();
    let (status, _, plain) = srv.post("/v1/plan", &plan_request("bus-a", 0.0, 0.8)).await;
    assert_eq!(status, 200);
    let plain_len = serde_json::to_vec(&plain).unwrap().len();
    assert!(
        gz.len() * 2 < plain_len,
        "gzip {} bytes vs {plain_len} plain",
        gz.len()
    );
    // A plan is what the controller reads, a few kB even without compression.
    assert!(plain_len <= 8 * 1024, "{plain_len} bytes");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_passed_deadline_answers_504_json() {
    let srv = TestServer::start(Config {
        request_timeout_ms: 100,
        ..small_config()
    })
    .await;
    let gate = SolveGate::install_closed(&srv);
    let (status, _, v) = srv.post("/v1/plan", &plan_request("bus-a", 0.0, 0.8)).await;
    assert_eq!(status, 504, "{v}");
    assert_eq!(v["error"]["code"], "deadline_exceeded");
    // The solve was not wasted: released, it finishes and fills the cache for the next bus.
    gate.open();
    wait_until("the abandoned solve filling the cache", || {
        srv.state.metrics.cache_bytes.get() > 0
    })
    .await;
    let (status, _, v) = srv.post("/v1/plan", &plan_request("bus-b", 0.0, 0.8)).await;
    assert_eq!(status, 200, "{v}");
    assert_eq!(v["solver"]["table_reused"], true);
    srv.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn graceful_shutdown_finishes_the_plan_in_flight() {
    let mut srv = TestServer::start(small_config()).await;
    let gate = SolveGate::install_closed(&srv);
    let client = srv.client.clone();
    let url = srv.url("/v1/plan");
    let in_flight = tokio::spawn(async move {
        let r = client
            .post(url)
            .json(&plan_request("bus-a", 0.0, 0.8))
            .send()
            .await
            .unwrap();
        (r.status().as_u16(), r.json::<Value>().await.unwrap())
    });
    wait_for_queue_depth(&srv, 1).await;
    srv.trigger_shutdown();
    gate.open();
    let (status, v) = in_flight.await.unwrap();
    assert_eq!(status, 200, "{v}");
    assert_valid_plan(&v, 90, false);
    let handle = srv.handle.take().unwrap();
    tokio::time::timeout(Duration::from_secs(30), handle)
        .await
        .expect("server stops")
        .unwrap()
        .unwrap();
    // No longer accepting.
    assert!(reqwest::get(srv.url("/healthz")).await.is_err());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_panicking_handler_answers_a_json_500_and_the_service_serves_on() {
    let srv = TestServer::start_with(small_config(), false).await;
    srv.state.set_predictor(std::sync::Arc::new(PanickingPlf));
    let (status, _, v) = srv.post("/v1/plan", &plan_request("bus-1", 0.0, 0.8)).await;
    assert_eq!(status, 500, "{v}");
    assert_eq!(v["error"]["code"], "internal");
    assert_eq!(srv.get("/healthz").await.0, 200, "still serving");
    srv.stop().await.unwrap();
}

/// A PLF model with a bug: it panics.
struct PanickingPlf;

impl ems_cloud::PlfPredictor for PanickingPlf {
    fn name(&self) -> &str {
        "panics"
    }
    fn version(&self) -> u64 {
        1
    }
    fn predict(&self, _route_id: &str, _at: chrono::NaiveDateTime) -> anyhow::Result<f64> {
        panic!("a bug in the model")
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replacing_a_route_invalidates_its_tables() {
    let srv = TestServer::start(small_config()).await;
    let speeds: Vec<f64> = (0..400)
        .map(|k| 8.0 * (1.0 - ((k as f64) / 30.0).cos()).max(0.0))
        .collect();
    let r = srv
        .client
        .put(srv.url("/v1/routes/loop-7"))
        .json(&json!({ "speed_mps": speeds }))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let v: Value = r.json().await.unwrap();
    assert_eq!(
        (v["version"].as_u64(), v["samples"].as_u64()),
        (Some(1), Some(400))
    );
    let mut req = plan_request("bus-1", 5.0, 0.8);
    req["route_id"] = json!("loop-7");
    let (status, _, p) = srv.post("/v1/plan", &req).await;
    assert_eq!(status, 200, "{p}");
    assert_valid_plan(&p, 90, false);
    assert_eq!(srv.state.metrics.dp_solves.get(), 1);

    // CSV replacement: version 2, and the next plan solves anew.
    let mut csv = String::from("time_s,speed_mps\n");
    for k in 0..300 {
        csv.push_str(&format!("{k},{}\n", 5.0 + 4.0 * ((k as f64) / 20.0).sin()));
    }
    let r = srv
        .client
        .put(srv.url("/v1/routes/loop-7"))
        .header("content-type", "text/csv")
        .body(csv)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.json::<Value>().await.unwrap()["version"], 2);
    let (status, _, p) = srv.post("/v1/plan", &req).await;
    assert_eq!(status, 200);
    assert_eq!(p["solver"]["table_reused"], false);
    assert_valid_plan(&p, 90, false);
    assert_eq!(srv.state.metrics.dp_solves.get(), 2);

    let (status, list) = srv.get("/v1/routes").await;
    assert_eq!(status, 200);
    assert_eq!(list["routes"].as_array().unwrap().len(), 2);
    let (status, detail) = srv.get("/v1/routes/loop-7").await;
    assert_eq!(status, 200);
    assert_eq!(detail["speed_mps"].as_array().unwrap().len(), 300);
    srv.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn readiness_waits_for_the_model_and_health_does_not() {
    let srv = TestServer::start_with(small_config(), false).await;
    assert_eq!(srv.get("/healthz").await.0, 200);
    assert_eq!(srv.get("/readyz").await.0, 503);
    let (status, headers, v) = srv.post("/v1/plan", &plan_request("bus-1", 0.0, 0.8)).await;
    assert_eq!(status, 503);
    assert_eq!(v["error"]["code"], "not_ready");
    assert!(headers.contains_key("retry-after"));
    srv.state
        .set_predictor(std::sync::Arc::new(ems_cloud::ConstantPlf {
            plf: 0.3,
            name: "c".into(),
        }));
    let (status, v) = srv.get("/readyz").await;
    assert_eq!((status, v["model"].as_str()), (200, Some("c")));
    srv.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn predict_answers_one_plf_per_time() {
    let srv = TestServer::start(small_config()).await;
    let (status, _, v) = srv
        .post(
            "/v1/predict",
            &json!({"route_id": "synthetic-1", "times": ["2014-11-03T08:00:00+08:00", "2014-11-03T13:00:00+08:00"]}),
        )
        .await;
    assert_eq!(status, 200, "{v}");
    assert_eq!(v["predictions"].as_array().unwrap().len(), 2);
    assert_eq!(v["predictions"][1]["plf"], 0.5);
    let (status, _, v) = srv
        .post(
            "/v1/predict",
            &json!({"route_id": "synthetic-1", "times": ["2014-11-03T08:00:00+08:00", "noon"]}),
        )
        .await;
    assert_eq!(status, 422);
    assert_eq!(v["error"]["field"], "times[1]");
    srv.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_gbdt_trained_at_start_makes_the_service_ready() {
    let db = ems_store::scratch::ScratchDatabase::sqlite();
    let mut config = small_config();
    config.plf_kind = ems_cloud::PlfKind::Gbdt;
    config.database_url = db.url.clone();
    let state = ems_cloud::AppState::new(config).await.unwrap();
    state.train_predictor().await.unwrap();
    let p = state.predictor().unwrap();
    let at = chrono::NaiveDate::from_ymd_opt(2014, 11, 3)
        .unwrap()
        .and_hms_opt(8, 0, 0)
        .unwrap();
    let peak = p.predict("synthetic-1", at).unwrap();
    let night = p
        .predict("synthetic-1", at.date().and_hms_opt(23, 0, 0).unwrap())
        .unwrap();
    assert!((0.0..=1.0).contains(&peak) && (0.0..=1.0).contains(&night));
    // A date beyond the history uses a climatological stand-in, not an error.
    let future = chrono::NaiveDate::from_ymd_opt(2027, 3, 2)
        .unwrap()
        .and_hms_opt(17, 0, 0)
        .unwrap();
    assert!((0.0..=1.0).contains(&p.predict("synthetic-1", future).unwrap()));
}

/// `POST /v1/routes/{id}/plan` is `POST /v1/plan` with the route in the request line (what a
/// load balancer hashes on): the same plan, the body's `route_id` optional, a different one
/// refused naming `route_id`, an unknown route 404, and the answer counted by its template.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_route_path_plans_like_v1_plan_and_refuses_another_route_in_the_body() {
    let srv = TestServer::start(small_config()).await;
    let (status, _, flat) = srv
        .post("/v1/plan", &plan_request("bus-1", 30.0, 0.8))
        .await;
    assert_eq!(status, 200, "{flat}");

    // The same request through the route's path: the same plan from the same table.
    let (status, _, routed) = srv
        .post(
            "/v1/routes/synthetic-1/plan",
            &plan_request("bus-1", 30.0, 0.8),
        )
        .await;
    assert_eq!(status, 200, "{routed}");
    for key in [
        "p_demand_ref_w",
        "p_bat_ref_w",
        "p_sc_ref_w",
        "rule",
        "cost",
    ] {
        assert_eq!(routed[key], flat[key], "{key}");
    }
    assert_eq!(routed["route_version"], flat["route_version"]);
    assert_eq!(routed["solver"]["table_reused"], true);

    // The body may leave the route out: the path names it.
    let mut bare = plan_request("bus-2", 30.0, 0.8);
    bare.as_object_mut().unwrap().remove("route_id");
    let (status, _, v) = srv.post("/v1/routes/synthetic-1/plan", &bare).await;
    assert_eq!(status, 200, "{v}");
    assert_eq!(v["p_demand_ref_w"], flat["p_demand_ref_w"]);
    // … but not on the flat endpoint.
    let (status, _, v) = srv.post("/v1/plan", &bare).await;
    assert_eq!(
        (status, v["error"]["field"].as_str()),
        (422, Some("route_id"))
    );

    // Another route in the body than in the path: 400 naming route_id, nothing solved.
    let solves = srv.state.metrics.dp_solves.get();
    let mut other = plan_request("bus-3", 30.0, 0.8);
    other["route_id"] = json!("elsewhere");
    let (status, _, v) = srv.post("/v1/routes/synthetic-1/plan", &other).await;
    assert_eq!(status, 400, "{v}");
    assert_eq!(v["error"]["code"], "route_mismatch");
    assert_eq!(v["error"]["field"], "route_id");
    // A route_id of the wrong type is named by the parser.
    other["route_id"] = json!(7);
    let (status, _, v) = srv.post("/v1/routes/synthetic-1/plan", &other).await;
    assert_eq!(
        (status, v["error"]["field"].as_str()),
        (422, Some("route_id"))
    );
    // An unknown route in the path: 404 naming route_id.
    let (status, _, v) = srv.post("/v1/routes/no-such-route/plan", &bare).await;
    assert_eq!(status, 404, "{v}");
    assert_eq!(v["error"]["field"], "route_id");
    // Other fields are checked as on /v1/plan.
    let mut bad = plan_request("bus-4", 30.0, 0.8);
    bad["soh"] = json!(2.0);
    let (status, _, v) = srv.post("/v1/routes/synthetic-1/plan", &bad).await;
    assert_eq!((status, v["error"]["field"].as_str()), (422, Some("soh")));
    // Malformed JSON is a 400, as everywhere.
    let r = srv
        .client
        .post(srv.url("/v1/routes/synthetic-1/plan"))
        .header("content-type", "application/json")
        .body("{\"bus_id\"")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 400);
    assert_eq!(srv.state.metrics.dp_solves.get(), solves);

    let text = srv.metrics_text().await;
    assert!(
        text.contains(r#"route="/v1/routes/{id}/plan",method="POST",status="200""#),
        "{text}"
    );
    srv.stop().await.unwrap();
}
