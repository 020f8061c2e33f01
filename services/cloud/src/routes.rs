//! The route catalogue: named 1 Hz speed profiles with a version each, durable in the store
//! (`ems_store`) and held in memory for planning.
//!
//! The store is the truth: a write is acknowledged only after the store committed it, and
//! versions come from the store, so they only ever increase — across restarts (a route file
//! that changed gets a new version, an unchanged one keeps its version) and across replicas
//! sharing one database ([`RouteCatalog::refresh`] picks up the others' writes). The version
//! is part of the shared value-table cache key, so a replaced route can never be planned on
//! from its old profile.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Arc, RwLock};

use anyhow::Context;
pub use ems_api::valid_route_id;
pub use ems_plan::Route;
pub use ems_store::RouteSource;
use ems_store::{RouteProfile, RouteVersionInfo, Store, StoreError, StoredRoute};
use hess_model::{DriveCycle, SyntheticCycleParams};

/// Id of the route every service has: `DriveCycle::synthetic(default)`.
pub const DEFAULT_ROUTE_ID: &str = "synthetic-1";

/// The newest version of every route, over the store.
#[derive(Debug)]
pub struct RouteCatalog {
    store: Store,
    routes: RwLock<BTreeMap<String, Arc<Route>>>,
}

fn profile(cycle: &DriveCycle) -> RouteProfile {
    RouteProfile {
        speed_mps: cycle.speed_mps().to_vec(),
        grade_rad: cycle.grade_rad().to_vec(),
    }
}

fn route(stored: StoredRoute) -> Result<Route, StoreError> {
    let cycle = DriveCycle::new(
        stored.id.clone(),
        stored.profile.speed_mps,
        stored.profile.grade_rad,
    )
    .map_err(|e| StoreError::Corrupt(format!("route `{}`: {e}", stored.id)))?;
    Ok(Route {
        id: stored.id,
        version: stored.version,
        cycle,
    })
}

impl RouteCatalog {
    /// Stores the built-in synthetic route and every `*.csv` of `dir` (new versions only for
    /// changed profiles), then loads the newest version of every stored route.
    pub async fn load(
        store: Store,
        dir: Option<&Path>,
        max_samples: usize,
    ) -> anyhow::Result<Self> {
        let catalog = Self {
            store,
            routes: RwLock::new(BTreeMap::new()),
        };
        let synthetic = DriveCycle::synthetic(&SyntheticCycleParams::default())
            .context("default synthetic route")?;
        catalog
            .put(DEFAULT_ROUTE_ID, synthetic, RouteSource::Builtin)
            .await
            .context("storing the built-in route")?;
        if let Some(dir) = dir {
            let mut paths = Vec::new();
            for entry in std::fs::read_dir(dir)
                .with_context(|| format!("reading routes dir {}", dir.display()))?
            {
                let path = entry?.path();
                if path.extension().and_then(|e| e.to_str()) == Some("csv") {
                    paths.push(path);
                }
            }
            paths.sort();
            for path in paths {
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
                let (r, written) = catalog
                    .put(&id, cycle, RouteSource::File)
                    .await
                    .with_context(|| format!("storing route file {}", path.display()))?;
                tracing::info!(route = %id, version = r.version, changed = written, "route file loaded");
            }
        }
        catalog
            .refresh()
            .await
            .context("loading the stored routes")?;
        Ok(catalog)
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

    /// Installs `r` unless a newer version is held (a concurrent refresh may have been first).
    fn install(&self, r: Arc<Route>) -> Arc<Route> {
        let mut routes = self.routes.write().unwrap_or_else(|e| e.into_inner());
        match routes.get(&r.id) {
            Some(held) if held.version >= r.version => held.clone(),
            _ => {
                routes.insert(r.id.clone(), r.clone());
                r
            }
        }
    }

    /// Stores `cycle` as route `id` and returns the version in force, with whether this call
    /// wrote it (false: the profile equals the newest version). Durable when it returns.
    pub async fn put(
        &self,
        id: &str,
        cycle: DriveCycle,
        source: RouteSource,
    ) -> Result<(Arc<Route>, bool), StoreError> {
        let stored = self
            .store
            .put_route(id, &profile(&cycle), source, ems_store::now_ms())
            .await?;
        let written = stored.written;
        let r = Arc::new(Route {
            id: id.to_owned(),
            version: stored.version,
            cycle,
        });
        Ok((self.install(r), written))
    }

    /// Loads every route whose newest stored version is not the one held (written by another
    /// replica, or at start). Returns the ids that changed.
    pub async fn refresh(&self) -> Result<Vec<String>, StoreError> {
        let stored = self.store.latest_route_versions().await?;
        let stale: Vec<String> = {
            let routes = self.routes.read().unwrap_or_else(|e| e.into_inner());
            stored
                .into_iter()
                .filter(|(id, v)| routes.get(id).is_none_or(|r| r.version < *v))
                .map(|(id, _)| id)
                .collect()
        };
        for id in &stale {
            if let Some(s) = self.store.route(id, None).await? {
                self.install(Arc::new(route(s)?));
            }
        }
        Ok(stale)
    }

    /// Every stored version of route `id`.
    pub async fn versions(&self, id: &str) -> Result<Vec<RouteVersionInfo>, StoreError> {
        self.store.route_versions(id).await
    }
}
