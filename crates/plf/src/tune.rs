//! Hyperparameter tuning by time-ordered (rolling-origin) cross-validation inside the
//! training range only.
//!
//! The last `n_folds × fold_days` clean training days are cut into `n_folds` consecutive
//! blocks of `fold_days`. Fold k validates on block k and trains on *every* training day
//! before it, as the real forecast would. The CV error of a candidate is the RMSE pooled over
//! all folds' validation rows (pp). Test days never enter: the caller passes only training
//! samples.

use serde::{Deserialize, Serialize};

use crate::error::PlfError;
use crate::eval::rmse_pp;
use crate::features::SampleSet;
use crate::models::{GbdtParams, MlpParams, ModelKind, ModelParams, Regressor, TreeParams};

/// Rolling-origin CV layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct CvConfig {
    pub n_folds: usize,
    pub fold_days: usize,
}

impl Default for CvConfig {
    fn default() -> Self {
        Self {
            n_folds: 4,
            fold_days: 7,
        }
    }
}

/// One fold: training rows (all before the block) and validation rows (the block).
#[derive(Debug, Clone)]
pub struct Fold {
    pub train: SampleSet,
    pub validate: SampleSet,
}

/// Splits training samples into rolling-origin folds; an error if there are too few days.
pub fn rolling_origin_folds(train: &SampleSet, cv: &CvConfig) -> Result<Vec<Fold>, PlfError> {
    let days = train.dates();
    let need = cv.n_folds * cv.fold_days;
    if cv.n_folds == 0 || cv.fold_days == 0 || days.len() <= need {
        return Err(PlfError::BadRange(format!(
            "time-ordered CV needs more than {need} training days, have {}",
            days.len()
        )));
    }
    let start = days.len() - need;
    Ok((0..cv.n_folds)
        .map(|k| {
            let lo = days[start + k * cv.fold_days];
            let hi = days[start + (k + 1) * cv.fold_days - 1];
            Fold {
                train: train.filter_dates(|d| d < lo),
                validate: train.filter_dates(|d| d >= lo && d <= hi),
            }
        })
        .collect())
}

/// Pooled validation RMSE (pp) of `kind` with `params` over the folds.
pub fn cv_rmse(folds: &[Fold], kind: ModelKind, params: &ModelParams) -> Result<f64, PlfError> {
    let mut truth = Vec::new();
    let mut pred = Vec::new();
    for f in folds {
        let m = params.fit(kind, &f.train.x(), &f.train.y())?;
        truth.extend(f.validate.y());
        pred.extend(m.predict(&f.validate.x()));
    }
    Ok(rmse_pp(&truth, &pred))
}

/// One evaluated candidate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    pub params: serde_json::Value,
    /// Pooled CV RMSE, pp.
    pub cv_rmse: f64,
}

/// The search result of one model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TuneResult {
    pub model: String,
    /// Candidates in search order.
    pub candidates: Vec<Candidate>,
    /// Index of the best candidate.
    pub best: usize,
}

/// The candidate grids.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    pub tree: Vec<TreeParams>,
    pub gbdt: Vec<GbdtParams>,
    pub nn: Vec<MlpParams>,
}

impl Default for Grid {
    fn default() -> Self {
        let mut tree = Vec::new();
        for max_depth in [6, 8, 10, 12, 16] {
            for min_samples_leaf in [5, 10, 20, 30, 50] {
                tree.push(TreeParams {
                    max_depth,
                    min_samples_leaf,
                    min_impurity_decrease: 0.0,
                });
            }
        }
        let mut gbdt = Vec::new();
        for (n_trees, learning_rate) in [(150, 0.1), (300, 0.05), (600, 0.025)] {
            for max_depth in [3, 4, 5, 6] {
                for min_samples_leaf in [5, 10, 20, 40] {
                    for subsample in [1.0, 0.7, 0.5] {
                        gbdt.push(GbdtParams {
                            n_trees,
                            learning_rate,
                            max_depth,
                            min_samples_leaf,
                            subsample,
                            ..GbdtParams::default()
                        });
                    }
                }
            }
        }
        let mut nn = Vec::new();
        for hidden in [[32, 16], [64, 32], [128, 64]] {
            for learning_rate in [3e-3, 1e-2] {
                for l2 in [1e-3, 1e-2] {
                    nn.push(MlpParams {
                        hidden,
                        learning_rate,
                        l2,
                        ..MlpParams::default()
                    });
                }
            }
        }
        Self { tree, gbdt, nn }
    }
}

/// Searches the grids; `progress` is called before each candidate. Returns one result per
/// model (tree, gbdt, nn) and the best parameters.
pub fn tune(
    train: &SampleSet,
    cv: &CvConfig,
    grid: &Grid,
    progress: &mut dyn FnMut(&str),
) -> Result<(Vec<TuneResult>, ModelParams), PlfError> {
    let folds = rolling_origin_folds(train, cv)?;
    let mut best = ModelParams::default();
    let mut results = Vec::new();

    let run = |kind: ModelKind,
               cands: Vec<(serde_json::Value, ModelParams)>,
               progress: &mut dyn FnMut(&str)|
     -> Result<(TuneResult, ModelParams), PlfError> {
        let mut out = Vec::new();
        let mut best_i = 0;
        for (i, (json, mp)) in cands.iter().enumerate() {
            progress(&format!("tuning {} {}/{}", kind.name(), i + 1, cands.len()));
            let e = cv_rmse(&folds, kind, mp)?;
            if e < out
                .get(best_i)
                .map_or(f64::INFINITY, |c: &Candidate| c.cv_rmse)
            {
                best_i = i;
            }
            out.push(Candidate {
                params: json.clone(),
                cv_rmse: e,
            });
        }
        let chosen = cands[best_i].1.clone();
        Ok((
            TuneResult {
                model: kind.name().into(),
                candidates: out,
                best: best_i,
            },
            chosen,
        ))
    };

    let tree_c = grid
        .tree
        .iter()
        .map(|p| {
            (
                json(p),
                ModelParams {
                    tree: p.clone(),
                    ..ModelParams::default()
                },
            )
        })
        .collect();
    let (r, mp) = run(ModelKind::Tree, tree_c, progress)?;
    best.tree = mp.tree;
    results.push(r);

    let gbdt_c = grid
        .gbdt
        .iter()
        .map(|p| {
            (
                json(p),
                ModelParams {
                    gbdt: p.clone(),
                    ..ModelParams::default()
                },
            )
        })
        .collect();
    let (r, mp) = run(ModelKind::Gbdt, gbdt_c, progress)?;
    best.gbdt = mp.gbdt;
    results.push(r);

    let nn_c = grid
        .nn
        .iter()
        .map(|p| {
            (
                json(p),
                ModelParams {
                    nn: p.clone(),
                    ..ModelParams::default()
                },
            )
        })
        .collect();
    let (r, mp) = run(ModelKind::Nn, nn_c, progress)?;
    best.nn = mp.nn;
    results.push(r);

    Ok((results, best))
}

fn json<T: Serialize>(v: &T) -> serde_json::Value {
    serde_json::to_value(v).unwrap_or(serde_json::Value::Null)
}
