//! `ems-lab reproduce` prints the figures the first version of the project printed, to 1e-9:
//! the fixtures in `tests/fixtures/` were written by that version's binary (before the
//! planning pipeline and the trip loop were written once for the cloud, the bus and the
//! simulator) with the commands below. Every number of the fixture must come out again; the
//! output may carry fields the fixture does not have.
//!
//! One deliberate change since: a plan on the wire carries only the samples the controller
//! reads, at whole watts (issue 11: a plan the size of what the bus uses). The proposed
//! strategy follows the wire plan, so its figures moved by ~1e-6 of the trip cost; they are
//! held to [`PROPOSED_TOLERANCE`] (the 0.05 % the change was allowed), every other figure
//! still to 1e-9.

use std::path::PathBuf;
use std::process::Command;

use serde_json::Value;

fn fixture(name: &str) -> Value {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

fn reproduce(args: &[&str]) -> Value {
    let out = Command::new(env!("CARGO_BIN_EXE_ems-lab"))
        .arg("reproduce")
        .args(args)
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is one JSON object")
}

/// Tolerance of the proposed strategy's figures (relative, absolute below 1): 0.05 %.
const PROPOSED_TOLERANCE: f64 = 5e-4;

/// Every leaf of `pinned` is in `got`, numbers equal to 1e-9 (relative, absolute below 1),
/// the proposed strategy's to [`PROPOSED_TOLERANCE`].
fn assert_pinned(got: &Value, pinned: &Value, path: &str) {
    match (got, pinned) {
        (Value::Object(g), Value::Object(p)) => {
            for (k, pv) in p {
                let gv = g
                    .get(k)
                    .unwrap_or_else(|| panic!("{path}.{k} is missing from the output"));
                assert_pinned(gv, pv, &format!("{path}.{k}"));
            }
        }
        (Value::Array(g), Value::Array(p)) => {
            assert_eq!(g.len(), p.len(), "{path}: length");
            for (i, (gv, pv)) in g.iter().zip(p).enumerate() {
                assert_pinned(gv, pv, &format!("{path}[{i}]"));
            }
        }
        (Value::Number(g), Value::Number(p)) => {
            let (g, p) = (g.as_f64().unwrap(), p.as_f64().unwrap());
            let tol = if path.contains(".strategies.proposed.") {
                PROPOSED_TOLERANCE
            } else {
                1e-9
            };
            assert!(
                (g - p).abs() <= tol * p.abs().max(1.0),
                "{path}: {g} differs from the pinned {p}"
            );
        }
        (g, p) => assert_eq!(g, p, "{path}"),
    }
}

#[test]
fn the_synthetic_reproduction_prints_the_pinned_figures() {
    // Pinned with: ems-lab reproduce --json
    let got = reproduce(&[]);
    assert_pinned(&got, &fixture("reproduce_synthetic.json"), "");
}

#[test]
#[ignore = "needs EMS_DATA_DIR"]
fn the_real_data_reproduction_prints_the_pinned_figures() {
    // Pinned with: ems-lab reproduce --cycle $EMS_DATA_DIR/china_bus_cycle.csv
    //   --data-dir $EMS_DATA_DIR --date 2014-12-08 --hours 8,12 --json
    let dir = std::env::var("EMS_DATA_DIR")
        .expect("this test reads the real data: set EMS_DATA_DIR (e.g. ../shared/data)");
    let cycle = format!("{dir}/china_bus_cycle.csv");
    let got = reproduce(&[
        "--cycle",
        &cycle,
        "--data-dir",
        &dir,
        "--date",
        "2014-12-08",
        "--hours",
        "8,12",
    ]);
    let mut pinned = fixture("reproduce_china_2014-12-08.json");
    // Where the data was read from is not a figure.
    if let Some(src) = pinned.get_mut("plf_source").and_then(Value::as_object_mut) {
        src.remove("data_dir");
    }
    assert_pinned(&got, &pinned, "");
}
