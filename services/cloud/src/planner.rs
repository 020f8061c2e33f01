//! The service's planner: the planning pipeline (`ems-plan`) with the pieces a service needs
//! around it — a DP worker pool, a bounded queue, the shared-table cache and each bus's
//! previous rule.
//!
//! Compute discipline: every DP backward pass runs on a dedicated rayon pool, never on the
//! async runtime's threads; the request awaits a oneshot. The number of solves pending or
//! running is bounded by a semaphore: when it is full the request is refused at once (503 +
//! Retry-After), never queued without limit. Roll-outs (a few ms) run on tokio's blocking
//! pool, at most one per worker.
//!
//! Two modes answer the same response:
//! * `shared`: the full-trip table of the request's bucketed condition comes from the
//!   [`TableCache`], then a roll-out from the bus's position and SOC_sc;
//! * `receding` (the paper's): a DP over the next horizon with the bus's exact battery state.

use std::collections::HashMap;
use std::panic::AssertUnwindSafe;
use std::sync::{Arc, Mutex, RwLock};

use ems_api::{PlanResponse, PlanRule, PlfSource, RuleSource};
use ems_dp::DpError;
use ems_plan::{
    BusState, PlanError, PlanInput, PlanMeta, Planned, PlanningMode, Route, TableCondition,
    TableSource,
};
use tokio::sync::{oneshot, Semaphore};

use crate::cache::{TableCache, TableKey};
use crate::config::Config;
use crate::error::ApiError;
use crate::metrics::Metrics;
use crate::vehicles::VehicleType;

/// A plan request after validation, owning what the pool job needs.
#[derive(Debug, Clone)]
pub struct PlanJob {
    pub bus_id: String,
    pub route: Arc<Route>,
    /// The bus's vehicle type, with the pipeline that plans for it.
    pub vehicle: Arc<VehicleType>,
    /// Whole seconds into the trip: the first step planned.
    pub start_step: usize,
    pub state: BusState,
    /// The bus's charge-sustaining target (the configured one if the bus sent none).
    pub soc_sc_target: f64,
    /// The PLF to plan for (observed if the bus sent one, else predicted).
    pub plf: f64,
    pub predicted_plf: f64,
    pub plf_source: PlfSource,
    pub plf_model: String,
    pub model_version: u64,
}

/// Most remembered per-bus rules (a singular fit falls back to them).
const MAX_REMEMBERED_RULES: usize = 100_000;

/// Width of a charge-sustaining-target bucket of the shared cache (fraction of SOC_sc):
/// targets 0.5 % apart share a table.
const TARGET_BUCKET: f64 = 0.01;

/// Width-`w` bucket index of `x` and its centre.
fn bucket(x: f64, w: f64) -> (i64, f64) {
    let i = (x / w).round() as i64;
    (i, i as f64 * w)
}

/// The bucket widths of the shared cache's key, fractions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Buckets {
    pub plf: f64,
    pub soh: f64,
    pub soc_bat: f64,
}

impl Buckets {
    /// The key of a job's condition, and the condition its table is solved for (the bucket
    /// centres).
    fn key(&self, job: &PlanJob, target_range: (f64, f64)) -> (TableKey, TableCondition) {
        let (plf_b, plf_c) = bucket(job.plf, self.plf);
        let (soh_b, soh_c) = bucket(job.state.soh, self.soh);
        let (bat_b, bat_c) = bucket(job.state.soc_bat, self.soc_bat);
        let (tgt_b, tgt_c) = bucket(job.soc_sc_target, TARGET_BUCKET);
        let key = TableKey {
            route_id: job.route.id.clone(),
            route_version: job.route.version,
            vehicle_type: job.vehicle.name.clone(),
            vehicle_type_version: job.vehicle.version,
            plf_bucket: plf_b,
            soh_bucket: soh_b,
            soc_bat_bucket: bat_b,
            soc_sc_target_bucket: tgt_b,
            model_version: job.model_version,
        };
        let condition = TableCondition {
            plf: plf_c.clamp(0.0, 1.0),
            soh: soh_c.clamp(0.0, 1.0),
            soc_bat: bat_c.clamp(0.0, 1.0),
            soc_sc_target: tgt_c.clamp(target_range.0, target_range.1),
        };
        (key, condition)
    }
}

fn plan_error(e: PlanError) -> ApiError {
    match e {
        PlanError::BadInput { field, reason } => ApiError::out_of_range(field, reason),
        PlanError::Dp(DpError::BadInput { field, reason }) => ApiError::out_of_range(field, reason),
        PlanError::Dp(e @ DpError::NoFeasibleControl { .. }) => {
            ApiError::invalid("soc_sc", format!("no feasible plan from this state: {e}"))
        }
        e @ (PlanError::BadConfig { .. } | PlanError::Dp(DpError::BadConfig { .. })) => {
            ApiError::internal(e.to_string())
        }
    }
}

/// A seam for tests and instrumentation: called on the DP worker before every solve (a test
/// can hold solves there until it releases them). Never set in production.
pub type SolveHook = Arc<dyn Fn() + Send + Sync>;

/// Plans, on a rayon pool, with a bounded queue and the shared-table cache.
pub struct Planner {
    /// The planner settings every vehicle type's pipeline shares.
    settings: ems_plan::PlannerConfig,
    buckets: Buckets,
    queue_bound: usize,
    pool: Arc<rayon::ThreadPool>,
    permits: Arc<Semaphore>,
    /// Roll-outs running at once (one per worker: more only adds contention).
    rollout_permits: Semaphore,
    cache: Arc<TableCache>,
    rules: Mutex<HashMap<String, PlanRule>>,
    metrics: Arc<Metrics>,
    solve_hook: RwLock<Option<SolveHook>>,
}

impl Planner {
    /// Builds the planner and its worker pool from a validated config. The bus model comes
    /// with each job (its vehicle type's pipeline).
    pub fn new(config: &Config, metrics: Arc<Metrics>) -> anyhow::Result<Self> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(config.worker_threads())
            .thread_name(|i| format!("ems-dp-{i}"))
            .build()?;
        let settings = config.planner_config();
        settings.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
        Ok(Self {
            settings,
            buckets: Buckets {
                plf: config.plf_bucket,
                soh: config.soh_bucket,
                soc_bat: config.soc_bat_bucket,
            },
            queue_bound: config.queue_bound,
            pool: Arc::new(pool),
            permits: Arc::new(Semaphore::new(config.queue_bound)),
            rollout_permits: Semaphore::new(config.worker_threads()),
            cache: Arc::new(TableCache::new(
                config.cache_mb.saturating_mul(1024 * 1024),
                metrics.clone(),
            )),
            rules: Mutex::new(HashMap::new()),
            metrics,
            solve_hook: RwLock::new(None),
        })
    }

    /// Installs a [`SolveHook`] (tests).
    pub fn set_solve_hook(&self, hook: Option<SolveHook>) {
        *self.solve_hook.write().unwrap_or_else(|e| e.into_inner()) = hook;
    }

    /// The SOC_sc range a roll-out accepts (the DP grid).
    pub fn soc_sc_range(&self) -> (f64, f64) {
        (
            self.settings.dp.grid.soc_sc_min,
            self.settings.dp.grid.soc_sc_max,
        )
    }

    /// The planning mode.
    pub fn mode(&self) -> PlanningMode {
        self.settings.mode
    }

    /// The shared-table cache.
    pub fn cache(&self) -> &TableCache {
        &self.cache
    }

    /// Runs `job` on the DP pool, holding a queue permit; refuses at once when the queue is full.
    async fn on_pool<T: Send + 'static>(
        &self,
        job: impl FnOnce() -> Result<T, PlanError> + Send + 'static,
    ) -> Result<T, ApiError> {
        let Ok(permit) = self.permits.clone().try_acquire_owned() else {
            self.metrics.rejected_overload.inc();
            return Err(ApiError::overloaded(self.queue_bound));
        };
        self.metrics.queue_depth.inc();
        let (tx, rx) = oneshot::channel();
        let metrics = self.metrics.clone();
        let hook = self
            .solve_hook
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .clone();
        self.pool.spawn(move || {
            metrics.solves_in_flight.inc();
            if let Some(hook) = hook {
                hook();
            }
            let t0 = std::time::Instant::now();
            let out = std::panic::catch_unwind(AssertUnwindSafe(job));
            metrics.dp_solve_s.observe(t0.elapsed().as_secs_f64());
            metrics.dp_solves.inc();
            metrics.solves_in_flight.dec();
            metrics.queue_depth.dec();
            drop(permit);
            let _ = tx.send(out);
        });
        match rx.await {
            Ok(Ok(r)) => r.map_err(plan_error),
            Ok(Err(_)) => Err(ApiError::internal("the DP worker panicked")),
            Err(_) => Err(ApiError::internal("the DP worker vanished")),
        }
    }

    /// Makes a plan. Errors are ready-made HTTP answers.
    pub async fn plan(self: &Arc<Self>, job: PlanJob) -> Result<PlanResponse, ApiError> {
        let previous_rule = self.previous_rule(&job.bus_id);
        let (planned, reused) = match self.mode() {
            PlanningMode::Shared => {
                let lookup = self.shared_table(&job).await?;
                let table = lookup.table().clone();
                let _permit = self
                    .rollout_permits
                    .acquire()
                    .await
                    .map_err(|_| ApiError::internal("roll-out gate closed"))?;
                let (pipeline, job2) = (job.vehicle.pipeline.clone(), job.clone());
                let planned = tokio::task::spawn_blocking(move || {
                    pipeline.plan(&input(&job2, previous_rule), TableSource::Table(&table))
                })
                .await
                .map_err(|_| ApiError::internal("roll-out task failed"))?
                .map_err(plan_error)?;
                (planned, lookup.reused())
            }
            PlanningMode::Receding => {
                let (pipeline, job2) = (job.vehicle.pipeline.clone(), job.clone());
                let planned = self
                    .on_pool(move || {
                        pipeline.plan(&input(&job2, previous_rule), TableSource::Receding)
                    })
                    .await?;
                (planned, false)
            }
        };
        self.remember_rule(&job.bus_id, &planned);
        Ok(self.respond(&job, &planned, reused))
    }

    /// The shared table of the job's bucketed condition.
    async fn shared_table(
        self: &Arc<Self>,
        job: &PlanJob,
    ) -> Result<crate::cache::Lookup, ApiError> {
        let (lo, hi) = self.soc_sc_range();
        let (key, condition) = self.buckets.key(job, (lo, hi));
        let (this, route) = (self.clone(), job.route.clone());
        let pipeline = job.vehicle.pipeline.clone();
        self.cache
            .get_or_solve(key, move || async move {
                this.on_pool(move || pipeline.solve_full_trip(&route, condition))
                    .await
            })
            .await
    }

    fn previous_rule(&self, bus_id: &str) -> Option<PlanRule> {
        self.rules
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(bus_id)
            .copied()
    }

    fn remember_rule(&self, bus_id: &str, planned: &Planned) {
        let (RuleSource::Fitted, Some(rule)) = (planned.rule_source, planned.rule) else {
            return;
        };
        let mut rules = self.rules.lock().unwrap_or_else(|e| e.into_inner());
        if rules.len() >= MAX_REMEMBERED_RULES && !rules.contains_key(bus_id) {
            rules.clear();
        }
        rules.insert(bus_id.to_owned(), rule);
    }

    fn respond(&self, job: &PlanJob, planned: &Planned, table_reused: bool) -> PlanResponse {
        let now: chrono::DateTime<chrono::Utc> = std::time::SystemTime::now().into();
        planned.response(
            &job.vehicle.pipeline,
            PlanMeta {
                plan_id: format!(
                    "{}-{}-{}",
                    job.bus_id,
                    now.timestamp_micros(),
                    job.start_step
                ),
                issued_at: now.to_rfc3339_opts(chrono::SecondsFormat::Millis, true),
                predicted_plf: job.predicted_plf,
                plf_model: job.plf_model.clone(),
                plf_source: job.plf_source,
                table_reused,
                model_version: job.model_version,
            },
        )
    }
}

/// The pipeline's input for a job.
fn input(job: &PlanJob, previous_rule: Option<PlanRule>) -> PlanInput<'_> {
    PlanInput {
        route: &job.route,
        start_step: job.start_step,
        state: job.state,
        soc_sc_target: job.soc_sc_target,
        plf: job.plf,
        previous_rule,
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
