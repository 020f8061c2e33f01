//! Tests on the real shared data, found through `EMS_DATA_DIR` (`.ci/run` sets it to
//! ../shared/data). They are `#[ignore]`d so that a plain `cargo test` does not need the data;
//! run them with `EMS_DATA_DIR=../shared/data cargo test -p plf -- --include-ignored`. Run
//! without `EMS_DATA_DIR`, they fail: a test that passes without its input proves nothing.

use std::path::PathBuf;

use chrono::NaiveDate;
use plf::eval::{evaluate, EvalConfig};
use plf::{Dataset, DropReason};

/// The data directory; panics (fails the test) when `EMS_DATA_DIR` is unset or empty.
fn data_dir() -> PathBuf {
    match std::env::var_os("EMS_DATA_DIR") {
        Some(d) if !d.is_empty() => PathBuf::from(d),
        _ => panic!("EMS_DATA_DIR is not set: point it at the shared data folder to run this test"),
    }
}

fn d(y: i32, m: u32, day: u32) -> NaiveDate {
    NaiveDate::from_ymd_opt(y, m, day).unwrap()
}

#[test]
#[ignore = "needs EMS_DATA_DIR"]
fn real_files_load_and_the_known_outages_are_dropped() {
    let dir = data_dir();
    for line in [11, 6] {
        let data = Dataset::load_dir(&dir, line).unwrap();
        let r = plf::clean::clean(data.boardings(), None, &plf::CleaningParams::default()).unwrap();
        let dropped: Vec<NaiveDate> = r.dropped.iter().map(|x| x.date).collect();
        // README: 08-11/12 have no rows, 08-13, 08-15 and 08-18 are outages; 131 days remain.
        assert_eq!(
            dropped,
            vec![
                d(2014, 8, 11),
                d(2014, 8, 12),
                d(2014, 8, 13),
                d(2014, 8, 15),
                d(2014, 8, 18)
            ],
            "line {line}"
        );
        assert_eq!(r.kept.len(), 131, "line {line}");
        assert_eq!(r.dropped[0].reason, DropReason::NoRows);
    }
    let data = Dataset::load_dir(&dir, 11).unwrap();
    assert_eq!(data.boardings().len(), 2116);
    assert_eq!(data.boardings().get(d(2014, 9, 3), 8), Some(6215));
}

#[test]
#[ignore = "needs EMS_DATA_DIR"]
fn real_data_meets_the_done_when_criteria() {
    let dir = data_dir();
    let data = Dataset::load_dir(&dir, 11).unwrap();
    let cfg = EvalConfig::default_for(&data, false).unwrap();
    assert_eq!(cfg.train_to, d(2014, 12, 7));
    assert_eq!(
        (cfg.test_from, cfg.test_to),
        (d(2014, 12, 8), d(2014, 12, 14))
    );
    let e = evaluate(&data, &cfg, &mut |_| {}).unwrap();
    assert_eq!(e.p_ref, 6215.0);
    assert_eq!(e.test_rows, 7 * 16);
    let names: Vec<&str> = e.models.iter().map(|m| m.name.as_str()).collect();
    assert_eq!(names, vec!["tree", "gbdt", "nn", "average"]);
    let total = |n: &str| e.model(n).unwrap().rmse_total;
    for m in &e.models {
        eprintln!(
            "{:8} total {:.3} pp, variance {:.3}, fit {:.0} ms",
            m.name, m.rmse_total, m.rmse_variance, m.fit_ms
        );
        assert_eq!(m.rmse_by_day.len(), 7);
    }
    assert!(total("gbdt") < total("average"));
    assert!(total("tree") < total("average"));
    assert!(total("gbdt") < 4.80, "better than the paper's GBDT");
    // Impurity importance (Fig. 21): what the data gives is time-of-day, holiday, then the
    // daily high temperature just ahead of day-of-week (temperature tracks the season).
    let ranked: Vec<&str> = e
        .ranked_features()
        .iter()
        .map(|f| f.feature.as_str())
        .collect();
    eprintln!("GBDT impurity importance ranking: {ranked:?}");
    assert_eq!(&ranked[..2], &["time_of_day", "holiday"]);
    assert!(ranked[..4].contains(&"day_of_week"));
    let top3: f64 = e
        .ranked_features()
        .iter()
        .take(3)
        .map(|f| f.importance)
        .sum();
    assert!(top3 > 0.9, "the top three carry more than 90 % (Fig. 21b)");
    // Permutation importance on held-out CV days: the paper's three lead.
    let perm: Vec<&str> = e
        .ranked_permutation()
        .iter()
        .take(3)
        .map(|f| f.feature.as_str())
        .collect();
    eprintln!("GBDT permutation importance top three: {perm:?}");
    let mut sorted = perm.clone();
    sorted.sort_unstable();
    assert_eq!(sorted, vec!["day_of_week", "holiday", "time_of_day"]);
    assert!(!e.learning_curve.is_empty());
}

#[test]
#[ignore = "needs EMS_DATA_DIR"]
fn real_data_scenario_for_the_paper_hours() {
    let dir = data_dir();
    let data = Dataset::load_dir(&dir, 11).unwrap();
    let r = plf::peak_offpeak(&data, d(2014, 12, 8), &[8, 12]).unwrap();
    eprintln!("{r:?}");
    assert!(r[0].true_plf > r[1].true_plf);
    for h in &r {
        assert!((h.true_plf - h.predicted_plf).abs() < 0.1, "{h:?}");
    }
}
