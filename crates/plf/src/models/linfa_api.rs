//! The learners in linfa's language: [`linfa::ParamGuard`] on the parameter structs,
//! [`linfa::traits::Fit`] on a [`linfa::DatasetBase`] of `f64` records (9 columns, Fig. 21
//! order) and `f64` PLF targets, and [`linfa::traits::PredictInplace`] on every fitted model,
//! so that `params.fit(&dataset)?`, `model.predict(&dataset)` and linfa's
//! `SingleTargetRegression` metrics (`r2`, `mean_squared_error`) work as for any linfa model.
//!
//! These are adapters over the slice API ([`super::Fit`], [`super::Regressor`]): the records
//! are copied row by row into [`FeatureRow`]s and the same fit runs, so a fit through linfa is
//! bit-identical to one through the slices. The error type of the linfa fits is [`PlfError`]
//! (parameter errors are [`PlfError::Param`], fit errors [`PlfError::Model`]).
//!
//! Both APIs have a `fit` and a `predict` method: with `plf::Fit`/`plf::Regressor` and linfa's
//! traits in scope at once, call one of them by its trait (`plf::Fit::fit(&p, &x, &y)`).

use linfa::dataset::AsSingleTargets;
use linfa::traits::{Fit as LinfaFit, PredictInplace};
use linfa::{DatasetBase, ParamGuard};
use ndarray::{Array1, ArrayBase, Data, Ix2};

use super::{
    AnyModel, AverageModel, AverageParams, Fit, Gbdt, GbdtParams, Mlp, MlpParams, RegressionTree,
    Regressor, TreeParams, ValidGbdtParams, ValidMlpParams, ValidTreeParams,
};
use crate::error::{ModelError, ParamError, PlfError};
use crate::features::{FeatureRow, N_FEATURES};

/// The ParamGuard impls: `check_ref` validates and views the same struct as its checked form,
/// `check` validates and wraps it; both use the rules of the inherent `check()`.
macro_rules! param_guard {
    ($params:ty, $valid:ty) => {
        impl ParamGuard for $params {
            type Checked = $valid;
            type Error = ParamError;

            fn check_ref(&self) -> Result<&$valid, ParamError> {
                self.validate()?;
                Ok(<$valid>::from_checked_ref(self))
            }

            fn check(self) -> Result<$valid, ParamError> {
                self.validate()?;
                Ok(<$valid>::from_checked(self))
            }
        }
    };
}

param_guard!(TreeParams, ValidTreeParams);
param_guard!(GbdtParams, ValidGbdtParams);
param_guard!(MlpParams, ValidMlpParams);

/// The records of a linfa dataset as feature rows and its targets as a vector, or the error
/// that names the wrong width.
fn rows_and_targets<D, T>(
    model: &'static str,
    ds: &DatasetBase<ArrayBase<D, Ix2>, T>,
) -> Result<(Vec<FeatureRow>, Vec<f64>), ModelError>
where
    D: Data<Elem = f64>,
    T: AsSingleTargets<Elem = f64>,
{
    let x = rows(model, &ds.records)?;
    let y = ds.as_single_targets().to_vec();
    Ok((x, y))
}

fn rows<D: Data<Elem = f64>>(
    model: &'static str,
    records: &ArrayBase<D, Ix2>,
) -> Result<Vec<FeatureRow>, ModelError> {
    if records.ncols() != N_FEATURES {
        return Err(ModelError::WrongFeatureCount {
            model,
            expected: N_FEATURES,
            found: records.ncols(),
        });
    }
    Ok(records
        .rows()
        .into_iter()
        .map(|r| std::array::from_fn(|f| r[f]))
        .collect())
}

/// linfa `Fit` for a checked parameter type (and, through linfa's blanket impl over
/// [`ParamGuard`], for its unchecked one).
macro_rules! linfa_fit {
    ($params:ty, $model:ty, $name:literal) => {
        impl<D, T> LinfaFit<ArrayBase<D, Ix2>, T, PlfError> for $params
        where
            D: Data<Elem = f64>,
            T: AsSingleTargets<Elem = f64>,
        {
            type Object = $model;

            fn fit(&self, ds: &DatasetBase<ArrayBase<D, Ix2>, T>) -> Result<$model, PlfError> {
                let (x, y) = rows_and_targets($name, ds)?;
                Ok(Fit::fit(self, &x, &y)?)
            }
        }
    };
}

linfa_fit!(ValidTreeParams, RegressionTree, "tree");
linfa_fit!(ValidGbdtParams, Gbdt, "gbdt");
linfa_fit!(ValidMlpParams, Mlp, "nn");
// The average model has no parameters to check, so no ParamGuard.
linfa_fit!(AverageParams, AverageModel, "average");

/// linfa `PredictInplace` for a fitted model: unclipped PLF predictions, one per record row
/// (as [`Regressor::predict_row`]; a [`crate::Predictor`] clips to [0, 1]).
///
/// # Panics
/// As linfa's own models: if the records do not have 9 columns or `y` has not one entry per
/// row (a caller's shape error, not a data error: the fits report a wrong width as
/// [`ModelError::WrongFeatureCount`]).
macro_rules! linfa_predict {
    ($model:ty) => {
        impl<D: Data<Elem = f64>> PredictInplace<ArrayBase<D, Ix2>, Array1<f64>> for $model {
            fn predict_inplace(&self, x: &ArrayBase<D, Ix2>, y: &mut Array1<f64>) {
                assert_eq!(
                    x.ncols(),
                    N_FEATURES,
                    "{} predicts from {N_FEATURES} feature columns",
                    self.name()
                );
                assert_eq!(x.nrows(), y.len(), "one target per record row is needed");
                for (row, out) in x.rows().into_iter().zip(y.iter_mut()) {
                    let r: FeatureRow = std::array::from_fn(|f| row[f]);
                    *out = self.predict_row(&r);
                }
            }

            fn default_target(&self, x: &ArrayBase<D, Ix2>) -> Array1<f64> {
                Array1::zeros(x.nrows())
            }
        }
    };
}

linfa_predict!(RegressionTree);
linfa_predict!(Gbdt);
linfa_predict!(Mlp);
linfa_predict!(AverageModel);
linfa_predict!(AnyModel);

#[cfg(test)]
mod tests {
    use linfa::metrics::SingleTargetRegression;
    use linfa::traits::Predict;
    use linfa::Dataset;
    use ndarray::Array2;

    use super::*;

    fn dataset() -> Dataset<f64, f64, ndarray::Ix1> {
        let n = 120;
        let x = Array2::from_shape_fn((n, N_FEATURES), |(i, f)| ((i * (f + 3)) % 17) as f64);
        let y = Array1::from_shape_fn(n, |i| 0.2 + 0.03 * x[[i, 0]] - 0.01 * x[[i, 4]]);
        Dataset::new(x, y)
    }

    #[test]
    fn param_guard_checks_like_check() {
        let bad = TreeParams {
            max_depth: 0,
            ..TreeParams::default()
        };
        assert_eq!(
            ParamGuard::check_ref(&bad).unwrap_err(),
            TreeParams::check(&bad).unwrap_err()
        );
        let good = GbdtParams::default();
        assert_eq!(
            ParamGuard::check_ref(&good).unwrap(),
            &GbdtParams::check(&good).unwrap()
        );
        assert_eq!(
            ParamGuard::check(good.clone()).unwrap(),
            good.check().unwrap()
        );
        // An unchecked parameter struct fits through linfa's blanket impl and reports a bad
        // parameter as PlfError::Param.
        let e = LinfaFit::fit(&bad, &dataset()).unwrap_err();
        assert!(matches!(e, PlfError::Param(p) if p.param == "max_depth"));
    }

    #[test]
    fn every_learner_fits_a_linfa_dataset_like_the_slices() {
        let ds = dataset();
        let (x, y) = rows_and_targets("test", &ds).unwrap();
        let tree = LinfaFit::fit(&TreeParams::default(), &ds).unwrap();
        assert_eq!(
            tree,
            Fit::fit(&TreeParams::check(&TreeParams::default()).unwrap(), &x, &y).unwrap()
        );
        let avg = LinfaFit::fit(&AverageParams::default(), &ds).unwrap();
        assert_eq!(avg, Fit::fit(&AverageParams::default(), &x, &y).unwrap());
        let nn = MlpParams {
            hidden: [4, 3],
            epochs: 3,
            ..MlpParams::default()
        };
        let m = LinfaFit::fit(&nn, &ds).unwrap();
        assert_eq!(
            m,
            Fit::fit(&MlpParams::check(&nn).unwrap(), &x, &y).unwrap()
        );
        // Predictions through linfa are the rows' predictions.
        let p: Array1<f64> = Predict::predict(&m, &ds);
        assert_eq!(p.to_vec(), Regressor::predict(&m, &x));
        // A view of the dataset fits the same.
        assert_eq!(
            LinfaFit::fit(&TreeParams::default(), &ds.view()).unwrap(),
            tree
        );
    }

    #[test]
    fn a_wrong_number_of_columns_is_a_typed_error() {
        let ds = Dataset::new(Array2::<f64>::zeros((5, 4)), Array1::<f64>::zeros(5));
        let e = LinfaFit::fit(&GbdtParams::default(), &ds).unwrap_err();
        assert!(matches!(
            e,
            PlfError::Model(ModelError::WrongFeatureCount {
                expected: 9,
                found: 4,
                ..
            })
        ));
    }

    #[test]
    fn linfa_metrics_apply() {
        let ds = dataset();
        let m = LinfaFit::fit(
            &GbdtParams {
                n_trees: 100,
                min_samples_leaf: 2,
                ..GbdtParams::default()
            },
            &ds,
        )
        .unwrap();
        let p: Array1<f64> = Predict::predict(&m, &ds);
        let r2 = p.r2(&ds).unwrap();
        let mse = p.mean_squared_error(&ds).unwrap();
        assert!(r2 > 0.95 && r2 <= 1.0, "{r2}");
        assert!((0.0..1e-3).contains(&mse), "{mse}");
        let any = AnyModel::Gbdt(m);
        let q: Array1<f64> = Predict::predict(&any, &ds);
        assert_eq!(p, q);
    }
}
