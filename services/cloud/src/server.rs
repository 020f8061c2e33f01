//! The running service: its shared [`AppState`], the [`router`] with its layers, and
//! [`serve_state`] — an accept loop with a connection limit, header-read/idle and body
//! timeouts, and a graceful shutdown whose drain is bounded.
//!
//! Start-up never blocks on the PLF model: the listener answers at once, `/readyz` says 503
//! and plans get 503 `not_ready` until the model has been trained (or loaded) on a blocking
//! thread.
//!
//! Layers, outermost first: every response is counted by route template, method and status
//! (unknown paths as `unmatched`); a request id (`x-request-id`, a UUID unless the client
//! sent one) is set, put on the request's log span and returned; a panicking handler
//! answers a JSON 500; any plain-text error of a lower layer (a body limit, a timeout, a
//! method not allowed) is turned into the JSON error body; the whole request has a deadline;
//! the body has its own time and size bounds. Inside, each group of endpoints checks its
//! bearer token ([`crate::auth`]).

use std::future::Future;
use std::net::SocketAddr;
use std::sync::{Arc, RwLock};
use std::time::{Duration, Instant};

use axum::extract::{DefaultBodyLimit, MatchedPath, Request, State};
use axum::http::{header, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post, put};
use axum::Router;
use hyper_util::rt::{TokioIo, TokioTimer};
use tokio::net::TcpListener;
use tokio::sync::{watch, OnceCell, Semaphore};
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::compression::CompressionLayer;
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::timeout::{RequestBodyTimeoutLayer, TimeoutLayer};
use tower_http::trace::{DefaultOnFailure, DefaultOnResponse, TraceLayer};

use crate::api;
use crate::auth::{self, Access, AuthMode};
use crate::config::Config;
use crate::error::{echo, ApiError};
use crate::metrics::Metrics;
use crate::planlog::PlanLog;
use crate::planner::Planner;
use crate::predict::PlfPredictor;
use crate::routes::RouteCatalog;
use crate::vehicles::VehicleCatalog;
use crate::{learning, observations};

/// How often the service looks for routes another replica wrote.
const ROUTE_REFRESH: Duration = Duration::from_secs(10);

/// How often old telemetry is pruned.
const PRUNE_EVERY: Duration = Duration::from_secs(3600);

/// Beyond the plan deadline, how long any request may take before the service gives up on
/// it (a backstop: handlers have their own deadlines).
const REQUEST_BACKSTOP: Duration = Duration::from_secs(5);

/// Everything the handlers share.
pub struct AppState {
    pub config: Config,
    pub store: ems_store::Store,
    pub routes: RouteCatalog,
    pub vehicles: VehicleCatalog,
    pub planner: Arc<Planner>,
    pub metrics: Arc<Metrics>,
    pub plan_log: PlanLog,
    /// The dashboard's live event stream and in-memory views.
    pub events: crate::events::EventHub,
    pub live: Arc<crate::live::Live>,
    predictor: RwLock<Option<Arc<dyn PlfPredictor>>>,
    /// The dataset that describes the days (weather, calendar), loaded once.
    pub(crate) dataset: OnceCell<Arc<plf::Dataset>>,
    /// The vehicle-to-cloud loop: live observations, retraining ([`crate::learning`]).
    pub learning: crate::learning::Learning,
}

impl AppState {
    /// Validates the config, opens the store (migrating it), loads routes and vehicle types
    /// and starts the DP pool and the plan-log writer. The PLF model is not set yet (see
    /// [`AppState::set_predictor`], [`AppState::train_predictor`]).
    pub async fn new(config: Config) -> anyhow::Result<Arc<Self>> {
        config.validate()?;
        let metrics = Arc::new(Metrics::new());
        let store = ems_store::Store::open(&config.database_url, config.store_limits())
            .await
            .map_err(|e| {
                anyhow::anyhow!("opening the store {}: {e}", echo(&config.database_url))
            })?;
        let routes = RouteCatalog::load(
            store.clone(),
            config.routes_dir.as_deref(),
            config.max_route_samples,
        )
        .await?;
        let vehicles = VehicleCatalog::load(store.clone(), config.planner_config()).await?;
        let planner = Arc::new(Planner::new(&config, metrics.clone())?);
        let plan_log = PlanLog::start(store.clone(), config.plan_log_queue, metrics.clone());
        Ok(Arc::new(Self {
            config,
            store,
            routes,
            vehicles,
            planner,
            metrics: metrics.clone(),
            plan_log,
            events: crate::events::EventHub::new(),
            live: crate::live::Live::start(metrics.clone()),
            predictor: RwLock::new(None),
            dataset: OnceCell::new(),
            learning: crate::learning::Learning::default(),
        }))
    }

    /// The PLF model, once ready.
    pub fn predictor(&self) -> Option<Arc<dyn PlfPredictor>> {
        self.predictor
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// Installs the PLF model plans are made with (replacing any earlier one); the service
    /// is ready from now on.
    pub fn set_predictor(&self, p: Arc<dyn PlfPredictor>) {
        *self.predictor.write().unwrap_or_else(|e| e.into_inner()) = Some(p);
    }
}

/// The route template a request matched, carried on the response for the outer counter.
#[derive(Debug, Clone)]
struct RouteLabel(String);

/// Inner layer (matched routes only): notes the matched template on the response.
async fn label(req: Request, next: Next) -> Response {
    let template = req
        .extensions()
        .get::<MatchedPath>()
        .map(|p| p.as_str().to_owned());
    let mut resp = next.run(req).await;
    if let Some(t) = template {
        resp.extensions_mut().insert(RouteLabel(t));
    }
    resp
}

/// Outer layer: counts every response — matched, unknown path, refused by a layer, panicked.
async fn track(State(metrics): State<Arc<Metrics>>, req: Request, next: Next) -> Response {
    let method = req.method().as_str().to_owned();
    let resp = next.run(req).await;
    let route = resp
        .extensions()
        .get::<RouteLabel>()
        .map_or("unmatched", |l| l.0.as_str());
    metrics.count_request(route, &method, resp.status().as_u16());
    resp
}

/// Turns an error answer without a JSON body (a tower layer's or axum's plain text: 405,
/// 408, 413, 504 …) into the service's JSON error body with the same status.
async fn json_errors(req: Request, next: Next) -> Response {
    let resp = next.run(req).await;
    let status = resp.status();
    let is_json = resp
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"));
    if !(status.is_client_error() || status.is_server_error()) || is_json {
        return resp;
    }
    let (code, message) = match status {
        StatusCode::METHOD_NOT_ALLOWED => (
            "method_not_allowed",
            "this endpoint does not take that method",
        ),
        StatusCode::PAYLOAD_TOO_LARGE => (
            "body_too_large",
            "the request body is larger than the service accepts",
        ),
        StatusCode::REQUEST_TIMEOUT => ("request_timeout", "the request was not received in time"),
        StatusCode::GATEWAY_TIMEOUT | StatusCode::SERVICE_UNAVAILABLE => (
            "deadline_exceeded",
            "the request took longer than the service allows",
        ),
        StatusCode::BAD_REQUEST => ("bad_request", "the request could not be read"),
        _ => ("error", "the request failed"),
    };
    let mut json = ApiError::new(status, code, message, None).into_response();
    if let Some(allow) = resp.headers().get(header::ALLOW) {
        json.headers_mut().insert(header::ALLOW, allow.clone());
    }
    json
}

/// A body announced (`Content-Length`) larger than the limit is refused with 413 — but read
/// and dropped first when it is at most as large again, so that the client sees the answer.
/// A server that closes a connection with unread bytes makes its kernel reset it, and the
/// reset can discard the 413 before the client has read it (the "lingering close" of RFC 9112
/// §9.6); the client then sees a broken connection instead of a clear error. Larger bodies
/// are refused without reading (draining them would only invite abuse); the body timeout
/// bounds the drain.
async fn drain_oversized(State(limit): State<usize>, req: Request, next: Next) -> Response {
    let announced = req
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    let limit = limit as u64;
    match announced {
        Some(n) if n > limit && n <= limit.saturating_mul(2) => {
            use futures_util::StreamExt;
            let mut body = req.into_body().into_data_stream();
            while let Some(chunk) = body.next().await {
                if chunk.is_err() {
                    break;
                }
            }
            // Plain 413: `json_errors` gives it the service's JSON body.
            StatusCode::PAYLOAD_TOO_LARGE.into_response()
        }
        _ => next.run(req).await,
    }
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

/// The request's log span: method, path (its first characters) and request id — never a
/// header with credentials.
fn request_span(req: &Request) -> tracing::Span {
    let id = req
        .headers()
        .get("x-request-id")
        .and_then(|v| v.to_str().ok())
        .unwrap_or("-");
    tracing::info_span!(
        "request",
        method = %req.method(),
        path = %echo(req.uri().path()),
        request_id = %echo(id),
    )
}

/// The service's router over `state`, with authentication `auth`.
pub fn router(state: Arc<AppState>, auth: AuthMode) -> Router {
    let config = &state.config;
    let limit = config.body_limit_bytes;
    let group =
        |access: Access| middleware::from_fn_with_state((auth.clone(), access), auth::require);
    let fleet = Router::new()
        .route("/v1/plan", post(api::plan))
        .route("/v1/routes/{id}/plan", post(api::plan_route))
        .route("/v1/predict", post(api::predict))
        .route("/v1/trips", post(api::post_trip))
        .route_layer(group(Access::FLEET));
    let ingest = Router::new()
        .route(
            "/v1/observations/boardings",
            post(observations::post_boardings),
        )
        .route("/v1/observations/weather", post(observations::post_weather))
        .route_layer(group(Access::FLEET));
    let catalogue = Router::new()
        .route("/v1/routes", get(api::list_routes))
        .route("/v1/routes/{id}", get(api::get_route))
        .route("/v1/routes/{id}/versions", get(api::route_versions))
        .route("/v1/vehicle-types", get(api::list_vehicle_types))
        .route("/v1/vehicle-types/{name}", get(api::get_vehicle_type))
        .route_layer(group(Access::CATALOGUE));
    let observe = Router::new()
        .route("/v1/trips", get(api::list_trips))
        .route("/v1/plans", get(api::list_plans))
        .route("/v1/models", get(api::list_models))
        .route("/v1/observations", get(observations::get_counts))
        .route("/metrics", get(api::metrics))
        .route("/v1/fleet", get(crate::fleet::fleet))
        .route("/v1/fleet/{bus_id}", get(crate::fleet::bus))
        .route("/v1/plf-by-hour", get(crate::fleet::plf))
        .route("/v1/service/samples", get(crate::fleet::service))
        .route("/v1/events", get(crate::events::events))
        .route_layer(group(Access::OBSERVE));
    let admin = Router::new()
        .route("/v1/routes/{id}", put(api::put_route))
        .route("/v1/vehicle-types/{name}", put(api::put_vehicle_type))
        .route("/v1/models", post(api::post_model))
        .route("/v1/models/{version}/activate", post(api::activate_model))
        .route("/v1/models/retrain", post(learning::post_retrain))
        .route_layer(group(Access::ADMIN));
    let open = Router::new()
        .route("/healthz", get(api::healthz))
        .route("/readyz", get(api::readyz))
        .route("/", get(crate::dashboard::index))
        .route("/dashboard", get(crate::dashboard::index))
        .route("/dashboard/app.js", get(crate::dashboard::script))
        .route("/dashboard/app.css", get(crate::dashboard::style));
    let request_deadline = Duration::from_millis(config.request_timeout_ms) + REQUEST_BACKSTOP;
    let body_timeout = Duration::from_secs_f64(config.body_timeout_s);
    Router::new()
        .merge(fleet)
        .merge(ingest)
        .merge(catalogue)
        .merge(observe)
        .merge(admin)
        .merge(open)
        .route_layer(middleware::from_fn(label))
        .fallback(not_found)
        .layer(DefaultBodyLimit::max(limit))
        .layer(RequestBodyLimitLayer::new(limit))
        .layer(middleware::from_fn_with_state(limit, drain_oversized))
        .layer(RequestBodyTimeoutLayer::new(body_timeout))
        .layer(TimeoutLayer::with_status_code(
            StatusCode::GATEWAY_TIMEOUT,
            request_deadline,
        ))
        .layer(middleware::from_fn(json_errors))
        // gzip when the client accepts it (`Accept-Encoding`): a plan shrinks ~3×.
        .layer(CompressionLayer::new())
        .layer(CatchPanicLayer::custom(panic_answer))
        .layer(PropagateRequestIdLayer::x_request_id())
        .layer(
            TraceLayer::new_for_http()
                .make_span_with(request_span)
                // One line per answer (status, latency) inside the span with the request id.
                .on_response(DefaultOnResponse::new().level(tracing::Level::INFO))
                // A 5xx (a full queue, /readyz while starting) is the client's to retry: a
                // warning; real faults (a panic, a store failure) log their own error.
                .on_failure(DefaultOnFailure::new().level(tracing::Level::WARN)),
        )
        .layer(SetRequestIdLayer::x_request_id(MakeRequestUuid))
        .layer(middleware::from_fn_with_state(state.metrics.clone(), track))
        .with_state(state)
}

/// Background upkeep while serving: pick up routes and vehicle types other replicas wrote,
/// prune telemetry.
async fn maintain(state: Arc<AppState>) {
    let mut refresh = tokio::time::interval(ROUTE_REFRESH);
    let mut prune = tokio::time::interval(PRUNE_EVERY);
    let retain_ms = i64::from(state.config.retain_days) * 86_400_000;
    loop {
        tokio::select! {
            _ = refresh.tick() => {
                match state.routes.refresh().await {
                    Ok(changed) => {
                        for id in changed {
                            state.planner.cache().invalidate_route(&id);
                            tracing::info!(route = %id, "route changed in the store");
                        }
                    }
                    Err(e) => tracing::warn!(error = %e, "refreshing routes from the store"),
                }
                // A new version of a type has a new cache key: no table needs dropping.
                match state.vehicles.refresh().await {
                    Ok(changed) => {
                        for name in changed {
                            tracing::info!(vehicle_type = %name, "vehicle type changed in the store");
                        }
                    }
                    Err(e) => tracing::warn!(error = %e, "refreshing vehicle types from the store"),
                }
            }
            _ = prune.tick() => {
                match state.store.prune(ems_store::now_ms() - retain_ms).await {
                    Ok(n) => tracing::info!(plans = n.plans, trips = n.trips, old_versions = n.old_versions, "pruned"),
                    Err(e) => tracing::warn!(error = %e, "pruning the store"),
                }
            }
        }
    }
}

/// Serves `state` on `listener` until `shutdown` resolves; then stops accepting, lets
/// in-flight requests finish for at most `shutdown_grace_s`, closes every connection still
/// open (a client that holds a half-sent request cannot stretch the drain), flushes the plan
/// log and returns.
///
/// Refuses to start without tokens on a non-loopback address ([`AuthMode::decide`]).
pub async fn serve_state(
    state: Arc<AppState>,
    listener: TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    let addr = listener.local_addr()?;
    let auth = AuthMode::decide(&state.config.tokens, addr, state.config.insecure_no_auth)?;
    let app = router(state.clone(), auth);
    let config = state.config.clone();
    tracing::info!(%addr, mode = %config.planning, store = ?state.store.backend(), "ems-cloud listening");
    let maintenance = tokio::spawn(maintain(state.clone()));

    let mut http = hyper::server::conn::http1::Builder::new();
    http.timer(TokioTimer::new())
        .header_read_timeout(Duration::from_secs_f64(config.header_read_timeout_s))
        .keep_alive(true);
    let permits = Arc::new(Semaphore::new(config.max_connections));
    let (closing_tx, closing_rx) = watch::channel(false);
    let mut connections = tokio::task::JoinSet::new();
    tokio::pin!(shutdown);
    loop {
        // Reap finished connections so the set holds only open ones.
        while connections.try_join_next().is_some() {}
        let permit = tokio::select! {
            p = permits.clone().acquire_owned() => p?,
            _ = &mut shutdown => break,
        };
        let (stream, peer) = tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok(a) => a,
                Err(e) => {
                    // Out of file descriptors and the like: pause rather than spin.
                    tracing::warn!(error = %e, "accept failed");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
            _ = &mut shutdown => break,
        };
        let _ = stream.set_nodelay(true);
        let service = hyper_util::service::TowerToHyperService::new(app.clone());
        let conn = http.serve_connection(TokioIo::new(stream), service);
        let mut closing = closing_rx.clone();
        connections.spawn(async move {
            let _permit = permit;
            tokio::pin!(conn);
            tokio::select! {
                r = conn.as_mut() => log_connection_end(peer, r),
                // The watch's read guard is dropped inside this block: it must not live
                // across the await below.
                _ = async { drop(closing.wait_for(|c| *c).await) } => {
                    // Finish the request in flight (if any), then close.
                    conn.as_mut().graceful_shutdown();
                    log_connection_end(peer, conn.await);
                }
            }
        });
    }
    drop(listener);
    // Live event streams never finish on their own: end them so they do not hold the drain.
    state.events.close();
    let grace = Duration::from_secs_f64(config.shutdown_grace_s);
    let t0 = Instant::now();
    let _ = closing_tx.send(true);
    let drained = tokio::time::timeout(grace, async {
        while connections.join_next().await.is_some() {}
    })
    .await;
    if drained.is_err() {
        tracing::warn!(
            open = connections.len(),
            grace_s = config.shutdown_grace_s,
            "closing the connections still open after the grace period"
        );
        connections.abort_all();
        while connections.join_next().await.is_some() {}
    }
    maintenance.abort();
    let left = grace
        .saturating_sub(t0.elapsed())
        .max(Duration::from_millis(500));
    state.plan_log.flush(left).await;
    tracing::info!("ems-cloud stopped");
    Ok(())
}

fn log_connection_end(peer: SocketAddr, r: Result<(), hyper::Error>) {
    if let Err(e) = r {
        // Timeouts, resets and clients that vanish mid-request are routine for a server.
        tracing::debug!(%peer, error = %e, "connection ended with an error");
    }
}

/// Builds the service from `config`, starts preparing the PLF model in the background
/// (`/readyz` is 503 until it is ready) and serves on `listener` until `shutdown` resolves.
pub async fn serve(
    config: Config,
    listener: TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    // Refuse a bad auth set-up before the (slower) store and model.
    AuthMode::decide(
        &config.tokens,
        listener.local_addr()?,
        config.insecure_no_auth,
    )?;
    let state = AppState::new(config).await?;
    let trainer = state.clone();
    let training = tokio::spawn(async move {
        if let Err(e) = trainer.train_predictor().await {
            tracing::error!(error = %format!("{e:#}"), "the PLF model could not be prepared; the service stays unready");
        }
    });
    let retraining = tokio::spawn(learning::schedule(state.clone()));
    let result = serve_state(state.clone(), listener, shutdown).await;
    training.abort();
    retraining.abort();
    state.store.close().await;
    result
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
