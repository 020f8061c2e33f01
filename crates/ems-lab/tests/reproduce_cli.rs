//! `ems-lab reproduce` and `ems-lab bench` driven as a user would.

use std::process::Command;

fn ems_lab() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ems-lab"))
}

/// A short synthetic-like cycle written to a temp file (keeps the test fast); the file goes
/// when the returned guard is dropped.
fn short_cycle() -> tempfile::TempPath {
    let file = tempfile::Builder::new().suffix(".csv").tempfile().unwrap();
    let path = file.into_temp_path();
    let mut s = String::from("time_s,speed_mps\n");
    for t in 0..=240 {
        // two stop-and-go legs: accelerate, cruise, brake, stand
        let p = t % 120;
        let v = match p {
            0..=9 => 0.0,
            10..=24 => (p - 10) as f64 * 0.7,
            25..=79 => 10.5,
            80..=94 => 10.5 - (p - 80) as f64 * 0.7,
            _ => 0.0,
        };
        s.push_str(&format!("{t},{v}\n"));
    }
    std::fs::write(&path, s).unwrap();
    path
}

#[test]
fn reproduce_json_has_the_documented_shape() {
    let cycle = short_cycle();
    let out = ems_lab()
        .args([
            "reproduce",
            "--json",
            "--true-plf",
            "0.9",
            "--predicted-plf",
            "0.8",
            "--cycle",
        ])
        .arg(&cycle)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("stdout is one JSON object");
    assert_eq!(v["cycle"]["steps"], 240);
    assert_eq!(v["rules"].as_array().unwrap().len(), 6);
    assert!(v["loading_effect"]["extra_cost_pct"].is_f64());
    assert!(v["aging_effect"]["cost_planned_at_zero_soh_usd"].is_f64());
    let c = &v["comparison"][0];
    assert_eq!(c["true_plf"], 0.9);
    for s in ["proposed", "rule_based", "optimal_dp", "battery_only"] {
        let st = &c["strategies"][s];
        for k in [
            "cost_usd",
            "aging_usd",
            "electric_usd",
            "penalty_usd",
            "end_soc_sc",
            "peak_c_rate",
            "vs_optimal_pct",
        ] {
            assert!(st[k].is_f64(), "{s}.{k} missing: {st}");
        }
    }
    assert_eq!(c["strategies"]["optimal_dp"]["vs_optimal_pct"], 0.0);
}

#[test]
fn bad_input_gives_a_one_line_error_and_non_zero_exit() {
    let out = ems_lab()
        .args(["reproduce", "--true-plf", "1.5", "--predicted-plf", "0.8"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--true-plf") && err.contains("[0, 1]"),
        "{err}"
    );
    let out = ems_lab()
        .args(["reproduce", "--true-plf", "0.5"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("pairs"));
    let out = ems_lab()
        .args(["reproduce", "--cycle", "/nonexistent/cycle.csv"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/cycle.csv"));
}

#[test]
#[ignore = "needs EMS_DATA_DIR"]
fn reproduce_takes_plf_from_the_data_directory() {
    let dir = std::env::var("EMS_DATA_DIR")
        .expect("this test reads the real data: set EMS_DATA_DIR (e.g. ../shared/data)");
    let cycle = short_cycle();
    let out = ems_lab()
        .args([
            "reproduce",
            "--json",
            "--data-dir",
            &dir,
            "--date",
            "2014-12-08",
            "--hours",
            "8,12",
            "--cycle",
        ])
        .arg(&cycle)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let cmp = v["comparison"].as_array().unwrap();
    assert_eq!(cmp.len(), 2);
    // 08:00 on a Monday is the peak, 12:00 is not.
    assert!(cmp[0]["true_plf"].as_f64().unwrap() > cmp[1]["true_plf"].as_f64().unwrap());
    assert_eq!(v["plf_source"]["date"], "2014-12-08");
}

#[test]
fn bench_prints_json() {
    let out = ems_lab()
        .args(["bench", "--json", "--repeats", "1", "--steps", "300"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let cases = v["dp"].as_array().unwrap();
    assert!(cases.len() >= 2);
    assert_eq!(cases[0]["states"], 551);
    assert_eq!(cases[0]["controls"], 201);
    assert!(cases[0]["median_ms"].as_f64().unwrap() > 0.0);
    assert!(v["rollout"]["median_ms"].as_f64().unwrap() > 0.0);
    assert!(
        v["planning"]["diff_pct"].as_f64().unwrap().abs() < 1.0,
        "{}",
        v["planning"]
    );
}
