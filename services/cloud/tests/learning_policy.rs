//! The learning policy judged with time-ordered validation inside the training range only
//! (real data to 2014-12-07, ignored without `EMS_DATA_DIR`): over the three weeks
//! 2014-11-17..12-07, one-day-ahead RMSE of the model frozen at 11-16, of the learner
//! retrained every night, and of a weekly retrain; and the nowcast shrinkage chosen for the
//! model trained to 12-07. The README quotes the printed figures.

use chrono::NaiveDate;
use ems_cloud::learning::{choose_nowcast, nowcast_for, rmse_in_scale};

fn data_dir() -> std::path::PathBuf {
    match std::env::var_os("EMS_DATA_DIR") {
        Some(d) if !d.is_empty() => d.into(),
        _ => panic!("this test reads the real data: set EMS_DATA_DIR (e.g. ../shared/data)"),
    }
}

fn fit(data: &plf::Dataset, to: NaiveDate) -> plf::Predictor {
    plf::Predictor::train(
        data,
        to,
        plf::ModelKind::Gbdt,
        &plf::ModelParams::default(),
        &plf::CleaningParams::default(),
    )
    .unwrap()
}

#[test]
#[ignore = "needs EMS_DATA_DIR"]
fn retraining_and_nowcast_policy_on_the_weeks_before_the_replay() {
    let full = plf::Dataset::load_dir(&data_dir(), 11).unwrap();
    let train_to: NaiveDate = "2014-12-07".parse().unwrap();
    let data = ems_cloud::predict::truncate(&full, train_to).unwrap();
    let start: NaiveDate = "2014-11-17".parse().unwrap();
    let kept = plf::clean::clean(data.boardings(), None, &plf::CleaningParams::default())
        .unwrap()
        .kept;
    let frozen = fit(&data, start.pred_opt().unwrap());
    let cleaning = plf::CleaningParams::default();
    let (mut sq_frozen, mut sq_nightly, mut sq_weekly, mut n) = (0.0, 0.0, 0.0, 0usize);
    let mut weekly = frozen.clone();
    for day in start.iter_days().take_while(|d| *d <= train_to) {
        if !kept.contains(&day) {
            continue;
        }
        let hours: Vec<(NaiveDate, u8, u32)> = data
            .boardings()
            .day(day)
            .filter(|(h, _)| cleaning.is_service_hour(*h))
            .map(|(h, c)| (day, h, c))
            .collect();
        if (day - start).num_days() % 7 == 0 && day != start {
            weekly = fit(&data, day.pred_opt().unwrap());
        }
        let nightly = fit(&data, day.pred_opt().unwrap());
        // All in the frozen model's P_ref.
        let m = hours.len();
        let r = |p: &plf::Predictor| rmse_in_scale(p, &data, &hours, &frozen.scale).unwrap();
        sq_frozen += r(&frozen).powi(2) * m as f64;
        sq_nightly += r(&nightly).powi(2) * m as f64;
        sq_weekly += r(&weekly).powi(2) * m as f64;
        n += m;
    }
    let rmse = |sq: f64| (sq / n as f64).sqrt();
    let (f, d, w) = (rmse(sq_frozen), rmse(sq_nightly), rmse(sq_weekly));
    println!("2014-11-17..12-07, {n} hours, one day ahead: frozen at 11-16 {f:.3} pp, nightly retrain {d:.3} pp, weekly retrain {w:.3} pp");
    let nowcast = nowcast_for(&data, train_to, plf::ModelKind::Gbdt, None)
        .unwrap()
        .unwrap();
    println!(
        "nowcast for the model trained to 12-07, chosen on 12-01..12-07 ({} hours): k = {}, {:.3} pp -> {:.3} pp",
        nowcast.hours, nowcast.shrink, nowcast.plain_rmse_pp, nowcast.nowcast_rmse_pp
    );
    // The same choice over the three weeks (each day with the model of the night before).
    let days: Vec<NaiveDate> = kept.iter().copied().filter(|d| *d >= start).collect();
    let three_weeks = choose_nowcast(&frozen, &data, &days).unwrap();
    println!(
        "nowcast on the frozen model over 11-17..12-07 ({} hours): best k = {}, {:.3} pp -> {:.3} pp",
        three_weeks.hours, three_weeks.shrink, three_weeks.plain_rmse_pp, three_weeks.nowcast_rmse_pp
    );
    assert!(n >= 15 * 16, "{n} hours");
    assert!(f.is_finite() && d.is_finite() && w.is_finite());
    // The default (`--retrain-every 1d`) rests on this: nightly retraining is not worse than
    // a frozen model on these weeks.
    assert!(d <= f, "nightly {d} pp vs frozen {f} pp");
    // A chosen shrinkage is one that lowered its validation RMSE, or none.
    assert!(nowcast.nowcast_rmse_pp <= nowcast.plain_rmse_pp);
    assert_eq!(
        nowcast.shrink > 0.0,
        nowcast.nowcast_rmse_pp < nowcast.plain_rmse_pp
    );
}
