//! The service's planner: the planning pipeline (`ems-plan`) with the pieces a service needs
//! around it — a DP worker pool, a bounded queue, the shared-table cache and each bus's
//! previous rule.
//!
//! Compute discipline: every DP backward pass runs on a dedicated rayon pool, never on the
//! async runtime's threads; the request awaits a oneshot. A solve is admitted only if it is
//! expected to finish before the client's deadline ([`crate::admission`]), and the number
//! pending or running is also capped (`queue_bound`, a memory bound): otherwise the request
//! is refused at once (503 + Retry-After), never queued without limit. Roll-outs (~0.2 ms,
//! bracketed by the table's stored policy) run on tokio's blocking pool, at most one per
//! worker.
//!
//! Two modes answer the same response:
//! * `shared`: the full-trip table of the request's bucketed condition comes from the
//!   [`TableCache`], then a roll-out from the bus's position and SOC_sc;
//! * `receding` (the paper's): a DP over the next horizon with the bus's exact battery state.

use std::collections::HashMap;
use std::panic::AssertUnwindSafe;
use std::sync::{Arc, Mutex, RwLock};
use std::time::Instant;

use ems_api::{PlanResponse, PlanRule, PlfSource, RuleSource};
use ems_dp::DpError;
use ems_plan::{
    BusState, PlanError, PlanInput, PlanMeta, Planned, PlanningMode, Route, TableBuckets,
    TableCondition, TableSource,
};
use tokio::sync::{oneshot, Semaphore};

use crate::admission::Admission;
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
    /// Send the whole horizon ([`ems_api::PlanRequest::full_horizon`]).
    pub full_horizon: bool,
    /// When the client stops waiting.
    pub deadline: Instant,
}

/// Most remembered per-bus rules (a singular fit falls back to them).
const MAX_REMEMBERED_RULES: usize = 100_000;

/// The key of a job's condition, and the condition its table is solved for (the bucket
/// centres).
fn table_key(
    buckets: &TableBuckets,
    job: &PlanJob,
    target_range: (f64, f64),
) -> (TableKey, TableCondition) {
    let (b, condition) = buckets.bucket(
        TableCondition {
            plf: job.plf,
            soh: job.state.soh,
            soc_bat: job.state.soc_bat,
            soc_sc_target: job.soc_sc_target,
        },
        target_range,
    );
    let key = TableKey {
        route_id: job.route.id.clone(),
        route_version: job.route.version,
        vehicle_type: job.vehicle.name.clone(),
        vehicle_type_version: job.vehicle.version,
        plf_bucket: b.plf,
        soh_bucket: b.soh,
        soc_bat_bucket: b.soc_bat,
        soc_sc_target_bucket: b.soc_sc_target,
        model_version: job.model_version,
    };
    (key, condition)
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
    buckets: TableBuckets,
    queue_bound: usize,
    pool: Arc<rayon::ThreadPool>,
    permits: Arc<Semaphore>,
    admission: Arc<Admission>,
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
            buckets: config.table_buckets(),
            queue_bound: config.queue_bound,
            pool: Arc::new(pool),
            permits: Arc::new(Semaphore::new(config.queue_bound)),
            admission: Arc::new(Admission::new(config.worker_threads())),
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

    /// The deadline admission of the DP pool.
    pub fn admission(&self) -> &Admission {
        &self.admission
    }

    /// The shared-table cache.
    pub fn cache(&self) -> &TableCache {
        &self.cache
    }

    /// Runs `job` on the DP pool, holding a queue permit; refuses at once when the queue is
    /// full or when the solve would not finish before `deadline`. With `drop_if_late` a job
    /// whose deadline passed while it waited is not run at all (nobody waits for it).
    async fn on_pool<T: Send + 'static>(
        &self,
        deadline: Instant,
        drop_if_late: bool,
        job: impl FnOnce() -> Result<T, PlanError> + Send + 'static,
    ) -> Result<T, ApiError> {
        let budget_s = deadline
            .saturating_duration_since(Instant::now())
            .as_secs_f64();
        let ticket = match self.admission.try_admit(budget_s) {
            Ok(t) => t,
            Err(refusal) => {
                self.metrics.rejected_deadline.inc();
                return Err(ApiError::too_late(refusal, budget_s));
            }
        };
        let Ok(permit) = self.permits.clone().try_acquire_owned() else {
            self.metrics.rejected_overload.inc();
            return Err(ApiError::overloaded(self.queue_bound));
        };
        self.metrics.queue_depth.inc();
        let admission = self.admission.clone();
        let (tx, rx) = oneshot::channel();
        let metrics = self.metrics.clone();
        let hook = self
            .solve_hook
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .clone();
        self.pool.spawn(move || {
            if let Some(hook) = hook {
                hook();
            }
            if drop_if_late && Instant::now() >= deadline {
                metrics.dropped_late.inc();
                metrics.queue_depth.dec();
                drop((permit, ticket));
                let _ = tx.send(Ok(Err(Late)));
                return;
            }
            metrics.solves_in_flight.inc();
            let t0 = Instant::now();
            let out = std::panic::catch_unwind(AssertUnwindSafe(job));
            let solve_s = t0.elapsed().as_secs_f64();
            metrics.dp_solve_s.observe(solve_s);
            metrics.dp_solves.inc();
            admission.record_solve(solve_s);
            metrics.solves_in_flight.dec();
            metrics.queue_depth.dec();
            drop((permit, ticket));
            let _ = tx.send(out.map(Ok));
        });
        match rx.await {
            Ok(Ok(Ok(r))) => r.map_err(plan_error),
            Ok(Ok(Err(Late))) => Err(ApiError::deadline_in_queue()),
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
                    .on_pool(job.deadline, true, move || {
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
        let (key, condition) = table_key(&self.buckets, job, (lo, hi));
        let (this, route, deadline) = (self.clone(), job.route.clone(), job.deadline);
        let pipeline = job.vehicle.pipeline.clone();
        self.cache
            .get_or_solve(key, move || async move {
                // A shared table serves every later bus of its condition: solved even when
                // the bus that asked first has stopped waiting.
                this.on_pool(deadline, false, move || {
                    pipeline.solve_full_trip(&route, condition)
                })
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
                full_horizon: job.full_horizon,
                model_version: job.model_version,
            },
        )
    }
}

/// A receding-mode job dropped by its worker: its deadline passed while it waited.
struct Late;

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
