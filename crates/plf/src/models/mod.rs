//! The four PLF predictors behind one trait, and the model enum that persists them.
//!
//! Every learner follows the linfa pattern: a plain serde parameter struct with the shipped
//! defaults (`TreeParams`, `GbdtParams`, `MlpParams`) is checked once into a `Valid…Params`
//! (`check()`, or [`linfa::ParamGuard`]'s `check_ref`/`check`), and fitting gives a model.
//! Two ways to fit and predict, with bit-identical results:
//! - the slice API: [`Fit::fit`] on `&[FeatureRow]` and PLF targets, then
//!   [`Regressor::predict_row`] / [`Regressor::predict`];
//! - linfa's traits (`linfa_api.rs`): `linfa::traits::Fit` on a `linfa::DatasetBase` of 9
//!   `f64` columns and `f64` targets (e.g. [`crate::SampleSet::to_linfa`]), erroring with
//!   [`crate::PlfError`], and `PredictInplace`, so `model.predict(&dataset)` and linfa's
//!   `SingleTargetRegression` metrics (`r2`, `mean_squared_error`) work.
//!
//! Targets and predictions are PLF fractions in [0, 1]; models may predict slightly outside
//! that range and the [`crate::Predictor`] clips at its edge. A model read from JSON is
//! validated ([`AnyModel::validate`]) before it can predict.

pub mod average;
pub mod gbdt;
mod linfa_api;
pub mod mlp;
pub mod tree;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::error::{InvalidModel, ModelError, PersistError};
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
///
/// Deserialisation validates the model (each model's `validate`), so a model read from a
/// file never hangs or panics at prediction time; [`AnyModel::from_json`] and
/// [`crate::Predictor::from_json`] report what is wrong as a typed [`PersistError`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum AnyModel {
    Average(AverageModel),
    Tree(RegressionTree),
    Gbdt(Gbdt),
    Nn(Mlp),
}

impl AnyModel {
    /// Checks the model (see [`RegressionTree::validate`], [`Gbdt::validate`],
    /// [`Mlp::validate`], [`AverageModel::validate`]).
    pub fn validate(&self) -> Result<(), InvalidModel> {
        match self {
            Self::Average(m) => m.validate(),
            Self::Tree(m) => m.validate(),
            Self::Gbdt(m) => m.validate(),
            Self::Nn(m) => m.validate(),
        }
    }

    /// Reads and validates a model saved as JSON (`{"kind": "gbdt", ...}`).
    pub fn from_json(text: &str) -> Result<Self, PersistError> {
        Self::from_json_value(serde_json::from_str(text)?, "")
    }

    /// Reads and validates a model from parsed JSON. Error paths are prefixed with `at`
    /// (`"model."` inside a predictor file). The model is read in two steps, `kind` first and
    /// then the variant's fields, because serde's internally tagged enums lose the field path
    /// of an error.
    pub(crate) fn from_json_value(
        value: serde_json::Value,
        at: &str,
    ) -> Result<Self, PersistError> {
        let kind = match value.get("kind").and_then(serde_json::Value::as_str) {
            Some(k) => k.to_owned(),
            None => {
                return Err(field_error(
                    format!("{at}kind"),
                    "missing or not a string: expected average, tree, gbdt or nn",
                ))
            }
        };
        fn checked<R, M>(
            value: serde_json::Value,
            at: &str,
            kind: &'static str,
        ) -> Result<M, PersistError>
        where
            R: DeserializeOwned,
            M: TryFrom<R, Error = InvalidModel>,
        {
            let raw: R = serde_path_to_error::deserialize(value).map_err(|e| path_error(at, e))?;
            M::try_from(raw).map_err(|source| PersistError::InvalidModel { kind, source })
        }
        Ok(match kind.as_str() {
            "average" => Self::Average(checked::<average::RawAverage, _>(value, at, "average")?),
            "tree" => Self::Tree(checked::<tree::RawTree, _>(value, at, "tree")?),
            "gbdt" => Self::Gbdt(checked::<gbdt::RawGbdt, _>(value, at, "gbdt")?),
            "nn" => Self::Nn(checked::<mlp::RawMlp, _>(value, at, "nn")?),
            other => {
                return Err(field_error(
                    format!("{at}kind"),
                    &format!("unknown model kind `{other}`: expected average, tree, gbdt or nn"),
                ))
            }
        })
    }
}

/// A [`PersistError::Field`] from a serde_path_to_error error, its path prefixed with `at`. An
/// error of the object itself (a missing field) is named by the object's path, or
/// `(top level)`.
pub(crate) fn path_error(
    at: &str,
    e: serde_path_to_error::Error<serde_json::Error>,
) -> PersistError {
    let inner = e.path().to_string();
    let path = match (inner.as_str(), at.trim_end_matches('.')) {
        (".", "") => "(top level)".to_owned(),
        (".", object) => object.to_owned(),
        (p, _) => format!("{at}{p}"),
    };
    PersistError::Field {
        path,
        source: e.into_inner(),
    }
}

/// A [`PersistError::Field`] with our own message.
pub(crate) fn field_error(path: String, msg: &str) -> PersistError {
    PersistError::Field {
        path,
        source: <serde_json::Error as serde::de::Error>::custom(msg),
    }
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
