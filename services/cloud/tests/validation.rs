//! Bad input: every field is checked and answered 4xx with `{"error": {code, message, field}}`.

mod common;

use common::{plan_request, small_config, TestServer};
use ems_cloud::Config;
use serde_json::{json, Value};

fn assert_error(status: u16, v: &Value, want_status: u16, want_field: Option<&str>) {
    assert_eq!(status, want_status, "{v}");
    let e = &v["error"];
    assert!(
        e["code"].is_string() && e["message"].is_string(),
        "not the error shape: {v}"
    );
    match want_field {
        Some(f) => assert_eq!(e["field"], f, "{v}"),
        None => assert!(
            e.get("field").is_none() || e["field"].is_null() || e["field"].is_string(),
            "{v}"
        ),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_bad_plan_field_is_named() {
    let srv = TestServer::start(small_config()).await;
    let cases: Vec<(&str, Value, u16)> = vec![
        ("bus_id", json!(""), 422),
        ("route_id", json!("no-such-route"), 404),
        ("trip_start", json!("yesterday"), 422),
        ("trip_start", json!("2014-11-03T08:00:00"), 422),
        ("position_s", json!(-1.0), 422),
        ("position_s", json!(1314.0), 422),
        ("position_s", json!(1e300), 422),
        ("soc_bat", json!(1.5), 422),
        ("soc_bat", json!(-0.01), 422),
        ("soc_sc", json!(0.3), 422),
        ("soc_sc", json!(1.01), 422),
        ("soh", json!(-0.1), 422),
        ("soh", json!(2.0), 422),
        ("observed_plf", json!(1.2), 422),
        ("soc_sc_target", json!(0.2), 422),
        ("soc_sc_target", json!(f64::MAX), 422),
        ("soc_sc", json!("high"), 422),
        ("position_s", json!(null), 422),
    ];
    for (field, value, status) in cases {
        let mut req = plan_request("bus-1", 0.0, 0.8);
        req[field] = value.clone();
        let (s, _, v) = srv.post("/v1/plan", &req).await;
        assert_error(s, &v, status, Some(field));
        println!("{field} = {value}: {s} {}", v["error"]["message"]);
    }
    // A missing field and an unknown one are named too.
    let mut req = plan_request("bus-1", 0.0, 0.8);
    req.as_object_mut().unwrap().remove("soh");
    let (s, _, v) = srv.post("/v1/plan", &req).await;
    assert_error(s, &v, 422, Some("soh"));
    let mut req = plan_request("bus-1", 0.0, 0.8);
    req["socsc"] = json!(0.8);
    let (s, _, v) = srv.post("/v1/plan", &req).await;
    assert_error(s, &v, 422, Some("socsc"));
    assert_eq!(
        srv.state.metrics.dp_solves.get(),
        0,
        "no bad request reached the solver"
    );
    srv.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_bad_trip_progress_field_is_named_and_an_old_client_without_it_is_served() {
    let srv = TestServer::start(small_config()).await;
    let good =
        json!({"fallback_s": 3.0, "rejected_plans": 1, "plans_installed": 2, "cost_usd": 0.4});
    // At 120 s into the trip (steps of 1 s): at most 121 s on the rule, 121 plans.
    let cases: Vec<(&str, Value)> = vec![
        ("fallback_s", json!(-1.0)),
        ("fallback_s", json!(121.5)),
        ("fallback_s", json!(1e300)),
        ("fallback_s", json!("long")),
        ("cost_usd", json!(-0.01)),
        ("rejected_plans", json!(-1)),
        ("rejected_plans", json!(122)),
        ("plans_installed", json!(1.5)),
        ("plans_installed", json!(10_000)),
        ("cost", json!(0.4)),
    ];
    for (field, value) in cases {
        let mut req = plan_request("bus-1", 120.0, 0.8);
        let mut progress = good.clone();
        progress[field] = value.clone();
        req["trip_progress"] = progress;
        let (s, _, v) = srv.post("/v1/plan", &req).await;
        let named = format!("trip_progress.{field}");
        assert_error(s, &v, 422, Some(&named));
        assert!(
            v["error"]["message"].as_str().unwrap().contains(field),
            "the reason names the field: {v}"
        );
        println!(
            "trip_progress.{field} = {value}: {s} {}",
            v["error"]["message"]
        );
    }
    let mut req = plan_request("bus-1", 120.0, 0.8);
    req["trip_progress"] = json!({"fallback_s": 3.0, "rejected_plans": 1, "plans_installed": 2});
    let (s, _, v) = srv.post("/v1/plan", &req).await;
    assert_error(s, &v, 422, Some("trip_progress.cost_usd"));
    assert_eq!(
        srv.state.metrics.dp_solves.get(),
        0,
        "no bad progress reached the solver"
    );
    // The limits are the trip's: 121 s on the rule at 120 s is one step of slack, accepted.
    let mut req = plan_request("bus-1", 120.0, 0.8);
    req["trip_progress"] =
        json!({"fallback_s": 121.0, "rejected_plans": 121, "plans_installed": 0, "cost_usd": 0.0});
    let (s, _, v) = srv.post("/v1/plan", &req).await;
    assert_eq!(s, 200, "{v}");
    // A client that predates the field is answered as before.
    let (s, _, v) = srv
        .post("/v1/plan", &plan_request("bus-2", 120.0, 0.8))
        .await;
    assert_eq!(s, 200, "{v}");
    srv.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_bodies_get_json_errors_not_5xx() {
    let srv = TestServer::start(Config {
        body_limit_bytes: 64 * 1024,
        ..small_config()
    })
    .await;
    let post = |body: String, ct: &'static str| {
        let c = srv.client.clone();
        let url = srv.url("/v1/plan");
        async move {
            let r = c
                .post(url)
                .header("content-type", ct)
                .body(body)
                .send()
                .await
                .unwrap();
            let s = r.status().as_u16();
            (s, r.json::<Value>().await.unwrap_or(Value::Null))
        }
    };
    let cases: Vec<(String, &str, u16)> = vec![
        ("{\"bus_id\": ".into(), "application/json", 400),
        ("not json".into(), "application/json", 400),
        ("[1,2,3]".into(), "application/json", 422),
        ("{\"soc_sc\": NaN}".into(), "application/json", 400),
        (plan_request("b", 0.0, 0.8).to_string(), "text/plain", 415),
        (
            format!("{{\"bus_id\": \"{}\"}}", "x".repeat(100_000)),
            "application/json",
            413,
        ),
        (String::new(), "application/json", 400),
    ];
    for (body, ct, want) in cases {
        let preview: String = body.chars().take(40).collect();
        let (s, v) = post(body, ct).await;
        assert_error(s, &v, want, None);
        println!("{preview:?} ({ct}): {s} {}", v["error"]["code"]);
    }
    // Unknown endpoints answer JSON 404 too.
    let (s, v) = srv.get("/v1/nothing").await;
    assert_error(s, &v, 404, None);
    srv.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_route_uploads_are_rejected_and_change_nothing() {
    let srv = TestServer::start(Config {
        max_route_samples: 1000,
        ..small_config()
    })
    .await;
    let put_json = |id: &'static str, body: Value| {
        let c = srv.client.clone();
        let url = srv.url(&format!("/v1/routes/{id}"));
        async move {
            let r = c.put(url).json(&body).send().await.unwrap();
            let s = r.status().as_u16();
            (s, r.json::<Value>().await.unwrap_or(Value::Null))
        }
    };
    let cases: Vec<(&str, Value, u16, &str)> = vec![
        (
            "r1",
            json!({"speed_mps": [1.0, -2.0, 3.0]}),
            422,
            "speed_mps",
        ),
        ("r1", json!({"speed_mps": [1.0]}), 422, "speed_mps"),
        (
            "r1",
            json!({"speed_mps": [1.0, 2.0], "grade_rad": [0.0]}),
            422,
            "grade_rad",
        ),
        (
            "r1",
            json!({"speed_mps": [1.0, 2.0], "grade_rad": [0.0, 2.0]}),
            422,
            "grade_rad",
        ),
        (
            "r1",
            json!({"speed_mps": vec![1.0; 1001]}),
            422,
            "speed_mps",
        ),
        ("bad%20id", json!({"speed_mps": [1.0, 2.0]}), 422, "id"),
    ];
    for (id, body, want, field) in cases {
        let (s, v) = put_json(id, body).await;
        assert_error(s, &v, want, Some(field));
    }
    let (s, v) = put_json("r1", json!({"speed": [1.0, 2.0]})).await;
    assert_error(s, &v, 422, None);
    let r = srv
        .client
        .put(srv.url("/v1/routes/r1"))
        .header("content-type", "text/csv")
        .body("time_s,speed_mps\n0,1\n1,abc\n")
        .send()
        .await
        .unwrap();
    let s = r.status().as_u16();
    assert_error(s, &r.json::<Value>().await.unwrap(), 422, Some("body"));
    let (s, v) = srv.get("/v1/routes/r1").await;
    assert_error(s, &v, 404, Some("id"));
    srv.stop().await.unwrap();
}
