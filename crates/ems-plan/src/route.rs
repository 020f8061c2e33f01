//! A route: a named, versioned 1 Hz speed profile.

use hess_model::DriveCycle;

/// One route as the planner sees it. The version is part of every plan (and of the cloud's
/// table-cache key), so a replaced profile can never be planned on by mistake.
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    /// Route id (see [`ems_api::valid_route_id`]).
    pub id: String,
    /// 1 for the first upload, +1 per replacement; never decreases.
    pub version: u64,
    /// The scheduled speed profile.
    pub cycle: DriveCycle,
}

impl Route {
    /// The wire summary of the route.
    pub fn summary(&self) -> ems_api::RouteSummary {
        ems_api::RouteSummary {
            id: self.id.clone(),
            version: self.version,
            samples: self.cycle.speed_mps().len(),
            duration_s: self.cycle.duration_s(),
            distance_m: self.cycle.distance_m(),
            mean_speed_mps: self.cycle.mean_speed_mps(),
        }
    }
}
