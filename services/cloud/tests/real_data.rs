//! The service on the real shared data, found through `EMS_DATA_DIR` (CI sets it
//! to ../shared/data and runs these ignored tests with `--include-ignored`): a PLF model
//! trained on line 6's boardings, and a plan on the China city-bus cycle uploaded as CSV.
//! Run without the variable, the test fails.

mod common;

use std::path::PathBuf;

use common::{plan_request, small_config, TestServer};
use serde_json::{json, Value};

fn data_dir() -> PathBuf {
    match std::env::var_os("EMS_DATA_DIR") {
        Some(d) if !d.is_empty() => PathBuf::from(d),
        _ => panic!("this test reads the real data: set EMS_DATA_DIR (e.g. ../shared/data)"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs EMS_DATA_DIR"]
async fn a_plan_on_the_china_bus_cycle_with_a_model_of_line_6() {
    let dir = data_dir();
    let config = ems_cloud::Config {
        data_dir: Some(dir.clone()),
        line: 6,
        plf_kind: ems_cloud::PlfKind::Average,
        ..small_config()
    };
    let srv = TestServer::start_with(config, false).await;
    srv.state.train_predictor().await.unwrap();
    assert_eq!(srv.get("/readyz").await.0, 200);

    let csv = std::fs::read_to_string(dir.join("china_bus_cycle.csv")).unwrap();
    let r = srv
        .client
        .put(srv.url("/v1/routes/china"))
        .header("content-type", "text/csv")
        .body(csv)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);

    let mut req = plan_request("bus-6", 120.0, 0.8);
    req["route_id"] = json!("china");
    req["trip_start"] = json!("2014-11-03T08:00:00+08:00");
    let (status, _, v): (u16, _, Value) = srv.post("/v1/plan", &req).await;
    assert_eq!(status, 200, "{v}");
    let plf = v["predicted_plf"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&plf), "{plf}");
    println!(
        "line 6, Mon 2014-11-03 08:00: predicted PLF {plf:.3} by {}",
        v["plf_model"]
    );
    srv.stop().await.unwrap();
}
