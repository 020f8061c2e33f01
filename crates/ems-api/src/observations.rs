//! Wire types of the vehicle-to-cloud loop: observations an operator posts (hourly boardings,
//! daily weather), what the service answers (a batch accepted whole, or rejected whole with
//! every bad row and its reason), and the retraining report.

use serde::{Deserialize, Serialize};

#[cfg(feature = "openapi")]
use utoipa::ToSchema;

use crate::ErrorDetail;

/// One hour of boardings on a line (`POST /v1/observations/boardings`, JSON; the CSV form has
/// the columns `line,date,hour,passengers`). Numbers are signed on the wire so that a bad one
/// is reported with its row instead of failing the parse.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
#[serde(deny_unknown_fields)]
pub struct BoardingRow {
    /// Bus line (the one the service serves).
    pub line: i64,
    /// Local date, `YYYY-MM-DD`.
    pub date: String,
    /// Hour of day 0..=23: the row covers hour:00..hour:59.
    pub hour: i64,
    /// Boardings (card swipes) on the whole line in that hour, passengers.
    pub passengers: i64,
}

/// One day's weather record or forecast (`POST /v1/observations/weather`, JSON; the CSV form
/// is the weather file's, columns found by name).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
#[serde(deny_unknown_fields)]
pub struct WeatherRow {
    /// `YYYY-MM-DD`.
    pub date: String,
    /// Daytime and night weather in English, e.g. `sunny`, `cloudy`, `light rain`.
    pub weather_day: String,
    pub weather_night: String,
    /// Highest and lowest temperature of the day, °C.
    pub temp_high_c: f64,
    pub temp_low_c: f64,
    /// Upper bounds of the day and night wind-force ranges, Beaufort.
    pub wind_force_day: i64,
    pub wind_force_night: i64,
}

/// A batch stored whole.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct ObservationAck {
    /// Always true: the whole batch is stored (durably) when this answer is sent.
    pub accepted: bool,
    /// Rows in the batch.
    pub rows: u64,
    /// Rows new to the store, rows that replaced another value, rows identical to the stored
    /// row (a re-send: idempotent, never doubled).
    pub inserted: u64,
    pub replaced: u64,
    pub unchanged: u64,
}

/// One rejected row.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct RejectedRow {
    /// 1-based row of the batch (JSON: index + 1; CSV: line number, the header is line 1).
    pub row: u64,
    /// The field at fault.
    pub field: String,
    /// Why.
    pub reason: String,
}

/// A batch rejected whole (422): nothing of it was stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct ObservationRejection {
    pub error: ErrorDetail,
    /// Always false.
    pub accepted: bool,
    /// Every bad row (at most 1000 listed).
    pub rejected: Vec<RejectedRow>,
}

/// `GET /v1/observations`: what the store holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct ObservationCounts {
    /// Stored boardings rows of the service's line.
    pub boardings: u64,
    /// Stored weather records (dates).
    pub weather: u64,
    /// Stored bus loads (per bus, hour and source).
    pub bus_loads: u64,
    /// Retrains run since start, and how many promoted their candidate.
    pub retrains: u64,
    pub promoted: u64,
}

/// `POST /v1/models/retrain` body (optional).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
#[serde(deny_unknown_fields)]
pub struct RetrainRequest {
    /// Learner of the candidate (`average`, `tree`, `gbdt`, `nn`); default the service's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plf_kind: Option<String>,
}

/// What a retrain did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct RetrainReport {
    /// False when there was nothing new to learn (no complete day after the active model's).
    pub trained: bool,
    /// The candidate's registered version.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub candidate_version: Option<u64>,
    /// True when the candidate became the active model.
    pub promoted: bool,
    /// The active model after the retrain.
    pub active_version: u64,
    /// Validation days (inclusive), `YYYY-MM-DD`: the most recent week of complete days that
    /// neither the candidate's validation fit nor the active model trained on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation_from: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation_to: Option<String>,
    /// RMSE on those days' service hours, PLF percentage points (in the active model's P_ref).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub challenger_rmse_pp: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub champion_rmse_pp: Option<f64>,
    /// Why it was or was not promoted.
    pub reason: String,
}
