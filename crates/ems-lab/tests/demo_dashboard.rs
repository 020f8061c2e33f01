//! `ems-lab demo` prints the dashboard's URL while its fleet runs, and does not wait for Enter
//! when stdin is not a terminal (a script or CI would hang).

use std::process::{Command, Stdio};

#[test]
fn demo_prints_the_dashboard_url_and_does_not_wait_without_a_terminal() {
    let out_dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_ems-lab"))
        .args(["demo", "--buses", "1", "--time-scale", "500", "--out"])
        .arg(out_dir.path())
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let line = stderr
        .lines()
        .find(|l| l.contains("dashboard: http://127.0.0.1:"))
        .unwrap_or_else(|| panic!("no dashboard URL in:\n{stderr}"));
    assert!(line.contains("viewer token demo-"), "{line}");
    assert!(
        !stderr.contains("press Enter"),
        "asked for Enter without a terminal:\n{stderr}"
    );
}
