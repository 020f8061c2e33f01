//! A virtual fleet: N buses as tokio tasks in one process, for simulation and
//! load tests of the cloud.
//!
//! Bus `i` starts `i/N` of a poll period after the first (so requests spread
//! evenly instead of arriving in one burst), joins a trip under way at a
//! seeded position, and draws its own initial state, battery age, trip hour
//! and actual load from [`FleetVariation`]. Each bus drives trips back to back
//! until it has simulated `duration_s`. All buses share one HTTP client (one
//! connection pool) and one [`Stats`], so the latency histogram covers every
//! plan request of the fleet.

use std::sync::Arc;
use std::time::{Duration, Instant};

use chrono::{DateTime, FixedOffset, NaiveDate, TimeZone};
use hess_model::DriveCycle;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use rand::{Rng, SeedableRng};
use rand_xoshiro::SplitMix64;
use serde::{Deserialize, Serialize};

use crate::client::{CloudClient, Token};
use crate::config::BusConfig;
use crate::health::HealthSources;
use crate::plant::PlantState;
use crate::report::BusReport;
use crate::reporter::{ReportTally, TripReporter};
use crate::stats::{ErrorCounts, LatencyMs, Stats};
use crate::trip::run_trip;
use crate::BusProbe;

/// How the buses of a fleet differ. Ranges are uniform draws per bus.
///
/// The defaults keep the number of distinct cloud planning conditions modest
/// (three battery ages, a battery SOC inside one 5 % bucket, five trip hours),
/// as a real fleet's would be, so the shared value tables are reused.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FleetVariation {
    /// Initial SOC_sc range.
    pub soc_sc: (f64, f64),
    /// Initial battery SOC range.
    pub soc_bat: (f64, f64),
    /// Battery states of health, one picked per bus.
    pub soh_choices: Vec<f64>,
    /// Local trip-start hours, one picked per bus (the cloud predicts the PLF by hour).
    pub trip_hours: Vec<u32>,
    /// The day of the trips (local date).
    pub trip_date: NaiveDate,
    /// The local time's offset east of UTC, s (+08:00 = 28 800).
    pub utc_offset_s: i32,
    /// Actual load factor range.
    pub actual_plf: (f64, f64),
    /// Actual load factor of the trips starting at an hour, where known (for
    /// example from passenger counts); other hours draw from `actual_plf`.
    pub actual_plf_by_hour: Vec<(u32, f64)>,
    /// Join the first trip at a random position (true) or at its start.
    pub join_under_way: bool,
}

impl Default for FleetVariation {
    fn default() -> Self {
        Self {
            soc_sc: (0.65, 0.90),
            soc_bat: (0.58, 0.62),
            soh_choices: vec![1.0, 0.95, 0.90],
            trip_hours: vec![7, 8, 12, 17, 18],
            trip_date: NaiveDate::from_ymd_opt(2014, 11, 3).unwrap_or_default(),
            utc_offset_s: 8 * 3600,
            actual_plf: (0.2, 0.9),
            actual_plf_by_hour: Vec::new(),
            join_under_way: true,
        }
    }
}

/// A fleet run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FleetConfig {
    /// The cloud, e.g. `http://127.0.0.1:8080`.
    pub server: String,
    /// Number of buses.
    pub buses: usize,
    /// Routes, assigned round robin; empty: every route the cloud lists.
    pub routes: Vec<String>,
    /// Simulated seconds per wall second.
    pub time_scale: f64,
    /// Simulated seconds each bus drives.
    pub duration_s: f64,
    /// Seed of every per-bus draw.
    pub seed: u64,
    /// Starts are spread over this many simulated seconds (default: one poll period).
    pub stagger_s: f64,
    /// How buses differ.
    pub variation: FleetVariation,
    /// Settings every bus shares (timeouts, retries, poll period, traffic…);
    /// id, route, state, load and seed are drawn per bus.
    pub bus: BusConfig,
    /// Show a progress bar on stderr when it is a terminal.
    pub progress: bool,
    /// Bearer token for the cloud (a `fleet` token).
    #[serde(default, skip_serializing)]
    pub token: Option<Token>,
    /// Send each trip's report to the cloud (`POST /v1/trips`) when it ends.
    pub report_trips: bool,
    /// At the end of the run, how long to wait for trip reports still being sent, s.
    pub report_wait_s: f64,
}

impl Default for FleetConfig {
    fn default() -> Self {
        Self {
            server: "http://127.0.0.1:8080".into(),
            buses: 10,
            routes: Vec::new(),
            time_scale: 10.0,
            duration_s: 600.0,
            seed: 1,
            stagger_s: ems_api::PLAN_PERIOD_S,
            variation: FleetVariation::default(),
            bus: BusConfig::default(),
            progress: true,
            token: None,
            report_trips: true,
            report_wait_s: 30.0,
        }
    }
}

/// Most buses in one fleet.
pub const MAX_BUSES: usize = 100_000;

impl FleetConfig {
    /// Checks the settings once, naming the option.
    pub fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(
            (1..=MAX_BUSES).contains(&self.buses),
            "--buses {} must be in 1..={MAX_BUSES}",
            self.buses
        );
        anyhow::ensure!(
            self.duration_s.is_finite() && (1.0..=1e7).contains(&self.duration_s),
            "--duration {} must be in [1, 1e7] s",
            self.duration_s
        );
        anyhow::ensure!(
            self.report_wait_s.is_finite() && (0.0..=3600.0).contains(&self.report_wait_s),
            "report_wait_s {} must be in [0, 3600] s",
            self.report_wait_s
        );
        anyhow::ensure!(
            self.stagger_s.is_finite() && self.stagger_s >= 0.0,
            "stagger_s {} must be >= 0",
            self.stagger_s
        );
        for r in &self.routes {
            anyhow::ensure!(
                crate::valid_route_id(r),
                "--routes: `{r}` is not a route id (1-64 of [A-Za-z0-9._-])"
            );
        }
        let v = &self.variation;
        for (name, (lo, hi), min, max) in [
            ("soc_sc", v.soc_sc, 0.5, 0.99),
            ("soc_bat", v.soc_bat, 0.1, 0.9),
            ("actual_plf", v.actual_plf, 0.0, 1.0),
        ] {
            anyhow::ensure!(
                lo.is_finite() && hi.is_finite() && min <= lo && lo <= hi && hi <= max,
                "variation.{name} ({lo}, {hi}) must be an ordered range inside [{min}, {max}]"
            );
        }
        anyhow::ensure!(
            !v.soh_choices.is_empty() && v.soh_choices.iter().all(|s| (0.0..=1.0).contains(s)),
            "variation.soh_choices must be fractions in [0, 1], at least one"
        );
        anyhow::ensure!(
            v.actual_plf_by_hour
                .iter()
                .all(|(h, p)| *h < 24 && p.is_finite() && (0.0..=1.0).contains(p)),
            "variation.actual_plf_by_hour must pair hours 0..=23 with fractions in [0, 1]"
        );
        anyhow::ensure!(
            !v.trip_hours.is_empty() && v.trip_hours.iter().all(|h| *h < 24),
            "variation.trip_hours must be hours 0..=23, at least one"
        );
        let sample = BusConfig {
            time_scale: self.time_scale,
            ..self.bus.clone()
        };
        sample.validate()?;
        for &h in &v.trip_hours {
            self.trip_start(h)?;
        }
        Ok(())
    }

    /// The start of a trip at local `hour` of the trip date.
    fn trip_start(&self, hour: u32) -> anyhow::Result<DateTime<FixedOffset>> {
        let v = &self.variation;
        let offset = FixedOffset::east_opt(v.utc_offset_s).ok_or_else(|| {
            anyhow::anyhow!(
                "variation.utc_offset_s {} must be within ±86 400 s",
                v.utc_offset_s
            )
        })?;
        v.trip_date
            .and_hms_opt(hour, 0, 0)
            .and_then(|t| offset.from_local_datetime(&t).single())
            .ok_or_else(|| anyhow::anyhow!("variation.trip_hours: {hour} h is not a time of day"))
    }
}

/// What the fleet did: the load-test figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FleetReport {
    pub buses: usize,
    /// Simulated seconds per bus.
    pub duration_s: f64,
    /// Plans received by the whole fleet.
    pub plans: u64,
    /// Plans per wall second over the run.
    pub plans_per_s: f64,
    /// Latency of answered plan requests (successful ones), ms.
    pub latency_ms: LatencyMs,
    /// Failed request attempts by kind.
    pub errors: ErrorCounts,
    /// Polls that got no plan after every retry, summed over buses.
    pub polls_failed: u64,
    /// The most polls any one bus failed.
    pub polls_failed_max_per_bus: u64,
    /// Buses that failed at least one poll.
    pub buses_with_failed_polls: usize,
    /// Simulated seconds on the pure rule, summed over buses.
    pub fallback_s_total: f64,
    /// Plans the buses' acceptance check refused, by reason, over every trip.
    pub rejected_plans: ems_trip::RejectedPlans,
    /// Mean over buses of the settled cost of everything the bus drove, USD.
    pub cost_usd_mean: f64,
    pub soc_sc_min: f64,
    pub soc_sc_max: f64,
    /// Trip reports sent to the cloud, failed, or unsent when the run ended.
    pub trip_reports: ReportTally,
    /// Wall time of the run, s (not part of the JSON report).
    #[serde(skip)]
    pub wall_s: f64,
    /// Every trip of every bus (not part of the JSON report).
    #[serde(skip)]
    pub trips: Vec<BusReport>,
}

impl std::fmt::Display for FleetReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let l = &self.latency_ms;
        let e = &self.errors;
        writeln!(
            f,
            "fleet of {} buses, {:.0} simulated s each, {:.1} s wall",
            self.buses, self.duration_s, self.wall_s
        )?;
        writeln!(
            f,
            "  plans     {} ({:.1} per s)",
            self.plans, self.plans_per_s
        )?;
        writeln!(
            f,
            "  latency   p50 {:.1} ms, p90 {:.1} ms, p99 {:.1} ms, max {:.1} ms",
            l.p50, l.p90, l.p99, l.max
        )?;
        writeln!(
            f,
            "  errors    timeout {}, connect {}, 4xx {}, 5xx {}, 503 {}",
            e.timeout, e.connect, e.http_4xx, e.http_5xx, e.rejected_503
        )?;
        writeln!(
            f,
            "  polls     {} failed after every retry ({} buses, at most {} per bus)",
            self.polls_failed, self.buses_with_failed_polls, self.polls_failed_max_per_bus
        )?;
        writeln!(
            f,
            "  rejected  {} plans by the onboard check {:?}",
            self.rejected_plans.total(),
            self.rejected_plans.0
        )?;
        writeln!(f, "  fallback  {:.0} s in total", self.fallback_s_total)?;
        let t = &self.trip_reports;
        writeln!(
            f,
            "  reports   {} trip reports sent, {} failed, {} unsent",
            t.sent, t.failed, t.unsent
        )?;
        writeln!(
            f,
            "  cost      {:.4} USD settled per bus on average",
            self.cost_usd_mean
        )?;
        write!(
            f,
            "  SOC_sc    {:.2} % .. {:.2} %",
            100.0 * self.soc_sc_min,
            100.0 * self.soc_sc_max
        )
    }
}

/// One bus's draws.
fn bus_config(
    cfg: &FleetConfig,
    i: usize,
    route_id: &str,
    steps: usize,
) -> anyhow::Result<BusConfig> {
    let v = &cfg.variation;
    let mut rng =
        SplitMix64::seed_from_u64(cfg.seed.wrapping_mul(0x9E37_79B9).wrapping_add(i as u64));
    let hour = v.trip_hours[rng.random_range(0..v.trip_hours.len())];
    let soh = v.soh_choices[rng.random_range(0..v.soh_choices.len())];
    let start = PlantState {
        soc_bat: rng.random_range(v.soc_bat.0..=v.soc_bat.1),
        soc_sc: rng.random_range(v.soc_sc.0..=v.soc_sc.1),
    };
    let start_position_s = if v.join_under_way {
        rng.random_range(0..steps.max(1))
    } else {
        0
    };
    Ok(BusConfig {
        bus_id: format!("bus-{i:05}"),
        route_id: route_id.to_owned(),
        time_scale: cfg.time_scale,
        seed: rng.random(),
        actual_plf: {
            // Draw either way, so a by-hour table does not shift the other draws.
            let drawn = rng.random_range(v.actual_plf.0..=v.actual_plf.1);
            v.actual_plf_by_hour
                .iter()
                .find(|(h, _)| *h == hour)
                .map_or(drawn, |&(_, p)| p)
        },
        start,
        // One charge-sustaining target for the whole fleet (the operator's), not
        // each trip's start: buses start anywhere in `variation.soc_sc`, and
        // back-to-back trips start where the last one ended.
        soc_sc_target: Some(
            cfg.bus
                .soc_sc_target
                .unwrap_or(ems_api::DEFAULT_SOC_SC_TARGET),
        ),
        soh,
        start_position_s,
        trip_start: cfg.trip_start(hour)?,
        ..cfg.bus.clone()
    })
}

/// Drives one bus for `duration_s` simulated seconds, trip after trip, handing each trip's
/// report to `reporter` (which sends it in the background) as the trip ends.
async fn drive(
    mut bus: BusConfig,
    route: Arc<DriveCycle>,
    duration_s: f64,
    client: CloudClient,
    stats: Arc<Stats>,
    probe: Arc<BusProbe>,
    reporter: Option<Arc<TripReporter>>,
) -> anyhow::Result<Vec<BusReport>> {
    let mut trips = Vec::new();
    let mut left = duration_s;
    let mut trip = 0u64;
    let base_id = bus.bus_id.clone();
    while left >= 1.0 {
        bus.max_duration_s = Some(left);
        let report = run_trip(&bus, &route, &client, stats.clone(), probe.clone()).await?;
        if let Some(r) = &reporter {
            r.submit(report.to_wire(&bus.trip_start.to_rfc3339()));
        }
        left -= report.to_s - report.from_s;
        // The next trip: from the terminus, with the state this one ended in,
        // starting when this one ended (the cloud predicts its load by hour).
        trip += 1;
        let secs = (report.to_s - report.from_s).round() as i64;
        if let Some(next) =
            chrono::TimeDelta::try_seconds(secs).and_then(|d| bus.trip_start.checked_add_signed(d))
        {
            bus.trip_start = next;
        }
        bus.start_position_s = 0;
        bus.start = PlantState {
            soc_bat: report.cost.soc_bat_end.clamp(0.1, 0.9),
            soc_sc: report.cost.soc_sc_end.clamp(0.5, 0.99),
        };
        bus.seed = bus.seed.wrapping_add(trip);
        bus.bus_id = base_id.clone();
        trips.push(report);
    }
    Ok(trips)
}

/// Runs the fleet against the cloud and reports the load-test figures.
pub async fn run_fleet(cfg: FleetConfig) -> anyhow::Result<FleetReport> {
    run_fleet_reporting(cfg, &HealthSources::default()).await
}

/// [`run_fleet`], registering every bus's probe with `health` (the `/healthz` endpoint's
/// plan tallies).
pub async fn run_fleet_reporting(
    cfg: FleetConfig,
    health: &HealthSources,
) -> anyhow::Result<FleetReport> {
    cfg.validate()?;
    let client = CloudClient::new(
        &cfg.server,
        Duration::from_millis(cfg.bus.request_timeout_ms),
    )?
    .with_token(cfg.token.clone());
    let reporter = cfg.report_trips.then(|| {
        Arc::new(TripReporter::start(
            client.clone(),
            TripReporter::default_policy(),
            cfg.seed,
        ))
    });
    let route_ids = if cfg.routes.is_empty() {
        let list = client
            .routes()
            .await
            .map_err(|e| anyhow::anyhow!("listing the cloud's routes: {e}"))?;
        anyhow::ensure!(!list.routes.is_empty(), "the cloud lists no routes");
        list.routes.into_iter().map(|r| r.id).collect()
    } else {
        cfg.routes.clone()
    };
    let mut routes = Vec::with_capacity(route_ids.len());
    for id in &route_ids {
        routes.push((
            id.clone(),
            Arc::new(
                client
                    .route_with_retries(id, &cfg.bus.retry, cfg.seed)
                    .await?,
            ),
        ));
    }

    let stats = Arc::new(Stats::new());
    let probes: Vec<Arc<BusProbe>> = (0..cfg.buses)
        .map(|_| Arc::new(BusProbe::default()))
        .collect();
    for probe in &probes {
        health.register(probe.clone());
    }
    let total_steps = (cfg.buses as f64 * cfg.duration_s).ceil() as u64;
    let bar = if cfg.progress {
        ProgressBar::with_draw_target(Some(total_steps), ProgressDrawTarget::stderr())
    } else {
        ProgressBar::hidden()
    };
    if let Ok(style) =
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {percent:>3}% {msg}")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    let t0 = Instant::now();
    let mut tasks = tokio::task::JoinSet::new();
    for (i, probe) in probes.iter().enumerate() {
        let (route_id, route) = &routes[i % routes.len()];
        let bus = bus_config(&cfg, i, route_id, route.steps())?;
        let delay =
            Duration::from_secs_f64(cfg.stagger_s * i as f64 / cfg.buses as f64 / cfg.time_scale);
        let (route, client, stats, probe, reporter) = (
            route.clone(),
            client.clone(),
            stats.clone(),
            probe.clone(),
            reporter.clone(),
        );
        let duration_s = cfg.duration_s;
        tasks.spawn(async move {
            tokio::time::sleep(delay).await;
            drive(bus, route, duration_s, client, stats, probe, reporter).await
        });
    }
    let ticker = {
        let (bar, probes, stats) = (bar.clone(), probes.clone(), stats.clone());
        tokio::spawn(async move {
            loop {
                tokio::time::sleep(Duration::from_millis(200)).await;
                bar.set_position(probes.iter().map(|p| p.steps()).sum());
                let e = stats.counters.errors().total();
                bar.set_message(format!("{} plans, {e} errors", stats.counters.plans()));
            }
        })
    };

    let mut trips = Vec::new();
    let mut per_bus_cost = Vec::with_capacity(cfg.buses);
    let mut per_bus_failed = Vec::with_capacity(cfg.buses);
    while let Some(joined) = tasks.join_next().await {
        let bus_trips = joined.map_err(|e| anyhow::anyhow!("a bus task failed: {e}"))??;
        per_bus_cost.push(bus_trips.iter().map(|t| t.cost.settled_usd).sum::<f64>());
        per_bus_failed.push(bus_trips.iter().map(|t| t.plans_failed).sum::<u64>());
        trips.extend(bus_trips);
    }
    ticker.abort();
    bar.finish_and_clear();
    let wall_s = t0.elapsed().as_secs_f64();
    // Every bus task has ended, so the reporter is the last holder.
    let trip_reports = match reporter.map(Arc::try_unwrap) {
        Some(Ok(r)) => r.finish(Duration::from_secs_f64(cfg.report_wait_s)).await,
        Some(Err(_)) => anyhow::bail!("the trip reporter is still shared after the run"),
        None => ReportTally::default(),
    };
    let plans = stats.counters.plans();
    let fold = |init: f64, f: fn(f64, f64) -> f64, g: fn(&BusReport) -> f64| {
        trips.iter().map(g).fold(init, f)
    };
    Ok(FleetReport {
        buses: cfg.buses,
        duration_s: cfg.duration_s,
        plans,
        plans_per_s: if wall_s > 0.0 {
            plans as f64 / wall_s
        } else {
            0.0
        },
        latency_ms: stats.latency_ms(),
        errors: stats.counters.errors(),
        polls_failed: per_bus_failed.iter().sum(),
        polls_failed_max_per_bus: per_bus_failed.iter().copied().max().unwrap_or(0),
        buses_with_failed_polls: per_bus_failed.iter().filter(|&&n| n > 0).count(),
        fallback_s_total: trips.iter().map(|t| t.log.fallback_s).sum(),
        rejected_plans: trips
            .iter()
            .fold(ems_trip::RejectedPlans::default(), |mut all, t| {
                all.merge(&t.log.rejected_plans);
                all
            }),
        cost_usd_mean: per_bus_cost.iter().sum::<f64>() / per_bus_cost.len().max(1) as f64,
        soc_sc_min: fold(f64::INFINITY, f64::min, |t| t.cost.soc_sc_min),
        soc_sc_max: fold(f64::NEG_INFINITY, f64::max, |t| t.cost.soc_sc_max),
        trip_reports,
        wall_s,
        trips,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buses_differ_but_draws_are_reproducible() {
        let cfg = FleetConfig::default();
        let a = bus_config(&cfg, 0, "r", 1000).unwrap();
        let b = bus_config(&cfg, 1, "r", 1000).unwrap();
        assert_ne!((a.start.soc_sc, a.seed), (b.start.soc_sc, b.seed));
        assert_eq!(a, bus_config(&cfg, 0, "r", 1000).unwrap());
        a.validate().unwrap();
        assert!(a.trip_start.to_rfc3339().starts_with("2014-11-03T"));
    }

    #[test]
    fn a_fleet_of_no_buses_is_refused_by_name() {
        let cfg = FleetConfig {
            buses: 0,
            ..Default::default()
        };
        assert!(cfg.validate().unwrap_err().to_string().contains("--buses"));
    }

    #[test]
    fn the_json_report_has_exactly_the_documented_keys() {
        let r = FleetReport {
            buses: 1,
            duration_s: 1.0,
            plans: 0,
            plans_per_s: 0.0,
            latency_ms: LatencyMs::default(),
            errors: ErrorCounts::default(),
            polls_failed: 0,
            polls_failed_max_per_bus: 0,
            buses_with_failed_polls: 0,
            fallback_s_total: 0.0,
            rejected_plans: Default::default(),
            cost_usd_mean: 0.0,
            soc_sc_min: 0.8,
            soc_sc_max: 0.8,
            trip_reports: ReportTally::default(),
            wall_s: 1.0,
            trips: vec![],
        };
        let v = serde_json::to_value(&r).unwrap();
        let mut keys: Vec<_> = v.as_object().unwrap().keys().cloned().collect();
        keys.sort();
        assert_eq!(
            keys,
            [
                "buses",
                "buses_with_failed_polls",
                "cost_usd_mean",
                "duration_s",
                "errors",
                "fallback_s_total",
                "latency_ms",
                "plans",
                "plans_per_s",
                "polls_failed",
                "polls_failed_max_per_bus",
                "rejected_plans",
                "soc_sc_max",
                "soc_sc_min",
                "trip_reports"
            ]
        );
        let mut e: Vec<_> = v["errors"].as_object().unwrap().keys().cloned().collect();
        e.sort();
        assert_eq!(
            e,
            ["connect", "http_4xx", "http_5xx", "rejected_503", "timeout"]
        );
        let mut l: Vec<_> = v["latency_ms"]
            .as_object()
            .unwrap()
            .keys()
            .cloned()
            .collect();
        l.sort();
        assert_eq!(l, ["max", "p50", "p90", "p99"]);
    }
}
