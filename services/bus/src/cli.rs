//! The command line of `ems-bus`: `run` (one bus, one trip) and `fleet`
//! (a virtual fleet / load test). Parsing and one-line error messages live
//! here so the binary stays a few lines.

use std::path::PathBuf;
use std::time::Duration;

use clap::{Args, Parser, Subcommand};
use hess_model::DriveCycle;
use rand::{Rng, SeedableRng};
use rand_xoshiro::SplitMix64;

use crate::client::{CloudClient, Token};
use crate::config::{parse_trip_start, BusConfig, MAX_TIME_SCALE};
use crate::fleet::{run_fleet_reporting, FleetConfig};
use crate::plant::PlantState;
use crate::reporter::TripReporter;
use crate::stats::Stats;
use crate::traffic::TrafficParams;
use crate::trip::run_trip;

/// The vehicle side of the cloud EMS: a virtual hybrid bus (or fleet) that plans with the cloud.
#[derive(Debug, Parser)]
#[command(name = "ems-bus", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Drive one trip: 1 Hz onboard control against a virtual HESS, plans from the cloud every 60 s.
    Run(RunArgs),
    /// Run N virtual buses against the cloud and report plan latency and errors (a load test).
    Fleet(FleetArgs),
    /// Check a running fleet's health endpoint on this host: exit 0 when GET /healthz answers
    /// 200, else 1 (the container health check).
    Healthcheck(HealthcheckArgs),
}

/// `ems-bus healthcheck`.
#[derive(Debug, Args)]
pub struct HealthcheckArgs {
    /// The fleet's --health-bind address; 0.0.0.0 / [::] are checked on loopback.
    #[arg(
        long,
        value_name = "ADDR:PORT",
        env = "EMS_HEALTH_BIND",
        default_value = "127.0.0.1:9090"
    )]
    pub health_bind: std::net::SocketAddr,
    /// Longest wait for the connection and for the answer, s.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..=600))]
    pub timeout_s: u64,
}

fn number(s: &str) -> Result<f64, String> {
    let x: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a number"))?;
    if x.is_finite() {
        Ok(x)
    } else {
        Err(format!("`{s}` is not a finite number"))
    }
}

fn time_scale(s: &str) -> Result<f64, String> {
    let x = number(s)?;
    if (1e-3..=MAX_TIME_SCALE).contains(&x) {
        Ok(x)
    } else {
        Err(format!(
            "{x} must be in [0.001, {MAX_TIME_SCALE}] simulated seconds per wall second"
        ))
    }
}

fn fraction(s: &str) -> Result<f64, String> {
    let x = number(s)?;
    if (0.0..=1.0).contains(&x) {
        Ok(x)
    } else {
        Err(format!("{x} must be a fraction in [0, 1]"))
    }
}

fn duration(s: &str) -> Result<f64, String> {
    let x = number(s)?;
    if (1.0..=1e7).contains(&x) {
        Ok(x)
    } else {
        Err(format!("{x} must be in [1, 1e7] simulated seconds"))
    }
}

/// `ems-bus run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// The cloud service, e.g. http://127.0.0.1:8080.
    #[arg(long, value_name = "URL")]
    pub server: String,
    /// This bus's id.
    #[arg(long, value_name = "ID")]
    pub bus_id: String,
    /// The route's id at the cloud.
    #[arg(long, value_name = "ROUTE")]
    pub route: String,
    /// Read the route's speed profile from this CSV (time_s,speed_mps[,grade_rad]) instead of the cloud.
    #[arg(long, value_name = "PATH")]
    pub route_csv: Option<PathBuf>,
    /// Simulated seconds per wall second.
    #[arg(long, value_name = "X", default_value_t = 1.0, value_parser = time_scale)]
    pub time_scale: f64,
    /// Print the trip report as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// Seed of the traffic variation (and of the actual PLF when not given).
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub seed: u64,
    /// Actual passenger load factor [default: drawn from the seed in 0.2..0.9].
    #[arg(long, value_name = "X", value_parser = fraction)]
    pub actual_plf: Option<f64>,
    /// Send the actual PLF to the cloud as measured (it then plans for it, not its prediction).
    #[arg(long)]
    pub send_observed_plf: bool,
    /// Initial supercapacitor SOC, fraction in [0.5, 0.99].
    #[arg(long, value_name = "X", default_value_t = PlantState::TRIP_START.soc_sc, value_parser = number)]
    pub soc_sc: f64,
    /// Initial battery SOC, fraction in [0.1, 0.9].
    #[arg(long, value_name = "X", default_value_t = PlantState::TRIP_START.soc_bat, value_parser = number)]
    pub soc_bat: f64,
    /// Battery state of health, fraction.
    #[arg(long, value_name = "X", default_value_t = 1.0, value_parser = fraction)]
    pub soh: f64,
    /// Trip start, RFC 3339 with offset (the cloud predicts the PLF for its hour).
    #[arg(long, value_name = "TIME", default_value = "2014-11-03T08:00:00+08:00")]
    pub trip_start: String,
    /// Stop after this many simulated seconds.
    #[arg(long, value_name = "S", value_parser = duration)]
    pub duration: Option<f64>,
    /// Drive the schedule exactly (no speed noise, no stop changes).
    #[arg(long)]
    pub no_traffic: bool,
    /// Re-plan period, simulated seconds.
    #[arg(long, value_name = "S", default_value_t = 60.0, value_parser = number)]
    pub poll_period_s: f64,
    /// Deadline of one plan request, wall milliseconds.
    #[arg(long, value_name = "MS", default_value_t = 2_000, value_parser = clap::value_parser!(u64).range(1..))]
    pub request_timeout_ms: u64,
    /// Logical time: at each poll the trip waits until the cloud answered or the poll was given
    /// up (simulated time stops meanwhile), so the figures do not depend on the machine's load.
    /// A real bus never waits; a load test measures real time: leave it off there.
    #[arg(long)]
    pub logical_time: bool,
    #[command(flatten)]
    pub auth: TokenArgs,
    /// Do not send the trip report to the cloud when the trip ends.
    #[arg(long)]
    pub no_trip_report: bool,
}

/// `ems-bus fleet`.
#[derive(Debug, Args)]
pub struct FleetArgs {
    /// The cloud service, e.g. http://127.0.0.1:8080.
    #[arg(long, value_name = "URL", env = "EMS_SERVER")]
    pub server: String,
    /// Number of buses.
    #[arg(long, value_name = "N", env = "EMS_BUSES", value_parser = clap::value_parser!(u64).range(1..=crate::fleet::MAX_BUSES as u64))]
    pub buses: u64,
    /// Routes to assign round robin, comma-separated [default: every route the cloud lists].
    #[arg(long, value_name = "ID,...", env = "EMS_ROUTES", value_delimiter = ',', num_args = 1..)]
    pub routes: Vec<String>,
    /// Simulated seconds per wall second.
    #[arg(long, value_name = "X", env = "EMS_TIME_SCALE", default_value_t = 10.0, value_parser = time_scale)]
    pub time_scale: f64,
    /// Simulated seconds each bus drives.
    #[arg(long, value_name = "S", env = "EMS_DURATION_S", default_value_t = 600.0, value_parser = duration)]
    pub duration: f64,
    /// Print the report as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// Seed of every per-bus draw.
    #[arg(long, value_name = "N", env = "EMS_SEED", default_value_t = 1)]
    pub seed: u64,
    /// Deadline of one plan request, wall milliseconds.
    #[arg(long, value_name = "MS", env = "EMS_PLAN_TIMEOUT_MS", default_value_t = 2_000, value_parser = clap::value_parser!(u64).range(1..))]
    pub request_timeout_ms: u64,
    /// Drive every schedule exactly (no traffic variation).
    #[arg(long)]
    pub no_traffic: bool,
    /// Answer `GET /healthz` on this address while the fleet runs (for container health checks).
    #[arg(long, value_name = "ADDR:PORT", env = "EMS_HEALTH_BIND")]
    pub health_bind: Option<std::net::SocketAddr>,
    /// Logical time: at each poll the trip waits until the cloud answered or the poll was given
    /// up (simulated time stops meanwhile), so the figures do not depend on the machine's load.
    /// A real bus never waits; a load test measures real time: leave it off there.
    #[arg(long)]
    pub logical_time: bool,
    /// Battery states of health to draw each bus's from, e.g. `1,0.95,0.9,0.8,0.7`
    /// (a mixed-age fleet) [default: 1,0.95,0.9].
    #[arg(long, value_name = "X,...", env = "EMS_SOH_CHOICES", value_delimiter = ',', value_parser = fraction)]
    pub soh_choices: Vec<f64>,
    #[command(flatten)]
    pub auth: TokenArgs,
    /// Do not send trip reports to the cloud.
    #[arg(long)]
    pub no_trip_reports: bool,
}

impl RunArgs {
    /// The bus configuration these flags describe (validated).
    pub fn bus_config(&self) -> anyhow::Result<BusConfig> {
        let actual_plf = self.actual_plf.unwrap_or_else(|| {
            SplitMix64::seed_from_u64(self.seed ^ 0x0070_6c66).random_range(0.2..=0.9)
        });
        let cfg = BusConfig {
            bus_id: self.bus_id.clone(),
            route_id: self.route.clone(),
            trip_start: parse_trip_start(&self.trip_start)?,
            time_scale: self.time_scale,
            seed: self.seed,
            actual_plf,
            send_observed_plf: self.send_observed_plf,
            start: PlantState {
                soc_bat: self.soc_bat,
                soc_sc: self.soc_sc,
            },
            soh: self.soh,
            max_duration_s: self.duration,
            poll_period_s: self.poll_period_s,
            request_timeout_ms: self.request_timeout_ms,
            wait_for_plans: self.logical_time,
            traffic: if self.no_traffic {
                TrafficParams::none()
            } else {
                TrafficParams::default()
            },
            ..BusConfig::default()
        };
        cfg.validate()?;
        Ok(cfg)
    }
}

impl FleetArgs {
    /// The fleet configuration these flags describe (validated).
    pub fn fleet_config(&self) -> anyhow::Result<FleetConfig> {
        let mut cfg = FleetConfig {
            server: self.server.clone(),
            buses: self.buses as usize,
            routes: self
                .routes
                .iter()
                .map(|r| r.trim().to_owned())
                .filter(|r| !r.is_empty())
                .collect(),
            time_scale: self.time_scale,
            duration_s: self.duration,
            seed: self.seed,
            token: self.auth.read()?,
            report_trips: !self.no_trip_reports,
            ..FleetConfig::default()
        };
        cfg.bus.request_timeout_ms = self.request_timeout_ms;
        cfg.bus.wait_for_plans = self.logical_time;
        if !self.soh_choices.is_empty() {
            cfg.variation.soh_choices = self.soh_choices.clone();
        }
        if self.no_traffic {
            cfg.bus.traffic = TrafficParams::none();
        }
        cfg.validate()?;
        Ok(cfg)
    }
}

/// How a bus or a fleet authenticates to the cloud.
#[derive(Debug, Args)]
pub struct TokenArgs {
    /// Bearer token for the cloud (a fleet token); prefer the environment (a flag shows in `ps`).
    #[arg(long, value_name = "TOKEN", env = "EMS_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// File whose first line is the bearer token (e.g. a mounted secret); instead of --token.
    #[arg(
        long,
        value_name = "PATH",
        env = "EMS_TOKEN_FILE",
        conflicts_with = "token"
    )]
    pub token_file: Option<PathBuf>,
}

impl TokenArgs {
    /// The bearer token of `--token` or the first line of `--token-file`.
    fn read(&self) -> anyhow::Result<Option<Token>> {
        read_token(self.token.as_deref(), self.token_file.as_deref())
    }
}

/// The bearer token of `--token` or the first line of `--token-file`.
fn read_token(
    token: Option<&str>,
    file: Option<&std::path::Path>,
) -> anyhow::Result<Option<Token>> {
    if let Some(path) = file {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("--token-file {}: {e}", path.display()))?;
        let token = Token::new(text.lines().next().unwrap_or_default());
        anyhow::ensure!(
            token.is_some(),
            "--token-file {}: no token on its first line",
            path.display()
        );
        return Ok(token);
    }
    Ok(token.and_then(Token::new))
}

/// Runs a parsed command line; reports go to stdout, logs to stderr.
pub async fn execute(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Run(args) => {
            let cfg = args.bus_config()?;
            let client =
                CloudClient::new(&args.server, Duration::from_millis(cfg.request_timeout_ms))?
                    .with_token(args.auth.read()?);
            let route = match &args.route_csv {
                Some(path) => {
                    DriveCycle::load_csv(path).map_err(|e| anyhow::anyhow!("--route-csv: {e}"))?
                }
                None => {
                    client
                        .route_with_retries(&cfg.route_id, &cfg.retry, cfg.seed)
                        .await?
                }
            };
            let report = run_trip(
                &cfg,
                &route,
                &client,
                std::sync::Arc::new(Stats::new()),
                Default::default(),
            );
            let Some(report) = interruptible(report).await? else {
                return Ok(());
            };
            if !args.no_trip_report {
                // The trip is over: the report goes out now, with retries, for at most 30 s.
                let reporter =
                    TripReporter::start(client.clone(), TripReporter::default_policy(), cfg.seed);
                reporter.submit(report.to_wire(&cfg.trip_start.to_rfc3339()));
                let tally = reporter.finish(Duration::from_secs(30)).await;
                if tally.sent == 0 {
                    tracing::warn!("the trip report was not delivered to the cloud");
                }
            }
            if args.json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                println!("{report}");
            }
        }
        Command::Fleet(args) => {
            let cfg = args.fleet_config()?;
            let health = std::sync::Arc::new(crate::health::HealthSources::default());
            if let Some(addr) = args.health_bind {
                crate::health::spawn(addr, health.clone()).await?;
            }
            let Some(report) = interruptible(run_fleet_reporting(cfg, &health)).await? else {
                return Ok(());
            };
            if args.json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                println!("{report}");
            }
        }
        Command::Healthcheck(args) => {
            let timeout = Duration::from_secs(args.timeout_s);
            tokio::task::spawn_blocking(move || crate::health::probe(args.health_bind, timeout))
                .await?
                .map_err(|e| anyhow::Error::new(e).context("unhealthy"))?;
        }
    }
    Ok(())
}

/// Runs `work` until it ends, Ctrl-C (an error: the user broke the run off) or SIGTERM (`None`:
/// the orchestrator's normal stop, e.g. `docker stop`; the process exits 0 without a report,
/// within the container's grace period).
async fn interruptible<T>(
    work: impl std::future::Future<Output = anyhow::Result<T>>,
) -> anyhow::Result<Option<T>> {
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    tokio::select! {
        r = work => r.map(Some),
        _ = tokio::signal::ctrl_c() => anyhow::bail!("interrupted"),
        _ = term.recv() => {
            eprintln!("stopped by SIGTERM before the end of the run: no report");
            Ok(None)
        }
    }
}

/// A clap error as one line that names the option (clap's own text spans several).
pub fn one_line_error(e: &clap::Error) -> String {
    let text = e.render().to_string();
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let first = lines
        .next()
        .unwrap_or("error: invalid command line")
        .trim_end();
    if first.ends_with(':') {
        // A list follows, e.g. the missing required options.
        let items: Vec<&str> = text
            .lines()
            .skip(1)
            .take_while(|l| l.starts_with("  "))
            .map(str::trim)
            .collect();
        format!("{first} {}", items.join(", "))
    } else {
        first.to_owned()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str]) -> Result<Cli, clap::Error> {
        Cli::try_parse_from(std::iter::once("ems-bus").chain(args.iter().copied()))
    }

    #[test]
    fn a_bad_time_scale_is_one_line_naming_the_option() {
        let e = parse(&[
            "run",
            "--server",
            "http://x:1",
            "--bus-id",
            "b",
            "--route",
            "r",
            "--time-scale",
            "fast",
        ])
        .unwrap_err();
        let line = one_line_error(&e);
        assert!(
            line.contains("--time-scale") && !line.contains('\n'),
            "{line}"
        );
    }

    #[test]
    fn a_missing_option_is_named() {
        let e = parse(&["fleet", "--buses", "3"]).unwrap_err();
        let line = one_line_error(&e);
        assert!(line.contains("--server") && !line.contains('\n'), "{line}");
    }

    #[test]
    fn out_of_window_states_are_refused_by_name() {
        let cli = parse(&[
            "run",
            "--server",
            "http://x:1",
            "--bus-id",
            "b",
            "--route",
            "r",
            "--soc-sc",
            "0.2",
        ])
        .unwrap();
        let Command::Run(args) = cli.command else {
            panic!("run expected")
        };
        assert!(args
            .bus_config()
            .unwrap_err()
            .to_string()
            .contains("--soc-sc"));
    }

    #[test]
    fn fleet_routes_split_on_commas() {
        let cli = parse(&[
            "fleet",
            "--server",
            "http://x:1",
            "--buses",
            "2",
            "--routes",
            "a,b",
        ])
        .unwrap();
        let Command::Fleet(args) = cli.command else {
            panic!("fleet expected")
        };
        assert_eq!(args.fleet_config().unwrap().routes, ["a", "b"]);
    }
}
