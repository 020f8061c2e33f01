//! Wire types of the cloud planning API (`/v1`), shared by the cloud service
//! (`ems-cloud`) and the vehicle (`ems-bus`).
//!
//! This crate is deliberately small: plain serde structs, no solver, no HTTP client. It embeds
//! the two concepts the cloud and the vehicle must agree on from the crates that define them
//! (the onboard [`Rule`] with its [`SocGuards`], and the cost split [`StageCost`]) instead of
//! copying them, and converts a plan into the controller's [`Reference`] in one place
//! ([`PlanResponse::to_reference`], and [`PlanResponse::to_offer`] for the vehicle's
//! acceptance check). With the `openapi` feature every type also derives
//! `utoipa::ToSchema`, so the cloud can generate its OpenAPI document from the same
//! definitions the bus compiles against.
//!
//! Conventions: SI units, named in the fields (`_w`, `_s`, `_usd`);
//! SOC, SOH and PLF are fractions in [0, 1]; positive power means *discharging*
//! the store. Times are RFC 3339 strings with an explicit offset.

use serde::{Deserialize, Serialize};

pub use ems_onboard::{PlanOffer, Reference, Rule, SocGuards};
pub use hess_model::StageCost;
#[cfg(feature = "openapi")]
use utoipa::ToSchema;

/// The path prefix of every versioned endpoint.
pub const API_PREFIX: &str = "/v1";

/// How often a bus asks for a new plan, s (paper §3.2: re-planned every 60 s).
pub const PLAN_PERIOD_S: f64 = 60.0;

/// How long a plan may be followed, s: the re-plan period plus half of it as grace, so a bus
/// whose next answer is late (or lost once) keeps following a plan instead of falling back to
/// its rule for the seconds the answer takes.
pub const PLAN_VALID_FOR_S: f64 = 1.5 * PLAN_PERIOD_S;

/// Default charge-sustaining SOC_sc target: the SOC_sc every trip starts at.
pub const DEFAULT_SOC_SC_TARGET: f64 = hess_model::TRIP_START_SOC_SC;

/// Longest bus or route id, characters.
pub const MAX_ID_CHARS: usize = 64;

/// Whether `id` is a route id the API accepts: 1..=64 of `[A-Za-z0-9_-]`, plus `.` inside
/// (never `.` or `..`, never leading: a route id is a path segment).
pub fn valid_route_id(id: &str) -> bool {
    (1..=MAX_ID_CHARS).contains(&id.len())
        && !id.starts_with('.')
        && id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "._-".contains(c))
}

/// Whether `name` is a vehicle-type name the API accepts: the route-id alphabet (it is a path
/// segment too).
pub fn valid_vehicle_type(name: &str) -> bool {
    valid_route_id(name)
}

/// The vehicle type a plan is made for when the request names none: the paper's bus
/// (`hess_model::HessParams::default()`, SPEC.md).
pub const DEFAULT_VEHICLE_TYPE: &str = "paper-bus";

/// Longest trip id, characters.
pub const MAX_TRIP_ID_CHARS: usize = 128;

/// Whether `id` is a trip id the API accepts: 1..=128 printable characters.
pub fn valid_trip_id(id: &str) -> bool {
    (1..=MAX_TRIP_ID_CHARS).contains(&id.chars().count()) && !id.chars().any(char::is_control)
}

/// Whether `id` is a bus id the API accepts: 1..=64 printable characters.
pub fn valid_bus_id(id: &str) -> bool {
    (1..=MAX_ID_CHARS).contains(&id.chars().count()) && !id.chars().any(char::is_control)
}

/// How the cloud computes plans.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum PlanningMode {
    /// Fleet sharing: a full-trip value table per condition, rolled out from each bus's state.
    Shared,
    /// The paper's receding horizon (block MPC): one DP over the next horizon per plan.
    Receding,
}

impl PlanningMode {
    /// The name used on the wire, in metrics and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            PlanningMode::Shared => "shared",
            PlanningMode::Receding => "receding",
        }
    }
}

impl std::fmt::Display for PlanningMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for PlanningMode {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "shared" => Ok(PlanningMode::Shared),
            "receding" => Ok(PlanningMode::Receding),
            other => Err(format!(
                "planning mode `{other}`: expected `shared` or `receding`"
            )),
        }
    }
}

/// Planning horizon of one plan, s (paper §3.2.1).
pub const PLAN_HORIZON_S: usize = 1200;

/// Resolution of the reference powers on the wire, W. The controller's power limits are
/// hundreds of kW, so a whole watt is far below anything it can act on, and a rounded number
/// prints in a third of the bytes of a full-precision one.
pub const PLAN_POWER_RESOLUTION_W: f64 = 1.0;

/// Request header: how long the client will wait for this answer, ms. The service refuses
/// at once (503 + `Retry-After`) a plan it cannot finish before then, rather than working
/// on an answer nobody waits for.
pub const DEADLINE_HEADER: &str = "x-request-deadline-ms";

/// `POST /v1/plan`: a bus's state, asking for its next reference.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
#[serde(deny_unknown_fields)]
pub struct PlanRequest {
    /// The asking bus (1..=64 characters).
    pub bus_id: String,
    /// The route the bus drives (see `GET /v1/routes`).
    pub route_id: String,
    /// When the trip started: RFC 3339 with offset, e.g. `2014-11-03T08:00:00+08:00`.
    pub trip_start: String,
    /// Seconds into the trip (0 ≤ position < trip duration).
    pub position_s: f64,
    /// Battery state of charge, fraction in [0, 1].
    pub soc_bat: f64,
    /// Supercapacitor state of charge, fraction inside the DP grid (default [0.45, 1.0]).
    pub soc_sc: f64,
    /// Battery state of health, fraction in [0, 1] (1 = new, 0 = end of life).
    pub soh: f64,
    /// Passenger load factor measured on board, fraction in [0, 1]. When given it
    /// replaces the prediction for this plan (`plf_source` = `observed`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observed_plf: Option<f64>,
    /// Charge-sustaining target: the SOC_sc the trip started with, fraction inside
    /// the DP grid. Plans bring SOC_sc back towards it by the trip's end;
    /// default the service's target ([`DEFAULT_SOC_SC_TARGET`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub soc_sc_target: Option<f64>,
    /// Return the whole planned horizon (up to 1200 samples per array) and the SOC_sc
    /// trajectory, for research clients (~50 KB). By default a plan carries only the samples
    /// the onboard controller reads — those inside `valid_for_s` — and no `soc_sc_ref`.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub full_horizon: bool,
    /// The bus's vehicle type (see `GET /v1/vehicle-types`); default [`DEFAULT_VEHICLE_TYPE`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vehicle_type: Option<String>,
    /// What the trip (`trip_start`) has done so far, up to `position_s`: the running counters
    /// its trip report will carry at the end. Optional (older clients send none); the
    /// dashboard shows the current trip's values from it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trip_progress: Option<TripProgress>,
}

/// The running counters of a trip so far, sent with every poll: the same quantities, with the
/// same meaning, as the [`TripReport`] sent when the trip ends, counted from the trip's first
/// step up to the poll's `position_s`. Each is non-decreasing over a trip.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
#[serde(deny_unknown_fields)]
pub struct TripProgress {
    /// Seconds on the pure rule (no valid plan) so far, s (simulated seconds for a virtual
    /// bus); at most the seconds driven.
    pub fallback_s: f64,
    /// Plans the vehicle refused so far, all reasons together (the report counts them by
    /// reason).
    pub rejected_plans: u64,
    /// Plans the vehicle installed so far.
    pub plans_installed: u64,
    /// Cost of the trip so far as driven, USD: aging + electric + penalty (the total of the
    /// report's `cost`, before settling SOC_sc).
    pub cost_usd: f64,
}

/// The onboard rule of a plan: `P_sc = slope·P_demand + intercept_w` (§3.2.2-3.2.3), how well
/// it fits the planned trajectory, and the SOC guards it was planned with. On the wire the
/// three parts are one flat object (`slope`, `intercept_w`, `r2`, `soc_sc_low`, `soc_sc_high`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct PlanRule {
    /// Slope a (W per W) and intercept b (W).
    #[serde(flatten)]
    pub rule: Rule,
    /// Coefficient of determination of the fit.
    pub r2: f64,
    /// Below `soc_sc_low` (0.51) the battery takes any extra demand, above `soc_sc_high`
    /// (0.99) any extra regeneration.
    #[serde(flatten)]
    pub guards: SocGuards,
}

/// Where the rule of a plan came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum RuleSource {
    /// Fitted to this plan's trajectory.
    Fitted,
    /// The fit was singular (the demand barely varies, e.g. standing at a
    /// terminus); this is the last rule fitted for this bus.
    PreviousKept,
    /// The fit was singular and no earlier rule is known for this bus: `rule` is
    /// absent and the bus keeps the rule it has.
    Unavailable,
}

/// Where the PLF the plan was made for came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum PlfSource {
    /// The model's prediction for the trip's hour.
    Predicted,
    /// The bus's `observed_plf`.
    Observed,
    /// The model's prediction corrected by the boardings observed earlier the same day
    /// (a shrunk ratio of observed to predicted; enabled only where validation showed it helps).
    Nowcast,
}

/// Expected cost of following the plan, USD (eq. 16, 28-29). On the wire one flat object:
/// `aging_usd`, `electric_usd`, `penalty_usd`, `total_usd`, `value_at_start_usd`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct CostSplit {
    /// Aging, ohmic losses and soft-constraint slack (SOC windows, including the terminal
    /// condition when the plan reaches it).
    #[serde(flatten)]
    pub split: StageCost,
    /// Sum of the three.
    pub total_usd: f64,
    /// Optimal cost-to-go of the start state over the solved horizon.
    pub value_at_start_usd: f64,
}

/// How the plan was computed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct SolverInfo {
    /// `shared` (fleet value table, rolled out) or `receding` (a DP per request).
    pub mode: PlanningMode,
    /// SOC_sc grid points.
    pub soc_sc_points: usize,
    /// Supercapacitor power levels.
    pub control_levels: usize,
    /// Steps of the solved DP horizon (the full trip in shared mode).
    pub horizon_steps: usize,
    /// Wall time of the DP backward pass this plan used, ms (of the original solve when reused).
    pub solve_ms: f64,
    /// Wall time of the forward roll-out, ms.
    pub rollout_ms: f64,
    /// True when a value table solved earlier (for any bus) was reused.
    pub table_reused: bool,
    /// The PLF the demand profile was computed with (the bucket centre in shared mode).
    pub plf_planned: f64,
    /// The SOH the table was solved for (the bucket centre in shared mode).
    pub soh_planned: f64,
    /// The battery SOC the table held for OCV and resistance (bucket centre in shared mode).
    pub soc_bat_planned: f64,
    /// SOC_sc target of the terminal charge-sustaining condition.
    pub soc_sc_target: f64,
}

/// `POST /v1/plan` answer: the reference profiles for the next horizon and the rule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct PlanResponse {
    /// Unique id of this plan.
    pub plan_id: String,
    /// When the plan was made, RFC 3339 (UTC).
    pub issued_at: String,
    /// Version of the route the plan was computed for (`RouteSummary::version`): a bus
    /// driving another version of the profile refuses the plan rather than being re-planned
    /// for a route it does not drive.
    pub route_version: u64,
    /// How long to follow it before asking again, s.
    pub valid_for_s: f64,
    /// Step of every array, s.
    pub dt_s: f64,
    /// Trip position of the first array element, s (the request's position, floored).
    pub start_position_s: f64,
    /// PLF predicted for the trip's hour.
    pub predicted_plf: f64,
    /// The model that predicted it.
    pub plf_model: String,
    /// Which PLF the plan used.
    pub plf_source: PlfSource,
    /// Version of the PLF model that predicted `predicted_plf`.
    pub model_version: u64,
    /// Predicted HESS demand per step, W, rounded to [`PLAN_POWER_RESOLUTION_W`]: the steps
    /// inside `valid_for_s` (clipped at the trip end), or the whole 1200 s horizon when the
    /// request asked for `full_horizon`.
    pub p_demand_ref_w: Vec<f64>,
    /// Battery power reference per step, W: exactly `p_demand_ref_w − p_sc_ref_w`.
    pub p_bat_ref_w: Vec<f64>,
    /// Supercapacitor power reference per step, W, rounded to [`PLAN_POWER_RESOLUTION_W`].
    pub p_sc_ref_w: Vec<f64>,
    /// SOC_sc at the start of each step and after the last (one more than the power arrays);
    /// only with `full_horizon` (absent, i.e. empty, otherwise).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub soc_sc_ref: Vec<f64>,
    /// The onboard rule; absent only when `rule_source` is `unavailable`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rule: Option<PlanRule>,
    /// Where the rule came from.
    pub rule_source: RuleSource,
    /// Expected cost of the plan.
    pub cost: CostSplit,
    /// Solver facts.
    pub solver: SolverInfo,
}

impl PlanResponse {
    /// The onboard controller's reference for this plan: sample `k` of the arrays holds over
    /// `[start_position_s + k·dt_s, …)` on the trip clock. A plan without rule leaves the rule
    /// in force. The controller checks it when installing (`OnboardController::install_reference`).
    pub fn to_reference(&self) -> Reference {
        Reference {
            start_s: self.start_position_s,
            dt_s: self.dt_s,
            valid_for_s: self.valid_for_s,
            p_demand_ref_w: self.p_demand_ref_w.clone(),
            p_bat_ref_w: self.p_bat_ref_w.clone(),
            p_sc_ref_w: self.p_sc_ref_w.clone(),
            rule: self.rule.map(|r| r.rule),
        }
    }

    /// The plan as the vehicle's acceptance check sees it ([`ems_onboard::PlanEnvelope::check`]):
    /// the reference, the planned SOC_sc trajectory and the guards the rule was planned with.
    pub fn to_offer(&self) -> PlanOffer<'_> {
        PlanOffer {
            reference: self.to_reference(),
            // An empty trajectory is one the cloud did not send (only `full_horizon` plans
            // carry it).
            soc_sc_ref: (!self.soc_sc_ref.is_empty()).then_some(self.soc_sc_ref.as_slice()),
            guards: self.rule.map(|r| r.guards),
        }
    }
}

/// `POST /v1/predict`: PLF of a route at some times.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
#[serde(deny_unknown_fields)]
pub struct PredictRequest {
    /// A known route.
    pub route_id: String,
    /// RFC 3339 times with offset (1..=1000); the local hour is what counts.
    pub times: Vec<String>,
    /// Predict with this registered model version instead of the active one (for comparisons:
    /// a plain prediction, never a nowcast).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_version: Option<u64>,
}

/// One predicted PLF.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct PlfPrediction {
    /// The time as given.
    pub time: String,
    /// Predicted PLF, fraction in [0, 1].
    pub plf: f64,
    /// `predicted`, or `nowcast` when the day's earlier observed boardings corrected it.
    #[serde(default = "predicted")]
    pub plf_source: PlfSource,
}

fn predicted() -> PlfSource {
    PlfSource::Predicted
}

/// `POST /v1/predict` answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct PredictResponse {
    /// The route asked for.
    pub route_id: String,
    /// The model that predicted.
    pub model: String,
    /// Its version (0 for a model the store does not number, e.g. a test's constant).
    #[serde(default)]
    pub model_version: u64,
    /// The model's P_ref, passengers/h: `plf × p_ref` is the predicted hourly boardings
    /// (absent for a model without one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p_ref_passengers_per_hour: Option<f64>,
    /// One per requested time, in order.
    pub predictions: Vec<PlfPrediction>,
}

mod observations;
pub use observations::{
    BoardingRow, ObservationAck, ObservationCounts, ObservationRejection, RejectedRow,
    RetrainReport, RetrainRequest, WeatherRow,
};

/// A route as listed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct RouteSummary {
    /// Route id.
    pub id: String,
    /// Version, incremented by every `PUT`.
    pub version: u64,
    /// Number of 1 Hz speed samples.
    pub samples: usize,
    /// Trip duration, s (samples − 1).
    pub duration_s: f64,
    /// Distance, m.
    pub distance_m: f64,
    /// Mean speed, m/s.
    pub mean_speed_mps: f64,
}

/// `GET /v1/routes` answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct RouteList {
    /// Every known route, by id.
    pub routes: Vec<RouteSummary>,
}

/// `GET /v1/routes/{id}` answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct RouteDetail {
    /// Summary facts.
    pub summary: RouteSummary,
    /// Speed samples, m/s at 1 Hz.
    pub speed_mps: Vec<f64>,
    /// Road grade samples, rad.
    pub grade_rad: Vec<f64>,
}

/// `PUT /v1/routes/{id}` JSON body (CSV `time_s,speed_mps[,grade_rad]` with
/// `Content-Type: text/csv` is accepted too).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
#[serde(deny_unknown_fields)]
pub struct RouteUpload {
    /// Speed samples, m/s at 1 Hz (finite, ≥ 0, at least 2).
    pub speed_mps: Vec<f64>,
    /// Road grade samples, rad (same length; default flat).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grade_rad: Option<Vec<f64>>,
}

/// The body of every 4xx/5xx answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct ErrorBody {
    /// What went wrong.
    pub error: ErrorDetail,
}

/// What went wrong, machine- and human-readable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct ErrorDetail {
    /// Stable machine-readable code, e.g. `out_of_range`, `unknown_route`, `overloaded`.
    pub code: String,
    /// Human-readable explanation naming the input and what was expected.
    pub message: String,
    /// The offending request field, when one is to blame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
}

/// `GET /healthz` and `GET /readyz` answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct Health {
    /// `ok`, or `starting` while the PLF model is not ready.
    pub status: String,
    /// The PLF model in use, once ready.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
}

/// One stored version of a route.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct RouteVersion {
    /// Version number (1, 2, …; never reused).
    pub version: u64,
    /// `builtin`, `file` (the routes directory) or `api` (a `PUT`).
    pub source: String,
    /// Number of 1 Hz speed samples.
    pub samples: u64,
    /// When it was stored, RFC 3339 (UTC).
    pub created_at: String,
}

/// `GET /v1/routes/{id}/versions` answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct RouteVersions {
    /// Route id.
    pub id: String,
    /// Every stored version, oldest first (superseded versions older than the retention are pruned).
    pub versions: Vec<RouteVersion>,
}

/// A vehicle type as listed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct VehicleTypeSummary {
    /// Name (the route-id alphabet), e.g. `paper-bus`.
    pub name: String,
    /// Version, incremented by every `PUT` that changes the parameters.
    pub version: u64,
    /// When this version was stored, RFC 3339 (UTC).
    pub created_at: String,
}

/// `GET /v1/vehicle-types` answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct VehicleTypeList {
    /// Every vehicle type, by name.
    pub vehicle_types: Vec<VehicleTypeSummary>,
}

/// `GET /v1/vehicle-types/{name}` answer (and `PUT`'s).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct VehicleTypeDetail {
    /// Summary facts.
    pub summary: VehicleTypeSummary,
    /// Vehicle, battery, supercapacitor and cost parameters (`hess_model::HessParams`, SI
    /// units in the field names). A `PUT` body is this object alone; missing fields take the
    /// paper's values.
    #[cfg_attr(feature = "openapi", schema(value_type = Object))]
    pub params: hess_model::HessParams,
}

/// A registered PLF model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct ModelSummary {
    /// Version (1, 2, … in registration order); plans carry it as `model_version`.
    pub version: u64,
    /// Human-readable name.
    pub name: String,
    /// Learner: `average`, `tree`, `gbdt` or `nn`.
    pub kind: String,
    /// Bus line it predicts.
    pub line: u32,
    /// First and last training days, `YYYY-MM-DD`.
    pub trained_from: String,
    pub trained_to: String,
    /// Validation figures, e.g. `holdout_rmse_pp` (PLF percentage points).
    pub metrics: std::collections::BTreeMap<String, f64>,
    /// True for the model plans are made with.
    pub active: bool,
    /// When it was registered, RFC 3339 (UTC).
    pub created_at: String,
}

/// `GET /v1/models` answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct ModelList {
    /// Every registered model, oldest first.
    pub models: Vec<ModelSummary>,
}

/// `POST /v1/trips`: what one trip did, sent by the bus when the trip ends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
#[serde(deny_unknown_fields)]
pub struct TripReport {
    /// The reporting bus (1..=64 characters).
    pub bus_id: String,
    /// The bus's id of the trip (1..=128 characters); with `bus_id` it makes the report
    /// idempotent: a re-sent report is recognised, never counted twice.
    pub trip_id: String,
    /// The route driven.
    pub route_id: String,
    /// When the trip started, RFC 3339 with offset.
    pub trip_start: String,
    /// Trip positions driven, s: `[from_s, to_s)`.
    pub from_s: f64,
    pub to_s: f64,
    /// Cost of the trip as driven, USD (aging, electric, penalty).
    pub cost: StageCost,
    /// Cost after settling SOC_sc back to the target, USD.
    pub settled_usd: f64,
    /// Simulated seconds on the pure rule (no valid plan).
    pub fallback_s: f64,
    /// Plans the vehicle refused, by reason.
    #[serde(default)]
    pub rejected_plans: std::collections::BTreeMap<String, u64>,
    /// Plans the vehicle installed.
    #[serde(default)]
    pub plans_installed: u64,
    /// Passenger load factor measured on board, fraction in [0, 1].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observed_plf: Option<f64>,
}

/// `POST /v1/trips` answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct TripAck {
    pub bus_id: String,
    pub trip_id: String,
    /// True when stored by this request (201); false when the same report was stored before (200).
    pub created: bool,
}

/// A stored trip report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct StoredTrip {
    /// The report as sent.
    pub report: TripReport,
    /// When the service stored it, RFC 3339 (UTC).
    pub received_at: String,
}

/// `GET /v1/trips` answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct TripList {
    /// Newest first.
    pub trips: Vec<StoredTrip>,
}

/// One entry of the plan log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct PlanLogRecord {
    pub plan_id: String,
    pub bus_id: String,
    /// When the plan was issued, RFC 3339 (UTC).
    pub issued_at: String,
    pub route_id: String,
    pub route_version: u64,
    pub vehicle_type: String,
    pub vehicle_type_version: u64,
    pub model_version: u64,
    /// The state the bus sent.
    pub position_s: f64,
    pub soc_bat: f64,
    pub soc_sc: f64,
    pub soh: f64,
    /// PLF predicted, and the PLF planned for.
    pub predicted_plf: f64,
    pub plf_used: f64,
    pub plf_source: PlfSource,
    /// The rule sent; absent when none was available.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rule: Option<Rule>,
    pub rule_source: RuleSource,
    /// Expected cost of the plan, USD.
    pub expected_cost_usd: f64,
    /// Service time of the request, ms.
    pub latency_ms: f64,
    /// The trip the request belonged to (absent in entries logged before it was kept).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trip_start: Option<String>,
    /// What that trip had done when the bus asked (absent when the bus sent none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trip_progress: Option<TripProgress>,
}

/// `GET /v1/plans` answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct PlanLogList {
    /// Newest first.
    pub plans: Vec<PlanLogRecord>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plan_request_round_trips_and_observed_plf_is_optional() {
        let text = r#"{"bus_id":"b1","route_id":"synthetic-1","trip_start":"2014-11-03T08:00:00+08:00",
            "position_s":12.5,"soc_bat":0.6,"soc_sc":0.8,"soh":1.0}"#;
        let req: PlanRequest = serde_json::from_str(text).unwrap();
        assert_eq!(req.observed_plf, None);
        assert_eq!(req.trip_progress, None);
        let back: PlanRequest =
            serde_json::from_str(&serde_json::to_string(&req).unwrap()).unwrap();
        assert_eq!(back, req);
        // Without progress the request serialises as an older client's did.
        assert!(!serde_json::to_string(&req)
            .unwrap()
            .contains("trip_progress"));
    }

    #[test]
    fn trip_progress_round_trips_and_rejects_unknown_fields() {
        let text = r#"{"bus_id":"b1","route_id":"r","trip_start":"2014-11-03T08:00:00+08:00",
            "position_s":120,"soc_bat":0.6,"soc_sc":0.8,"soh":1.0,
            "trip_progress":{"fallback_s":3,"rejected_plans":1,"plans_installed":2,"cost_usd":0.25}}"#;
        let req: PlanRequest = serde_json::from_str(text).unwrap();
        assert_eq!(
            req.trip_progress,
            Some(TripProgress {
                fallback_s: 3.0,
                rejected_plans: 1,
                plans_installed: 2,
                cost_usd: 0.25
            })
        );
        let back: PlanRequest =
            serde_json::from_str(&serde_json::to_string(&req).unwrap()).unwrap();
        assert_eq!(back, req);
        let typo = text.replace("cost_usd", "cost");
        assert!(serde_json::from_str::<PlanRequest>(&typo).is_err());
    }

    #[test]
    fn unknown_fields_are_rejected() {
        let text = r#"{"bus_id":"b1","route_id":"r","trip_start":"x","position_s":0,"soc_bat":0.6,
            "soc_sc":0.8,"soh":1.0,"socsc":0.8}"#;
        assert!(serde_json::from_str::<PlanRequest>(text).is_err());
    }

    #[test]
    fn the_rule_and_the_cost_are_flat_objects_on_the_wire() {
        let rule = PlanRule {
            rule: Rule {
                slope: 0.8,
                intercept_w: -1.5e4,
            },
            r2: 0.97,
            guards: SocGuards::DEFAULT,
        };
        let v = serde_json::to_value(rule).unwrap();
        assert_eq!(
            v,
            serde_json::json!({"slope": 0.8, "intercept_w": -1.5e4, "r2": 0.97,
                "soc_sc_low": 0.51, "soc_sc_high": 0.99})
        );
        assert_eq!(serde_json::from_value::<PlanRule>(v).unwrap(), rule);
        let cost = CostSplit {
            split: StageCost {
                aging_usd: 1.0,
                electric_usd: 0.5,
                penalty_usd: 0.0,
            },
            total_usd: 1.5,
            value_at_start_usd: 1.4,
        };
        let v = serde_json::to_value(cost).unwrap();
        assert_eq!(v["aging_usd"], 1.0);
        assert_eq!(v["total_usd"], 1.5);
        assert_eq!(serde_json::from_value::<CostSplit>(v).unwrap(), cost);
    }

    #[test]
    fn ids_are_checked_once_for_both_sides() {
        assert!(valid_route_id("china-cbdc_1.v2"));
        for bad in ["", ".", "..", ".hidden", "a/b", "a b", &"x".repeat(65)] {
            assert!(!valid_route_id(bad), "{bad:?} accepted");
        }
        assert!(valid_bus_id("bus 7 (depot B)"));
        assert!(!valid_bus_id("bus\n7"));
        assert!(!valid_bus_id(""));
        assert_eq!(
            "receding".parse::<PlanningMode>(),
            Ok(PlanningMode::Receding)
        );
        assert!("Shared".parse::<PlanningMode>().is_err());
    }

    #[test]
    fn error_body_has_the_documented_shape() {
        let body = ErrorBody {
            error: ErrorDetail {
                code: "out_of_range".into(),
                message: "m".into(),
                field: Some("soc_sc".into()),
            },
        };
        let v: serde_json::Value = serde_json::to_value(&body).unwrap();
        assert_eq!(v["error"]["field"], "soc_sc");
        assert_eq!(v["error"]["code"], "out_of_range");
    }
}
