//! `ems-lab replay`: a period replayed against a running cloud as it would have happened.
//!
//! For each day: the day's weather record is posted at the start of the day; then, hour by
//! hour, the service is asked (`POST /v1/predict`) for every remaining service hour of the
//! day, and only after that the hour's boardings are posted (the hour has ended); at midnight
//! an explicit `POST /v1/models/retrain` stands for the schedule. The prediction scored for an
//! hour is the last one served before its boardings were posted. The static baseline is the
//! model active at the start, never retrained, asked on the same hours (`model_version`).
//! Errors are in PLF percentage points, all in the static model's P_ref so that models with
//! different P_ref are compared on one scale.

use std::io::IsTerminal;
use std::path::PathBuf;

use anyhow::{bail, Context};
use chrono::NaiveDate;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use serde_json::{json, Value};

#[derive(Args, Debug)]
pub struct ReplayArgs {
    /// Base URL of a running ems-cloud, e.g. http://127.0.0.1:8080.
    #[arg(long)]
    pub server: String,
    /// Data directory with the boardings, weather and calendar files (the shared layout).
    #[arg(long)]
    pub data_dir: PathBuf,
    /// Bus line (the one the server serves).
    #[arg(long, default_value_t = 11)]
    pub line: u32,
    /// First and last day replayed, YYYY-MM-DD.
    #[arg(long)]
    pub from: NaiveDate,
    #[arg(long)]
    pub to: NaiveDate,
    /// Route asked for in the predictions (any known route: the PLF is the line's).
    #[arg(long, default_value = "synthetic-1")]
    pub route: String,
    /// Bearer token (admin: the replay posts observations and retrains), also EMS_TOKEN.
    #[arg(long, env = "EMS_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Print the report as JSON (else a short text summary).
    #[arg(long)]
    pub json: bool,
}

/// One day's figures.
#[derive(Debug, Serialize)]
pub struct DayReport {
    pub date: String,
    pub hours: usize,
    pub rmse_served_pp: f64,
    pub rmse_static_pp: f64,
}

/// The replay's report.
#[derive(Debug, Serialize)]
pub struct ReplayReport {
    pub from: String,
    pub to: String,
    pub line: u32,
    pub hours: usize,
    pub rmse_served_pp: f64,
    pub rmse_static_pp: f64,
    /// RMSE of the served predictions on the hours they were nowcast, and of the static model
    /// on the same hours (absent when no prediction was nowcast).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rmse_nowcast_pp: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rmse_static_on_nowcast_hours_pp: Option<f64>,
    pub nowcast_hours: usize,
    pub retrains: u64,
    pub promoted: u64,
    /// Every model version that served a scored prediction, in order of first use.
    pub model_versions: Vec<u64>,
    pub static_model_version: u64,
    /// Rows posted (boardings + weather) and the service's stored counts read back after.
    pub observations_posted: u64,
    pub observations_stored: u64,
    pub boardings_posted: u64,
    pub boardings_stored: u64,
    pub weather_posted: u64,
    pub weather_stored: u64,
    pub days: Vec<DayReport>,
}

struct Client {
    http: reqwest::Client,
    base: String,
    token: Option<String>,
}

impl Client {
    async fn send(
        &self,
        method: reqwest::Method,
        path: &str,
        body: Option<&Value>,
    ) -> anyhow::Result<Value> {
        let mut req = self.http.request(method, format!("{}{path}", self.base));
        if let Some(t) = &self.token {
            req = req.bearer_auth(t);
        }
        if let Some(b) = body {
            req = req.json(b);
        }
        let resp = req
            .send()
            .await
            .with_context(|| format!("{path}: the server did not answer"))?;
        let status = resp.status();
        let v: Value = resp.json().await.unwrap_or(Value::Null);
        if !status.is_success() {
            bail!("{path}: HTTP {status}: {v}");
        }
        Ok(v)
    }

    async fn post(&self, path: &str, body: &Value) -> anyhow::Result<Value> {
        self.send(reqwest::Method::POST, path, Some(body)).await
    }

    async fn get(&self, path: &str) -> anyhow::Result<Value> {
        self.send(reqwest::Method::GET, path, None).await
    }
}

fn rmse_pp(pairs: &[(f64, f64)]) -> f64 {
    if pairs.is_empty() {
        return f64::NAN;
    }
    let ss: f64 = pairs.iter().map(|(t, p)| (t - p) * (t - p)).sum();
    100.0 * (ss / pairs.len() as f64).sqrt()
}

fn time(date: NaiveDate, hour: u8) -> String {
    format!("{date}T{hour:02}:30:00+08:00")
}

fn f(v: &Value, key: &str) -> anyhow::Result<f64> {
    v[key]
        .as_f64()
        .with_context(|| format!("`{key}` missing in {v}"))
}

/// A served or static prediction: PLF converted into the static P_ref, and its facts.
fn predictions(v: &Value, p_ref_static: f64) -> anyhow::Result<(u64, Vec<(f64, bool)>)> {
    let version = v["model_version"].as_u64().context("model_version")?;
    let p_ref = f(v, "p_ref_passengers_per_hour")?;
    let list = v["predictions"].as_array().context("predictions")?;
    let out = list
        .iter()
        .map(|p| {
            Ok((
                f(p, "plf")? * p_ref / p_ref_static,
                p["plf_source"] == "nowcast",
            ))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok((version, out))
}

pub fn run(args: ReplayArgs) -> anyhow::Result<()> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let report = rt.block_on(replay(&args))?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "{}..{}: {} hours, served {:.3} pp, static {:.3} pp; {} retrains, {} promoted; models {:?}; observations posted {}, stored {}",
            report.from,
            report.to,
            report.hours,
            report.rmse_served_pp,
            report.rmse_static_pp,
            report.retrains,
            report.promoted,
            report.model_versions,
            report.observations_posted,
            report.observations_stored
        );
    }
    Ok(())
}

pub async fn replay(args: &ReplayArgs) -> anyhow::Result<ReplayReport> {
    if args.to < args.from {
        bail!("--to {} is before --from {}", args.to, args.from);
    }
    let data =
        plf::Dataset::load_dir(&args.data_dir, args.line).map_err(|e| anyhow::anyhow!("{e}"))?;
    #[allow(deprecated)]
    let _ = rustls::crypto::ring::default_provider().install_default();
    let client = Client {
        http: reqwest::Client::builder().build()?,
        base: args.server.trim_end_matches('/').to_owned(),
        token: args.token.clone(),
    };
    let models = client.get("/v1/models").await?;
    let static_version = models["models"]
        .as_array()
        .and_then(|m| m.iter().find(|m| m["active"] == json!(true)))
        .and_then(|m| m["version"].as_u64())
        .context("the server has no active model (is it ready?)")?;
    let cleaning = plf::CleaningParams::default();
    let days: Vec<NaiveDate> = args
        .from
        .iter_days()
        .take_while(|d| *d <= args.to)
        .collect();
    let total_hours: usize = days
        .iter()
        .map(|d| {
            data.boardings()
                .day(*d)
                .filter(|(h, _)| cleaning.is_service_hour(*h))
                .count()
        })
        .sum();
    let bar = if std::io::stderr().is_terminal() {
        let b = ProgressBar::new(total_hours as u64);
        if let Ok(style) = ProgressStyle::with_template("{bar:30} {pos}/{len} hours {msg}") {
            b.set_style(style);
        }
        b
    } else {
        ProgressBar::hidden()
    };

    // Scored pairs (truth, prediction) in the static P_ref.
    let (mut served_all, mut static_all, mut nowcast, mut static_nc) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut versions: Vec<u64> = Vec::new();
    let (mut weather_posted, mut boardings_posted, mut retrains, mut promoted) =
        (0u64, 0u64, 0u64, 0u64);
    let mut day_reports = Vec::new();
    let mut p_ref_static = None;
    for date in days {
        bar.set_message(date.to_string());
        if let Some(w) = data.weather().get(date) {
            client
                .post(
                    "/v1/observations/weather",
                    &json!({"rows": [ems_cloud::observations::weather_row(date, w)]}),
                )
                .await?;
            weather_posted += 1;
        }
        let hours: Vec<(u8, u32)> = data
            .boardings()
            .day(date)
            .filter(|(h, _)| cleaning.is_service_hour(*h))
            .collect();
        if hours.is_empty() {
            continue;
        }
        let times: Vec<String> = hours.iter().map(|(h, _)| time(date, *h)).collect();
        // The static model on every hour of the day (it never changes: ask once).
        let s = client
            .post(
                "/v1/predict",
                &json!({"route_id": args.route, "times": times, "model_version": static_version}),
            )
            .await?;
        let p_ref = match p_ref_static {
            Some(p) => p,
            None => {
                let p = f(&s, "p_ref_passengers_per_hour")?;
                p_ref_static = Some(p);
                p
            }
        };
        let (_, static_preds) = predictions(&s, p_ref)?;
        let (mut served_day, mut static_day) = (Vec::new(), Vec::new());
        for (i, (h, count)) in hours.iter().enumerate() {
            // Every remaining hour is asked for; this hour's answer is the one scored.
            let v = client
                .post(
                    "/v1/predict",
                    &json!({"route_id": args.route, "times": &times[i..]}),
                )
                .await?;
            let (version, preds) = predictions(&v, p_ref)?;
            if !versions.contains(&version) {
                versions.push(version);
            }
            let truth = (f64::from(*count) / p_ref).clamp(0.0, 1.0);
            let (served, was_nowcast) = preds[0];
            served_day.push((truth, served));
            static_day.push((truth, static_preds[i].0));
            if was_nowcast {
                nowcast.push((truth, served));
                static_nc.push((truth, static_preds[i].0));
            }
            client
                .post(
                    "/v1/observations/boardings",
                    &json!({"rows": [{"line": args.line, "date": date.to_string(), "hour": h, "passengers": count}]}),
                )
                .await?;
            boardings_posted += 1;
            bar.inc(1);
        }
        // Midnight: the schedule's retrain, explicitly.
        let r = client.post("/v1/models/retrain", &json!({})).await?;
        if r["trained"] == json!(true) {
            retrains += 1;
        }
        if r["promoted"] == json!(true) {
            promoted += 1;
        }
        day_reports.push(DayReport {
            date: date.to_string(),
            hours: served_day.len(),
            rmse_served_pp: rmse_pp(&served_day),
            rmse_static_pp: rmse_pp(&static_day),
        });
        served_all.extend(served_day);
        static_all.extend(static_day);
    }
    bar.finish_and_clear();
    let stored = client.get("/v1/observations").await?;
    let boardings_stored = stored["boardings"].as_u64().context("boardings")?;
    let weather_stored = stored["weather"].as_u64().context("weather")?;
    Ok(ReplayReport {
        from: args.from.to_string(),
        to: args.to.to_string(),
        line: args.line,
        hours: served_all.len(),
        rmse_served_pp: rmse_pp(&served_all),
        rmse_static_pp: rmse_pp(&static_all),
        rmse_nowcast_pp: (!nowcast.is_empty()).then(|| rmse_pp(&nowcast)),
        rmse_static_on_nowcast_hours_pp: (!static_nc.is_empty()).then(|| rmse_pp(&static_nc)),
        nowcast_hours: nowcast.len(),
        retrains,
        promoted,
        model_versions: versions,
        static_model_version: static_version,
        observations_posted: boardings_posted + weather_posted,
        observations_stored: boardings_stored + weather_stored,
        boardings_posted,
        boardings_stored,
        weather_posted,
        weather_stored,
        days: day_reports,
    })
}
