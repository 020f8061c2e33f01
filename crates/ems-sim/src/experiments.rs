//! The paper's experiments as one report: Table 4 (rules by PLF), §4.1 (aging
//! effect), §4.2 (loading effect) and §4.5 (strategy comparison).

use hess_model::{BusModel, DriveCycle};
use serde::{Deserialize, Serialize};

use crate::strategies::{
    open_loop_run, plan_full_trip, planner, rule_table, run_strategy, RulePoint, Scenario,
    SimConfig, SimError, Strategy, StrategyResult,
};
use ems_plant::PlantState;

/// The cycle a report is about.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CycleSummary {
    pub name: String,
    pub steps: usize,
    pub distance_m: f64,
}

/// A strategy planned for one condition and run in another (§4.1-4.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EffectReport {
    /// Settled cost of the plan made for the true condition, USD.
    pub cost_planned_right_usd: f64,
    /// Settled cost of the plan made for the wrong condition, USD.
    pub cost_planned_wrong_usd: f64,
    /// Extra cost of the wrong plan, percent.
    pub extra_cost_pct: f64,
    /// The two runs (right plan, wrong plan), for plots.
    #[serde(skip)]
    pub runs: Vec<StrategyResult>,
}

/// One row of the §4.5 comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ComparisonReport {
    pub true_plf: f64,
    pub predicted_plf: f64,
    /// Results in the order of [`Strategy::ALL`].
    pub results: Vec<StrategyResult>,
}

impl ComparisonReport {
    /// Settled cost of a strategy relative to the optimal DP, percent.
    pub fn vs_optimal_pct(&self, r: &StrategyResult) -> f64 {
        let opt = self
            .results
            .iter()
            .find(|x| x.strategy == Strategy::OptimalDp)
            .map_or(f64::NAN, |x| x.trip.settled_usd);
        (r.trip.settled_usd - opt) / opt * 100.0
    }
}

/// Everything `ems-lab reproduce` prints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReproduceReport {
    pub cycle: CycleSummary,
    pub rules: Vec<RulePoint>,
    pub loading_effect: EffectReport,
    pub aging_effect: EffectReport,
    pub comparison: Vec<ComparisonReport>,
}

/// A unit of work, reported to a progress callback.
pub type Progress<'a> = &'a (dyn Fn(&str) + Sync);

fn effect(right: StrategyResult, wrong: StrategyResult) -> EffectReport {
    EffectReport {
        cost_planned_right_usd: right.trip.settled_usd,
        cost_planned_wrong_usd: wrong.trip.settled_usd,
        extra_cost_pct: (wrong.trip.settled_usd - right.trip.settled_usd) / right.trip.settled_usd
            * 100.0,
        runs: vec![right, wrong],
    }
}

/// A full-trip DP planned on `planned_demand` (at PLF `plf_planned`) for a battery of
/// `soh_planned`, executed open loop on `actual_demand` with a battery of `soh_actual`.
#[allow(clippy::too_many_arguments)]
fn plan_then_run(
    model: &BusModel,
    cycle: &DriveCycle,
    planned_demand: &[f64],
    plf_planned: f64,
    soh_planned: f64,
    actual_demand: &[f64],
    soh_actual: f64,
    start: PlantState,
    cfg: &SimConfig,
) -> Result<StrategyResult, SimError> {
    let planner = planner(model, cfg)?;
    let scenario = Scenario {
        soh: soh_planned,
        start,
        ..Scenario::new(cycle.clone(), plf_planned, plf_planned)
    };
    let (_, plan) = plan_full_trip(&planner, planned_demand, plf_planned, &scenario)?;
    Ok(open_loop_run(
        model,
        actual_demand,
        &plan.p_sc_w(),
        start,
        model.cost.aging().q_loss_from_soh(soh_actual),
        cfg,
        Strategy::OptimalDp,
    ))
}

/// §4.2: DP plans at PLF 1.0 and 0.0, both executed at PLF 1.0 (new battery).
pub fn loading_effect(
    model: &BusModel,
    cycle: &DriveCycle,
    start: PlantState,
    cfg: &SimConfig,
) -> Result<EffectReport, SimError> {
    let actual = model.vehicle.demand_profile_w(cycle, 1.0);
    let empty = model.vehicle.demand_profile_w(cycle, 0.0);
    Ok(effect(
        plan_then_run(model, cycle, &actual, 1.0, 1.0, &actual, 1.0, start, cfg)?,
        plan_then_run(model, cycle, &empty, 0.0, 1.0, &actual, 1.0, start, cfg)?,
    ))
}

/// §4.1: DP plans at SOH 100 % and 0 % (PLF 1.0), both executed at SOH 100 %.
pub fn aging_effect(
    model: &BusModel,
    cycle: &DriveCycle,
    start: PlantState,
    cfg: &SimConfig,
) -> Result<EffectReport, SimError> {
    let actual = model.vehicle.demand_profile_w(cycle, 1.0);
    Ok(effect(
        plan_then_run(model, cycle, &actual, 1.0, 1.0, &actual, 1.0, start, cfg)?,
        plan_then_run(model, cycle, &actual, 1.0, 0.0, &actual, 1.0, start, cfg)?,
    ))
}

/// Runs every experiment on `cycle` with the (true, predicted) PLF pairs.
pub fn reproduce(
    model: &BusModel,
    cycle: &DriveCycle,
    pairs: &[(f64, f64)],
    cfg: &SimConfig,
    progress: Progress<'_>,
) -> Result<ReproduceReport, SimError> {
    let start = PlantState::TRIP_START;
    progress("rules (Table 4)");
    let plfs: Vec<f64> = (0..=5).map(|i| i as f64 * 0.2).collect();
    let rules = rule_table(model, cycle, &plfs, start, cfg)?;
    progress("loading effect (§4.2)");
    let loading_effect = loading_effect(model, cycle, start, cfg)?;
    progress("aging effect (§4.1)");
    let aging_effect = aging_effect(model, cycle, start, cfg)?;
    let mut comparison = Vec::new();
    for &(t, p) in pairs {
        let scenario = Scenario::new(cycle.clone(), t, p);
        let mut results = Vec::new();
        for s in Strategy::ALL {
            progress(&format!("comparison PLF {t:.2}/{p:.2}: {}", s.name()));
            results.push(run_strategy(s, model, &scenario, cfg)?);
        }
        comparison.push(ComparisonReport {
            true_plf: t,
            predicted_plf: p,
            results,
        });
    }
    Ok(ReproduceReport {
        cycle: CycleSummary {
            name: cycle.name().to_string(),
            steps: cycle.steps(),
            distance_m: cycle.distance_m(),
        },
        rules,
        loading_effect,
        aging_effect,
        comparison,
    })
}
