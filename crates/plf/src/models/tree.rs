//! CART regression tree with the variance impurity of eq. (13)-(14).
//!
//! A node's impurity is `P = (1/N) Σ (y_i - ȳ)²`. A split (feature, threshold) is chosen by
//! exhaustive search to minimise `N_L·P_L + N_R·P_R`, i.e. to maximise the reduction of the
//! sum of squared deviations (SSE). Rows with `x[f] <= threshold` go left; thresholds are
//! midpoints between consecutive distinct values. Growth stops at `max_depth`, when a child
//! would hold fewer than `min_samples_leaf` rows, or when the weighted impurity decrease
//! `(N_t/N)·(P_t − N_L/N_t·P_L − N_R/N_t·P_R)` (= SSE reduction / N) is below
//! `min_impurity_decrease`. Ties are broken by the lowest feature index, then the lowest
//! threshold, so fits are deterministic.
//!
//! The search runs on per-feature index lists sorted once at the root and partitioned stably
//! at each split, so a tree costs O(depth · features · N) after one sort.

use ref_cast::{ref_cast_custom, RefCastCustom};
use serde::{Deserialize, Serialize};

use super::{check_training_set, Fit, Regressor};
use crate::error::{InvalidModel, ModelError, ParamError};
use crate::features::{FeatureRow, N_FEATURES};

/// Regression tree parameters (defaults chosen by time-ordered CV; see the crate README).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TreeParams {
    /// Maximum depth (root = depth 0), >= 1.
    pub max_depth: usize,
    /// Minimum rows in a leaf, >= 1.
    pub min_samples_leaf: usize,
    /// Minimum weighted impurity decrease of a split, PLF² (fraction squared), >= 0.
    pub min_impurity_decrease: f64,
}

impl Default for TreeParams {
    fn default() -> Self {
        Self {
            max_depth: 10,
            min_samples_leaf: 20,
            min_impurity_decrease: 0.0,
        }
    }
}

/// Checked [`TreeParams`]: the same struct, known to be valid. Made by `TreeParams::check()` or
/// [`linfa::ParamGuard`] (`check_ref` views the parameters in place, hence `repr(transparent)`).
#[derive(Debug, Clone, PartialEq, RefCastCustom)]
#[repr(transparent)]
pub struct ValidTreeParams(TreeParams);

impl TreeParams {
    /// Validates the parameters (the same rules as [`linfa::ParamGuard::check_ref`]).
    pub fn check(&self) -> Result<ValidTreeParams, ParamError> {
        self.validate()?;
        Ok(ValidTreeParams(self.clone()))
    }

    /// The validation rules.
    pub(crate) fn validate(&self) -> Result<(), ParamError> {
        if self.max_depth == 0 || self.max_depth > 64 {
            return Err(ParamError::new("max_depth", self.max_depth, "1..=64"));
        }
        if self.min_samples_leaf == 0 {
            return Err(ParamError::new(
                "min_samples_leaf",
                self.min_samples_leaf,
                ">= 1",
            ));
        }
        if !(self.min_impurity_decrease >= 0.0 && self.min_impurity_decrease.is_finite()) {
            return Err(ParamError::new(
                "min_impurity_decrease",
                self.min_impurity_decrease,
                "a finite value >= 0",
            ));
        }
        Ok(())
    }
}

impl ValidTreeParams {
    #[ref_cast_custom]
    pub(crate) fn from_checked_ref(params: &TreeParams) -> &Self;

    pub(crate) fn from_checked(params: TreeParams) -> Self {
        Self(params)
    }

    /// The checked parameters.
    pub fn params(&self) -> &TreeParams {
        &self.0
    }
}

/// Marks a leaf in [`Node::feature`].
pub const LEAF: u8 = u8::MAX;

/// One node of a fitted tree, in a flat array (root at index 0).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Node {
    /// Split feature index, or [`LEAF`].
    pub feature: u8,
    /// Split threshold: rows with `x[feature] <= threshold` go to `left`.
    pub threshold: f64,
    pub left: u32,
    pub right: u32,
    /// Mean target of the node's rows (the prediction at a leaf).
    pub value: f64,
    /// Training rows that reached the node.
    pub samples: u32,
}

/// A fitted regression tree.
///
/// Deserialising one validates it ([`RegressionTree::validate`]): a tree read from a file
/// cannot loop or index out of bounds at prediction time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RawTree")]
pub struct RegressionTree {
    nodes: Vec<Node>,
    /// SSE reduction per feature, summed over the tree's splits (un-normalised).
    sse_reduction: [f64; N_FEATURES],
}

/// The serialised fields of a [`RegressionTree`], not yet validated.
#[derive(Deserialize)]
pub(crate) struct RawTree {
    nodes: Vec<Node>,
    sse_reduction: [f64; N_FEATURES],
}

impl RawTree {
    /// The tree these fields describe, unchecked (the caller validates).
    pub(crate) fn into_unchecked(self) -> RegressionTree {
        RegressionTree {
            nodes: self.nodes,
            sse_reduction: self.sse_reduction,
        }
    }
}

impl TryFrom<RawTree> for RegressionTree {
    type Error = InvalidModel;

    fn try_from(raw: RawTree) -> Result<Self, InvalidModel> {
        let tree = raw.into_unchecked();
        tree.validate()?;
        Ok(tree)
    }
}

impl RegressionTree {
    /// Checks that prediction can use the tree: at least one node; every split on a feature
    /// index `< N_FEATURES` at a finite threshold; both children of a split *after* it in the
    /// node array and inside it (the builder writes parents first, so this excludes cycles and
    /// guarantees that a prediction walk ends within `nodes.len()` steps); finite node values;
    /// finite, non-negative importances.
    pub fn validate(&self) -> Result<(), InvalidModel> {
        self.validate_at("")
    }

    /// [`Self::validate`] with error paths under `prefix` (e.g. `trees[3].`).
    pub(crate) fn validate_at(&self, prefix: &str) -> Result<(), InvalidModel> {
        let n_nodes = self.nodes.len();
        if n_nodes == 0 {
            return Err(InvalidModel::Empty {
                path: format!("{prefix}nodes"),
                expected: "at least the root node",
            });
        }
        for (i, n) in self.nodes.iter().enumerate() {
            let path = |field: &str| format!("{prefix}nodes[{i}].{field}");
            InvalidModel::check_finite(|| path("value"), n.value)?;
            if n.feature == LEAF {
                continue;
            }
            if usize::from(n.feature) >= N_FEATURES {
                return Err(InvalidModel::out_of_range(
                    path("feature"),
                    n.feature,
                    format!(
                        "a feature index 0..={} (or {LEAF} for a leaf)",
                        N_FEATURES - 1
                    ),
                ));
            }
            InvalidModel::check_finite(|| path("threshold"), n.threshold)?;
            for (side, child) in [("left", n.left), ("right", n.right)] {
                let c = child as usize;
                if c <= i || c >= n_nodes {
                    return Err(InvalidModel::out_of_range(
                        path(side),
                        child,
                        format!(
                            "a later node {}..={} (a child at or before its parent makes a cycle)",
                            i + 1,
                            n_nodes - 1
                        ),
                    ));
                }
            }
        }
        for (f, &v) in self.sse_reduction.iter().enumerate() {
            let path = || format!("{prefix}sse_reduction[{f}]");
            InvalidModel::check_finite(path, v)?;
            if v < 0.0 {
                return Err(InvalidModel::out_of_range(path(), v, "a reduction >= 0"));
            }
        }
        Ok(())
    }

    /// The nodes (root first).
    pub fn nodes(&self) -> &[Node] {
        &self.nodes
    }

    /// Number of leaves.
    pub fn n_leaves(&self) -> usize {
        self.nodes.iter().filter(|n| n.feature == LEAF).count()
    }

    /// Depth of the deepest leaf (root = 0).
    pub fn depth(&self) -> usize {
        // Iterative, so a long chain of nodes in a (validated) file cannot overflow the stack.
        let mut deepest = 0;
        let mut stack = vec![(0usize, 0usize)];
        while let Some((i, d)) = stack.pop() {
            let Some(n) = self.nodes.get(i) else { continue };
            if n.feature == LEAF {
                deepest = deepest.max(d);
            } else {
                stack.push((n.left as usize, d + 1));
                stack.push((n.right as usize, d + 1));
            }
        }
        deepest
    }

    /// SSE reduction per feature (un-normalised), used to aggregate importance over an ensemble.
    pub fn sse_reduction(&self) -> &[f64; N_FEATURES] {
        &self.sse_reduction
    }

    /// Prediction for one row.
    #[inline]
    pub fn value(&self, x: &FeatureRow) -> f64 {
        let mut i = 0usize;
        loop {
            let n = &self.nodes[i];
            if n.feature == LEAF {
                return n.value;
            }
            i = if x[n.feature as usize] <= n.threshold {
                n.left as usize
            } else {
                n.right as usize
            };
        }
    }
}

impl Regressor for RegressionTree {
    fn name(&self) -> &'static str {
        "tree"
    }

    fn predict_row(&self, x: &FeatureRow) -> f64 {
        self.value(x)
    }

    fn feature_importance(&self) -> Option<[f64; N_FEATURES]> {
        Some(normalise(self.sse_reduction))
    }
}

/// Scales a non-negative vector to sum 1 (all zeros stays all zeros).
pub(crate) fn normalise(mut v: [f64; N_FEATURES]) -> [f64; N_FEATURES] {
    let total: f64 = v.iter().sum();
    if total > 0.0 {
        v.iter_mut().for_each(|x| *x /= total);
    }
    v
}

impl Fit for ValidTreeParams {
    type Model = RegressionTree;

    fn fit(&self, x: &[FeatureRow], y: &[f64]) -> Result<RegressionTree, ModelError> {
        check_training_set("tree", x, y)?;
        let sorted = presort(x);
        Ok(grow(x, y, sorted, &self.0, x.len()))
    }
}

/// Row indices sorted by each feature (stable: ties keep row order).
pub(crate) fn presort(x: &[FeatureRow]) -> [Vec<u32>; N_FEATURES] {
    std::array::from_fn(|f| {
        let mut idx: Vec<u32> = (0..x.len() as u32).collect();
        idx.sort_by(|&a, &b| x[a as usize][f].total_cmp(&x[b as usize][f]));
        idx
    })
}

/// Grows a tree on the rows listed in `sorted` (each list holds the same rows, sorted by its
/// feature). `n_total` is the size of the full training set (for the weighted decrease).
pub(crate) fn grow(
    x: &[FeatureRow],
    y: &[f64],
    sorted: [Vec<u32>; N_FEATURES],
    p: &TreeParams,
    n_total: usize,
) -> RegressionTree {
    let mut b = Builder {
        x,
        y,
        p,
        n_total: n_total.max(1) as f64,
        goes_left: vec![false; x.len()],
        nodes: Vec::new(),
        sse_reduction: [0.0; N_FEATURES],
    };
    b.build(sorted, 0);
    RegressionTree {
        nodes: b.nodes,
        sse_reduction: b.sse_reduction,
    }
}

struct Builder<'a> {
    x: &'a [FeatureRow],
    y: &'a [f64],
    p: &'a TreeParams,
    n_total: f64,
    goes_left: Vec<bool>,
    nodes: Vec<Node>,
    sse_reduction: [f64; N_FEATURES],
}

struct Split {
    feature: usize,
    threshold: f64,
    gain: f64,
}

impl Builder<'_> {
    fn build(&mut self, sorted: [Vec<u32>; N_FEATURES], depth: usize) -> u32 {
        let rows = &sorted[0];
        let n = rows.len();
        let (mut sum, mut sumsq) = (0.0, 0.0);
        for &r in rows {
            let v = self.y[r as usize];
            sum += v;
            sumsq += v * v;
        }
        let mean = if n > 0 { sum / n as f64 } else { 0.0 };
        let me = self.nodes.len() as u32;
        self.nodes.push(Node {
            feature: LEAF,
            threshold: 0.0,
            left: 0,
            right: 0,
            value: mean,
            samples: n as u32,
        });
        let sse = (sumsq - sum * mean).max(0.0);
        let pure = sse <= 1e-14 * (sumsq + 1e-300);
        if depth >= self.p.max_depth || n < 2 * self.p.min_samples_leaf || pure {
            return me;
        }
        let Some(split) = self.best_split(&sorted, sum) else {
            return me;
        };
        if split.gain <= 0.0 || split.gain / self.n_total < self.p.min_impurity_decrease {
            return me;
        }
        // Partition every feature's list stably.
        for &r in &sorted[split.feature] {
            self.goes_left[r as usize] = self.x[r as usize][split.feature] <= split.threshold;
        }
        let mut left: [Vec<u32>; N_FEATURES] = Default::default();
        let mut right: [Vec<u32>; N_FEATURES] = Default::default();
        for (f, list) in sorted.into_iter().enumerate() {
            let (l, r): (Vec<u32>, Vec<u32>) =
                list.into_iter().partition(|&r| self.goes_left[r as usize]);
            left[f] = l;
            right[f] = r;
        }
        self.sse_reduction[split.feature] += split.gain;
        let l = self.build(left, depth + 1);
        let r = self.build(right, depth + 1);
        let node = &mut self.nodes[me as usize];
        node.feature = split.feature as u8;
        node.threshold = split.threshold;
        node.left = l;
        node.right = r;
        me
    }

    fn best_split(&self, sorted: &[Vec<u32>; N_FEATURES], sum: f64) -> Option<Split> {
        let min_leaf = self.p.min_samples_leaf;
        let mut best: Option<Split> = None;
        for (f, idx) in sorted.iter().enumerate() {
            let n = idx.len();
            let base = sum * sum / n as f64;
            let mut sum_l = 0.0;
            for i in 0..n - 1 {
                let r = idx[i] as usize;
                sum_l += self.y[r];
                let nl = i + 1;
                let nr = n - nl;
                if nr < min_leaf {
                    break;
                }
                if nl < min_leaf {
                    continue;
                }
                let a = self.x[r][f];
                let b = self.x[idx[i + 1] as usize][f];
                if a == b {
                    continue;
                }
                let sum_r = sum - sum_l;
                let gain = sum_l * sum_l / nl as f64 + sum_r * sum_r / nr as f64 - base;
                if best.as_ref().is_none_or(|s| gain > s.gain) {
                    best = Some(Split {
                        feature: f,
                        threshold: 0.5 * (a + b),
                        gain,
                    });
                }
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(v0: f64, v1: f64) -> FeatureRow {
        let mut r = [0.0; N_FEATURES];
        r[0] = v0;
        r[3] = v1;
        r
    }

    #[test]
    fn fits_a_step_function_exactly() {
        // y = 0.25 for hour < 8, 0.875 for 8 <= hour < 12, 0.5 otherwise (exact in binary, so
        // leaf means are exact too).
        let x: Vec<FeatureRow> = (6..22).map(|h| row(f64::from(h), 0.0)).collect();
        let y: Vec<f64> = (6..22)
            .map(|h| match h {
                h if h < 8 => 0.25,
                h if h < 12 => 0.875,
                _ => 0.5,
            })
            .collect();
        let p = TreeParams {
            max_depth: 4,
            min_samples_leaf: 1,
            min_impurity_decrease: 0.0,
        };
        let t = p.check().unwrap().fit(&x, &y).unwrap();
        for (xi, yi) in x.iter().zip(&y) {
            assert_eq!(t.predict_row(xi), *yi);
        }
        assert_eq!(t.n_leaves(), 3, "three steps need exactly three leaves");
        // Only feature 0 carries signal.
        let imp = t.feature_importance().unwrap();
        assert!((imp[0] - 1.0).abs() < 1e-12);
        // Thresholds are midpoints.
        assert!(t
            .nodes()
            .iter()
            .filter(|n| n.feature != LEAF)
            .all(|n| n.threshold == 7.5 || n.threshold == 11.5));
    }

    #[test]
    fn min_samples_leaf_and_depth_are_respected() {
        let x: Vec<FeatureRow> = (0..100).map(|i| row(f64::from(i), 0.0)).collect();
        let y: Vec<f64> = (0..100).map(|i| f64::from(i) / 100.0).collect();
        let p = TreeParams {
            max_depth: 3,
            min_samples_leaf: 10,
            min_impurity_decrease: 0.0,
        };
        let t = p.check().unwrap().fit(&x, &y).unwrap();
        assert!(t.depth() <= 3);
        assert!(t
            .nodes()
            .iter()
            .filter(|n| n.feature == LEAF)
            .all(|n| n.samples >= 10));
    }

    #[test]
    fn large_min_impurity_decrease_gives_a_stump_of_the_mean() {
        let x: Vec<FeatureRow> = (0..10).map(|i| row(f64::from(i), 0.0)).collect();
        let y: Vec<f64> = (0..10).map(|i| if i < 5 { 0.0 } else { 1.0 }).collect();
        let p = TreeParams {
            max_depth: 5,
            min_samples_leaf: 1,
            min_impurity_decrease: 10.0,
        };
        let t = p.check().unwrap().fit(&x, &y).unwrap();
        assert_eq!(t.nodes().len(), 1);
        assert!((t.predict_row(&x[0]) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn picks_the_informative_feature() {
        // Feature 3 determines y; feature 0 is a shuffled distraction.
        let x: Vec<FeatureRow> = (0..40)
            .map(|i| row(f64::from((i * 7) % 40), f64::from(i)))
            .collect();
        let y: Vec<f64> = (0..40).map(|i| if i < 20 { 0.1 } else { 0.7 }).collect();
        let p = TreeParams {
            max_depth: 1,
            min_samples_leaf: 1,
            min_impurity_decrease: 0.0,
        };
        let t = p.check().unwrap().fit(&x, &y).unwrap();
        assert_eq!(t.nodes()[0].feature, 3);
        assert_eq!(t.nodes()[0].threshold, 19.5);
    }

    #[test]
    fn invalid_params_are_rejected_once() {
        let bad = TreeParams {
            max_depth: 0,
            ..TreeParams::default()
        };
        assert_eq!(bad.check().unwrap_err().param, "max_depth");
        let bad = TreeParams {
            min_samples_leaf: 0,
            ..TreeParams::default()
        };
        assert_eq!(bad.check().unwrap_err().param, "min_samples_leaf");
        let bad = TreeParams {
            min_impurity_decrease: f64::NAN,
            ..TreeParams::default()
        };
        assert!(bad.check().is_err());
    }

    #[test]
    fn empty_or_mismatched_training_sets_are_errors() {
        let p = TreeParams::default().check().unwrap();
        assert!(matches!(
            p.fit(&[], &[]),
            Err(ModelError::EmptyTrainingSet { .. })
        ));
        assert!(matches!(
            p.fit(&[row(1.0, 1.0)], &[0.1, 0.2]),
            Err(ModelError::LengthMismatch { .. })
        ));
        assert!(matches!(
            p.fit(&[row(f64::NAN, 1.0)], &[0.1]),
            Err(ModelError::NonFinite { row: 0, .. })
        ));
    }

    #[test]
    fn validate_rejects_non_finite_numbers() {
        // JSON cannot carry them, but other serde formats and code can.
        let x: Vec<FeatureRow> = (0..10).map(|i| row(f64::from(i), 0.0)).collect();
        let y: Vec<f64> = (0..10).map(|i| f64::from(i % 3)).collect();
        let p = TreeParams {
            min_samples_leaf: 1,
            ..TreeParams::default()
        };
        let t = p.check().unwrap().fit(&x, &y).unwrap();
        t.validate().unwrap();
        let mut bad = t.clone();
        bad.nodes[0].threshold = f64::NAN;
        assert!(matches!(
            bad.validate(),
            Err(InvalidModel::NonFinite { path, .. }) if path == "nodes[0].threshold"
        ));
        let mut bad = t.clone();
        let leaf = bad.nodes.iter().position(|n| n.feature == LEAF).unwrap();
        bad.nodes[leaf].value = f64::INFINITY;
        assert!(matches!(
            bad.validate(),
            Err(InvalidModel::NonFinite { .. })
        ));
        let mut bad = t;
        bad.sse_reduction[0] = -1.0;
        assert!(matches!(
            bad.validate(),
            Err(InvalidModel::OutOfRange { .. })
        ));
    }
}
