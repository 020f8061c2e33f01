//! `ems-store`: the durable state of the fleet planning service — routes (every version),
//! named vehicle types, PLF models (versioned, one active), the plan log, trip reports and
//! the observations that come back (boardings, weather, bus loads) —
//! in an embedded SQLite file or a shared PostgreSQL server.
//!
//! One code path serves both: queries go through sqlx's `Any` driver with `$N` placeholders
//! (SQLite reads them as numbered parameters), and one directory of versioned migrations
//! (`migrations/`, embedded with `sqlx::migrate!`) uses only SQL both dialects accept, so the
//! two stores cannot drift apart. Values cross the boundary as the types `Any` carries
//! (`i64`, `f64`, `String`): timestamps are milliseconds since the Unix epoch, arrays and
//! parameter sets are JSON text.
//!
//! Durability: every write that the service acknowledges is one transaction that has
//! committed before the call returns. SQLite runs in WAL mode with `synchronous = FULL` (a
//! commit is on disk, not only in the OS cache, when it returns: a `kill -9` or a power cut
//! after the answer loses nothing) and one writer connection, so writers queue in the pool
//! instead of failing on a busy database; readers use their own connections and never block
//! the writer. PostgreSQL commits are durable by default.
//!
//! The store knows nothing of HTTP or of the planning types: routes are arrays of numbers,
//! vehicle types and models are JSON text validated by the caller, and every timestamp is
//! passed in (so tests can use logical time).

mod error;
mod models;
mod observations;
mod routes;
#[cfg(feature = "scratch")]
pub mod scratch;
mod telemetry;
mod vehicles;

use std::path::Path;
use std::str::FromStr;
use std::time::Duration;

use sqlx::any::{AnyConnectOptions, AnyPoolOptions};
use sqlx::{AnyPool, Executor};

pub use error::StoreError;
pub use models::{ModelInfo, NewModel, StoredModel};
pub use observations::{BoardingObservation, BusLoad, IngestCounts, WeatherObservation};
pub use routes::{RouteProfile, RouteSource, RouteVersionInfo, StoredRoute};
pub use telemetry::{
    PlanLogEntry, PruneCounts, RecordQuery, TripInsert, TripProgressRecord, TripRecord,
};
pub use vehicles::StoredVehicleType;

/// The embedded store when no URL is given (relative to the working directory).
pub const DEFAULT_DATABASE_URL: &str = "sqlite://ems-state/ems.db";

/// Every SQLite connection's settings. WAL: readers never block the writer; `synchronous =
/// FULL`: a commit is on disk when it returns (`journal_mode` persists in the file); a lock
/// is waited for up to 30 s — only writers take write locks, and a store has one writer
/// connection, so this covers a second process, not the service's own queue.
const SQLITE_PRAGMAS: &str = "PRAGMA journal_mode = WAL; PRAGMA synchronous = FULL; \
     PRAGMA busy_timeout = 30000; PRAGMA foreign_keys = ON;";

/// Which database a store runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    Sqlite,
    Postgres,
}

impl Backend {
    /// The backend a URL names: `sqlite:…` or `postgres:…`/`postgresql:…`.
    pub fn of_url(url: &str) -> Result<Self, StoreError> {
        let scheme = url.split(':').next().unwrap_or_default();
        match scheme {
            "sqlite" => Ok(Backend::Sqlite),
            "postgres" | "postgresql" => Ok(Backend::Postgres),
            _ => Err(StoreError::BadUrl(format!(
                "`{}`: expected sqlite://PATH or postgres://USER@HOST/DB",
                preview(url)
            ))),
        }
    }
}

/// Bounds on what the store holds, counted over the newest version of each entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Most routes (distinct ids).
    pub max_routes: u64,
    /// Most bytes of route profiles (newest versions) in all.
    pub max_route_bytes: u64,
    /// Most vehicle types (distinct names).
    pub max_vehicle_types: u64,
    /// Most bytes of vehicle-type parameters (newest versions) in all.
    pub max_vehicle_type_bytes: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_routes: 1_000,
            max_route_bytes: 256 * 1024 * 1024,
            max_vehicle_types: 100,
            max_vehicle_type_bytes: 4 * 1024 * 1024,
        }
    }
}

/// The store: a connection pool (two for SQLite: readers and the one writer) and its limits.
#[derive(Debug, Clone)]
pub struct Store {
    read: AnyPool,
    write: AnyPool,
    backend: Backend,
    limits: Limits,
}

/// The first characters of a user-supplied string, for messages (never the whole input).
pub(crate) fn preview(text: &str) -> String {
    const MAX: usize = 64;
    if text.chars().count() <= MAX {
        text.to_owned()
    } else {
        let mut s: String = text.chars().take(MAX).collect();
        s.push('…');
        s
    }
}

/// Milliseconds since the Unix epoch now (the service's clock; tests pass their own times).
pub fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as i64)
}

impl Store {
    /// Opens (and for SQLite creates, with its directory) the database at `url` and applies
    /// every pending migration.
    pub async fn open(url: &str, limits: Limits) -> Result<Self, StoreError> {
        sqlx::any::install_default_drivers();
        let backend = Backend::of_url(url)?;
        let url = match backend {
            Backend::Sqlite => sqlite_url(url)?,
            Backend::Postgres => url.to_owned(),
        };
        let options = AnyConnectOptions::from_str(&url)
            .map_err(|e| StoreError::BadUrl(format!("`{}`: {e}", preview(&url))))?;
        let (read, write) = match backend {
            Backend::Sqlite => {
                let pool = |n: u32| {
                    AnyPoolOptions::new()
                        .max_connections(n)
                        .acquire_timeout(Duration::from_secs(60))
                        .after_connect(|conn, _| {
                            Box::pin(async move {
                                conn.execute(SQLITE_PRAGMAS).await?;
                                Ok(())
                            })
                        })
                };
                let write = pool(1).connect_with(options.clone()).await?;
                let read = pool(4).connect_with(options).await?;
                (read, write)
            }
            Backend::Postgres => {
                let pool = AnyPoolOptions::new()
                    .max_connections(8)
                    .acquire_timeout(Duration::from_secs(30))
                    .connect_with(options)
                    .await?;
                (pool.clone(), pool)
            }
        };
        MIGRATOR.run(&write).await?;
        tracing::info!(backend = ?backend, "store open, migrations applied");
        Ok(Self {
            read,
            write,
            backend,
            limits,
        })
    }

    /// The backend in use.
    pub fn backend(&self) -> Backend {
        self.backend
    }

    /// The bounds in force.
    pub fn limits(&self) -> Limits {
        self.limits
    }

    /// Versions of the migrations applied to the database, in order.
    pub async fn applied_migrations(&self) -> Result<Vec<i64>, StoreError> {
        let rows: Vec<(i64,)> =
            sqlx::query_as("SELECT version FROM _sqlx_migrations ORDER BY version")
                .fetch_all(&self.read)
                .await?;
        Ok(rows.into_iter().map(|(v,)| v).collect())
    }

    /// True when the database answers.
    pub async fn ping(&self) -> bool {
        sqlx::query("SELECT 1").execute(&self.read).await.is_ok()
    }

    /// A write transaction. SQLite's starts `IMMEDIATE` (it takes the write lock at once, so a
    /// second process waits in the busy handler instead of failing when its read snapshot
    /// goes stale on upgrade); PostgreSQL's is a plain `BEGIN`.
    pub(crate) async fn begin_write(
        &self,
    ) -> Result<sqlx::Transaction<'static, sqlx::Any>, StoreError> {
        Ok(match self.backend {
            Backend::Sqlite => self.write.begin_with("BEGIN IMMEDIATE").await?,
            Backend::Postgres => self.write.begin().await?,
        })
    }

    /// Closes every connection (pending writes have committed: each call awaits its commit).
    pub async fn close(&self) {
        self.write.close().await;
        self.read.close().await;
    }
}

/// The embedded migrations (`crates/ems-store/migrations`).
static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("./migrations");

/// `sqlite://PATH[?…]` with the file's directory created and `mode=rwc` (create if missing)
/// unless the URL sets a mode.
fn sqlite_url(url: &str) -> Result<String, StoreError> {
    let rest = url
        .strip_prefix("sqlite://")
        .or_else(|| url.strip_prefix("sqlite:"))
        .unwrap_or_default();
    let (path, query) = rest.split_once('?').unwrap_or((rest, ""));
    if path.is_empty() {
        return Err(StoreError::BadUrl(format!(
            "`{}`: no file path (e.g. sqlite://ems-state/ems.db)",
            preview(url)
        )));
    }
    if path != ":memory:" {
        if let Some(dir) = Path::new(path)
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
        {
            std::fs::create_dir_all(dir)
                .map_err(|e| StoreError::BadUrl(format!("creating {}: {e}", dir.display())))?;
        }
    }
    let query = if query.split('&').any(|kv| kv.starts_with("mode=")) {
        query.to_owned()
    } else if query.is_empty() {
        "mode=rwc".to_owned()
    } else {
        format!("{query}&mode=rwc")
    };
    Ok(format!("sqlite://{path}?{query}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_name_their_backend() {
        assert_eq!(Backend::of_url("sqlite://x.db").unwrap(), Backend::Sqlite);
        assert_eq!(
            Backend::of_url("postgres://u@h/db").unwrap(),
            Backend::Postgres
        );
        let e = Backend::of_url(&format!("mysql://{}", "x".repeat(500))).unwrap_err();
        assert!(e.to_string().len() < 200, "{e}");
    }

    #[test]
    fn sqlite_urls_create_their_file_unless_told_otherwise() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a/b/ems.db");
        let url = sqlite_url(&format!("sqlite://{}", path.display())).unwrap();
        assert!(url.ends_with("?mode=rwc"), "{url}");
        assert!(path.parent().unwrap().is_dir());
        let url = sqlite_url(&format!("sqlite://{}?mode=ro", path.display())).unwrap();
        assert!(url.ends_with("?mode=ro"), "{url}");
        assert!(sqlite_url("sqlite://").is_err());
    }

    #[test]
    fn previews_are_short() {
        assert_eq!(preview("abc"), "abc");
        let p = preview(&"é".repeat(1000));
        assert_eq!(p.chars().count(), 65);
    }
}
