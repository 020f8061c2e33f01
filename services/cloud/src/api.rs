//! The HTTP handlers of `/v1`, `/healthz`, `/readyz` and `/metrics`, with the
//! validation of every input, and the OpenAPI document generated from them.

use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::body::Bytes;
use axum::extract::rejection::QueryRejection;
use axum::extract::{Path, Query, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use chrono::{DateTime, FixedOffset};
use ems_api::{
    ErrorBody, Health, ModelList, ModelSummary, PlanLogList, PlanLogRecord, PlanRequest,
    PlanResponse, PlfPrediction, PlfSource, PredictRequest, PredictResponse, RouteDetail,
    RouteList, RouteSummary, RouteUpload, RouteVersion, RouteVersions, RuleSource, StoredTrip,
    TripAck, TripList, TripProgress, TripReport, VehicleTypeDetail, VehicleTypeList,
    VehicleTypeSummary, DEADLINE_HEADER,
};
use ems_store::{PlanLogEntry, RouteSource, TripInsert, TripProgressRecord, TripRecord};
use hess_model::{CycleError, DriveCycle, HessParams};
use serde::Deserialize;

use crate::error::{echo, parse_json, ApiError, ApiJson};
use crate::planner::PlanJob;
use crate::routes::valid_route_id;
use crate::server::AppState;
use crate::vehicles::{VehicleError, VehicleType};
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
        ApiError::invalid(
            field,
            format!(
                "{field} `{}` is not an RFC 3339 time with offset ({e}); e.g. 2014-11-03T08:00:00+08:00",
                echo(text)
            ),
        )
    })
}

/// A stored time (ms since the epoch) on the wire: RFC 3339, UTC, milliseconds.
fn rfc3339_ms(ms: i64) -> String {
    chrono::DateTime::<chrono::Utc>::from_timestamp_millis(ms)
        .unwrap_or_default()
        .to_rfc3339_opts(chrono::SecondsFormat::Millis, true)
}

/// Most entries one list request returns.
pub const MAX_LIST_LIMIT: u32 = 1000;

/// `?bus_id=&since=&limit=` of the list endpoints.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ListQuery {
    /// Only this bus.
    pub bus_id: Option<String>,
    /// Only entries at or after this time, RFC 3339 with offset.
    pub since: Option<String>,
    /// Most entries (1..=1000, default 100), newest first.
    pub limit: Option<u32>,
}

impl ListQuery {
    fn resolve(
        q: Result<Query<ListQuery>, QueryRejection>,
    ) -> AppResult<(Option<String>, Option<i64>, u32)> {
        let Query(q) = q.map_err(|r| {
            ApiError::bad_body(
                StatusCode::BAD_REQUEST,
                "bad_query",
                echo(&r.body_text()),
                None,
            )
        })?;
        let since = q
            .since
            .as_deref()
            .map(|t| parse_time("since", t).map(|t| t.timestamp_millis()))
            .transpose()?;
        let limit = q.limit.unwrap_or(100);
        if !(1..=MAX_LIST_LIMIT).contains(&limit) {
            return Err(ApiError::out_of_range(
                "limit",
                format!("limit = {limit}: must be in 1..={MAX_LIST_LIMIT}"),
            ));
        }
        Ok((q.bus_id, since, limit))
    }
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
    /// The vehicle type a request names (the paper's bus when none).
    fn vehicle_type(&self, name: Option<&str>) -> AppResult<Arc<VehicleType>> {
        let name = name.unwrap_or(ems_api::DEFAULT_VEHICLE_TYPE);
        self.vehicles
            .get(name)
            .ok_or_else(|| ApiError::unknown_vehicle_type(Some("vehicle_type"), name))
    }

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
        let vehicle = self.vehicle_type(req.vehicle_type.as_deref())?;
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
        if let Some(progress) = &req.trip_progress {
            check_trip_progress(progress, req.position_s, route.cycle.dt_s())?;
        }
        let predictor = self.predictor().ok_or_else(ApiError::not_ready)?;
        let (predicted, served_source) = predictor
            .predict_served(&route.id, trip_start.naive_local())
            .map_err(|e| {
                ApiError::invalid(
                    "trip_start",
                    format!("cannot predict the PLF at {}: {e}", echo(&req.trip_start)),
                )
            })?;
        let (plf, plf_source) = match observed {
            Some(p) => {
                let at = trip_start.naive_local()
                    + chrono::Duration::milliseconds((req.position_s * 1e3) as i64);
                self.record_bus_load(&req.bus_id, &route.id, at, p, "poll");
                (p, PlfSource::Observed)
            }
            None => (predicted, served_source),
        };
        Ok(PlanJob {
            bus_id: req.bus_id.clone(),
            route,
            vehicle,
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

/// Checks a poll's `trip_progress` against the position it was sent at (`position_s`, s, on a
/// route of `dt_s` steps): finite counters, none negative, and no more fallback seconds or
/// plans than the trip can have driven (a bus joining a trip under way has driven less than
/// `position_s`; one step of slack covers a position reported between steps).
fn check_trip_progress(p: &TripProgress, position_s: f64, dt_s: f64) -> AppResult<()> {
    let driven_s = position_s + dt_s;
    finite_in("trip_progress.fallback_s", p.fallback_s, 0.0, driven_s)?;
    if !(p.cost_usd.is_finite() && p.cost_usd >= 0.0) {
        return Err(ApiError::out_of_range(
            "trip_progress.cost_usd",
            format!(
                "trip_progress.cost_usd = {}: must be a finite cost >= 0 USD",
                p.cost_usd
            ),
        ));
    }
    // The trip loop offers at most one plan per step.
    let steps = (driven_s / dt_s).floor() as u64;
    for (field, n) in [
        ("trip_progress.rejected_plans", p.rejected_plans),
        ("trip_progress.plans_installed", p.plans_installed),
    ] {
        if n > steps {
            return Err(ApiError::out_of_range(
                field,
                format!(
                    "{field} = {n}: more plans than the {steps} steps driven by position_s = {position_s} (at most one plan per step)"
                ),
            ));
        }
    }
    Ok(())
}

/// Plan the next horizon for one bus. Role: fleet or admin.
#[utoipa::path(post, path = "/v1/plan", request_body = PlanRequest, security(("bearer" = [])),
    params(("x-request-deadline-ms" = Option<u64>, Header,
        description = "How long the client waits, ms (default and ceiling: the service's request timeout)")),
    responses(
        (status = 200, description = "Reference profiles and rule", body = PlanResponse),
        (status = 400, description = "Malformed JSON or x-request-deadline-ms", body = ErrorBody),
        (status = 401, description = "No valid bearer token", body = ErrorBody),
        (status = 403, description = "The token's role may not plan", body = ErrorBody),
        (status = 404, description = "Unknown route or vehicle type", body = ErrorBody),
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
    answer_plan(&s, &headers, req).await
}

/// Plan the next horizon for one bus of the route in the path: `POST /v1/plan` with the
/// route in the request line, so that a load balancer can hash on the path and keep every
/// route's plans (and its value tables) on one replica. The body is a plan request whose
/// `route_id` may be left out; when given it must be the path's. Role: fleet or admin.
#[utoipa::path(post, path = "/v1/routes/{id}/plan", request_body = PlanRequest, security(("bearer" = [])),
    params(
        ("id" = String, Path, description = "The route the bus drives (the body's `route_id`, which may then be left out)"),
        ("x-request-deadline-ms" = Option<u64>, Header,
            description = "How long the client waits, ms (default and ceiling: the service's request timeout)")),
    responses(
        (status = 200, description = "Reference profiles and rule", body = PlanResponse),
        (status = 400, description = "Malformed JSON or x-request-deadline-ms, or a body `route_id` other than the path's", body = ErrorBody),
        (status = 401, description = "No valid bearer token", body = ErrorBody),
        (status = 403, description = "The token's role may not plan", body = ErrorBody),
        (status = 404, description = "Unknown route or vehicle type", body = ErrorBody),
        (status = 413, description = "Body too large", body = ErrorBody),
        (status = 422, description = "A field is out of range or invalid", body = ErrorBody),
        (status = 503, description = "The solve would finish after the deadline, the queue is full or the model is not ready; see Retry-After", body = ErrorBody),
        (status = 504, description = "Deadline passed", body = ErrorBody),
    ))]
pub async fn plan_route(
    State(s): State<Arc<AppState>>,
    Path(id): Path<String>,
    headers: HeaderMap,
    ApiJson(mut body): ApiJson<serde_json::Value>,
) -> AppResult<Json<PlanResponse>> {
    if let Some(fields) = body.as_object_mut() {
        match fields.get("route_id") {
            None | Some(serde_json::Value::Null) => {
                fields.insert("route_id".into(), serde_json::Value::String(id));
            }
            Some(serde_json::Value::String(named)) if *named != id => {
                return Err(ApiError::new(
                    StatusCode::BAD_REQUEST,
                    "route_mismatch",
                    format!(
                        "route_id `{}` in the body is not the route `{}` of the path",
                        echo(named),
                        echo(&id)
                    ),
                    Some("route_id"),
                ));
            }
            // The path's own id, or a value of the wrong type the parser names below.
            Some(_) => {}
        }
    }
    let req: PlanRequest =
        serde_path_to_error::deserialize(body).map_err(ApiError::from_json_error)?;
    answer_plan(&s, &headers, req).await
}

/// What both plan endpoints do with a parsed request.
async fn answer_plan(
    s: &AppState,
    headers: &HeaderMap,
    req: PlanRequest,
) -> AppResult<Json<PlanResponse>> {
    let t0 = Instant::now();
    // The client's own deadline, never past the service's request timeout.
    let ms = deadline_ms(headers)?
        .unwrap_or(s.config.request_timeout_ms)
        .min(s.config.request_timeout_ms);
    let job = s.plan_job(&req, t0 + Duration::from_millis(ms))?;
    let resp = tokio::time::timeout(Duration::from_millis(ms), s.planner.plan(job.clone()))
        .await
        .map_err(|_| ApiError::deadline(ms))
        .and_then(|r| r)
        .inspect_err(|e| {
            if e.status == StatusCode::SERVICE_UNAVAILABLE {
                s.metrics.plan_refusal_s.observe(t0.elapsed().as_secs_f64());
            }
            crate::live::plan_refused(s, &req, e)
        })?;
    let latency_s = t0.elapsed().as_secs_f64();
    s.metrics.plan_latency_s.observe(latency_s);
    s.plan_log
        .record(plan_log_entry(&req, &job, &resp, latency_s));
    crate::live::plan_answered(s, &req, &job, &resp, latency_s);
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

fn snake<T: serde::Serialize>(value: &T) -> String {
    serde_json::to_value(value)
        .ok()
        .and_then(|v| v.as_str().map(str::to_owned))
        .unwrap_or_default()
}

/// The plan log's record of an answered plan.
fn plan_log_entry(
    req: &PlanRequest,
    job: &PlanJob,
    resp: &PlanResponse,
    latency_s: f64,
) -> PlanLogEntry {
    let issued_at_ms = DateTime::parse_from_rfc3339(&resp.issued_at)
        .map_or_else(|_| ems_store::now_ms(), |t| t.timestamp_millis());
    PlanLogEntry {
        plan_id: resp.plan_id.clone(),
        bus_id: job.bus_id.clone(),
        issued_at_ms,
        route_id: job.route.id.clone(),
        route_version: resp.route_version,
        vehicle_type: job.vehicle.name.clone(),
        vehicle_type_version: job.vehicle.version,
        model_version: resp.model_version,
        position_s: resp.start_position_s,
        soc_bat: job.state.soc_bat,
        soc_sc: job.state.soc_sc,
        soh: job.state.soh,
        predicted_plf: resp.predicted_plf,
        plf_used: job.plf,
        plf_source: snake(&resp.plf_source),
        rule_slope: resp.rule.map(|r| r.rule.slope),
        rule_intercept_w: resp.rule.map(|r| r.rule.intercept_w),
        rule_source: snake(&resp.rule_source),
        expected_cost_usd: resp.cost.total_usd,
        latency_ms: latency_s * 1e3,
        trip_start: Some(req.trip_start.clone()),
        trip_progress: req.trip_progress.map(|p| TripProgressRecord {
            fallback_s: p.fallback_s,
            rejected_plans: p.rejected_plans,
            plans_installed: p.plans_installed,
            cost_usd: p.cost_usd,
        }),
    }
}

/// Predict the PLF of a route at some times. Role: fleet or admin.
#[utoipa::path(post, path = "/v1/predict", request_body = PredictRequest, security(("bearer" = [])),
    responses(
        (status = 200, description = "One PLF per time", body = PredictResponse),
        (status = 401, description = "No valid bearer token", body = ErrorBody),
        (status = 403, description = "The token's role may not predict", body = ErrorBody),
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
    let active = s.predictor().ok_or_else(ApiError::not_ready)?;
    // A named version answers plain predictions (for comparisons); the active model serves.
    let (predictor, serve): (Arc<dyn crate::predict::PlfPredictor>, bool) = match req.model_version
    {
        Some(v) if v != active.version() => (s.model_version(v).await?, false),
        Some(_) => (active, false),
        None => (active, true),
    };
    let mut predictions = Vec::with_capacity(times.len());
    for (i, (text, t)) in req.times.iter().zip(&times).enumerate() {
        let at = t.naive_local();
        let answer = if serve {
            predictor.predict_served(&route.id, at)
        } else {
            predictor
                .predict(&route.id, at)
                .map(|p| (p, PlfSource::Predicted))
        };
        let (plf, plf_source) = answer.map_err(|e| {
            ApiError::invalid(
                &format!("times[{i}]"),
                format!("cannot predict at {}: {e}", echo(text)),
            )
        })?;
        predictions.push(PlfPrediction {
            time: text.clone(),
            plf,
            plf_source,
        });
    }
    Ok(Json(PredictResponse {
        route_id: route.id.clone(),
        model: predictor.name().to_owned(),
        model_version: predictor.version(),
        p_ref_passengers_per_hour: predictor.p_ref_passengers_per_hour(),
        predictions,
    }))
}

/// List the known routes (newest version of each). Role: fleet, viewer or admin.
#[utoipa::path(get, path = "/v1/routes", security(("bearer" = [])), responses(
    (status = 200, description = "Every route", body = RouteList),
    (status = 401, description = "No valid bearer token", body = ErrorBody),
    (status = 403, description = "The token's role may not read routes", body = ErrorBody)))]
pub async fn list_routes(State(s): State<Arc<AppState>>) -> Json<RouteList> {
    Json(RouteList {
        routes: s.routes.list().iter().map(|r| r.summary()).collect(),
    })
}

/// One route (its newest version) with its speed profile. Role: fleet, viewer or admin.
#[utoipa::path(get, path = "/v1/routes/{id}", params(("id" = String, Path, description = "Route id")),
    security(("bearer" = [])),
    responses(
        (status = 200, description = "The route", body = RouteDetail),
        (status = 401, description = "No valid bearer token", body = ErrorBody),
        (status = 403, description = "The token's role may not read routes", body = ErrorBody),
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
    // A bad CSV line's reason may quote the line.
    ApiError::invalid(field, crate::error::clip_quoted(&e.to_string()))
}

/// Every stored version of a route. Role: fleet, viewer or admin.
#[utoipa::path(get, path = "/v1/routes/{id}/versions", params(("id" = String, Path, description = "Route id")),
    security(("bearer" = [])),
    responses(
        (status = 200, description = "The route's versions, oldest first", body = RouteVersions),
        (status = 401, description = "No valid bearer token", body = ErrorBody),
        (status = 403, description = "The token's role may not read routes", body = ErrorBody),
        (status = 404, description = "Unknown route", body = ErrorBody),
    ))]
pub async fn route_versions(
    State(s): State<Arc<AppState>>,
    Path(id): Path<String>,
) -> AppResult<Json<RouteVersions>> {
    let versions = s
        .routes
        .versions(&id)
        .await
        .map_err(|e| ApiError::from_store(e, Some("id")))?;
    if versions.is_empty() {
        return Err(ApiError::unknown_route(Some("id"), &id));
    }
    Ok(Json(RouteVersions {
        id,
        versions: versions
            .into_iter()
            .map(|v| RouteVersion {
                version: v.version,
                source: snake(&v.source),
                samples: v.samples,
                created_at: rfc3339_ms(v.created_at_ms),
            })
            .collect(),
    }))
}

/// The request's media type (`type/subtype`, parameters dropped), if it has one.
fn media_type(headers: &HeaderMap) -> Option<mime::Mime> {
    headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<mime::Mime>().ok())
}

fn unsupported_media(expected: &str) -> ApiError {
    ApiError::bad_body(
        StatusCode::UNSUPPORTED_MEDIA_TYPE,
        "unsupported_media_type",
        format!("expected `Content-Type: {expected}`"),
        None,
    )
}

fn body_bytes(body: Result<Bytes, axum::extract::rejection::BytesRejection>) -> AppResult<Bytes> {
    body.map_err(|r| {
        let status = r.status();
        let code = if status == StatusCode::PAYLOAD_TOO_LARGE {
            "body_too_large"
        } else {
            "bad_body"
        };
        ApiError::bad_body(status, code, r.body_text(), None)
    })
}

/// Create or replace a route from JSON `{"speed_mps": [...], "grade_rad": [...]}`
/// (`Content-Type: application/json`) or CSV text (`Content-Type: text/csv`, columns
/// `time_s,speed_mps[,grade_rad]`); any other content type is 415. The version is the stored
/// one when the profile is unchanged, else the next; the route's cached tables are dropped.
/// Acknowledged once durable. Role: admin.
#[utoipa::path(put, path = "/v1/routes/{id}", params(("id" = String, Path, description = "Route id: 1-64 of [A-Za-z0-9._-], not starting with `.`")),
    security(("bearer" = [])),
    request_body(content = RouteUpload, description = "JSON speed profile, or CSV text with Content-Type text/csv"),
    responses(
        (status = 200, description = "The stored route", body = RouteSummary),
        (status = 400, description = "Malformed body", body = ErrorBody),
        (status = 401, description = "No valid bearer token", body = ErrorBody),
        (status = 403, description = "Only admin tokens may write routes", body = ErrorBody),
        (status = 409, description = "The route bounds (number, total size) would be exceeded", body = ErrorBody),
        (status = 413, description = "Body too large", body = ErrorBody),
        (status = 415, description = "Content-Type is neither application/json nor text/csv", body = ErrorBody),
        (status = 422, description = "Invalid profile or route id", body = ErrorBody),
        (status = 503, description = "The store did not answer; retry", body = ErrorBody),
    ))]
pub async fn put_route(
    State(s): State<Arc<AppState>>,
    Path(id): Path<String>,
    headers: HeaderMap,
    body: Result<Bytes, axum::extract::rejection::BytesRejection>,
) -> AppResult<Json<RouteSummary>> {
    if !valid_route_id(&id) {
        return Err(ApiError::invalid(
            "id",
            "a route id is 1-64 characters of [A-Za-z0-9._-], not starting with `.`",
        ));
    }
    let media = media_type(&headers);
    let essence = media.as_ref().map(|m| m.essence_str().to_owned());
    let max = s.config.max_route_samples;
    let cycle = match essence.as_deref() {
        Some("text/csv") => {
            let body = body_bytes(body)?;
            let text = std::str::from_utf8(&body)
                .map_err(|_| ApiError::invalid("body", "CSV body is not UTF-8"))?;
            DriveCycle::parse_csv(id.clone(), text).map_err(cycle_error)?
        }
        Some("application/json") => {
            let body = body_bytes(body)?;
            let upload: RouteUpload = parse_json(&body)?;
            if upload.speed_mps.len() > max {
                return Err(ApiError::invalid(
                    "speed_mps",
                    format!("{} samples: at most {max} allowed", upload.speed_mps.len()),
                ));
            }
            let n = upload.speed_mps.len();
            DriveCycle::new(
                id.clone(),
                upload.speed_mps,
                upload.grade_rad.unwrap_or_else(|| vec![0.0; n]),
            )
            .map_err(cycle_error)?
        }
        _ => return Err(unsupported_media("application/json` or `text/csv")),
    };
    if cycle.speed_mps().len() > max {
        return Err(ApiError::invalid(
            "speed_mps",
            format!("{} samples: at most {max} allowed", cycle.speed_mps().len()),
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
    let (route, written) = s
        .routes
        .put(&id, cycle, RouteSource::Api)
        .await
        .map_err(|e| ApiError::from_store(e, Some("id")))?;
    if written {
        s.planner.cache().invalidate_route(&id);
    }
    tracing::info!(route = %id, version = route.version, changed = written, "route stored");
    Ok(Json(route.summary()))
}

fn vehicle_summary(t: &VehicleType) -> VehicleTypeSummary {
    VehicleTypeSummary {
        name: t.name.clone(),
        version: t.version,
        created_at: rfc3339_ms(t.created_at_ms),
    }
}

/// List the vehicle types (newest version of each). Role: fleet, viewer or admin.
#[utoipa::path(get, path = "/v1/vehicle-types", security(("bearer" = [])), responses(
    (status = 200, description = "Every vehicle type", body = VehicleTypeList),
    (status = 401, description = "No valid bearer token", body = ErrorBody),
    (status = 403, description = "The token's role may not read vehicle types", body = ErrorBody)))]
pub async fn list_vehicle_types(State(s): State<Arc<AppState>>) -> Json<VehicleTypeList> {
    Json(VehicleTypeList {
        vehicle_types: s
            .vehicles
            .list()
            .iter()
            .map(|t| vehicle_summary(t))
            .collect(),
    })
}

/// One vehicle type with its parameters. Role: fleet, viewer or admin.
#[utoipa::path(get, path = "/v1/vehicle-types/{name}", params(("name" = String, Path, description = "Vehicle type")),
    security(("bearer" = [])),
    responses(
        (status = 200, description = "The vehicle type", body = VehicleTypeDetail),
        (status = 401, description = "No valid bearer token", body = ErrorBody),
        (status = 403, description = "The token's role may not read vehicle types", body = ErrorBody),
        (status = 404, description = "Unknown vehicle type", body = ErrorBody),
    ))]
pub async fn get_vehicle_type(
    State(s): State<Arc<AppState>>,
    Path(name): Path<String>,
) -> AppResult<Json<VehicleTypeDetail>> {
    let t = s
        .vehicles
        .get(&name)
        .ok_or_else(|| ApiError::unknown_vehicle_type(Some("name"), &name))?;
    Ok(Json(VehicleTypeDetail {
        summary: vehicle_summary(&t),
        params: t.params.clone(),
    }))
}

/// Create or replace a vehicle type: a `hess_model::HessParams` JSON object (missing fields
/// take the paper's values). Acknowledged once durable. Role: admin.
#[utoipa::path(put, path = "/v1/vehicle-types/{name}", params(("name" = String, Path, description = "Vehicle type: 1-64 of [A-Za-z0-9._-], not starting with `.`")),
    security(("bearer" = [])),
    request_body(content = Object, description = "HessParams JSON: vehicle, battery, supercap, cost"),
    responses(
        (status = 200, description = "The stored vehicle type", body = VehicleTypeDetail),
        (status = 400, description = "Malformed JSON", body = ErrorBody),
        (status = 401, description = "No valid bearer token", body = ErrorBody),
        (status = 403, description = "Only admin tokens may write vehicle types", body = ErrorBody),
        (status = 409, description = "The vehicle-type bounds would be exceeded", body = ErrorBody),
        (status = 415, description = "Content-Type is not application/json", body = ErrorBody),
        (status = 422, description = "A parameter is invalid (named)", body = ErrorBody),
    ))]
pub async fn put_vehicle_type(
    State(s): State<Arc<AppState>>,
    Path(name): Path<String>,
    ApiJson(params): ApiJson<HessParams>,
) -> AppResult<Json<VehicleTypeDetail>> {
    if !ems_api::valid_vehicle_type(&name) {
        return Err(ApiError::invalid(
            "name",
            "a vehicle type is 1-64 characters of [A-Za-z0-9._-], not starting with `.`",
        ));
    }
    let (t, written) = s.vehicles.put(&name, params).await.map_err(|e| match e {
        VehicleError::Invalid(m) => ApiError::invalid("params", m),
        VehicleError::Store(e) => ApiError::from_store(e, Some("name")),
    })?;
    tracing::info!(vehicle_type = %name, version = t.version, changed = written, "vehicle type stored");
    Ok(Json(VehicleTypeDetail {
        summary: vehicle_summary(&t),
        params: t.params.clone(),
    }))
}

fn check_trip(r: &TripReport) -> AppResult<()> {
    check_bus_id(&r.bus_id)?;
    if !ems_api::valid_trip_id(&r.trip_id) {
        return Err(ApiError::invalid(
            "trip_id",
            "trip_id must be 1..=128 printable characters",
        ));
    }
    if !valid_route_id(&r.route_id) {
        return Err(ApiError::invalid("route_id", "not a route id"));
    }
    parse_time("trip_start", &r.trip_start)?;
    finite_in("from_s", r.from_s, 0.0, 1e7)?;
    finite_in("to_s", r.to_s, r.from_s, 1e7)?;
    for (field, x) in [
        ("cost.aging_usd", r.cost.aging_usd),
        ("cost.electric_usd", r.cost.electric_usd),
        ("cost.penalty_usd", r.cost.penalty_usd),
        ("settled_usd", r.settled_usd),
    ] {
        finite_in(field, x, -1e9, 1e9)?;
    }
    finite_in("fallback_s", r.fallback_s, 0.0, 1e7)?;
    if let Some(p) = r.observed_plf {
        finite_in("observed_plf", p, 0.0, 1.0)?;
    }
    if r.rejected_plans.len() > 64 || r.rejected_plans.keys().any(|k| k.len() > 64) {
        return Err(ApiError::invalid(
            "rejected_plans",
            "at most 64 reasons of at most 64 characters",
        ));
    }
    Ok(())
}

/// Store a trip report, once per (bus_id, trip_id): 201 when stored now, 200 when the same
/// report was stored before (a retry), 409 when it was stored with other content.
/// Acknowledged once durable. Role: fleet or admin.
#[utoipa::path(post, path = "/v1/trips", request_body = TripReport, security(("bearer" = [])),
    responses(
        (status = 201, description = "Stored", body = TripAck),
        (status = 200, description = "Stored before (a re-sent report): nothing changed", body = TripAck),
        (status = 400, description = "Malformed JSON", body = ErrorBody),
        (status = 401, description = "No valid bearer token", body = ErrorBody),
        (status = 403, description = "The token's role may not report trips", body = ErrorBody),
        (status = 409, description = "This trip was reported before with other content", body = ErrorBody),
        (status = 415, description = "Content-Type is not application/json", body = ErrorBody),
        (status = 422, description = "A field is invalid (named)", body = ErrorBody),
        (status = 503, description = "The store did not answer; retry", body = ErrorBody),
    ))]
pub async fn post_trip(
    State(s): State<Arc<AppState>>,
    ApiJson(report): ApiJson<TripReport>,
) -> AppResult<Response> {
    check_trip(&report)?;
    let record = TripRecord {
        bus_id: report.bus_id.clone(),
        trip_id: report.trip_id.clone(),
        received_at_ms: ems_store::now_ms(),
        route_id: report.route_id.clone(),
        trip_start: report.trip_start.clone(),
        from_s: report.from_s,
        to_s: report.to_s,
        aging_usd: report.cost.aging_usd,
        electric_usd: report.cost.electric_usd,
        penalty_usd: report.cost.penalty_usd,
        settled_usd: report.settled_usd,
        fallback_s: report.fallback_s,
        rejected_plans: report.rejected_plans.values().sum(),
        observed_plf: report.observed_plf,
        body: serde_json::to_string(&report).map_err(|e| ApiError::internal(e.to_string()))?,
    };
    let outcome = s
        .store
        .put_trip(&record)
        .await
        .map_err(|e| ApiError::from_store(e, Some("trip_id")))?;
    if let (Some(p), Ok(t)) = (
        report.observed_plf,
        DateTime::parse_from_rfc3339(&report.trip_start),
    ) {
        s.record_bus_load(&report.bus_id, &report.route_id, t.naive_local(), p, "trip");
    }
    let created = outcome == TripInsert::Created;
    if created {
        s.metrics.trip_reports.inc();
        crate::live::trip_stored(&s, &report);
    }
    let status = if created {
        StatusCode::CREATED
    } else {
        StatusCode::OK
    };
    Ok((
        status,
        Json(TripAck {
            bus_id: report.bus_id,
            trip_id: report.trip_id,
            created,
        }),
    )
        .into_response())
}

/// Stored trip reports, newest first. Role: viewer or admin.
#[utoipa::path(get, path = "/v1/trips", params(ListQuery), security(("bearer" = [])),
    responses(
        (status = 200, description = "Trip reports", body = TripList),
        (status = 400, description = "Malformed query", body = ErrorBody),
        (status = 401, description = "No valid bearer token", body = ErrorBody),
        (status = 403, description = "The token's role may not read trip reports", body = ErrorBody),
        (status = 422, description = "A query value is invalid", body = ErrorBody),
    ))]
pub async fn list_trips(
    State(s): State<Arc<AppState>>,
    q: Result<Query<ListQuery>, QueryRejection>,
) -> AppResult<Json<TripList>> {
    let (bus_id, since_ms, limit) = ListQuery::resolve(q)?;
    let rows = s
        .store
        .trips(&ems_store::RecordQuery {
            bus_id,
            since_ms,
            limit,
        })
        .await
        .map_err(|e| ApiError::from_store(e, None))?;
    let trips = rows
        .into_iter()
        .map(|r| {
            let report: TripReport = serde_json::from_str(&r.body)
                .map_err(|e| ApiError::internal(format!("stored trip report: {e}")))?;
            Ok(StoredTrip {
                report,
                received_at: rfc3339_ms(r.received_at_ms),
            })
        })
        .collect::<AppResult<Vec<_>>>()?;
    Ok(Json(TripList { trips }))
}

fn parse_enum<T: serde::de::DeserializeOwned>(text: &str) -> AppResult<T> {
    serde_json::from_value(serde_json::Value::String(text.to_owned()))
        .map_err(|e| ApiError::internal(format!("stored value `{}`: {e}", echo(text))))
}

/// The plan log, newest first. Role: viewer or admin.
#[utoipa::path(get, path = "/v1/plans", params(ListQuery), security(("bearer" = [])),
    responses(
        (status = 200, description = "Plan-log entries (best effort: see the README)", body = PlanLogList),
        (status = 400, description = "Malformed query", body = ErrorBody),
        (status = 401, description = "No valid bearer token", body = ErrorBody),
        (status = 403, description = "The token's role may not read the plan log", body = ErrorBody),
        (status = 422, description = "A query value is invalid", body = ErrorBody),
    ))]
pub async fn list_plans(
    State(s): State<Arc<AppState>>,
    q: Result<Query<ListQuery>, QueryRejection>,
) -> AppResult<Json<PlanLogList>> {
    let (bus_id, since_ms, limit) = ListQuery::resolve(q)?;
    let rows = s
        .store
        .plans(&ems_store::RecordQuery {
            bus_id,
            since_ms,
            limit,
        })
        .await
        .map_err(|e| ApiError::from_store(e, None))?;
    let plans = rows
        .into_iter()
        .map(|e| {
            Ok(PlanLogRecord {
                rule: match (e.rule_slope, e.rule_intercept_w) {
                    (Some(slope), Some(intercept_w)) => Some(ems_api::Rule { slope, intercept_w }),
                    _ => None,
                },
                plf_source: parse_enum::<PlfSource>(&e.plf_source)?,
                rule_source: parse_enum::<RuleSource>(&e.rule_source)?,
                plan_id: e.plan_id,
                bus_id: e.bus_id,
                issued_at: rfc3339_ms(e.issued_at_ms),
                route_id: e.route_id,
                route_version: e.route_version,
                vehicle_type: e.vehicle_type,
                vehicle_type_version: e.vehicle_type_version,
                model_version: e.model_version,
                position_s: e.position_s,
                soc_bat: e.soc_bat,
                soc_sc: e.soc_sc,
                soh: e.soh,
                predicted_plf: e.predicted_plf,
                plf_used: e.plf_used,
                expected_cost_usd: e.expected_cost_usd,
                latency_ms: e.latency_ms,
                trip_start: e.trip_start,
                trip_progress: e.trip_progress.map(|p| TripProgress {
                    fallback_s: p.fallback_s,
                    rejected_plans: p.rejected_plans,
                    plans_installed: p.plans_installed,
                    cost_usd: p.cost_usd,
                }),
            })
        })
        .collect::<AppResult<Vec<_>>>()?;
    Ok(Json(PlanLogList { plans }))
}

fn model_summary(m: ems_store::ModelInfo) -> ModelSummary {
    let metrics = m
        .metrics
        .as_object()
        .map(|o| {
            o.iter()
                .filter_map(|(k, v)| v.as_f64().map(|x| (k.clone(), x)))
                .collect()
        })
        .unwrap_or_default();
    ModelSummary {
        version: m.version,
        name: m.name,
        kind: m.kind,
        line: m.line,
        trained_from: m.trained_from,
        trained_to: m.trained_to,
        metrics,
        active: m.active,
        created_at: rfc3339_ms(m.created_at_ms),
    }
}

/// The registered PLF models. Role: viewer or admin.
#[utoipa::path(get, path = "/v1/models", security(("bearer" = [])), responses(
    (status = 200, description = "Every registered model, oldest first", body = ModelList),
    (status = 401, description = "No valid bearer token", body = ErrorBody),
    (status = 403, description = "The token's role may not read models", body = ErrorBody)))]
pub async fn list_models(State(s): State<Arc<AppState>>) -> AppResult<Json<ModelList>> {
    let models = s
        .store
        .models()
        .await
        .map_err(|e| ApiError::from_store(e, None))?;
    Ok(Json(ModelList {
        models: models.into_iter().map(model_summary).collect(),
    }))
}

/// `?activate=` of `POST /v1/models`.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ModelQuery {
    /// Make it the active model at once (default false).
    pub activate: Option<bool>,
}

/// Register a saved PLF predictor (the JSON `ems-lab predictors --save-model` writes; it is
/// validated, not trusted). Registering an identical predictor returns its version.
/// Role: admin.
#[utoipa::path(post, path = "/v1/models", params(ModelQuery), security(("bearer" = [])),
    request_body(content = Object, description = "A saved plf predictor"),
    responses(
        (status = 201, description = "Registered", body = ModelSummary),
        (status = 200, description = "An identical model was registered before", body = ModelSummary),
        (status = 401, description = "No valid bearer token", body = ErrorBody),
        (status = 403, description = "Only admin tokens may register models", body = ErrorBody),
        (status = 415, description = "Content-Type is not application/json", body = ErrorBody),
        (status = 422, description = "Not a valid saved predictor", body = ErrorBody),
    ))]
pub async fn post_model(
    State(s): State<Arc<AppState>>,
    q: Result<Query<ModelQuery>, QueryRejection>,
    headers: HeaderMap,
    body: Result<Bytes, axum::extract::rejection::BytesRejection>,
) -> AppResult<Response> {
    let Query(q) = q.map_err(|r| {
        ApiError::bad_body(
            StatusCode::BAD_REQUEST,
            "bad_query",
            echo(&r.body_text()),
            None,
        )
    })?;
    if media_type(&headers).is_none_or(|m| m.essence_str() != "application/json") {
        return Err(unsupported_media("application/json"));
    }
    let body = body_bytes(body)?;
    let text = std::str::from_utf8(&body)
        .map_err(|_| ApiError::invalid("body", "the body is not UTF-8"))?;
    let predictor = plf::Predictor::from_json(text).map_err(|e| {
        ApiError::invalid(
            "body",
            crate::error::clip_quoted(&format!("not a saved predictor: {e}")),
        )
    })?;
    let info = s
        .register_predictor(predictor, q.activate.unwrap_or(false))
        .await
        .map_err(|e| ApiError::from_store(e, None))?;
    let status = if info.written {
        StatusCode::CREATED
    } else {
        StatusCode::OK
    };
    Ok((status, Json(model_summary(info))).into_response())
}

/// Make a registered model the one plans are made with. Role: admin.
#[utoipa::path(post, path = "/v1/models/{version}/activate", params(("version" = u64, Path, description = "Model version")),
    security(("bearer" = [])),
    responses(
        (status = 200, description = "Active now", body = ModelSummary),
        (status = 401, description = "No valid bearer token", body = ErrorBody),
        (status = 403, description = "Only admin tokens may activate models", body = ErrorBody),
        (status = 404, description = "No such model version", body = ErrorBody),
    ))]
pub async fn activate_model(
    State(s): State<Arc<AppState>>,
    Path(version): Path<String>,
) -> AppResult<Json<ModelSummary>> {
    let version: u64 = version.parse().map_err(|_| {
        ApiError::invalid(
            "version",
            format!("`{}` is not a model version", echo(&version)),
        )
    })?;
    let info = s.activate(version).await?;
    Ok(Json(model_summary(info)))
}

/// Liveness: always 200. Open (no token).
#[utoipa::path(get, path = "/healthz", responses((status = 200, description = "Alive", body = Health)))]
pub async fn healthz() -> Json<Health> {
    Json(Health {
        status: "ok".into(),
        model: None,
    })
}

/// Readiness: 503 until the PLF model is trained or loaded. Open (no token).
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

/// Prometheus metrics (OpenMetrics text). Role: viewer or admin (a scraper sends a viewer
/// token: open on the service port, the metrics would tell anyone the fleet's activity).
#[utoipa::path(get, path = "/metrics", security(("bearer" = [])), responses(
    (status = 200, description = "OpenMetrics text", content_type = "application/openmetrics-text", body = String),
    (status = 401, description = "No valid bearer token", body = ErrorBody),
    (status = 403, description = "The token's role may not read metrics", body = ErrorBody)))]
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
        plan_route,
        predict,
        post_trip,
        list_trips,
        list_plans,
        list_routes,
        get_route,
        route_versions,
        put_route,
        list_vehicle_types,
        get_vehicle_type,
        put_vehicle_type,
        list_models,
        post_model,
        activate_model,
        crate::learning::post_retrain,
        crate::observations::post_boardings,
        crate::observations::post_weather,
        crate::observations::get_counts,
        crate::fleet::fleet,
        crate::fleet::bus,
        crate::fleet::plf,
        crate::fleet::service,
        crate::events::events,
        healthz,
        readyz,
        metrics
    ),
    modifiers(&BearerAuth),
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
        RouteVersion,
        RouteVersions,
        VehicleTypeSummary,
        VehicleTypeList,
        VehicleTypeDetail,
        ModelSummary,
        ModelList,
        ems_api::BoardingRow,
        ems_api::WeatherRow,
        ems_api::ObservationAck,
        ems_api::ObservationRejection,
        ems_api::RejectedRow,
        ems_api::ObservationCounts,
        ems_api::RetrainRequest,
        ems_api::RetrainReport,
        TripReport,
        TripAck,
        StoredTrip,
        TripList,
        PlanLogRecord,
        PlanLogList,
        ErrorBody,
        ems_api::ErrorDetail,
        Health,
        ems_api::TripProgress,
        crate::fleet::FleetView,
        crate::fleet::FleetBus,
        crate::fleet::BusStatus,
        crate::fleet::CurrentTrip,
        crate::fleet::LastTrip,
        crate::fleet::BusDetail,
        crate::fleet::TripPlan,
        crate::fleet::PlfView,
        crate::fleet::ServiceView,
        crate::live::Trace,
        crate::live::PlfHour,
        crate::live::ServiceSample,
        crate::events::Event
    ))
)]
pub struct ApiDoc;

/// Declares the bearer-token scheme the `security(("bearer" = []))` of each path refers to.
struct BearerAuth;

impl utoipa::Modify for BearerAuth {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(
                HttpBuilder::new()
                    .scheme(HttpAuthScheme::Bearer)
                    .description(Some(
                        "A token of role fleet (plan, predict, trip reports, read routes and \
                         vehicle types), viewer (read-only GETs, /metrics) or admin (everything).",
                    ))
                    .build(),
            ),
        );
    }
}

/// The OpenAPI document as pretty JSON (what `proto/openapi.json` holds).
pub fn openapi_json() -> String {
    use utoipa::OpenApi;
    let mut text = ApiDoc::openapi().to_pretty_json().unwrap_or_default();
    text.push('\n');
    text
}
