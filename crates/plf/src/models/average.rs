//! The average model of §3.1.2: the hourly mean PLF by day of week (Fig. 5's red lines).
//!
//! It reads only the time-of-day and day-of-week features. A (day-of-week, hour) cell with
//! no training row falls back to the mean of that hour over all days, then to the overall
//! mean; the fallbacks are part of the model, not a guess at prediction time.

use serde::{Deserialize, Serialize};

use super::{check_training_set, Fit, Regressor};
use crate::error::ModelError;
use crate::features::{FeatureRow, F_DAY_OF_WEEK, F_TIME_OF_DAY};

/// The average model has no hyperparameters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct AverageParams {}

/// Hourly mean PLF by ISO day of week.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AverageModel {
    /// `table[dow - 1][hour]`: mean PLF, with fallbacks filled in (7 × 24).
    table: Vec<Vec<f64>>,
}

impl AverageModel {
    /// The mean PLF for an ISO day of week (1 = Monday) and hour.
    pub fn mean(&self, iso_weekday: usize, hour: usize) -> f64 {
        self.table[(iso_weekday.clamp(1, 7)) - 1][hour.min(23)]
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
        let mut sum = vec![[0.0f64; 24]; 7];
        let mut cnt = vec![[0usize; 24]; 7];
        let mut hour_sum = [0.0f64; 24];
        let mut hour_cnt = [0usize; 24];
        for (r, &v) in x.iter().zip(y) {
            let d = (r[F_DAY_OF_WEEK] as usize).clamp(1, 7) - 1;
            let h = (r[F_TIME_OF_DAY] as usize).min(23);
            sum[d][h] += v;
            cnt[d][h] += 1;
            hour_sum[h] += v;
            hour_cnt[h] += 1;
        }
        let overall = y.iter().sum::<f64>() / y.len() as f64;
        let table = (0..7)
            .map(|d| {
                (0..24)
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
}
