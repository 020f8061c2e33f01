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
        "/v1/routes",
        "/v1/routes/{id}",
        "/healthz",
        "/readyz",
        "/metrics",
    ] {
        assert!(doc["paths"].get(p).is_some(), "{p} missing");
    }
    assert!(doc["components"]["schemas"].get("PlanResponse").is_some());
}
