//! The dashboard's endpoints over HTTP: the page is open and loads only its own assets; its
//! data needs a viewer or admin token; a plan and a trip report show up in `/v1/fleet`, the
//! bus's detail, the PLF by hour, the service samples, and on the live event stream; the
//! progress polls carry is the fleet table's current trip until the trip is reported; an
//! overload refusal is an event too.

mod common;

use std::time::Duration;

use common::{plan_request, small_config, wait_until, SolveGate, TestServer};
use ems_cloud::{Config, Role, Tokens};
use serde_json::{json, Value};

const FLEET: &str = "dash-fleet-token";
const VIEWER: &str = "dash-viewer-token";
const ADMIN: &str = "dash-admin-token";

fn tokens() -> Tokens {
    let mut t = Tokens::default();
    t.add(Role::Fleet, FLEET);
    t.add(Role::Viewer, VIEWER);
    t.add(Role::Admin, ADMIN);
    t
}

async fn get_as(srv: &TestServer, path: &str, token: Option<&str>) -> (u16, Value) {
    let mut req = srv.client.get(srv.url(path));
    if let Some(t) = token {
        req = req.bearer_auth(t);
    }
    let r = req.send().await.unwrap();
    let status = r.status().as_u16();
    (status, r.json().await.unwrap_or(Value::Null))
}

async fn post_as(srv: &TestServer, path: &str, token: &str, body: &Value) -> (u16, Value) {
    let r = srv
        .client
        .post(srv.url(path))
        .bearer_auth(token)
        .json(body)
        .send()
        .await
        .unwrap();
    let status = r.status().as_u16();
    (status, r.json().await.unwrap_or(Value::Null))
}

/// Reads the event stream until a block with `event: {name}` arrives; returns its data.
async fn next_event(resp: &mut reqwest::Response, buf: &mut String, name: &str) -> Value {
    let found = tokio::time::timeout(Duration::from_secs(60), async {
        loop {
            while let Some(cut) = buf.find("\n\n") {
                let block: String = buf.drain(..cut + 2).collect();
                if block.lines().any(|l| l == format!("event: {name}")) {
                    let data: String = block
                        .lines()
                        .filter_map(|l| l.strip_prefix("data: "))
                        .collect();
                    return serde_json::from_str::<Value>(&data).unwrap();
                }
            }
            let chunk = resp.chunk().await.unwrap().expect("the stream stays open");
            buf.push_str(std::str::from_utf8(&chunk).unwrap());
        }
    })
    .await;
    found.unwrap_or_else(|_| panic!("no `{name}` event within 60 s"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_is_open_and_loads_only_its_own_assets() {
    let srv = TestServer::start(Config {
        tokens: tokens(),
        ..small_config()
    })
    .await;
    for path in ["/", "/dashboard"] {
        let r = srv.client.get(srv.url(path)).send().await.unwrap();
        assert_eq!(r.status(), 200, "{path}");
        assert!(r.headers()["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/html"));
        let csp = r.headers()["content-security-policy"].to_str().unwrap();
        assert!(csp.contains("default-src 'none'") && csp.contains("script-src 'self'"));
        let html = r.text().await.unwrap();
        assert!(html.contains("/dashboard/app.js"), "{html}");
    }
    for (path, kind) in [
        ("/dashboard/app.js", "text/javascript"),
        ("/dashboard/app.css", "text/css"),
    ] {
        let r = srv.client.get(srv.url(path)).send().await.unwrap();
        assert_eq!(r.status(), 200);
        assert!(r.headers()["content-type"]
            .to_str()
            .unwrap()
            .starts_with(kind));
        assert!(!r.text().await.unwrap().is_empty());
    }
    srv.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_data_needs_a_viewer_or_admin_token() {
    let srv = TestServer::start(Config {
        tokens: tokens(),
        ..small_config()
    })
    .await;
    for path in [
        "/v1/fleet",
        "/v1/fleet/bus-1",
        "/v1/plf-by-hour",
        "/v1/service/samples",
        "/v1/events",
    ] {
        let (status, body) = get_as(&srv, path, None).await;
        assert_eq!(status, 401, "{path}: {body}");
        let (status, body) = get_as(&srv, path, Some(FLEET)).await;
        assert_eq!(status, 403, "{path}: {body}");
        assert_eq!(body["error"]["code"], "forbidden");
    }
    for token in [VIEWER, ADMIN] {
        let (status, body) = get_as(&srv, "/v1/fleet", Some(token)).await;
        assert_eq!(status, 200, "{body}");
        assert_eq!(body["buses"], json!([]));
    }
    // A bus never seen is a JSON 404 naming it.
    let (status, body) = get_as(&srv, "/v1/fleet/bus-1", Some(VIEWER)).await;
    assert_eq!(status, 404, "{body}");
    assert_eq!(body["error"]["field"], "bus_id");
    srv.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_plan_and_a_trip_report_reach_every_view_and_the_event_stream() {
    let srv = TestServer::start(Config {
        tokens: tokens(),
        ..small_config()
    })
    .await;
    let mut stream = srv
        .client
        .get(srv.url("/v1/events"))
        .bearer_auth(VIEWER)
        .send()
        .await
        .unwrap();
    assert_eq!(stream.status(), 200);
    assert!(stream.headers()["content-type"]
        .to_str()
        .unwrap()
        .starts_with("text/event-stream"));
    let mut buf = String::new();
    next_event(&mut stream, &mut buf, "hello").await;

    let (status, plan) = post_as(&srv, "/v1/plan", FLEET, &plan_request("bus-1", 0.0, 0.8)).await;
    assert_eq!(status, 200, "{plan}");
    let e = next_event(&mut stream, &mut buf, "plan_issued").await;
    assert_eq!(e["type"], "plan_issued");
    assert_eq!(e["bus_id"], "bus-1");
    assert_eq!(e["plan_id"], plan["plan_id"]);

    let trip = json!({
        "bus_id": "bus-1", "trip_id": "trip-1", "route_id": "synthetic-1",
        "trip_start": "2014-11-03T08:00:00+08:00", "from_s": 0.0, "to_s": 1314.0,
        "cost": {"aging_usd": 1.0, "electric_usd": 0.5, "penalty_usd": 0.0},
        "settled_usd": 1.6, "fallback_s": 12.0, "rejected_plans": {"soc_out_of_guard": 2},
        "observed_plf": 0.7
    });
    let (status, ack) = post_as(&srv, "/v1/trips", FLEET, &trip).await;
    assert_eq!(status, 201, "{ack}");
    let e = next_event(&mut stream, &mut buf, "trip_reported").await;
    assert_eq!(e["trip_id"], "trip-1");
    assert_eq!(e["rejected_plans"], 2);

    // The plan log is written in batches off the request path: poll until it is there.
    let mut fleet = Value::Null;
    for _ in 0..300 {
        let (status, v) = get_as(&srv, "/v1/fleet", Some(VIEWER)).await;
        assert_eq!(status, 200, "{v}");
        if v["buses"][0]["last_plan_at"].is_string() {
            fleet = v;
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let bus = &fleet["buses"][0];
    assert_eq!(bus["bus_id"], "bus-1", "{fleet}");
    assert_eq!(bus["route_id"], "synthetic-1");
    assert_eq!(bus["vehicle_type"], ems_api::DEFAULT_VEHICLE_TYPE);
    assert_eq!(bus["soc_sc"], 0.8);
    assert_eq!(bus["soc_bat"], 0.6);
    assert_eq!(bus["soh"], 0.9);
    assert_eq!(bus["predicted_plf"], 0.5);
    assert_eq!(bus["observed_plf"], 0.7, "from the trip report");
    assert_eq!(
        bus["status"], "fell_back",
        "its last trip drove 12 s on the rule"
    );
    assert_eq!(bus["last_trip"]["fallback_s"], 12.0);
    assert_eq!(bus["last_trip"]["rejected_plans"], 2);
    assert_eq!(bus["cost_last_hour_usd"], 1.6);
    assert!(bus["last_plan_age_s"].as_f64().unwrap() < 3600.0);

    // The bus's detail: the plan of its trip and the SOC_sc reference it set, from 0.8.
    let (status, d) = get_as(&srv, "/v1/fleet/bus-1", Some(VIEWER)).await;
    assert_eq!(status, 200, "{d}");
    assert_eq!(d["plans"].as_array().unwrap().len(), 1);
    assert_eq!(d["plans"][0]["soc_sc"], 0.8);
    let reference = d["reference"]["soc_sc_ref"].as_array().unwrap();
    assert!(reference.len() >= 2, "{d}");
    assert!((reference[0].as_f64().unwrap() - 0.8).abs() < 1e-9);
    assert!(reference
        .iter()
        .all(|x| (0.5..=1.0).contains(&x.as_f64().unwrap())));

    // PLF of the trip's hour (08 local): predicted 0.5 by the constant model, observed 0.7.
    let (_, p) = get_as(&srv, "/v1/plf-by-hour", Some(VIEWER)).await;
    let h = &p["hours"][0];
    assert_eq!(h["route_id"], "synthetic-1", "{p}");
    assert_eq!(h["hour"], 8);
    assert_eq!(h["predicted_plf"], 0.5);
    assert_eq!(h["observed_plf"], 0.7);

    // The current service window counts the plan.
    let (_, s) = get_as(&srv, "/v1/service/samples", Some(VIEWER)).await;
    let last = s["samples"].as_array().unwrap().last().unwrap().clone();
    assert!(last["plans_per_s"].as_f64().unwrap() > 0.0, "{s}");
    assert!(last["p99_latency_ms"].as_f64().unwrap() > 0.0, "{s}");
    assert_eq!(s["sample_every_s"], 10.0);
    drop(stream);
    srv.stop().await.unwrap();
}

/// `/v1/fleet` once `bus`'s newest plan in the (batched) plan log is the one at `position_s`.
async fn fleet_when_logged(srv: &TestServer, bus: &str, position_s: f64) -> Value {
    for _ in 0..600 {
        let (status, v) = get_as(srv, "/v1/fleet", Some(VIEWER)).await;
        assert_eq!(status, 200, "{v}");
        let row = v["buses"]
            .as_array()
            .and_then(|b| b.iter().find(|b| b["bus_id"] == bus))
            .cloned();
        if let Some(row) = row.filter(|r| r["position_s"].as_f64() == Some(position_s)) {
            return row;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    panic!("the plan of {bus} at {position_s} s never reached the fleet table");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_fleet_table_shows_the_current_trip_from_the_progress_polls_carry() {
    let srv = TestServer::start(Config {
        tokens: tokens(),
        ..small_config()
    })
    .await;
    let poll = |bus: &str, position_s: f64, trip_start: &str, progress: Option<Value>| {
        let mut req = plan_request(bus, position_s, 0.8);
        req["trip_start"] = json!(trip_start);
        if let Some(p) = progress {
            req["trip_progress"] = p;
        }
        req
    };
    let trip_1 = "2014-11-03T08:00:00+08:00";
    let zero =
        json!({"fallback_s": 0.0, "rejected_plans": 0, "plans_installed": 0, "cost_usd": 0.0});
    let (status, v) = post_as(
        &srv,
        "/v1/plan",
        FLEET,
        &poll("bus-1", 0.0, trip_1, Some(zero.clone())),
    )
    .await;
    assert_eq!(status, 200, "{v}");
    let row = fleet_when_logged(&srv, "bus-1", 0.0).await;
    assert_eq!(row["status"], "planned", "{row}");
    assert_eq!(row["current_trip"]["cost_usd"], 0.0, "{row}");

    // Two minutes on: it fell back 3 s and refused a plan.
    let progress =
        json!({"fallback_s": 3.0, "rejected_plans": 1, "plans_installed": 2, "cost_usd": 0.42});
    let (status, v) = post_as(
        &srv,
        "/v1/plan",
        FLEET,
        &poll("bus-1", 120.0, trip_1, Some(progress)),
    )
    .await;
    assert_eq!(status, 200, "{v}");
    // An old client, without progress: served, and its row has no current trip.
    let (status, v) = post_as(
        &srv,
        "/v1/plan",
        FLEET,
        &poll("bus-old", 60.0, trip_1, None),
    )
    .await;
    assert_eq!(status, 200, "{v}");
    let row = fleet_when_logged(&srv, "bus-1", 120.0).await;
    let c = &row["current_trip"];
    assert_eq!(
        (c["trip_start"].as_str(), c["position_s"].as_f64()),
        (Some(trip_1), Some(120.0)),
        "{row}"
    );
    assert_eq!(c["fallback_s"], 3.0);
    assert_eq!(c["rejected_plans"], 1);
    assert_eq!(c["plans_installed"], 2);
    assert_eq!(c["cost_usd"], 0.42);
    assert!(c["updated_at"].is_string());
    assert_eq!(
        row["status"], "fell_back",
        "its current trip fell back: {row}"
    );
    assert_eq!(row["last_trip"], Value::Null);
    let old = fleet_when_logged(&srv, "bus-old", 60.0).await;
    assert_eq!(old["current_trip"], Value::Null, "{old}");
    assert_eq!(old["status"], "planned");
    // The plan log keeps the progress too.
    let (_, plans) = get_as(&srv, "/v1/plans?bus_id=bus-1&limit=1", Some(VIEWER)).await;
    assert_eq!(
        plans["plans"][0]["trip_progress"]["cost_usd"], 0.42,
        "{plans}"
    );
    assert_eq!(plans["plans"][0]["trip_start"], trip_1);

    // The trip is reported: it is over, the table shows it as the last trip.
    let trip = json!({
        "bus_id": "bus-1", "trip_id": "trip-1", "route_id": "synthetic-1",
        "trip_start": trip_1, "from_s": 0.0, "to_s": 1314.0,
        "cost": {"aging_usd": 1.0, "electric_usd": 0.5, "penalty_usd": 0.0},
        "settled_usd": 1.6, "fallback_s": 5.0, "rejected_plans": {"stale": 1},
        "plans_installed": 20
    });
    let (status, ack) = post_as(&srv, "/v1/trips", FLEET, &trip).await;
    assert_eq!(status, 201, "{ack}");
    let (_, v) = get_as(&srv, "/v1/fleet", Some(VIEWER)).await;
    let row = v["buses"]
        .as_array()
        .unwrap()
        .iter()
        .find(|b| b["bus_id"] == "bus-1")
        .unwrap();
    assert_eq!(row["current_trip"], Value::Null, "{row}");
    assert_eq!(row["last_trip"]["fallback_s"], 5.0);
    assert_eq!(row["status"], "fell_back", "from its last trip");

    // The next trip starts from zero: a new trip_start resets the counters.
    let trip_2 = "2014-11-03T09:00:00+08:00";
    let (status, v) = post_as(
        &srv,
        "/v1/plan",
        FLEET,
        &poll("bus-1", 30.0, trip_2, Some(zero)),
    )
    .await;
    assert_eq!(status, 200, "{v}");
    let row = fleet_when_logged(&srv, "bus-1", 30.0).await;
    assert_eq!(row["current_trip"]["trip_start"], trip_2, "{row}");
    assert_eq!(row["current_trip"]["fallback_s"], 0.0);
    assert_eq!(row["current_trip"]["rejected_plans"], 0);
    assert_eq!(
        row["status"], "planned",
        "the current trip is clean, whatever the last one did"
    );
    srv.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_plan_refused_for_overload_is_an_event() {
    let srv = std::sync::Arc::new(
        TestServer::start(Config {
            queue_bound: 1,
            ..small_config()
        })
        .await,
    );
    let mut events = srv.state.events.subscribe();
    let gate = SolveGate::install_closed(&srv);
    let s2 = srv.clone();
    let held =
        tokio::spawn(async move { s2.post("/v1/plan", &plan_request("bus-a", 0.0, 0.8)).await });
    wait_until("a solve held at the gate", || {
        srv.state.metrics.queue_depth.get() >= 1
    })
    .await;
    let mut req = plan_request("bus-b", 0.0, 0.8);
    req["soh"] = json!(0.4);
    let (status, _, v) = srv.post("/v1/plan", &req).await;
    assert_eq!(status, 503, "{v}");
    let e = events.recv().await.unwrap();
    assert_eq!(
        e.event,
        ems_cloud::events::Event::Overload {
            bus_id: "bus-b".into(),
            route_id: "synthetic-1".into(),
            message: v["error"]["message"].as_str().unwrap().to_owned(),
        }
    );
    gate.open();
    let (status, _, _) = held.await.unwrap();
    assert_eq!(status, 200);
    let e = events.recv().await.unwrap();
    assert_eq!(e.event.kind(), "plan_issued");
    assert!(e.seq > 1);
}
