//! The paper's nine features (Fig. 21 order), PLF normalisation, and sample sets.
//!
//! | index | feature | value |
//! |---|---|---|
//! | 0 | time-of-day | hour 0..=23 |
//! | 1 | holiday | `1 - is_workday` (weekends and public holidays are 1) |
//! | 2 | day-of-week | ISO weekday, 1 = Monday ..= 7 = Sunday |
//! | 3 | lowest temperature | °C |
//! | 4 | highest temperature | °C |
//! | 5 | average weather | mean of the day and night weather codes |
//! | 6 | daytime weather | code of [`WeatherCondition`](crate::data::WeatherCondition) |
//! | 7 | night weather | code |
//! | 8 | wind level | the larger of the day and night wind-force upper bounds, Beaufort |

use chrono::{Datelike, NaiveDate};
use ndarray::{Array1, Array2, Ix1};
use serde::{Deserialize, Serialize};

use crate::clean::{CleanReport, CleaningParams};
use crate::data::{DailyWeather, Dataset, DayType};
use crate::error::PlfError;

/// Number of features.
pub const N_FEATURES: usize = 9;

/// Feature names in Fig. 21 order.
pub const FEATURE_NAMES: [&str; N_FEATURES] = [
    "time_of_day",
    "holiday",
    "day_of_week",
    "temp_low_c",
    "temp_high_c",
    "weather_average",
    "weather_day",
    "weather_night",
    "wind_level",
];

/// Index of time-of-day in a [`FeatureRow`].
pub const F_TIME_OF_DAY: usize = 0;
/// Index of the holiday flag.
pub const F_HOLIDAY: usize = 1;
/// Index of day-of-week.
pub const F_DAY_OF_WEEK: usize = 2;

/// One feature vector.
pub type FeatureRow = [f64; N_FEATURES];

/// What must be known about a day to predict its PLF.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DayConditions {
    pub day_type: DayType,
    pub weather: DailyWeather,
}

impl DayConditions {
    /// The conditions of a date in a dataset, if the dataset has both weather and calendar for it.
    pub fn from_dataset(data: &Dataset, date: NaiveDate) -> Result<Self, PlfError> {
        let day_type = data.calendar().get(date).ok_or(PlfError::NoConditions {
            date,
            what: "no calendar entry",
        })?;
        let weather = *data.weather().get(date).ok_or(PlfError::NoConditions {
            date,
            what: "no weather row",
        })?;
        Ok(Self { day_type, weather })
    }
}

/// Builds the feature vector of (date, hour).
pub fn feature_row(date: NaiveDate, hour: u8, day: &DayConditions) -> FeatureRow {
    let w = &day.weather;
    let wd = f64::from(w.weather_day.code());
    let wn = f64::from(w.weather_night.code());
    [
        f64::from(hour),
        if day.day_type.is_workday() { 0.0 } else { 1.0 },
        f64::from(date.weekday().number_from_monday()),
        w.temp_low_c,
        w.temp_high_c,
        0.5 * (wd + wn),
        wd,
        wn,
        f64::from(w.wind_force_day.max(w.wind_force_night)),
    ]
}

/// PLF normalisation: `PLF = count / P_ref`, clipped to [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlfScale {
    /// The reference count: the largest hourly count of the training period, passengers/h.
    pub p_ref_passengers_per_hour: f64,
}

impl PlfScale {
    /// Fits P_ref as the maximum of the counts; error if there is no positive count.
    pub fn fit(counts: impl IntoIterator<Item = u32>) -> Result<Self, PlfError> {
        let max = counts.into_iter().max().unwrap_or(0);
        if max == 0 {
            return Err(PlfError::ZeroReference);
        }
        Ok(Self {
            p_ref_passengers_per_hour: f64::from(max),
        })
    }

    /// PLF fraction in [0, 1] of an hourly count.
    pub fn to_plf(&self, passengers: u32) -> f64 {
        (f64::from(passengers) / self.p_ref_passengers_per_hour).clamp(0.0, 1.0)
    }

    /// Hourly count of a PLF fraction.
    pub fn to_passengers(&self, plf: f64) -> f64 {
        plf * self.p_ref_passengers_per_hour
    }
}

/// One (date, hour) sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    pub date: NaiveDate,
    pub hour: u8,
    pub x: FeatureRow,
    /// True PLF fraction in [0, 1].
    pub plf: f64,
}

/// Samples in (date, hour) order.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SampleSet {
    pub samples: Vec<Sample>,
}

impl SampleSet {
    /// Builds the samples of the given days' service hours. Every day must be complete (as the
    /// cleaning step guarantees for kept days); hours without a row are skipped.
    pub fn build(
        data: &Dataset,
        days: &[NaiveDate],
        scale: &PlfScale,
        cleaning: &CleaningParams,
    ) -> Result<Self, PlfError> {
        let mut samples = Vec::new();
        for &date in days {
            let cond = DayConditions::from_dataset(data, date)?;
            for (hour, count) in data.boardings().day(date) {
                if !cleaning.is_service_hour(hour) {
                    continue;
                }
                samples.push(Sample {
                    date,
                    hour,
                    x: feature_row(date, hour, &cond),
                    plf: scale.to_plf(count),
                });
            }
        }
        Ok(Self { samples })
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// True if empty.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Feature rows.
    pub fn x(&self) -> Vec<FeatureRow> {
        self.samples.iter().map(|s| s.x).collect()
    }

    /// Targets (PLF fractions).
    pub fn y(&self) -> Vec<f64> {
        self.samples.iter().map(|s| s.plf).collect()
    }

    /// The samples as a linfa dataset: records `n × 9` in Fig. 21 order (named by
    /// [`FEATURE_NAMES`]) and PLF targets, for linfa's `Fit`, `Predict` and metrics.
    pub fn to_linfa(&self) -> linfa::Dataset<f64, f64, Ix1> {
        let records =
            Array2::from_shape_fn((self.len(), N_FEATURES), |(i, f)| self.samples[i].x[f]);
        let targets = Array1::from_iter(self.samples.iter().map(|s| s.plf));
        linfa::Dataset::new(records, targets).with_feature_names(FEATURE_NAMES.to_vec())
    }

    /// Distinct dates, ascending.
    pub fn dates(&self) -> Vec<NaiveDate> {
        let mut d: Vec<NaiveDate> = self.samples.iter().map(|s| s.date).collect();
        d.dedup();
        d
    }

    /// The samples whose date satisfies `keep`.
    pub fn filter_dates(&self, keep: impl Fn(NaiveDate) -> bool) -> Self {
        Self {
            samples: self
                .samples
                .iter()
                .filter(|s| keep(s.date))
                .copied()
                .collect(),
        }
    }
}

/// Training and test samples of one experiment, with the scale fitted on training only.
#[derive(Debug, Clone)]
pub struct Prepared {
    pub scale: PlfScale,
    pub train: SampleSet,
    pub test: SampleSet,
    /// Which days were kept and dropped.
    pub cleaning: CleanReport,
    /// The cleaning parameters used (service hours).
    pub cleaning_params: CleaningParams,
}

impl Prepared {
    /// Cleans, fits P_ref on the clean training days (`<= train_to`) and builds the samples of
    /// the clean training days and of the clean days in `test_from..=test_to`.
    pub fn new(
        data: &Dataset,
        train_to: NaiveDate,
        test_range: Option<(NaiveDate, NaiveDate)>,
        cleaning: &CleaningParams,
    ) -> Result<Self, PlfError> {
        if let Some((from, to)) = test_range {
            if to < from {
                return Err(PlfError::BadRange(format!(
                    "test range {from}..{to} ends before it starts"
                )));
            }
            if from <= train_to {
                return Err(PlfError::BadRange(format!(
                    "test range starts {from}, not after the training end {train_to}"
                )));
            }
        }
        let report = crate::clean::clean(data.boardings(), Some(train_to), cleaning)?;
        let train_days: Vec<NaiveDate> = report
            .kept
            .iter()
            .copied()
            .filter(|d| *d <= train_to)
            .collect();
        if train_days.is_empty() {
            return Err(PlfError::NoTrainingData { last_day: train_to });
        }
        let scale = PlfScale::fit(train_days.iter().flat_map(|&d| {
            data.boardings()
                .day(d)
                .filter(|(h, _)| cleaning.is_service_hour(*h))
                .map(|(_, c)| c)
        }))?;
        let train = SampleSet::build(data, &train_days, &scale, cleaning)?;
        let test = match test_range {
            Some((from, to)) => {
                let days: Vec<NaiveDate> = report
                    .kept
                    .iter()
                    .copied()
                    .filter(|d| (from..=to).contains(d))
                    .collect();
                let t = SampleSet::build(data, &days, &scale, cleaning)?;
                if t.is_empty() {
                    return Err(PlfError::EmptyTestRange { from, to });
                }
                t
            }
            None => SampleSet::default(),
        };
        Ok(Self {
            scale,
            train,
            test,
            cleaning: report,
            cleaning_params: cleaning.clone(),
        })
    }
}
