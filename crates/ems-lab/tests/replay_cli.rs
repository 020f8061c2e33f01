//! `ems-lab replay` against a cloud started here: on a data directory written from the
//! synthetic history (SQLite and PostgreSQL stores, `postgres_*` ignored without
//! `EMS_TEST_DATABASE_URL`), and on the real data of the README (`--train-to 2014-12-07`,
//! replay of 2014-12-08..14; ignored without `EMS_DATA_DIR`).

use std::path::{Path, PathBuf};
use std::process::Command;

use ems_store::scratch::ScratchDatabase;
use serde_json::Value;

/// Writes the synthetic history in the shared data folder's layout (up to `to`).
fn write_synthetic(dir: &Path, to: chrono::NaiveDate) {
    use chrono::Datelike;
    let data = plf::synthetic_dataset();
    let mut b = String::from("date,hour,passengers\n");
    for r in data.boardings().iter().filter(|r| r.date <= to) {
        b.push_str(&format!("{},{},{}\n", r.date, r.hour, r.passengers));
    }
    std::fs::write(dir.join(plf::Dataset::boardings_file_name(data.line)), b).unwrap();
    let mut w = String::from(
        "date,weather_day_en,weather_night_en,temp_high_c,temp_low_c,wind_force_max_day,wind_force_max_night\n",
    );
    let mut c = String::from("date,weekday,iso_weekday,day_type,is_workday,note\n");
    for (d, x) in data.weather().iter().filter(|(d, _)| *d <= to) {
        w.push_str(&format!(
            "{d},{},{},{},{},{},{}\n",
            x.weather_day.english(),
            x.weather_night.english(),
            x.temp_high_c,
            x.temp_low_c,
            x.wind_force_day,
            x.wind_force_night
        ));
        let t = data.calendar().get(d).unwrap();
        let name = serde_json::to_value(t).unwrap();
        c.push_str(&format!(
            "{d},{},{},{},{},\n",
            d.format("%a"),
            d.weekday().number_from_monday(),
            name.as_str().unwrap(),
            u8::from(t.is_workday())
        ));
    }
    std::fs::write(dir.join(plf::Dataset::WEATHER_FILE), w).unwrap();
    std::fs::write(dir.join(plf::Dataset::CALENDAR_FILE), c).unwrap();
}

/// Starts ems-cloud on `data_dir` trained to `train_to` with the store at `url`, runs the
/// replay of `from..=to` against it and returns the JSON report.
async fn replay(data_dir: PathBuf, url: String, train_to: &str, from: &str, to: &str) -> Value {
    let config = ems_cloud::Config {
        bind: "127.0.0.1:0".parse().unwrap(),
        data_dir: Some(data_dir.clone()),
        train_to: Some(train_to.parse().unwrap()),
        retrain_every_s: 0,
        database_url: url,
        soc_sc_points: 111,
        control_levels: 41,
        workers: 1,
        ..ems_cloud::Config::default()
    };
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(ems_cloud::serve(config, listener, async move {
        let _ = rx.await;
    }));
    // Ready once the model is trained (polled: training time is the machine's).
    #[allow(deprecated)]
    let _ = rustls::crypto::ring::default_provider().install_default();
    let client = reqwest::Client::new();
    loop {
        if let Ok(r) = client.get(format!("http://{addr}/readyz")).send().await {
            if r.status() == 200 {
                break;
            }
        }
        assert!(!server.is_finished(), "the server stopped");
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
    let (from, to) = (from.to_owned(), to.to_owned());
    let out = tokio::task::spawn_blocking(move || {
        Command::new(env!("CARGO_BIN_EXE_ems-lab"))
            .args([
                "replay",
                "--json",
                "--server",
                &format!("http://{addr}"),
                "--from",
                &from,
                "--to",
                &to,
            ])
            .arg("--data-dir")
            .arg(&data_dir)
            .output()
            .unwrap()
    })
    .await
    .unwrap();
    let _ = tx.send(());
    server.await.unwrap().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON report on stdout")
}

fn check_synthetic(v: &Value) {
    assert_eq!(v["days"].as_array().unwrap().len(), 3, "{v}");
    assert_eq!(v["hours"], 48, "{v}");
    assert_eq!(v["boardings_posted"], v["boardings_stored"], "{v}");
    assert_eq!(v["observations_posted"], v["observations_stored"], "{v}");
    assert_eq!(v["weather_posted"], 3, "{v}");
    assert!(v["retrains"].as_u64().unwrap() >= 1, "{v}");
    for k in ["rmse_served_pp", "rmse_static_pp"] {
        let x = v[k].as_f64().unwrap();
        assert!(x.is_finite() && x > 0.0 && x < 30.0, "{k}: {v}");
    }
    // The static model never changes: each version served came from the store's list.
    assert_eq!(v["model_versions"][0], v["static_model_version"], "{v}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sqlite_replay_of_three_synthetic_days() {
    replay_three_synthetic_days(&ScratchDatabase::sqlite()).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs EMS_TEST_DATABASE_URL"]
async fn postgres_replay_of_three_synthetic_days() {
    replay_three_synthetic_days(&ScratchDatabase::postgres().await).await;
}

/// Three synthetic days replayed against the cloud on `db`, checked by [`check_synthetic`].
async fn replay_three_synthetic_days(db: &ScratchDatabase) {
    let dir = tempfile::tempdir().unwrap();
    write_synthetic(dir.path(), "2014-10-31".parse().unwrap());
    let v = replay(
        dir.path().to_owned(),
        db.url.clone(),
        "2014-10-24",
        "2014-10-25",
        "2014-10-27",
    )
    .await;
    check_synthetic(&v);
}

/// The README's figures: the cloud trained to 2014-12-07, the week after replayed.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs EMS_DATA_DIR"]
async fn real_data_replay_of_the_week_after_training() {
    let dir = match std::env::var_os("EMS_DATA_DIR") {
        Some(d) if !d.is_empty() => PathBuf::from(d),
        _ => panic!("this test reads the real data: set EMS_DATA_DIR (e.g. ../shared/data)"),
    };
    let db = ScratchDatabase::sqlite();
    let v = replay(
        dir,
        db.url.clone(),
        "2014-12-07",
        "2014-12-08",
        "2014-12-14",
    )
    .await;
    println!("{}", serde_json::to_string_pretty(&v).unwrap());
    assert_eq!(v["hours"], 7 * 16, "{v}");
    assert_eq!(v["observations_posted"], v["observations_stored"], "{v}");
    assert!(v["retrains"].as_u64().unwrap() >= 1, "{v}");
    let (served, fixed) = (
        v["rmse_served_pp"].as_f64().unwrap(),
        v["rmse_static_pp"].as_f64().unwrap(),
    );
    assert!(
        served <= fixed + 0.15,
        "served {served} pp vs static {fixed} pp"
    );
}
