//! Cleaning: drop outage days before training, and say which and why.
//!
//! A day is dropped when:
//! - it has no row at all although it lies between the first and last date of the data;
//! - any service hour (default 06..=21) has no row;
//! - its total over the service hours is below a fraction (default 20 %) of the median
//!   daily total. The median is taken over the *reference* days (the training range) only,
//!   so test days never influence what counts as an outage.
//!
//! Rows outside the service hours are ignored (counted in the report), never used.

use chrono::NaiveDate;
use serde::{Deserialize, Serialize};

use crate::data::Boardings;
use crate::error::ParamError;

/// Cleaning parameters (defaults: outage days below 20 % of the median total, service
/// hours 06-21).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CleaningParams {
    /// First service hour (inclusive), 0..=23.
    pub first_service_hour: u8,
    /// Last service hour (inclusive), 0..=23.
    pub last_service_hour: u8,
    /// A day whose total is below this fraction of the median daily total is an outage.
    pub min_total_fraction_of_median: f64,
}

impl Default for CleaningParams {
    fn default() -> Self {
        Self {
            first_service_hour: 6,
            last_service_hour: 21,
            min_total_fraction_of_median: 0.2,
        }
    }
}

impl CleaningParams {
    /// Checks the parameters.
    pub fn check(&self) -> Result<(), ParamError> {
        if self.last_service_hour > 23 || self.first_service_hour > self.last_service_hour {
            return Err(ParamError::new(
                "service hours",
                format!("{}..={}", self.first_service_hour, self.last_service_hour),
                "first <= last <= 23",
            ));
        }
        if !(0.0..1.0).contains(&self.min_total_fraction_of_median) {
            return Err(ParamError::new(
                "min_total_fraction_of_median",
                self.min_total_fraction_of_median,
                "a fraction in [0, 1)",
            ));
        }
        Ok(())
    }

    /// The service hours, ascending.
    pub fn service_hours(&self) -> impl Iterator<Item = u8> + Clone {
        self.first_service_hour..=self.last_service_hour
    }

    /// True if `hour` is a service hour.
    pub fn is_service_hour(&self, hour: u8) -> bool {
        (self.first_service_hour..=self.last_service_hour).contains(&hour)
    }
}

/// Why a day was dropped.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum DropReason {
    /// No row at all on that date.
    NoRows,
    /// These service hours have no row.
    MissingHours { hours: Vec<u8> },
    /// The day's total is below the threshold.
    LowTotal {
        total_passengers: u64,
        threshold_passengers: f64,
    },
}

impl std::fmt::Display for DropReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::NoRows => write!(f, "no rows"),
            Self::MissingHours { hours } => write!(f, "missing hours {hours:?}"),
            Self::LowTotal {
                total_passengers,
                threshold_passengers,
            } => write!(
                f,
                "daily total {total_passengers} below outage threshold {threshold_passengers:.0}"
            ),
        }
    }
}

/// A dropped day and the reason.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DroppedDay {
    pub date: NaiveDate,
    #[serde(flatten)]
    pub reason: DropReason,
}

/// Result of cleaning.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CleanReport {
    /// Days kept (all service hours present, total above threshold), ascending.
    pub kept: Vec<NaiveDate>,
    /// Days dropped, ascending.
    pub dropped: Vec<DroppedDay>,
    /// Median daily total over the reference days with all service hours, passengers.
    pub median_daily_total: f64,
    /// Rows outside the service hours, ignored.
    pub rows_outside_service_hours: usize,
}

impl CleanReport {
    /// True if the day was kept.
    pub fn is_kept(&self, date: NaiveDate) -> bool {
        self.kept.binary_search(&date).is_ok()
    }
}

/// Cleans the boardings. The median daily total is computed over days `<= reference_to`
/// (all days if `None`); the thresholds are applied to every day.
pub fn clean(
    boardings: &Boardings,
    reference_to: Option<NaiveDate>,
    params: &CleaningParams,
) -> Result<CleanReport, ParamError> {
    params.check()?;
    let mut report = CleanReport {
        kept: Vec::new(),
        dropped: Vec::new(),
        median_daily_total: 0.0,
        rows_outside_service_hours: 0,
    };
    let Some((first, last)) = boardings.date_span() else {
        return Ok(report);
    };
    // (date, total over service hours, missing service hours)
    let mut days: Vec<(NaiveDate, u64, Vec<u8>)> = Vec::new();
    for date in first.iter_days().take_while(|d| *d <= last) {
        let mut total = 0u64;
        let mut present = [false; 24];
        let mut any = false;
        for (h, c) in boardings.day(date) {
            any = true;
            if params.is_service_hour(h) {
                total += u64::from(c);
                present[usize::from(h)] = true;
            } else {
                report.rows_outside_service_hours += 1;
            }
        }
        if !any {
            report.dropped.push(DroppedDay {
                date,
                reason: DropReason::NoRows,
            });
            continue;
        }
        let missing: Vec<u8> = params
            .service_hours()
            .filter(|h| !present[usize::from(*h)])
            .collect();
        days.push((date, total, missing));
    }
    let mut totals: Vec<f64> = days
        .iter()
        .filter(|(d, _, m)| m.is_empty() && reference_to.is_none_or(|r| *d <= r))
        .map(|(_, t, _)| *t as f64)
        .collect();
    report.median_daily_total = median(&mut totals);
    let threshold = params.min_total_fraction_of_median * report.median_daily_total;
    for (date, total, missing) in days {
        if !missing.is_empty() {
            report.dropped.push(DroppedDay {
                date,
                reason: DropReason::MissingHours { hours: missing },
            });
        } else if (total as f64) < threshold {
            report.dropped.push(DroppedDay {
                date,
                reason: DropReason::LowTotal {
                    total_passengers: total,
                    threshold_passengers: threshold,
                },
            });
        } else {
            report.kept.push(date);
        }
    }
    report.dropped.sort_by_key(|d| d.date);
    Ok(report)
}

/// Median of a slice (sorted in place); 0 for an empty slice.
pub(crate) fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}
