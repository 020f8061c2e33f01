//! Named vehicle types: the HESS and vehicle parameters (JSON, validated by the caller), every
//! version kept. Versions behave as routes' do: an unchanged write keeps the version.

use crate::{Store, StoreError};

/// How often a write is retried after a concurrent writer took its version number
/// (each round lets at least one contender through, so this bounds writers, not time).
const VERSION_RACE_RETRIES: usize = 64;

/// One stored version of a vehicle type.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredVehicleType {
    pub name: String,
    pub version: u64,
    /// The parameters as JSON text.
    pub params: String,
    pub created_at_ms: i64,
    /// True when this call wrote the version.
    pub written: bool,
}

impl Store {
    /// Stores `params` (JSON) as vehicle type `name`, enforcing the vehicle-type bounds.
    pub async fn put_vehicle_type(
        &self,
        name: &str,
        params: &str,
        at_ms: i64,
    ) -> Result<StoredVehicleType, StoreError> {
        let mut attempt = 0;
        loop {
            match self.try_put_vehicle_type(name, params, at_ms).await {
                Err(e) if e.is_unique_violation() && attempt < VERSION_RACE_RETRIES => {
                    attempt += 1;
                    crate::error::race_backoff(attempt).await;
                }
                other => return other,
            }
        }
    }

    async fn try_put_vehicle_type(
        &self,
        name: &str,
        params: &str,
        at_ms: i64,
    ) -> Result<StoredVehicleType, StoreError> {
        let mut tx = self.begin_write().await?;
        let newest: Option<(i64, String, i64)> = sqlx::query_as(
            "SELECT version, params, created_at_ms FROM vehicle_types WHERE name = $1 \
             ORDER BY version DESC LIMIT 1",
        )
        .bind(name)
        .fetch_optional(&mut *tx)
        .await?;
        if let Some((version, p, created)) = &newest {
            if p == params {
                tx.commit().await?;
                return Ok(StoredVehicleType {
                    name: name.to_owned(),
                    version: *version as u64,
                    params: params.to_owned(),
                    created_at_ms: *created,
                    written: false,
                });
            }
        }
        let (others, other_bytes): (i64, i64) = sqlx::query_as(
            "SELECT COUNT(*), CAST(COALESCE(SUM(v.bytes), 0) AS BIGINT) FROM vehicle_types v \
             WHERE v.name <> $1 \
             AND v.version = (SELECT MAX(x.version) FROM vehicle_types x WHERE x.name = v.name)",
        )
        .bind(name)
        .fetch_one(&mut *tx)
        .await?;
        let limits = self.limits;
        if newest.is_none() && others as u64 + 1 > limits.max_vehicle_types {
            return Err(StoreError::LimitExceeded {
                what: "vehicle types",
                used: others as u64,
                limit: limits.max_vehicle_types,
            });
        }
        let bytes = params.len() as u64;
        if other_bytes as u64 + bytes > limits.max_vehicle_type_bytes {
            return Err(StoreError::LimitExceeded {
                what: "bytes of vehicle-type parameters (this one included)",
                used: other_bytes as u64 + bytes,
                limit: limits.max_vehicle_type_bytes,
            });
        }
        let version = newest.as_ref().map_or(1, |n| n.0 + 1);
        sqlx::query(
            "INSERT INTO vehicle_types (name, version, params, bytes, created_at_ms) \
             VALUES ($1, $2, $3, $4, $5)",
        )
        .bind(name)
        .bind(version)
        .bind(params)
        .bind(bytes as i64)
        .bind(at_ms)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(StoredVehicleType {
            name: name.to_owned(),
            version: version as u64,
            params: params.to_owned(),
            created_at_ms: at_ms,
            written: true,
        })
    }

    /// The newest version of every vehicle type, by name.
    pub async fn latest_vehicle_types(&self) -> Result<Vec<StoredVehicleType>, StoreError> {
        let rows: Vec<(String, i64, String, i64)> = sqlx::query_as(
            "SELECT v.name, v.version, v.params, v.created_at_ms FROM vehicle_types v \
             WHERE v.version = (SELECT MAX(x.version) FROM vehicle_types x WHERE x.name = v.name) \
             ORDER BY v.name",
        )
        .fetch_all(&self.read)
        .await?;
        Ok(rows
            .into_iter()
            .map(|(name, version, params, created_at_ms)| StoredVehicleType {
                name,
                version: version as u64,
                params,
                created_at_ms,
                written: false,
            })
            .collect())
    }
}
