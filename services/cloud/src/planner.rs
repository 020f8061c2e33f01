//! The planner: turns a validated plan request into reference profiles and a rule.
//!
//! Compute discipline: every DP backward pass runs on a dedicated rayon pool,
//! never on the async runtime's threads; the request awaits a oneshot. The
//! number of solves pending or running is bounded by a semaphore: when it is
//! full the request is refused at once (503 + Retry-After), never queued
//! without limit. Roll-outs (a few ms) run on tokio's blocking pool.
//!
//! Two modes answer the same response:
//! * `shared`: the full-trip table for the request's [`TableKey`] comes from the
//!   [`TableCache`] (solved once per key, concurrent requests wait on that one
//!   solve, which finishes and fills the cache even if the first requester gave
//!   up), then a roll-out from `floor(position_s)` for the horizon;
//! * `receding` (the paper's): a DP over `[position, position + horizon)` with
//!   the bus's exact SOC_bat and SOH, rolled out from its SOC_sc.

use std::collections::HashMap;
use std::panic::AssertUnwindSafe;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ems_api::{CostSplit, PlanResponse, PlfSource, Rule, RuleSource, SolverInfo};
use ems_dp::{DpConfig, DpError, DpProblem, Plan, ValueTable};
use hess_model::BusModel;
use tokio::sync::{oneshot, Semaphore};

use crate::cache::{SolvedTable, TableCache, TableKey};
use crate::config::{Config, PlanningMode};
use crate::error::ApiError;
use crate::metrics::Metrics;
use crate::routes::Route;

/// A plan request after validation.
#[derive(Debug, Clone)]
pub struct PlanInput {
    pub bus_id: String,
    pub route: Arc<Route>,
    /// Whole seconds into the trip: the first step planned.
    pub start_step: usize,
    pub soc_bat: f64,
    pub soc_sc: f64,
    pub soh: f64,
    /// The bus's charge-sustaining target; `None`: the configured one.
    pub soc_sc_target: Option<f64>,
    /// The PLF to plan for (observed if the bus sent one, else predicted).
    pub plf: f64,
    pub predicted_plf: f64,
    pub plf_source: PlfSource,
    pub plf_model: String,
    pub model_version: u64,
}

/// Most remembered per-bus rules (a singular fit falls back to them).
const MAX_REMEMBERED_RULES: usize = 100_000;

/// Plans, on a rayon pool, with a bounded queue and the shared-table cache.
pub struct Planner {
    model: BusModel,
    dp: DpConfig,
    mode: PlanningMode,
    horizon: usize,
    soc_sc_target: f64,
    buckets: (f64, f64, f64),
    min_demand_std_w: f64,
    rule_guards: (f64, f64),
    queue_bound: usize,
    solve_delay: Duration,
    pool: Arc<rayon::ThreadPool>,
    permits: Arc<Semaphore>,
    /// Roll-outs running at once (one per worker: more only adds contention).
    rollout_permits: Semaphore,
    cache: TableCache,
    rules: Mutex<HashMap<String, Rule>>,
    metrics: Arc<Metrics>,
}

/// Width of a charge-sustaining-target bucket of the shared cache (fraction of
/// SOC_sc): targets 0.5 % apart share a table.
const TARGET_BUCKET: f64 = 0.01;

/// Width-`w` bucket index of `x` and its centre.
fn bucket(x: f64, w: f64) -> (i64, f64) {
    let i = (x / w).round() as i64;
    (i, i as f64 * w)
}

fn dp_error(e: DpError) -> ApiError {
    match e {
        DpError::BadInput { field, reason } => ApiError::out_of_range(field, reason),
        DpError::NoFeasibleControl { .. } => {
            ApiError::invalid("soc_sc", format!("no feasible plan from this state: {e}"))
        }
        DpError::BadConfig { .. } => ApiError::internal(e.to_string()),
    }
}

impl Planner {
    /// Builds the planner and its worker pool from a validated config.
    pub fn new(config: &Config, model: BusModel, metrics: Arc<Metrics>) -> anyhow::Result<Self> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(config.worker_threads())
            .thread_name(|i| format!("ems-dp-{i}"))
            .build()?;
        Ok(Self {
            model,
            dp: config.dp_config(),
            mode: config.planning,
            horizon: config.horizon_s,
            soc_sc_target: config.soc_sc_target,
            buckets: (config.plf_bucket, config.soh_bucket, config.soc_bat_bucket),
            min_demand_std_w: config.min_demand_std_w,
            rule_guards: (config.rule_soc_sc_low, config.rule_soc_sc_high),
            queue_bound: config.queue_bound,
            solve_delay: Duration::from_millis(config.test_solve_delay_ms),
            pool: Arc::new(pool),
            permits: Arc::new(Semaphore::new(config.queue_bound)),
            rollout_permits: Semaphore::new(config.worker_threads()),
            cache: TableCache::new(config.cache_mb.saturating_mul(1024 * 1024)),
            rules: Mutex::new(HashMap::new()),
            metrics,
        })
    }

    /// The SOC_sc range a roll-out accepts (the DP grid).
    pub fn soc_sc_range(&self) -> (f64, f64) {
        (self.dp.grid.soc_sc_min, self.dp.grid.soc_sc_max)
    }

    /// The bus model plans are made with.
    pub fn model(&self) -> &BusModel {
        &self.model
    }

    /// The shared-table cache.
    pub fn cache(&self) -> &TableCache {
        &self.cache
    }

    /// Runs `job` on the DP pool, holding a queue permit; refuses at once when the queue is full.
    async fn on_pool<T: Send + 'static>(
        &self,
        job: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
    ) -> Result<T, ApiError> {
        let Ok(permit) = self.permits.clone().try_acquire_owned() else {
            self.metrics.rejected_overload.inc();
            return Err(ApiError::overloaded(self.queue_bound));
        };
        self.metrics.queue_depth.inc();
        let (tx, rx) = oneshot::channel();
        let metrics = self.metrics.clone();
        let delay = self.solve_delay;
        self.pool.spawn(move || {
            metrics.solves_in_flight.inc();
            if !delay.is_zero() {
                std::thread::sleep(delay);
            }
            let out = std::panic::catch_unwind(AssertUnwindSafe(job));
            metrics.solves_in_flight.dec();
            metrics.queue_depth.dec();
            drop(permit);
            let _ = tx.send(out);
        });
        match rx.await {
            Ok(Ok(r)) => r,
            Ok(Err(_)) => Err(ApiError::internal("the DP worker panicked")),
            Err(_) => Err(ApiError::internal("the DP worker vanished")),
        }
    }

    fn solve_timed(
        model: &BusModel,
        dp: &DpConfig,
        metrics: &Metrics,
        demand: &[f64],
        soc_bat: f64,
        soh: f64,
        target: f64,
    ) -> Result<(ValueTable, f64), ApiError> {
        let t0 = Instant::now();
        let q_loss = model.cost.aging().q_loss_from_soh(soh);
        let problem = DpProblem {
            model,
            p_demand_w: demand,
            soc_bat,
            q_loss,
            soc_sc_target: target,
        };
        let table = ems_dp::solve(&problem, dp).map_err(dp_error)?;
        let secs = t0.elapsed().as_secs_f64();
        metrics.dp_solves.inc();
        metrics.dp_solve_s.observe(secs);
        Ok((table, secs * 1e3))
    }

    /// Makes a plan. Errors are ready-made HTTP answers.
    pub async fn plan(self: &Arc<Self>, input: PlanInput) -> Result<PlanResponse, ApiError> {
        let steps = input.route.cycle.steps();
        if input.start_step >= steps {
            return Err(ApiError::out_of_range(
                "position_s",
                format!(
                    "{} is not inside the trip (0 <= position < {steps} s)",
                    input.start_step
                ),
            ));
        }
        let (plan, solved, reused, rollout_ms, horizon_steps) = match self.mode {
            PlanningMode::Shared => {
                let (solved, reused) = self.shared_table(&input).await?;
                let _permit = self
                    .rollout_permits
                    .acquire()
                    .await
                    .map_err(|_| ApiError::internal("roll-out gate closed"))?;
                let t0 = Instant::now();
                let s = solved.clone();
                let (start, x, h) = (input.start_step, input.soc_sc, self.horizon);
                let plan = tokio::task::spawn_blocking(move || s.table.roll_out(start, x, h))
                    .await
                    .map_err(|_| ApiError::internal("roll-out task failed"))?
                    .map_err(dp_error)?;
                let n = solved.table.steps();
                (plan, solved, reused, t0.elapsed().as_secs_f64() * 1e3, n)
            }
            PlanningMode::Receding => {
                let (plan, solved, rollout_ms) = self.receding(&input).await?;
                let n = solved.table.steps();
                (plan, solved, false, rollout_ms, n)
            }
        };
        Ok(self.respond(&input, &plan, &solved, reused, rollout_ms, horizon_steps))
    }

    /// The shared table of the request's key, and whether it was solved earlier.
    async fn shared_table(
        self: &Arc<Self>,
        input: &PlanInput,
    ) -> Result<(Arc<SolvedTable>, bool), ApiError> {
        let (pw, hw, bw) = self.buckets;
        let (plf_b, plf_c) = bucket(input.plf, pw);
        let (soh_b, soh_c) = bucket(input.soh, hw);
        let (bat_b, bat_c) = bucket(input.soc_bat, bw);
        let (lo, hi) = self.soc_sc_range();
        let (tgt_b, tgt_c) = bucket(
            input.soc_sc_target.unwrap_or(self.soc_sc_target),
            TARGET_BUCKET,
        );
        let tgt_c = tgt_c.clamp(lo, hi);
        let key = TableKey {
            soc_sc_target_bucket: tgt_b,
            route_id: input.route.id.clone(),
            route_version: input.route.version,
            plf_bucket: plf_b,
            soh_bucket: soh_b,
            soc_bat_bucket: bat_b,
            model_version: input.model_version,
        };
        let cell = self.cache.cell(&key);
        if let Some(t) = cell.get() {
            self.metrics.cache_hits.inc();
            return Ok((t.clone(), true));
        }
        // The solve runs in its own task: if this request's deadline passes, the
        // table is still finished and cached for the next bus.
        let solved_here = Arc::new(AtomicBool::new(false));
        let this = self.clone();
        let route = input.route.clone();
        let flag = solved_here.clone();
        let key2 = key.clone();
        let task = tokio::spawn(async move {
            let r = cell
                .get_or_try_init(|| async {
                    flag.store(true, Ordering::Relaxed);
                    let (model, dp, metrics) =
                        (this.model.clone(), this.dp.clone(), this.metrics.clone());
                    let target = tgt_c;
                    let (plf, soh, soc_bat) = (
                        plf_c.clamp(0.0, 1.0),
                        soh_c.clamp(0.0, 1.0),
                        bat_c.clamp(0.0, 1.0),
                    );
                    this.on_pool(move || {
                        let demand = model.vehicle.demand_profile_w(&route.cycle, plf);
                        let (table, solve_ms) = Self::solve_timed(
                            &model, &dp, &metrics, &demand, soc_bat, soh, target,
                        )?;
                        Ok(Arc::new(SolvedTable {
                            table,
                            solve_ms,
                            plf,
                            soh,
                            soc_bat,
                        }))
                    })
                    .await
                })
                .await
                .cloned();
            match &r {
                Ok(t) => {
                    let (evicted, bytes) = this.cache.filled(&key2, t.table.memory_bytes());
                    this.metrics.cache_evictions.inc_by(evicted);
                    this.metrics.cache_bytes.set(bytes as i64);
                }
                Err(_) => this.cache.forget_if_empty(&key2),
            }
            r
        });
        // The nearest solved table of the route answers now; this key's own
        // table is solved in the background (the task above runs on even when
        // not awaited), so a condition seen for the first time costs no bus a
        // wait unless the route has no table at all yet.
        if let Some(near) = self.cache.nearest(&key) {
            self.metrics.cache_neighbour_hits.inc();
            drop(task);
            return Ok((near, true));
        }
        let solved = task
            .await
            .map_err(|_| ApiError::internal("solve task failed"))??;
        let reused = !solved_here.load(Ordering::Relaxed);
        if reused {
            self.metrics.cache_hits.inc();
        } else {
            self.metrics.cache_misses.inc();
        }
        Ok((solved, reused))
    }

    /// The paper's receding horizon: one DP over the next horizon, then its roll-out.
    async fn receding(
        self: &Arc<Self>,
        input: &PlanInput,
    ) -> Result<(Plan, Arc<SolvedTable>, f64), ApiError> {
        let (model, dp, metrics) = (self.model.clone(), self.dp.clone(), self.metrics.clone());
        let target = input.soc_sc_target.unwrap_or(self.soc_sc_target);
        let route = input.route.clone();
        let (start, horizon) = (input.start_step, self.horizon);
        let (plf, soh, soc_bat, soc_sc) = (input.plf, input.soh, input.soc_bat, input.soc_sc);
        self.on_pool(move || {
            let end = (start + horizon).min(route.cycle.steps());
            let window = route.cycle.window(start, end - start).ok_or_else(|| {
                ApiError::out_of_range("position_s", "the horizon window is outside the trip")
            })?;
            let demand = model.vehicle.demand_profile_w(&window, plf);
            let (table, solve_ms) =
                Self::solve_timed(&model, &dp, &metrics, &demand, soc_bat, soh, target)?;
            let t0 = Instant::now();
            let plan = table.roll_out(0, soc_sc, horizon).map_err(dp_error)?;
            let rollout_ms = t0.elapsed().as_secs_f64() * 1e3;
            Ok((
                plan,
                Arc::new(SolvedTable {
                    table,
                    solve_ms,
                    plf,
                    soh,
                    soc_bat,
                }),
                rollout_ms,
            ))
        })
        .await
    }

    /// Fits the rule (or falls back to this bus's previous one) and assembles the answer.
    fn respond(
        &self,
        input: &PlanInput,
        plan: &Plan,
        solved: &SolvedTable,
        reused: bool,
        rollout_ms: f64,
        horizon_steps: usize,
    ) -> PlanResponse {
        let p_demand = plan.p_demand_w();
        let p_sc = plan.p_sc_w();
        let (low, high) = self.rule_guards;
        let fit = ems_dp::fit_rule(&p_demand, &p_sc, self.min_demand_std_w);
        let (rule, rule_source) = {
            let mut rules = self.rules.lock().unwrap_or_else(|e| e.into_inner());
            match fit {
                Some(f) => {
                    let rule = Rule {
                        slope: f.slope,
                        intercept_w: f.intercept_w,
                        r2: f.r2,
                        soc_sc_low: low,
                        soc_sc_high: high,
                    };
                    if rules.len() >= MAX_REMEMBERED_RULES && !rules.contains_key(&input.bus_id) {
                        rules.clear();
                    }
                    rules.insert(input.bus_id.clone(), rule);
                    (Some(rule), RuleSource::Fitted)
                }
                None => match rules.get(&input.bus_id) {
                    Some(r) => (Some(*r), RuleSource::PreviousKept),
                    None => (None, RuleSource::Unavailable),
                },
            }
        };
        let c = plan.cost;
        let penalty = c.penalty_usd + plan.terminal_penalty_usd;
        let now: chrono::DateTime<chrono::Utc> = std::time::SystemTime::now().into();
        PlanResponse {
            plan_id: format!(
                "{}-{}-{}",
                input.bus_id,
                now.timestamp_micros(),
                input.start_step
            ),
            issued_at: now.to_rfc3339_opts(chrono::SecondsFormat::Millis, true),
            valid_for_s: ems_api::PLAN_VALID_FOR_S,
            dt_s: self.dp.dt_s,
            start_position_s: input.start_step as f64,
            predicted_plf: input.predicted_plf,
            plf_model: input.plf_model.clone(),
            plf_source: input.plf_source,
            p_bat_ref_w: plan.p_bat_w(),
            p_sc_ref_w: p_sc,
            p_demand_ref_w: p_demand,
            soc_sc_ref: plan.soc_sc.clone(),
            rule,
            rule_source,
            cost: CostSplit {
                aging_usd: c.aging_usd,
                electric_usd: c.electric_usd,
                penalty_usd: penalty,
                total_usd: c.aging_usd + c.electric_usd + penalty,
                value_at_start_usd: plan.value_at_start_usd,
            },
            solver: SolverInfo {
                mode: self.mode.as_str().to_owned(),
                soc_sc_points: self.dp.grid.soc_sc_points,
                control_levels: self.dp.grid.control_levels,
                horizon_steps,
                solve_ms: solved.solve_ms,
                rollout_ms,
                table_reused: reused,
                plf_planned: solved.plf,
                soh_planned: solved.soh,
                soc_bat_planned: solved.soc_bat,
                soc_sc_target: solved.table.soc_sc_target(),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::bucket;

    #[test]
    fn buckets_round_to_the_nearest_centre() {
        assert_eq!(bucket(0.535, 0.02).0, 27);
        assert!((bucket(0.535, 0.02).1 - 0.54).abs() < 1e-12);
        assert_eq!(bucket(1.0, 0.01).0, 100);
    }
}
