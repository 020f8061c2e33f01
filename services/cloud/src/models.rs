//! The PLF model in use, and the store's registry of models behind it.
//!
//! At start ([`AppState::train_predictor`]): a `--model` file is registered and activated;
//! otherwise, if the store's active model is the one the configuration would train (same
//! name: learner, data and range), it is loaded — a restart neither retrains nor changes the
//! model version — and else the configured learner is trained, validated on a hold-out week,
//! registered and activated. An admin can register a saved predictor (`POST /v1/models`)
//! and activate any registered version (`POST /v1/models/{version}/activate`); the switch
//! takes effect for the next plan (the model version is part of the table-cache key). A model
//! the service retrained from the same data ([`crate::learning`]) is kept across restarts too.

use std::sync::Arc;
use std::time::Instant;

use ems_store::ModelInfo;

use crate::predict::{uploaded_model, PlfModel, TrainingPlan};
use crate::server::AppState;

impl AppState {
    /// The dataset that describes the days (the data directory, or the synthetic history).
    pub(crate) async fn dataset(&self) -> anyhow::Result<Arc<plf::Dataset>> {
        let config = self.config.clone();
        self.dataset
            .get_or_try_init(|| async move {
                let plan = tokio::task::spawn_blocking(move || TrainingPlan::from_config(&config))
                    .await??;
                Ok::<_, anyhow::Error>(Arc::new(plan.data))
            })
            .await
            .cloned()
    }

    pub(crate) fn install(
        &self,
        predictor: plf::Predictor,
        data: Arc<plf::Dataset>,
        info: &ModelInfo,
    ) {
        tracing::info!(version = info.version, model = %info.name, "PLF model in use");
        let shrink = self.nowcast_shrink(&info.metrics);
        self.set_predictor(Arc::new(
            PlfModel::new(predictor, data, info.name.clone(), info.version)
                .with_live(self.learning.live.clone())
                .with_nowcast(shrink),
        ));
    }

    /// Prepares the model plans are made with (see the module doc), installs it and loads
    /// the observations ingested before (the live dataset).
    pub async fn train_predictor(self: &Arc<Self>) -> anyhow::Result<()> {
        self.prepare_predictor().await?;
        self.refresh_live().await?;
        Ok(())
    }

    async fn prepare_predictor(self: &Arc<Self>) -> anyhow::Result<()> {
        let t0 = Instant::now();
        let config = self.config.clone();
        let plan =
            tokio::task::spawn_blocking(move || TrainingPlan::from_config(&config)).await??;
        let data = Arc::new(plan.data.clone());
        let _ = self.dataset.set(data.clone());
        if let Some(path) = self.config.model.clone() {
            let predictor = tokio::task::spawn_blocking(move || PlfModel::load(&path)).await??;
            let name = format!(
                "line {} loaded from {}",
                predictor.line,
                self.config
                    .model
                    .as_deref()
                    .unwrap_or(std::path::Path::new(""))
                    .display()
            );
            let record = uploaded_model(name, &predictor, &plan.first.to_string());
            let info = self
                .store
                .register_model(&record, true, ems_store::now_ms())
                .await?;
            self.install(predictor, data, &info);
            return Ok(());
        }
        if let Some(active) = self.store.active_model().await? {
            // The configured model, or one the service retrained from the same data since (a
            // restart keeps what was learnt).
            let retrained = format!("line {} ", plan.data.line);
            let from_source = format!(" retrained on {} + ", plan.data.source);
            if active.info.name == plan.name
                || (active.info.name.starts_with(&retrained)
                    && active.info.name.contains(&from_source))
            {
                let text = active.predictor;
                let predictor =
                    tokio::task::spawn_blocking(move || plf::Predictor::from_json(&text))
                        .await?
                        .map_err(|e| anyhow::anyhow!("the stored active model: {e}"))?;
                self.install(predictor, data, &active.info);
                return Ok(());
            }
        }
        tracing::info!(model = %plan.name, "training the PLF model");
        let plan = Arc::new(plan);
        let p2 = plan.clone();
        let (predictor, metrics) = tokio::task::spawn_blocking(move || p2.train()).await??;
        let record = plan.new_model(&predictor, &metrics);
        let info = self
            .store
            .register_model(&record, true, ems_store::now_ms())
            .await?;
        tracing::info!(
            seconds = t0.elapsed().as_secs_f64(),
            holdout_rmse_pp = metrics.get("holdout_rmse_pp").copied(),
            "PLF model trained"
        );
        self.install(predictor, data, &info);
        Ok(())
    }

    /// Registers a saved predictor (plf JSON); with `activate` plans use it from now on.
    pub async fn register_predictor(
        &self,
        predictor: plf::Predictor,
        activate: bool,
    ) -> Result<ModelInfo, ems_store::StoreError> {
        let name = format!(
            "line {} uploaded, trained to {}",
            predictor.line, predictor.trained_to
        );
        let record = uploaded_model(name, &predictor, "");
        let info = self
            .store
            .register_model(&record, activate, ems_store::now_ms())
            .await?;
        if activate {
            if let Ok(data) = self.dataset().await {
                self.install(predictor, data, &info);
            }
        }
        Ok(info)
    }

    /// Stored model `version`, its predictor and the dataset to predict on; a 404 naming
    /// `field` (the request's name for the version) when it is not registered.
    pub(crate) async fn stored_model(
        &self,
        version: u64,
        field: &'static str,
    ) -> Result<(ems_store::StoredModel, plf::Predictor, Arc<plf::Dataset>), crate::error::ApiError>
    {
        use crate::error::ApiError;
        let stored = self
            .store
            .model(version)
            .await
            .map_err(|e| ApiError::from_store(e, Some(field)))?
            .ok_or_else(|| {
                ApiError::new(
                    axum::http::StatusCode::NOT_FOUND,
                    "unknown_model",
                    format!("model version {version} is not registered (see GET /v1/models)"),
                    Some(field),
                )
            })?;
        let predictor = plf::Predictor::from_json(&stored.predictor)
            .map_err(|e| ApiError::internal(format!("stored model {version}: {e}")))?;
        let data = self
            .dataset()
            .await
            .map_err(|e| ApiError::internal(format!("the dataset: {e}")))?;
        Ok((stored, predictor, data))
    }

    /// Makes model `version` the one plans are made with.
    pub async fn activate(&self, version: u64) -> Result<ModelInfo, crate::error::ApiError> {
        let (_, predictor, data) = self.stored_model(version, "version").await?;
        let info = self
            .store
            .activate_model(version, ems_store::now_ms())
            .await
            .map_err(|e| crate::error::ApiError::from_store(e, Some("version")))?;
        self.install(predictor, data, &info);
        Ok(info)
    }
}
