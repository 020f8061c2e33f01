//! Passenger-load-factor prediction behind a small trait, [`PlfPredictor`], so
//! the planner does not care which learner (or a test stub) answers.
//!
//! [`PlfModel`] is the real one: a trained `plf::Predictor` plus the dataset
//! whose weather and calendar describe the day. For a date the dataset does not
//! cover (the synthetic history ends in 2014) the calendar type comes from
//! `plf::synth::day_type` and the weather from the same month and day of the
//! latest covered year — a climatological stand-in for a forecast. An hour
//! outside the model's service hours is predicted at the nearest service hour.

use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

use anyhow::Context;
use chrono::{Datelike, NaiveDate, NaiveDateTime, Timelike};

use crate::config::Config;

/// Predicts the PLF of a route at a local time.
pub trait PlfPredictor: Send + Sync + 'static {
    /// Human-readable name of the model, e.g. `gbdt (synthetic (seed 7), trained to 2014-10-31)`.
    fn name(&self) -> &str;
    /// Changes whenever the model changes; part of the value-table cache key.
    fn version(&self) -> u64;
    /// PLF fraction in [0, 1] on `route_id` at the local time `at`.
    fn predict(&self, route_id: &str, at: NaiveDateTime) -> anyhow::Result<f64>;
}

/// A fixed PLF for every hour (tests, and a fallback name for demos).
#[derive(Debug, Clone)]
pub struct ConstantPlf {
    pub plf: f64,
    pub name: String,
}

impl PlfPredictor for ConstantPlf {
    fn name(&self) -> &str {
        &self.name
    }
    fn version(&self) -> u64 {
        self.plf.to_bits()
    }
    fn predict(&self, _route_id: &str, _at: NaiveDateTime) -> anyhow::Result<f64> {
        Ok(self.plf)
    }
}

static NEXT_VERSION: AtomicU64 = AtomicU64::new(1);

/// The plf-crate predictor with the dataset that supplies day conditions.
pub struct PlfModel {
    predictor: plf::Predictor,
    data: plf::Dataset,
    name: String,
    version: u64,
}

impl PlfModel {
    /// Loads a saved predictor (`config.model`) or trains `config.plf_kind` on
    /// the data directory (or the synthetic history). Slow for GBDT and NN:
    /// run it off the async runtime.
    pub fn from_config(config: &Config) -> anyhow::Result<Self> {
        let data = match &config.data_dir {
            Some(dir) => {
                plf::Dataset::load_dir(dir, config.line).map_err(|e| anyhow::anyhow!("{e}"))?
            }
            None => plf::synthetic_dataset(),
        };
        let (predictor, how) = match &config.model {
            Some(path) => (Self::load(path)?, format!("loaded from {}", path.display())),
            None => {
                let (_, last) = data
                    .boardings()
                    .date_span()
                    .context("the dataset has no boardings")?;
                let kind = config.plf_kind.to_plf();
                let p = plf::Predictor::train(
                    &data,
                    last,
                    kind,
                    &plf::ModelParams::default(),
                    &plf::CleaningParams::default(),
                )
                .map_err(|e| anyhow::anyhow!("training the PLF model: {e}"))?;
                (
                    p,
                    format!("{:?} trained on {} to {last}", kind, data.source),
                )
            }
        };
        let name = format!("line {} {how}", predictor.line);
        Ok(Self {
            predictor,
            data,
            name,
            version: NEXT_VERSION.fetch_add(1, Ordering::Relaxed),
        })
    }

    fn load(path: &Path) -> anyhow::Result<plf::Predictor> {
        plf::Predictor::load(path)
            .map_err(|e| anyhow::anyhow!("loading PLF model {}: {e}", path.display()))
    }

    /// Day conditions of `date`: from the data, else a climatological stand-in.
    fn conditions(&self, date: NaiveDate) -> anyhow::Result<plf::DayConditions> {
        if let Ok(c) = plf::DayConditions::from_dataset(&self.data, date) {
            return Ok(c);
        }
        let weather = self.data.weather();
        let (_, last) = weather
            .iter()
            .map(|(d, _)| d)
            .fold(None, |acc: Option<(NaiveDate, NaiveDate)>, d| {
                Some(acc.map_or((d, d), |(a, b)| (a.min(d), b.max(d))))
            })
            .context("the dataset has no weather")?;
        // The latest covered year's same month and day (29 Feb falls back to 28 Feb), else the last day.
        let mut stand_in = None;
        for year in (last.year() - 50..=last.year()).rev() {
            let d = NaiveDate::from_ymd_opt(year, date.month(), date.day())
                .or_else(|| NaiveDate::from_ymd_opt(year, date.month(), 28));
            if let Some(w) = d.and_then(|d| weather.get(d)) {
                stand_in = Some(*w);
                break;
            }
        }
        let w = match stand_in {
            Some(w) => w,
            None => *weather
                .get(last)
                .context("the dataset's last weather row")?,
        };
        Ok(plf::DayConditions {
            day_type: plf::synth::day_type(date),
            weather: w,
        })
    }
}

impl PlfPredictor for PlfModel {
    fn name(&self) -> &str {
        &self.name
    }
    fn version(&self) -> u64 {
        self.version
    }
    fn predict(&self, _route_id: &str, at: NaiveDateTime) -> anyhow::Result<f64> {
        let date = at.date();
        let c = &self.predictor.cleaning;
        let hour = (at.hour() as u8).clamp(c.first_service_hour, c.last_service_hour);
        let day = self.conditions(date)?;
        let plf = self
            .predictor
            .predict(date, hour, &day)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        anyhow::ensure!(plf.is_finite(), "the model predicted a non-finite PLF");
        Ok(plf.clamp(0.0, 1.0))
    }
}
