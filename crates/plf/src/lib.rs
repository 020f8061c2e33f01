//! Passenger load factor (PLF) prediction for the cloud energy-management strategy (§3.1,
//! §4.3-4.4 of the paper).
//!
//! - [`data`]: typed loaders for hourly boardings, daily weather and the holiday calendar, and
//!   the [`Dataset`] of one line (also from a data directory: [`Dataset::load_dir`]);
//! - [`synth`]: the deterministic synthetic history used when no data is given;
//! - [`clean`]: outage-day removal;
//! - [`features`]: the nine features of Fig. 21 and the PLF normalisation ([`PlfScale`]);
//! - [`models`]: the four predictors (average, regression tree, GBDT, perceptron) behind
//!   [`Regressor`], with parameters checked through `linfa::ParamGuard`; they also implement
//!   linfa's `Fit` (on a `linfa::DatasetBase`, see [`SampleSet::to_linfa`]) and
//!   `PredictInplace`, and validate themselves when loaded from a file;
//! - [`predictor`]: a trained, JSON-persisted model with its P_ref ([`Predictor`]);
//! - [`eval`] and [`tune`]: Table 5, Fig. 20-21 and time-ordered cross-validation;
//! - [`scenario`]: true vs predicted PLF for chosen hours of one day (§4.5).
//!
//! PLF is a fraction in [0, 1] everywhere inside; errors are printed in percentage points.

pub mod clean;
pub mod data;
pub mod error;
pub mod eval;
pub mod features;
pub mod models;
pub mod predictor;
mod rng;
pub mod scenario;
pub mod synth;
pub mod tune;

pub use clean::{CleanReport, CleaningParams, DropReason, DroppedDay};
pub use data::{
    Boardings, Calendar, DailyWeather, Dataset, DayType, HourlyCount, WeatherCondition,
    WeatherTable,
};
pub use error::{
    DataError, InvalidModel, ModelError, ParamError, ParseReason, PersistError, PlfError,
};
pub use eval::{evaluate, EvalConfig, Evaluation};
pub use features::{
    feature_row, DayConditions, FeatureRow, PlfScale, Prepared, SampleSet, FEATURE_NAMES,
    N_FEATURES,
};
pub use models::{AnyModel, Fit, ModelKind, ModelParams, Regressor};
pub use predictor::{Predictor, FORMAT_VERSION};
pub use scenario::{peak_offpeak, peak_offpeak_with, HourPlf};
pub use synth::SynthParams;

/// The embedded default dataset: the synthetic history with default parameters.
pub fn synthetic_dataset() -> Dataset {
    synth::generate(&SynthParams::default())
}
