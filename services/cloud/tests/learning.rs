//! The vehicle-to-cloud loop end to end on the synthetic history: the service trains its GBDT
//! to 2014-10-24 (`train_to`), the tests post later days' weather and boardings (the synthetic
//! truth), and check ingest, the champion/challenger decision, model versions in plans and
//! that a served prediction never uses its own hour's observation.

mod common;

use chrono::NaiveDate;
use common::{plan_request, small_config, TestServer};
use serde_json::{json, Value};

const TRAIN_TO: &str = "2014-10-24";

fn config() -> ems_cloud::Config {
    ems_cloud::Config {
        train_to: Some(TRAIN_TO.parse().unwrap()),
        retrain_every_s: 0,
        ..small_config()
    }
}

async fn start(config: ems_cloud::Config) -> TestServer {
    let srv = TestServer::start_with(config, false).await;
    srv.state.train_predictor().await.unwrap();
    srv
}

fn date(d: &str) -> NaiveDate {
    d.parse().unwrap()
}

/// The synthetic truth of `day`'s hours `hours` as boardings rows.
fn boardings(day: &str, hours: std::ops::RangeInclusive<u8>) -> Value {
    let data = plf::synthetic_dataset();
    let rows: Vec<Value> = data
        .boardings()
        .day(date(day))
        .filter(|(h, _)| hours.contains(h))
        .map(|(h, c)| json!({"line": 11, "date": day, "hour": h, "passengers": c}))
        .collect();
    json!({ "rows": rows })
}

fn weather(days: &[&str]) -> Value {
    let data = plf::synthetic_dataset();
    let rows: Vec<Value> = days
        .iter()
        .map(|d| {
            let w = data.weather().get(date(d)).unwrap();
            json!({
                "date": d,
                "weather_day": w.weather_day.english(),
                "weather_night": w.weather_night.english(),
                "temp_high_c": w.temp_high_c,
                "temp_low_c": w.temp_low_c,
                "wind_force_day": w.wind_force_day,
                "wind_force_night": w.wind_force_night,
            })
        })
        .collect();
    json!({ "rows": rows })
}

async fn counts(srv: &TestServer) -> Value {
    let (status, v) = srv.get("/v1/observations").await;
    assert_eq!(status, 200, "{v}");
    v
}

async fn predict(srv: &TestServer, time: &str) -> Value {
    let (status, _, v) = srv
        .post(
            "/v1/predict",
            &json!({"route_id": "synthetic-1", "times": [time]}),
        )
        .await;
    assert_eq!(status, 200, "{v}");
    v
}

fn days_after_train_to(n: usize) -> Vec<String> {
    date(TRAIN_TO)
        .iter_days()
        .skip(1)
        .take(n)
        .map(|d| d.to_string())
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ingest_is_idempotent_and_bad_batches_are_rejected_whole_with_reasons() {
    let srv = start(config()).await;
    let day = "2014-10-25";
    let (status, _, v) = srv
        .post("/v1/observations/boardings", &boardings(day, 6..=21))
        .await;
    assert_eq!(status, 200, "{v}");
    assert_eq!(
        (v["inserted"].as_u64(), v["rows"].as_u64()),
        (Some(16), Some(16))
    );
    // Re-sent: nothing doubles.
    let (status, _, v) = srv
        .post("/v1/observations/boardings", &boardings(day, 6..=21))
        .await;
    assert_eq!(status, 200, "{v}");
    assert_eq!(
        (v["inserted"].as_u64(), v["unchanged"].as_u64()),
        (Some(0), Some(16))
    );
    // The same hour as CSV with another count replaces it.
    let r = srv
        .client
        .post(srv.url("/v1/observations/boardings"))
        .header("content-type", "text/csv")
        .body(format!("date,hour,passengers\n{day},8,1234\n"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let v: Value = r.json().await.unwrap();
    assert_eq!(v["replaced"].as_u64(), Some(1), "{v}");
    assert_eq!(counts(&srv).await["boardings"].as_u64(), Some(16));

    // A batch with bad rows: rejected whole, each bad row named with its reason.
    let bad = json!({"rows": [
        {"line": 11, "date": "2014-10-26", "hour": 7, "passengers": 900},
        {"line": 6, "date": "2014-10-26", "hour": 8, "passengers": 900},
        {"line": 11, "date": "2014-10-26", "hour": 9, "passengers": -5},
        {"line": 11, "date": "2099-01-01", "hour": 9, "passengers": 5},
        {"line": 11, "date": "2014-10-26", "hour": 10, "passengers": 10_000_000},
    ]});
    let (status, _, v) = srv.post("/v1/observations/boardings", &bad).await;
    assert_eq!(status, 422, "{v}");
    assert_eq!(v["accepted"], json!(false));
    assert_eq!(v["error"]["code"], "rejected_rows");
    let rejected: Vec<(u64, String)> = v["rejected"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            (
                r["row"].as_u64().unwrap(),
                r["field"].as_str().unwrap().to_owned(),
            )
        })
        .collect();
    assert_eq!(
        rejected,
        [
            (2, "line".to_owned()),
            (3, "passengers".to_owned()),
            (4, "date".to_owned()),
            (5, "passengers".to_owned())
        ]
    );
    assert!(v["rejected"][0]["reason"]
        .as_str()
        .unwrap()
        .contains("unknown line 6"));
    // The good first row was not stored either.
    assert_eq!(counts(&srv).await["boardings"].as_u64(), Some(16));

    let (status, _, v) = srv
        .post(
            "/v1/observations/weather",
            &json!({"rows": [{"date": "2014-10-26", "weather_day": "volcanic ash", "weather_night": "sunny",
                "temp_high_c": 20.0, "temp_low_c": 10.0, "wind_force_day": 3, "wind_force_night": 3}]}),
        )
        .await;
    assert_eq!(status, 422, "{v}");
    assert_eq!(v["rejected"][0]["field"], "weather_day");
    let (status, _, v) = srv
        .post("/v1/observations/weather", &weather(&["2014-10-26"]))
        .await;
    assert_eq!(status, 200, "{v}");
    assert_eq!(counts(&srv).await["weather"].as_u64(), Some(1));

    // A bus's measured load is stored with the bus and the hour.
    let mut req = plan_request("bus-7", 600.0, 0.8);
    req["observed_plf"] = json!(0.42);
    let (status, _, v) = srv.post("/v1/plan", &req).await;
    assert_eq!(status, 200, "{v}");
    let loads = loop {
        let loads = srv.state.store.bus_loads(Some("bus-7"), 10).await.unwrap();
        if !loads.is_empty() {
            break loads;
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    };
    assert_eq!(
        (loads[0].date.as_str(), loads[0].hour, loads[0].observed_plf),
        ("2014-11-03", 8, 0.42)
    );
    srv.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_retrain_changes_the_model_version_of_later_plans_and_a_worse_challenger_is_not_promoted()
{
    let db = ems_store::scratch::ScratchDatabase::sqlite();
    let on_db = || ems_cloud::Config {
        database_url: db.url.clone(),
        ..config()
    };
    let srv = start(on_db()).await;
    let req = {
        let mut r = plan_request("bus-1", 0.0, 0.8);
        r["trip_start"] = json!("2014-10-27T08:00:00+08:00");
        r
    };
    let (status, _, v) = srv.post("/v1/plan", &req).await;
    assert_eq!(status, 200, "{v}");
    let v1 = v["model_version"].as_u64().unwrap();

    let days = days_after_train_to(5);
    let refs: Vec<&str> = days.iter().map(String::as_str).collect();
    assert_eq!(
        srv.post("/v1/observations/weather", &weather(&refs))
            .await
            .0,
        200
    );
    for d in &days {
        let (status, _, v) = srv
            .post("/v1/observations/boardings", &boardings(d, 0..=23))
            .await;
        assert_eq!(status, 200, "{v}");
    }

    // A constructed worse challenger: the hourly-average learner against the GBDT.
    let mut events = srv.state.events.subscribe();
    let (status, _, r) = srv
        .post("/v1/models/retrain", &json!({"plf_kind": "average"}))
        .await;
    assert_eq!(status, 200, "{r}");
    assert_eq!(
        (r["trained"].as_bool(), r["promoted"].as_bool()),
        (Some(true), Some(false)),
        "{r}"
    );
    assert!(r["challenger_rmse_pp"].as_f64().unwrap() > r["champion_rmse_pp"].as_f64().unwrap());
    assert_eq!(r["active_version"].as_u64(), Some(v1));
    // The dashboard's stream hears of it (plans issued meanwhile are other events).
    let retrained = loop {
        let n = events.try_recv().expect("a model_retrained event");
        if let ems_cloud::events::Event::ModelRetrained { .. } = n.event {
            break n.event.clone();
        }
    };
    assert_eq!(
        retrained,
        ems_cloud::events::Event::ModelRetrained {
            candidate_version: r["candidate_version"].as_u64().unwrap(),
            promoted: false,
            active_version: v1,
            challenger_rmse_pp: r["challenger_rmse_pp"].as_f64().unwrap(),
            champion_rmse_pp: r["champion_rmse_pp"].as_f64().unwrap(),
            reason: r["reason"].as_str().unwrap().to_owned(),
        }
    );
    let (_, models) = srv.get("/v1/models").await;
    let rejected = models["models"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["version"] == r["candidate_version"])
        .unwrap()
        .clone();
    assert_eq!(rejected["active"], json!(false));
    assert!(
        rejected["metrics"]["challenger_rmse_pp"].is_number(),
        "{rejected}"
    );
    assert!(
        rejected["metrics"]["champion_rmse_pp"].is_number(),
        "{rejected}"
    );
    let (_, _, v) = srv.post("/v1/plan", &req).await;
    assert_eq!(
        v["model_version"].as_u64(),
        Some(v1),
        "a rejected candidate is not used"
    );

    // The service's own learner on the new days: promoted, and plans follow.
    let (status, _, r) = srv.post("/v1/models/retrain", &json!({})).await;
    assert_eq!(status, 200, "{r}");
    assert_eq!(r["promoted"].as_bool(), Some(true), "{r}");
    let v2 = r["active_version"].as_u64().unwrap();
    assert_ne!(v2, v1);
    let (_, _, v) = srv.post("/v1/plan", &req).await;
    assert_eq!(v["model_version"].as_u64(), Some(v2), "{v}");
    assert_eq!(
        predict(&srv, "2014-10-27T08:00:00+08:00").await["model_version"].as_u64(),
        Some(v2)
    );
    // Nothing new since: a retrain does not train.
    let (_, _, r) = srv.post("/v1/models/retrain", &json!({})).await;
    assert_eq!(r["trained"].as_bool(), Some(false), "{r}");
    let c = counts(&srv).await;
    assert_eq!(
        (c["retrains"].as_u64(), c["promoted"].as_u64()),
        (Some(2), Some(1))
    );
    srv.stop().await.unwrap();

    // A restart on the same store keeps the promoted model (and what it learnt).
    let again = start(on_db()).await;
    let (_, _, v) = again.post("/v1/plan", &req).await;
    assert_eq!(v["model_version"].as_u64(), Some(v2), "{v}");
    again.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_served_prediction_never_uses_its_own_hours_observation() {
    // The nowcast forced on, so that observations of the day do move later predictions.
    let srv = start(ems_cloud::Config {
        nowcast_shrink: Some(0.8),
        ..config()
    })
    .await;
    let day = "2014-10-25";
    assert_eq!(
        srv.post("/v1/observations/weather", &weather(&[day]))
            .await
            .0,
        200
    );
    assert_eq!(
        srv.post("/v1/observations/boardings", &boardings(day, 6..=9))
            .await
            .0,
        200
    );
    let at10 = format!("{day}T10:30:00+08:00");
    let at11 = format!("{day}T11:30:00+08:00");
    let before10 = predict(&srv, &at10).await;
    let before11 = predict(&srv, &at11).await;
    assert_eq!(
        before10["predictions"][0]["plf_source"], "nowcast",
        "{before10}"
    );

    // Hour 10's own count, far from anything predicted (twice the truth).
    let truth = plf::synthetic_dataset()
        .boardings()
        .get(date(day), 10)
        .unwrap();
    let row = json!({"line": 11, "date": day, "hour": 10, "passengers": truth * 2});
    assert_eq!(srv.post("/v1/observations/boardings", &row).await.0, 200);
    let after10 = predict(&srv, &at10).await;
    let after11 = predict(&srv, &at11).await;
    assert_eq!(
        after10["predictions"][0]["plf"], before10["predictions"][0]["plf"],
        "hour 10's prediction moved when hour 10 was observed"
    );
    // The test has teeth: the same observation does move the next hour's nowcast.
    assert_ne!(
        after11["predictions"][0]["plf"],
        before11["predictions"][0]["plf"]
    );

    // Nor does a retrain learn the day in progress (it is not complete).
    let (_, _, r) = srv.post("/v1/models/retrain", &json!({})).await;
    assert_eq!(r["trained"].as_bool(), Some(false), "{r}");
    assert_eq!(
        predict(&srv, &at10).await["predictions"][0]["plf"],
        before10["predictions"][0]["plf"]
    );
    srv.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unregistered_model_version_is_a_404_naming_the_field_that_asked_for_it() {
    let srv = start(config()).await;
    let (status, _, v) = srv.post("/v1/models/999/activate", &json!({})).await;
    assert_eq!(status, 404, "{v}");
    assert_eq!(
        (v["error"]["code"].as_str(), v["error"]["field"].as_str()),
        (Some("unknown_model"), Some("version"))
    );
    let (status, _, v) = srv
        .post(
            "/v1/predict",
            &json!({"route_id": "synthetic-1", "times": ["2014-10-27T08:00:00+08:00"], "model_version": 999}),
        )
        .await;
    assert_eq!(status, 404, "{v}");
    assert_eq!(
        (v["error"]["code"].as_str(), v["error"]["field"].as_str()),
        (Some("unknown_model"), Some("model_version"))
    );
    srv.stop().await.unwrap();
}
