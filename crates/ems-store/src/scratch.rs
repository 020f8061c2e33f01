//! Scratch databases for test suites (feature `scratch`): a fresh, empty PostgreSQL database
//! per test from the server named by `EMS_TEST_DATABASE_URL`, or a SQLite file in a
//! temporary directory — so the same suite runs against both stores.

use std::sync::atomic::{AtomicU64, Ordering};

use sqlx::{AnyConnection, Connection, Executor};

use crate::StoreError;

/// The variable naming a PostgreSQL database the tests may create databases from
/// (`.ci/run` starts a scratch server and sets it).
pub const TEST_DATABASE_URL_VAR: &str = "EMS_TEST_DATABASE_URL";

static NEXT: AtomicU64 = AtomicU64::new(0);

/// A scratch database: its URL, and what keeps it alive (the SQLite file's directory).
pub struct ScratchDatabase {
    pub url: String,
    _dir: Option<tempfile::TempDir>,
}

impl ScratchDatabase {
    /// A SQLite file in a fresh temporary directory (not created yet: the store creates it).
    pub fn sqlite() -> Self {
        let dir = tempfile::tempdir().expect("a temporary directory");
        let url = format!("sqlite://{}", dir.path().join("ems.db").display());
        Self {
            url,
            _dir: Some(dir),
        }
    }

    /// A new, empty PostgreSQL database on the server of `EMS_TEST_DATABASE_URL`.
    ///
    /// # Panics
    /// When the variable is unset: a PostgreSQL test must fail, not pass, without its server.
    pub async fn postgres() -> Self {
        let base = std::env::var(TEST_DATABASE_URL_VAR).unwrap_or_else(|_| {
            panic!(
                "{TEST_DATABASE_URL_VAR} is not set: it must name a PostgreSQL database whose \
                 user may create databases (.ci/run starts one)"
            )
        });
        Self::postgres_from(&base)
            .await
            .unwrap_or_else(|e| panic!("creating a scratch database on {base}: {e}"))
    }

    async fn postgres_from(base: &str) -> Result<Self, StoreError> {
        sqlx::any::install_default_drivers();
        let name = format!(
            "ems_t_{}_{}_{}",
            std::process::id(),
            crate::now_ms(),
            NEXT.fetch_add(1, Ordering::Relaxed)
        );
        let mut conn = AnyConnection::connect(base).await?;
        conn.execute(sqlx::AssertSqlSafe(format!("CREATE DATABASE {name}")))
            .await?;
        conn.close().await?;
        // Replace the path (the database name) of the URL, keeping any query.
        let (head, query) = base.split_once('?').unwrap_or((base, ""));
        let (server, _) = head.rsplit_once('/').ok_or_else(|| {
            StoreError::BadUrl("EMS_TEST_DATABASE_URL has no /DATABASE part".into())
        })?;
        let url = if query.is_empty() {
            format!("{server}/{name}")
        } else {
            format!("{server}/{name}?{query}")
        };
        Ok(Self { url, _dir: None })
    }
}
