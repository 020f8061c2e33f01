//! `ems-cloud`: the cloud planning service of the hybrid-bus energy management
//! strategy (paper §3.2, Fig. 9), beyond the paper in two respects: fleet sharing and a
//! durable fleet service.
//!
//! A bus posts its state every 60 s to `POST /v1/plan`; the service predicts the
//! trip's passenger load factor ([`predict`]), computes the HESS demand of the
//! route for the bus's vehicle type ([`vehicles`]), and answers battery/supercapacitor
//! reference profiles for the next 1200 s plus the onboard rule ([`planner`]). Full-trip DP
//! value tables do not depend on a bus's own state, so buses in the same condition share one
//! ([`cache`]); the paper's per-request receding-horizon DP stays as a mode. At the end of a
//! trip the bus posts its report (`POST /v1/trips`).
//!
//! State lives in a store (`ems-store`: SQLite by default, PostgreSQL when replicas share
//! it): routes with every version ([`routes`]), vehicle types, PLF models ([`models`]), the
//! plan log ([`planlog`], best effort, written in batches off the request path) and trip
//! reports (acknowledged once durable).
//!
//! The loop back from the fleet: operators post hourly boardings and weather, buses their
//! measured loads ([`observations`]); the model retrains on them on a schedule and on demand,
//! a candidate replaces the active model only if it is not worse on recent days, and the
//! current day's predictions may be nowcast from its earlier hours ([`learning`]).
//!
//! Modules: [`config`] (flags, `EMS_*` env, TOML), [`auth`] (bearer tokens and roles),
//! [`server`] (state, router and layers, accept loop, bounded graceful shutdown), [`api`]
//! (handlers, validation, OpenAPI), [`error`] (the JSON error body), [`metrics`]
//! (Prometheus), [`telemetry`] (logs on stderr, optional OpenTelemetry export); the
//! operator's dashboard: [`dashboard`] (the page), [`fleet`] (its data), [`live`] (what it
//! keeps in memory) and [`events`] (the live stream).

pub mod admission;
pub mod api;
pub mod auth;
pub mod cache;
pub mod config;
pub mod dashboard;
pub mod error;
pub mod events;
pub mod fleet;
pub mod learning;
pub mod live;
pub mod metrics;
pub mod models;
pub mod observations;
pub mod planlog;
pub mod planner;
pub mod predict;
pub mod routes;
pub mod server;
pub mod telemetry;
pub mod vehicles;

pub use api::{openapi_json, ApiDoc};
pub use auth::{AuthMode, Role, Tokens};
pub use config::{Args, Config, LogFormat, PlanningMode, PlfKind};
pub use planner::SolveHook;
pub use predict::{ConstantPlf, PlfModel, PlfPredictor};
pub use server::{router, serve, serve_state, shutdown_signal, AppState};
