//! The average model of §3.1.2: the hourly mean PLF by day of week (Fig. 5's red lines).
//!
//! It reads only the time-of-day and day-of-week features. A (day-of-week, hour) cell with
//! no training row falls back to the mean of that hour over all days, then to the overall
//! mean; the fallbacks are part of the model, not a guess at prediction time.

use serde::{Deserialize, Serialize};

use super::{check_training_set, Fit, Regressor};
use crate::error::{InvalidModel, ModelError};
use crate::features::{FeatureRow, F_DAY_OF_WEEK, F_TIME_OF_DAY};

/// The average model has no hyperparameters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct AverageParams {}

/// Hourly mean PLF by ISO day of week. Deserialising one validates it
/// ([`AverageModel::validate`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RawAverage")]
pub struct AverageModel {
    /// `table[dow - 1][hour]`: mean PLF, with fallbacks filled in (7 × 24).
    table: Vec<Vec<f64>>,
}

/// Days of week in the table.
const N_DAYS: usize = 7;
/// Hours of day in the table.
const N_HOURS: usize = 24;

/// The serialised fields of an [`AverageModel`], not yet validated.
#[derive(Deserialize)]
pub(crate) struct RawAverage {
    table: Vec<Vec<f64>>,
}

impl TryFrom<RawAverage> for AverageModel {
    type Error = InvalidModel;

    fn try_from(raw: RawAverage) -> Result<Self, InvalidModel> {
        let m = AverageModel { table: raw.table };
        m.validate()?;
        Ok(m)
    }
}

impl AverageModel {
    /// Checks that the table has 7 rows (Monday..Sunday) of 24 finite hourly means.
    pub fn validate(&self) -> Result<(), InvalidModel> {
        if self.table.len() != N_DAYS {
            return Err(InvalidModel::Shape {
                path: "table".into(),
                found: self.table.len(),
                expected: N_DAYS,
            });
        }
        for (d, row) in self.table.iter().enumerate() {
            if row.len() != N_HOURS {
                return Err(InvalidModel::Shape {
                    path: format!("table[{d}]"),
                    found: row.len(),
                    expected: N_HOURS,
                });
            }
            for (h, &v) in row.iter().enumerate() {
                InvalidModel::check_finite(|| format!("table[{d}][{h}]"), v)?;
            }
        }
        Ok(())
    }

    /// The mean PLF for an ISO day of week (1 = Monday) and hour.
    pub fn mean(&self, iso_weekday: usize, hour: usize) -> f64 {
        self.table[iso_weekday.clamp(1, N_DAYS) - 1][hour.min(N_HOURS - 1)]
    }
}

impl Regressor for AverageModel {
    fn name(&self) -> &'static str {
        "average"
    }

    fn predict_row(&self, x: &FeatureRow) -> f64 {
        self.mean(x[F_DAY_OF_WEEK] as usize, x[F_TIME_OF_DAY] as usize)
    }
}

impl Fit for AverageParams {
    type Model = AverageModel;

    fn fit(&self, x: &[FeatureRow], y: &[f64]) -> Result<AverageModel, ModelError> {
        check_training_set("average", x, y)?;
        let mut sum = vec![[0.0f64; N_HOURS]; N_DAYS];
        let mut cnt = vec![[0usize; N_HOURS]; N_DAYS];
        let mut hour_sum = [0.0f64; N_HOURS];
        let mut hour_cnt = [0usize; N_HOURS];
        for (r, &v) in x.iter().zip(y) {
            let d = (r[F_DAY_OF_WEEK] as usize).clamp(1, N_DAYS) - 1;
            let h = (r[F_TIME_OF_DAY] as usize).min(N_HOURS - 1);
            sum[d][h] += v;
            cnt[d][h] += 1;
            hour_sum[h] += v;
            hour_cnt[h] += 1;
        }
        let overall = y.iter().sum::<f64>() / y.len() as f64;
        let table = (0..N_DAYS)
            .map(|d| {
                (0..N_HOURS)
                    .map(|h| {
                        if cnt[d][h] > 0 {
                            sum[d][h] / cnt[d][h] as f64
                        } else if hour_cnt[h] > 0 {
                            hour_sum[h] / hour_cnt[h] as f64
                        } else {
                            overall
                        }
                    })
                    .collect()
            })
            .collect();
        Ok(AverageModel { table })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::N_FEATURES;

    fn row(dow: f64, hour: f64) -> FeatureRow {
        let mut r = [0.0; N_FEATURES];
        r[F_DAY_OF_WEEK] = dow;
        r[F_TIME_OF_DAY] = hour;
        r
    }

    #[test]
    fn predicts_the_mean_of_each_weekday_hour_cell() {
        let x = vec![row(1.0, 8.0), row(1.0, 8.0), row(2.0, 8.0), row(1.0, 9.0)];
        let y = vec![0.4, 0.6, 0.9, 0.2];
        let m = AverageParams::default().fit(&x, &y).unwrap();
        assert!((m.predict_row(&row(1.0, 8.0)) - 0.5).abs() < 1e-12);
        assert!((m.predict_row(&row(2.0, 8.0)) - 0.9).abs() < 1e-12);
        // Fallback: Wednesday 08:00 unseen -> mean of all 08:00 rows.
        assert!((m.predict_row(&row(3.0, 8.0)) - (0.4 + 0.6 + 0.9) / 3.0).abs() < 1e-12);
        // Fallback: hour 12 unseen -> overall mean.
        assert!((m.predict_row(&row(1.0, 12.0)) - 0.525).abs() < 1e-12);
        assert!(m.feature_importance().is_none());
    }

    #[test]
    fn validate_rejects_a_non_finite_mean() {
        let m = AverageParams::default()
            .fit(&[row(1.0, 8.0)], &[0.5])
            .unwrap();
        m.validate().unwrap();
        let mut bad = m;
        bad.table[6][23] = f64::NAN;
        assert!(matches!(
            bad.validate(),
            Err(InvalidModel::NonFinite { path, .. }) if path == "table[6][23]"
        ));
    }
}
