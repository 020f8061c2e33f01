//! Physics of a battery/supercapacitor (semi-active HESS) hybrid city bus.
//!
//! This crate knows nothing of optimisation, networks or learning. It turns a
//! speed profile and a passenger load factor into the electric power the HESS
//! must deliver (paper eq. 1-2), models the battery (Rint, eq. 3-5) and the
//! supercapacitor (eq. 8-11) packs, the battery's capacity fade (eq. 6-7) and
//! the operating cost of one time step (eq. 16, 28-29).
//!
//! Conventions: SI units inside (W, A, V, s, kg, m/s, F, Ω; Ah for
//! capacities; USD for money); SOC values are fractions in [0, 1]; positive
//! power and current mean *discharging* the store.

pub mod aging;
pub mod battery;
pub mod cost;
pub mod cycle;
pub mod model;
pub mod params;
pub mod supercap;
pub mod table;
pub mod vehicle;

pub use aging::AgingModel;
pub use battery::BatteryPack;
pub use cost::{CostModel, StageCost};
pub use cycle::{CycleError, DriveCycle, SyntheticCycleParams};
pub use model::BusModel;
pub use params::{
    BatteryParams, CostParams, HessParams, ParamError, SupercapParams, VehicleParams,
};
pub use supercap::SupercapPack;
pub use vehicle::Vehicle;

/// Battery SOC every compared trip starts at (the comparison of §4.5), fraction.
pub const TRIP_START_SOC_BAT: f64 = 0.60;

/// Supercapacitor SOC every compared trip starts at, and the default charge-sustaining target
/// the plans bring it back to, fraction.
pub const TRIP_START_SOC_SC: f64 = 0.80;

/// Power at which the supercapacitor is brought back to its target after a trip, W: the
/// "settled" cost of §4.5 and the DP's terminal condition price the same settlement.
pub const SETTLEMENT_POWER_W: f64 = 20_000.0;

/// A power that a store cannot deliver or absorb at its present state.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum Infeasible {
    /// `OCV² < 4·R·P`: no real current delivers this power (eq. 5 / 11 has no root).
    #[error("power {power_w} W exceeds the maximum deliverable {max_power_w} W at this state")]
    PowerBeyondMaximum { power_w: f64, max_power_w: f64 },
    /// The current that delivers the power exceeds the pack's current limit.
    #[error("current {current_a} A is outside the limits [{min_a}, {max_a}] A")]
    CurrentLimit {
        current_a: f64,
        min_a: f64,
        max_a: f64,
    },
    /// The power is not a finite number.
    #[error("power is not finite")]
    NotFinite,
}

/// Current of a resistive source from its terminal power (positive = discharging).
///
/// Solves `P = OCV·I − R·I²` for the root that tends to `P/OCV` as `R → 0`:
/// `I = 2P / (OCV + sqrt(OCV² − 4RP))`, the numerically stable form of
/// `(OCV − sqrt(OCV² − 4RP)) / (2R)` (no cancellation at small `P`).
pub fn current_from_power(
    ocv_v: f64,
    resistance_ohm: f64,
    power_w: f64,
) -> Result<f64, Infeasible> {
    if !power_w.is_finite() {
        return Err(Infeasible::NotFinite);
    }
    let disc = ocv_v * ocv_v - 4.0 * resistance_ohm * power_w;
    if disc < 0.0 {
        return Err(Infeasible::PowerBeyondMaximum {
            power_w,
            max_power_w: ocv_v * ocv_v / (4.0 * resistance_ohm),
        });
    }
    Ok(2.0 * power_w / (ocv_v + disc.sqrt()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn current_from_power_matches_hand_values() {
        // OCV 700 V, R 0.07 Ω, P 70 kW: disc = 490000 - 4*0.07*70000 = 470400,
        // sqrt = 685.8571, I = (700 - 685.8571)/(0.14) = 101.0204 A.
        let i = current_from_power(700.0, 0.07, 70_000.0).unwrap();
        assert!((i - 101.0204).abs() < 1e-3, "{i}");
        // Charging -70 kW: disc = 490000 + 19600 = 509600, sqrt = 713.8627,
        // I = (700 - 713.8627)/0.14 = -99.0195 A.
        let i = current_from_power(700.0, 0.07, -70_000.0).unwrap();
        assert!((i + 99.0195).abs() < 1e-3, "{i}");
        // Zero power, zero current.
        assert_eq!(current_from_power(700.0, 0.07, 0.0).unwrap(), 0.0);
    }

    #[test]
    fn power_beyond_maximum_is_a_typed_error_not_nan() {
        // Max power = OCV²/(4R) = 100²/(4*1) = 2500 W.
        match current_from_power(100.0, 1.0, 2600.0) {
            Err(Infeasible::PowerBeyondMaximum { max_power_w, .. }) => {
                assert!((max_power_w - 2500.0).abs() < 1e-9)
            }
            other => panic!("expected PowerBeyondMaximum, got {other:?}"),
        }
        assert_eq!(
            current_from_power(100.0, 1.0, f64::NAN),
            Err(Infeasible::NotFinite)
        );
    }
}
