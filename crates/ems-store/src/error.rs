//! The store's one error type.

/// What can go wrong in the store. `LimitExceeded`, `Conflict` and `NotFound` are the
/// caller's problem (the service answers them 4xx); the rest are the database's.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The database URL is not one the store can open.
    #[error("database URL {0}")]
    BadUrl(String),
    /// A bound on the store's contents would be passed.
    #[error("{what}: {used} in use, at most {limit} allowed")]
    LimitExceeded {
        what: &'static str,
        used: u64,
        limit: u64,
    },
    /// The write contradicts what is stored (e.g. a trip report re-sent with other content).
    #[error("{0}")]
    Conflict(String),
    /// No such entry.
    #[error("{0}")]
    NotFound(String),
    /// Stored text that does not parse (a bug or a hand-edited database).
    #[error("stored data is corrupt: {0}")]
    Corrupt(String),
    #[error("database: {0}")]
    Database(#[from] sqlx::Error),
    #[error("migrating the database: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
}

impl StoreError {
    /// True for a unique-key violation (a concurrent writer took the version first).
    pub(crate) fn is_unique_violation(&self) -> bool {
        matches!(self, StoreError::Database(sqlx::Error::Database(e)) if e.is_unique_violation())
    }
}

/// Serialises a value the store writes (only plain data: cannot fail).
pub(crate) fn to_json<T: serde::Serialize + ?Sized>(value: &T) -> String {
    serde_json::to_string(value).unwrap_or_else(|_| "null".into())
}

/// Parses stored JSON, calling a failure corruption.
pub(crate) fn from_json<T: serde::de::DeserializeOwned>(
    what: &str,
    text: &str,
) -> Result<T, StoreError> {
    serde_json::from_str(text).map_err(|e| StoreError::Corrupt(format!("{what}: {e}")))
}

/// A short, jittered pause before retrying a write that lost a version race, so contenders
/// do not collide again in lockstep.
pub(crate) async fn race_backoff(attempt: usize) {
    let jitter = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos() % 1_000) as u64;
    let micros = 200 * (attempt.min(10) as u64) + jitter;
    tokio::time::sleep(std::time::Duration::from_micros(micros)).await;
}
