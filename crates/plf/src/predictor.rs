//! A trained, persistable PLF predictor: a model plus the P_ref and service hours it was
//! trained with, so prediction uses exactly the normalisation of training.
//!
//! Saved as JSON with a `format_version` field; loading any other version is a typed error
//! ([`PersistError::WrongVersion`]) rather than a misread model.

use std::path::Path;

use chrono::NaiveDate;
use serde::{Deserialize, Serialize};

use crate::clean::CleaningParams;
use crate::data::Dataset;
use crate::error::{PersistError, PlfError};
use crate::features::{feature_row, DayConditions, FeatureRow, PlfScale, Prepared};
use crate::models::{field_error, path_error};
use crate::models::{AnyModel, ModelKind, ModelParams, Regressor};

/// Version of the saved-model JSON format this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;

/// A trained model with its normalisation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Predictor {
    /// Always [`FORMAT_VERSION`] for a predictor of this build.
    pub format_version: u32,
    /// Bus line the model was trained for.
    pub line: u32,
    /// Last training date (inclusive).
    pub trained_to: NaiveDate,
    /// Number of training rows (date, hour).
    pub train_rows: usize,
    /// P_ref of training.
    pub scale: PlfScale,
    /// Service hours and outage rule of training.
    pub cleaning: CleaningParams,
    /// The fitted model.
    pub model: AnyModel,
}

/// The fields of a saved [`Predictor`] other than its model (read separately, with paths).
#[derive(Deserialize)]
struct PredictorHeader {
    format_version: u32,
    line: u32,
    trained_to: NaiveDate,
    train_rows: usize,
    scale: PlfScale,
    cleaning: CleaningParams,
}

impl Predictor {
    /// Trains `kind` on the clean days of `data` up to and including `train_to`.
    pub fn train(
        data: &Dataset,
        train_to: NaiveDate,
        kind: ModelKind,
        params: &ModelParams,
        cleaning: &CleaningParams,
    ) -> Result<Self, PlfError> {
        let prep = Prepared::new(data, train_to, None, cleaning)?;
        Self::from_prepared(data.line, train_to, &prep, kind, params)
    }

    /// Trains `kind` on already prepared training samples.
    pub fn from_prepared(
        line: u32,
        train_to: NaiveDate,
        prep: &Prepared,
        kind: ModelKind,
        params: &ModelParams,
    ) -> Result<Self, PlfError> {
        let model = params.fit(kind, &prep.train.x(), &prep.train.y())?;
        Ok(Self {
            format_version: FORMAT_VERSION,
            line,
            trained_to: train_to,
            train_rows: prep.train.len(),
            scale: prep.scale,
            cleaning: prep.cleaning_params.clone(),
            model,
        })
    }

    /// Predicted PLF fraction in [0, 1] for (date, hour) under the day's conditions
    /// (calendar day type and weather, e.g. a forecast). `hour` is 0..=23 and must be a
    /// service hour of training.
    pub fn predict(&self, date: NaiveDate, hour: u8, day: &DayConditions) -> Result<f64, PlfError> {
        if !self.cleaning.is_service_hour(hour) {
            return Err(PlfError::HourOutsideService {
                hour,
                first: self.cleaning.first_service_hour,
                last: self.cleaning.last_service_hour,
            });
        }
        Ok(self.predict_row(&feature_row(date, hour, day)))
    }

    /// Predicted PLF for (date, hour), taking the day's conditions from a dataset (its
    /// weather and calendar); an error if the dataset lacks either for `date`.
    pub fn predict_in(&self, data: &Dataset, date: NaiveDate, hour: u8) -> Result<f64, PlfError> {
        let day = DayConditions::from_dataset(data, date)?;
        self.predict(date, hour, &day)
    }

    /// Predicted PLF fraction for a ready feature row, clipped to [0, 1].
    #[inline]
    pub fn predict_row(&self, x: &FeatureRow) -> f64 {
        self.model.predict_row(x).clamp(0.0, 1.0)
    }

    /// Predicted hourly boardings (passengers/h) for (date, hour).
    pub fn predict_passengers(
        &self,
        date: NaiveDate,
        hour: u8,
        day: &DayConditions,
    ) -> Result<f64, PlfError> {
        Ok(self.scale.to_passengers(self.predict(date, hour, day)?))
    }

    /// JSON text of the predictor.
    pub fn to_json(&self) -> String {
        // Serialising plain structs of numbers and strings cannot fail.
        serde_json::to_string(self).unwrap_or_default()
    }

    /// Reads a predictor from JSON. The `format_version` is checked before anything else, then
    /// every field; a field of the wrong type is [`PersistError::Field`] naming its path
    /// (`model.trees[0].nodes[2].feature`), and a model that would hang or panic at prediction
    /// time (a cycle in a tree, wrong shapes, NaN weights, ...) is
    /// [`PersistError::InvalidModel`].
    pub fn from_json(text: &str) -> Result<Self, PersistError> {
        let mut value: serde_json::Value = serde_json::from_str(text)?;
        let version = value
            .get("format_version")
            .and_then(serde_json::Value::as_u64)
            .ok_or(PersistError::MissingVersion)?;
        if version != u64::from(FORMAT_VERSION) {
            return Err(PersistError::WrongVersion {
                found: version,
                expected: FORMAT_VERSION,
            });
        }
        let model = value
            .as_object_mut()
            .and_then(|o| o.remove("model"))
            .ok_or_else(|| field_error("model".into(), "missing: expected the fitted model"))?;
        let model = AnyModel::from_json_value(model, "model.")?;
        let h: PredictorHeader =
            serde_path_to_error::deserialize(value).map_err(|e| path_error("", e))?;
        Ok(Self {
            format_version: h.format_version,
            line: h.line,
            trained_to: h.trained_to,
            train_rows: h.train_rows,
            scale: h.scale,
            cleaning: h.cleaning,
            model,
        })
    }

    /// Writes the predictor to a JSON file.
    pub fn save(&self, path: &Path) -> Result<(), PersistError> {
        std::fs::write(path, self.to_json()).map_err(|source| PersistError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Loads a predictor from a JSON file.
    pub fn load(path: &Path) -> Result<Self, PersistError> {
        let text = std::fs::read_to_string(path).map_err(|source| PersistError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_json(&text)
    }
}
