//! The learners speak linfa: a GBDT fitted through `linfa::traits::Fit` on a linfa `Dataset`
//! predicts exactly what the slice API's fit predicts, and linfa's regression metrics apply.

use chrono::NaiveDate;
use linfa::metrics::SingleTargetRegression;
use linfa::prelude::{Fit, Predict};
use linfa::ParamGuard;
use ndarray::Array1;
use plf::models::{GbdtParams, TreeParams};
use plf::{CleaningParams, Prepared};

fn prepared() -> Prepared {
    let data = plf::synthetic_dataset();
    let train_to = NaiveDate::from_ymd_opt(2014, 12, 6).unwrap();
    let test = (
        NaiveDate::from_ymd_opt(2014, 12, 7).unwrap(),
        NaiveDate::from_ymd_opt(2014, 12, 14).unwrap(),
    );
    Prepared::new(&data, train_to, Some(test), &CleaningParams::default()).unwrap()
}

#[test]
fn gbdt_through_linfa_predicts_exactly_what_the_slice_api_predicts() {
    let prep = prepared();
    let (train, test) = (prep.train.to_linfa(), prep.test.to_linfa());
    assert_eq!(train.feature_names(), plf::FEATURE_NAMES.to_vec());
    // The shipped defaults subsample rows (seed 11), so this also covers the seeded sample.
    let params = GbdtParams::default();
    let via_linfa = params.fit(&train).unwrap();
    let via_slices = plf::Fit::fit(
        &params.check_ref().unwrap().clone(),
        &prep.train.x(),
        &prep.train.y(),
    )
    .unwrap();
    assert_eq!(via_linfa, via_slices);

    let predicted: Array1<f64> = via_linfa.predict(&test);
    let expected = plf::Regressor::predict(&via_slices, &prep.test.x());
    let bits = |v: &[f64]| v.iter().map(|p| p.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(predicted.as_slice().unwrap()), bits(&expected));

    // linfa's metrics on the held-out days (PLF fractions): the GBDT explains most variance.
    let r2 = predicted.r2(&test).unwrap();
    let rmse_pp = 100.0 * predicted.mean_squared_error(&test).unwrap().sqrt();
    assert!(r2 > 0.8, "r2 {r2}");
    assert!(rmse_pp < 8.0, "rmse {rmse_pp} pp");
    // The same RMSE as the crate's own evaluation (which also clips; these all lie in [0, 1]).
    assert!(predicted.iter().all(|p| (0.0..=1.0).contains(p)));
    let own = plf::eval::rmse_pp(&prep.test.y(), &expected);
    assert!((own - rmse_pp).abs() < 1e-9, "{own} vs {rmse_pp}");
}

#[test]
fn a_checked_parameter_set_fits_and_a_bad_one_is_a_param_error() {
    let prep = prepared();
    let train = prep.train.to_linfa();
    let checked = TreeParams::default().check().unwrap();
    let tree = checked.fit(&train).unwrap();
    assert!(tree.n_leaves() > 1);
    let bad = TreeParams {
        min_samples_leaf: 0,
        ..TreeParams::default()
    };
    assert!(matches!(bad.fit(&train), Err(plf::PlfError::Param(_))));
}
