//! The learning half of the vehicle-to-cloud loop: the live dataset (the base history plus
//! every ingested weather record and boardings row), retraining on it (on a schedule,
//! `--retrain-every`, and on demand, `POST /v1/models/retrain`), the champion/challenger
//! decision, and the choice of the same-day nowcast.
//!
//! **Champion / challenger.** Let `last` be the latest complete day (every service hour
//! observed, not an outage) and `T` the active model's last training day. With nothing after
//! `T` there is nothing to learn. Otherwise the validation days are the most recent week of
//! complete days after `T` (`max(last − 6, T + 1) ..= last`): days the active model never saw.
//! The candidate's learner is fitted on everything before them and scored on them (its
//! validation figure, time-ordered as the PLF cross-validation); the active model is scored on
//! the same hours, in the same P_ref. The candidate that is registered is the same learner
//! fitted on everything up to `last`, with both figures; it becomes active only if its figure
//! is not worse than the active model's. A rejected candidate stays registered (inactive) with
//! its figures, so the decision can be audited (`GET /v1/models`).
//!
//! **Nowcast.** For each registered model the shrinkage `k` of [`crate::predict::nowcast`] is
//! chosen on the most recent week the model's learner did not train on (a fit without it,
//! hour by hour using only earlier hours of the same day), from `0, 0.1, …, 1`; it is enabled
//! (k > 0) only when it lowers that week's RMSE. `--nowcast-shrink` forces a value.
//!
//! Training never blocks planning: it runs on tokio's blocking pool (not on the async workers
//! that answer requests, and not on the DP pool), one retrain at a time; the model in use is
//! swapped in when training is done.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::extract::State;
use axum::http::StatusCode;
use axum::Json;
use chrono::NaiveDate;
use ems_api::{RetrainReport, RetrainRequest};

use crate::error::{echo, ApiError};
use crate::predict::{conditions_in, LiveData, PlfModel};
use crate::server::AppState;

/// Days of the validation week.
pub const VALIDATION_DAYS: i64 = 7;

/// The nowcast shrinkages tried.
const NOWCAST_GRID: [f64; 11] = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0];

/// The learning loop's state inside [`AppState`].
#[derive(Default)]
pub struct Learning {
    /// The dataset predictions read day conditions and today's observations from.
    pub(crate) live: LiveData,
    /// One retrain at a time.
    retrain_lock: tokio::sync::Mutex<()>,
    /// One rebuild of the live dataset at a time: each reads the store after every write
    /// acknowledged before it, so the last one to finish is never older than another.
    refresh_lock: tokio::sync::Mutex<()>,
    /// Retrains that trained a candidate, and those that promoted it.
    pub retrains: AtomicU64,
    pub promoted: AtomicU64,
    /// Registered models loaded for `POST /v1/predict` with a `model_version`.
    loaded: Mutex<BTreeMap<u64, Arc<PlfModel>>>,
}

/// Builds the dataset of the base history plus the ingested observations. Ingested rows
/// replace base rows of the same key. Dates without a calendar row get the synthetic day type;
/// boardings of a date without weather are kept only when `fill_weather` (then the date gets
/// the climatological stand-in, for serving), else left out (a model is never trained on
/// guessed weather).
pub fn assemble(
    base: &plf::Dataset,
    boardings: &[ems_store::BoardingObservation],
    weather: &[(NaiveDate, plf::DailyWeather)],
    fill_weather: bool,
) -> anyhow::Result<plf::Dataset> {
    let mut w = base.weather().clone();
    for (d, x) in weather {
        w.insert(*d, *x);
    }
    let mut calendar = base.calendar().clone();
    let mut b = base.boardings().clone();
    let mut pending: BTreeMap<NaiveDate, Vec<(u8, u32)>> = BTreeMap::new();
    for r in boardings {
        let date = NaiveDate::parse_from_str(&r.date, "%Y-%m-%d")
            .map_err(|e| anyhow::anyhow!("stored boardings date `{}`: {e}", echo(&r.date)))?;
        pending
            .entry(date)
            .or_default()
            .push((r.hour, r.passengers));
    }
    for (date, rows) in pending {
        if w.get(date).is_none() {
            if !fill_weather {
                // Drop the base rows of that date too, if any (none: base dates have weather).
                continue;
            }
            let stand_in = conditions_in(base, date)?.weather;
            w.insert(date, stand_in);
        }
        if calendar.get(date).is_none() {
            calendar.insert(date, plf::synth::day_type(date));
        }
        for (h, c) in rows {
            b.insert(date, h, c);
        }
    }
    plf::Dataset::new(base.line, base.source.clone(), b, w, calendar)
        .map_err(|e| anyhow::anyhow!("assembling the live dataset: {e}"))
}

/// The (date, hour, passengers) of the service hours of `days` in `data`.
fn hours_of(
    data: &plf::Dataset,
    days: &[NaiveDate],
    cleaning: &plf::CleaningParams,
) -> Vec<(NaiveDate, u8, u32)> {
    let mut out = Vec::new();
    for &d in days {
        for (h, c) in data.boardings().day(d) {
            if cleaning.is_service_hour(h) {
                out.push((d, h, c));
            }
        }
    }
    out
}

/// RMSE of `model` on `hours`, PLF percentage points in the P_ref of `scale` (predictions
/// are converted: `plf × p_ref(model) / p_ref(scale)`).
pub fn rmse_in_scale(
    model: &plf::Predictor,
    data: &plf::Dataset,
    hours: &[(NaiveDate, u8, u32)],
    scale: &plf::PlfScale,
) -> anyhow::Result<f64> {
    let ratio = model.scale.p_ref_passengers_per_hour / scale.p_ref_passengers_per_hour;
    let (mut truth, mut predicted) = (Vec::new(), Vec::new());
    for &(d, h, c) in hours {
        let day = conditions_in(data, d)?;
        let p = model
            .predict(d, h, &day)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        truth.push(scale.to_plf(c));
        predicted.push(p * ratio);
    }
    anyhow::ensure!(!truth.is_empty(), "no validation hours");
    Ok(plf::eval::rmse_pp(&truth, &predicted))
}

/// The nowcast chosen for a model's learner on days it did not train on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NowcastChoice {
    /// Chosen shrinkage (0: off, it did not help).
    pub shrink: f64,
    /// RMSE without and with it (in the validation fit's own P_ref), pp.
    pub plain_rmse_pp: f64,
    pub nowcast_rmse_pp: f64,
    pub hours: usize,
}

/// Chooses the nowcast shrinkage for `model` (fitted before `days`) on `days`: every service
/// hour is predicted from the model and the same day's strictly earlier observed hours only.
pub fn choose_nowcast(
    model: &plf::Predictor,
    data: &plf::Dataset,
    days: &[NaiveDate],
) -> anyhow::Result<NowcastChoice> {
    // (truth, plain prediction, earlier (observed, predicted) pairs) per hour.
    type Row = (f64, f64, Vec<(f64, f64)>);
    let mut rows: Vec<Row> = Vec::new();
    for &d in days {
        let day = conditions_in(data, d)?;
        let mut earlier: Vec<(f64, f64)> = Vec::new();
        for (h, c) in data.boardings().day(d) {
            if !model.cleaning.is_service_hour(h) {
                continue;
            }
            let p = model
                .predict(d, h, &day)
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            let truth = model.scale.to_plf(c);
            rows.push((truth, p, earlier.clone()));
            earlier.push((truth, p));
        }
    }
    anyhow::ensure!(!rows.is_empty(), "no nowcast validation hours");
    let rmse = |k: f64| {
        let (t, p): (Vec<f64>, Vec<f64>) = rows
            .iter()
            .map(|(t, p, e)| (*t, crate::predict::nowcast(*p, e, k).unwrap_or(*p)))
            .unzip();
        plf::eval::rmse_pp(&t, &p)
    };
    let plain = rmse(0.0);
    let (mut best_k, mut best) = (0.0, plain);
    for k in NOWCAST_GRID {
        let r = rmse(k);
        if r < best {
            (best_k, best) = (k, r);
        }
    }
    Ok(NowcastChoice {
        shrink: best_k,
        plain_rmse_pp: plain,
        nowcast_rmse_pp: best,
        hours: rows.len(),
    })
}

/// The complete, kept days of `data` (cleaning's outage rule), ascending.
fn complete_days(data: &plf::Dataset) -> anyhow::Result<Vec<NaiveDate>> {
    let report = plf::clean::clean(data.boardings(), None, &plf::CleaningParams::default())
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(report.kept)
}

fn fit(data: &plf::Dataset, to: NaiveDate, kind: plf::ModelKind) -> anyhow::Result<plf::Predictor> {
    plf::Predictor::train(
        data,
        to,
        kind,
        &plf::ModelParams::default(),
        &plf::CleaningParams::default(),
    )
    .map_err(|e| anyhow::anyhow!("training to {to}: {e}"))
}

/// The nowcast choice for the learner `kind` fitted on `data` to `last`: chosen with the same
/// learner fitted without the last [`VALIDATION_DAYS`] complete days, on those days. `reuse`
/// is a fit already made to the right day, if any.
pub fn nowcast_for(
    data: &plf::Dataset,
    last: NaiveDate,
    kind: plf::ModelKind,
    reuse: Option<&plf::Predictor>,
) -> anyhow::Result<Option<NowcastChoice>> {
    let cut = last - chrono::Duration::days(VALIDATION_DAYS);
    let days: Vec<NaiveDate> = complete_days(data)?
        .into_iter()
        .filter(|d| *d > cut && *d <= last)
        .collect();
    if days.is_empty() || complete_days(data)?.iter().all(|d| *d > cut) {
        return Ok(None);
    }
    let owned;
    let model = match reuse {
        Some(m) if m.trained_to == cut => m,
        _ => {
            owned = fit(data, cut, kind)?;
            &owned
        }
    };
    choose_nowcast(model, data, &days).map(Some)
}

/// What a challenge found.
#[derive(Debug, Clone)]
pub struct Challenge {
    /// Latest complete day: the candidate is fitted to it.
    pub last: NaiveDate,
    pub validation_from: NaiveDate,
    pub validation_to: NaiveDate,
    pub validation_hours: usize,
    pub challenger_rmse_pp: f64,
    pub champion_rmse_pp: f64,
    pub candidate: plf::Predictor,
    pub nowcast: Option<NowcastChoice>,
}

impl Challenge {
    /// "Not worse than the active model on the same days."
    pub fn promote(&self) -> bool {
        self.challenger_rmse_pp <= self.champion_rmse_pp + 1e-9
    }
}

/// The champion/challenger comparison of the module doc; `None` when no complete day follows
/// the champion's training. Slow (two or three fits): run it off the async runtime.
pub fn challenge(
    data: &plf::Dataset,
    champion: &plf::Predictor,
    kind: plf::ModelKind,
) -> anyhow::Result<Option<Challenge>> {
    let days = complete_days(data)?;
    let Some(&last) = days.last() else {
        return Ok(None);
    };
    if last <= champion.trained_to {
        return Ok(None);
    }
    let from = (last - chrono::Duration::days(VALIDATION_DAYS - 1))
        .max(champion.trained_to + chrono::Duration::days(1));
    let window: Vec<NaiveDate> = days.iter().copied().filter(|d| *d >= from).collect();
    let hours = hours_of(data, &window, &champion.cleaning);
    let validation_fit = fit(data, from - chrono::Duration::days(1), kind)?;
    let challenger_rmse_pp = rmse_in_scale(&validation_fit, data, &hours, &champion.scale)?;
    let champion_rmse_pp = rmse_in_scale(champion, data, &hours, &champion.scale)?;
    let candidate = fit(data, last, kind)?;
    let nowcast = nowcast_for(data, last, kind, Some(&validation_fit))?;
    Ok(Some(Challenge {
        last,
        validation_from: from,
        validation_to: last,
        validation_hours: hours.len(),
        challenger_rmse_pp,
        champion_rmse_pp,
        candidate,
        nowcast,
    }))
}

fn kind_of(text: &str) -> Option<plf::ModelKind> {
    Some(match text {
        "average" => plf::ModelKind::Average,
        "tree" => plf::ModelKind::Tree,
        "gbdt" => plf::ModelKind::Gbdt,
        "nn" => plf::ModelKind::Nn,
        _ => return None,
    })
}

/// The nowcast metrics stored with a model.
pub fn nowcast_metrics(choice: Option<NowcastChoice>, metrics: &mut BTreeMap<String, f64>) {
    if let Some(c) = choice {
        metrics.insert("nowcast_shrink".into(), c.shrink);
        metrics.insert("nowcast_plain_rmse_pp".into(), c.plain_rmse_pp);
        metrics.insert("nowcast_rmse_pp".into(), c.nowcast_rmse_pp);
        metrics.insert("nowcast_hours".into(), c.hours as f64);
    }
}

impl AppState {
    /// The service's line's ingested boardings and every ingested weather record.
    async fn ingested(
        &self,
    ) -> anyhow::Result<(
        Vec<ems_store::BoardingObservation>,
        Vec<(NaiveDate, plf::DailyWeather)>,
    )> {
        let rows = self.store.boardings(self.config.line).await?;
        let mut weather = Vec::new();
        for r in self.store.weather_records().await? {
            let d = NaiveDate::parse_from_str(&r.date, "%Y-%m-%d")
                .map_err(|e| anyhow::anyhow!("stored weather date `{}`: {e}", echo(&r.date)))?;
            let w: plf::DailyWeather = serde_json::from_str(&r.weather)
                .map_err(|e| anyhow::anyhow!("stored weather of {d}: {e}"))?;
            weather.push((d, w));
        }
        Ok((rows, weather))
    }

    /// Rebuilds the live dataset from the base history and the store (after an ingest, and
    /// at start); predictions read it from now on.
    pub async fn refresh_live(&self) -> anyhow::Result<Arc<plf::Dataset>> {
        let _one = self.learning.refresh_lock.lock().await;
        let base = self.dataset().await?;
        let (rows, weather) = self.ingested().await?;
        let live = Arc::new(
            tokio::task::spawn_blocking(move || assemble(&base, &rows, &weather, true)).await??,
        );
        *self
            .learning
            .live
            .write()
            .unwrap_or_else(|e| e.into_inner()) = Some(live.clone());
        Ok(live)
    }

    /// The live dataset (built on first use).
    pub async fn live_dataset(&self) -> anyhow::Result<Arc<plf::Dataset>> {
        let current = self
            .learning
            .live
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .clone();
        match current {
            Some(d) => Ok(d),
            None => self.refresh_live().await,
        }
    }

    /// The nowcast shrinkage of a model: the forced one, else its validated one, else 0.
    pub(crate) fn nowcast_shrink(&self, metrics: &serde_json::Value) -> f64 {
        self.config.nowcast_shrink.unwrap_or_else(|| {
            metrics
                .get("nowcast_shrink")
                .and_then(serde_json::Value::as_f64)
                .unwrap_or(0.0)
        })
    }

    /// A registered model for comparison predictions (plain, no nowcast), loaded once.
    pub async fn model_version(&self, version: u64) -> Result<Arc<PlfModel>, ApiError> {
        if let Some(m) = self
            .learning
            .loaded
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(&version)
        {
            return Ok(m.clone());
        }
        let (stored, predictor, data) = self.stored_model(version, "model_version").await?;
        let model = Arc::new(
            PlfModel::new(predictor, data, stored.info.name, version)
                .with_live(self.learning.live.clone()),
        );
        let mut loaded = self
            .learning
            .loaded
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        // A handful of versions are compared at most; keep the newest few.
        while loaded.len() >= 8 {
            let Some(&oldest) = loaded.keys().next() else {
                break;
            };
            loaded.remove(&oldest);
        }
        loaded.insert(version, model.clone());
        Ok(model)
    }

    /// Retrains on the base history plus everything ingested and runs the champion/challenger
    /// decision (module doc). `kind`: the candidate's learner (default the configured one).
    pub async fn retrain(
        self: &Arc<Self>,
        kind: Option<plf::ModelKind>,
    ) -> anyhow::Result<RetrainReport> {
        let _one = self.learning.retrain_lock.lock().await;
        let kind = kind.unwrap_or_else(|| self.config.plf_kind.to_plf());
        let Some(active) = self.store.active_model().await? else {
            anyhow::bail!("no active model yet (the service is starting)");
        };
        let champion = plf::Predictor::from_json(&active.predictor)
            .map_err(|e| anyhow::anyhow!("the active model {}: {e}", active.info.version))?;
        let base = self.dataset().await?;
        let (rows, weather) = self.ingested().await?;
        let n_rows = rows.len();
        let source = base.source.clone();
        let champ = champion.clone();
        let found = tokio::task::spawn_blocking(move || {
            let data = assemble(&base, &rows, &weather, false)?;
            challenge(&data, &champ, kind)
        })
        .await??;
        let Some(c) = found else {
            return Ok(RetrainReport {
                trained: false,
                candidate_version: None,
                promoted: false,
                active_version: active.info.version,
                validation_from: None,
                validation_to: None,
                challenger_rmse_pp: None,
                champion_rmse_pp: None,
                reason: format!(
                    "no complete day after {} (the active model's last training day)",
                    champion.trained_to
                ),
            });
        };
        let promote = c.promote();
        let mut metrics = BTreeMap::new();
        metrics.insert("challenger_rmse_pp".to_owned(), c.challenger_rmse_pp);
        metrics.insert("champion_rmse_pp".to_owned(), c.champion_rmse_pp);
        metrics.insert("champion_version".to_owned(), active.info.version as f64);
        metrics.insert("validation_hours".to_owned(), c.validation_hours as f64);
        metrics.insert("promoted".to_owned(), if promote { 1.0 } else { 0.0 });
        metrics.insert("train_rows".to_owned(), c.candidate.train_rows as f64);
        nowcast_metrics(c.nowcast, &mut metrics);
        let mut json = serde_json::to_value(&metrics)?;
        json["validation_from"] = c.validation_from.to_string().into();
        json["validation_to"] = c.validation_to.to_string().into();
        let kind_name = format!("{kind:?}");
        let record = ems_store::NewModel {
            name: format!(
                "line {} {kind_name} retrained on {source} + {n_rows} ingested rows to {}",
                c.candidate.line, c.last
            ),
            kind: kind_name.to_lowercase(),
            line: c.candidate.line,
            trained_from: base_first(self.dataset().await?.as_ref()),
            trained_to: c.last.to_string(),
            metrics: json,
            predictor: c.candidate.to_json(),
        };
        let info = self
            .store
            .register_model(&record, promote, ems_store::now_ms())
            .await?;
        self.learning.retrains.fetch_add(1, Ordering::Relaxed);
        let reason = if promote {
            self.learning.promoted.fetch_add(1, Ordering::Relaxed);
            let data = self.dataset().await?;
            self.install(c.candidate, data, &info);
            let dropped = self.planner.cache().retire_models_except(info.version);
            tracing::info!(
                version = info.version,
                dropped_tables = dropped,
                "retrained model promoted"
            );
            format!(
                "promoted: {:.3} pp on {}..={} is not worse than the active model's {:.3} pp",
                c.challenger_rmse_pp, c.validation_from, c.validation_to, c.champion_rmse_pp
            )
        } else {
            tracing::info!(version = info.version, "retrained model not promoted");
            format!(
                "not promoted: {:.3} pp on {}..={} is worse than the active model's {:.3} pp",
                c.challenger_rmse_pp, c.validation_from, c.validation_to, c.champion_rmse_pp
            )
        };
        let active_version = if promote {
            info.version
        } else {
            active.info.version
        };
        self.events.publish(crate::events::Event::ModelRetrained {
            candidate_version: info.version,
            promoted: promote,
            active_version,
            challenger_rmse_pp: c.challenger_rmse_pp,
            champion_rmse_pp: c.champion_rmse_pp,
            reason: reason.clone(),
        });
        Ok(RetrainReport {
            trained: true,
            candidate_version: Some(info.version),
            promoted: promote,
            active_version,
            validation_from: Some(c.validation_from.to_string()),
            validation_to: Some(c.validation_to.to_string()),
            challenger_rmse_pp: Some(c.challenger_rmse_pp),
            champion_rmse_pp: Some(c.champion_rmse_pp),
            reason,
        })
    }
}

fn base_first(data: &plf::Dataset) -> String {
    data.boardings()
        .date_span()
        .map(|(f, _)| f.to_string())
        .unwrap_or_default()
}

/// Retrains every `retrain_every_s` (the first retrain one period after start), until the
/// task is dropped.
pub async fn schedule(state: Arc<AppState>) {
    let every = state.config.retrain_every_s;
    if every == 0 {
        return;
    }
    let period = Duration::from_secs(every);
    let mut tick = tokio::time::interval_at(tokio::time::Instant::now() + period, period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tick.tick().await;
        if state.predictor().is_none() {
            continue;
        }
        match state.retrain(None).await {
            Ok(r) => {
                tracing::info!(trained = r.trained, promoted = r.promoted, reason = %r.reason, "scheduled retrain")
            }
            Err(e) => tracing::warn!(error = %format!("{e:#}"), "scheduled retrain failed"),
        }
    }
}

/// Retrain now on the base history plus everything ingested, and promote the candidate if it
/// is not worse than the active model on the most recent days neither trained on (see the
/// README). Optional body `{"plf_kind": "gbdt"}`. Role: admin.
#[utoipa::path(post, path = "/v1/models/retrain", security(("bearer" = [])),
    request_body(content = Option<RetrainRequest>, description = "Optional: the candidate's learner"),
    responses(
        (status = 200, description = "What the retrain did", body = RetrainReport),
        (status = 401, description = "No valid bearer token", body = ems_api::ErrorBody),
        (status = 403, description = "Only admin tokens may retrain", body = ems_api::ErrorBody),
        (status = 409, description = "No registered model is active", body = ems_api::ErrorBody),
        (status = 422, description = "Unknown learner", body = ems_api::ErrorBody),
        (status = 503, description = "No model yet (starting)", body = ems_api::ErrorBody),
    ))]
pub async fn post_retrain(
    State(s): State<Arc<AppState>>,
    body: axum::body::Bytes,
) -> Result<Json<RetrainReport>, ApiError> {
    let req: RetrainRequest = if body.iter().all(u8::is_ascii_whitespace) {
        RetrainRequest::default()
    } else {
        crate::error::parse_json(&body)?
    };
    let kind = req
        .plf_kind
        .as_deref()
        .map(|k| {
            kind_of(k).ok_or_else(|| {
                ApiError::invalid(
                    "plf_kind",
                    format!("`{}`: expected average, tree, gbdt or nn", echo(k)),
                )
            })
        })
        .transpose()?;
    if s.predictor().is_none() {
        return Err(ApiError::not_ready());
    }
    let active = s
        .store
        .active_model()
        .await
        .map_err(|e| ApiError::from_store(e, None))?;
    if active.is_none() {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "no_active_model",
            "no registered model is active: nothing to retrain against (see GET /v1/models)",
            None,
        ));
    }
    // In a task of its own: a client that gives up (or the request deadline) does not lose
    // a retrain half done.
    let state = s.clone();
    tokio::spawn(async move { state.retrain(kind).await })
        .await
        .map_err(|e| ApiError::internal(format!("retraining: {e}")))?
        .map(Json)
        .map_err(|e| ApiError::internal(format!("retraining: {e:#}")))
}

/// How many retrains ran and promoted (for `GET /v1/observations`).
pub fn counts(s: &AppState) -> (u64, u64) {
    (
        s.learning.retrains.load(Ordering::Relaxed),
        s.learning.promoted.load(Ordering::Relaxed),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_nowcast_uses_only_the_earlier_hours_it_is_given() {
        assert_eq!(crate::predict::nowcast(0.5, &[], 0.5), None);
        // Earlier hours ran 20 % above the model: half of that correction with k = 0.5.
        let p = crate::predict::nowcast(0.5, &[(0.6, 0.5), (0.36, 0.3)], 0.5).unwrap();
        assert!((p - 0.55).abs() < 1e-12, "{p}");
        assert_eq!(crate::predict::nowcast(0.5, &[(0.6, 0.5)], 0.0), Some(0.5));
    }

    #[test]
    fn a_worse_learner_loses_the_challenge_on_synthetic_data() {
        let data = plf::synthetic_dataset();
        let (_, last) = data.boardings().date_span().unwrap();
        let champion = fit(
            &data,
            last - chrono::Duration::days(14),
            plf::ModelKind::Gbdt,
        )
        .unwrap();
        let c = challenge(&data, &champion, plf::ModelKind::Average)
            .unwrap()
            .unwrap();
        assert_eq!(c.validation_to, last);
        assert!(c.validation_hours > 0);
        assert!(
            !c.promote(),
            "average {} pp vs gbdt {} pp",
            c.challenger_rmse_pp,
            c.champion_rmse_pp
        );
    }
}
