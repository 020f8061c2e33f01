//! `ems-lab demo`: the whole loop (cloud service + fleet over HTTP + comparison) in one command.

use std::process::Command;

#[test]
fn demo_runs_end_to_end_and_writes_plots() {
    let out_dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_ems-lab"))
        .args([
            "demo",
            "--json",
            "--buses",
            "2",
            "--time-scale",
            "500",
            "--out",
        ])
        .arg(out_dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("one JSON object on stdout");
    let fleet = &v["fleet"];
    assert_eq!(fleet["buses"], 2);
    assert!(fleet["plans"].as_u64().unwrap() >= 2 * 20, "{fleet}");
    for k in ["timeout", "connect", "http_4xx", "http_5xx", "rejected_503"] {
        assert_eq!(fleet["errors"][k], 0, "{k}: {fleet}");
    }
    assert!(fleet["soc_sc_min"].as_f64().unwrap() >= 0.5 - 1e-9);
    let cmp = v["comparison"].as_array().unwrap();
    assert_eq!(cmp.len(), 2);
    for c in cmp {
        let s = &c["strategies"];
        assert!(
            s["proposed"]["vs_optimal_pct"].as_f64().unwrap() < 1.0,
            "{c}"
        );
        assert!(
            s["rule_based"]["cost_usd"].as_f64().unwrap()
                > s["proposed"]["cost_usd"].as_f64().unwrap(),
            "{c}"
        );
    }
    // the peak trip carries more passengers than the off-peak one
    assert!(cmp[0]["true_plf"].as_f64().unwrap() > cmp[1]["true_plf"].as_f64().unwrap());
    for p in v["plots"].as_array().unwrap() {
        let text = std::fs::read_to_string(p.as_str().unwrap()).unwrap();
        assert!(
            text.starts_with("<svg") || text.contains("<svg"),
            "{p} is not an SVG"
        );
    }
}

#[test]
fn demo_help_lists_every_option() {
    let out = Command::new(env!("CARGO_BIN_EXE_ems-lab"))
        .args(["demo", "--help"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let help = String::from_utf8_lossy(&out.stdout);
    for opt in [
        "--data-dir",
        "--line",
        "--cycle",
        "--date",
        "--peak-hour",
        "--offpeak-hour",
        "--buses",
        "--time-scale",
        "--out",
        "--json",
    ] {
        assert!(help.contains(opt), "{opt} missing from demo --help");
    }
}

#[test]
fn demo_rejects_bad_options_with_one_line() {
    let out = Command::new(env!("CARGO_BIN_EXE_ems-lab"))
        .args(["demo", "--time-scale", "0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--time-scale"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}
