//! Routes: every version of every 1 Hz speed profile. A write whose profile equals the newest
//! version keeps that version (so a restart that reloads unchanged route files, or a re-sent
//! `PUT`, changes nothing); any other write adds version `newest + 1`. Versions never go back,
//! across restarts and replicas: the version is chosen inside the writing transaction and the
//! primary key (route_id, version) turns a concurrent writer's choice of the same number into
//! a retry.

use serde::{Deserialize, Serialize};
use sqlx::Row;

use sqlx::AssertSqlSafe;

use crate::error::{from_json, to_json};
use crate::{Store, StoreError};

/// How often a write is retried after a concurrent writer took its version number
/// (each round lets at least one contender through, so this bounds writers, not time).
const VERSION_RACE_RETRIES: usize = 64;

/// Where a route version came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RouteSource {
    /// Built into the service (the synthetic route).
    Builtin,
    /// A file of the routes directory.
    File,
    /// Uploaded through the API.
    Api,
}

impl RouteSource {
    fn as_str(self) -> &'static str {
        match self {
            RouteSource::Builtin => "builtin",
            RouteSource::File => "file",
            RouteSource::Api => "api",
        }
    }

    fn parse(text: &str) -> Result<Self, StoreError> {
        match text {
            "builtin" => Ok(RouteSource::Builtin),
            "file" => Ok(RouteSource::File),
            "api" => Ok(RouteSource::Api),
            other => Err(StoreError::Corrupt(format!("route source `{other}`"))),
        }
    }
}

/// A speed profile: speeds in m/s and grades in rad at 1 Hz (same length).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RouteProfile {
    pub speed_mps: Vec<f64>,
    pub grade_rad: Vec<f64>,
}

/// One stored version of a route.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredRoute {
    pub id: String,
    pub version: u64,
    pub source: RouteSource,
    pub profile: RouteProfile,
    pub created_at_ms: i64,
    /// True when this call wrote the version (false: the profile equals the newest version).
    pub written: bool,
}

/// A version's facts without its profile.
#[derive(Debug, Clone, PartialEq)]
pub struct RouteVersionInfo {
    pub version: u64,
    pub source: RouteSource,
    pub samples: u64,
    pub bytes: u64,
    pub created_at_ms: i64,
}

fn stored(row: &sqlx::any::AnyRow, written: bool) -> Result<StoredRoute, StoreError> {
    let speed: String = row.try_get("speed_mps")?;
    let grade: String = row.try_get("grade_rad")?;
    let source: String = row.try_get("source")?;
    let version: i64 = row.try_get("version")?;
    Ok(StoredRoute {
        id: row.try_get("route_id")?,
        version: version as u64,
        source: RouteSource::parse(&source)?,
        profile: RouteProfile {
            speed_mps: from_json("route speed_mps", &speed)?,
            grade_rad: from_json("route grade_rad", &grade)?,
        },
        created_at_ms: row.try_get("created_at_ms")?,
        written,
    })
}

const ROUTE_COLUMNS: &str = "route_id, version, source, speed_mps, grade_rad, created_at_ms";

impl Store {
    /// Stores `profile` as route `id` (see the module doc for versions), enforcing the route
    /// bounds, at time `at_ms`. Returns once the version is durable.
    pub async fn put_route(
        &self,
        id: &str,
        profile: &RouteProfile,
        source: RouteSource,
        at_ms: i64,
    ) -> Result<StoredRoute, StoreError> {
        let speed = to_json(&profile.speed_mps);
        let grade = to_json(&profile.grade_rad);
        let mut attempt = 0;
        loop {
            match self
                .try_put_route(id, &speed, &grade, profile, source, at_ms)
                .await
            {
                Err(e) if e.is_unique_violation() && attempt < VERSION_RACE_RETRIES => {
                    attempt += 1;
                    crate::error::race_backoff(attempt).await;
                }
                other => return other,
            }
        }
    }

    async fn try_put_route(
        &self,
        id: &str,
        speed: &str,
        grade: &str,
        profile: &RouteProfile,
        source: RouteSource,
        at_ms: i64,
    ) -> Result<StoredRoute, StoreError> {
        let mut tx = self.begin_write().await?;
        let newest: Option<(i64, String, String, String, i64)> = sqlx::query_as(
            "SELECT version, speed_mps, grade_rad, source, created_at_ms FROM routes \
             WHERE route_id = $1 ORDER BY version DESC LIMIT 1",
        )
        .bind(id)
        .fetch_optional(&mut *tx)
        .await?;
        if let Some((version, s, g, src, created)) = &newest {
            if s == speed && g == grade {
                tx.commit().await?;
                return Ok(StoredRoute {
                    id: id.to_owned(),
                    version: *version as u64,
                    source: RouteSource::parse(src)?,
                    profile: profile.clone(),
                    created_at_ms: *created,
                    written: false,
                });
            }
        }
        let bytes = (speed.len() + grade.len()) as u64;
        let (others, other_bytes): (i64, i64) = sqlx::query_as(
            "SELECT COUNT(*), CAST(COALESCE(SUM(r.bytes), 0) AS BIGINT) FROM routes r \
             WHERE r.route_id <> $1 \
             AND r.version = (SELECT MAX(x.version) FROM routes x WHERE x.route_id = r.route_id)",
        )
        .bind(id)
        .fetch_one(&mut *tx)
        .await?;
        let limits = self.limits;
        if newest.is_none() && others as u64 + 1 > limits.max_routes {
            return Err(StoreError::LimitExceeded {
                what: "routes",
                used: others as u64,
                limit: limits.max_routes,
            });
        }
        if other_bytes as u64 + bytes > limits.max_route_bytes {
            return Err(StoreError::LimitExceeded {
                what: "bytes of route profiles (this one included)",
                used: other_bytes as u64 + bytes,
                limit: limits.max_route_bytes,
            });
        }
        let version = newest.as_ref().map_or(1, |n| n.0 + 1);
        sqlx::query(
            "INSERT INTO routes (route_id, version, source, samples, speed_mps, grade_rad, bytes, created_at_ms) \
             VALUES ($1, $2, $3, $4, $5, $6, $7, $8)",
        )
        .bind(id)
        .bind(version)
        .bind(source.as_str())
        .bind(profile.speed_mps.len() as i64)
        .bind(speed)
        .bind(grade)
        .bind(bytes as i64)
        .bind(at_ms)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(StoredRoute {
            id: id.to_owned(),
            version: version as u64,
            source,
            profile: profile.clone(),
            created_at_ms: at_ms,
            written: true,
        })
    }

    /// The newest version of every route, by id.
    pub async fn latest_routes(&self) -> Result<Vec<StoredRoute>, StoreError> {
        let rows = sqlx::query(AssertSqlSafe(format!(
            "SELECT {ROUTE_COLUMNS} FROM routes r \
             WHERE r.version = (SELECT MAX(x.version) FROM routes x WHERE x.route_id = r.route_id) \
             ORDER BY r.route_id"
        )))
        .fetch_all(&self.read)
        .await?;
        rows.iter().map(|r| stored(r, false)).collect()
    }

    /// The newest version number of every route (cheap: for replicas to notice changes).
    pub async fn latest_route_versions(&self) -> Result<Vec<(String, u64)>, StoreError> {
        let rows: Vec<(String, i64)> =
            sqlx::query_as("SELECT route_id, MAX(version) FROM routes GROUP BY route_id")
                .fetch_all(&self.read)
                .await?;
        Ok(rows.into_iter().map(|(id, v)| (id, v as u64)).collect())
    }

    /// Route `id` at `version`, or its newest version.
    pub async fn route(
        &self,
        id: &str,
        version: Option<u64>,
    ) -> Result<Option<StoredRoute>, StoreError> {
        let row = match version {
            Some(v) => {
                sqlx::query(AssertSqlSafe(format!(
                    "SELECT {ROUTE_COLUMNS} FROM routes WHERE route_id = $1 AND version = $2"
                )))
                .bind(id)
                .bind(v as i64)
                .fetch_optional(&self.read)
                .await?
            }
            None => {
                sqlx::query(AssertSqlSafe(format!(
                    "SELECT {ROUTE_COLUMNS} FROM routes WHERE route_id = $1 ORDER BY version DESC LIMIT 1"
                )))
                .bind(id)
                .fetch_optional(&self.read)
                .await?
            }
        };
        row.map(|r| stored(&r, false)).transpose()
    }

    /// Every stored version of route `id`, oldest first (empty: no such route).
    pub async fn route_versions(&self, id: &str) -> Result<Vec<RouteVersionInfo>, StoreError> {
        let rows: Vec<(i64, String, i64, i64, i64)> = sqlx::query_as(
            "SELECT version, source, samples, bytes, created_at_ms FROM routes \
             WHERE route_id = $1 ORDER BY version",
        )
        .bind(id)
        .fetch_all(&self.read)
        .await?;
        rows.into_iter()
            .map(|(version, source, samples, bytes, created_at_ms)| {
                Ok(RouteVersionInfo {
                    version: version as u64,
                    source: RouteSource::parse(&source)?,
                    samples: samples as u64,
                    bytes: bytes as u64,
                    created_at_ms,
                })
            })
            .collect()
    }
}
