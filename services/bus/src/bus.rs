//! One virtual bus on one trip: the 1 Hz onboard loop (paper Fig. 12) against
//! the virtual HESS, with the cloud planner in a task of its own.
//!
//! Two tasks talk through `watch` channels, so neither ever waits for the other:
//!
//! * the **control loop** ticks once per simulated second (`1 / time_scale`
//!   wall seconds). Every poll period it publishes the measured state as a
//!   [`PlanTrigger`]; each tick it installs the newest plan that arrived and
//!   lets the [`OnboardController`] split the actual demand. At a poll tick it
//!   gives the answer at most `plan_grace_s` of that tick — the controller acts
//!   on schedule whatever the network does;
//! * the **planner task** turns each trigger into `POST /v1/plan`, with a
//!   deadline and retries (exponential backoff with jitter) for as long as the
//!   plan could still be used, and publishes every valid answer.
//!
//! Without a valid plan (none yet, expired, cloud unreachable) the controller
//! runs the pure rule with the last rule received; the loop logs when that
//! starts and when a plan brings it back, and counts the seconds.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use ems_api::{PlanRequest, PlanResponse};
use ems_onboard::{ControllerConfig, Mode, OnboardController, Reference, Rule};
use hess_model::cycle::SplitMix64;
use hess_model::{BusModel, DriveCycle, StageCost};
use serde::{Deserialize, Serialize};
use tokio::sync::watch;

use crate::client::{CloudClient, RequestError, RetryPolicy};
use crate::plant::{settle, Plant, PlantState};
use crate::stats::{Counters, ErrorCounts, Stats};
use crate::traffic::{actual_cycle, demand_w, TrafficParams};

/// Everything one bus trip needs besides the route and the cloud. Defaults
/// from SPEC.md (start at SOC_bat 0.60, SOC_sc 0.80, new battery; re-plan
/// every 60 s; settle at 20 kW).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BusConfig {
    /// The bus's id (1..=64 printable characters).
    pub bus_id: String,
    /// The route the cloud knows the trip by.
    pub route_id: String,
    /// When the trip started, RFC 3339 with offset (the cloud predicts the PLF from it).
    pub trip_start: String,
    /// Simulated seconds per wall second (10 = ten times real time).
    pub time_scale: f64,
    /// Seed of the traffic variation and the retry jitter.
    pub seed: u64,
    /// Passenger load factor the bus actually carries (fraction).
    pub actual_plf: f64,
    /// Send `actual_plf` as the measured load (the cloud then plans for it instead of its prediction).
    pub send_observed_plf: bool,
    /// State of the stores at the start of the trip.
    pub start: PlantState,
    /// Charge-sustaining SOC_sc target the cloud plans towards and the trip is
    /// settled to; `None`: the trip's start SOC_sc (SPEC.md).
    pub soc_sc_target: Option<f64>,
    /// Battery state of health (fraction; 1 = new).
    pub soh: f64,
    /// Trip position the bus starts at, s (a fleet joins trips under way).
    pub start_position_s: usize,
    /// Stop after this many simulated seconds even if the trip goes on.
    pub max_duration_s: Option<f64>,
    /// Re-plan period, simulated s.
    pub poll_period_s: f64,
    /// How much of a poll tick the loop waits for the answer, simulated s (< 1).
    pub plan_grace_s: f64,
    /// Deadline of one request, wall ms.
    pub request_timeout_ms: u64,
    /// Retries of one poll.
    pub retry: RetryPolicy,
    /// How the actual trip departs from the schedule.
    pub traffic: TrafficParams,
    /// Onboard guards and default rule.
    pub controller: ControllerConfig,
    /// Power of the post-trip SC settlement, W (SPEC.md §4.5).
    pub settle_power_w: f64,
}

impl Default for BusConfig {
    fn default() -> Self {
        Self {
            bus_id: "bus-1".into(),
            route_id: "synthetic-1".into(),
            trip_start: "2014-11-03T08:00:00+08:00".into(),
            time_scale: 1.0,
            seed: 1,
            actual_plf: 0.6,
            send_observed_plf: false,
            start: PlantState {
                soc_bat: 0.60,
                soc_sc: 0.80,
            },
            soc_sc_target: None,
            soh: 1.0,
            start_position_s: 0,
            max_duration_s: None,
            poll_period_s: ems_api::PLAN_VALID_FOR_S,
            plan_grace_s: 0.5,
            request_timeout_ms: 2_000,
            retry: RetryPolicy::default(),
            traffic: TrafficParams::default(),
            controller: ControllerConfig::default(),
            settle_power_w: 20_000.0,
        }
    }
}

/// Largest accepted time scale (a simulated second must last ≥ 0.1 ms).
pub const MAX_TIME_SCALE: f64 = 10_000.0;

impl BusConfig {
    /// The charge-sustaining target in force: the configured one, else the trip's start SOC_sc.
    pub fn target_soc_sc(&self) -> f64 {
        self.soc_sc_target.unwrap_or(self.start.soc_sc)
    }

    /// Checks every setting once; the message names the option (as on the command line).
    pub fn validate(&self) -> anyhow::Result<()> {
        let n = self.bus_id.chars().count();
        anyhow::ensure!(
            (1..=64).contains(&n) && !self.bus_id.chars().any(char::is_control),
            "--bus-id must be 1..=64 printable characters"
        );
        anyhow::ensure!(
            crate::valid_route_id(&self.route_id),
            "--route `{}` is not a route id (1-64 of [A-Za-z0-9._-])",
            self.route_id
        );
        chrono::DateTime::parse_from_rfc3339(&self.trip_start).map_err(|e| {
            anyhow::anyhow!(
                "--trip-start `{}` is not RFC 3339 with offset ({e})",
                self.trip_start
            )
        })?;
        let frac = |name: &str, x: f64, lo: f64, hi: f64| {
            anyhow::ensure!(
                x.is_finite() && (lo..=hi).contains(&x),
                "{name} {x} must be in [{lo}, {hi}]"
            );
            Ok(())
        };
        frac("--time-scale", self.time_scale, 1e-3, MAX_TIME_SCALE)?;
        frac("--actual-plf", self.actual_plf, 0.0, 1.0)?;
        frac("--soc-bat", self.start.soc_bat, 0.1, 0.9)?;
        frac("--soc-sc", self.start.soc_sc, 0.5, 0.99)?;
        frac("--soh", self.soh, 0.0, 1.0)?;
        frac("--poll-period-s", self.poll_period_s, 1.0, 3600.0)?;
        frac("plan_grace_s", self.plan_grace_s, 0.0, 0.95)?;
        frac("settle_power_w", self.settle_power_w, 1.0, 1e6)?;
        if let Some(d) = self.max_duration_s {
            frac("--duration", d, 1.0, 1e7)?;
        }
        anyhow::ensure!(
            self.request_timeout_ms >= 1,
            "--request-timeout-ms must be >= 1"
        );
        anyhow::ensure!(
            self.retry.max_attempts >= 1,
            "retry.max_attempts must be >= 1"
        );
        self.traffic
            .validate()
            .map_err(|e| anyhow::anyhow!("traffic: {e}"))?;
        self.controller
            .validate()
            .map_err(|e| anyhow::anyhow!("controller: {e}"))?;
        Ok(())
    }
}

/// Where a running bus is, for progress displays and tests.
#[derive(Debug, Default)]
pub struct BusProbe {
    sim_s: AtomicU64,
    steps: AtomicU64,
    done: AtomicBool,
}

impl BusProbe {
    /// The trip position of the step being simulated, s.
    pub fn sim_s(&self) -> f64 {
        f64::from_bits(self.sim_s.load(Ordering::Relaxed))
    }

    /// Steps simulated so far (over every trip run with this probe).
    pub fn steps(&self) -> u64 {
        self.steps.load(Ordering::Relaxed)
    }

    /// True once the trip has ended.
    pub fn is_done(&self) -> bool {
        self.done.load(Ordering::Relaxed)
    }

    fn at(&self, t_s: f64) {
        self.sim_s.store(t_s.to_bits(), Ordering::Relaxed);
    }
}

/// A cost split, USD.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct CostUsd {
    pub aging_usd: f64,
    pub electric_usd: f64,
    pub penalty_usd: f64,
    pub total_usd: f64,
}

impl From<StageCost> for CostUsd {
    fn from(c: StageCost) -> Self {
        Self {
            aging_usd: c.aging_usd,
            electric_usd: c.electric_usd,
            penalty_usd: c.penalty_usd,
            total_usd: c.total_usd(),
        }
    }
}

impl std::ops::AddAssign for CostUsd {
    fn add_assign(&mut self, o: Self) {
        self.aging_usd += o.aging_usd;
        self.electric_usd += o.electric_usd;
        self.penalty_usd += o.penalty_usd;
        self.total_usd += o.total_usd;
    }
}

/// What one bus trip did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BusReport {
    pub bus_id: String,
    pub route_id: String,
    /// Trip positions simulated, s: `[from, to)`.
    pub from_s: f64,
    pub to_s: f64,
    /// Load factor actually carried.
    pub actual_plf: f64,
    /// Load factor the cloud predicted (last plan), if any plan arrived.
    pub predicted_plf: Option<f64>,
    /// Cost of the trip itself.
    pub cost: CostUsd,
    /// Cost of bringing SOC_sc back to its start value afterwards.
    pub settlement: CostUsd,
    /// `cost + settlement`, USD: the figure strategies are compared on.
    pub settled_usd: f64,
    pub soc_sc_start: f64,
    pub soc_sc_end: f64,
    pub soc_sc_min: f64,
    pub soc_sc_max: f64,
    pub soc_bat_end: f64,
    /// Highest battery C-rate.
    pub peak_c_rate: f64,
    /// Demand neither store could serve, J.
    pub unserved_j: f64,
    /// Plans received.
    pub plans_received: u64,
    /// Polls that ended without a plan.
    pub plans_failed: u64,
    /// Failed request attempts by kind.
    pub errors: ErrorCounts,
    /// Simulated seconds run on the pure rule (no valid plan).
    pub fallback_s: f64,
    /// Simulated seconds run battery-only after a measurement fault.
    pub battery_only_s: f64,
    /// Trip positions at which a plan was installed, s.
    pub plans_installed_at_s: Vec<f64>,
    /// Fallback spans `[start, end)`, s.
    pub fallback_spans_s: Vec<[f64; 2]>,
}

impl std::fmt::Display for BusReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "bus {} on {}: t = {:.0}..{:.0} s, actual PLF {:.2}, predicted {}",
            self.bus_id,
            self.route_id,
            self.from_s,
            self.to_s,
            self.actual_plf,
            self.predicted_plf.map_or("-".into(), |p| format!("{p:.2}"))
        )?;
        writeln!(
            f,
            "  cost      {:.4} USD (aging {:.4}, electric {:.4}, penalty {:.4})",
            self.cost.total_usd, self.cost.aging_usd, self.cost.electric_usd, self.cost.penalty_usd
        )?;
        writeln!(
            f,
            "  settled   {:.4} USD (settlement {:.4})",
            self.settled_usd, self.settlement.total_usd
        )?;
        writeln!(
            f,
            "  SOC_sc    start {:.2} %, end {:.2} %, min {:.2} %, max {:.2} %",
            100.0 * self.soc_sc_start,
            100.0 * self.soc_sc_end,
            100.0 * self.soc_sc_min,
            100.0 * self.soc_sc_max
        )?;
        writeln!(
            f,
            "  plans     {} received, {} failed ({} failed attempts)",
            self.plans_received,
            self.plans_failed,
            self.errors.total()
        )?;
        write!(f, "  fallback  {:.0} s on the pure rule", self.fallback_s)
    }
}

/// The measured state the loop asks a plan for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanTrigger {
    /// Increases with every poll.
    pub seq: u64,
    /// Trip position, s.
    pub position_s: f64,
    pub soc_bat: f64,
    pub soc_sc: f64,
}

/// A plan ready to install.
#[derive(Debug, Clone)]
struct Received {
    /// Increases with every plan.
    seq: u64,
    /// The poll it answers.
    trigger_seq: u64,
    reference: Reference,
    /// False when the cloud sent no rule: keep the last one.
    has_rule: bool,
    predicted_plf: f64,
}

/// Turns a cloud answer into the onboard controller's reference, or says why it cannot be used.
fn to_reference(p: PlanResponse) -> Result<(Reference, bool, f64), RequestError> {
    let rule = p.rule.map(|r| Rule {
        slope: r.slope,
        intercept_w: r.intercept_w,
    });
    let reference = Reference {
        start_s: p.start_position_s,
        dt_s: p.dt_s,
        valid_for_s: p.valid_for_s,
        p_demand_ref_w: p.p_demand_ref_w,
        p_bat_ref_w: p.p_bat_ref_w,
        p_sc_ref_w: p.p_sc_ref_w,
        rule: rule.unwrap_or(Rule::DEFAULT),
    };
    reference
        .validate()
        .map_err(|e| RequestError::InvalidAnswer(format!("plan {}: {e}", p.plan_id)))?;
    Ok((reference, rule.is_some(), p.predicted_plf))
}

/// What the planner task needs.
struct Planner {
    client: CloudClient,
    cfg: BusConfig,
    stats: Arc<Stats>,
    counters: Arc<Counters>,
    probe: Arc<BusProbe>,
}

impl Planner {
    fn request(&self, t: &PlanTrigger) -> PlanRequest {
        PlanRequest {
            bus_id: self.cfg.bus_id.clone(),
            route_id: self.cfg.route_id.clone(),
            trip_start: self.cfg.trip_start.clone(),
            position_s: t.position_s,
            soc_bat: t.soc_bat,
            soc_sc: t.soc_sc,
            soh: self.cfg.soh,
            observed_plf: self.cfg.send_observed_plf.then_some(self.cfg.actual_plf),
            soc_sc_target: Some(self.cfg.target_soc_sc()),
        }
    }

    fn failed(&self, e: &RequestError) {
        self.counters.error(e.kind());
        self.stats.counters.error(e.kind());
    }

    fn poll_failed(&self) {
        self.counters.poll_failed();
        self.stats.counters.poll_failed();
    }

    /// Answers triggers until the loop drops its sender (or aborts the task).
    async fn run(
        self,
        mut triggers: watch::Receiver<Option<PlanTrigger>>,
        plans: watch::Sender<Option<Arc<Received>>>,
    ) {
        let mut rng = SplitMix64::new(self.cfg.seed ^ 0x6a69_7474_6572);
        let mut plan_seq = 0;
        let bus = self.cfg.bus_id.as_str();
        while triggers.changed().await.is_ok() {
            let mut retry = 0u32;
            loop {
                // Always the newest state: a retry after a new poll asks for the new one.
                let Some(trigger) = *triggers.borrow_and_update() else {
                    break;
                };
                let req = self.request(&trigger);
                let t0 = Instant::now();
                let answer = self.client.plan(&req).await;
                let elapsed = t0.elapsed();
                match answer.and_then(to_reference) {
                    Ok((reference, has_rule, predicted_plf)) => {
                        self.stats.latency(elapsed);
                        self.counters.plan_received();
                        self.stats.counters.plan_received();
                        plan_seq += 1;
                        let r = Received {
                            seq: plan_seq,
                            trigger_seq: trigger.seq,
                            reference,
                            has_rule,
                            predicted_plf,
                        };
                        plans.send_replace(Some(Arc::new(r)));
                        break;
                    }
                    Err(e) => {
                        self.failed(&e);
                        let delay = self.cfg.retry.delay(retry, &mut rng, e.retry_after());
                        // Retry only while the plan could still be followed for a while.
                        let usable_until = trigger.position_s + self.cfg.poll_period_s;
                        let back_at =
                            self.probe.sim_s() + delay.as_secs_f64() * self.cfg.time_scale;
                        if !e.retryable()
                            || retry + 1 >= self.cfg.retry.max_attempts
                            || back_at >= usable_until
                        {
                            tracing::warn!(bus, t_s = trigger.position_s, error = %e, attempts = retry + 1, "no plan this poll");
                            self.poll_failed();
                            break;
                        }
                        tracing::debug!(bus, t_s = trigger.position_s, error = %e, ?delay, "plan request failed; retrying");
                        tokio::select! {
                            _ = tokio::time::sleep(delay) => retry += 1,
                            changed = triggers.changed() => {
                                // A newer poll superseded this one: ask for it at once.
                                self.poll_failed();
                                if changed.is_err() {
                                    return;
                                }
                                retry = 0;
                                // `changed()` marked the new trigger seen; it is still the current value.
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Runs one trip of `cfg` on the route the cloud serves (`GET /v1/routes/{id}`).
pub async fn run_bus(cfg: &BusConfig, client: &CloudClient) -> anyhow::Result<BusReport> {
    cfg.validate()?;
    let route = client
        .route_with_retries(&cfg.route_id, &cfg.retry, cfg.seed)
        .await?;
    run_trip(
        cfg,
        &route,
        client,
        Arc::new(Stats::new()),
        Arc::new(BusProbe::default()),
    )
    .await
}

/// Runs one trip of `cfg` on `route` (the scheduled speed profile), recording
/// requests into `stats` and progress into `probe`.
pub async fn run_trip(
    cfg: &BusConfig,
    route: &DriveCycle,
    client: &CloudClient,
    stats: Arc<Stats>,
    probe: Arc<BusProbe>,
) -> anyhow::Result<BusReport> {
    cfg.validate()?;
    let model = BusModel::default();
    let actual = demand_w(
        &model,
        &actual_cycle(route, &cfg.traffic, cfg.seed),
        cfg.actual_plf,
    );
    let steps = actual.len();
    anyhow::ensure!(
        cfg.start_position_s < steps,
        "start position {} s is not inside route `{}` ({steps} s)",
        cfg.start_position_s,
        cfg.route_id
    );
    let first = cfg.start_position_s;
    let last = match cfg.max_duration_s {
        Some(d) => (first + d.ceil() as usize).min(steps),
        None => steps,
    };
    let dt_s = route.dt_s();
    let q_loss = model.cost.aging().q_loss_from_soh(cfg.soh);
    let mut plant = Plant::new(model, cfg.start, q_loss, dt_s);
    let mut ctrl = OnboardController::new(cfg.controller.clone()).context("onboard controller")?;

    let client = client
        .clone()
        .with_timeout(Duration::from_millis(cfg.request_timeout_ms))?;
    let counters = Arc::new(Counters::default());
    let (trigger_tx, trigger_rx) = watch::channel(None);
    let (plan_tx, mut plan_rx) = watch::channel(None::<Arc<Received>>);
    let planner = Planner {
        client,
        cfg: cfg.clone(),
        stats,
        counters: counters.clone(),
        probe: probe.clone(),
    };
    let planner = tokio::spawn(planner.run(trigger_rx, plan_tx));

    let bus = cfg.bus_id.as_str();
    let tick = Duration::from_secs_f64(dt_s / cfg.time_scale);
    let grace = Duration::from_secs_f64(cfg.plan_grace_s * dt_s / cfg.time_scale);
    let poll = (cfg.poll_period_s / dt_s).round().max(1.0) as usize;
    let mut interval = tokio::time::interval(tick);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);

    let mut installed_seq = 0;
    let mut trigger_seq = 0;
    let mut predicted_plf = None;
    let mut plans_installed_at_s = Vec::new();
    let mut fallback_spans_s: Vec<[f64; 2]> = Vec::new();
    let mut in_fallback = false;
    let (mut fallback_steps, mut battery_only_steps) = (0u64, 0u64);

    for (k, &p_demand_w) in actual.iter().enumerate().take(last).skip(first) {
        interval.tick().await;
        let t_s = k as f64 * dt_s;
        probe.at(t_s);
        if (k - first).is_multiple_of(poll) {
            trigger_seq += 1;
            let s = plant.state();
            trigger_tx.send_replace(Some(PlanTrigger {
                seq: trigger_seq,
                position_s: t_s,
                soc_bat: s.soc_bat,
                soc_sc: s.soc_sc,
            }));
            let want = trigger_seq;
            let _ = tokio::time::timeout(
                grace,
                plan_rx.wait_for(|r| r.as_ref().is_some_and(|r| r.trigger_seq >= want)),
            )
            .await;
        }
        let newest = plan_rx.borrow_and_update().clone();
        if let Some(r) = newest.filter(|r| r.seq > installed_seq) {
            installed_seq = r.seq;
            let mut reference = r.reference.clone();
            if !r.has_rule {
                reference.rule = ctrl.last_rule();
            }
            match ctrl.install_reference(reference) {
                Ok(()) => {
                    plans_installed_at_s.push(t_s);
                    predicted_plf = Some(r.predicted_plf);
                }
                Err(e) => {
                    tracing::warn!(bus, t_s, error = %e, "plan rejected by the onboard controller")
                }
            }
        }
        let split = ctrl.step(t_s, p_demand_w, plant.state().soc_sc, &plant.limits());
        match split.mode {
            Mode::FollowReference => {
                if in_fallback {
                    in_fallback = false;
                    if let Some(span) = fallback_spans_s.last_mut() {
                        span[1] = t_s;
                    }
                    tracing::info!(bus, t_s, "plan valid again: following the cloud reference");
                }
            }
            Mode::PureRule(reason) => {
                fallback_steps += 1;
                if !in_fallback {
                    in_fallback = true;
                    fallback_spans_s.push([t_s, t_s + dt_s]);
                    let rule = ctrl.last_rule();
                    tracing::warn!(
                        bus,
                        t_s,
                        ?reason,
                        slope = rule.slope,
                        intercept_w = rule.intercept_w,
                        "no valid plan: running the pure rule with the last rule received"
                    );
                }
                if let Some(span) = fallback_spans_s.last_mut() {
                    span[1] = t_s + dt_s;
                }
            }
            Mode::BatteryOnly(fault) => {
                battery_only_steps += 1;
                tracing::error!(bus, t_s, ?fault, "measurement fault: battery only");
            }
        }
        plant.step(p_demand_w, split.p_bat_w, split.p_sc_w);
        probe.steps.fetch_add(1, Ordering::Relaxed);
    }
    planner.abort();
    probe.done.store(true, Ordering::Relaxed);

    let settlement = settle(&plant, cfg.target_soc_sc(), cfg.settle_power_w);
    let raw = plant.total();
    let (soc_sc_min, soc_sc_max) = plant.soc_sc_range();
    Ok(BusReport {
        bus_id: cfg.bus_id.clone(),
        route_id: cfg.route_id.clone(),
        from_s: first as f64 * dt_s,
        to_s: last as f64 * dt_s,
        actual_plf: cfg.actual_plf,
        predicted_plf,
        cost: raw.into(),
        settlement: settlement.into(),
        settled_usd: raw.total_usd() + settlement.total_usd(),
        soc_sc_start: cfg.start.soc_sc,
        soc_sc_end: plant.state().soc_sc,
        soc_sc_min,
        soc_sc_max,
        soc_bat_end: plant.state().soc_bat,
        peak_c_rate: plant.peak_c_rate(),
        unserved_j: plant.unserved_j(),
        plans_received: counters.plans(),
        plans_failed: counters.failed_polls(),
        errors: counters.errors(),
        fallback_s: fallback_steps as f64 * dt_s,
        battery_only_s: battery_only_steps as f64 * dt_s,
        plans_installed_at_s,
        fallback_spans_s,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_config_is_valid() {
        BusConfig::default().validate().unwrap();
    }

    #[test]
    fn bad_settings_name_their_option() {
        let c = BusConfig {
            time_scale: 0.0,
            ..Default::default()
        };
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("--time-scale"));
        let c = BusConfig {
            trip_start: "8 am".into(),
            ..Default::default()
        };
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("--trip-start"));
        let c = BusConfig {
            actual_plf: f64::NAN,
            ..Default::default()
        };
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("--actual-plf"));
    }

    #[test]
    fn a_plan_without_rule_is_accepted_and_a_broken_one_refused() {
        let plan = PlanResponse {
            plan_id: "p".into(),
            issued_at: "2014-11-03T00:00:00Z".into(),
            valid_for_s: 60.0,
            dt_s: 1.0,
            start_position_s: 120.0,
            predicted_plf: 0.5,
            plf_model: "m".into(),
            plf_source: ems_api::PlfSource::Predicted,
            p_demand_ref_w: vec![1.0, 2.0],
            p_bat_ref_w: vec![0.5, 1.0],
            p_sc_ref_w: vec![0.5, 1.0],
            soc_sc_ref: vec![0.8, 0.8, 0.8],
            rule: None,
            rule_source: ems_api::RuleSource::Unavailable,
            cost: ems_api::CostSplit {
                aging_usd: 0.0,
                electric_usd: 0.0,
                penalty_usd: 0.0,
                total_usd: 0.0,
                value_at_start_usd: 0.0,
            },
            solver: ems_api::SolverInfo {
                mode: "shared".into(),
                soc_sc_points: 1,
                control_levels: 1,
                horizon_steps: 2,
                solve_ms: 0.0,
                rollout_ms: 0.0,
                table_reused: false,
                plf_planned: 0.5,
                soh_planned: 1.0,
                soc_bat_planned: 0.6,
                soc_sc_target: 0.8,
            },
        };
        let (r, has_rule, _) = to_reference(plan.clone()).unwrap();
        assert!(!has_rule);
        assert_eq!(r.start_s, 120.0);
        let mut bad = plan;
        bad.p_sc_ref_w.pop();
        assert!(matches!(
            to_reference(bad),
            Err(RequestError::InvalidAnswer(_))
        ));
    }
}
