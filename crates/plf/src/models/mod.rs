//! The four PLF predictors behind one trait, and the model enum that persists them.
//!
//! Every learner follows the linfa pattern: a plain serde parameter struct with the shipped
//! defaults (`TreeParams`, `GbdtParams`, `MlpParams`) is checked once (`check()`) into a
//! `Valid…Params`, whose [`Fit::fit`] gives a model implementing [`Regressor`]. Targets and
//! predictions are PLF fractions in [0, 1]; models may predict slightly outside that range and
//! the [`crate::Predictor`] clips at its edge.

pub mod average;
pub mod gbdt;
pub mod mlp;
pub mod tree;

use serde::{Deserialize, Serialize};

use crate::error::ModelError;
use crate::features::{FeatureRow, N_FEATURES};

pub use average::{AverageModel, AverageParams};
pub use gbdt::{Gbdt, GbdtParams, ValidGbdtParams};
pub use mlp::{Mlp, MlpParams, ValidMlpParams};
pub use tree::{RegressionTree, TreeParams, ValidTreeParams};

/// A fitted regression model from the nine features to a PLF fraction.
pub trait Regressor {
    /// Short model name: "average", "tree", "gbdt" or "nn".
    fn name(&self) -> &'static str;

    /// Prediction for one feature row (PLF fraction, unclipped).
    fn predict_row(&self, x: &FeatureRow) -> f64;

    /// Predictions for many rows.
    fn predict(&self, xs: &[FeatureRow]) -> Vec<f64> {
        xs.iter().map(|x| self.predict_row(x)).collect()
    }

    /// Normalised feature importance (sums to 1) in feature order, where the model defines one.
    fn feature_importance(&self) -> Option<[f64; N_FEATURES]> {
        None
    }
}

/// Validated parameters that fit a model.
pub trait Fit {
    /// The fitted model.
    type Model: Regressor;
    /// Fits on rows `x` with PLF targets `y`.
    fn fit(&self, x: &[FeatureRow], y: &[f64]) -> Result<Self::Model, ModelError>;
}

/// Checks the common preconditions of a fit.
pub(crate) fn check_training_set(
    model: &'static str,
    x: &[FeatureRow],
    y: &[f64],
) -> Result<(), ModelError> {
    if x.len() != y.len() {
        return Err(ModelError::LengthMismatch {
            model,
            features: x.len(),
            targets: y.len(),
        });
    }
    if x.is_empty() {
        return Err(ModelError::EmptyTrainingSet { model });
    }
    for (row, (xi, yi)) in x.iter().zip(y).enumerate() {
        if !yi.is_finite() || xi.iter().any(|v| !v.is_finite()) {
            return Err(ModelError::NonFinite { model, row });
        }
    }
    Ok(())
}

/// Any of the four models; the form in which models are saved and loaded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum AnyModel {
    Average(AverageModel),
    Tree(RegressionTree),
    Gbdt(Gbdt),
    Nn(Mlp),
}

impl Regressor for AnyModel {
    fn name(&self) -> &'static str {
        match self {
            Self::Average(m) => m.name(),
            Self::Tree(m) => m.name(),
            Self::Gbdt(m) => m.name(),
            Self::Nn(m) => m.name(),
        }
    }

    fn predict_row(&self, x: &FeatureRow) -> f64 {
        match self {
            Self::Average(m) => m.predict_row(x),
            Self::Tree(m) => m.predict_row(x),
            Self::Gbdt(m) => m.predict_row(x),
            Self::Nn(m) => m.predict_row(x),
        }
    }

    fn feature_importance(&self) -> Option<[f64; N_FEATURES]> {
        match self {
            Self::Average(m) => m.feature_importance(),
            Self::Tree(m) => m.feature_importance(),
            Self::Gbdt(m) => m.feature_importance(),
            Self::Nn(m) => m.feature_importance(),
        }
    }
}

/// Which of the four models.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    Average,
    Tree,
    Gbdt,
    Nn,
}

impl ModelKind {
    /// All four, in the row order of Table 5 (RT, GBDT, NN, average).
    pub const ALL: [ModelKind; 4] = [Self::Tree, Self::Gbdt, Self::Nn, Self::Average];

    /// The model's short name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Average => "average",
            Self::Tree => "tree",
            Self::Gbdt => "gbdt",
            Self::Nn => "nn",
        }
    }
}

/// Parameters of all four models (shipped defaults from the time-ordered CV tuning).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ModelParams {
    pub average: AverageParams,
    pub tree: TreeParams,
    pub gbdt: GbdtParams,
    pub nn: MlpParams,
}

impl ModelParams {
    /// Validates the parameters of `kind` and fits it.
    pub fn fit(
        &self,
        kind: ModelKind,
        x: &[FeatureRow],
        y: &[f64],
    ) -> Result<AnyModel, crate::PlfError> {
        Ok(match kind {
            ModelKind::Average => AnyModel::Average(self.average.fit(x, y)?),
            ModelKind::Tree => AnyModel::Tree(self.tree.check()?.fit(x, y)?),
            ModelKind::Gbdt => AnyModel::Gbdt(self.gbdt.check()?.fit(x, y)?),
            ModelKind::Nn => AnyModel::Nn(self.nn.check()?.fit(x, y)?),
        })
    }
}
