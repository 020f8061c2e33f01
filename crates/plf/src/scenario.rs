//! The core simulation's PLF input (§4.5): true and GBDT-predicted PLF for chosen hours of
//! one day.
//!
//! [`peak_offpeak`] trains a GBDT on the clean days *before* the date (P_ref from those days),
//! then returns, for each requested hour, the true PLF from the data on that date and the
//! prediction. The paper uses 2014-12-15 at 08:00 (peak) and 12:00 (off-peak).

use chrono::NaiveDate;
use serde::{Deserialize, Serialize};

use crate::clean::CleaningParams;
use crate::data::Dataset;
use crate::error::PlfError;
use crate::features::{feature_row, DayConditions};
use crate::models::{GbdtParams, ModelKind, ModelParams};
use crate::predictor::Predictor;

/// True and predicted PLF of one hour.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HourPlf {
    /// Hour of day (the row covers hour:00..hour:59).
    pub hour: u8,
    /// PLF from the data, fraction in [0, 1] (count / P_ref, clipped).
    pub true_plf: f64,
    /// GBDT prediction, fraction in [0, 1].
    pub predicted_plf: f64,
}

/// [`peak_offpeak_with`] with the shipped GBDT and cleaning defaults.
pub fn peak_offpeak(
    data: &Dataset,
    date: NaiveDate,
    hours: &[u8],
) -> Result<Vec<HourPlf>, PlfError> {
    peak_offpeak_with(
        data,
        date,
        hours,
        &GbdtParams::default(),
        &CleaningParams::default(),
    )
}

/// True and GBDT-predicted PLF for `hours` of `date`, training on the clean days before `date`.
///
/// Errors: `date` has no rows ([`PlfError::DateNotInData`]), an hour has no row on `date`
/// ([`PlfError::HourNotInData`]), no clean day before `date` ([`PlfError::NoTrainingData`]),
/// or no weather/calendar for `date`.
pub fn peak_offpeak_with(
    data: &Dataset,
    date: NaiveDate,
    hours: &[u8],
    gbdt: &GbdtParams,
    cleaning: &CleaningParams,
) -> Result<Vec<HourPlf>, PlfError> {
    let Some((first, last)) = data.boardings().date_span() else {
        return Err(PlfError::BadRange("the dataset has no rows".into()));
    };
    if data.boardings().day(date).next().is_none() {
        return Err(PlfError::DateNotInData { date, first, last });
    }
    for &hour in hours {
        if data.boardings().get(date, hour).is_none() {
            return Err(PlfError::HourNotInData { date, hour });
        }
    }
    let train_to = date
        .pred_opt()
        .ok_or(PlfError::NoTrainingData { last_day: date })?;
    let params = ModelParams {
        gbdt: gbdt.clone(),
        ..ModelParams::default()
    };
    let predictor = Predictor::train(data, train_to, ModelKind::Gbdt, &params, cleaning)?;
    let day = DayConditions::from_dataset(data, date)?;
    hours
        .iter()
        .map(|&hour| {
            let count = data
                .boardings()
                .get(date, hour)
                .ok_or(PlfError::HourNotInData { date, hour })?;
            Ok(HourPlf {
                hour,
                true_plf: predictor.scale.to_plf(count),
                predicted_plf: predictor.predict_row(&feature_row(date, hour, &day)),
            })
        })
        .collect()
}
