//! `ems-bus`: the vehicle side of the cloud-planned energy management strategy
//! (paper Fig. 9), and a virtual fleet for simulation and load tests.
//!
//! A bus runs the trip loop the simulator runs too (`ems-trip`: the onboard 1 Hz controller
//! of Fig. 12 against a virtual HESS, [`plant`]) on the *actual* demand of its trip
//! ([`traffic`]: the route's profile with seeded traffic variation and the actual passenger
//! load), paced by the scaled wall clock ([`trip`]), while a poller task asks the cloud
//! (`POST /v1/routes/{route_id}/plan`, [`client`], [`poller`]) for a new reference every 60 s. The loop never
//! waits on the network; without a valid plan it runs the pure rule with the last rule
//! received. [`fleet`] runs many such buses in one process and reports plan latency
//! percentiles ([`stats`]) and errors. [`config`] holds a trip's settings, [`report`] what
//! it did; [`reporter`] sends that report to the cloud in the background when the trip
//! ends (the trip never waits for it).
//!
//! This crate is deliberately light: wire types, the onboard controller, the
//! physics and an HTTP client — never the DP solver or the PLF learners
//! (`tests/dependencies.rs` checks the dependency tree).
//!
//! Library entry points: [`run_bus`] / [`run_trip`] for one bus, [`run_fleet`]
//! for a fleet; `ems-bus` (the binary) is a thin command line over them ([`cli`]).

pub mod cli;
pub mod client;
pub mod config;
pub mod fleet;
pub mod health;
pub mod plant;
pub mod poller;
pub mod report;
pub mod reporter;
pub mod stats;
pub mod traffic;
pub mod trip;

pub use client::{CloudClient, ErrorKind, RequestError, RetryPolicy, Token};
pub use config::{parse_trip_start, BusConfig, MAX_TIME_SCALE};
pub use ems_api::valid_route_id;
/// Where a running bus is (the shared trip loop's probe).
pub use ems_trip::TripProbe as BusProbe;
pub use fleet::{run_fleet, run_fleet_reporting, FleetConfig, FleetReport, FleetVariation};
pub use plant::{settle, Plant, PlantState, TripCost};
pub use report::BusReport;
pub use reporter::{ReportTally, TripReporter};
pub use stats::{ErrorCounts, LatencyMs, Stats};
pub use traffic::{actual_cycle, TrafficParams};
pub use trip::{run_bus, run_trip, run_trip_recording};
