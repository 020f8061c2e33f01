//! The route store: named 1 Hz speed profiles with a version each.
//!
//! The version is part of the shared value-table cache key, so replacing a
//! route (`PUT /v1/routes/{id}`) can never serve a plan for its old profile.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Arc, RwLock};

use anyhow::Context;
pub use ems_api::valid_route_id;
pub use ems_plan::Route;
use hess_model::{DriveCycle, SyntheticCycleParams};

/// Id of the route every service has: `DriveCycle::synthetic(default)`.
pub const DEFAULT_ROUTE_ID: &str = "synthetic-1";

/// All routes, shared between requests.
#[derive(Debug, Default)]
pub struct RouteStore {
    routes: RwLock<BTreeMap<String, Arc<Route>>>,
}

impl RouteStore {
    /// The store with the default synthetic route and every `*.csv` of `dir`.
    pub fn load(dir: Option<&Path>, max_samples: usize) -> anyhow::Result<Self> {
        let store = Self::default();
        let synthetic = DriveCycle::synthetic(&SyntheticCycleParams::default())
            .context("default synthetic route")?;
        store.put(DEFAULT_ROUTE_ID, synthetic);
        if let Some(dir) = dir {
            let entries = std::fs::read_dir(dir)
                .with_context(|| format!("reading routes dir {}", dir.display()))?;
            for entry in entries {
                let path = entry?.path();
                if path.extension().and_then(|e| e.to_str()) != Some("csv") {
                    continue;
                }
                let id = path
                    .file_stem()
                    .and_then(|s| s.to_str())
                    .unwrap_or_default()
                    .to_owned();
                anyhow::ensure!(
                    valid_route_id(&id),
                    "route file {}: name must be 1-64 of [A-Za-z0-9._-], not starting with `.`",
                    path.display()
                );
                let cycle = DriveCycle::load_csv(&path).map_err(|e| anyhow::anyhow!("{e}"))?;
                anyhow::ensure!(
                    cycle.speed_mps().len() <= max_samples,
                    "route file {}: {} samples, at most {max_samples} allowed",
                    path.display(),
                    cycle.speed_mps().len()
                );
                tracing::info!(route = %id, samples = cycle.speed_mps().len(), "loaded route");
                store.put(&id, cycle);
            }
        }
        Ok(store)
    }

    /// A route by id.
    pub fn get(&self, id: &str) -> Option<Arc<Route>> {
        self.routes
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .get(id)
            .cloned()
    }

    /// Every route, by id.
    pub fn list(&self) -> Vec<Arc<Route>> {
        self.routes
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .values()
            .cloned()
            .collect()
    }

    /// Stores (or replaces) a route and returns it with its new version.
    pub fn put(&self, id: &str, cycle: DriveCycle) -> Arc<Route> {
        let mut routes = self.routes.write().unwrap_or_else(|e| e.into_inner());
        let version = routes.get(id).map_or(1, |r| r.version + 1);
        let route = Arc::new(Route {
            id: id.to_owned(),
            version,
            cycle,
        });
        routes.insert(id.to_owned(), route.clone());
        route
    }
}
