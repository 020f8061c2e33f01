//! Service configuration: one typed [`Config`], filled from built-in defaults,
//! an optional TOML file, `EMS_*` environment variables and command-line flags.
//!
//! Precedence, highest first: command-line flag, environment variable, TOML file
//! (`--config FILE` / `EMS_CONFIG`), built-in default. The TOML file uses the
//! field names of [`Config`] (e.g. `bind = "127.0.0.1:9000"`, `cache_mb = 256`).
//!
//! Bearer tokens are secrets: they never enter the TOML file, the logs or `Debug` output.
//! They come from files (`--fleet-token-file`, `--admin-token-file`, `--viewer-token-file`,
//! one token a line) or the environment (`EMS_FLEET_TOKENS`, `EMS_ADMIN_TOKENS`,
//! `EMS_VIEWER_TOKENS`, comma-separated), and [`Config::tokens`] keeps only their digests.

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::Context;
use ems_api::SocGuards;
use ems_plan::PlannerConfig;
use serde::{Deserialize, Serialize};

pub use ems_api::PlanningMode;

use crate::auth::{Role, Tokens};

/// How log lines are written on stderr.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum LogFormat {
    /// Human-readable lines (coloured only when stderr is a terminal).
    Text,
    /// One JSON object a line (for log collectors).
    Json,
}

fn parse_planning(text: &str) -> Result<PlanningMode, String> {
    text.parse()
}

/// `--retrain-every`: `off` (or `0`), or a whole number with a unit `s`, `m`, `h`, `d`.
pub fn parse_every(text: &str) -> Result<u64, String> {
    let t = text.trim();
    if t == "off" || t == "0" {
        return Ok(0);
    }
    let (digits, unit) = t.split_at(t.find(|c: char| !c.is_ascii_digit()).unwrap_or(t.len()));
    let n: u64 = digits
        .parse()
        .map_err(|_| format!("`{t}`: expected e.g. 1d, 6h, 30m, 3600s or off"))?;
    let scale = match unit {
        "s" => 1,
        "m" => 60,
        "h" => 3600,
        "d" => 86_400,
        _ => {
            return Err(format!(
                "`{t}`: the unit must be s, m, h or d (e.g. 1d), or off"
            ))
        }
    };
    n.checked_mul(scale)
        .filter(|s| *s > 0)
        .ok_or_else(|| format!("`{t}`: out of range"))
}

/// Which PLF learner to train at start when no saved model is given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum PlfKind {
    /// Hourly mean by day of week (trains instantly).
    Average,
    /// Regression tree.
    Tree,
    /// Gradient-boosted trees (the paper's best; default).
    Gbdt,
    /// Four-layer perceptron.
    Nn,
}

impl PlfKind {
    pub(crate) fn to_plf(self) -> plf::ModelKind {
        match self {
            PlfKind::Average => plf::ModelKind::Average,
            PlfKind::Tree => plf::ModelKind::Tree,
            PlfKind::Gbdt => plf::ModelKind::Gbdt,
            PlfKind::Nn => plf::ModelKind::Nn,
        }
    }
}

/// Everything the service needs to start. Planning defaults are the paper's (README,
/// "Conventions and defaults").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Address to listen on.
    pub bind: SocketAddr,
    /// Directory with real boardings/weather/calendar files (plf `Dataset::load_dir`);
    /// `None`: the embedded synthetic history.
    pub data_dir: Option<PathBuf>,
    /// Bus line whose boardings are read from `data_dir`.
    pub line: u32,
    /// Directory of route CSV files (`time_s,speed_mps[,grade_rad]`); each file
    /// `NAME.csv` becomes route `NAME`. The synthetic route is always present.
    pub routes_dir: Option<PathBuf>,
    /// A saved PLF predictor (plf JSON); `None`: train one at start.
    pub model: Option<PathBuf>,
    /// Learner trained at start when `model` is not given.
    pub plf_kind: PlfKind,
    /// Train the start model on the data up to and including this date only (`None`: all);
    /// later boardings and weather of `data_dir` are not read (a replay posts them).
    pub train_to: Option<chrono::NaiveDate>,
    /// Retrain on the base history plus everything ingested every this many seconds
    /// (`--retrain-every 1d`, `6h`, `off`); 0 = only on demand.
    pub retrain_every_s: u64,
    /// Nowcast shrinkage k in [0, 1] forced for every model; `None`: chosen per model by
    /// time-ordered validation (and off where it does not help).
    pub nowcast_shrink: Option<f64>,
    /// DP SOC_sc grid points (551 = 0.1 % over 45-100 %).
    pub soc_sc_points: usize,
    /// DP supercapacitor power levels (odd).
    pub control_levels: usize,
    /// Memory bound of the shared value-table cache, MiB.
    pub cache_mb: usize,
    /// DP worker threads (rayon pool); 0 = one per core.
    pub workers: usize,
    /// Most DP solves pending or running at once (a memory bound); beyond it plans get 503.
    pub queue_bound: usize,
    /// Deadline of one request, ms.
    pub request_timeout_ms: u64,
    /// Shared value tables or per-request receding-horizon DP.
    pub planning: PlanningMode,
    /// Largest accepted request body, bytes.
    pub body_limit_bytes: usize,
    /// Longest accepted route, samples (1 Hz).
    pub max_route_samples: usize,
    /// Planning horizon, s.
    pub horizon_s: usize,
    /// Charge-sustaining SOC_sc target at the horizon end (the trip's start value).
    pub soc_sc_target: f64,
    /// Width of a PLF bucket of the shared cache (fraction).
    pub plf_bucket: f64,
    /// Width of an SOH bucket of the shared cache, in ln(1 − SOH): buckets of equal
    /// relative battery wear (see `ems_plan::TableBuckets`).
    pub soh_wear_bucket: f64,
    /// Width of a battery-SOC bucket of the shared cache (fraction).
    pub soc_bat_bucket: f64,
    /// Width of a charge-sustaining-target bucket of the shared cache (fraction of SOC_sc).
    pub soc_sc_target_bucket: f64,
    /// Below this standard deviation of the horizon's demand, W, the rule fit is singular.
    pub min_demand_std_w: f64,
    /// Guard SOCs sent with the rule (§3.2.3).
    pub rule_soc_sc_low: f64,
    pub rule_soc_sc_high: f64,
    /// The store: `sqlite://PATH` (created on first start) or `postgres://…`.
    pub database_url: String,
    /// Plan-log entries, trip reports and superseded route/vehicle versions older than this
    /// many days are pruned (hourly).
    pub retain_days: u32,
    /// Most routes, and most MiB of route profiles (newest versions).
    pub max_routes: u64,
    pub max_route_mb: u64,
    /// Most vehicle types.
    pub max_vehicle_types: u64,
    /// Plan-log entries waiting to be written; beyond it new ones are dropped (counted).
    pub plan_log_queue: usize,
    /// Serve without authentication on a non-loopback address (never in production).
    pub insecure_no_auth: bool,
    /// Files of bearer tokens, one a line, per role.
    pub fleet_token_file: Option<PathBuf>,
    pub admin_token_file: Option<PathBuf>,
    pub viewer_token_file: Option<PathBuf>,
    /// After SIGTERM: how long in-flight requests may finish before connections are closed, s.
    pub shutdown_grace_s: f64,
    /// Longest wait for a request's headers, s; hyper starts this clock whenever a connection
    /// waits for a request, so it is also the idle keep-alive timeout.
    pub header_read_timeout_s: f64,
    /// Longest time to receive a request body, s.
    pub body_timeout_s: f64,
    /// Most open client connections; further ones wait in the listen backlog.
    pub max_connections: usize,
    /// Log line format on stderr.
    pub log_format: LogFormat,
    /// OTLP/HTTP endpoint for trace export (build with `--features otel`), e.g.
    /// `http://127.0.0.1:4318/v1/traces`.
    pub otlp_endpoint: Option<String>,
    /// Bearer tokens (digests only), from the token files and `EMS_*_TOKENS`; never serialised.
    #[serde(skip)]
    pub tokens: Tokens,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            // Loopback by default: without tokens the service only serves this machine (see
            // `auth`); deployments bind 0.0.0.0 and configure tokens.
            bind: SocketAddr::from(([127, 0, 0, 1], 8080)),
            data_dir: None,
            line: 11,
            routes_dir: None,
            model: None,
            plf_kind: PlfKind::Gbdt,
            train_to: None,
            retrain_every_s: 86_400,
            nowcast_shrink: None,
            soc_sc_points: 551,
            control_levels: 201,
            cache_mb: 512,
            workers: 0,
            queue_bound: 256,
            request_timeout_ms: 10_000,
            planning: PlanningMode::Shared,
            body_limit_bytes: 4 * 1024 * 1024,
            max_route_samples: 4 * 3600 + 1,
            horizon_s: ems_api::PLAN_HORIZON_S,
            soc_sc_target: ems_api::DEFAULT_SOC_SC_TARGET,
            plf_bucket: ems_plan::TableBuckets::default().plf,
            soh_wear_bucket: ems_plan::TableBuckets::default().soh_wear_ln,
            soc_bat_bucket: ems_plan::TableBuckets::default().soc_bat,
            soc_sc_target_bucket: ems_plan::TableBuckets::default().soc_sc_target,
            min_demand_std_w: ems_plan::MIN_DEMAND_STD_W,
            rule_soc_sc_low: SocGuards::DEFAULT.soc_sc_low,
            rule_soc_sc_high: SocGuards::DEFAULT.soc_sc_high,
            database_url: ems_store::DEFAULT_DATABASE_URL.to_owned(),
            retain_days: 30,
            max_routes: ems_store::Limits::default().max_routes,
            max_route_mb: ems_store::Limits::default().max_route_bytes / (1024 * 1024),
            max_vehicle_types: ems_store::Limits::default().max_vehicle_types,
            plan_log_queue: 10_000,
            insecure_no_auth: false,
            fleet_token_file: None,
            admin_token_file: None,
            viewer_token_file: None,
            shutdown_grace_s: 10.0,
            header_read_timeout_s: 30.0,
            body_timeout_s: 30.0,
            max_connections: 4096,
            log_format: LogFormat::Text,
            otlp_endpoint: None,
            tokens: Tokens::default(),
        }
    }
}

impl Config {
    /// Checks the settings once, naming the first bad one.
    pub fn validate(&self) -> anyhow::Result<()> {
        let planner = self.planner_config();
        planner
            .guards
            .validate()
            .map_err(|e| anyhow::anyhow!("rule_soc_sc_low / rule_soc_sc_high: {e}"))?;
        planner.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
        anyhow::ensure!(self.queue_bound >= 1, "queue_bound must be >= 1");
        anyhow::ensure!(
            self.request_timeout_ms >= 1,
            "request_timeout_ms must be >= 1"
        );
        anyhow::ensure!(
            self.max_route_samples >= 2,
            "max_route_samples must be >= 2"
        );
        self.table_buckets()
            .validate()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        anyhow::ensure!(self.retain_days >= 1, "retain_days must be >= 1");
        if let Some(k) = self.nowcast_shrink {
            anyhow::ensure!(
                k.is_finite() && (0.0..=1.0).contains(&k),
                "nowcast_shrink {k} must be in [0, 1]"
            );
        }
        anyhow::ensure!(self.max_routes >= 1, "max_routes must be >= 1");
        anyhow::ensure!(self.max_connections >= 1, "max_connections must be >= 1");
        anyhow::ensure!(self.plan_log_queue >= 1, "plan_log_queue must be >= 1");
        for (name, s) in [
            ("shutdown_grace_s", self.shutdown_grace_s),
            ("header_read_timeout_s", self.header_read_timeout_s),
            ("body_timeout_s", self.body_timeout_s),
        ] {
            anyhow::ensure!(
                s.is_finite() && (0.001..=86_400.0).contains(&s),
                "{name} {s} must be in [0.001, 86400] s"
            );
        }
        ems_store::Backend::of_url(&self.database_url)
            .map_err(|e| anyhow::anyhow!("database_url: {e}"))?;
        let (lo, hi) = (planner.dp.grid.soc_sc_min, planner.dp.grid.soc_sc_max);
        anyhow::ensure!(
            self.soc_sc_target.is_finite() && (lo..=hi).contains(&self.soc_sc_target),
            "soc_sc_target {} must be inside the DP grid [{lo}, {hi}]",
            self.soc_sc_target
        );
        Ok(())
    }

    /// The bucket widths of the shared cache's key.
    pub fn table_buckets(&self) -> ems_plan::TableBuckets {
        ems_plan::TableBuckets {
            plf: self.plf_bucket,
            soh_wear_ln: self.soh_wear_bucket,
            soc_bat: self.soc_bat_bucket,
            soc_sc_target: self.soc_sc_target_bucket,
            ..ems_plan::TableBuckets::default()
        }
    }

    /// The planning pipeline's settings: the paper's defaults with this config's grid,
    /// mode, horizon, rule-fit threshold and guards.
    pub fn planner_config(&self) -> PlannerConfig {
        let mut dp = ems_dp::DpConfig::default();
        dp.grid.soc_sc_points = self.soc_sc_points;
        dp.grid.control_levels = self.control_levels;
        PlannerConfig {
            dp,
            mode: self.planning,
            horizon_s: self.horizon_s,
            min_demand_std_w: self.min_demand_std_w,
            guards: SocGuards {
                soc_sc_low: self.rule_soc_sc_low,
                soc_sc_high: self.rule_soc_sc_high,
            },
            ..PlannerConfig::default()
        }
    }

    /// The store's bounds.
    pub fn store_limits(&self) -> ems_store::Limits {
        ems_store::Limits {
            max_routes: self.max_routes,
            max_route_bytes: self.max_route_mb.saturating_mul(1024 * 1024),
            max_vehicle_types: self.max_vehicle_types,
            ..ems_store::Limits::default()
        }
    }

    /// Number of DP worker threads to start.
    pub fn worker_threads(&self) -> usize {
        if self.workers > 0 {
            self.workers
        } else {
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(2)
        }
    }
}

/// Command-line flags; each also reads an `EMS_*` environment variable.
#[derive(Debug, Clone, Default, clap::Parser)]
#[command(
    name = "ems-cloud",
    version,
    about = "Cloud planning service: PLF prediction and DP planning for hybrid buses"
)]
#[command(
    after_help = "Precedence: flag > EMS_* environment variable > --config TOML file > built-in default.\n\
                  `ems-cloud healthcheck` checks a running service instead (see its --help)."
)]
pub struct Args {
    /// TOML file with any of the settings below (field names as in the long flags, with `_`).
    #[arg(long, env = "EMS_CONFIG")]
    pub config: Option<PathBuf>,
    /// Address to listen on [default: 127.0.0.1:8080; without tokens only a loopback address is allowed].
    #[arg(long, env = "EMS_BIND")]
    pub bind: Option<SocketAddr>,
    /// Directory with real boardings, weather and calendar files [default: embedded synthetic history].
    #[arg(long, env = "EMS_DATA_DIR")]
    pub data_dir: Option<PathBuf>,
    /// Bus line read from --data-dir [default: 11, the paper's line].
    #[arg(long, env = "EMS_LINE")]
    pub line: Option<u32>,
    /// Directory of route CSV files (time_s,speed_mps[,grade_rad]); NAME.csv becomes route NAME.
    #[arg(long, env = "EMS_ROUTES_DIR")]
    pub routes_dir: Option<PathBuf>,
    /// Saved PLF predictor JSON [default: train one at start].
    #[arg(long, env = "EMS_MODEL")]
    pub model: Option<PathBuf>,
    /// Learner trained at start when --model is not given [default: gbdt].
    #[arg(long, env = "EMS_PLF_KIND", value_enum)]
    pub plf_kind: Option<PlfKind>,
    /// Train the start model on --data-dir up to this date (YYYY-MM-DD) only; later rows are not read [default: all].
    #[arg(long, env = "EMS_TRAIN_TO")]
    pub train_to: Option<chrono::NaiveDate>,
    /// Retrain on the history plus everything ingested this often: 1d, 6h, 30m, or off [default: 1d].
    #[arg(long, env = "EMS_RETRAIN_EVERY", value_parser = parse_every)]
    pub retrain_every: Option<u64>,
    /// Force the nowcast shrinkage k in [0, 1] (0 = off) [default: chosen per model by validation].
    #[arg(long, env = "EMS_NOWCAST_SHRINK")]
    pub nowcast_shrink: Option<f64>,
    /// DP SOC_sc grid points [default: 551].
    #[arg(long, env = "EMS_SOC_SC_POINTS")]
    pub soc_sc_points: Option<usize>,
    /// DP supercapacitor power levels, odd [default: 201].
    #[arg(long, env = "EMS_CONTROL_LEVELS")]
    pub control_levels: Option<usize>,
    /// Memory bound of the shared value-table cache, MiB [default: 512].
    #[arg(long, env = "EMS_CACHE_MB")]
    pub cache_mb: Option<usize>,
    /// DP worker threads, 0 = one per core [default: 0].
    #[arg(long, env = "EMS_WORKERS")]
    pub workers: Option<usize>,
    /// Most DP solves pending or running (a memory bound; the deadline admission refuses a
    /// solve that would finish too late before it) [default: 256].
    #[arg(long, env = "EMS_QUEUE_BOUND")]
    pub queue_bound: Option<usize>,
    /// Deadline of one request, ms [default: 10000].
    #[arg(long, env = "EMS_REQUEST_TIMEOUT_MS")]
    pub request_timeout_ms: Option<u64>,
    /// shared (fleet value tables) or receding (a DP per request, as in the paper) [default: shared].
    #[arg(long, env = "EMS_PLANNING", value_parser = parse_planning)]
    pub planning: Option<PlanningMode>,
    /// Largest request body, bytes [default: 4194304].
    #[arg(long, env = "EMS_BODY_LIMIT_BYTES")]
    pub body_limit_bytes: Option<usize>,
    /// Longest accepted route, 1 Hz samples [default: 14401].
    #[arg(long, env = "EMS_MAX_ROUTE_SAMPLES")]
    pub max_route_samples: Option<usize>,
    /// Planning horizon, s [default: 1200].
    #[arg(long, env = "EMS_HORIZON_S")]
    pub horizon_s: Option<usize>,
    /// PLF bucket width of the shared cache [default: 0.1].
    #[arg(long, env = "EMS_PLF_BUCKET")]
    pub plf_bucket: Option<f64>,
    /// SOH bucket width of the shared cache, in ln(1 − SOH) [default: 0.8].
    #[arg(long, env = "EMS_SOH_WEAR_BUCKET")]
    pub soh_wear_bucket: Option<f64>,
    /// Battery-SOC bucket width of the shared cache [default: 0.2].
    #[arg(long, env = "EMS_SOC_BAT_BUCKET")]
    pub soc_bat_bucket: Option<f64>,
    /// Charge-sustaining-target bucket width of the shared cache [default: 0.05].
    #[arg(long, env = "EMS_SOC_SC_TARGET_BUCKET")]
    pub soc_sc_target_bucket: Option<f64>,
    /// The store: sqlite://PATH (created on first start) or postgres://USER@HOST/DB [default: sqlite://ems-state/ems.db].
    #[arg(long, env = "EMS_DATABASE_URL", hide_env_values = true)]
    pub database_url: Option<String>,
    /// Days of plan log, trip reports and superseded route versions kept [default: 30].
    #[arg(long, env = "EMS_RETAIN_DAYS")]
    pub retain_days: Option<u32>,
    /// Most routes [default: 1000].
    #[arg(long, env = "EMS_MAX_ROUTES")]
    pub max_routes: Option<u64>,
    /// Most MiB of route profiles in all [default: 256].
    #[arg(long, env = "EMS_MAX_ROUTE_MB")]
    pub max_route_mb: Option<u64>,
    /// Most vehicle types [default: 100].
    #[arg(long, env = "EMS_MAX_VEHICLE_TYPES")]
    pub max_vehicle_types: Option<u64>,
    /// File of fleet tokens (plan, predict, trip reports, read routes and vehicle types), one a line.
    #[arg(long, env = "EMS_FLEET_TOKEN_FILE")]
    pub fleet_token_file: Option<PathBuf>,
    /// File of admin tokens (everything), one a line.
    #[arg(long, env = "EMS_ADMIN_TOKEN_FILE")]
    pub admin_token_file: Option<PathBuf>,
    /// File of viewer tokens (read-only GETs, /metrics), one a line.
    #[arg(long, env = "EMS_VIEWER_TOKEN_FILE")]
    pub viewer_token_file: Option<PathBuf>,
    /// Fleet tokens, comma-separated (environment only: a flag would show in `ps`).
    #[arg(long, env = "EMS_FLEET_TOKENS", hide = true, hide_env_values = true)]
    pub fleet_tokens: Option<String>,
    /// Admin tokens, comma-separated (environment only).
    #[arg(long, env = "EMS_ADMIN_TOKENS", hide = true, hide_env_values = true)]
    pub admin_tokens: Option<String>,
    /// Viewer tokens, comma-separated (environment only).
    #[arg(long, env = "EMS_VIEWER_TOKENS", hide = true, hide_env_values = true)]
    pub viewer_tokens: Option<String>,
    /// Serve without authentication on a non-loopback address (never in production).
    #[arg(long, env = "EMS_INSECURE_NO_AUTH")]
    pub insecure_no_auth: bool,
    /// After SIGTERM, seconds in-flight requests may take before connections are closed [default: 10].
    #[arg(long, env = "EMS_SHUTDOWN_GRACE_S")]
    pub shutdown_grace_s: Option<f64>,
    /// Longest wait for a request's headers, also the idle keep-alive timeout, s [default: 30].
    #[arg(long, env = "EMS_HEADER_READ_TIMEOUT_S")]
    pub header_read_timeout_s: Option<f64>,
    /// Longest time to receive a request body, s [default: 30].
    #[arg(long, env = "EMS_BODY_TIMEOUT_S")]
    pub body_timeout_s: Option<f64>,
    /// Most open client connections [default: 4096].
    #[arg(long, env = "EMS_MAX_CONNECTIONS")]
    pub max_connections: Option<usize>,
    /// Log format on stderr: text or json [default: text, without colour unless stderr is a terminal].
    #[arg(long, env = "EMS_LOG_FORMAT", value_enum)]
    pub log_format: Option<LogFormat>,
    /// OTLP/HTTP trace endpoint (a build with `--features otel`), e.g. http://127.0.0.1:4318/v1/traces.
    #[arg(long, env = "EMS_OTLP_ENDPOINT")]
    pub otlp_endpoint: Option<String>,
}

impl Args {
    /// Resolves the final configuration (see the module doc for precedence) and validates it.
    pub fn resolve(&self) -> anyhow::Result<Config> {
        let mut c = match &self.config {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("reading config file {}", path.display()))?;
                toml::from_str::<Config>(&text)
                    .with_context(|| format!("parsing config file {}", path.display()))?
            }
            None => Config::default(),
        };
        macro_rules! take {
            ($($f:ident),*) => { $( if let Some(v) = self.$f.clone() { c.$f = v; } )* };
        }
        take!(
            bind,
            line,
            plf_kind,
            soc_sc_points,
            control_levels,
            cache_mb,
            workers,
            queue_bound,
            request_timeout_ms,
            planning,
            body_limit_bytes,
            max_route_samples,
            horizon_s,
            plf_bucket,
            soh_wear_bucket,
            soc_bat_bucket,
            soc_sc_target_bucket,
            retain_days,
            max_routes,
            max_route_mb,
            max_vehicle_types,
            shutdown_grace_s,
            header_read_timeout_s,
            body_timeout_s,
            max_connections,
            log_format
        );
        if let Some(d) = self.train_to {
            c.train_to = Some(d);
        }
        if let Some(s) = self.retrain_every {
            c.retrain_every_s = s;
        }
        if let Some(k) = self.nowcast_shrink {
            c.nowcast_shrink = Some(k);
        }
        if let Some(url) = &self.database_url {
            c.database_url.clone_from(url);
        }
        if self.otlp_endpoint.is_some() {
            c.otlp_endpoint.clone_from(&self.otlp_endpoint);
        }
        c.insecure_no_auth |= self.insecure_no_auth;
        for (field, value) in [
            (&mut c.fleet_token_file, &self.fleet_token_file),
            (&mut c.admin_token_file, &self.admin_token_file),
            (&mut c.viewer_token_file, &self.viewer_token_file),
        ] {
            if value.is_some() {
                field.clone_from(value);
            }
        }
        let mut tokens = Tokens::default();
        for (role, file, list) in [
            (Role::Fleet, &c.fleet_token_file, &self.fleet_tokens),
            (Role::Admin, &c.admin_token_file, &self.admin_tokens),
            (Role::Viewer, &c.viewer_token_file, &self.viewer_tokens),
        ] {
            if let Some(path) = file {
                tokens.add_file(role, path)?;
            }
            if let Some(list) = list {
                tokens.add_list(role, list);
            }
        }
        c.tokens = tokens;
        if self.data_dir.is_some() {
            c.data_dir = self.data_dir.clone();
        }
        if self.routes_dir.is_some() {
            c.routes_dir = self.routes_dir.clone();
        }
        if self.model.is_some() {
            c.model = self.model.clone();
        }
        c.validate()?;
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_match_spec() {
        let c = Config::default();
        c.validate().unwrap();
        assert_eq!(c.bind.to_string(), "127.0.0.1:8080");
        assert_eq!(c.database_url, "sqlite://ems-state/ems.db");
        assert_eq!(c.planner_config().dp, ems_dp::DpConfig::default());
        assert_eq!(c.planner_config().guards, SocGuards::DEFAULT);
    }

    #[test]
    fn flags_override_the_toml_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.toml");
        std::fs::write(
            &path,
            "cache_mb = 7\nqueue_bound = 3\nplanning = \"receding\"\n",
        )
        .unwrap();
        let args = Args {
            config: Some(path),
            queue_bound: Some(5),
            ..Args::default()
        };
        let c = args.resolve().unwrap();
        assert_eq!(
            (c.cache_mb, c.queue_bound, c.planning),
            (7, 5, PlanningMode::Receding)
        );
    }

    #[test]
    fn retrain_periods_parse_with_units() {
        assert_eq!(parse_every("1d"), Ok(86_400));
        assert_eq!(parse_every("6h"), Ok(21_600));
        assert_eq!(parse_every("30m"), Ok(1_800));
        assert_eq!(parse_every("off"), Ok(0));
        assert!(parse_every("1w").unwrap_err().contains("unit"));
        assert!(parse_every("d").is_err());
        assert!(parse_every("12").is_err());
    }

    #[test]
    fn crossed_rule_guards_are_rejected() {
        let c = Config {
            rule_soc_sc_low: 0.99,
            rule_soc_sc_high: 0.51,
            ..Config::default()
        };
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("rule_soc_sc_low"));
    }

    #[test]
    fn an_even_control_grid_is_rejected() {
        let c = Config {
            control_levels: 40,
            ..Config::default()
        };
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("control_levels"));
    }
}
