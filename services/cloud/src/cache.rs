//! The fleet's shared value tables: a memory-bounded LRU map from [`TableKey`] to a
//! single-flight cell, with its own metrics.
//!
//! A full-trip value table depends on the route, the predicted demand (PLF), the battery's
//! SOH and SOC (for OCV, R and aging) and the terminal target — not on any bus's
//! supercapacitor state or position. Buses in the same condition therefore share one table.
//! [`TableCache::get_or_solve`] is the whole protocol: a cached table answers at once; the
//! first request for a new key starts its solve in a task of its own (so the solve finishes
//! and fills the cache even if that request gives up); concurrent requests for the key join
//! that solve; and while it runs, the nearest solved condition of the same route answers
//! instead, so a condition seen for the first time costs no bus a wait unless its route has
//! no table at all yet.

use std::collections::HashMap;
use std::future::Future;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use ems_plan::SolvedTable;
use tokio::sync::OnceCell;

use crate::error::ApiError;
use crate::metrics::Metrics;

/// What identifies a shared table. Buckets are integer indices (`round(x / width)`).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct TableKey {
    pub route_id: String,
    pub route_version: u64,
    /// The bus's vehicle type and its version (the HESS the table is solved for).
    pub vehicle_type: String,
    pub vehicle_type_version: u64,
    pub plf_bucket: i64,
    pub soh_bucket: i64,
    pub soc_bat_bucket: i64,
    /// Charge-sustaining target bucket.
    pub soc_sc_target_bucket: i64,
    /// Version of the PLF model whose prediction chose the bucket.
    pub model_version: u64,
}

/// How [`TableCache::get_or_solve`] found its table.
#[derive(Debug, Clone)]
pub enum Lookup {
    /// The key's table was cached.
    Hit(Arc<SolvedTable>),
    /// Another request was solving the key; this one waited for that solve.
    Joined(Arc<SolvedTable>),
    /// This request solved the key.
    Solved(Arc<SolvedTable>),
    /// The nearest solved condition of the route, while the key's own solve runs behind.
    Neighbour(Arc<SolvedTable>),
}

impl Lookup {
    /// The table found.
    pub fn table(&self) -> &Arc<SolvedTable> {
        match self {
            Lookup::Hit(t) | Lookup::Joined(t) | Lookup::Solved(t) | Lookup::Neighbour(t) => t,
        }
    }

    /// True when the table was solved before this request (for any bus).
    pub fn reused(&self) -> bool {
        !matches!(self, Lookup::Solved(_))
    }
}

type TableCell = Arc<OnceCell<Arc<SolvedTable>>>;

struct Slot {
    cell: TableCell,
    last_used: u64,
    bytes: usize,
}

#[derive(Default)]
struct Inner {
    slots: HashMap<TableKey, Slot>,
    bytes: usize,
    clock: u64,
}

/// The cache. Cheap operations only under its lock; solves happen outside.
pub struct TableCache {
    inner: Mutex<Inner>,
    capacity_bytes: usize,
    metrics: Arc<Metrics>,
}

impl TableCache {
    /// A cache holding at most `capacity_bytes` of tables (the newest table is kept even when
    /// it alone is larger), reporting into `metrics`.
    pub fn new(capacity_bytes: usize, metrics: Arc<Metrics>) -> Self {
        Self {
            inner: Mutex::new(Inner::default()),
            capacity_bytes,
            metrics,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The table of `key`, solving it with `solve` if nobody has (see the module doc).
    pub async fn get_or_solve<F, Fut>(
        self: &Arc<Self>,
        key: TableKey,
        solve: F,
    ) -> Result<Lookup, ApiError>
    where
        F: FnOnce() -> Fut + Send + 'static,
        Fut: Future<Output = Result<SolvedTable, ApiError>> + Send + 'static,
    {
        let cell = self.cell(&key);
        if let Some(t) = cell.get() {
            self.metrics.cache_hits.inc();
            return Ok(Lookup::Hit(t.clone()));
        }
        let solved_here = Arc::new(AtomicBool::new(false));
        let task = {
            let (this, flag, key) = (self.clone(), solved_here.clone(), key.clone());
            tokio::spawn(async move {
                let result = cell
                    .get_or_try_init(|| async {
                        flag.store(true, Ordering::Relaxed);
                        solve().await.map(Arc::new)
                    })
                    .await
                    .cloned();
                match &result {
                    Ok(t) if flag.load(Ordering::Relaxed) => {
                        this.filled(&key, t.table.memory_bytes())
                    }
                    Ok(_) => {}
                    Err(_) => this.forget_if_empty(&key),
                }
                result
            })
        };
        if let Some(near) = self.nearest(&key) {
            // Dropping the handle detaches the task: the solve runs on.
            drop(task);
            self.metrics.cache_neighbour_hits.inc();
            return Ok(Lookup::Neighbour(near));
        }
        self.metrics.cache_waiting.inc();
        let joined = task.await;
        self.metrics.cache_waiting.dec();
        let table = joined.map_err(|_| ApiError::internal("solve task failed"))??;
        if solved_here.load(Ordering::Relaxed) {
            self.metrics.cache_misses.inc();
            Ok(Lookup::Solved(table))
        } else {
            self.metrics.cache_hits.inc();
            Ok(Lookup::Joined(table))
        }
    }

    /// The cell of `key`, created empty if absent; marks it recently used.
    fn cell(&self, key: &TableKey) -> TableCell {
        let mut inner = self.lock();
        inner.clock += 1;
        let now = inner.clock;
        let slot = inner.slots.entry(key.clone()).or_insert_with(|| Slot {
            cell: Arc::new(OnceCell::new()),
            last_used: now,
            bytes: 0,
        });
        slot.last_used = now;
        slot.cell.clone()
    }

    /// Records the size of a freshly solved table and evicts least recently used tables
    /// until the cache fits.
    fn filled(&self, key: &TableKey, bytes: usize) {
        let mut inner = self.lock();
        if let Some(slot) = inner.slots.get_mut(key) {
            let old = std::mem::replace(&mut slot.bytes, bytes);
            inner.bytes = inner.bytes - old + bytes;
        }
        let mut evicted = 0;
        while inner.bytes > self.capacity_bytes {
            let victim = inner
                .slots
                .iter()
                .filter(|(k, s)| *k != key && s.cell.initialized())
                .min_by_key(|(_, s)| s.last_used)
                .map(|(k, _)| k.clone());
            let Some(victim) = victim else { break };
            if let Some(slot) = inner.slots.remove(&victim) {
                inner.bytes -= slot.bytes;
                evicted += 1;
            }
        }
        self.metrics.cache_evictions.inc_by(evicted);
        self.metrics.cache_bytes.set(inner.bytes as i64);
    }

    /// The solved table closest to `key` among those of the same route, route version,
    /// vehicle type, model and target: nearest PLF bucket first, then battery SOC, then SOH (the order of
    /// their effect on the optimal split: §4.2's loading effect is large, §4.1's aging
    /// effect small). A roll-out from it is a far better reference than none — without a
    /// plan the bus runs the pure rule — and the next poll gets the exact table.
    fn nearest(&self, key: &TableKey) -> Option<Arc<SolvedTable>> {
        let inner = self.lock();
        inner
            .slots
            .iter()
            .filter(|(k, _)| {
                k.route_id == key.route_id
                    && k.route_version == key.route_version
                    && k.vehicle_type == key.vehicle_type
                    && k.vehicle_type_version == key.vehicle_type_version
                    && k.model_version == key.model_version
                    && k.soc_sc_target_bucket == key.soc_sc_target_bucket
            })
            .filter_map(|(k, s)| s.cell.get().map(|t| (k, t)))
            .min_by_key(|(k, _)| {
                (
                    (k.plf_bucket - key.plf_bucket).abs(),
                    (k.soc_bat_bucket - key.soc_bat_bucket).abs(),
                    (k.soh_bucket - key.soh_bucket).abs(),
                )
            })
            .map(|(_, t)| t.clone())
    }

    /// Forgets an empty cell whose solve failed, so the map does not grow with failures.
    fn forget_if_empty(&self, key: &TableKey) {
        let mut inner = self.lock();
        if inner.slots.get(key).is_some_and(|s| !s.cell.initialized()) {
            inner.slots.remove(key);
        }
    }

    /// Drops every table of a route (it was replaced).
    pub fn invalidate_route(&self, route_id: &str) {
        let mut inner = self.lock();
        let mut freed = 0;
        inner.slots.retain(|k, s| {
            let keep = k.route_id != route_id;
            if !keep {
                freed += s.bytes;
            }
            keep
        });
        inner.bytes -= freed;
        self.metrics.cache_bytes.set(inner.bytes as i64);
    }

    /// Drops every table planned with a PLF model other than `version` (the model in use
    /// changed: no plan will ask for a retired model's key again). Returns how many.
    pub fn retire_models_except(&self, version: u64) -> usize {
        let mut inner = self.lock();
        let (mut freed, mut dropped) = (0, 0);
        inner.slots.retain(|k, s| {
            let keep = k.model_version == version;
            if !keep {
                freed += s.bytes;
                dropped += 1;
            }
            keep
        });
        inner.bytes -= freed;
        self.metrics.cache_bytes.set(inner.bytes as i64);
        dropped
    }

    /// Number of tables held (solved or being solved).
    pub fn len(&self) -> usize {
        self.lock().slots.len()
    }

    /// True when nothing is held.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Bytes held by solved tables.
    pub fn bytes(&self) -> usize {
        self.lock().bytes
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ems_plan::{Planner, PlannerConfig, Route, TableCondition};

    fn key(plf: i64) -> TableKey {
        TableKey {
            route_id: "r".into(),
            route_version: 1,
            vehicle_type: "paper-bus".into(),
            vehicle_type_version: 1,
            plf_bucket: plf,
            soh_bucket: 100,
            soc_bat_bucket: 12,
            soc_sc_target_bucket: 80,
            model_version: 1,
        }
    }

    fn solved() -> SolvedTable {
        let mut config = PlannerConfig::default();
        config.dp.grid.soc_sc_points = 11;
        config.dp.grid.control_levels = 5;
        let planner = Planner::new(hess_model::BusModel::default(), config).unwrap();
        let route = Route {
            id: "r".into(),
            version: 1,
            cycle: hess_model::DriveCycle::from_speeds("r", vec![0.0, 3.0, 6.0, 0.0]).unwrap(),
        };
        let condition = TableCondition {
            plf: 0.5,
            soh: 1.0,
            soc_bat: 0.6,
            soc_sc_target: 0.8,
        };
        planner.solve_full_trip(&route, condition).unwrap()
    }

    fn cache(bytes: usize) -> Arc<TableCache> {
        Arc::new(TableCache::new(bytes, Arc::new(Metrics::new())))
    }

    #[tokio::test]
    async fn tables_of_retired_models_are_dropped() {
        let cache = cache(usize::MAX);
        let mut newer = key(0);
        newer.model_version = 2;
        for k in [key(0), key(1), newer.clone()] {
            cache
                .get_or_solve(k, || async { Ok(solved()) })
                .await
                .unwrap();
        }
        assert_eq!(cache.retire_models_except(2), 2);
        assert_eq!(cache.len(), 1);
        let again = cache
            .get_or_solve(newer, || async {
                panic!("the active model's table is kept")
            })
            .await
            .unwrap();
        assert!(matches!(again, Lookup::Hit(_)));
    }

    #[tokio::test]
    async fn a_second_lookup_hits_and_counts() {
        let cache = cache(usize::MAX);
        let first = cache
            .get_or_solve(key(0), || async { Ok(solved()) })
            .await
            .unwrap();
        assert!(matches!(first, Lookup::Solved(_)));
        let second = cache
            .get_or_solve(key(0), || async { panic!("must not solve again") })
            .await
            .unwrap();
        assert!(matches!(second, Lookup::Hit(_)));
        assert_eq!(
            (
                cache.metrics.cache_misses.get(),
                cache.metrics.cache_hits.get()
            ),
            (1, 1)
        );
        assert!(cache.metrics.cache_bytes.get() > 0);
    }

    #[tokio::test]
    async fn least_recently_used_tables_are_evicted_to_fit() {
        let one = solved().table.memory_bytes();
        // Room for two tables, not three.
        let cache = cache(2 * one + one / 2);
        for plf in [0, 50, 100] {
            // Far-apart buckets with no neighbour answering: each solve is awaited.
            let mut k = key(plf);
            k.route_id = format!("r{plf}");
            cache
                .get_or_solve(k, || async { Ok(solved()) })
                .await
                .unwrap();
        }
        assert_eq!(cache.len(), 2);
        assert_eq!(cache.metrics.cache_evictions.get(), 1);
        assert_eq!(cache.bytes(), 2 * one);
    }

    #[tokio::test]
    async fn a_failed_solve_leaves_no_cell_behind() {
        let cache = cache(usize::MAX);
        let r = cache
            .get_or_solve(key(0), || async { Err(ApiError::internal("boom")) })
            .await;
        assert!(r.is_err());
        assert!(cache.is_empty());
    }

    #[tokio::test]
    async fn invalidating_a_route_frees_its_tables() {
        let cache = cache(usize::MAX);
        cache
            .get_or_solve(key(0), || async { Ok(solved()) })
            .await
            .unwrap();
        cache.invalidate_route("r");
        assert!(cache.is_empty());
        assert_eq!(cache.metrics.cache_bytes.get(), 0);
    }
}
