//! `ems-cloud`: the cloud planning service of the hybrid-bus energy management
//! strategy (paper §3.2, Fig. 9), beyond the paper in one respect: fleet sharing.
//!
//! A bus posts its state every 60 s to `POST /v1/plan`; the service predicts the
//! trip's passenger load factor ([`predict`]), computes the HESS demand of the
//! route, and answers battery/supercapacitor reference profiles for the next
//! 1200 s plus the onboard rule ([`planner`]). Full-trip DP value tables do not
//! depend on a bus's own state, so buses in the same condition share one
//! ([`cache`]); the paper's per-request receding-horizon DP stays as a mode.
//!
//! Modules: [`config`] (flags, `EMS_*` env, TOML), [`server`] (state, router,
//! graceful [`serve`]), [`api`] (handlers, validation, OpenAPI), [`error`]
//! (the JSON error body), [`routes`] (speed profiles), [`metrics`] (Prometheus).

pub mod admission;
pub mod api;
pub mod cache;
pub mod config;
pub mod error;
pub mod metrics;
pub mod planner;
pub mod predict;
pub mod routes;
pub mod server;

pub use api::{openapi_json, ApiDoc};
pub use config::{Args, Config, PlanningMode, PlfKind};
pub use planner::SolveHook;
pub use predict::{ConstantPlf, PlfModel, PlfPredictor};
pub use server::{router, serve, serve_state, shutdown_signal, AppState};
