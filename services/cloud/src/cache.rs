//! The fleet's shared value tables: a memory-bounded LRU map from
//! [`TableKey`] to a single-flight cell.
//!
//! A full-trip value table depends on the route, the predicted demand (PLF),
//! the battery's SOH and SOC (for OCV, R and aging) and the terminal target —
//! not on any bus's supercapacitor state or position. Buses in the same
//! condition therefore share one table: the first request for a key solves it,
//! concurrent requests for that key wait on the same `OnceCell`, later ones
//! roll out from it at once.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use ems_dp::ValueTable;
use tokio::sync::OnceCell;

/// What identifies a shared table. Buckets are integer indices (`round(x / width)`).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct TableKey {
    pub route_id: String,
    pub route_version: u64,
    pub plf_bucket: i64,
    pub soh_bucket: i64,
    pub soc_bat_bucket: i64,
    /// Charge-sustaining target bucket.
    pub soc_sc_target_bucket: i64,
    /// Version of the PLF model whose prediction chose the bucket.
    pub model_version: u64,
}

/// A solved table with the facts a plan reports about it.
#[derive(Debug)]
pub struct SolvedTable {
    pub table: ValueTable,
    /// Wall time of the backward pass, ms.
    pub solve_ms: f64,
    pub plf: f64,
    pub soh: f64,
    pub soc_bat: f64,
}

/// The single-flight cell of one key.
pub type TableCell = Arc<OnceCell<Arc<SolvedTable>>>;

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
}

impl TableCache {
    /// A cache holding at most `capacity_bytes` of tables (the newest table is
    /// kept even when it alone is larger).
    pub fn new(capacity_bytes: usize) -> Self {
        Self {
            inner: Mutex::new(Inner::default()),
            capacity_bytes,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The cell of `key`, created empty if absent; marks it recently used.
    pub fn cell(&self, key: &TableKey) -> TableCell {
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

    /// Records the size of a freshly solved table and evicts least recently used
    /// tables until the cache fits. Returns (evicted count, bytes held).
    pub fn filled(&self, key: &TableKey, bytes: usize) -> (u64, usize) {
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
        (evicted, inner.bytes)
    }

    /// The solved table closest to `key` among those of the same route, route
    /// version, model and target: nearest PLF bucket first, then battery SOC,
    /// then SOH (the order of their effect on the optimal split: §4.2's loading
    /// effect is large, §4.1's aging effect small). While `key`'s own table is
    /// solved in the background, a roll-out from this one is a far better
    /// reference than none — without a plan the bus runs the pure rule — and
    /// the next poll gets the exact table.
    pub fn nearest(&self, key: &TableKey) -> Option<Arc<SolvedTable>> {
        let inner = self.lock();
        inner
            .slots
            .iter()
            .filter(|(k, _)| {
                k.route_id == key.route_id
                    && k.route_version == key.route_version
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
    pub fn forget_if_empty(&self, key: &TableKey) {
        let mut inner = self.lock();
        if inner.slots.get(key).is_some_and(|s| !s.cell.initialized()) {
            inner.slots.remove(key);
        }
    }

    /// Drops every table of a route (it was replaced). Returns bytes held after.
    pub fn invalidate_route(&self, route_id: &str) -> usize {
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
        inner.bytes
    }

    /// Number of tables held (solved or being solved).
    pub fn len(&self) -> usize {
        self.lock().slots.len()
    }

    /// True when nothing is held.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(plf: i64) -> TableKey {
        TableKey {
            route_id: "r".into(),
            route_version: 1,
            plf_bucket: plf,
            soh_bucket: 100,
            soc_bat_bucket: 12,
            soc_sc_target_bucket: 80,
            model_version: 1,
        }
    }

    fn solved() -> Arc<SolvedTable> {
        let model = hess_model::BusModel::default();
        let demand = vec![10_000.0; 3];
        let mut cfg = ems_dp::DpConfig::default();
        cfg.grid.soc_sc_points = 11;
        cfg.grid.control_levels = 5;
        let p = ems_dp::DpProblem {
            model: &model,
            p_demand_w: &demand,
            soc_bat: 0.6,
            q_loss: 1e-4,
            soc_sc_target: 0.8,
        };
        let table = ems_dp::solve(&p, &cfg).unwrap();
        Arc::new(SolvedTable {
            table,
            solve_ms: 0.0,
            plf: 0.5,
            soh: 1.0,
            soc_bat: 0.6,
        })
    }

    #[test]
    fn least_recently_used_tables_are_evicted_to_fit() {
        let cache = TableCache::new(250);
        for plf in 0..3 {
            let cell = cache.cell(&key(plf));
            cell.set(solved()).unwrap();
            cache.filled(&key(plf), 100);
            // Touch the first so that the second is the oldest.
            cache.cell(&key(0));
        }
        assert_eq!(cache.len(), 2);
        assert!(cache.cell(&key(0)).initialized());
        assert!(
            !cache.cell(&key(1)).initialized(),
            "key 1 was the least recently used"
        );
    }

    #[test]
    fn invalidating_a_route_frees_its_tables() {
        let cache = TableCache::new(1000);
        let cell = cache.cell(&key(0));
        cell.set(solved()).unwrap();
        cache.filled(&key(0), 100);
        assert_eq!(cache.invalidate_route("r"), 0);
        assert!(cache.is_empty());
    }
}
