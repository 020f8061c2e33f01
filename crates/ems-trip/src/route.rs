//! Is a plan about the route this bus drives? The trip's side of the acceptance check.
//!
//! A plan carries the version of the route it was computed for
//! ([`ems_api::PlanResponse::route_version`]; the cloud bumps it on every `PUT` of the
//! profile). A bus keeps driving the profile it started the trip with, so a plan for another
//! version — or one whose length does not fit the scheduled route it knows — is a plan for a
//! trip the bus is not on: it is refused with the reason `route_changed`, counted and logged,
//! and the bus carries on with the plan and rule it has, or the fallback. It is never
//! silently re-planned for another route.

use ems_api::PlanResponse;

/// Why a plan does not describe the route being driven (reason code `route_changed`).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum RouteChange {
    /// The plan was computed for another version of the route.
    #[error(
        "the plan was computed for route version {plan_version}, the bus drives version \
         {driven_version}"
    )]
    OtherVersion {
        /// The plan's version.
        plan_version: u64,
        /// The version driven (known from the route fetch, or pinned by the first plan).
        driven_version: u64,
    },
    /// The plan reaches past the end of the scheduled route: it describes a longer trip.
    #[error("the plan runs to {plan_end_s} s, past the end of the route driven ({route_end_s} s)")]
    BeyondRouteEnd {
        /// Where the plan's last sample ends, s.
        plan_end_s: f64,
        /// Where the scheduled route ends, s.
        route_end_s: f64,
    },
    /// The plan is cut short before the scheduled route's end although earlier plans of this
    /// trip ran a full horizon: it describes a shorter trip.
    #[error(
        "the plan ends at {plan_end_s} s after {plan_s} s, before the end of the route driven \
         ({route_end_s} s), where this trip's plans run {longest_s} s"
    )]
    EndsShort {
        /// Where the plan's last sample ends, s.
        plan_end_s: f64,
        /// Where the scheduled route ends, s.
        route_end_s: f64,
        /// The plan's length, s.
        plan_s: f64,
        /// The longest plan installed on this trip, s.
        longest_s: f64,
    },
}

impl RouteChange {
    /// The reason code every route change is counted under.
    pub const REASON: &'static str = "route_changed";
}

/// What the trip knows of its route, and what its installed plans taught it.
#[derive(Debug, Clone)]
pub(crate) struct RouteCheck {
    version: Option<u64>,
    route_end_s: Option<f64>,
    longest_plan_s: f64,
    tolerance_s: f64,
}

impl RouteCheck {
    /// A trip on a route of `version` (`None`: pinned by the first installed plan) whose
    /// scheduled profile ends at `route_end_s` (`None`: not known), stepped every `dt_s`.
    pub(crate) fn new(version: Option<u64>, route_end_s: Option<f64>, dt_s: f64) -> Self {
        Self {
            version,
            route_end_s,
            longest_plan_s: 0.0,
            // Half a step: positions are whole steps, anything less is rounding.
            tolerance_s: 0.5 * dt_s,
        }
    }

    /// Whether `plan` fits the route driven.
    pub(crate) fn check(&self, plan: &PlanResponse) -> Result<(), RouteChange> {
        self.check_span(&PlanSpan::of(plan))
    }

    fn check_span(&self, plan: &PlanSpan) -> Result<(), RouteChange> {
        if let Some(driven_version) = self.version {
            if plan.version != driven_version {
                return Err(RouteChange::OtherVersion {
                    plan_version: plan.version,
                    driven_version,
                });
            }
        }
        let Some(route_end_s) = self.route_end_s else {
            return Ok(());
        };
        let plan_s = plan.len_s;
        let plan_end_s = plan.start_s + plan_s;
        // Written so that NaN passes: a malformed plan is the envelope's to name.
        if plan_end_s > route_end_s + self.tolerance_s {
            return Err(RouteChange::BeyondRouteEnd {
                plan_end_s,
                route_end_s,
            });
        }
        if plan_end_s < route_end_s - self.tolerance_s
            && plan_s < self.longest_plan_s - self.tolerance_s
        {
            return Err(RouteChange::EndsShort {
                plan_end_s,
                route_end_s,
                plan_s,
                longest_s: self.longest_plan_s,
            });
        }
        Ok(())
    }

    /// Learns from an installed plan: its version (if none was known) and its length.
    pub(crate) fn installed(&mut self, plan: &PlanResponse) {
        self.learn(&PlanSpan::of(plan));
    }

    fn learn(&mut self, plan: &PlanSpan) {
        self.version.get_or_insert(plan.version);
        if plan.len_s.is_finite() {
            self.longest_plan_s = self.longest_plan_s.max(plan.len_s);
        }
    }
}

/// What the route check looks at in a plan.
struct PlanSpan {
    version: u64,
    start_s: f64,
    len_s: f64,
}

impl PlanSpan {
    fn of(plan: &PlanResponse) -> Self {
        Self {
            version: plan.route_version,
            start_s: plan.start_position_s,
            len_s: plan.p_demand_ref_w.len() as f64 * plan.dt_s,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn span(version: u64, start_s: f64, len_s: f64) -> PlanSpan {
        PlanSpan {
            version,
            start_s,
            len_s,
        }
    }

    #[test]
    fn the_first_plan_pins_the_version_and_another_version_is_a_route_change() {
        let mut route = RouteCheck::new(None, Some(1314.0), 1.0);
        route.check_span(&span(3, 0.0, 1200.0)).unwrap();
        route.learn(&span(3, 0.0, 1200.0));
        assert_eq!(
            route.check_span(&span(4, 60.0, 1200.0)),
            Err(RouteChange::OtherVersion {
                plan_version: 4,
                driven_version: 3
            })
        );
        // A version known from the route fetch refuses the very first plan.
        let route = RouteCheck::new(Some(2), None, 1.0);
        assert!(route.check_span(&span(1, 0.0, 1200.0)).is_err());
        assert_eq!(route.check_span(&span(2, 0.0, 1200.0)), Ok(()));
    }

    #[test]
    fn a_plan_for_a_longer_or_shorter_trip_is_a_route_change() {
        let mut route = RouteCheck::new(Some(1), Some(1314.0), 1.0);
        route.learn(&span(1, 0.0, 1200.0));
        // Clipped at the route end (114 s from 1200 s): the same route.
        assert_eq!(route.check_span(&span(1, 1200.0, 114.0)), Ok(()));
        // Past the end: a longer trip.
        assert!(matches!(
            route.check_span(&span(1, 600.0, 1200.0)),
            Err(RouteChange::BeyondRouteEnd { .. })
        ));
        // Ending at 700 s after full 1200 s plans: a shorter trip.
        let short = route.check_span(&span(1, 60.0, 640.0)).unwrap_err();
        assert!(matches!(short, RouteChange::EndsShort { .. }));
        assert!(short.to_string().contains("before the end of the route"));
    }
}
