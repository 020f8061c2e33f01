//! The dashboard's data endpoints: `GET /v1/fleet` (every bus seen in the last hour, from
//! the shared store's plan log and trip reports), `GET /v1/fleet/{bus_id}` (one bus's
//! current trip), `GET /v1/plf-by-hour` (PLF by hour, predicted vs observed, per route) and
//! `GET /v1/service/samples` (the service's health over the last hour). Role: viewer or admin.
//!
//! What a bus sends: its state, (optionally) its measured PLF and (optionally) its trip's
//! progress — fallback seconds, refused and installed plans, cost so far — with every plan
//! request; the trip's totals in the trip report at the end of the trip. The plan log keeps
//! each answered request's state and progress, so the table's current trip is that of the
//! bus's last answered plan request, read from the shared store like the rest of the table
//! (every replica behind a balancer shows the same); the last reported trip and the last
//! hour's sums come from the trip reports.

use std::collections::HashMap;
use std::sync::Arc;

use axum::extract::{Path, State};
use axum::Json;
use serde::Serialize;
use utoipa::ToSchema;

use crate::error::ApiError;
use crate::live::{PlfHour, ServiceSample, Trace, SAMPLE_EVERY};
use crate::server::AppState;

/// A bus is seen when it asked for a plan or reported a trip within this window, ms.
pub const SEEN_WINDOW_MS: i64 = 3_600_000;

/// A bus whose last plan is older than this lost contact, s (three 60 s polls).
pub const LOST_CONTACT_S: f64 = 180.0;

/// Most plan-log entries one fleet view reads (newest first; a fleet of 800 buses polling
/// every 60 s fills it in an hour).
const FLEET_PLANS: u32 = 50_000;

/// Most trip reports one fleet view reads.
const FLEET_TRIPS: u32 = 10_000;

/// Most plan-log entries one bus's detail reads.
const BUS_PLANS: u32 = 1000;

/// The bus's last reported trip.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct LastTrip {
    pub trip_id: String,
    pub route_id: String,
    /// When it was stored, RFC 3339 (UTC).
    pub received_at: String,
    /// Seconds the bus drove on its pure rule (no valid plan).
    pub fallback_s: f64,
    /// Plans the bus refused.
    pub rejected_plans: u64,
    /// Cost after settling SOC_sc back to the target, USD.
    pub settled_usd: f64,
    pub observed_plf: Option<f64>,
}

/// The trip a bus is driving, as its last answered plan request said: the trip's running
/// counters up to that request's position (`PlanRequest::trip_progress`).
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct CurrentTrip {
    /// When the trip started, RFC 3339 as the bus sent it.
    pub trip_start: String,
    /// Trip position of the request the counters came with, s.
    pub position_s: f64,
    /// When that request was answered, RFC 3339 (UTC).
    pub updated_at: String,
    /// Seconds on the pure rule (no valid plan) so far, s.
    pub fallback_s: f64,
    /// Plans the bus refused so far, all reasons.
    pub rejected_plans: u64,
    /// Plans the bus installed so far.
    pub plans_installed: u64,
    /// Cost so far as driven (aging + electric + penalty, before settling SOC_sc), USD.
    pub cost_usd: f64,
}

/// How a bus stands, worst first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum BusStatus {
    /// No plan for longer than [`LOST_CONTACT_S`].
    LostContact,
    /// Its current trip (else its last reported trip) drove on the pure rule for a while, or
    /// refused plans, or the cloud had no rule to send.
    FellBack,
    /// On plans.
    Planned,
    /// Seen only through a trip report.
    ReportOnly,
}

/// One row of the fleet table.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct FleetBus {
    pub bus_id: String,
    pub status: BusStatus,
    pub route_id: String,
    pub vehicle_type: Option<String>,
    /// The state sent with the last plan request.
    pub soc_sc: Option<f64>,
    pub soc_bat: Option<f64>,
    pub soh: Option<f64>,
    pub position_s: Option<f64>,
    pub predicted_plf: Option<f64>,
    /// The PLF the bus measured: its last plan request's `observed_plf`, else its last trip
    /// report's.
    pub observed_plf: Option<f64>,
    /// `predicted` or `observed`: what the last plan was made for.
    pub plf_source: Option<String>,
    /// Where the last plan's rule came from (`fitted`, `previous_kept`, `unavailable`).
    pub rule_source: Option<String>,
    pub model_version: Option<u64>,
    pub last_plan_at: Option<String>,
    /// Age of the last plan, s.
    pub last_plan_age_s: Option<f64>,
    pub plans_last_hour: u64,
    /// The trip it is driving, from the progress sent with its last plan request; none when
    /// that request carried no progress (an older client) or the trip has been reported since.
    pub current_trip: Option<CurrentTrip>,
    pub last_trip: Option<LastTrip>,
    pub trips_last_hour: u64,
    /// Settled cost of the trips reported in the last hour, USD.
    pub cost_last_hour_usd: f64,
    /// Seconds on the pure rule over the trips reported in the last hour.
    pub fallback_last_hour_s: f64,
}

/// `GET /v1/fleet`.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct FleetView {
    /// RFC 3339 (UTC).
    pub generated_at: String,
    pub lost_contact_s: f64,
    /// By bus id.
    pub buses: Vec<FleetBus>,
}

fn rfc3339_ms(ms: i64) -> String {
    chrono::DateTime::<chrono::Utc>::from_timestamp_millis(ms)
        .unwrap_or_default()
        .to_rfc3339_opts(chrono::SecondsFormat::Millis, true)
}

/// Whether two RFC 3339 times are the same instant (the same text when either does not parse).
fn same_time(a: &str, b: &str) -> bool {
    match (
        chrono::DateTime::parse_from_rfc3339(a),
        chrono::DateTime::parse_from_rfc3339(b),
    ) {
        (Ok(x), Ok(y)) => x == y,
        _ => a == b,
    }
}

/// The fleet table from plan-log entries and trip reports (both newest first).
pub fn fleet_view(
    now_ms: i64,
    plans: &[ems_store::PlanLogEntry],
    trips: &[ems_store::TripRecord],
) -> FleetView {
    let mut buses: HashMap<&str, FleetBus> = HashMap::new();
    // Per bus: the trip of its newest plan, and when the progress shown was answered (ms).
    let mut trip_of: HashMap<&str, (Option<&str>, i64)> = HashMap::new();
    let blank = |bus_id: &str, route_id: &str| FleetBus {
        bus_id: bus_id.to_owned(),
        status: BusStatus::ReportOnly,
        route_id: route_id.to_owned(),
        vehicle_type: None,
        soc_sc: None,
        soc_bat: None,
        soh: None,
        position_s: None,
        predicted_plf: None,
        observed_plf: None,
        plf_source: None,
        rule_source: None,
        model_version: None,
        last_plan_at: None,
        last_plan_age_s: None,
        plans_last_hour: 0,
        current_trip: None,
        last_trip: None,
        trips_last_hour: 0,
        cost_last_hour_usd: 0.0,
        fallback_last_hour_s: 0.0,
    };
    for p in plans {
        let b = buses
            .entry(&p.bus_id)
            .or_insert_with(|| blank(&p.bus_id, &p.route_id));
        b.plans_last_hour += 1;
        // The current trip is the newest plan's; its progress the newest sent for that trip
        // (a request without progress does not hide what an earlier one of the trip said).
        let (trip, progress_ms) = trip_of
            .entry(&p.bus_id)
            .or_insert((p.trip_start.as_deref(), 0));
        if b.current_trip.is_none() && trip.is_some() && p.trip_start.as_deref() == *trip {
            if let (Some(start), Some(progress)) = (&p.trip_start, p.trip_progress) {
                *progress_ms = p.issued_at_ms;
                b.current_trip = Some(CurrentTrip {
                    trip_start: start.clone(),
                    position_s: p.position_s,
                    updated_at: rfc3339_ms(p.issued_at_ms),
                    fallback_s: progress.fallback_s,
                    rejected_plans: progress.rejected_plans,
                    plans_installed: progress.plans_installed,
                    cost_usd: progress.cost_usd,
                });
            }
        }
        if b.last_plan_at.is_some() {
            continue;
        }
        b.route_id = p.route_id.clone();
        b.vehicle_type = Some(p.vehicle_type.clone());
        b.soc_sc = Some(p.soc_sc);
        b.soc_bat = Some(p.soc_bat);
        b.soh = Some(p.soh);
        b.position_s = Some(p.position_s);
        b.predicted_plf = Some(p.predicted_plf);
        b.observed_plf = (p.plf_source == "observed").then_some(p.plf_used);
        b.plf_source = Some(p.plf_source.clone());
        b.rule_source = Some(p.rule_source.clone());
        b.model_version = Some(p.model_version);
        b.last_plan_at = Some(rfc3339_ms(p.issued_at_ms));
        b.last_plan_age_s = Some(((now_ms - p.issued_at_ms) as f64 / 1e3).max(0.0));
    }
    for t in trips {
        let b = buses
            .entry(&t.bus_id)
            .or_insert_with(|| blank(&t.bus_id, &t.route_id));
        b.trips_last_hour += 1;
        // A report of the current trip, received after its progress: that trip is over.
        let reported = b.current_trip.as_ref().is_some_and(|c| {
            same_time(&c.trip_start, &t.trip_start)
                && trip_of
                    .get(t.bus_id.as_str())
                    .is_some_and(|(_, ms)| t.received_at_ms >= *ms)
        });
        if reported {
            b.current_trip = None;
        }
        b.cost_last_hour_usd += t.settled_usd;
        b.fallback_last_hour_s += t.fallback_s;
        if b.last_trip.is_none() {
            b.last_trip = Some(LastTrip {
                trip_id: t.trip_id.clone(),
                route_id: t.route_id.clone(),
                received_at: rfc3339_ms(t.received_at_ms),
                fallback_s: t.fallback_s,
                rejected_plans: t.rejected_plans,
                settled_usd: t.settled_usd,
                observed_plf: t.observed_plf,
            });
            if b.observed_plf.is_none() {
                b.observed_plf = t.observed_plf;
            }
        }
    }
    let mut buses: Vec<FleetBus> = buses
        .into_values()
        .map(|mut b| {
            // What the bus says of the trip it drives, else what it said of the last one.
            let trip_fell_back = match (&b.current_trip, &b.last_trip) {
                (Some(c), _) => c.fallback_s > 0.0 || c.rejected_plans > 0,
                (None, Some(t)) => t.fallback_s > 0.0 || t.rejected_plans > 0,
                (None, None) => false,
            };
            let fell_back = trip_fell_back || b.rule_source.as_deref() == Some("unavailable");
            b.status = match b.last_plan_age_s {
                None => BusStatus::ReportOnly,
                Some(age) if age > LOST_CONTACT_S => BusStatus::LostContact,
                Some(_) if fell_back => BusStatus::FellBack,
                Some(_) => BusStatus::Planned,
            };
            b
        })
        .collect();
    buses.sort_by(|a, b| a.bus_id.cmp(&b.bus_id));
    FleetView {
        generated_at: rfc3339_ms(now_ms),
        lost_contact_s: LOST_CONTACT_S,
        buses,
    }
}

/// Every bus seen in the last hour: its route, vehicle type, last state, PLF predicted and
/// observed, last plan, its current trip so far, and what its reported trips say. Role:
/// viewer or admin.
#[utoipa::path(get, path = "/v1/fleet", security(("bearer" = [])), responses(
    (status = 200, description = "The fleet table, by bus id", body = FleetView),
    (status = 401, description = "No valid bearer token", body = ems_api::ErrorBody),
    (status = 403, description = "The token's role may not read the fleet", body = ems_api::ErrorBody),
    (status = 503, description = "The store is unavailable", body = ems_api::ErrorBody)))]
pub async fn fleet(State(s): State<Arc<AppState>>) -> Result<Json<FleetView>, ApiError> {
    let now = ems_store::now_ms();
    let since = Some(now - SEEN_WINDOW_MS);
    let plans = s
        .store
        .plans(&ems_store::RecordQuery {
            bus_id: None,
            since_ms: since,
            limit: FLEET_PLANS,
        })
        .await
        .map_err(|e| ApiError::from_store(e, None))?;
    let trips = s
        .store
        .trips(&ems_store::RecordQuery {
            bus_id: None,
            since_ms: since,
            limit: FLEET_TRIPS,
        })
        .await
        .map_err(|e| ApiError::from_store(e, None))?;
    Ok(Json(fleet_view(now, &plans, &trips)))
}

/// One plan of a bus's current trip, from the plan log.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct TripPlan {
    pub issued_at: String,
    pub position_s: f64,
    /// The state the bus sent.
    pub soc_sc: f64,
    pub soc_bat: f64,
    /// The rule sent: `P_bat = slope * P_demand + intercept_w`; absent when none was.
    pub rule_slope: Option<f64>,
    pub rule_intercept_w: Option<f64>,
    pub rule_source: String,
    pub predicted_plf: f64,
    pub plf_used: f64,
    pub expected_cost_usd: f64,
    pub latency_ms: f64,
}

/// `GET /v1/fleet/{bus_id}`.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct BusDetail {
    pub bus_id: String,
    pub route_id: Option<String>,
    /// The plans of its current trip (since the position last went back), oldest first.
    pub plans: Vec<TripPlan>,
    /// The SOC_sc reference the plans set over the trip, when this replica planned it.
    pub reference: Option<Trace>,
}

/// The current trip's plans from a bus's plan log (newest first in, oldest first out): back
/// from the newest while the position goes down on the same route.
pub fn current_trip(plans: &[ems_store::PlanLogEntry]) -> Vec<TripPlan> {
    let mut out = Vec::new();
    let mut prev: Option<&ems_store::PlanLogEntry> = None;
    for p in plans {
        if let Some(q) = prev {
            if p.route_id != q.route_id || p.position_s > q.position_s {
                break;
            }
        }
        out.push(TripPlan {
            issued_at: rfc3339_ms(p.issued_at_ms),
            position_s: p.position_s,
            soc_sc: p.soc_sc,
            soc_bat: p.soc_bat,
            rule_slope: p.rule_slope,
            rule_intercept_w: p.rule_intercept_w,
            rule_source: p.rule_source.clone(),
            predicted_plf: p.predicted_plf,
            plf_used: p.plf_used,
            expected_cost_usd: p.expected_cost_usd,
            latency_ms: p.latency_ms,
        });
        prev = Some(p);
    }
    out.reverse();
    out
}

/// One bus's current trip: its plans (state sent, rule) and planned SOC_sc reference.
/// Role: viewer or admin.
#[utoipa::path(get, path = "/v1/fleet/{bus_id}", security(("bearer" = [])),
    params(("bus_id" = String, Path, description = "The bus (1..=64 printable characters)")),
    responses(
        (status = 200, description = "The bus's current trip", body = BusDetail),
        (status = 401, description = "No valid bearer token", body = ems_api::ErrorBody),
        (status = 403, description = "The token's role may not read the fleet", body = ems_api::ErrorBody),
        (status = 404, description = "No plan of this bus in the last hour", body = ems_api::ErrorBody),
        (status = 422, description = "The bus id is invalid", body = ems_api::ErrorBody),
        (status = 503, description = "The store is unavailable", body = ems_api::ErrorBody)))]
pub async fn bus(
    State(s): State<Arc<AppState>>,
    Path(bus_id): Path<String>,
) -> Result<Json<BusDetail>, ApiError> {
    if !ems_api::valid_bus_id(&bus_id) {
        return Err(ApiError::invalid(
            "bus_id",
            "bus_id must be 1..=64 printable characters",
        ));
    }
    let rows = s
        .store
        .plans(&ems_store::RecordQuery {
            bus_id: Some(bus_id.clone()),
            since_ms: Some(ems_store::now_ms() - SEEN_WINDOW_MS),
            limit: BUS_PLANS,
        })
        .await
        .map_err(|e| ApiError::from_store(e, Some("bus_id")))?;
    let reference = s.live.trace(&bus_id);
    if rows.is_empty() && reference.is_none() {
        return Err(ApiError::new(
            axum::http::StatusCode::NOT_FOUND,
            "unknown_bus",
            format!(
                "bus `{}` has no plan in the last hour",
                crate::error::echo(&bus_id)
            ),
            Some("bus_id"),
        ));
    }
    let route_id = rows.first().map(|p| p.route_id.clone());
    Ok(Json(BusDetail {
        bus_id,
        route_id,
        plans: current_trip(&rows),
        reference,
    }))
}

/// `GET /v1/plf-by-hour`.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct PlfView {
    /// By route, then hour of the trips' start (the buses' local time); the last day's trips.
    pub hours: Vec<PlfHour>,
}

/// PLF by hour of the trip, predicted vs observed, per route (what this replica saw). Role:
/// viewer or admin.
#[utoipa::path(get, path = "/v1/plf-by-hour", security(("bearer" = [])), responses(
    (status = 200, description = "PLF by route and hour of the trips' start", body = PlfView),
    (status = 401, description = "No valid bearer token", body = ems_api::ErrorBody),
    (status = 403, description = "The token's role may not read the fleet", body = ems_api::ErrorBody)))]
pub async fn plf(State(s): State<Arc<AppState>>) -> Json<PlfView> {
    Json(PlfView {
        hours: s.live.plf_by_hour(),
    })
}

/// `GET /v1/service/samples`.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct ServiceView {
    pub sample_every_s: f64,
    /// The last hour, oldest first; the last one is the current, shorter window.
    pub samples: Vec<ServiceSample>,
}

/// The service's plans/s, p99 latency, cache hit rate and queue depth over the last hour
/// (this replica's). Role: viewer or admin.
#[utoipa::path(get, path = "/v1/service/samples", security(("bearer" = [])), responses(
    (status = 200, description = "One sample per 10 s, oldest first", body = ServiceView),
    (status = 401, description = "No valid bearer token", body = ems_api::ErrorBody),
    (status = 403, description = "The token's role may not read the service's health", body = ems_api::ErrorBody)))]
pub async fn service(State(s): State<Arc<AppState>>) -> Json<ServiceView> {
    Json(ServiceView {
        sample_every_s: SAMPLE_EVERY.as_secs_f64(),
        samples: s.live.samples(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(bus: &str, at_ms: i64, pos: f64, source: &str) -> ems_store::PlanLogEntry {
        ems_store::PlanLogEntry {
            plan_id: format!("{bus}-{at_ms}"),
            bus_id: bus.into(),
            issued_at_ms: at_ms,
            route_id: "r".into(),
            route_version: 1,
            vehicle_type: "paper".into(),
            vehicle_type_version: 1,
            model_version: 0,
            position_s: pos,
            soc_bat: 0.8,
            soc_sc: 0.7,
            soh: 1.0,
            predicted_plf: 0.4,
            plf_used: 0.6,
            plf_source: "observed".into(),
            rule_slope: Some(0.5),
            rule_intercept_w: Some(1.0),
            rule_source: source.into(),
            expected_cost_usd: 1.0,
            latency_ms: 2.0,
            trip_start: None,
            trip_progress: None,
        }
    }

    fn trip(bus: &str, fallback_s: f64) -> ems_store::TripRecord {
        ems_store::TripRecord {
            bus_id: bus.into(),
            trip_id: "t1".into(),
            received_at_ms: 1000,
            route_id: "r".into(),
            trip_start: "2014-11-03T08:00:00+08:00".into(),
            from_s: 0.0,
            to_s: 100.0,
            aging_usd: 0.1,
            electric_usd: 0.2,
            penalty_usd: 0.0,
            settled_usd: 0.3,
            fallback_s,
            rejected_plans: 0,
            observed_plf: Some(0.5),
            body: String::new(),
        }
    }

    #[test]
    fn the_fleet_table_takes_the_newest_plan_and_flags_fallback_and_silence() {
        let now = 1_000_000;
        let plans = vec![
            plan("a", now - 1000, 120.0, "fitted"),
            plan("b", now - 500_000, 60.0, "fitted"),
            plan("a", now - 61_000, 60.0, "fitted"),
            plan("c", now - 2000, 10.0, "fitted"),
        ];
        let trips = vec![trip("c", 12.0), trip("d", 0.0)];
        let v = fleet_view(now, &plans, &trips);
        let ids: Vec<_> = v.buses.iter().map(|b| b.bus_id.as_str()).collect();
        assert_eq!(ids, ["a", "b", "c", "d"]);
        let a = &v.buses[0];
        assert_eq!(a.status, BusStatus::Planned);
        assert_eq!(a.plans_last_hour, 2);
        assert_eq!(a.position_s, Some(120.0));
        assert_eq!(a.last_plan_age_s, Some(1.0));
        assert_eq!(a.observed_plf, Some(0.6));
        assert_eq!(v.buses[1].status, BusStatus::LostContact);
        let c = &v.buses[2];
        assert_eq!(c.status, BusStatus::FellBack);
        assert_eq!(c.last_trip.as_ref().unwrap().fallback_s, 12.0);
        assert_eq!(c.cost_last_hour_usd, 0.3);
        assert_eq!(v.buses[3].status, BusStatus::ReportOnly);
        assert_eq!(v.buses[3].observed_plf, Some(0.5));
    }

    fn with_progress(
        mut p: ems_store::PlanLogEntry,
        trip_start: &str,
        cost_usd: Option<f64>,
    ) -> ems_store::PlanLogEntry {
        p.trip_start = Some(trip_start.into());
        p.trip_progress = cost_usd.map(|cost_usd| ems_store::TripProgressRecord {
            fallback_s: 0.0,
            rejected_plans: 0,
            plans_installed: 1,
            cost_usd,
        });
        p
    }

    #[test]
    fn the_current_trip_is_the_newest_plans_and_keeps_the_newest_progress_sent_for_it() {
        let now = 1_000_000;
        let (t1, t2) = ("2014-11-03T08:00:00+08:00", "2014-11-03T09:00:00+08:00");
        let plans = vec![
            // a: the newest request of the trip carried no progress, an older one did.
            with_progress(plan("a", now - 1000, 180.0, "fitted"), t1, None),
            with_progress(plan("a", now - 2000, 120.0, "fitted"), t1, Some(0.2)),
            with_progress(plan("a", now - 3000, 60.0, "fitted"), t1, Some(0.1)),
            // b: a new trip without progress hides the last trip's.
            with_progress(plan("b", now - 1000, 10.0, "fitted"), t2, None),
            with_progress(plan("b", now - 2000, 900.0, "fitted"), t1, Some(3.0)),
            // c: reported since (the same instant written in UTC): the trip is over.
            with_progress(plan("c", 500, 60.0, "fitted"), t1, Some(0.5)),
        ];
        let mut report = trip("c", 0.0);
        report.trip_start = "2014-11-03T00:00:00Z".into();
        let v = fleet_view(now, &plans, &[report]);
        let a = v.buses[0].current_trip.as_ref().unwrap();
        assert_eq!((a.position_s, a.cost_usd), (120.0, 0.2));
        assert_eq!(v.buses[1].current_trip, None);
        assert_eq!(v.buses[2].current_trip, None);
        assert!(v.buses[2].last_trip.is_some());
    }

    #[test]
    fn the_current_trip_ends_where_the_position_went_back() {
        let plans = vec![
            plan("a", 5, 120.0, "fitted"),
            plan("a", 4, 60.0, "fitted"),
            plan("a", 3, 0.0, "fitted"),
            plan("a", 2, 300.0, "fitted"),
            plan("a", 1, 240.0, "fitted"),
        ];
        let t = current_trip(&plans);
        let pos: Vec<_> = t.iter().map(|p| p.position_s).collect();
        assert_eq!(pos, [0.0, 60.0, 120.0]);
    }
}
