//! The strategies of §4.5 run in closed loop on a [`Plant`], plus the open-loop
//! runs of §4.1-4.2 (a plan made for one condition, executed in another).

use ems_dp::{fit_rule, solve, DpConfig, DpError, DpProblem, Plan, ValueTable};
use ems_onboard::{pure_rule, ControllerConfig, OnboardController, Reference, Rule};
use hess_model::{BusModel, DriveCycle, StageCost};
use serde::{Deserialize, Serialize};

use ems_plant::{Plant, PlantState, TimeSeries};

/// Why a simulation could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error("scenario `{field}`: {reason}")]
    BadScenario { field: &'static str, reason: String },
    #[error("planner: {0}")]
    Dp(#[from] DpError),
    #[error("onboard controller: {0}")]
    Controller(String),
    #[error(
        "rule extraction: the nominal DP trajectory has a constant demand, no rule can be fitted"
    )]
    NoRule,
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
    /// A trip on `cycle` with SPEC.md's start state (SOC_bat 0.60, SOC_sc 0.80) and a new battery.
    pub fn new(cycle: DriveCycle, true_plf: f64, predicted_plf: f64) -> Self {
        Self {
            cycle,
            true_plf,
            predicted_plf,
            soh: 1.0,
            start: PlantState {
                soc_bat: 0.60,
                soc_sc: 0.80,
            },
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
}

/// How the proposed strategy's cloud plans.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlanningMode {
    /// The paper's block MPC: a new DP over the next `horizon_s` at every re-plan.
    Receding,
    /// One full-trip value table on the predicted demand, rolled out from the
    /// actual state at every re-plan (the table a fleet can share).
    SharedTable,
}

/// Settings of a simulation; defaults from SPEC.md.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// DP grid and weights.
    pub dp: DpConfig,
    /// Planning horizon, s (= steps of the 1 Hz drive cycle).
    pub horizon_s: usize,
    /// Re-plan period, s (= steps; the onboard controller follows each plan this long).
    pub replan_s: usize,
    /// Power of the post-trip supercapacitor settlement, W.
    pub settle_power_w: f64,
    /// PLF at which the pure rule-based strategy's rule is extracted.
    pub nominal_plf: f64,
    /// Onboard SOC guards and default rule.
    pub controller: ControllerConfig,
    /// Planning mode of the proposed strategy.
    pub planning: PlanningMode,
    /// Below this demand standard deviation (W) a horizon's rule fit is singular
    /// and the previous rule is kept.
    pub min_demand_std_w: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            dp: DpConfig::default(),
            horizon_s: 1200,
            replan_s: 60,
            settle_power_w: 20_000.0,
            nominal_plf: 0.5,
            controller: ControllerConfig::default(),
            planning: PlanningMode::Receding,
            min_demand_std_w: 1_000.0,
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
    /// Cost of the trip itself, USD, split.
    pub raw: StageCost,
    /// Cost of bringing SOC_sc back to its start value afterwards, USD.
    pub settlement: StageCost,
    /// Raw + settlement, USD: the figure strategies are compared on.
    pub settled_usd: f64,
    /// SOC_sc at the end of the trip (before settlement).
    pub end_soc_sc: f64,
    /// Lowest SOC_sc during the trip.
    pub soc_sc_min: f64,
    /// Highest SOC_sc during the trip.
    pub soc_sc_max: f64,
    /// Highest battery C-rate.
    pub peak_c_rate: f64,
    /// Demand neither store could serve, J (0 in normal operation).
    pub unserved_j: f64,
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
        let settlement = settle(plant, target_soc_sc, cfg.settle_power_w);
        let raw = plant.total();
        let (soc_sc_min, soc_sc_max) = plant.soc_sc_range();
        Self {
            strategy,
            raw,
            settlement,
            settled_usd: raw.total_usd() + settlement.total_usd(),
            end_soc_sc: plant.state().soc_sc,
            soc_sc_min,
            soc_sc_max,
            peak_c_rate: plant.peak_c_rate(),
            unserved_j: plant.unserved_j(),
            plans,
            rule,
            series: plant.series().cloned().unwrap_or_default(),
        }
    }
}

pub use ems_plant::settle;

/// Solves a full-trip DP on `demand` from `start` and rolls it out.
pub fn plan_full_trip(
    model: &BusModel,
    demand: &[f64],
    start: PlantState,
    q_loss: f64,
    cfg: &SimConfig,
) -> Result<(ValueTable, Plan), SimError> {
    let problem = DpProblem {
        model,
        p_demand_w: demand,
        soc_bat: start.soc_bat,
        q_loss,
        soc_sc_target: start.soc_sc,
    };
    let table = solve(&problem, &cfg.dp)?;
    let plan = table.roll_out(0, start.soc_sc, usize::MAX)?;
    Ok((table, plan))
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
    let mut plant = Plant::new(model.clone(), start, q_loss_actual, cfg.dp.dt_s).recording();
    for (&d, &p_sc) in actual_demand.iter().zip(p_sc_plan_w) {
        apply_sc_power(&mut plant, d, p_sc);
    }
    StrategyResult::from_plant(strategy, &plant, start.soc_sc, cfg, 1, None)
}

/// The fixed rule of the pure rule-based strategy: fitted to a full-trip DP on
/// the route at the nominal PLF.
pub fn nominal_rule(
    model: &BusModel,
    scenario: &Scenario,
    cfg: &SimConfig,
) -> Result<Rule, SimError> {
    let q_loss = model.cost.aging().q_loss_from_soh(scenario.soh);
    let demand = model
        .vehicle
        .demand_profile_w(&scenario.cycle, cfg.nominal_plf);
    let (_, plan) = plan_full_trip(model, &demand, scenario.start, q_loss, cfg)?;
    let fit = fit_rule(&plan.p_demand_w(), &plan.p_sc_w(), cfg.min_demand_std_w)
        .ok_or(SimError::NoRule)?;
    Ok(Rule {
        slope: fit.slope,
        intercept_w: fit.intercept_w,
    })
}

/// A rule of Table 4.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RulePoint {
    /// PLF of the DP the rule was fitted to.
    pub plf: f64,
    /// Slope a.
    pub slope: f64,
    /// Intercept b, W.
    pub intercept_w: f64,
    /// R² of the fit.
    pub r2: f64,
}

/// Table 4: the rule fitted to a full-trip DP on `cycle` at each PLF.
pub fn rule_table(
    model: &BusModel,
    cycle: &DriveCycle,
    plfs: &[f64],
    start: PlantState,
    cfg: &SimConfig,
) -> Result<Vec<RulePoint>, SimError> {
    let q_loss = model.cost.aging().q_loss_from_soh(1.0);
    plfs.iter()
        .map(|&plf| {
            let demand = model.vehicle.demand_profile_w(cycle, plf);
            let (_, plan) = plan_full_trip(model, &demand, start, q_loss, cfg)?;
            let fit = fit_rule(&plan.p_demand_w(), &plan.p_sc_w(), cfg.min_demand_std_w)
                .ok_or(SimError::NoRule)?;
            Ok(RulePoint {
                plf,
                slope: fit.slope,
                intercept_w: fit.intercept_w,
                r2: fit.r2,
            })
        })
        .collect()
}

/// Runs one strategy on a trip in closed loop.
pub fn run_strategy(
    strategy: Strategy,
    model: &BusModel,
    scenario: &Scenario,
    cfg: &SimConfig,
) -> Result<StrategyResult, SimError> {
    scenario.validate()?;
    if cfg.replan_s == 0 || cfg.horizon_s == 0 || cfg.replan_s > cfg.horizon_s {
        return Err(SimError::BadScenario {
            field: "replan_s/horizon_s",
            reason: format!(
                "need 0 < replan_s <= horizon_s, got {} and {}",
                cfg.replan_s, cfg.horizon_s
            ),
        });
    }
    // Horizons and re-plan periods count steps of the drive cycle; the DP must
    // use the cycle's own step.
    if (cfg.dp.dt_s - scenario.cycle.dt_s()).abs() > 1e-12 {
        return Err(SimError::BadScenario {
            field: "dp.dt_s",
            reason: format!(
                "{} s differs from the drive cycle's step {} s",
                cfg.dp.dt_s,
                scenario.cycle.dt_s()
            ),
        });
    }
    let q_loss = model.cost.aging().q_loss_from_soh(scenario.soh);
    let actual = model
        .vehicle
        .demand_profile_w(&scenario.cycle, scenario.true_plf);
    let n = actual.len();
    let target = scenario.start.soc_sc;
    let mut plant = Plant::new(model.clone(), scenario.start, q_loss, cfg.dp.dt_s).recording();
    match strategy {
        Strategy::BatteryOnly => {
            for &d in &actual {
                apply_sc_power(&mut plant, d, 0.0);
            }
            Ok(StrategyResult::from_plant(
                strategy, &plant, target, cfg, 0, None,
            ))
        }
        Strategy::OptimalDp => {
            let (table, _) = plan_full_trip(model, &actual, scenario.start, q_loss, cfg)?;
            // Feedback on the table: the optimal first control from the actual state.
            for (k, &d) in actual.iter().enumerate() {
                let grid = table.soc_grid();
                let x = plant.state().soc_sc.clamp(grid[0], grid[grid.len() - 1]);
                let first = table.roll_out(k, x, 1)?;
                apply_sc_power(&mut plant, d, first.steps[0].p_sc_w);
            }
            Ok(StrategyResult::from_plant(
                strategy, &plant, target, cfg, 1, None,
            ))
        }
        Strategy::RuleBased => {
            let rule = nominal_rule(model, scenario, cfg)?;
            for &d in &actual {
                let lim = plant.limits();
                let split = pure_rule(d, rule, plant.state().soc_sc, &cfg.controller, &lim);
                plant.step(d, split.p_bat_w, split.p_sc_w);
            }
            Ok(StrategyResult::from_plant(
                strategy,
                &plant,
                target,
                cfg,
                0,
                Some(rule),
            ))
        }
        Strategy::Proposed => {
            let predicted = model
                .vehicle
                .demand_profile_w(&scenario.cycle, scenario.predicted_plf);
            let shared = match cfg.planning {
                PlanningMode::SharedTable => {
                    Some(plan_full_trip(model, &predicted, scenario.start, q_loss, cfg)?.0)
                }
                PlanningMode::Receding => None,
            };
            let mut ctrl = OnboardController::new(cfg.controller.clone())
                .map_err(|e| SimError::Controller(e.to_string()))?;
            let mut plans = 0;
            for k in 0..n {
                if k % cfg.replan_s == 0 {
                    let state = plant.state();
                    let plan = match &shared {
                        Some(table) => table.roll_out(
                            k,
                            state.soc_sc.max(table.soc_grid()[0]),
                            cfg.horizon_s,
                        )?,
                        None => {
                            let end = (k + cfg.horizon_s).min(n);
                            let problem = DpProblem {
                                model,
                                p_demand_w: &predicted[k..end],
                                soc_bat: state.soc_bat,
                                q_loss,
                                soc_sc_target: target,
                            };
                            let table = solve(&problem, &cfg.dp)?;
                            table.roll_out(
                                0,
                                state.soc_sc.max(table.soc_grid()[0]),
                                cfg.horizon_s,
                            )?
                        }
                    };
                    plans += 1;
                    let rule = fit_rule(&plan.p_demand_w(), &plan.p_sc_w(), cfg.min_demand_std_w)
                        .map(|f| Rule {
                            slope: f.slope,
                            intercept_w: f.intercept_w,
                        })
                        .unwrap_or_else(|| ctrl.last_rule());
                    let reference = Reference {
                        start_s: k as f64 * cfg.dp.dt_s,
                        dt_s: cfg.dp.dt_s,
                        valid_for_s: cfg.replan_s as f64 * cfg.dp.dt_s,
                        p_demand_ref_w: plan.p_demand_w(),
                        p_bat_ref_w: plan.p_bat_w(),
                        p_sc_ref_w: plan.p_sc_w(),
                        rule,
                    };
                    ctrl.install_reference(reference)
                        .map_err(|e| SimError::Controller(e.to_string()))?;
                }
                let lim = plant.limits();
                let split = ctrl.step(
                    k as f64 * cfg.dp.dt_s,
                    actual[k],
                    plant.state().soc_sc,
                    &lim,
                );
                plant.step(actual[k], split.p_bat_w, split.p_sc_w);
            }
            let rule = Some(ctrl.last_rule());
            Ok(StrategyResult::from_plant(
                strategy, &plant, target, cfg, plans, rule,
            ))
        }
    }
}
