//! The pipeline itself: condition → value table → roll-out from the bus's state → rule → answer.

use std::time::Instant;

use ems_api::{
    CostSplit, PlanResponse, PlanRule, PlfSource, RuleSource, SolverInfo, PLAN_POWER_RESOLUTION_W,
};
use ems_dp::{DpProblem, Plan, ValueTable};
use hess_model::{BusModel, StageCost};

use crate::config::PlannerConfig;
use crate::error::PlanError;
use crate::route::Route;
use crate::rule::fit_rule;
use crate::PlanningMode;

/// The slow state a value table is solved for: the demand's PLF, the battery's SOH and SOC
/// (held over the horizon for OCV, resistance and aging) and the charge-sustaining target.
/// A bus's SOC_sc and position are not part of it: one table answers every bus in the
/// condition.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TableCondition {
    /// Passenger load factor of the demand profile (fraction).
    pub plf: f64,
    /// Battery state of health (fraction; 1 = new).
    pub soh: f64,
    /// Battery SOC held over the horizon (fraction).
    pub soc_bat: f64,
    /// SOC_sc the terminal condition sustains (fraction).
    pub soc_sc_target: f64,
}

/// A value table with the condition it was solved for.
#[derive(Debug, Clone)]
pub struct SolvedTable {
    /// The backward pass's result.
    pub table: ValueTable,
    /// The exact condition it was solved for (a cache's bucket centre, say).
    pub condition: TableCondition,
    /// Wall time of the backward pass, ms.
    pub solve_ms: f64,
}

/// Where the value table of a plan comes from.
#[derive(Debug, Clone, Copy)]
pub enum TableSource<'a> {
    /// A full-trip table solved earlier (shared by every bus in its condition).
    Table(&'a SolvedTable),
    /// Solve a table over the next horizon for this bus's exact condition (block MPC).
    Receding,
}

/// The measured state of a bus's stores.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BusState {
    /// Battery SOC (fraction).
    pub soc_bat: f64,
    /// Supercapacitor SOC (fraction; inside the DP grid).
    pub soc_sc: f64,
    /// Battery state of health (fraction; 1 = new).
    pub soh: f64,
}

/// One plan to make.
#[derive(Debug, Clone, Copy)]
pub struct PlanInput<'a> {
    /// The route driven.
    pub route: &'a Route,
    /// Whole steps into the trip: the first step planned.
    pub start_step: usize,
    /// The bus's state there.
    pub state: BusState,
    /// The trip's charge-sustaining SOC_sc target (fraction).
    pub soc_sc_target: f64,
    /// The PLF to plan for (fraction): predicted, or measured on board.
    pub plf: f64,
    /// The bus's previous rule, kept when this horizon's fit is singular.
    pub previous_rule: Option<PlanRule>,
}

/// A planned horizon: the roll-out, the rule and the facts of its making.
#[derive(Debug, Clone)]
pub struct Planned {
    /// Trip step of the plan's first element (a receding table's step 0 is this step).
    pub start_step: usize,
    /// Version of the route planned on ([`Route::version`]).
    pub route_version: u64,
    /// The optimal trajectory from the bus's state.
    pub plan: Plan,
    /// The onboard rule; `None` only when the fit was singular and no previous rule exists.
    pub rule: Option<PlanRule>,
    /// Where the rule came from.
    pub rule_source: RuleSource,
    /// The condition the table was solved for.
    pub condition: TableCondition,
    /// How the table was obtained.
    pub mode: PlanningMode,
    /// Steps of the solved table (the full trip for a shared table).
    pub horizon_steps: usize,
    /// Wall time of the table's backward pass, ms (of the original solve when shared).
    pub solve_ms: f64,
    /// Wall time of the roll-out, ms.
    pub rollout_ms: f64,
}

/// What the caller knows of a plan that the pipeline does not (ids, the PLF's origin).
#[derive(Debug, Clone, PartialEq)]
pub struct PlanMeta {
    /// Unique id of the plan.
    pub plan_id: String,
    /// When it was made, RFC 3339.
    pub issued_at: String,
    /// The PLF the model predicted for the trip's hour.
    pub predicted_plf: f64,
    /// The model that predicted it.
    pub plf_model: String,
    /// Which PLF the plan was made for.
    pub plf_source: PlfSource,
    /// True when the table was solved earlier (for any bus).
    pub table_reused: bool,
    /// Send the whole planned horizon and the SOC_sc trajectory, not only the samples the
    /// controller reads ([`ems_api::PlanRequest::full_horizon`]).
    pub full_horizon: bool,
    /// Version of the PLF model that predicted `predicted_plf`.
    pub model_version: u64,
}

/// The pipeline for one bus model and one configuration.
#[derive(Debug, Clone)]
pub struct Planner {
    model: BusModel,
    config: PlannerConfig,
}

fn fraction(field: &'static str, x: f64, lo: f64, hi: f64) -> Result<f64, PlanError> {
    if x.is_finite() && (lo..=hi).contains(&x) {
        Ok(x)
    } else {
        Err(PlanError::BadInput {
            field,
            reason: format!("{x} must be a finite fraction in [{lo}, {hi}]"),
        })
    }
}

impl Planner {
    /// A planner for `model` with validated `config`.
    pub fn new(model: BusModel, config: PlannerConfig) -> Result<Self, PlanError> {
        config.validate()?;
        Ok(Self { model, config })
    }

    /// The bus model plans are made with.
    pub fn model(&self) -> &BusModel {
        &self.model
    }

    /// The settings.
    pub fn config(&self) -> &PlannerConfig {
        &self.config
    }

    /// The SOC_sc range a plan may start from (the DP grid), fractions.
    pub fn soc_sc_range(&self) -> (f64, f64) {
        (
            self.config.dp.grid.soc_sc_min,
            self.config.dp.grid.soc_sc_max,
        )
    }

    /// HESS demand of `route` at `plf`, W per step (eq. 1-2).
    pub fn demand_w(&self, route: &Route, plf: f64) -> Vec<f64> {
        self.model.vehicle.demand_profile_w(&route.cycle, plf)
    }

    fn check_condition(&self, c: &TableCondition) -> Result<(), PlanError> {
        let (lo, hi) = self.soc_sc_range();
        fraction("plf", c.plf, 0.0, 1.0)?;
        fraction("soh", c.soh, 0.0, 1.0)?;
        fraction("soc_bat", c.soc_bat, 0.0, 1.0)?;
        fraction("soc_sc_target", c.soc_sc_target, lo, hi)?;
        Ok(())
    }

    fn solve(&self, demand_w: &[f64], condition: TableCondition) -> Result<SolvedTable, PlanError> {
        self.check_condition(&condition)?;
        let t0 = Instant::now();
        let problem = DpProblem {
            model: &self.model,
            p_demand_w: demand_w,
            soc_bat: condition.soc_bat,
            q_loss: self.model.cost.aging().q_loss_from_soh(condition.soh),
            soc_sc_target: condition.soc_sc_target,
        };
        let table = ems_dp::solve(&problem, &self.config.dp)?;
        Ok(SolvedTable {
            table,
            condition,
            solve_ms: t0.elapsed().as_secs_f64() * 1e3,
        })
    }

    /// Solves the full-trip table of `route` in `condition`: the table a fleet shares.
    pub fn solve_full_trip(
        &self,
        route: &Route,
        condition: TableCondition,
    ) -> Result<SolvedTable, PlanError> {
        self.solve(&self.demand_w(route, condition.plf), condition)
    }

    /// Solves a full-trip table on a given demand profile (W per step), e.g. the *actual*
    /// demand for the perfect-knowledge DP of the comparison.
    pub fn solve_on_demand(
        &self,
        demand_w: &[f64],
        condition: TableCondition,
    ) -> Result<SolvedTable, PlanError> {
        self.solve(demand_w, condition)
    }

    fn check_input(&self, input: &PlanInput<'_>) -> Result<(), PlanError> {
        let steps = input.route.cycle.steps();
        if input.start_step >= steps {
            return Err(PlanError::BadInput {
                field: "position_s",
                reason: format!(
                    "{} is not inside the trip (0 <= position < {steps} s)",
                    input.start_step
                ),
            });
        }
        let (lo, hi) = self.soc_sc_range();
        fraction("soc_sc", input.state.soc_sc, lo, hi)?;
        Ok(())
    }

    /// Plans the next horizon for one bus from `source`'s table.
    pub fn plan(
        &self,
        input: &PlanInput<'_>,
        source: TableSource<'_>,
    ) -> Result<Planned, PlanError> {
        self.check_input(input)?;
        let horizon = self.config.horizon_s;
        let soc_sc = input.state.soc_sc;
        match source {
            TableSource::Table(solved) => {
                let t0 = Instant::now();
                let plan = solved.table.roll_out(input.start_step, soc_sc, horizon)?;
                let rollout_ms = t0.elapsed().as_secs_f64() * 1e3;
                Ok(self.finish(input, plan, solved, PlanningMode::Shared, rollout_ms))
            }
            TableSource::Receding => {
                let start = input.start_step;
                let end = start.saturating_add(horizon).min(input.route.cycle.steps());
                let demand = self.demand_w(input.route, input.plf);
                let solved = self.solve(
                    &demand[start..end],
                    TableCondition {
                        plf: input.plf,
                        soh: input.state.soh,
                        soc_bat: input.state.soc_bat,
                        soc_sc_target: input.soc_sc_target,
                    },
                )?;
                let t0 = Instant::now();
                let plan = solved.table.roll_out(0, soc_sc, horizon)?;
                let rollout_ms = t0.elapsed().as_secs_f64() * 1e3;
                Ok(self.finish(input, plan, &solved, PlanningMode::Receding, rollout_ms))
            }
        }
    }

    /// Fits the rule (or keeps the bus's previous one) and records how the plan was made.
    fn finish(
        &self,
        input: &PlanInput<'_>,
        plan: Plan,
        solved: &SolvedTable,
        mode: PlanningMode,
        rollout_ms: f64,
    ) -> Planned {
        let fit = fit_rule(
            &plan.p_demand_w(),
            &plan.p_sc_w(),
            self.config.min_demand_std_w,
        );
        let (rule, rule_source) = match (fit, input.previous_rule) {
            (Some(f), _) => (
                Some(PlanRule {
                    rule: f.rule,
                    r2: f.r2,
                    guards: self.config.guards,
                }),
                RuleSource::Fitted,
            ),
            (None, Some(previous)) => (Some(previous), RuleSource::PreviousKept),
            (None, None) => (None, RuleSource::Unavailable),
        };
        Planned {
            start_step: input.start_step,
            route_version: input.route.version,
            plan,
            rule,
            rule_source,
            condition: solved.condition,
            mode,
            horizon_steps: solved.table.steps(),
            solve_ms: solved.solve_ms,
            rollout_ms,
        }
    }
}

impl Planned {
    /// The expected cost of following the plan (the terminal condition counted as penalty
    /// when the plan reaches the end of the table).
    pub fn cost(&self) -> CostSplit {
        let c = self.plan.cost;
        let split = StageCost {
            penalty_usd: c.penalty_usd + self.plan.terminal_penalty_usd,
            ..c
        };
        CostSplit {
            split,
            total_usd: split.total_usd(),
            value_at_start_usd: self.plan.value_at_start_usd,
        }
    }

    /// The wire answer: the one place a plan becomes a [`PlanResponse`].
    ///
    /// What goes on the wire is what the controller reads: the samples inside `valid_for_s`
    /// (it never follows a reference past its validity, it asks again and falls back to the
    /// rule meanwhile), powers rounded to [`PLAN_POWER_RESOLUTION_W`] with the battery's the
    /// exact difference of the other two, and no SOC_sc trajectory — unless
    /// `meta.full_horizon` asks for all of it. The rule is fitted to the whole horizon
    /// before this, so it does not depend on what is sent.
    pub fn response(&self, planner: &Planner, meta: PlanMeta) -> PlanResponse {
        let dp = &planner.config.dp;
        let dt_s = dp.dt_s;
        let valid_for_s = planner.config.valid_for_s;
        let steps = self.plan.steps.len();
        let sent = if meta.full_horizon {
            steps
        } else {
            // valid_for_s > 0 and dt_s > 0 are checked with the config: at least one sample.
            ((valid_for_s / dt_s).ceil() as usize).min(steps)
        };
        let round = |w: f64| (w / PLAN_POWER_RESOLUTION_W).round() * PLAN_POWER_RESOLUTION_W;
        let p_demand_ref_w: Vec<f64> = self.plan.steps[..sent]
            .iter()
            .map(|s| round(s.p_demand_w))
            .collect();
        let p_sc_ref_w: Vec<f64> = self.plan.steps[..sent]
            .iter()
            .map(|s| round(s.p_sc_w))
            .collect();
        let p_bat_ref_w = p_demand_ref_w
            .iter()
            .zip(&p_sc_ref_w)
            .map(|(d, sc)| d - sc)
            .collect();
        let soc_sc_ref = if meta.full_horizon {
            self.plan.soc_sc.clone()
        } else {
            Vec::new()
        };
        PlanResponse {
            plan_id: meta.plan_id,
            issued_at: meta.issued_at,
            route_version: self.route_version,
            valid_for_s,
            dt_s,
            start_position_s: self.start_step as f64 * dt_s,
            predicted_plf: meta.predicted_plf,
            plf_model: meta.plf_model,
            plf_source: meta.plf_source,
            model_version: meta.model_version,
            p_demand_ref_w,
            p_bat_ref_w,
            p_sc_ref_w,
            soc_sc_ref,
            rule: self.rule,
            rule_source: self.rule_source,
            cost: self.cost(),
            solver: SolverInfo {
                mode: self.mode,
                soc_sc_points: dp.grid.soc_sc_points,
                control_levels: dp.grid.control_levels,
                horizon_steps: self.horizon_steps,
                solve_ms: self.solve_ms,
                rollout_ms: self.rollout_ms,
                table_reused: meta.table_reused,
                plf_planned: self.condition.plf,
                soh_planned: self.condition.soh,
                soc_bat_planned: self.condition.soc_bat,
                soc_sc_target: self.condition.soc_sc_target,
            },
        }
    }
}
