//! Cleaning, normalisation, the synthetic history, persistence, determinism and the scenario
//! function, on the embedded synthetic data (no files needed).

use chrono::{Datelike, NaiveDate};
use plf::eval::{evaluate, EvalConfig};
use plf::models::{GbdtParams, ModelKind, ModelParams, Regressor};
use plf::synth::{generate, SynthParams};
use plf::{
    clean::clean, Boardings, CleaningParams, DropReason, PersistError, PlfError, PlfScale,
    Predictor, Prepared,
};

fn d(y: i32, m: u32, day: u32) -> NaiveDate {
    NaiveDate::from_ymd_opt(y, m, day).unwrap()
}

fn full_day(b: &mut Boardings, date: NaiveDate, per_hour: u32) {
    for h in 6..=21 {
        b.insert(date, h, per_hour);
    }
}

#[test]
fn cleaning_drops_outage_days_and_reports_them_by_date() {
    let mut b = Boardings::new();
    for day in 1..=10 {
        full_day(&mut b, d(2014, 8, day), 1000);
    }
    // Aug 3: missing hour 12. Aug 5: 10 % of a normal total. Aug 7: no rows at all.
    b.remove(d(2014, 8, 3), 12);
    full_day(&mut b, d(2014, 8, 5), 100);
    for h in 6..=21 {
        b.remove(d(2014, 8, 7), h);
    }
    // A row outside service hours is ignored, not a reason to drop.
    b.insert(d(2014, 8, 9), 23, 5);
    let r = clean(&b, None, &CleaningParams::default()).unwrap();
    let dropped: Vec<(NaiveDate, DropReason)> = r
        .dropped
        .iter()
        .map(|x| (x.date, x.reason.clone()))
        .collect();
    assert_eq!(
        dropped,
        vec![
            (d(2014, 8, 3), DropReason::MissingHours { hours: vec![12] }),
            (
                d(2014, 8, 5),
                DropReason::LowTotal {
                    total_passengers: 1600,
                    threshold_passengers: 3200.0
                }
            ),
            (d(2014, 8, 7), DropReason::NoRows),
        ]
    );
    assert_eq!(r.kept.len(), 7);
    assert!(!r.is_kept(d(2014, 8, 5)) && r.is_kept(d(2014, 8, 9)));
    assert_eq!(r.rows_outside_service_hours, 1);
    assert_eq!(r.median_daily_total, 16_000.0);
}

#[test]
fn the_outage_median_comes_from_the_reference_days_only() {
    let mut b = Boardings::new();
    for day in 1..=4 {
        full_day(&mut b, d(2014, 8, day), 100);
    }
    for day in 5..=8 {
        full_day(&mut b, d(2014, 8, day), 1000);
    }
    // Reference = the quiet first four days: nothing is an outage.
    let r = clean(&b, Some(d(2014, 8, 4)), &CleaningParams::default()).unwrap();
    assert!(r.dropped.is_empty());
    // Reference = all days: median 8800, the quiet days (1600) fall below 20 %.
    let r = clean(&b, None, &CleaningParams::default()).unwrap();
    assert_eq!(r.dropped.len(), 4);
}

#[test]
fn plf_is_count_over_training_max_clipped() {
    let s = PlfScale::fit([10, 6215, 3000]).unwrap();
    assert_eq!(s.p_ref_passengers_per_hour, 6215.0);
    assert_eq!(s.to_plf(6215), 1.0);
    assert!((s.to_plf(3107) - 3107.0 / 6215.0).abs() < 1e-15);
    assert_eq!(s.to_plf(7000), 1.0, "test counts above P_ref clip to 1");
    assert!(matches!(
        PlfScale::fit([0, 0]),
        Err(PlfError::ZeroReference)
    ));
    assert!(matches!(PlfScale::fit([]), Err(PlfError::ZeroReference)));
}

#[test]
fn p_ref_is_fitted_on_training_days_only() {
    let data = plf::synthetic_dataset();
    let cfg = EvalConfig::default_for(&data, true).unwrap();
    let prep = Prepared::new(
        &data,
        cfg.train_to,
        Some((cfg.test_from, cfg.test_to)),
        &CleaningParams::default(),
    )
    .unwrap();
    let train_max = prep
        .train
        .samples
        .iter()
        .map(|s| data.boardings().get(s.date, s.hour).unwrap())
        .max()
        .unwrap();
    assert_eq!(prep.scale.p_ref_passengers_per_hour, f64::from(train_max));
    assert!(prep.train.samples.iter().all(|s| s.date <= cfg.train_to));
    assert!(prep
        .test
        .samples
        .iter()
        .all(|s| s.date >= cfg.test_from && s.date <= cfg.test_to));
    assert!(prep.train.samples.iter().any(|s| s.plf == 1.0));
}

#[test]
fn synthetic_history_has_the_real_shape() {
    let data = generate(&SynthParams::default());
    assert_eq!(data, generate(&SynthParams::default()), "deterministic");
    assert_ne!(
        data,
        generate(&SynthParams {
            seed: 1,
            ..SynthParams::default()
        })
    );
    let b = data.boardings();
    assert!(b.dates().len() >= 130);
    let cal = data.calendar();
    let mut work = [0.0f64; 24];
    let mut rest = [0.0f64; 24];
    let (mut work_total, mut rest_total, mut nw, mut nr) = (0.0, 0.0, 0.0, 0.0);
    let report = clean(b, None, &CleaningParams::default()).unwrap();
    for date in &report.kept {
        let is_work = cal.get(*date).unwrap().is_workday();
        let mut total = 0.0;
        for (h, c) in b.day(*date) {
            let v = f64::from(c);
            total += v;
            if is_work {
                work[h as usize] += v;
            } else {
                rest[h as usize] += v;
            }
        }
        if is_work {
            work_total += total;
            nw += 1.0;
        } else {
            rest_total += total;
            nr += 1.0;
        }
    }
    let argmax = |v: &[f64; 24]| (0..24).max_by(|&a, &b| v[a].total_cmp(&v[b])).unwrap();
    assert_eq!(argmax(&work), 8, "weekday peak at 08:00");
    let evening = (15..24)
        .max_by(|&a, &b| work[a].total_cmp(&work[b]))
        .unwrap();
    assert!(
        evening == 17 || evening == 18,
        "second peak at 17-18:00, got {evening}"
    );
    assert_eq!(argmax(&rest), 9, "rest-day peak at 09:00");
    assert!(rest_total / nr < work_total / nw, "quieter rest days");
    // The injected outages are found by cleaning.
    assert_eq!(report.dropped.len(), 2);
    // National Day is a holiday, and its make-up Saturday a workday.
    assert_eq!(cal.get(d(2014, 10, 2)), Some(plf::DayType::Holiday));
    assert_eq!(cal.get(d(2014, 10, 11)), Some(plf::DayType::Workday));
    assert_eq!(d(2014, 10, 11).weekday(), chrono::Weekday::Sat);
}

#[test]
fn rain_lowers_synthetic_ridership() {
    let base = SynthParams {
        day_noise_sd: 0.0,
        hour_noise_sd: 0.0,
        ..SynthParams::default()
    };
    let dry = generate(&SynthParams {
        rain_loss_per_step: 0.0,
        ..base.clone()
    });
    let wet = generate(&base);
    let (mut dry_sum, mut wet_sum) = (0u64, 0u64);
    for (date, w) in wet.weather().iter() {
        if w.weather_day.code() >= 8 {
            for (h, c) in wet.boardings().day(date) {
                wet_sum += u64::from(c);
                dry_sum += u64::from(dry.boardings().get(date, h).unwrap());
            }
        }
    }
    assert!(wet_sum > 0 && wet_sum < dry_sum);
}

fn fast_params() -> ModelParams {
    let mut p = ModelParams::default();
    p.nn.epochs = 20;
    p
}

#[test]
fn every_model_round_trips_through_json_with_identical_predictions() {
    let data = plf::synthetic_dataset();
    let cfg = EvalConfig::default_for(&data, true).unwrap();
    let prep = Prepared::new(
        &data,
        cfg.train_to,
        Some((cfg.test_from, cfg.test_to)),
        &CleaningParams::default(),
    )
    .unwrap();
    for kind in ModelKind::ALL {
        let p =
            Predictor::from_prepared(data.line, cfg.train_to, &prep, kind, &fast_params()).unwrap();
        let back = Predictor::from_json(&p.to_json()).unwrap();
        assert_eq!(back, p, "{}", kind.name());
        for s in &prep.test.samples {
            assert_eq!(
                back.predict_row(&s.x).to_bits(),
                p.predict_row(&s.x).to_bits(),
                "{}",
                kind.name()
            );
        }
    }
}

#[test]
fn saved_files_load_and_wrong_versions_are_rejected() {
    let data = plf::synthetic_dataset();
    let p = Predictor::train(
        &data,
        d(2014, 12, 6),
        ModelKind::Gbdt,
        &ModelParams::default(),
        &CleaningParams::default(),
    )
    .unwrap();
    let dir = std::env::temp_dir().join(format!("plf-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("gbdt.json");
    p.save(&path).unwrap();
    let back = Predictor::load(&path).unwrap();
    let date = d(2014, 12, 10);
    assert_eq!(
        back.predict_in(&data, date, 8).unwrap(),
        p.predict_in(&data, date, 8).unwrap()
    );

    let mut v: serde_json::Value = serde_json::from_str(&p.to_json()).unwrap();
    v["format_version"] = serde_json::json!(999);
    assert!(matches!(
        Predictor::from_json(&v.to_string()),
        Err(PersistError::WrongVersion {
            found: 999,
            expected: 1
        })
    ));
    v.as_object_mut().unwrap().remove("format_version");
    assert!(matches!(
        Predictor::from_json(&v.to_string()),
        Err(PersistError::MissingVersion)
    ));
    assert!(matches!(
        Predictor::from_json("not json"),
        Err(PersistError::Json(_))
    ));
    assert!(matches!(
        Predictor::load(&dir.join("absent.json")),
        Err(PersistError::Io { .. })
    ));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn predictor_answers_for_a_date_and_hour_and_refuses_what_it_cannot_know() {
    let data = plf::synthetic_dataset();
    let p = Predictor::train(
        &data,
        d(2014, 12, 6),
        ModelKind::Gbdt,
        &ModelParams::default(),
        &CleaningParams::default(),
    )
    .unwrap();
    let peak = p.predict_in(&data, d(2014, 12, 8), 8).unwrap(); // a Monday
    let night = p.predict_in(&data, d(2014, 12, 8), 21).unwrap();
    assert!((0.0..=1.0).contains(&peak) && peak > night);
    assert!(matches!(
        p.predict_in(&data, d(2014, 12, 8), 3),
        Err(PlfError::HourOutsideService { hour: 3, .. })
    ));
    assert!(matches!(
        p.predict_in(&data, d(2015, 6, 1), 8),
        Err(PlfError::NoConditions { .. })
    ));
}

#[test]
fn evaluation_is_deterministic() {
    let data = plf::synthetic_dataset();
    let mut cfg = EvalConfig::default_for(&data, true).unwrap();
    cfg.params = fast_params();
    cfg.learning_curve.train_sizes = vec![200, 800];
    let a = evaluate(&data, &cfg, &mut |_| {}).unwrap();
    let b = evaluate(&data, &cfg, &mut |_| {}).unwrap();
    for (ma, mb) in a.models.iter().zip(&b.models) {
        assert_eq!(ma.rmse_by_day, mb.rmse_by_day);
        assert_eq!(ma.predictions, mb.predictions);
    }
    assert_eq!(a.feature_importance, b.feature_importance);
    assert_eq!(a.learning_curve, b.learning_curve);
    assert_eq!(a.test_rows, 8 * 16);
    assert_eq!(a.models.len(), 4);
}

#[test]
fn on_synthetic_data_the_trees_beat_the_average_and_time_of_day_leads() {
    let data = plf::synthetic_dataset();
    let mut cfg = EvalConfig::default_for(&data, true).unwrap();
    cfg.learning_curve.train_sizes = vec![];
    let e = evaluate(&data, &cfg, &mut |_| {}).unwrap();
    let avg = e.model("average").unwrap().rmse_total;
    assert!(e.model("gbdt").unwrap().rmse_total < avg);
    assert!(e.model("tree").unwrap().rmse_total < avg);
    assert_eq!(e.ranked_features()[0].feature, "time_of_day");
    let json = serde_json::to_value(&e).unwrap();
    for key in [
        "p_ref",
        "train_rows",
        "test_rows",
        "dropped_days",
        "models",
        "feature_importance",
        "learning_curve",
    ] {
        assert!(json.get(key).is_some(), "missing {key}");
    }
    let m = &json["models"][0];
    for key in [
        "name",
        "rmse_total",
        "rmse_variance",
        "rmse_by_day",
        "fit_ms",
    ] {
        assert!(m.get(key).is_some(), "missing models[].{key}");
    }
}

#[test]
fn scenario_gives_true_and_predicted_plf_for_the_hours() {
    let data = plf::synthetic_dataset();
    let date = d(2014, 12, 8);
    let r = plf::peak_offpeak_with(
        &data,
        date,
        &[8, 12],
        &GbdtParams {
            n_trees: 100,
            ..GbdtParams::default()
        },
        &CleaningParams::default(),
    )
    .unwrap();
    assert_eq!(r.len(), 2);
    assert_eq!((r[0].hour, r[1].hour), (8, 12));
    assert!(r[0].true_plf > r[1].true_plf, "08:00 is the peak");
    assert!(r[0].predicted_plf > r[1].predicted_plf);
    for h in &r {
        assert!((h.true_plf - h.predicted_plf).abs() < 0.15, "{h:?}");
    }
    assert!(matches!(
        plf::peak_offpeak(&data, d(2015, 3, 1), &[8]),
        Err(PlfError::DateNotInData { .. })
    ));
    assert!(matches!(
        plf::peak_offpeak(&data, date, &[3]),
        Err(PlfError::HourNotInData { hour: 3, .. })
    ));
    assert!(matches!(
        plf::peak_offpeak(&data, d(2014, 8, 1), &[8]),
        Err(PlfError::NoTrainingData { .. })
    ));
}

#[test]
fn time_ordered_folds_never_look_ahead() {
    let data = plf::synthetic_dataset();
    let prep = Prepared::new(&data, d(2014, 12, 6), None, &CleaningParams::default()).unwrap();
    let folds =
        plf::tune::rolling_origin_folds(&prep.train, &plf::tune::CvConfig::default()).unwrap();
    assert_eq!(folds.len(), 4);
    for f in &folds {
        let last_train = f.train.dates().last().copied().unwrap();
        let val = f.validate.dates();
        assert_eq!(val.len(), 7);
        assert!(last_train < val[0]);
        assert!(*val.last().unwrap() <= d(2014, 12, 6));
    }
    // The last fold ends on the last training day.
    assert_eq!(
        folds[3].validate.dates().last().copied(),
        prep.train.dates().last().copied()
    );
}

#[test]
fn models_share_one_trait() {
    let data = plf::synthetic_dataset();
    let prep = Prepared::new(&data, d(2014, 12, 6), None, &CleaningParams::default()).unwrap();
    let (x, y) = (prep.train.x(), prep.train.y());
    let p = fast_params();
    let names: Vec<&str> = ModelKind::ALL
        .iter()
        .map(|k| {
            let m: Box<dyn Regressor> = Box::new(p.fit(*k, &x, &y).unwrap());
            assert_eq!(m.predict(&x[..3]).len(), 3);
            m.name()
        })
        .collect();
    assert_eq!(names, vec!["tree", "gbdt", "nn", "average"]);
}
