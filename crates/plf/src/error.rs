//! Typed errors of the `plf` crate.
//!
//! Input errors name the file (or source), the 1-based line and what was expected, so a user
//! can fix the input without reading code. Model and parameter errors name the parameter.

use std::path::PathBuf;

use chrono::NaiveDate;
use thiserror::Error;

/// Why one line of an input file was rejected.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ParseReason {
    /// The header line is not the expected one.
    #[error("bad header: expected `{expected}`, found `{found}`")]
    BadHeader { expected: String, found: String },
    /// A required column is absent from the header.
    #[error("missing column `{0}` in the header")]
    MissingColumn(String),
    /// The line has the wrong number of fields (commas inside quotes do not separate).
    #[error("expected {expected} comma-separated fields, found {found}")]
    FieldCount { expected: usize, found: usize },
    /// A field could not be parsed.
    #[error("bad {field} `{value}`: expected {expected}")]
    BadValue {
        field: &'static str,
        value: String,
        expected: &'static str,
    },
    /// The same key (date, or date and hour) appears twice.
    #[error("duplicate {key} (first seen on line {first_line})")]
    Duplicate { key: String, first_line: usize },
    /// A weather word that the fixed code table does not know.
    #[error("unknown weather word `{0}` (known: {known})", known = crate::data::WeatherCondition::known_words())]
    UnknownWeather(String),
    /// Fields that contradict each other (e.g. a weekday that is not the date's weekday).
    #[error("inconsistent fields: {0}")]
    Inconsistent(String),
    /// The CSV reader could not read the line as a record (what it reported).
    #[error("malformed CSV record: {0}")]
    Malformed(String),
}

/// Errors while reading or assembling passenger, weather and calendar data.
#[derive(Debug, Error)]
pub enum DataError {
    /// The file could not be read.
    #[error("cannot read {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// One line of a file was rejected.
    #[error("{source_name}:{line}: {reason}")]
    Parse {
        /// File name or other description of the input.
        source_name: String,
        /// 1-based line number (the header is line 1).
        line: usize,
        reason: ParseReason,
    },
    /// The input has no header line / no content.
    #[error("{source_name}: empty input (expected a header line)")]
    Empty { source_name: String },
    /// A date has boardings but no weather row: features cannot be built, and we do not guess.
    #[error("no weather for {date}, which has boardings (the weather file must cover every boarding date)")]
    MissingWeather { date: NaiveDate },
    /// A date has boardings but no calendar row.
    #[error("no calendar entry for {date}, which has boardings (the calendar must cover every boarding date)")]
    MissingCalendar { date: NaiveDate },
}

/// A parameter set failed validation (checked once, linfa style).
#[derive(Debug, Clone, PartialEq, Error)]
#[error("invalid parameter {param} = {value}: expected {expected}")]
pub struct ParamError {
    pub param: &'static str,
    pub value: String,
    pub expected: &'static str,
}

impl ParamError {
    pub(crate) fn new(param: &'static str, value: impl ToString, expected: &'static str) -> Self {
        Self {
            param,
            value: value.to_string(),
            expected,
        }
    }
}

/// Errors while fitting a model.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ModelError {
    #[error("cannot fit {model}: the training set is empty")]
    EmptyTrainingSet { model: &'static str },
    #[error("cannot fit {model}: {features} feature rows but {targets} targets")]
    LengthMismatch {
        model: &'static str,
        features: usize,
        targets: usize,
    },
    #[error(
        "cannot fit {model}: the records have {found} columns, expected the {expected} features"
    )]
    WrongFeatureCount {
        model: &'static str,
        expected: usize,
        found: usize,
    },
    #[error("cannot fit {model}: non-finite value in row {row}")]
    NonFinite { model: &'static str, row: usize },
    #[error("{model} diverged during training (non-finite loss at epoch {epoch})")]
    Diverged { model: &'static str, epoch: usize },
}

/// What is wrong with a model read from a file. `path` locates the offending value inside the
/// model's JSON object (`trees[3].nodes[5].left`), so the file can be inspected or fixed.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum InvalidModel {
    /// A list the model cannot work without is empty (no trees, no tree nodes).
    #[error("`{path}` is empty: expected {expected}")]
    Empty {
        path: String,
        expected: &'static str,
    },
    /// A value outside what the model can use (a child index, a feature index, a width).
    #[error("`{path}` = {value}: expected {expected}")]
    OutOfRange {
        path: String,
        value: String,
        expected: String,
    },
    /// A NaN or infinite number where prediction needs a finite one.
    #[error("`{path}` = {value}: expected a finite number")]
    NonFinite { path: String, value: f64 },
    /// A table with the wrong number of entries.
    #[error("`{path}` has {found} entries, expected {expected}")]
    Shape {
        path: String,
        found: usize,
        expected: usize,
    },
    /// The perceptron's parameter vector does not fit its layer sizes.
    #[error("`theta` has {found} weights and biases but layer sizes {sizes:?} need {expected}: the layers do not chain")]
    LayerMismatch {
        sizes: Vec<usize>,
        found: usize,
        expected: usize,
    },
}

impl InvalidModel {
    pub(crate) fn out_of_range(
        path: String,
        value: impl ToString,
        expected: impl Into<String>,
    ) -> Self {
        Self::OutOfRange {
            path,
            value: value.to_string(),
            expected: expected.into(),
        }
    }

    /// An error for `value` at `path` unless it is finite.
    pub(crate) fn check_finite(path: impl FnOnce() -> String, value: f64) -> Result<(), Self> {
        if value.is_finite() {
            Ok(())
        } else {
            Err(Self::NonFinite {
                path: path(),
                value,
            })
        }
    }
}

/// Errors while saving or loading a trained predictor.
#[derive(Debug, Error)]
pub enum PersistError {
    #[error("cannot read or write {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("model file is not valid JSON for a PLF predictor: {0}")]
    Json(#[from] serde_json::Error),
    /// A field of the file has the wrong type or is missing; `path` names it
    /// (`model.trees[0].nodes[2].feature`).
    #[error("model file: bad field `{path}`: {source}")]
    Field {
        path: String,
        #[source]
        source: serde_json::Error,
    },
    /// The file parses but its model is unusable (a cycle in a tree, wrong shapes, NaN, ...).
    #[error("model file holds an invalid {kind} model: {source}")]
    InvalidModel {
        kind: &'static str,
        #[source]
        source: InvalidModel,
    },
    #[error("model file has no integer `format_version` field")]
    MissingVersion,
    #[error("model file format_version {found} is not supported (this build reads {expected})")]
    WrongVersion { found: u64, expected: u32 },
}

/// Any error of the `plf` crate.
#[derive(Debug, Error)]
pub enum PlfError {
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Param(#[from] ParamError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    Persist(#[from] PersistError),
    /// An error raised by linfa itself (its `Fit` trait requires the conversion; the fits of
    /// this crate report their own errors).
    #[error(transparent)]
    Linfa(#[from] linfa::Error),
    /// No usable (clean) training day before the given date.
    #[error("no clean training day on or before {last_day}")]
    NoTrainingData { last_day: NaiveDate },
    /// The training data has no positive count, so P_ref is undefined.
    #[error("the training period has no positive hourly count: P_ref undefined")]
    ZeroReference,
    /// The requested date has no boardings in the data.
    #[error("{date} has no boardings in the data (data covers {first}..{last})")]
    DateNotInData {
        date: NaiveDate,
        first: NaiveDate,
        last: NaiveDate,
    },
    /// The requested hour has no row on that date.
    #[error("{date} has no boardings row for hour {hour}")]
    HourNotInData { date: NaiveDate, hour: u8 },
    /// The test range holds no clean test row.
    #[error("the test range {from}..{to} has no clean rows")]
    EmptyTestRange { from: NaiveDate, to: NaiveDate },
    /// A date range whose end is before its start, or a test range overlapping training.
    #[error("bad date range: {0}")]
    BadRange(String),
    /// An hour outside the service hours the model was trained on.
    #[error("hour {hour} is outside the trained service hours {first}..={last}")]
    HourOutsideService { hour: u8, first: u8, last: u8 },
    /// No weather/calendar for a date asked of a predictor.
    #[error("cannot build features for {date}: {what}")]
    NoConditions { date: NaiveDate, what: &'static str },
}
