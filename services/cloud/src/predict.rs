//! Passenger-load-factor prediction behind a small trait, [`PlfPredictor`], so
//! the planner does not care which learner (or a test stub) answers.
//!
//! [`PlfModel`] is the real one: a trained `plf::Predictor` plus the dataset
//! whose weather and calendar describe the day. For a date the dataset does not
//! cover (the synthetic history ends in 2014) the calendar type comes from
//! `plf::synth::day_type` and the weather from the same month and day of the
//! latest covered year — a climatological stand-in for a forecast. An hour
//! outside the model's service hours is predicted at the nearest service hour.
//!
//! Models are versioned by the store (`ems_store`): [`TrainingPlan`] names and trains the
//! model the configuration asks for, with a hold-out validation, and the service registers
//! it (an identical model keeps its version across restarts).

use std::collections::BTreeMap;
use std::path::Path;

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
    /// The served prediction: [`PlfPredictor::predict`], or a nowcast from the day's earlier
    /// observed hours where that is enabled (never from the hour's own observation).
    fn predict_served(
        &self,
        route_id: &str,
        at: NaiveDateTime,
    ) -> anyhow::Result<(f64, ems_api::PlfSource)> {
        Ok((self.predict(route_id, at)?, ems_api::PlfSource::Predicted))
    }
    /// The model's P_ref (passengers/h per unit PLF), when it has one.
    fn p_ref_passengers_per_hour(&self) -> Option<f64> {
        None
    }
}

/// The dataset that describes the days as the service knows them now: the base history plus
/// every ingested weather record and boardings row (replaced whole after each ingest).
pub type LiveData = std::sync::Arc<std::sync::RwLock<Option<std::sync::Arc<plf::Dataset>>>>;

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

/// The plf-crate predictor with the dataset that supplies day conditions.
pub struct PlfModel {
    predictor: plf::Predictor,
    data: std::sync::Arc<plf::Dataset>,
    name: String,
    version: u64,
    /// When set, day conditions and the day's observed boardings come from here.
    live: Option<LiveData>,
    /// Nowcast shrinkage k in [0, 1]: 0 = off (see [`nowcast`]).
    nowcast_shrink: f64,
}

/// The same-day correction: with `r` the ratio of observed to predicted boardings over the
/// day's service hours before the predicted one, the nowcast is `predicted · (1 + k (r − 1))`.
/// `earlier` holds (observed, predicted) PLF pairs of hours strictly before the predicted
/// hour: the hour's own observation is never an input. `None` without earlier hours.
pub fn nowcast(predicted: f64, earlier: &[(f64, f64)], shrink: f64) -> Option<f64> {
    let (obs, pred) = earlier
        .iter()
        .fold((0.0, 0.0), |(a, b), (o, p)| (a + o, b + p));
    if earlier.is_empty() || pred <= 1e-9 {
        return None;
    }
    let ratio = obs / pred;
    Some((predicted * (1.0 + shrink * (ratio - 1.0))).clamp(0.0, 1.0))
}

/// The model the configuration asks for, before training: its data and its name (the store
/// recognises a model it already holds by that name).
pub struct TrainingPlan {
    pub data: plf::Dataset,
    /// `line L Kind trained on SOURCE to DATE`.
    pub name: String,
    pub kind: plf::ModelKind,
    pub first: NaiveDate,
    pub last: NaiveDate,
}

/// Days at the end of the history held out to validate a model trained at start.
pub const HOLDOUT_DAYS: i64 = 7;

fn kind_name(model: &plf::AnyModel) -> &'static str {
    match model {
        plf::AnyModel::Average(_) => "average",
        plf::AnyModel::Tree(_) => "tree",
        plf::AnyModel::Gbdt(_) => "gbdt",
        plf::AnyModel::Nn(_) => "nn",
    }
}

impl TrainingPlan {
    /// Loads the data directory (or the synthetic history) and names the model that
    /// `config.plf_kind` trained on all of it would be.
    pub fn from_config(config: &Config) -> anyhow::Result<Self> {
        let data = match &config.data_dir {
            Some(dir) => {
                plf::Dataset::load_dir(dir, config.line).map_err(|e| anyhow::anyhow!("{e}"))?
            }
            None => plf::synthetic_dataset(),
        };
        let data = match config.train_to {
            Some(to) => truncate(&data, to)?,
            None => data,
        };
        let (first, last) = data
            .boardings()
            .date_span()
            .context("the dataset has no boardings")?;
        let kind = config.plf_kind.to_plf();
        let name = format!(
            "line {} {kind:?} trained on {} to {last}",
            data.line, data.source
        );
        Ok(Self {
            data,
            name,
            kind,
            first,
            last,
        })
    }

    /// Trains the model on every day, and validates the same learner trained without the
    /// last [`HOLDOUT_DAYS`] days on those days (`holdout_rmse_pp`, PLF percentage points).
    /// Slow for GBDT and NN: run it off the async runtime.
    pub fn train(&self) -> anyhow::Result<(plf::Predictor, BTreeMap<String, f64>)> {
        let train = |to: NaiveDate| {
            plf::Predictor::train(
                &self.data,
                to,
                self.kind,
                &plf::ModelParams::default(),
                &plf::CleaningParams::default(),
            )
            .map_err(|e| anyhow::anyhow!("training the PLF model: {e}"))
        };
        let predictor = train(self.last)?;
        let mut metrics = BTreeMap::new();
        let cut = self.last - chrono::Duration::days(HOLDOUT_DAYS);
        if cut > self.first {
            let holdout = train(cut)?;
            let (mut truth, mut predicted) = (Vec::new(), Vec::new());
            for date in self
                .data
                .boardings()
                .dates()
                .into_iter()
                .filter(|d| *d > cut)
            {
                for hour in 0..24u8 {
                    let Some(count) = self.data.boardings().get(date, hour) else {
                        continue;
                    };
                    if let Ok(p) = holdout.predict_in(&self.data, date, hour) {
                        truth.push(holdout.scale.to_plf(count));
                        predicted.push(p);
                    }
                }
            }
            if !truth.is_empty() {
                metrics.insert(
                    "holdout_rmse_pp".to_owned(),
                    plf::eval::rmse_pp(&truth, &predicted),
                );
                metrics.insert("holdout_hours".to_owned(), truth.len() as f64);
            }
            let nowcast =
                crate::learning::nowcast_for(&self.data, self.last, self.kind, Some(&holdout))?;
            crate::learning::nowcast_metrics(nowcast, &mut metrics);
        }
        metrics.insert("train_rows".to_owned(), predictor.train_rows as f64);
        Ok((predictor, metrics))
    }

    /// The store's record of `predictor`, trained by this plan.
    pub fn new_model(
        &self,
        predictor: &plf::Predictor,
        metrics: &BTreeMap<String, f64>,
    ) -> ems_store::NewModel {
        ems_store::NewModel {
            name: self.name.clone(),
            kind: kind_name(&predictor.model).to_owned(),
            line: predictor.line,
            trained_from: self.first.to_string(),
            trained_to: predictor.trained_to.to_string(),
            metrics: serde_json::to_value(metrics).unwrap_or_default(),
            predictor: predictor.to_json(),
        }
    }
}

/// `data` without any boardings or weather after `to` (the calendar is kept whole: it is
/// known in advance): what a service trained to `to` may have seen.
pub fn truncate(data: &plf::Dataset, to: NaiveDate) -> anyhow::Result<plf::Dataset> {
    let mut boardings = plf::Boardings::new();
    for r in data.boardings().iter().filter(|r| r.date <= to) {
        boardings.insert(r.date, r.hour, r.passengers);
    }
    anyhow::ensure!(
        !boardings.is_empty(),
        "train_to {to}: the data has no boardings on or before that date"
    );
    let mut weather = plf::WeatherTable::default();
    for (d, w) in data.weather().iter().filter(|(d, _)| *d <= to) {
        weather.insert(d, *w);
    }
    plf::Dataset::new(
        data.line,
        data.source.clone(),
        boardings,
        weather,
        data.calendar().clone(),
    )
    .map_err(|e| anyhow::anyhow!("{e}"))
}

/// The store's record of a predictor loaded from a file or uploaded: its range and no
/// validation figures (none were computed here).
pub fn uploaded_model(
    name: String,
    predictor: &plf::Predictor,
    first: &str,
) -> ems_store::NewModel {
    ems_store::NewModel {
        name,
        kind: kind_name(&predictor.model).to_owned(),
        line: predictor.line,
        trained_from: first.to_owned(),
        trained_to: predictor.trained_to.to_string(),
        metrics: serde_json::json!({}),
        predictor: predictor.to_json(),
    }
}

impl PlfModel {
    /// A model ready to predict: `predictor` with the dataset that describes the days, named
    /// and numbered as the store knows it.
    pub fn new(
        predictor: plf::Predictor,
        data: std::sync::Arc<plf::Dataset>,
        name: String,
        version: u64,
    ) -> Self {
        Self {
            predictor,
            data,
            name,
            version,
            live: None,
            nowcast_shrink: 0.0,
        }
    }

    /// Reads day conditions and observed boardings from `live` (falling back to the base data).
    pub fn with_live(mut self, live: LiveData) -> Self {
        self.live = Some(live);
        self
    }

    /// Enables the nowcast with shrinkage `k` (0 disables it).
    pub fn with_nowcast(mut self, k: f64) -> Self {
        self.nowcast_shrink = if k.is_finite() {
            k.clamp(0.0, 1.0)
        } else {
            0.0
        };
        self
    }

    /// The trained predictor.
    pub fn predictor(&self) -> &plf::Predictor {
        &self.predictor
    }

    /// The dataset in use now (live if set and loaded, else the base).
    fn current(&self) -> std::sync::Arc<plf::Dataset> {
        self.live
            .as_ref()
            .and_then(|l| l.read().unwrap_or_else(|e| e.into_inner()).clone())
            .unwrap_or_else(|| self.data.clone())
    }

    /// The model's plain PLF for a service hour of `date` under `day`'s conditions.
    fn plain(&self, date: NaiveDate, hour: u8, day: &plf::DayConditions) -> anyhow::Result<f64> {
        let plf = self
            .predictor
            .predict(date, hour, day)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        anyhow::ensure!(plf.is_finite(), "the model predicted a non-finite PLF");
        Ok(plf.clamp(0.0, 1.0))
    }

    /// Loads a saved predictor file.
    pub fn load(path: &Path) -> anyhow::Result<plf::Predictor> {
        plf::Predictor::load(path)
            .map_err(|e| anyhow::anyhow!("loading PLF model {}: {e}", path.display()))
    }

    /// Day conditions of `date`: from the data, else a climatological stand-in.
    fn conditions(&self, date: NaiveDate) -> anyhow::Result<plf::DayConditions> {
        conditions_in(&self.current(), date)
    }
}

/// Day conditions of `date` in `data`: its weather and calendar, else a climatological
/// stand-in (see the module doc).
pub fn conditions_in(data: &plf::Dataset, date: NaiveDate) -> anyhow::Result<plf::DayConditions> {
    if let Ok(c) = plf::DayConditions::from_dataset(data, date) {
        return Ok(c);
    }
    let weather = data.weather();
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
        day_type: data
            .calendar()
            .get(date)
            .unwrap_or_else(|| plf::synth::day_type(date)),
        weather: w,
    })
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
        self.plain(date, hour, &day)
    }

    fn predict_served(
        &self,
        _route_id: &str,
        at: NaiveDateTime,
    ) -> anyhow::Result<(f64, ems_api::PlfSource)> {
        let date = at.date();
        let c = &self.predictor.cleaning;
        let hour = (at.hour() as u8).clamp(c.first_service_hour, c.last_service_hour);
        let data = self.current();
        let day = conditions_in(&data, date)?;
        let predicted = self.plain(date, hour, &day)?;
        if self.nowcast_shrink <= 0.0 {
            return Ok((predicted, ems_api::PlfSource::Predicted));
        }
        // Only the hours that ended before the predicted one: `h < hour`.
        let mut earlier = Vec::new();
        for (h, count) in data.boardings().day(date) {
            if h >= hour || !c.is_service_hour(h) {
                continue;
            }
            earlier.push((
                self.predictor.scale.to_plf(count),
                self.plain(date, h, &day)?,
            ));
        }
        Ok(match nowcast(predicted, &earlier, self.nowcast_shrink) {
            Some(p) => (p, ems_api::PlfSource::Nowcast),
            None => (predicted, ems_api::PlfSource::Predicted),
        })
    }

    fn p_ref_passengers_per_hour(&self) -> Option<f64> {
        Some(self.predictor.scale.p_ref_passengers_per_hour)
    }
}
