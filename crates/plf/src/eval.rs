//! Evaluation as in §4.3-4.4: RMSE per test day and total (eq. 33), the variance of the daily
//! RMSEs (eq. 34, N−1 denominator), fit time, GBDT feature importance (Fig. 21) and a learning
//! curve (Fig. 20).
//!
//! Errors are reported in PLF percentage points (pp): the models work in fractions and the
//! conversion happens here, at the edge. Variances are in pp².

use std::collections::BTreeMap;
use std::time::Instant;

use chrono::NaiveDate;
use serde::{Deserialize, Serialize};

use crate::clean::{CleaningParams, DroppedDay};
use crate::data::Dataset;
use crate::error::PlfError;
use crate::features::{Prepared, SampleSet, FEATURE_NAMES};
use crate::models::{AnyModel, ModelKind, ModelParams, Regressor};
use crate::rng::{seeded, shuffle, SplitMix64};
use crate::tune::{rolling_origin_folds, CvConfig};

/// Percentage points per PLF fraction.
pub const PP_PER_FRACTION: f64 = 100.0;

/// RMSE in percentage points between true and predicted PLF fractions (eq. 33).
/// Predictions are clipped to [0, 1] first, as a [`crate::Predictor`] does.
pub fn rmse_pp(truth: &[f64], predicted: &[f64]) -> f64 {
    if truth.is_empty() {
        return 0.0;
    }
    let se: f64 = truth
        .iter()
        .zip(predicted)
        .map(|(t, p)| (t - p.clamp(0.0, 1.0)).powi(2))
        .sum();
    PP_PER_FRACTION * (se / truth.len() as f64).sqrt()
}

/// Sample variance with the N−1 denominator (eq. 34); 0 for fewer than two values.
pub fn variance_n1(values: &[f64]) -> f64 {
    let n = values.len();
    if n < 2 {
        return 0.0;
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64
}

/// The test result of one model (Table 5 row).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelResult {
    pub name: String,
    /// RMSE over all test rows, pp.
    pub rmse_total: f64,
    /// Variance of the daily RMSEs, pp².
    pub rmse_variance: f64,
    /// RMSE of each test day, pp, keyed by ISO date.
    pub rmse_by_day: BTreeMap<String, f64>,
    /// Wall-clock fit time, ms.
    pub fit_ms: f64,
    /// Predicted PLF fraction of every test row (clipped), in test order.
    #[serde(skip)]
    pub predictions: Vec<f64>,
}

/// Scores a fitted model on test samples.
pub fn score(model: &dyn Regressor, test: &SampleSet, fit_ms: f64) -> ModelResult {
    let predictions: Vec<f64> = test
        .samples
        .iter()
        .map(|s| model.predict_row(&s.x).clamp(0.0, 1.0))
        .collect();
    let truth = test.y();
    let mut by_day: BTreeMap<NaiveDate, (Vec<f64>, Vec<f64>)> = BTreeMap::new();
    for (s, p) in test.samples.iter().zip(&predictions) {
        let e = by_day.entry(s.date).or_default();
        e.0.push(s.plf);
        e.1.push(*p);
    }
    let daily: BTreeMap<String, f64> = by_day
        .iter()
        .map(|(d, (t, p))| (d.to_string(), rmse_pp(t, p)))
        .collect();
    let daily_values: Vec<f64> = daily.values().copied().collect();
    ModelResult {
        name: model.name().to_string(),
        rmse_total: rmse_pp(&truth, &predictions),
        rmse_variance: variance_n1(&daily_values),
        rmse_by_day: daily,
        fit_ms,
        predictions,
    }
}

/// Fits a model and returns it with its fit time in ms.
pub fn timed_fit(
    params: &ModelParams,
    kind: ModelKind,
    train: &SampleSet,
) -> Result<(AnyModel, f64), PlfError> {
    let x = train.x();
    let y = train.y();
    let t0 = Instant::now();
    let m = params.fit(kind, &x, &y)?;
    Ok((m, t0.elapsed().as_secs_f64() * 1e3))
}

/// One feature's importance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureImportance {
    pub feature: String,
    /// Normalised importance (all features sum to 1).
    pub importance: f64,
}

/// One feature's permutation importance on held-out (time-ordered CV) data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PermutationImportance {
    pub feature: String,
    /// Increase of the pooled CV RMSE when the feature's values are shuffled, pp.
    pub rmse_increase_pp: f64,
}

/// Permutation importance settings: the time-ordered CV folds of [`crate::tune`], and how
/// many seeded shuffles to average.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PermutationConfig {
    pub cv: CvConfig,
    pub repeats: usize,
    pub seed: u64,
}

impl Default for PermutationConfig {
    fn default() -> Self {
        Self {
            cv: CvConfig::default(),
            repeats: 5,
            seed: 21,
        }
    }
}

/// Permutation importance of `kind` on the time-ordered CV folds of the training samples:
/// each fold's model is fitted once; each feature's column is then shuffled within each
/// fold's validation block and the pooled validation RMSE increase is averaged over
/// `repeats` seeded shuffles. Unlike the impurity importance it measures what a feature is
/// worth on days the model has not seen.
pub fn permutation_importance(
    train: &SampleSet,
    kind: ModelKind,
    params: &ModelParams,
    cfg: &PermutationConfig,
) -> Result<Vec<PermutationImportance>, PlfError> {
    let folds = rolling_origin_folds(train, &cfg.cv)?;
    let mut models = Vec::with_capacity(folds.len());
    let mut truth = Vec::new();
    for f in &folds {
        models.push(params.fit(kind, &f.train.x(), &f.train.y())?);
        truth.extend(f.validate.y());
    }
    let pooled = |feature: Option<usize>, rng: &mut SplitMix64| -> f64 {
        let mut pred = Vec::with_capacity(truth.len());
        for (f, m) in folds.iter().zip(&models) {
            let mut x = f.validate.x();
            if let Some(k) = feature {
                let mut col: Vec<f64> = x.iter().map(|r| r[k]).collect();
                shuffle(rng, &mut col);
                for (r, v) in x.iter_mut().zip(col) {
                    r[k] = v;
                }
            }
            pred.extend(m.predict(&x));
        }
        rmse_pp(&truth, &pred)
    };
    let mut rng = seeded(cfg.seed);
    let base = pooled(None, &mut rng);
    Ok(FEATURE_NAMES
        .iter()
        .enumerate()
        .map(|(k, name)| {
            let reps = cfg.repeats.max(1);
            let mean = (0..reps).map(|_| pooled(Some(k), &mut rng)).sum::<f64>() / reps as f64;
            PermutationImportance {
                feature: (*name).to_string(),
                rmse_increase_pp: mean - base,
            }
        })
        .collect())
}

/// One point of the learning curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearningPoint {
    /// Training rows used.
    pub train_size: usize,
    /// RMSE on those training rows, pp.
    pub train_rmse: f64,
    /// RMSE on the validation block, pp.
    pub cv_rmse: f64,
}

/// Learning-curve settings. The validation block is the last `validation_days` clean days
/// of the training range (never a test day); each training subset is the `train_size` rows
/// immediately before that block, so a larger subset reaches further into the past.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LearningCurveConfig {
    pub validation_days: usize,
    /// Training-set sizes in rows; sizes above the available rows are capped (and deduplicated).
    pub train_sizes: Vec<usize>,
}

impl Default for LearningCurveConfig {
    fn default() -> Self {
        Self {
            validation_days: 14,
            train_sizes: vec![100, 200, 350, 500, 750, 1000, 1250, 1500, 2000],
        }
    }
}

/// Computes the learning curve of `kind` on the training samples.
pub fn learning_curve(
    train: &SampleSet,
    kind: ModelKind,
    params: &ModelParams,
    cfg: &LearningCurveConfig,
    progress: &mut dyn FnMut(&str),
) -> Result<Vec<LearningPoint>, PlfError> {
    let days = train.dates();
    if days.len() <= cfg.validation_days || cfg.validation_days == 0 {
        return Ok(Vec::new());
    }
    let first_val = days[days.len() - cfg.validation_days];
    let fit_part = train.filter_dates(|d| d < first_val);
    let val = train.filter_dates(|d| d >= first_val);
    let mut sizes: Vec<usize> = cfg
        .train_sizes
        .iter()
        .map(|&s| s.min(fit_part.len()))
        .filter(|&s| s > 0)
        .collect();
    sizes.sort_unstable();
    sizes.dedup();
    let mut out = Vec::new();
    for s in sizes {
        progress(&format!("learning curve: {s} rows"));
        let sub = SampleSet {
            samples: fit_part.samples[fit_part.len() - s..].to_vec(),
        };
        let (m, _) = timed_fit(params, kind, &sub)?;
        let train_rmse = rmse_pp(&sub.y(), &m.predict(&sub.x()));
        let cv_rmse = rmse_pp(&val.y(), &m.predict(&val.x()));
        out.push(LearningPoint {
            train_size: s,
            train_rmse,
            cv_rmse,
        });
    }
    Ok(out)
}

/// What to evaluate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalConfig {
    /// Last training date (inclusive).
    pub train_to: NaiveDate,
    pub test_from: NaiveDate,
    pub test_to: NaiveDate,
    pub cleaning: CleaningParams,
    pub params: ModelParams,
    pub learning_curve: LearningCurveConfig,
    /// GBDT permutation importance on time-ordered CV folds; `None` skips it.
    pub permutation: Option<PermutationConfig>,
}

impl EvalConfig {
    /// The defaults for a dataset: for the synthetic history its last 8 days are the test range;
    /// otherwise train to 2014-12-07 and test 2014-12-08..=2014-12-14 (overridable).
    pub fn default_for(data: &Dataset, synthetic: bool) -> Result<Self, PlfError> {
        let (train_to, test_from, test_to) = if synthetic {
            let Some((_, last)) = data.boardings().date_span() else {
                return Err(PlfError::BadRange("the dataset has no rows".into()));
            };
            let from = last - chrono::Days::new(7);
            (from - chrono::Days::new(1), from, last)
        } else {
            (ymd(2014, 12, 7), ymd(2014, 12, 8), ymd(2014, 12, 14))
        };
        Ok(Self {
            train_to,
            test_from,
            test_to,
            cleaning: CleaningParams::default(),
            params: ModelParams::default(),
            learning_curve: LearningCurveConfig::default(),
            permutation: Some(PermutationConfig::default()),
        })
    }

    /// Number of progress steps [`evaluate`] reports.
    pub fn steps(&self) -> usize {
        ModelKind::ALL.len()
            + self.learning_curve.train_sizes.len()
            + usize::from(self.permutation.is_some())
    }
}

fn ymd(y: i32, m: u32, d: u32) -> NaiveDate {
    NaiveDate::from_ymd_opt(y, m, d).unwrap_or_default()
}

/// Everything `ems-lab predictors` reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    pub line: u32,
    pub source: String,
    pub train_to: NaiveDate,
    pub test_from: NaiveDate,
    pub test_to: NaiveDate,
    /// P_ref, passengers per hour.
    pub p_ref: f64,
    pub train_rows: usize,
    pub test_rows: usize,
    /// Dropped (outage) days, ISO dates.
    pub dropped_days: Vec<String>,
    /// Dropped days with reasons.
    pub dropped_detail: Vec<DroppedDay>,
    pub models: Vec<ModelResult>,
    /// GBDT feature importance in Fig. 21 feature order.
    pub feature_importance: Vec<FeatureImportance>,
    /// GBDT permutation importance on time-ordered CV folds inside the training range, in
    /// feature order (empty if not computed).
    pub permutation_importance: Vec<PermutationImportance>,
    /// GBDT learning curve.
    pub learning_curve: Vec<LearningPoint>,
    /// Test samples (for plots).
    #[serde(skip)]
    pub test: SampleSet,
    /// The trained GBDT predictor (to save).
    #[serde(skip)]
    pub gbdt: Option<crate::Predictor>,
}

/// Runs the full evaluation; `progress` is called before each step (see [`EvalConfig::steps`]).
pub fn evaluate(
    data: &Dataset,
    cfg: &EvalConfig,
    progress: &mut dyn FnMut(&str),
) -> Result<Evaluation, PlfError> {
    let prep = Prepared::new(
        data,
        cfg.train_to,
        Some((cfg.test_from, cfg.test_to)),
        &cfg.cleaning,
    )?;
    let mut models = Vec::new();
    let mut feature_importance = Vec::new();
    let mut gbdt = None;
    for kind in ModelKind::ALL {
        progress(&format!("fitting {}", kind.name()));
        let (m, fit_ms) = timed_fit(&cfg.params, kind, &prep.train)?;
        models.push(score(&m, &prep.test, fit_ms));
        if kind == ModelKind::Gbdt {
            if let Some(imp) = m.feature_importance() {
                feature_importance = FEATURE_NAMES
                    .iter()
                    .zip(imp)
                    .map(|(f, v)| FeatureImportance {
                        feature: (*f).to_string(),
                        importance: v,
                    })
                    .collect();
            }
            gbdt = Some(crate::Predictor {
                format_version: crate::FORMAT_VERSION,
                line: data.line,
                trained_to: cfg.train_to,
                train_rows: prep.train.len(),
                scale: prep.scale,
                cleaning: cfg.cleaning.clone(),
                model: m,
            });
        }
    }
    let learning_curve = learning_curve(
        &prep.train,
        ModelKind::Gbdt,
        &cfg.params,
        &cfg.learning_curve,
        progress,
    )?;
    let permutation_importance = match &cfg.permutation {
        Some(pc) => {
            progress("permutation importance");
            permutation_importance(&prep.train, ModelKind::Gbdt, &cfg.params, pc)?
        }
        None => Vec::new(),
    };
    Ok(Evaluation {
        line: data.line,
        source: data.source.clone(),
        train_to: cfg.train_to,
        test_from: cfg.test_from,
        test_to: cfg.test_to,
        p_ref: prep.scale.p_ref_passengers_per_hour,
        train_rows: prep.train.len(),
        test_rows: prep.test.len(),
        dropped_days: prep
            .cleaning
            .dropped
            .iter()
            .map(|d| d.date.to_string())
            .collect(),
        dropped_detail: prep.cleaning.dropped.clone(),
        models,
        feature_importance,
        permutation_importance,
        learning_curve,
        test: prep.test,
        gbdt,
    })
}

impl Evaluation {
    /// The result of a model by name.
    pub fn model(&self, name: &str) -> Option<&ModelResult> {
        self.models.iter().find(|m| m.name == name)
    }

    /// GBDT features sorted by decreasing permutation importance.
    pub fn ranked_permutation(&self) -> Vec<&PermutationImportance> {
        let mut v: Vec<&PermutationImportance> = self.permutation_importance.iter().collect();
        v.sort_by(|a, b| b.rmse_increase_pp.total_cmp(&a.rmse_increase_pp));
        v
    }

    /// GBDT features sorted by decreasing importance.
    pub fn ranked_features(&self) -> Vec<&FeatureImportance> {
        let mut v: Vec<&FeatureImportance> = self.feature_importance.iter().collect();
        v.sort_by(|a, b| b.importance.total_cmp(&a.importance));
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rmse_is_in_percentage_points() {
        assert!((rmse_pp(&[0.5, 0.5], &[0.6, 0.4]) - 10.0).abs() < 1e-12);
        assert_eq!(rmse_pp(&[], &[]), 0.0);
        // Predictions are clipped to [0, 1].
        assert!((rmse_pp(&[1.0], &[1.3])).abs() < 1e-12);
    }

    #[test]
    fn variance_uses_n_minus_one() {
        // Table 5's GBDT row: daily RMSEs -> variance 3.4977.
        let v = variance_n1(&[3.2303, 3.2929, 4.2915, 3.6366, 2.7078, 6.5581, 7.6120]);
        assert!((v - 3.4977).abs() < 1e-3, "{v}");
        assert_eq!(variance_n1(&[1.0]), 0.0);
    }
}
