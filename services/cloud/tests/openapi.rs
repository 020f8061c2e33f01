//! The committed OpenAPI document (`proto/openapi.json`) matches the code.
//! Regenerate it with `UPDATE_PROTO=1 cargo test -p ems-cloud --test openapi`.

use std::path::PathBuf;

#[test]
fn the_committed_openapi_document_matches_the_code() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../proto/openapi.json");
    let generated = ems_cloud::openapi_json();
    if std::env::var_os("UPDATE_PROTO").is_some() {
        std::fs::write(&path, &generated).unwrap();
        return;
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed == generated,
        "proto/openapi.json is out of date with the code: run `UPDATE_PROTO=1 cargo test -p ems-cloud --test openapi` and commit it"
    );
}

#[test]
fn the_document_names_every_endpoint() {
    let doc: serde_json::Value = serde_json::from_str(&ems_cloud::openapi_json()).unwrap();
    for p in [
        "/v1/plan",
        "/v1/predict",
        "/v1/trips",
        "/v1/plans",
        "/v1/routes",
        "/v1/routes/{id}",
        "/v1/routes/{id}/versions",
        "/v1/routes/{id}/plan",
        "/v1/vehicle-types",
        "/v1/vehicle-types/{name}",
        "/v1/models",
        "/v1/models/{version}/activate",
        "/healthz",
        "/readyz",
        "/metrics",
        "/v1/fleet",
        "/v1/fleet/{bus_id}",
        "/v1/plf-by-hour",
        "/v1/service/samples",
        "/v1/events",
    ] {
        assert!(doc["paths"].get(p).is_some(), "{p} missing");
    }
    assert!(doc["components"]["schemas"].get("PlanResponse").is_some());
    let plan = &doc["components"]["schemas"]["PlanResponse"]["properties"];
    assert!(plan.get("route_version").is_some() && plan.get("model_version").is_some());
    let request = &doc["components"]["schemas"]["PlanRequest"]["properties"];
    assert!(request.get("trip_progress").is_some());
    let bus = &doc["components"]["schemas"]["FleetBus"]["properties"];
    assert!(bus.get("current_trip").is_some() && bus.get("last_trip").is_some());
    let events = &doc["paths"]["/v1/events"]["get"]["responses"]["200"]["content"];
    assert!(events.get("text/event-stream").is_some(), "{events}");
}

#[test]
fn the_document_declares_the_bearer_scheme_and_which_paths_need_it() {
    let doc: serde_json::Value = serde_json::from_str(&ems_cloud::openapi_json()).unwrap();
    let scheme = &doc["components"]["securitySchemes"]["bearer"];
    assert_eq!(
        (scheme["type"].as_str(), scheme["scheme"].as_str()),
        (Some("http"), Some("bearer")),
        "{scheme}"
    );
    for (path, ops) in doc["paths"].as_object().unwrap() {
        for (method, op) in ops.as_object().unwrap() {
            let secured = op["security"]
                .as_array()
                .is_some_and(|s| s.iter().any(|r| r.get("bearer").is_some()));
            let open = matches!(path.as_str(), "/healthz" | "/readyz");
            assert_eq!(
                secured, !open,
                "{method} {path}: security {}",
                op["security"]
            );
        }
    }
}
