//! The HTTP handlers of `/v1`, `/healthz`, `/readyz` and `/metrics`, with the
//! validation of every input, and the OpenAPI document generated from them.

use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use chrono::{DateTime, FixedOffset};
use ems_api::{
    ErrorBody, Health, PlanRequest, PlanResponse, PlfPrediction, PlfSource, PredictRequest,
    PredictResponse, RouteDetail, RouteList, RouteSummary, RouteUpload, DEADLINE_HEADER,
};
use hess_model::{CycleError, DriveCycle};

use crate::error::{parse_json, ApiError, ApiJson};
use crate::planner::PlanJob;
use crate::routes::valid_route_id;
use crate::server::AppState;
use ems_plan::BusState;

/// Highest accepted route speed, m/s (180 km/h: far above any bus, far below overflow).
pub const MAX_ROUTE_SPEED_MPS: f64 = 50.0;

/// Most times in one `POST /v1/predict`.
pub const MAX_PREDICT_TIMES: usize = 1000;

type AppResult<T> = Result<T, ApiError>;

fn finite_in(field: &str, x: f64, lo: f64, hi: f64) -> AppResult<f64> {
    if x.is_finite() && x >= lo && x <= hi {
        Ok(x)
    } else {
        Err(ApiError::out_of_range(
            field,
            format!("{field} = {x}: must be a finite number in [{lo}, {hi}]"),
        ))
    }
}

fn parse_time(field: &str, text: &str) -> AppResult<DateTime<FixedOffset>> {
    DateTime::parse_from_rfc3339(text).map_err(|e| {
        ApiError::invalid(field, format!("{field} `{text}` is not an RFC 3339 time with offset ({e}); e.g. 2014-11-03T08:00:00+08:00"))
    })
}

fn check_bus_id(id: &str) -> AppResult<()> {
    if ems_api::valid_bus_id(id) {
        Ok(())
    } else {
        Err(ApiError::invalid(
            "bus_id",
            "bus_id must be 1..=64 printable characters",
        ))
    }
}

impl AppState {
    /// Checks every field of a plan request and resolves the route and the PLF.
    fn plan_job(&self, req: &PlanRequest, deadline: Instant) -> AppResult<PlanJob> {
        check_bus_id(&req.bus_id)?;
        let soc_bat = finite_in("soc_bat", req.soc_bat, 0.0, 1.0)?;
        let (lo, hi) = self.planner.soc_sc_range();
        let soc_sc = finite_in("soc_sc", req.soc_sc, lo, hi)?;
        let soh = finite_in("soh", req.soh, 0.0, 1.0)?;
        let soc_sc_target = req
            .soc_sc_target
            .map(|t| finite_in("soc_sc_target", t, lo, hi))
            .transpose()?;
        let observed = req
            .observed_plf
            .map(|p| finite_in("observed_plf", p, 0.0, 1.0))
            .transpose()?;
        let trip_start = parse_time("trip_start", &req.trip_start)?;
        let route = self
            .routes
            .get(&req.route_id)
            .ok_or_else(|| ApiError::unknown_route(Some("route_id"), &req.route_id))?;
        let steps = route.cycle.steps();
        if !(req.position_s.is_finite() && req.position_s >= 0.0 && req.position_s < steps as f64) {
            return Err(ApiError::out_of_range(
                "position_s",
                format!(
                    "position_s = {}: must be inside the trip, 0 <= position < {steps} s",
                    req.position_s
                ),
            ));
        }
        let predictor = self.predictor().ok_or_else(ApiError::not_ready)?;
        let predicted = predictor
            .predict(&route.id, trip_start.naive_local())
            .map_err(|e| {
                ApiError::invalid(
                    "trip_start",
                    format!("cannot predict the PLF at {}: {e}", req.trip_start),
                )
            })?;
        let (plf, plf_source) = match observed {
            Some(p) => (p, PlfSource::Observed),
            None => (predicted, PlfSource::Predicted),
        };
        Ok(PlanJob {
            bus_id: req.bus_id.clone(),
            route,
            start_step: req.position_s.floor() as usize,
            state: BusState {
                soc_bat,
                soc_sc,
                soh,
            },
            soc_sc_target: soc_sc_target.unwrap_or(self.config.soc_sc_target),
            plf,
            predicted_plf: predicted,
            plf_source,
            plf_model: predictor.name().to_owned(),
            model_version: predictor.version(),
            full_horizon: req.full_horizon,
            deadline,
        })
    }
}

/// Plan the next horizon for one bus.
#[utoipa::path(post, path = "/v1/plan", request_body = PlanRequest,
    params(("x-request-deadline-ms" = Option<u64>, Header,
        description = "How long the client waits, ms (default and ceiling: the service's request timeout)")),
    responses(
        (status = 200, description = "Reference profiles and rule", body = PlanResponse),
        (status = 400, description = "Malformed JSON or x-request-deadline-ms", body = ErrorBody),
        (status = 404, description = "Unknown route", body = ErrorBody),
        (status = 413, description = "Body too large", body = ErrorBody),
        (status = 422, description = "A field is out of range or invalid", body = ErrorBody),
        (status = 503, description = "The solve would finish after the deadline, the queue is full or the model is not ready; see Retry-After", body = ErrorBody),
        (status = 504, description = "Deadline passed", body = ErrorBody),
    ))]
pub async fn plan(
    State(s): State<Arc<AppState>>,
    headers: HeaderMap,
    ApiJson(req): ApiJson<PlanRequest>,
) -> AppResult<Json<PlanResponse>> {
    let t0 = Instant::now();
    // The client's own deadline, never past the service's request timeout.
    let ms = deadline_ms(&headers)?
        .unwrap_or(s.config.request_timeout_ms)
        .min(s.config.request_timeout_ms);
    let job = s.plan_job(&req, t0 + Duration::from_millis(ms))?;
    let resp = tokio::time::timeout(Duration::from_millis(ms), s.planner.plan(job))
        .await
        .map_err(|_| ApiError::deadline(ms))??;
    s.metrics.plan_latency_s.observe(t0.elapsed().as_secs_f64());
    Ok(Json(resp))
}

/// The client's deadline from [`DEADLINE_HEADER`], ms: a whole number ≥ 1.
fn deadline_ms(headers: &HeaderMap) -> AppResult<Option<u64>> {
    let Some(value) = headers.get(DEADLINE_HEADER) else {
        return Ok(None);
    };
    let bad = || ApiError::bad_header(DEADLINE_HEADER, "expected a whole number of ms >= 1");
    let ms: u64 = value
        .to_str()
        .map_err(|_| bad())?
        .trim()
        .parse()
        .map_err(|_| bad())?;
    if ms == 0 {
        return Err(bad());
    }
    Ok(Some(ms))
}

/// Predict the PLF of a route at some times.
#[utoipa::path(post, path = "/v1/predict", request_body = PredictRequest,
    responses(
        (status = 200, description = "One PLF per time", body = PredictResponse),
        (status = 404, description = "Unknown route", body = ErrorBody),
        (status = 422, description = "A time is invalid", body = ErrorBody),
        (status = 503, description = "Model not ready", body = ErrorBody),
    ))]
pub async fn predict(
    State(s): State<Arc<AppState>>,
    ApiJson(req): ApiJson<PredictRequest>,
) -> AppResult<Json<PredictResponse>> {
    if req.times.is_empty() || req.times.len() > MAX_PREDICT_TIMES {
        return Err(ApiError::invalid(
            "times",
            format!(
                "{} times given: 1..={MAX_PREDICT_TIMES} expected",
                req.times.len()
            ),
        ));
    }
    let route = s
        .routes
        .get(&req.route_id)
        .ok_or_else(|| ApiError::unknown_route(Some("route_id"), &req.route_id))?;
    let times = req
        .times
        .iter()
        .enumerate()
        .map(|(i, t)| parse_time(&format!("times[{i}]"), t))
        .collect::<AppResult<Vec<_>>>()?;
    let predictor = s.predictor().ok_or_else(ApiError::not_ready)?;
    let mut predictions = Vec::with_capacity(times.len());
    for (i, (text, t)) in req.times.iter().zip(&times).enumerate() {
        let plf = predictor.predict(&route.id, t.naive_local()).map_err(|e| {
            ApiError::invalid(
                &format!("times[{i}]"),
                format!("cannot predict at {text}: {e}"),
            )
        })?;
        predictions.push(PlfPrediction {
            time: text.clone(),
            plf,
        });
    }
    Ok(Json(PredictResponse {
        route_id: route.id.clone(),
        model: predictor.name().to_owned(),
        predictions,
    }))
}

/// List the known routes.
#[utoipa::path(get, path = "/v1/routes", responses((status = 200, description = "Every route", body = RouteList)))]
pub async fn list_routes(State(s): State<Arc<AppState>>) -> Json<RouteList> {
    Json(RouteList {
        routes: s.routes.list().iter().map(|r| r.summary()).collect(),
    })
}

/// One route with its speed profile.
#[utoipa::path(get, path = "/v1/routes/{id}", params(("id" = String, Path, description = "Route id")),
    responses(
        (status = 200, description = "The route", body = RouteDetail),
        (status = 404, description = "Unknown route", body = ErrorBody),
    ))]
pub async fn get_route(
    State(s): State<Arc<AppState>>,
    Path(id): Path<String>,
) -> AppResult<Json<RouteDetail>> {
    let route = s
        .routes
        .get(&id)
        .ok_or_else(|| ApiError::unknown_route(Some("id"), &id))?;
    Ok(Json(RouteDetail {
        summary: route.summary(),
        speed_mps: route.cycle.speed_mps().to_vec(),
        grade_rad: route.cycle.grade_rad().to_vec(),
    }))
}

fn cycle_error(e: CycleError) -> ApiError {
    let field = match &e {
        CycleError::BadParameter { field, .. } => field,
        CycleError::MissingColumn { .. } | CycleError::BadLine { .. } | CycleError::Io { .. } => {
            "body"
        }
        CycleError::TooFewRows { .. } => "speed_mps",
    };
    ApiError::invalid(field, e.to_string())
}

/// Create or replace a route from JSON `{"speed_mps": [...], "grade_rad": [...]}`
/// or CSV text (`Content-Type: text/csv`, columns `time_s,speed_mps[,grade_rad]`).
/// Cached value tables of the route are dropped.
#[utoipa::path(put, path = "/v1/routes/{id}", params(("id" = String, Path, description = "Route id: 1-64 of [A-Za-z0-9._-]")),
    request_body(content = RouteUpload, description = "JSON speed profile, or CSV text with Content-Type text/csv"),
    responses(
        (status = 200, description = "The stored route", body = RouteSummary),
        (status = 400, description = "Malformed body", body = ErrorBody),
        (status = 413, description = "Body too large", body = ErrorBody),
        (status = 422, description = "Invalid profile", body = ErrorBody),
    ))]
pub async fn put_route(
    State(s): State<Arc<AppState>>,
    Path(id): Path<String>,
    headers: HeaderMap,
    body: Result<Bytes, axum::extract::rejection::BytesRejection>,
) -> AppResult<Json<RouteSummary>> {
    let body = body.map_err(ApiError::from_bytes_rejection)?;
    if !valid_route_id(&id) {
        return Err(ApiError::invalid(
            "id",
            "a route id is 1-64 characters of [A-Za-z0-9._-], not starting with `.`",
        ));
    }
    let content_type = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("application/json");
    let cycle = if content_type.starts_with("text/csv") || content_type.starts_with("text/plain") {
        let text = std::str::from_utf8(&body)
            .map_err(|_| ApiError::invalid("body", "CSV body is not UTF-8"))?;
        DriveCycle::parse_csv(id.clone(), text).map_err(cycle_error)?
    } else if content_type.starts_with("application/json") {
        let upload: RouteUpload = parse_json(&body)?;
        if upload.speed_mps.len() > s.config.max_route_samples {
            return Err(ApiError::invalid(
                "speed_mps",
                format!(
                    "{} samples: at most {} allowed",
                    upload.speed_mps.len(),
                    s.config.max_route_samples
                ),
            ));
        }
        let n = upload.speed_mps.len();
        DriveCycle::new(
            id.clone(),
            upload.speed_mps,
            upload.grade_rad.unwrap_or_else(|| vec![0.0; n]),
        )
        .map_err(cycle_error)?
    } else {
        return Err(ApiError::bad_body(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_media_type",
            format!("Content-Type `{content_type}`: use application/json or text/csv"),
            None,
        ));
    };
    if cycle.speed_mps().len() > s.config.max_route_samples {
        return Err(ApiError::invalid(
            "speed_mps",
            format!(
                "{} samples: at most {} allowed",
                cycle.speed_mps().len(),
                s.config.max_route_samples
            ),
        ));
    }
    if let Some((k, v)) = cycle
        .speed_mps()
        .iter()
        .enumerate()
        .find(|(_, v)| **v > MAX_ROUTE_SPEED_MPS)
    {
        return Err(ApiError::out_of_range(
            "speed_mps",
            format!("sample {k} is {v} m/s: at most {MAX_ROUTE_SPEED_MPS} m/s allowed"),
        ));
    }
    let route = s.routes.put(&id, cycle);
    s.planner.cache().invalidate_route(&id);
    tracing::info!(route = %id, version = route.version, "route stored");
    Ok(Json(route.summary()))
}

/// Liveness: always 200.
#[utoipa::path(get, path = "/healthz", responses((status = 200, description = "Alive", body = Health)))]
pub async fn healthz() -> Json<Health> {
    Json(Health {
        status: "ok".into(),
        model: None,
    })
}

/// Readiness: 503 until the PLF model is trained or loaded.
#[utoipa::path(get, path = "/readyz", responses(
    (status = 200, description = "Ready", body = Health),
    (status = 503, description = "Still starting", body = Health)))]
pub async fn readyz(State(s): State<Arc<AppState>>) -> Response {
    match s.predictor() {
        Some(p) => Json(Health {
            status: "ok".into(),
            model: Some(p.name().to_owned()),
        })
        .into_response(),
        None => (
            StatusCode::SERVICE_UNAVAILABLE,
            Json(Health {
                status: "starting".into(),
                model: None,
            }),
        )
            .into_response(),
    }
}

/// Prometheus metrics (OpenMetrics text).
#[utoipa::path(get, path = "/metrics", responses((status = 200, description = "OpenMetrics text", content_type = "application/openmetrics-text", body = String)))]
pub async fn metrics(State(s): State<Arc<AppState>>) -> Response {
    (
        [(
            header::CONTENT_TYPE,
            "application/openmetrics-text; version=1.0.0; charset=utf-8",
        )],
        s.metrics.encode(),
    )
        .into_response()
}

/// The OpenAPI document of the service, generated from the handlers and the `ems-api` types.
#[derive(utoipa::OpenApi)]
#[openapi(
    info(
        title = "ems-cloud",
        description = "Cloud planning service of the hybrid-bus energy management strategy: PLF prediction and DP planning."
    ),
    paths(
        plan,
        predict,
        list_routes,
        get_route,
        put_route,
        healthz,
        readyz,
        metrics
    ),
    components(schemas(
        PlanRequest,
        PlanResponse,
        ems_api::PlanRule,
        ems_api::Rule,
        ems_api::SocGuards,
        ems_api::StageCost,
        ems_api::PlanningMode,
        ems_api::RuleSource,
        ems_api::PlfSource,
        ems_api::CostSplit,
        ems_api::SolverInfo,
        PredictRequest,
        PredictResponse,
        PlfPrediction,
        RouteSummary,
        RouteList,
        RouteDetail,
        RouteUpload,
        ErrorBody,
        ems_api::ErrorDetail,
        Health
    ))
)]
pub struct ApiDoc;

/// The OpenAPI document as pretty JSON (what `proto/openapi.json` holds).
pub fn openapi_json() -> String {
    use utoipa::OpenApi;
    let mut text = ApiDoc::openapi().to_pretty_json().unwrap_or_default();
    text.push('\n');
    text
}
