//! `ems-bus`: the vehicle side of the cloud-planned energy management strategy
//! (paper Fig. 9), and a virtual fleet for simulation and load tests.
//!
//! A bus runs the onboard 1 Hz controller (`ems-onboard`, Fig. 12) against a
//! virtual HESS ([`plant`]) driven by the *actual* demand of its trip
//! ([`traffic`]: the route's profile with seeded traffic variation and the
//! actual passenger load), while a planner task asks the cloud
//! (`POST /v1/plan`, [`client`]) for a new reference every 60 s. The loop never
//! waits on the network; without a valid plan it runs the pure rule with the
//! last rule received ([`bus`]). [`fleet`] runs many such buses in one process
//! and reports plan latency percentiles ([`stats`]) and errors.
//!
//! This crate is deliberately light: wire types, the onboard controller, the
//! physics and an HTTP client — never the DP solver or the PLF learners
//! (`tests/dependencies.rs` checks the dependency tree).
//!
//! Library entry points: [`run_bus`] / [`run_trip`] for one bus, [`run_fleet`]
//! for a fleet; `ems-bus` (the binary) is a thin command line over them ([`cli`]).

pub mod bus;
pub mod cli;
pub mod client;
pub mod fleet;
pub mod health;
pub mod plant;
pub mod stats;
pub mod traffic;

pub use bus::{run_bus, run_trip, BusConfig, BusProbe, BusReport, CostUsd, MAX_TIME_SCALE};
pub use client::{CloudClient, ErrorKind, RequestError, RetryPolicy};
pub use fleet::{run_fleet, FleetConfig, FleetReport, FleetVariation};
pub use plant::{settle, Plant, PlantState};
pub use stats::{ErrorCounts, LatencyMs, Stats};
pub use traffic::{actual_cycle, TrafficParams};

/// Whether a route id is one the cloud accepts: 1..=64 of `[A-Za-z0-9._-]`.
pub fn valid_route_id(id: &str) -> bool {
    (1..=64).contains(&id.len())
        && id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "._-".contains(c))
}
