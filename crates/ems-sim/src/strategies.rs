//! The strategies of §4.5 run in closed loop on a [`Plant`], plus the open-loop
//! runs of §4.1-4.2 (a plan made for one condition, executed in another).

use ems_dp::{Plan, ValueTable};
use ems_onboard::{pure_rule, ControllerConfig, Rule};
use ems_plan::{fit_rule, PlanError, Planner, PlannerConfig, Route, RuleFit, TableCondition};
use ems_plant::{Plant, PlantState, TimeSeries, TripCost};
use ems_trip::{LogicalTime, TripError, TripProbe, TripSpec};
use hess_model::{BusModel, DriveCycle};
use serde::{Deserialize, Serialize};

use crate::in_process::InProcessCloud;

/// Why a simulation could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error("scenario `{field}`: {reason}")]
    BadScenario { field: &'static str, reason: String },
    #[error("planner: {0}")]
    Plan(#[from] PlanError),
    #[error("onboard controller: {0}")]
    Controller(String),
    #[error(
        "rule extraction: the nominal DP trajectory has a constant demand, no rule can be fitted"
    )]
    NoRule,
}

impl From<ems_dp::DpError> for SimError {
    fn from(e: ems_dp::DpError) -> Self {
        SimError::Plan(e.into())
    }
}

impl From<TripError<PlanError>> for SimError {
    fn from(e: TripError<PlanError>) -> Self {
        match e {
            TripError::Source(p) => SimError::Plan(p),
            TripError::BadSpec { field, reason } => SimError::BadScenario { field, reason },
            TripError::Controller(c) => SimError::Controller(c.to_string()),
        }
    }
}

/// One trip to simulate.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// The route's speed profile.
    pub cycle: DriveCycle,
    /// Passenger load factor the bus actually carries (fraction).
    pub true_plf: f64,
    /// Passenger load factor the cloud predicted (fraction).
    pub predicted_plf: f64,
    /// Battery state of health (fraction; 1 = new).
    pub soh: f64,
    /// State at the start of the trip.
    pub start: PlantState,
}

impl Scenario {
    /// A trip on `cycle` from the comparison's start state ([`PlantState::TRIP_START`]) with a
    /// new battery.
    pub fn new(cycle: DriveCycle, true_plf: f64, predicted_plf: f64) -> Self {
        Self {
            cycle,
            true_plf,
            predicted_plf,
            soh: 1.0,
            start: PlantState::TRIP_START,
        }
    }

    fn validate(&self) -> Result<(), SimError> {
        let frac = |field, v: f64| {
            if v.is_finite() && (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(SimError::BadScenario {
                    field,
                    reason: format!("{v} must be a fraction in [0, 1]"),
                })
            }
        };
        frac("true_plf", self.true_plf)?;
        frac("predicted_plf", self.predicted_plf)?;
        frac("soh", self.soh)?;
        frac("start.soc_bat", self.start.soc_bat)?;
        frac("start.soc_sc", self.start.soc_sc)
    }

    /// The condition of a full-trip table at `plf` for this trip's battery and start state.
    pub fn condition(&self, plf: f64) -> TableCondition {
        TableCondition {
            plf,
            soh: self.soh,
            soc_bat: self.start.soc_bat,
            soc_sc_target: self.start.soc_sc,
        }
    }
}

/// Settings of a simulation; defaults are the paper's (README, "Conventions and defaults").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// The planning pipeline of the proposed strategy (DP grid, mode, horizon, plan
    /// validity, rule guards); the other strategies use its DP settings too.
    pub planner: PlannerConfig,
    /// How often the proposed strategy re-plans, s.
    pub replan_period_s: f64,
    /// Power of the post-trip supercapacitor settlement, W.
    pub settle_power_w: f64,
    /// PLF at which the pure rule-based strategy's rule is extracted.
    pub nominal_plf: f64,
    /// Onboard SOC guards and default rule.
    pub controller: ControllerConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            planner: PlannerConfig::default(),
            replan_period_s: ems_api::PLAN_PERIOD_S,
            settle_power_w: hess_model::SETTLEMENT_POWER_W,
            nominal_plf: 0.5,
            controller: ControllerConfig::default(),
        }
    }
}

/// The strategies compared in §4.5.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Strategy {
    /// Cloud DP on predicted demand + onboard correction (the paper's method).
    Proposed,
    /// One fixed DP-extracted rule, no prediction.
    RuleBased,
    /// Full-trip DP with perfect knowledge of the actual demand.
    OptimalDp,
    /// Supercapacitor unused.
    BatteryOnly,
}

impl Strategy {
    /// All four, in the order the reports print them.
    pub const ALL: [Strategy; 4] = [
        Strategy::Proposed,
        Strategy::RuleBased,
        Strategy::OptimalDp,
        Strategy::BatteryOnly,
    ];

    /// The name used in reports and JSON.
    pub fn name(self) -> &'static str {
        match self {
            Strategy::Proposed => "proposed",
            Strategy::RuleBased => "rule_based",
            Strategy::OptimalDp => "optimal_dp",
            Strategy::BatteryOnly => "battery_only",
        }
    }
}

/// What a strategy achieved on a trip.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StrategyResult {
    /// Which strategy.
    pub strategy: Strategy,
    /// Cost, settlement and SOC range of the trip.
    #[serde(flatten)]
    pub trip: TripCost,
    /// Number of cloud plans used (proposed strategy; 1 for a full-trip DP).
    pub plans: usize,
    /// The rule in force at the end of the trip (rule-based and proposed).
    pub rule: Option<Rule>,
    /// 1 Hz series of the trip.
    pub series: TimeSeries,
}

impl StrategyResult {
    fn from_plant(
        strategy: Strategy,
        plant: &Plant,
        target_soc_sc: f64,
        cfg: &SimConfig,
        plans: usize,
        rule: Option<Rule>,
    ) -> Self {
        Self {
            strategy,
            trip: plant.trip_cost(target_soc_sc, cfg.settle_power_w),
            plans,
            rule,
            series: plant.series().cloned().unwrap_or_default(),
        }
    }
}

pub use ems_plant::settle;

/// The planner of a simulation.
pub fn planner(model: &BusModel, cfg: &SimConfig) -> Result<Planner, SimError> {
    Ok(Planner::new(model.clone(), cfg.planner.clone())?)
}

/// Solves a full-trip DP on `demand` (the demand of `scenario`'s route at `plf`, W per step)
/// from the trip's start state, and rolls it out over the whole trip.
pub fn plan_full_trip(
    planner: &Planner,
    demand: &[f64],
    plf: f64,
    scenario: &Scenario,
) -> Result<(ValueTable, Plan), SimError> {
    let solved = planner.solve_on_demand(demand, scenario.condition(plf))?;
    let plan = solved
        .table
        .roll_out(0, scenario.start.soc_sc, usize::MAX)?;
    Ok((solved.table, plan))
}

/// Clamps the supercapacitor power to the plant's limits first and gives the
/// rest of the demand to the battery (which the plant clamps in turn).
fn apply_sc_power(plant: &mut Plant, p_demand_w: f64, p_sc_w: f64) {
    let lim = plant.limits();
    let p_sc = p_sc_w.clamp(lim.p_sc_min_w, lim.p_sc_max_w);
    plant.step(p_demand_w, p_demand_w - p_sc, p_sc);
}

/// Executes a planned supercapacitor power profile open-loop against an
/// actual demand (the battery takes the difference): how §4.1-4.2 test a
/// strategy generated for one condition in another.
pub fn open_loop_run(
    model: &BusModel,
    actual_demand: &[f64],
    p_sc_plan_w: &[f64],
    start: PlantState,
    q_loss_actual: f64,
    cfg: &SimConfig,
    strategy: Strategy,
) -> StrategyResult {
    let dt_s = cfg.planner.dp.dt_s;
    let mut plant = Plant::new(model.clone(), start, q_loss_actual, dt_s).recording();
    for (&d, &p_sc) in actual_demand.iter().zip(p_sc_plan_w) {
        apply_sc_power(&mut plant, d, p_sc);
    }
    StrategyResult::from_plant(strategy, &plant, start.soc_sc, cfg, 1, None)
}

fn fit(plan: &Plan, cfg: &SimConfig) -> Result<RuleFit, SimError> {
    fit_rule(
        &plan.p_demand_w(),
        &plan.p_sc_w(),
        cfg.planner.min_demand_std_w,
    )
    .ok_or(SimError::NoRule)
}

/// The fixed rule of the pure rule-based strategy: fitted to a full-trip DP on
/// the route at the nominal PLF.
pub fn nominal_rule(
    model: &BusModel,
    scenario: &Scenario,
    cfg: &SimConfig,
) -> Result<Rule, SimError> {
    let planner = planner(model, cfg)?;
    let demand = model
        .vehicle
        .demand_profile_w(&scenario.cycle, cfg.nominal_plf);
    let (_, plan) = plan_full_trip(&planner, &demand, cfg.nominal_plf, scenario)?;
    Ok(fit(&plan, cfg)?.rule)
}

/// A rule of Table 4.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RulePoint {
    /// PLF of the DP the rule was fitted to.
    pub plf: f64,
    /// The rule and its fit (`slope`, `intercept_w` in W, `r2`).
    #[serde(flatten)]
    pub fit: RuleFit,
}

/// Table 4: the rule fitted to a full-trip DP on `cycle` at each PLF (new battery, from `start`).
pub fn rule_table(
    model: &BusModel,
    cycle: &DriveCycle,
    plfs: &[f64],
    start: PlantState,
    cfg: &SimConfig,
) -> Result<Vec<RulePoint>, SimError> {
    let planner = planner(model, cfg)?;
    let scenario = Scenario {
        start,
        ..Scenario::new(cycle.clone(), 0.0, 0.0)
    };
    plfs.iter()
        .map(|&plf| {
            let demand = model.vehicle.demand_profile_w(cycle, plf);
            let (_, plan) = plan_full_trip(&planner, &demand, plf, &scenario)?;
            Ok(RulePoint {
                plf,
                fit: fit(&plan, cfg)?,
            })
        })
        .collect()
}

/// Checks the settings a closed-loop run depends on.
fn check(scenario: &Scenario, cfg: &SimConfig) -> Result<(), SimError> {
    scenario.validate()?;
    cfg.planner.validate()?;
    // Horizons and re-plan periods count steps of the drive cycle; the DP must
    // use the cycle's own step.
    if (cfg.planner.dp.dt_s - scenario.cycle.dt_s()).abs() > 1e-12 {
        return Err(SimError::BadScenario {
            field: "planner.dp.dt_s",
            reason: format!(
                "{} s differs from the drive cycle's step {} s",
                cfg.planner.dp.dt_s,
                scenario.cycle.dt_s()
            ),
        });
    }
    // A re-plan period longer than a plan's validity would leave the trip on its rule
    // between plans.
    let period = cfg.replan_period_s;
    if !(period.is_finite() && period >= cfg.planner.dp.dt_s && period <= cfg.planner.valid_for_s) {
        return Err(SimError::BadScenario {
            field: "replan_period_s",
            reason: format!(
                "{period} s must be at least one step and at most the plan validity {} s",
                cfg.planner.valid_for_s
            ),
        });
    }
    Ok(())
}

/// The proposed strategy with its plans made on a table solved for `table` (shared mode) —
/// e.g. a cache's bucket centre next to the trip's own condition: how much a trip loses when
/// the cloud answers it from a neighbouring condition's table (the `buckets` study of
/// `ems-lab`). In receding mode `table.plf` is the PLF planned for.
pub fn run_proposed_on_table(
    model: &BusModel,
    scenario: &Scenario,
    cfg: &SimConfig,
    table: TableCondition,
) -> Result<StrategyResult, SimError> {
    check(scenario, cfg)?;
    let q_loss = model.cost.aging().q_loss_from_soh(scenario.soh);
    let actual = model
        .vehicle
        .demand_profile_w(&scenario.cycle, scenario.true_plf);
    let mut plant =
        Plant::new(model.clone(), scenario.start, q_loss, cfg.planner.dp.dt_s).recording();
    let (plans, rule) = run_proposed(model, scenario, cfg, &actual, &mut plant, table)?;
    Ok(StrategyResult::from_plant(
        Strategy::Proposed,
        &plant,
        scenario.start.soc_sc,
        cfg,
        plans,
        Some(rule),
    ))
}

/// The proposed strategy: the shared trip loop against the pipeline in process.
fn run_proposed(
    model: &BusModel,
    scenario: &Scenario,
    cfg: &SimConfig,
    actual: &[f64],
    plant: &mut Plant,
    table: TableCondition,
) -> Result<(usize, Rule), SimError> {
    let planner = planner(model, cfg)?;
    let route = Route {
        id: scenario.cycle.name().to_owned(),
        version: 1,
        cycle: scenario.cycle.clone(),
    };
    let mut cloud = InProcessCloud::new(&planner, &route, table)?;
    let dt_s = cfg.planner.dp.dt_s;
    let spec = TripSpec {
        bus_id: "simulated".into(),
        route_id: route.id.clone(),
        trip_start: String::new(),
        soh: scenario.soh,
        observed_plf: None,
        soc_sc_target: scenario.start.soc_sc,
        first_step: 0,
        last_step: actual.len(),
        dt_s,
        poll_every_steps: ((cfg.replan_period_s / dt_s).round() as usize).max(1),
        controller: cfg.controller.clone(),
        route_version: Some(route.version),
        route_steps: Some(scenario.cycle.steps()),
    };
    let log = ems_trip::run_ready(ems_trip::drive(
        &spec,
        actual,
        plant,
        &mut cloud,
        &mut LogicalTime,
        &TripProbe::default(),
    ))?;
    Ok((log.plans_installed as usize, log.final_rule))
}

/// Runs one strategy on a trip in closed loop.
pub fn run_strategy(
    strategy: Strategy,
    model: &BusModel,
    scenario: &Scenario,
    cfg: &SimConfig,
) -> Result<StrategyResult, SimError> {
    check(scenario, cfg)?;
    let q_loss = model.cost.aging().q_loss_from_soh(scenario.soh);
    let actual = model
        .vehicle
        .demand_profile_w(&scenario.cycle, scenario.true_plf);
    let target = scenario.start.soc_sc;
    let dt_s = cfg.planner.dp.dt_s;
    let mut plant = Plant::new(model.clone(), scenario.start, q_loss, dt_s).recording();
    let (plans, rule) = match strategy {
        Strategy::BatteryOnly => {
            for &d in &actual {
                apply_sc_power(&mut plant, d, 0.0);
            }
            (0, None)
        }
        Strategy::OptimalDp => {
            let planner = planner(model, cfg)?;
            let (table, _) = plan_full_trip(&planner, &actual, scenario.true_plf, scenario)?;
            // Feedback on the table: the optimal first control from the actual state.
            let grid = table.soc_grid();
            let (lo, hi) = (grid[0], grid[grid.len() - 1]);
            for (k, &d) in actual.iter().enumerate() {
                let x = plant.state().soc_sc.clamp(lo, hi);
                let first = table.roll_out(k, x, 1)?;
                apply_sc_power(&mut plant, d, first.steps[0].p_sc_w);
            }
            (1, None)
        }
        Strategy::RuleBased => {
            let rule = nominal_rule(model, scenario, cfg)?;
            for &d in &actual {
                let lim = plant.limits();
                let split = pure_rule(d, rule, plant.state().soc_sc, &cfg.controller, &lim);
                plant.step(d, split.p_bat_w, split.p_sc_w);
            }
            (0, Some(rule))
        }
        Strategy::Proposed => {
            let table = scenario.condition(scenario.predicted_plf);
            let (plans, rule) = run_proposed(model, scenario, cfg, &actual, &mut plant, table)?;
            (plans, Some(rule))
        }
    };
    Ok(StrategyResult::from_plant(
        strategy, &plant, target, cfg, plans, rule,
    ))
}
