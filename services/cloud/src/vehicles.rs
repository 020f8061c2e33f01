//! Vehicle types: named, versioned `hess_model::HessParams` (vehicle, battery,
//! supercapacitor, cost), durable in the store, each with its own planning pipeline.
//!
//! A plan request may name its bus's `vehicle_type`; without one it is planned for the
//! paper's bus ([`ems_api::DEFAULT_VEHICLE_TYPE`], `HessParams::default()`), which every
//! service stores at start. The type's name and version are part of the shared value-table
//! cache key: a bus of another type never gets a table solved for a different HESS.

use std::collections::BTreeMap;
use std::sync::{Arc, RwLock};

use ems_plan::PlannerConfig;
use ems_store::{Store, StoreError, StoredVehicleType};
use hess_model::{BusModel, HessParams};

/// One vehicle type with the pipeline that plans for it.
#[derive(Debug)]
pub struct VehicleType {
    pub name: String,
    pub version: u64,
    pub params: HessParams,
    pub created_at_ms: i64,
    /// The planning pipeline for this bus (its model, the service's planner settings).
    pub pipeline: Arc<ems_plan::Planner>,
}

/// Why a vehicle type cannot be stored.
#[derive(Debug, thiserror::Error)]
pub enum VehicleError {
    /// The parameters do not describe a bus (the message names the parameter).
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Store(#[from] StoreError),
}

/// The newest version of every vehicle type, over the store.
#[derive(Debug)]
pub struct VehicleCatalog {
    store: Store,
    planner: PlannerConfig,
    types: RwLock<BTreeMap<String, Arc<VehicleType>>>,
}

impl VehicleCatalog {
    /// Stores the paper's bus (a new version only if its defaults changed) and loads every
    /// stored type.
    pub async fn load(store: Store, planner: PlannerConfig) -> anyhow::Result<Self> {
        let catalog = Self {
            store,
            planner,
            types: RwLock::new(BTreeMap::new()),
        };
        catalog
            .put(ems_api::DEFAULT_VEHICLE_TYPE, HessParams::default())
            .await
            .map_err(|e| anyhow::anyhow!("storing the default vehicle type: {e}"))?;
        for stored in catalog.store.latest_vehicle_types().await? {
            let name = stored.name.clone();
            match catalog.build(stored) {
                Ok(t) => catalog.install(t),
                // A type stored by a newer build that this one cannot read stays unusable
                // here, rather than stopping the service.
                Err(e) => {
                    tracing::error!(vehicle_type = %name, error = %e, "stored vehicle type skipped")
                }
            }
        }
        Ok(catalog)
    }

    fn build(&self, stored: StoredVehicleType) -> Result<Arc<VehicleType>, VehicleError> {
        let params: HessParams = serde_json::from_str(&stored.params)
            .map_err(|e| VehicleError::Invalid(format!("stored parameters: {e}")))?;
        let model =
            BusModel::new(params.clone()).map_err(|e| VehicleError::Invalid(e.to_string()))?;
        let pipeline = ems_plan::Planner::new(model, self.planner.clone())
            .map_err(|e| VehicleError::Invalid(e.to_string()))?;
        Ok(Arc::new(VehicleType {
            name: stored.name,
            version: stored.version,
            params,
            created_at_ms: stored.created_at_ms,
            pipeline: Arc::new(pipeline),
        }))
    }

    fn install(&self, t: Arc<VehicleType>) {
        let mut types = self.types.write().unwrap_or_else(|e| e.into_inner());
        if types
            .get(&t.name)
            .is_none_or(|held| held.version < t.version)
        {
            types.insert(t.name.clone(), t);
        }
    }

    /// Validates `params` (a bus model must be buildable from them) and stores them as type
    /// `name`. Durable when it returns.
    pub async fn put(
        &self,
        name: &str,
        params: HessParams,
    ) -> Result<(Arc<VehicleType>, bool), VehicleError> {
        BusModel::new(params.clone()).map_err(|e| VehicleError::Invalid(e.to_string()))?;
        let text = serde_json::to_string(&params)
            .map_err(|e| VehicleError::Invalid(format!("parameters: {e}")))?;
        let stored = self
            .store
            .put_vehicle_type(name, &text, ems_store::now_ms())
            .await?;
        let written = stored.written;
        let t = self.build(stored)?;
        self.install(t.clone());
        Ok((self.get(name).unwrap_or(t), written))
    }

    /// Loads every type whose newest stored version is newer than the one held (written by
    /// another replica). Returns the names that changed.
    pub async fn refresh(&self) -> Result<Vec<String>, StoreError> {
        let mut changed = Vec::new();
        for stored in self.store.latest_vehicle_types().await? {
            if self
                .get(&stored.name)
                .is_some_and(|held| held.version >= stored.version)
            {
                continue;
            }
            let name = stored.name.clone();
            match self.build(stored) {
                Ok(t) => {
                    self.install(t);
                    changed.push(name);
                }
                Err(e) => {
                    tracing::error!(vehicle_type = %name, error = %e, "stored vehicle type skipped")
                }
            }
        }
        Ok(changed)
    }

    /// A vehicle type by name.
    pub fn get(&self, name: &str) -> Option<Arc<VehicleType>> {
        self.types
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .get(name)
            .cloned()
    }

    /// Every vehicle type, by name.
    pub fn list(&self) -> Vec<Arc<VehicleType>> {
        self.types
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .values()
            .cloned()
            .collect()
    }
}
