//! GBDT fit on the full training set of the synthetic history (real-shaped: ~2000 rows of 9
//! features, like line 11 up to 2014-12-07) and one prediction. Targets: fit < 1 s,
//! one prediction < 10 µs.

use std::hint::black_box;

use chrono::NaiveDate;
use criterion::{criterion_group, criterion_main, Criterion};
use plf::models::{Fit, GbdtParams, Regressor};
use plf::{CleaningParams, DayConditions, Predictor, Prepared};

fn bench(c: &mut Criterion) {
    let data = plf::synthetic_dataset();
    let train_to = NaiveDate::from_ymd_opt(2014, 12, 6).expect("valid date");
    let prep = Prepared::new(&data, train_to, None, &CleaningParams::default())
        .expect("synthetic history prepares");
    let (x, y) = (prep.train.x(), prep.train.y());
    let params = GbdtParams::default().check().expect("defaults are valid");

    let mut g = c.benchmark_group("gbdt");
    g.sample_size(10);
    g.bench_function(format!("fit_{}_rows_default_params", x.len()), |b| {
        b.iter(|| params.fit(black_box(&x), black_box(&y)).expect("fit"))
    });
    g.finish();

    let model = params.fit(&x, &y).expect("fit");
    let row = x[x.len() / 2];
    c.bench_function("gbdt/predict_one_row", |b| {
        b.iter(|| model.predict_row(black_box(&row)))
    });

    // The service path: features from (date, hour, conditions), then the model, then clipping.
    let predictor = Predictor::from_prepared(
        data.line,
        train_to,
        &prep,
        plf::ModelKind::Gbdt,
        &plf::ModelParams::default(),
    )
    .expect("fit");
    let date = NaiveDate::from_ymd_opt(2014, 12, 8).expect("valid date");
    let day = DayConditions::from_dataset(&data, date).expect("conditions");
    c.bench_function("gbdt/predictor_predict_date_hour", |b| {
        b.iter(|| predictor.predict(black_box(date), black_box(8), black_box(&day)))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
