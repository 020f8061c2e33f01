//! Gradient-boosted decision trees, eq. (15): `ŷ(x) = b + Σ_m α·DT_m(x)`.
//!
//! The baseline `b` is the mean training PLF. Each round fits a shallow
//! [`RegressionTree`] to the current residuals (squared loss, so the
//! leaf value is the mean residual) and adds it scaled by the learning rate α. Optionally each
//! tree sees a seeded random fraction of the rows (`subsample < 1`, stochastic boosting);
//! the default uses all rows and is fully deterministic either way.
//!
//! Feature importance is the total SSE reduction of each feature's splits over all trees,
//! normalised to sum 1.

use ref_cast::{ref_cast_custom, RefCastCustom};
use serde::{Deserialize, Serialize};

use super::tree::{grow, normalise, presort, RawTree, RegressionTree, TreeParams};
use super::{check_training_set, Fit, Regressor};
use crate::error::{InvalidModel, ModelError, ParamError};
use crate::features::{FeatureRow, N_FEATURES};
use crate::rng::{seeded, shuffle};

/// GBDT parameters (defaults chosen by time-ordered CV inside the training range; see README).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct GbdtParams {
    /// Number of trees N, >= 1.
    pub n_trees: usize,
    /// Learning rate α in (0, 1].
    pub learning_rate: f64,
    /// Depth of each tree, >= 1.
    pub max_depth: usize,
    /// Minimum rows in a leaf, >= 1.
    pub min_samples_leaf: usize,
    /// Minimum weighted impurity decrease of a split, PLF², >= 0.
    pub min_impurity_decrease: f64,
    /// Fraction of rows each tree sees, (0, 1].
    pub subsample: f64,
    /// Seed of the row subsampling.
    pub seed: u64,
}

impl Default for GbdtParams {
    fn default() -> Self {
        Self {
            n_trees: 150,
            learning_rate: 0.1,
            max_depth: 6,
            min_samples_leaf: 10,
            min_impurity_decrease: 0.0,
            subsample: 0.5,
            seed: 11,
        }
    }
}

/// Checked [`GbdtParams`]: the same struct, known to be valid. Made by `GbdtParams::check()` or
/// [`linfa::ParamGuard`] (`check_ref` views the parameters in place, hence `repr(transparent)`).
#[derive(Debug, Clone, PartialEq, RefCastCustom)]
#[repr(transparent)]
pub struct ValidGbdtParams(GbdtParams);

impl GbdtParams {
    /// Validates the parameters (the same rules as [`linfa::ParamGuard::check_ref`]).
    pub fn check(&self) -> Result<ValidGbdtParams, ParamError> {
        self.validate()?;
        Ok(ValidGbdtParams(self.clone()))
    }

    /// The validation rules.
    pub(crate) fn validate(&self) -> Result<(), ParamError> {
        if self.n_trees == 0 || self.n_trees > 100_000 {
            return Err(ParamError::new("n_trees", self.n_trees, "1..=100000"));
        }
        if !(self.learning_rate > 0.0 && self.learning_rate <= 1.0) {
            return Err(ParamError::new(
                "learning_rate",
                self.learning_rate,
                "a value in (0, 1]",
            ));
        }
        if !(self.subsample > 0.0 && self.subsample <= 1.0) {
            return Err(ParamError::new(
                "subsample",
                self.subsample,
                "a fraction in (0, 1]",
            ));
        }
        self.tree_params().validate()
    }

    fn tree_params(&self) -> TreeParams {
        TreeParams {
            max_depth: self.max_depth,
            min_samples_leaf: self.min_samples_leaf,
            min_impurity_decrease: self.min_impurity_decrease,
        }
    }
}

impl ValidGbdtParams {
    #[ref_cast_custom]
    pub(crate) fn from_checked_ref(params: &GbdtParams) -> &Self;

    pub(crate) fn from_checked(params: GbdtParams) -> Self {
        Self(params)
    }

    /// The checked parameters.
    pub fn params(&self) -> &GbdtParams {
        &self.0
    }
}

/// A fitted GBDT ensemble. Deserialising one validates it ([`Gbdt::validate`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RawGbdt")]
pub struct Gbdt {
    /// Baseline b: mean training PLF.
    pub baseline: f64,
    /// Learning rate α.
    pub learning_rate: f64,
    trees: Vec<RegressionTree>,
}

/// The serialised fields of a [`Gbdt`], not yet validated (nor are its trees).
#[derive(Deserialize)]
pub(crate) struct RawGbdt {
    baseline: f64,
    learning_rate: f64,
    trees: Vec<RawTree>,
}

impl TryFrom<RawGbdt> for Gbdt {
    type Error = InvalidModel;

    fn try_from(raw: RawGbdt) -> Result<Self, InvalidModel> {
        let m = Gbdt {
            baseline: raw.baseline,
            learning_rate: raw.learning_rate,
            trees: raw.trees.into_iter().map(RawTree::into_unchecked).collect(),
        };
        m.validate()?;
        Ok(m)
    }
}

impl Gbdt {
    /// Checks that prediction can use the ensemble: at least one tree, a finite baseline, a
    /// learning rate in (0, 1] and every tree valid ([`RegressionTree::validate`]).
    pub fn validate(&self) -> Result<(), InvalidModel> {
        if self.trees.is_empty() {
            return Err(InvalidModel::Empty {
                path: "trees".into(),
                expected: "at least one tree",
            });
        }
        InvalidModel::check_finite(|| "baseline".into(), self.baseline)?;
        if !(self.learning_rate > 0.0 && self.learning_rate <= 1.0) {
            return Err(InvalidModel::out_of_range(
                "learning_rate".into(),
                self.learning_rate,
                "a value in (0, 1]",
            ));
        }
        for (t, tree) in self.trees.iter().enumerate() {
            tree.validate_at(&format!("trees[{t}]."))?;
        }
        Ok(())
    }

    /// The trees.
    pub fn trees(&self) -> &[RegressionTree] {
        &self.trees
    }

    /// Predictions after each number of trees 0..=N (staged), for one row.
    pub fn staged_predict_row(&self, x: &FeatureRow) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.trees.len() + 1);
        let mut f = self.baseline;
        out.push(f);
        for t in &self.trees {
            f += self.learning_rate * t.value(x);
            out.push(f);
        }
        out
    }
}

impl Regressor for Gbdt {
    fn name(&self) -> &'static str {
        "gbdt"
    }

    #[inline]
    fn predict_row(&self, x: &FeatureRow) -> f64 {
        let s: f64 = self.trees.iter().map(|t| t.value(x)).sum();
        self.baseline + self.learning_rate * s
    }

    fn feature_importance(&self) -> Option<[f64; N_FEATURES]> {
        let mut total = [0.0; N_FEATURES];
        for t in &self.trees {
            for (a, b) in total.iter_mut().zip(t.sse_reduction()) {
                *a += b;
            }
        }
        Some(normalise(total))
    }
}

impl Fit for ValidGbdtParams {
    type Model = Gbdt;

    fn fit(&self, x: &[FeatureRow], y: &[f64]) -> Result<Gbdt, ModelError> {
        check_training_set("gbdt", x, y)?;
        let p = &self.0;
        let tp = p.tree_params();
        let n = x.len();
        let baseline = y.iter().sum::<f64>() / n as f64;
        let mut f = vec![baseline; n];
        let mut residual = vec![0.0; n];
        let sorted = presort(x);
        let n_bag = ((p.subsample * n as f64).round() as usize).clamp(1, n);
        let mut rng = seeded(p.seed);
        let mut in_bag = vec![true; n];
        let mut perm: Vec<usize> = (0..n).collect();
        let mut trees = Vec::with_capacity(p.n_trees);
        for _ in 0..p.n_trees {
            for i in 0..n {
                residual[i] = y[i] - f[i];
            }
            let lists = if n_bag < n {
                shuffle(&mut rng, &mut perm);
                in_bag.iter_mut().for_each(|b| *b = false);
                perm[..n_bag].iter().for_each(|&i| in_bag[i] = true);
                std::array::from_fn(|k| {
                    sorted[k]
                        .iter()
                        .copied()
                        .filter(|&r| in_bag[r as usize])
                        .collect()
                })
            } else {
                sorted.clone()
            };
            let tree = grow(x, &residual, lists, &tp, n_bag);
            for i in 0..n {
                f[i] += p.learning_rate * tree.value(&x[i]);
            }
            trees.push(tree);
        }
        Ok(Gbdt {
            baseline,
            learning_rate: p.learning_rate,
            trees,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> (Vec<FeatureRow>, Vec<f64>) {
        // A smooth 2-D function of features 0 and 3.
        let mut x = Vec::new();
        let mut y = Vec::new();
        for a in 0..20 {
            for b in 0..10 {
                let mut r = [0.0; N_FEATURES];
                r[0] = f64::from(a);
                r[3] = f64::from(b);
                x.push(r);
                let fa = f64::from(a) / 19.0;
                let fb = f64::from(b) / 9.0;
                y.push(0.3 + 0.4 * (fa * std::f64::consts::PI).sin() + 0.2 * fb);
            }
        }
        (x, y)
    }

    fn rmse(m: &impl Regressor, x: &[FeatureRow], y: &[f64]) -> f64 {
        let se: f64 = x
            .iter()
            .zip(y)
            .map(|(xi, yi)| (m.predict_row(xi) - yi).powi(2))
            .sum();
        (se / y.len() as f64).sqrt()
    }

    #[test]
    fn converges_on_a_simple_function() {
        let (x, y) = grid();
        let p = GbdtParams {
            n_trees: 400,
            learning_rate: 0.1,
            max_depth: 3,
            min_samples_leaf: 1,
            ..GbdtParams::default()
        };
        let m = p.check().unwrap().fit(&x, &y).unwrap();
        let e = rmse(&m, &x, &y);
        assert!(e < 0.005, "training RMSE {e}");
        // Training error decreases with the number of trees.
        let staged: Vec<Vec<f64>> = x.iter().map(|r| m.staged_predict_row(r)).collect();
        let err_at = |k: usize| {
            (staged
                .iter()
                .zip(&y)
                .map(|(s, yi)| (s[k] - yi).powi(2))
                .sum::<f64>()
                / y.len() as f64)
                .sqrt()
        };
        assert!(err_at(10) < err_at(0));
        assert!(err_at(100) < err_at(10));
        assert!(err_at(400) <= err_at(100));
    }

    #[test]
    fn baseline_is_the_mean_and_one_tree_is_eq_15() {
        let (x, y) = grid();
        let p = GbdtParams {
            n_trees: 1,
            learning_rate: 0.5,
            max_depth: 2,
            min_samples_leaf: 1,
            subsample: 1.0,
            ..GbdtParams::default()
        };
        let m = p.check().unwrap().fit(&x, &y).unwrap();
        let mean = y.iter().sum::<f64>() / y.len() as f64;
        assert!((m.baseline - mean).abs() < 1e-12);
        let r: Vec<f64> = y.iter().map(|v| v - mean).collect();
        let t = TreeParams {
            max_depth: 2,
            min_samples_leaf: 1,
            min_impurity_decrease: 0.0,
        }
        .check()
        .unwrap()
        .fit(&x, &r)
        .unwrap();
        for xi in &x {
            assert!((m.predict_row(xi) - (mean + 0.5 * t.predict_row(xi))).abs() < 1e-12);
        }
    }

    #[test]
    fn importance_is_normalised_and_finds_the_signal() {
        let (x, y) = grid();
        let m = GbdtParams::default().check().unwrap().fit(&x, &y).unwrap();
        let imp = m.feature_importance().unwrap();
        assert!((imp.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(imp[0] > imp[3] && imp[3] > 0.0);
        for (f, v) in imp.iter().enumerate() {
            if f != 0 && f != 3 {
                assert_eq!(*v, 0.0, "feature {f} carries no signal");
            }
        }
    }

    #[test]
    fn subsampled_fit_is_deterministic_for_a_seed() {
        let (x, y) = grid();
        let p = GbdtParams {
            subsample: 0.7,
            n_trees: 50,
            ..GbdtParams::default()
        };
        let a = p.check().unwrap().fit(&x, &y).unwrap();
        let b = p.check().unwrap().fit(&x, &y).unwrap();
        assert_eq!(a, b);
        let c = GbdtParams { seed: 99, ..p }
            .check()
            .unwrap()
            .fit(&x, &y)
            .unwrap();
        assert_ne!(a, c);
    }

    #[test]
    fn invalid_params_are_rejected() {
        for bad in [
            GbdtParams {
                n_trees: 0,
                ..GbdtParams::default()
            },
            GbdtParams {
                learning_rate: 0.0,
                ..GbdtParams::default()
            },
            GbdtParams {
                subsample: 1.5,
                ..GbdtParams::default()
            },
            GbdtParams {
                max_depth: 0,
                ..GbdtParams::default()
            },
        ] {
            assert!(bad.check().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn validate_rejects_a_non_finite_baseline() {
        let (x, y) = grid();
        let p = GbdtParams {
            n_trees: 2,
            ..GbdtParams::default()
        };
        let mut m = p.check().unwrap().fit(&x, &y).unwrap();
        m.validate().unwrap();
        m.baseline = f64::NAN;
        assert!(matches!(
            m.validate(),
            Err(InvalidModel::NonFinite { path, .. }) if path == "baseline"
        ));
    }
}
