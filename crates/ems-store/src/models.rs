//! PLF models: saved predictors (plf JSON, validated by the caller) with their training range
//! and validation metrics, numbered 1, 2, … in registration order, and which one is active.
//! Registering a predictor identical to a stored one (same SHA-256) returns that version: a
//! service that retrains the same deterministic model at every start keeps its model version,
//! so plans and cached tables stay comparable across restarts.

use sha2::{Digest, Sha256};

use sqlx::AssertSqlSafe;

use crate::{Store, StoreError};

/// How often a write is retried after a concurrent writer took its version number
/// (each round lets at least one contender through, so this bounds writers, not time).
const VERSION_RACE_RETRIES: usize = 64;

/// A model to register.
#[derive(Debug, Clone, PartialEq)]
pub struct NewModel {
    /// Human-readable name, e.g. `line 11 Gbdt trained on synthetic to 2014-10-31`.
    pub name: String,
    /// Learner, e.g. `gbdt`.
    pub kind: String,
    /// Bus line it predicts.
    pub line: u32,
    /// First and last training dates, `YYYY-MM-DD`.
    pub trained_from: String,
    pub trained_to: String,
    /// Validation figures, a JSON object.
    pub metrics: serde_json::Value,
    /// The saved predictor, JSON.
    pub predictor: String,
}

/// A registered model's facts (without the predictor).
#[derive(Debug, Clone, PartialEq)]
pub struct ModelInfo {
    pub version: u64,
    pub name: String,
    pub kind: String,
    pub line: u32,
    pub trained_from: String,
    pub trained_to: String,
    pub metrics: serde_json::Value,
    pub created_at_ms: i64,
    pub active: bool,
    /// True when this call registered it (false: an identical model was stored).
    pub written: bool,
}

/// A registered model with its predictor.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredModel {
    pub info: ModelInfo,
    pub predictor: String,
}

fn sha256_hex(text: &str) -> String {
    Sha256::digest(text.as_bytes())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

type InfoRow = (i64, String, String, i64, String, String, String, i64, i64);

const INFO_COLUMNS: &str = "m.version, m.name, m.kind, m.line, m.trained_from, m.trained_to, \
     m.metrics, m.created_at_ms, CASE WHEN a.version IS NULL THEN 0 ELSE 1 END";

fn info(row: InfoRow) -> Result<ModelInfo, StoreError> {
    let (version, name, kind, line, trained_from, trained_to, metrics, created_at_ms, active) = row;
    Ok(ModelInfo {
        version: version as u64,
        name,
        kind,
        line: line as u32,
        trained_from,
        trained_to,
        metrics: crate::error::from_json("model metrics", &metrics)?,
        created_at_ms,
        active: active != 0,
        written: false,
    })
}

impl Store {
    /// Registers `model` (or finds the identical stored one); with `activate` it becomes the
    /// active model in the same transaction.
    pub async fn register_model(
        &self,
        model: &NewModel,
        activate: bool,
        at_ms: i64,
    ) -> Result<ModelInfo, StoreError> {
        let sha = sha256_hex(&model.predictor);
        let mut attempt = 0;
        loop {
            match self.try_register(model, &sha, activate, at_ms).await {
                Err(e) if e.is_unique_violation() && attempt < VERSION_RACE_RETRIES => {
                    attempt += 1;
                    crate::error::race_backoff(attempt).await;
                }
                other => return other,
            }
        }
    }

    async fn try_register(
        &self,
        model: &NewModel,
        sha: &str,
        activate: bool,
        at_ms: i64,
    ) -> Result<ModelInfo, StoreError> {
        let mut tx = self.begin_write().await?;
        let existing: Option<(i64,)> =
            sqlx::query_as("SELECT version FROM plf_models WHERE content_sha256 = $1")
                .bind(sha)
                .fetch_optional(&mut *tx)
                .await?;
        let (version, written) = match existing {
            Some((v,)) => (v, false),
            None => {
                let (next,): (i64,) =
                    sqlx::query_as("SELECT COALESCE(MAX(version), 0) + 1 FROM plf_models")
                        .fetch_one(&mut *tx)
                        .await?;
                sqlx::query(
                    "INSERT INTO plf_models (version, name, kind, line, trained_from, trained_to, \
                     metrics, content_sha256, predictor, created_at_ms) \
                     VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10)",
                )
                .bind(next)
                .bind(&model.name)
                .bind(&model.kind)
                .bind(i64::from(model.line))
                .bind(&model.trained_from)
                .bind(&model.trained_to)
                .bind(model.metrics.to_string())
                .bind(sha)
                .bind(&model.predictor)
                .bind(at_ms)
                .execute(&mut *tx)
                .await?;
                (next, true)
            }
        };
        if activate {
            set_active(&mut tx, version, at_ms).await?;
        }
        tx.commit().await?;
        let mut info = self
            .model_info(version as u64)
            .await?
            .ok_or_else(|| StoreError::NotFound(format!("model version {version}")))?;
        info.written = written;
        Ok(info)
    }

    /// Makes model `version` the active one.
    pub async fn activate_model(&self, version: u64, at_ms: i64) -> Result<ModelInfo, StoreError> {
        let mut tx = self.begin_write().await?;
        let exists: Option<(i64,)> =
            sqlx::query_as("SELECT version FROM plf_models WHERE version = $1")
                .bind(version as i64)
                .fetch_optional(&mut *tx)
                .await?;
        if exists.is_none() {
            return Err(StoreError::NotFound(format!(
                "model version {version} is not registered"
            )));
        }
        set_active(&mut tx, version as i64, at_ms).await?;
        tx.commit().await?;
        self.model_info(version)
            .await?
            .ok_or_else(|| StoreError::NotFound(format!("model version {version}")))
    }

    /// The facts of model `version`.
    pub async fn model_info(&self, version: u64) -> Result<Option<ModelInfo>, StoreError> {
        let row: Option<InfoRow> = sqlx::query_as(AssertSqlSafe(format!(
            "SELECT {INFO_COLUMNS} FROM plf_models m LEFT JOIN active_model a ON a.version = m.version \
             WHERE m.version = $1"
        )))
        .bind(version as i64)
        .fetch_optional(&self.read)
        .await?;
        row.map(info).transpose()
    }

    /// Every registered model, oldest first.
    pub async fn models(&self) -> Result<Vec<ModelInfo>, StoreError> {
        let rows: Vec<InfoRow> = sqlx::query_as(AssertSqlSafe(format!(
            "SELECT {INFO_COLUMNS} FROM plf_models m LEFT JOIN active_model a ON a.version = m.version \
             ORDER BY m.version"
        )))
        .fetch_all(&self.read)
        .await?;
        rows.into_iter().map(info).collect()
    }

    /// Model `version` with its predictor.
    pub async fn model(&self, version: u64) -> Result<Option<StoredModel>, StoreError> {
        let Some(info) = self.model_info(version).await? else {
            return Ok(None);
        };
        let (predictor,): (String,) =
            sqlx::query_as("SELECT predictor FROM plf_models WHERE version = $1")
                .bind(version as i64)
                .fetch_one(&self.read)
                .await?;
        Ok(Some(StoredModel { info, predictor }))
    }

    /// The active model, if one is set.
    pub async fn active_model(&self) -> Result<Option<StoredModel>, StoreError> {
        let active: Option<(i64,)> =
            sqlx::query_as("SELECT version FROM active_model WHERE slot = 1")
                .fetch_optional(&self.read)
                .await?;
        match active {
            Some((v,)) => self.model(v as u64).await,
            None => Ok(None),
        }
    }
}

async fn set_active(
    tx: &mut sqlx::Transaction<'_, sqlx::Any>,
    version: i64,
    at_ms: i64,
) -> Result<(), StoreError> {
    sqlx::query(
        "INSERT INTO active_model (slot, version, activated_at_ms) VALUES (1, $1, $2) \
         ON CONFLICT (slot) DO UPDATE SET version = excluded.version, activated_at_ms = excluded.activated_at_ms",
    )
    .bind(version)
    .bind(at_ms)
    .execute(&mut **tx)
    .await?;
    Ok(())
}
