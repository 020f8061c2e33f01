//! Authentication: every endpoint × {no token, viewer, fleet, admin} answers the documented
//! status (the table below is the README's matrix), 401s say how to authenticate, and the
//! service refuses to serve a non-loopback address without tokens.

mod common;

use common::{plan_request, small_config, TestServer};
use ems_cloud::{Role, Tokens};
use serde_json::{json, Value};

const FLEET: &str = "fleet-secret-1";
const ADMIN: &str = "admin-secret-1";
const VIEWER: &str = "viewer-secret-1";

/// Who asks: no token, or one of a role.
#[derive(Debug, Clone, Copy)]
enum Who {
    Nobody,
    Viewer,
    Fleet,
    Admin,
}

impl Who {
    const ALL: [Who; 4] = [Who::Nobody, Who::Viewer, Who::Fleet, Who::Admin];

    fn token(self) -> Option<&'static str> {
        match self {
            Who::Nobody => None,
            Who::Viewer => Some(VIEWER),
            Who::Fleet => Some(FLEET),
            Who::Admin => Some(ADMIN),
        }
    }
}

fn tokens() -> Tokens {
    let mut t = Tokens::default();
    t.add(Role::Fleet, FLEET);
    t.add(Role::Admin, ADMIN);
    t.add(Role::Viewer, VIEWER);
    t
}

/// A saved predictor to register (the average model trains instantly).
fn saved_predictor() -> plf::Predictor {
    let data = plf::synthetic_dataset();
    let (_, last) = data.boardings().date_span().unwrap();
    plf::Predictor::train(
        &data,
        last,
        plf::ModelKind::Average,
        &plf::ModelParams::default(),
        &plf::CleaningParams::default(),
    )
    .unwrap()
}

enum Body {
    None,
    Json(Value),
    /// The saved predictor of the set-up, as JSON.
    Predictor,
}

struct Case {
    method: &'static str,
    path: &'static str,
    body: fn(Who) -> Body,
    /// Status for nobody, viewer, fleet, admin.
    expect: [u16; 4],
}

fn no_body(_: Who) -> Body {
    Body::None
}

fn trip(who: Who) -> Body {
    Body::Json(json!({
        "bus_id": "bus-1", "trip_id": format!("trip-{who:?}"), "route_id": "synthetic-1",
        "trip_start": "2014-11-03T08:00:00+08:00", "from_s": 0.0, "to_s": 1314.0,
        "cost": {"aging_usd": 1.0, "electric_usd": 0.5, "penalty_usd": 0.0},
        "settled_usd": 1.6, "fallback_s": 0.0, "observed_plf": 0.5
    }))
}

fn the_cases() -> Vec<Case> {
    vec![
        Case {
            method: "GET",
            path: "/healthz",
            body: no_body,
            expect: [200, 200, 200, 200],
        },
        Case {
            method: "GET",
            path: "/readyz",
            body: no_body,
            expect: [200, 200, 200, 200],
        },
        Case {
            method: "GET",
            path: "/metrics",
            body: no_body,
            expect: [401, 200, 403, 200],
        },
        Case {
            method: "POST",
            path: "/v1/plan",
            body: |_| Body::Json(plan_request("bus-1", 0.0, 0.8)),
            expect: [401, 403, 200, 200],
        },
        Case {
            method: "POST",
            path: "/v1/routes/synthetic-1/plan",
            body: |_| Body::Json(plan_request("bus-1", 0.0, 0.8)),
            expect: [401, 403, 200, 200],
        },
        Case {
            method: "POST",
            path: "/v1/predict",
            body: |_| {
                Body::Json(
                    json!({"route_id": "synthetic-1", "times": ["2014-11-03T08:00:00+08:00"]}),
                )
            },
            expect: [401, 403, 200, 200],
        },
        Case {
            method: "POST",
            path: "/v1/trips",
            body: trip,
            expect: [401, 403, 201, 201],
        },
        Case {
            method: "GET",
            path: "/v1/trips",
            body: no_body,
            expect: [401, 200, 403, 200],
        },
        Case {
            method: "GET",
            path: "/v1/plans",
            body: no_body,
            expect: [401, 200, 403, 200],
        },
        Case {
            method: "GET",
            path: "/v1/routes",
            body: no_body,
            expect: [401, 200, 200, 200],
        },
        Case {
            method: "GET",
            path: "/v1/routes/synthetic-1",
            body: no_body,
            expect: [401, 200, 200, 200],
        },
        Case {
            method: "GET",
            path: "/v1/routes/synthetic-1/versions",
            body: no_body,
            expect: [401, 200, 200, 200],
        },
        Case {
            method: "PUT",
            path: "/v1/routes/loop-1",
            body: |_| Body::Json(json!({"speed_mps": [0.0, 5.0, 8.0, 5.0, 0.0]})),
            expect: [401, 403, 403, 200],
        },
        Case {
            method: "GET",
            path: "/v1/vehicle-types",
            body: no_body,
            expect: [401, 200, 200, 200],
        },
        Case {
            method: "GET",
            path: "/v1/vehicle-types/paper-bus",
            body: no_body,
            expect: [401, 200, 200, 200],
        },
        Case {
            method: "PUT",
            path: "/v1/vehicle-types/heavy-bus",
            body: |_| Body::Json(json!({"vehicle": {"empty_mass_kg": 15000.0}})),
            expect: [401, 403, 403, 200],
        },
        Case {
            method: "GET",
            path: "/v1/models",
            body: no_body,
            expect: [401, 200, 403, 200],
        },
        Case {
            method: "POST",
            path: "/v1/models",
            body: |_| Body::Predictor,
            // 200: the same predictor was registered by the set-up (identical → its version).
            expect: [401, 403, 403, 200],
        },
        Case {
            method: "POST",
            path: "/v1/models/1/activate",
            body: no_body,
            expect: [401, 403, 403, 200],
        },
        Case {
            method: "POST",
            path: "/v1/observations/boardings",
            body: |_| {
                Body::Json(json!({"line": 11, "date": "2014-10-25", "hour": 8, "passengers": 100}))
            },
            expect: [401, 403, 200, 200],
        },
        Case {
            method: "POST",
            path: "/v1/observations/weather",
            body: |_| {
                Body::Json(
                    json!({"date": "2014-10-25", "weather_day": "sunny", "weather_night": "cloudy",
                    "temp_high_c": 25.0, "temp_low_c": 18.0, "wind_force_day": 3, "wind_force_night": 3}),
                )
            },
            expect: [401, 403, 200, 200],
        },
        Case {
            method: "GET",
            path: "/v1/observations",
            body: no_body,
            expect: [401, 200, 403, 200],
        },
        Case {
            method: "POST",
            path: "/v1/models/retrain",
            // The learner is checked first: 422 shows an admin got through.
            body: |_| Body::Json(json!({"plf_kind": "oracle"})),
            expect: [401, 403, 403, 422],
        },
        // Unknown paths are not behind authentication: 404 for everyone.
        Case {
            method: "GET",
            path: "/v1/nothing",
            body: no_body,
            expect: [404, 404, 404, 404],
        },
    ]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_endpoint_answers_each_role_as_documented() {
    let config = ems_cloud::Config {
        tokens: tokens(),
        ..small_config()
    };
    let srv = TestServer::start(config).await;
    let predictor = saved_predictor();
    let predictor_json = predictor.to_json();
    let registered = srv
        .state
        .register_predictor(predictor, false)
        .await
        .unwrap();
    assert_eq!(registered.version, 1);
    let mut failures = Vec::new();
    for case in the_cases() {
        for (who, want) in Who::ALL.iter().zip(case.expect) {
            let url = srv.url(case.path);
            let method = reqwest::Method::from_bytes(case.method.as_bytes()).unwrap();
            let mut req = srv.client.request(method, url);
            if let Some(t) = who.token() {
                req = req.bearer_auth(t);
            }
            req = match (case.body)(*who) {
                Body::None => req,
                Body::Json(v) => req.json(&v),
                Body::Predictor => req
                    .header("content-type", "application/json")
                    .body(predictor_json.clone()),
            };
            let resp = req.send().await.unwrap();
            let status = resp.status().as_u16();
            let challenge = resp.headers().get("www-authenticate").cloned();
            let body: Value = resp.json().await.unwrap_or(Value::Null);
            if status != want {
                failures.push(format!(
                    "{} {} as {who:?}: {status}, expected {want}: {body}",
                    case.method, case.path
                ));
            }
            if matches!(status, 401 | 403 | 404) {
                let code = body["error"]["code"].as_str().unwrap_or_default();
                assert!(
                    !code.is_empty(),
                    "{} {}: not a JSON error: {body}",
                    case.method,
                    case.path
                );
            }
            if status == 401 {
                assert_eq!(
                    challenge.as_ref().map(|v| v.to_str().unwrap()),
                    Some("Bearer")
                );
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    srv.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wrong_or_malformed_token_is_401_and_never_echoed() {
    let config = ems_cloud::Config {
        tokens: tokens(),
        ..small_config()
    };
    let srv = TestServer::start(config).await;
    for header in ["Bearer not-a-token", "Basic ZmxlZXQ6eA==", "Bearer", FLEET] {
        let r = srv
            .client
            .get(srv.url("/v1/routes"))
            .header("authorization", header)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 401, "{header}");
        let text = r.text().await.unwrap();
        assert!(
            !text.contains("not-a-token") && !text.contains(FLEET),
            "{text}"
        );
    }
    srv.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_tokens_a_non_loopback_address_is_refused_unless_insecure() {
    let db = ems_store::scratch::ScratchDatabase::sqlite();
    let config = ems_cloud::Config {
        database_url: db.url.clone(),
        ..small_config()
    };
    let state = ems_cloud::AppState::new(config).await.unwrap();
    let listener = tokio::net::TcpListener::bind("0.0.0.0:0").await.unwrap();
    let e = ems_cloud::serve_state(state, listener, async {})
        .await
        .unwrap_err()
        .to_string();
    assert!(e.contains("--insecure-no-auth"), "{e}");
    // On loopback the same configuration serves (the laptop default).
    let srv = TestServer::start(small_config()).await;
    assert_eq!(srv.get("/v1/routes").await.0, 200);
    srv.stop().await.unwrap();
}
