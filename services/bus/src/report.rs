//! What one bus trip did: the trip's costs and plan log (shared with the simulator) plus what
//! the network did.

use ems_trip::TripLog;
use serde::{Deserialize, Serialize};

use crate::plant::TripCost;
use crate::stats::ErrorCounts;

/// The report of one trip.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BusReport {
    pub bus_id: String,
    pub route_id: String,
    /// Trip positions simulated, s: `[from, to)`.
    pub from_s: f64,
    pub to_s: f64,
    /// Load factor actually carried.
    pub actual_plf: f64,
    /// Cost, settlement, SOC range, peak C-rate, unserved energy.
    #[serde(flatten)]
    pub cost: TripCost,
    /// Plans installed or rejected, fallback seconds and spans, the PLF of the last plan.
    #[serde(flatten)]
    pub log: TripLog,
    /// Plans received (answers that parsed).
    pub plans_received: u64,
    /// Polls that ended without a plan.
    pub plans_failed: u64,
    /// Failed request attempts by kind.
    pub errors: ErrorCounts,
}

impl BusReport {
    /// The cloud's trip report (`POST /v1/trips`) of this trip, started at `trip_start`
    /// (RFC 3339). The trip id is the start time and position: the same trip always gets the
    /// same id, so a re-sent report is recognised.
    pub fn to_wire(&self, trip_start: &str) -> ems_api::TripReport {
        ems_api::TripReport {
            bus_id: self.bus_id.clone(),
            trip_id: format!("{trip_start}+{:.0}", self.from_s),
            route_id: self.route_id.clone(),
            trip_start: trip_start.to_owned(),
            from_s: self.from_s,
            to_s: self.to_s,
            cost: self.cost.cost,
            settled_usd: self.cost.settled_usd,
            fallback_s: self.log.fallback_s,
            rejected_plans: self.log.rejected_plans.0.clone(),
            plans_installed: self.log.plans_installed,
            observed_plf: Some(self.actual_plf),
        }
    }
}

impl std::fmt::Display for BusReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let c = &self.cost;
        writeln!(
            f,
            "bus {} on {}: t = {:.0}..{:.0} s, actual PLF {:.2}, predicted {}",
            self.bus_id,
            self.route_id,
            self.from_s,
            self.to_s,
            self.actual_plf,
            self.log
                .predicted_plf
                .map_or("-".into(), |p| format!("{p:.2}"))
        )?;
        writeln!(
            f,
            "  cost      {:.4} USD (aging {:.4}, electric {:.4}, penalty {:.4})",
            c.cost.total_usd(),
            c.cost.aging_usd,
            c.cost.electric_usd,
            c.cost.penalty_usd
        )?;
        writeln!(
            f,
            "  settled   {:.4} USD (settlement {:.4})",
            c.settled_usd,
            c.settlement.total_usd()
        )?;
        writeln!(
            f,
            "  SOC_sc    start {:.2} %, end {:.2} %, min {:.2} %, max {:.2} %",
            100.0 * c.soc_sc_start,
            100.0 * c.soc_sc_end,
            100.0 * c.soc_sc_min,
            100.0 * c.soc_sc_max
        )?;
        writeln!(
            f,
            "  plans     {} received, {} installed, {} rejected, {} failed ({} failed attempts)",
            self.plans_received,
            self.log.plans_installed,
            self.log.rejected_plans.total(),
            self.plans_failed,
            self.errors.total()
        )?;
        if self.log.rejected_plans.total() > 0 {
            let reasons: Vec<String> = self
                .log
                .rejected_plans
                .0
                .iter()
                .map(|(reason, n)| format!("{reason} {n}"))
                .collect();
            writeln!(f, "  rejected  {}", reasons.join(", "))?;
        }
        write!(
            f,
            "  fallback  {:.0} s on the pure rule",
            self.log.fallback_s
        )
    }
}
