//! Hard power limits of one control step and the clipping that enforces them.
//!
//! The caller derives the limits every second from the physical state (battery 3 C / 1 C
//! current limits, SC ±840 A, SOC windows). The controller never exceeds them; what neither
//! store can take becomes unserved power.

use std::fmt;

use serde::{Deserialize, Serialize};

/// Hard power limits for this second, W (positive = discharge).
///
/// `min <= max` must hold for each store and all bounds must be finite; `min <= 0 <= max` is
/// *not* required (a full SC may be forbidden to charge, a store may be asked to discharge at
/// least some power). Build it with [`PowerLimits::new`] or check it with
/// [`PowerLimits::validate`]; [`crate::OnboardController::step`] checks it again and runs
/// battery-only ([`crate::Fault::InvalidLimits`]) if it is invalid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PowerLimits {
    /// Most negative battery power (largest charging power, as a negative number), W.
    pub p_bat_min_w: f64,
    /// Largest battery discharging power, W.
    pub p_bat_max_w: f64,
    /// Most negative SC power (largest charging power, as a negative number), W.
    pub p_sc_min_w: f64,
    /// Largest SC discharging power, W.
    pub p_sc_max_w: f64,
    /// The SC power range that keeps SOC_sc inside the onboard guards at the end of this
    /// step, if the caller knows it (it needs the SC's physics: `ems_plant::Plant::guarded_limits`).
    /// With it the control laws keep the SC inside this range and let the battery carry the
    /// rest; only when the battery is at its own limit does the SC go beyond it, up to the hard
    /// limits above (the demand alone then forces SOC_sc past the guard). `None`: the guards
    /// only look at the SOC measured at the start of the step (paper §3.2.3).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sc_guard: Option<GuardPower>,
}

/// A supercapacitor power range, W (positive = discharge): see [`PowerLimits::sc_guard`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GuardPower {
    /// Most negative SC power that keeps SOC_sc at or below the upper guard, W.
    pub p_sc_min_w: f64,
    /// Largest SC power that keeps SOC_sc at or above the lower guard, W.
    pub p_sc_max_w: f64,
}

/// Which energy store a limit belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Store {
    /// The battery pack.
    Battery,
    /// The supercapacitor pack.
    Supercapacitor,
}

impl fmt::Display for Store {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Store::Battery => "battery",
            Store::Supercapacitor => "supercapacitor",
        })
    }
}

impl PowerLimits {
    /// Validated limits from the four bounds, W.
    pub fn new(
        p_bat_min_w: f64,
        p_bat_max_w: f64,
        p_sc_min_w: f64,
        p_sc_max_w: f64,
    ) -> Result<Self, LimitsError> {
        let limits = PowerLimits {
            p_bat_min_w,
            p_bat_max_w,
            p_sc_min_w,
            p_sc_max_w,
            sc_guard: None,
        };
        limits.validate().map(|()| limits)
    }

    /// The same limits with the guard range `(p_sc_min_w, p_sc_max_w)`, W, see
    /// [`PowerLimits::sc_guard`].
    pub fn with_sc_guard(self, p_sc_min_w: f64, p_sc_max_w: f64) -> Result<Self, LimitsError> {
        let limits = PowerLimits {
            sc_guard: Some(GuardPower {
                p_sc_min_w,
                p_sc_max_w,
            }),
            ..self
        };
        limits.validate().map(|()| limits)
    }

    /// The guard range in force, `(min, max)` in W, if any.
    pub fn sc_guard_range_w(&self) -> Option<(f64, f64)> {
        self.sc_guard.map(|g| (g.p_sc_min_w, g.p_sc_max_w))
    }

    /// Checks that every bound is finite and `min <= max` for both stores and for the guard
    /// range, if any.
    pub fn validate(&self) -> Result<(), LimitsError> {
        let (g_min, g_max) = self.sc_guard_range_w().unwrap_or((0.0, 0.0));
        let fields = [
            ("p_bat_min_w", self.p_bat_min_w),
            ("p_bat_max_w", self.p_bat_max_w),
            ("p_sc_min_w", self.p_sc_min_w),
            ("p_sc_max_w", self.p_sc_max_w),
            ("sc_guard.p_sc_min_w", g_min),
            ("sc_guard.p_sc_max_w", g_max),
        ];
        for (field, value) in fields {
            if !value.is_finite() {
                return Err(LimitsError::NonFinite { field, value });
            }
        }
        if self.p_bat_min_w > self.p_bat_max_w {
            return Err(LimitsError::MinAboveMax {
                store: Store::Battery,
                min_w: self.p_bat_min_w,
                max_w: self.p_bat_max_w,
            });
        }
        if self.p_sc_min_w > self.p_sc_max_w {
            return Err(LimitsError::MinAboveMax {
                store: Store::Supercapacitor,
                min_w: self.p_sc_min_w,
                max_w: self.p_sc_max_w,
            });
        }
        if g_min > g_max {
            return Err(LimitsError::MinAboveMax {
                store: Store::Supercapacitor,
                min_w: g_min,
                max_w: g_max,
            });
        }
        Ok(())
    }

    /// The range of demand both stores together can serve, `(min, max)` in W.
    pub fn combined_range_w(&self) -> (f64, f64) {
        (
            self.p_bat_min_w + self.p_sc_min_w,
            self.p_bat_max_w + self.p_sc_max_w,
        )
    }
}

/// Why a [`PowerLimits`] is invalid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LimitsError {
    /// A bound is NaN or infinite.
    NonFinite {
        /// Name of the offending field.
        field: &'static str,
        /// Its value.
        value: f64,
    },
    /// A store's lower bound lies above its upper bound.
    MinAboveMax {
        /// The store whose bounds are crossed.
        store: Store,
        /// Its lower bound, W.
        min_w: f64,
        /// Its upper bound, W.
        max_w: f64,
    },
}

impl fmt::Display for LimitsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LimitsError::NonFinite { field, value } => {
                write!(
                    f,
                    "power limits: {field} = {value}, expected a finite power in W"
                )
            }
            LimitsError::MinAboveMax {
                store,
                min_w,
                max_w,
            } => write!(
                f,
                "power limits: {store} minimum {min_w} W lies above its maximum {max_w} W"
            ),
        }
    }
}

impl std::error::Error for LimitsError {}

/// The outcome of [`clip`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Clipped {
    pub p_bat_w: f64,
    pub p_sc_w: f64,
    pub p_unserved_w: f64,
    pub limited: bool,
}

/// Enforces `limits` on a wanted split of `p_demand_w`, the battery taking the remainder.
///
/// `p_bat_target_w` must balance `p_sc_target_w` up to float rounding
/// (`p_bat_target_w + p_sc_target_w ≈ p_demand_w`) and must not be NaN; `p_sc_target_w` must
/// not be NaN; `limits` must be valid. Infinite targets are fine (they clip to the bounds).
///
/// 0. With a guard range ([`PowerLimits::sc_guard`]) `P_sc` is first clipped to it; if it
///    moved, `P_bat = P_demand − P_sc`.
/// 1. `P_sc` is clipped to the SC limits; if it moved, `P_bat = P_demand − P_sc`.
/// 2. If `P_bat` is outside the battery limits it is clipped and the SC takes what it can of
///    the excess, within its hard limits (beyond the guard range: only here may the demand
///    drive SOC_sc past a guard).
/// 3. What is left is unserved; it is exactly zero whenever no store hit a bound on the last
///    step, and zero up to rounding whenever `P_demand` lies in the combined range.
pub(crate) fn clip(
    p_demand_w: f64,
    p_sc_target_w: f64,
    p_bat_target_w: f64,
    limits: &PowerLimits,
) -> Clipped {
    let (p_sc_target_w, p_bat_target_w, guarded) = match limits.sc_guard_range_w() {
        Some((lo, hi)) if !(lo..=hi).contains(&p_sc_target_w) => {
            let p_sc_w = p_sc_target_w.clamp(lo, hi);
            (p_sc_w, p_demand_w - p_sc_w, true)
        }
        _ => (p_sc_target_w, p_bat_target_w, false),
    };
    let p_sc_w = p_sc_target_w.clamp(limits.p_sc_min_w, limits.p_sc_max_w);
    let sc_clipped = guarded || p_sc_w != p_sc_target_w;
    let p_bat_wanted_w = if sc_clipped {
        p_demand_w - p_sc_w
    } else {
        p_bat_target_w
    };
    let p_bat_w = p_bat_wanted_w.clamp(limits.p_bat_min_w, limits.p_bat_max_w);
    if p_bat_w == p_bat_wanted_w {
        return Clipped {
            p_bat_w,
            p_sc_w,
            p_unserved_w: 0.0,
            limited: sc_clipped,
        };
    }
    // The battery is at a bound: hand the excess back to the SC, as far as it can take it.
    let p_sc_needed_w = p_demand_w - p_bat_w;
    let p_sc_w = p_sc_needed_w.clamp(limits.p_sc_min_w, limits.p_sc_max_w);
    let p_unserved_w = if p_sc_w == p_sc_needed_w {
        0.0
    } else {
        p_sc_needed_w - p_sc_w
    };
    Clipped {
        p_bat_w,
        p_sc_w,
        p_unserved_w,
        limited: true,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Battery −150 kW .. +400 kW, SC −300 kW .. +300 kW.
    fn limits() -> PowerLimits {
        PowerLimits::new(-150_000.0, 400_000.0, -300_000.0, 300_000.0).unwrap()
    }

    fn clip_rest(p_demand_w: f64, p_sc_target_w: f64) -> Clipped {
        clip(
            p_demand_w,
            p_sc_target_w,
            p_demand_w - p_sc_target_w,
            &limits(),
        )
    }

    #[test]
    fn split_inside_limits_is_untouched() {
        let c = clip_rest(100_000.0, 40_000.0);
        assert_eq!(
            c,
            Clipped {
                p_bat_w: 60_000.0,
                p_sc_w: 40_000.0,
                p_unserved_w: 0.0,
                limited: false
            }
        );
    }

    #[test]
    fn sc_over_its_maximum_is_clipped_and_battery_takes_the_rest() {
        // Wanted SC 350 kW > 300 kW: SC 300 kW, battery 400 - 300 = 100 kW.
        let c = clip_rest(400_000.0, 350_000.0);
        assert_eq!(
            (c.p_sc_w, c.p_bat_w, c.p_unserved_w),
            (300_000.0, 100_000.0, 0.0)
        );
        assert!(c.limited);
    }

    #[test]
    fn battery_over_its_charge_limit_gives_the_excess_back_to_the_sc() {
        // Regen −300 kW, wanted SC −50 kW → battery −250 kW < −150 kW: battery −150 kW,
        // SC −300 − (−150) = −150 kW.
        let c = clip_rest(-300_000.0, -50_000.0);
        assert_eq!(
            (c.p_bat_w, c.p_sc_w, c.p_unserved_w),
            (-150_000.0, -150_000.0, 0.0)
        );
        assert!(c.limited);
    }

    #[test]
    fn traction_beyond_both_stores_is_unserved() {
        // 800 kW demand, both at their maximum: 400 + 300 = 700 kW, 100 kW unserved.
        let c = clip_rest(800_000.0, 400_000.0);
        assert_eq!(
            (c.p_bat_w, c.p_sc_w, c.p_unserved_w),
            (400_000.0, 300_000.0, 100_000.0)
        );
        assert!(c.limited);
    }

    #[test]
    fn regen_beyond_both_stores_goes_to_the_friction_brakes() {
        // −500 kW regen, both charge at their limit: −150 − 300 = −450 kW, −50 kW unserved.
        let c = clip_rest(-500_000.0, -100_000.0);
        assert_eq!(
            (c.p_bat_w, c.p_sc_w, c.p_unserved_w),
            (-150_000.0, -300_000.0, -50_000.0)
        );
        assert!(c.limited);
    }

    #[test]
    fn a_store_forced_to_discharge_is_respected() {
        // SC must discharge at least 10 kW (min > 0); demand 0 with SC target 0:
        // SC 10 kW, battery −10 kW.
        let l = PowerLimits::new(-150_000.0, 400_000.0, 10_000.0, 300_000.0).unwrap();
        let c = clip(0.0, 0.0, 0.0, &l);
        assert_eq!(
            (c.p_sc_w, c.p_bat_w, c.p_unserved_w),
            (10_000.0, -10_000.0, 0.0)
        );
        assert!(c.limited);
    }

    #[test]
    fn infinite_targets_clip_to_the_bounds() {
        let c = clip(100_000.0, f64::INFINITY, f64::NEG_INFINITY, &limits());
        // SC 300 kW, battery 100 − 300 = −200 kW < −150 kW → −150 kW, SC back to 250 kW.
        assert_eq!(
            (c.p_sc_w, c.p_bat_w, c.p_unserved_w),
            (250_000.0, -150_000.0, 0.0)
        );
    }

    #[test]
    fn the_guard_range_sends_the_rest_to_the_battery() {
        // Guard lets the SC discharge 20 kW at most: target 80 kW → SC 20 kW, battery 80 kW.
        let l = limits().with_sc_guard(-300_000.0, 20_000.0).unwrap();
        let c = clip(100_000.0, 80_000.0, 20_000.0, &l);
        assert_eq!(
            (c.p_sc_w, c.p_bat_w, c.p_unserved_w),
            (20_000.0, 80_000.0, 0.0)
        );
        assert!(c.limited);
        // Inside the range nothing moves.
        let c = clip(100_000.0, 10_000.0, 90_000.0, &l);
        assert_eq!((c.p_sc_w, c.p_bat_w), (10_000.0, 90_000.0));
        assert!(!c.limited);
    }

    #[test]
    fn only_a_saturated_battery_lets_the_sc_past_its_guard() {
        // Demand 500 kW, guard 20 kW: battery would need 480 kW > 400 kW max → battery 400 kW,
        // the SC covers the last 100 kW (beyond its guard, inside its hard 300 kW).
        let l = limits().with_sc_guard(-300_000.0, 20_000.0).unwrap();
        let c = clip(500_000.0, 80_000.0, 420_000.0, &l);
        assert_eq!(
            (c.p_bat_w, c.p_sc_w, c.p_unserved_w),
            (400_000.0, 100_000.0, 0.0)
        );
        // A crossed guard range is invalid limits.
        assert!(limits().with_sc_guard(10.0, -10.0).is_err());
        assert!(limits().with_sc_guard(f64::NAN, 0.0).is_err());
    }

    #[test]
    fn invalid_limits_are_rejected_with_the_field_named() {
        let err = PowerLimits::new(f64::NAN, 1.0, 0.0, 1.0).unwrap_err();
        assert!(matches!(
            err,
            LimitsError::NonFinite {
                field: "p_bat_min_w",
                ..
            }
        ));
        assert!(err.to_string().contains("p_bat_min_w"));
        let err = PowerLimits::new(0.0, 1.0, 2.0, 1.0).unwrap_err();
        assert!(matches!(
            err,
            LimitsError::MinAboveMax {
                store: Store::Supercapacitor,
                ..
            }
        ));
        assert!(PowerLimits::new(0.0, f64::INFINITY, 0.0, 1.0).is_err());
        // A window not containing zero is fine.
        assert!(PowerLimits::new(5.0, 10.0, -10.0, -5.0).is_ok());
    }
}
