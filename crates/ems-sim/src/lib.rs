//! Closed-loop simulation of a bus trip under the energy management strategies
//! the paper compares (§4.1, §4.2, §4.5; README "How the strategies are compared").
//!
//! A [`Plant`] integrates the *actual* battery and supercapacitor states with
//! the full, SOC-dependent models, while a strategy decides the split each
//! second:
//!
//! * **proposed** — the cloud re-plans every 60 s with a DP over 1200 s on the
//!   *predicted* demand from the actual state; the onboard controller follows
//!   the reference against the *actual* demand (Fig. 9, 12);
//! * **rule-based** — one fixed rule fitted offline to a full-trip DP at a
//!   nominal PLF, no prediction, same SOC guards;
//! * **optimal DP** — full-trip DP on the actual demand (perfect knowledge);
//! * **battery only** — `P_sc = 0`, a floor.
//!
//! Costs are compared *settled*: after the trip the supercapacitor is brought
//! back to its start SOC at a fixed power from (or into) the battery.
//!
//! The proposed strategy is not simulated by a loop of its own: it is the vehicle's trip loop
//! (`ems-trip`) with the planning pipeline (`ems-plan`) answering in process
//! ([`InProcessCloud`]), the same two pieces the bus and the cloud run over HTTP.

pub mod experiments;
mod in_process;
mod strategies;

pub use ems_plan::{PlannerConfig, PlanningMode, TableCondition};
pub use ems_plant::{Plant, PlantState, StepRecord, TimeSeries, TripCost};
pub use in_process::InProcessCloud;
pub use strategies::{
    nominal_rule, open_loop_run, plan_full_trip, planner, rule_table, run_proposed_on_table,
    run_strategy, settle, RulePoint, Scenario, SimConfig, SimError, Strategy, StrategyResult,
};
