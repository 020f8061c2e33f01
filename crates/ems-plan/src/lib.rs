//! The planning pipeline of the cloud-planned energy management strategy (paper §3.2, Fig. 9),
//! written once and used by both the cloud service (`ems-cloud`) and the simulator (`ems-sim`).
//!
//! Given a route's speed profile, the bus model, a passenger load factor (PLF), the bus's
//! state and the planning mode, [`Planner::plan`] produces a [`Planned`] horizon: the reference
//! power profiles of the next horizon (a roll-out of a DP value table), the linear rule
//! `P_sc = a·P_demand + b` fitted to it (or the bus's previous rule when the fit is singular),
//! and the expected cost. Where the value table comes from is the [`TableSource`]:
//!
//! * [`TableSource::Table`] — a full-trip table solved once for a condition
//!   ([`Planner::solve_full_trip`]) and rolled out from any bus's position and SOC_sc; a fleet
//!   shares it (the cloud caches it, keyed by bucketed conditions);
//! * [`TableSource::Receding`] — the paper's block MPC: a DP over `[position, position +
//!   horizon)` with the bus's exact battery state, rolled out from its SOC_sc.
//!
//! The crate is synchronous and knows nothing of HTTP, thread pools or caches: the cloud wraps
//! it with those, the simulator calls it directly. The wire answer is built in exactly one
//! place, [`Planned::response`], so a plan made in process and one received over HTTP are the
//! same value.

mod buckets;
mod config;
mod error;
mod pipeline;
mod route;
mod rule;

pub use buckets::{BucketKey, TableBuckets, FINE_TARGET_BUCKET, MIN_WEAR};
pub use config::{PlannerConfig, MIN_DEMAND_STD_W};
pub use ems_api::PlanningMode;
pub use error::PlanError;
pub use pipeline::{
    BusState, PlanInput, PlanMeta, Planned, Planner, SolvedTable, TableCondition, TableSource,
};
pub use route::Route;
pub use rule::{fit_rule, RuleFit};
