//! The running service: its shared [`AppState`], the [`router`], and [`serve`]
//! with graceful shutdown.
//!
//! Start-up never blocks on the PLF model: the listener answers at once,
//! `/readyz` says 503 and plans get 503 `not_ready` until the model has been
//! trained (or loaded) on a blocking thread.

use std::future::Future;
use std::sync::{Arc, OnceLock};
use std::time::Instant;

use axum::extract::{DefaultBodyLimit, MatchedPath, Request, State};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use hess_model::BusModel;
use tokio::net::TcpListener;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::compression::CompressionLayer;

use crate::api;
use crate::config::Config;
use crate::error::ApiError;
use crate::metrics::Metrics;
use crate::planner::Planner;
use crate::predict::{PlfModel, PlfPredictor};
use crate::routes::RouteStore;

/// Everything the handlers share.
pub struct AppState {
    pub config: Config,
    pub routes: RouteStore,
    pub planner: Arc<Planner>,
    pub metrics: Arc<Metrics>,
    predictor: OnceLock<Arc<dyn PlfPredictor>>,
}

impl AppState {
    /// Validates the config, loads the routes and starts the DP pool. The PLF
    /// model is not set yet (see [`AppState::set_predictor`], [`AppState::train_predictor`]).
    pub fn new(config: Config) -> anyhow::Result<Arc<Self>> {
        config.validate()?;
        let metrics = Arc::new(Metrics::new());
        let routes = RouteStore::load(config.routes_dir.as_deref(), config.max_route_samples)?;
        let planner = Arc::new(Planner::new(&config, BusModel::default(), metrics.clone())?);
        Ok(Arc::new(Self {
            config,
            routes,
            planner,
            metrics,
            predictor: OnceLock::new(),
        }))
    }

    /// The PLF model, once ready.
    pub fn predictor(&self) -> Option<Arc<dyn PlfPredictor>> {
        self.predictor.get().cloned()
    }

    /// Installs the PLF model (the first one wins); the service is ready from now on.
    pub fn set_predictor(&self, p: Arc<dyn PlfPredictor>) -> bool {
        self.predictor.set(p).is_ok()
    }

    /// Trains or loads the configured PLF model on a blocking thread and installs it.
    pub async fn train_predictor(self: &Arc<Self>) -> anyhow::Result<()> {
        let config = self.config.clone();
        tracing::info!(kind = ?config.plf_kind, model = ?config.model, "preparing the PLF model");
        let t0 = Instant::now();
        let model = tokio::task::spawn_blocking(move || PlfModel::from_config(&config)).await??;
        tracing::info!(model = %model.name(), seconds = t0.elapsed().as_secs_f64(), "PLF model ready");
        self.set_predictor(Arc::new(model));
        Ok(())
    }
}

/// Counts every matched request by route template, method and status.
async fn track(State(metrics): State<Arc<Metrics>>, req: Request, next: Next) -> Response {
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_owned(), |p| p.as_str().to_owned());
    let method = req.method().as_str().to_owned();
    let resp = next.run(req).await;
    metrics.count_request(&route, &method, resp.status().as_u16());
    resp
}

async fn not_found(req: Request) -> ApiError {
    ApiError::not_found(req.uri().path())
}

/// The last line of defence: a handler that panics answers a JSON 500 instead of dropping the
/// connection, and the process serves on. (No input is meant to reach a panic; the tests
/// prove both.)
fn panic_answer(panic: Box<dyn std::any::Any + Send + 'static>) -> Response {
    let what = panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into());
    tracing::error!(panic = %what, "a request handler panicked");
    ApiError::internal("the request failed inside the service (a bug; it is logged)")
        .into_response()
}

/// The service's router over `state`.
pub fn router(state: Arc<AppState>) -> Router {
    let limit = state.config.body_limit_bytes;
    Router::new()
        .route("/v1/plan", post(api::plan))
        .route("/v1/predict", post(api::predict))
        .route("/v1/routes", get(api::list_routes))
        .route("/v1/routes/{id}", get(api::get_route).put(api::put_route))
        .route("/healthz", get(api::healthz))
        .route("/readyz", get(api::readyz))
        .route("/metrics", get(api::metrics))
        .route_layer(middleware::from_fn_with_state(state.metrics.clone(), track))
        .fallback(not_found)
        .layer(DefaultBodyLimit::max(limit))
        // gzip when the client accepts it (`Accept-Encoding`): a plan shrinks ~3×.
        .layer(CompressionLayer::new())
        .layer(CatchPanicLayer::custom(panic_answer))
        .with_state(state)
}

/// Serves `state` on `listener` until `shutdown` resolves, then stops accepting,
/// lets in-flight requests finish and returns.
pub async fn serve_state(
    state: Arc<AppState>,
    listener: TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    let addr = listener.local_addr()?;
    tracing::info!(%addr, mode = %state.config.planning, "ems-cloud listening");
    axum::serve(listener, router(state))
        .with_graceful_shutdown(shutdown)
        .await?;
    tracing::info!("ems-cloud stopped");
    Ok(())
}

/// Builds the service from `config`, starts preparing the PLF model in the
/// background (`/readyz` is 503 until it is ready) and serves on `listener`
/// until `shutdown` resolves (graceful: in-flight plans finish).
pub async fn serve(
    config: Config,
    listener: TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    let state = AppState::new(config)?;
    let trainer = state.clone();
    tokio::spawn(async move {
        if let Err(e) = trainer.train_predictor().await {
            tracing::error!(error = %format!("{e:#}"), "the PLF model could not be prepared; the service stays unready");
        }
    });
    serve_state(state, listener, shutdown).await
}

/// Resolves on SIGINT (Ctrl-C) or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
    tracing::info!("shutdown signal received: finishing in-flight requests");
}
