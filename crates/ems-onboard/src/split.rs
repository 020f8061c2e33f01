//! The two control laws of Fig. 12 as pure functions, and their result type.

use serde::{Deserialize, Serialize};

use crate::config::{ControllerConfig, Rule};
use crate::limits::{clip, PowerLimits};
use crate::reference::ReferencePoint;

/// Relative rounding tolerance for the balance `P_bat_ref + P_sc_ref = P_demand_ref` of a
/// reference sample. Within it eq. (32) is used as is (so a balanced reference is reproduced
/// bit for bit); beyond it the battery takes `P_demand − P_sc` instead. A numerical constant,
/// not a physical parameter: a few units of `f64` round-off on the sum.
const BALANCE_RELATIVE_TOLERANCE: f64 = 1e-12;

/// How the controller produced a [`Split`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Mode {
    /// Followed the cloud reference, correcting the demand error with the rule (eq. 30-32).
    FollowReference,
    /// Applied the rule to the demand directly, for the given reason.
    PureRule(FallbackReason),
    /// A fault made both laws unusable: the SC was asked for 0 W (or the nearest power its
    /// limits allow) and the battery covers the rest. See [`Fault`] for each case.
    BatteryOnly(Fault),
}

/// Why the pure rule was used instead of the reference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum FallbackReason {
    /// No reference was ever installed; the rule is [`ControllerConfig::default_rule`].
    NoPlan,
    /// The reference is past `start_s + valid_for_s`; the rule is the last one received.
    Expired,
    /// The time lies before the reference's start or past its arrays; the rule is the last
    /// one received.
    OutOfRange,
    /// The controller clock `now_s` is NaN or infinite; no reference sample can be chosen.
    NonFiniteTime,
    /// [`pure_rule`] was called directly (the stand-alone rule-based strategy of §4.5),
    /// not as a fallback.
    Standalone,
}

/// Why the controller fell back to battery-only operation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Fault {
    /// The [`PowerLimits`] are non-finite or crossed, so they cannot be enforced: the SC
    /// gets exactly 0 W and the battery the whole demand (0 W if the demand is not finite
    /// either); nothing is reported unserved.
    InvalidLimits,
    /// The demand is NaN or infinite: it is treated as 0 W, i.e. the SC target is 0 W and
    /// the split honours the limits, so `P_bat + P_sc + P_unserved = 0`.
    NonFiniteDemand,
    /// SOC_sc is NaN or infinite: the SC's headroom is unknown, so its target is 0 W; the
    /// actual demand is served within the limits.
    NonFiniteSoc,
    /// The rule or the reference sample is NaN or infinite (only possible through the pure
    /// functions; the controller validates both): SC target 0 W.
    NonFiniteRule,
    /// The rule produced no number (e.g. `0 · ∞` from absurdly large inputs): SC target 0 W.
    NonFiniteResult,
}

/// The power split of one control step, W (positive = discharging the store).
///
/// Always `p_bat_w + p_sc_w + p_unserved_w = P_demand` (up to float rounding), the store
/// powers lie inside the step's limits, and no field is NaN.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Split {
    /// Battery power, W.
    pub p_bat_w: f64,
    /// Supercapacitor power, W.
    pub p_sc_w: f64,
    /// Demand neither store could take, W: positive = traction power not delivered,
    /// negative = regenerative power sent to the friction brakes. Zero whenever the demand
    /// lies inside the combined limits.
    pub p_unserved_w: f64,
    /// Which law produced the split.
    pub mode: Mode,
    /// True if a hard limit changed the law's split.
    pub limited: bool,
}

/// Follows one reference sample against the actual demand (Fig. 12, eq. 30-32).
///
/// * `p_demand_w`: actual demand at the DC bus this second, W.
/// * `reference`: the plan's sample for this second.
/// * `rule`: only its slope is used, to split `ΔP = p_demand_w − p_demand_ref_w`.
/// * `soc_sc`: measured SC state of charge, fraction.
/// * `cfg`: the SOC guards (assumed valid, see [`ControllerConfig::validate`]).
/// * `limits`: hard limits of this second.
///
/// If `soc_sc < soc_sc_low` and `ΔP > 0`, or `soc_sc > soc_sc_high` and `ΔP < 0`, the battery
/// takes all of `ΔP`; otherwise `ΔP_sc = slope·ΔP`, `ΔP_bat = ΔP − ΔP_sc`. Then
/// `P_sc = P_sc_ref + ΔP_sc`, `P_bat = P_bat_ref + ΔP_bat`, clipped to `limits` with the
/// battery taking the remainder. Non-finite inputs give [`Mode::BatteryOnly`].
pub fn follow_reference(
    p_demand_w: f64,
    reference: &ReferencePoint,
    rule: Rule,
    soc_sc: f64,
    cfg: &ControllerConfig,
    limits: &PowerLimits,
) -> Split {
    if let Err(split) = screen(p_demand_w, soc_sc, limits) {
        return split;
    }
    if !(rule.is_finite() && reference.is_finite()) {
        return battery_only(p_demand_w, Fault::NonFiniteRule, limits);
    }
    let delta_w = p_demand_w - reference.p_demand_ref_w;
    let sc_guarded = (soc_sc < cfg.guards.soc_sc_low && delta_w > 0.0)
        || (soc_sc > cfg.guards.soc_sc_high && delta_w < 0.0);
    let delta_sc_w = if sc_guarded {
        0.0
    } else {
        rule.slope * delta_w
    };
    let delta_bat_w = delta_w - delta_sc_w;
    let p_sc_w = reference.p_sc_ref_w + delta_sc_w;
    let p_bat_w = balanced_bat_w(p_demand_w, p_sc_w, reference.p_bat_ref_w + delta_bat_w);
    finish(p_demand_w, p_sc_w, p_bat_w, Mode::FollowReference, limits)
}

/// Applies the rule to the demand directly (the fallback of Fig. 12, and the pure rule-based
/// strategy of §4.5); reports [`FallbackReason::Standalone`].
///
/// * `p_demand_w`: actual demand at the DC bus this second, W.
/// * `rule`: `P_sc = slope · p_demand_w + intercept_w`.
/// * `soc_sc`: measured SC state of charge, fraction.
/// * `cfg`: the SOC guards (assumed valid, see [`ControllerConfig::validate`]).
/// * `limits`: hard limits of this second.
///
/// Below `soc_sc_low` the SC may not discharge (`P_sc = min(P_sc, 0)`), above `soc_sc_high`
/// it may not charge (`P_sc = max(P_sc, 0)`); then `P_bat = P_demand − P_sc`, clipped to
/// `limits` with the battery taking the remainder. Non-finite inputs give
/// [`Mode::BatteryOnly`].
pub fn pure_rule(
    p_demand_w: f64,
    rule: Rule,
    soc_sc: f64,
    cfg: &ControllerConfig,
    limits: &PowerLimits,
) -> Split {
    pure_rule_because(
        FallbackReason::Standalone,
        p_demand_w,
        rule,
        soc_sc,
        cfg,
        limits,
    )
}

/// [`pure_rule`], reporting `reason` in the mode.
pub(crate) fn pure_rule_because(
    reason: FallbackReason,
    p_demand_w: f64,
    rule: Rule,
    soc_sc: f64,
    cfg: &ControllerConfig,
    limits: &PowerLimits,
) -> Split {
    if let Err(split) = screen(p_demand_w, soc_sc, limits) {
        return split;
    }
    if !rule.is_finite() {
        return battery_only(p_demand_w, Fault::NonFiniteRule, limits);
    }
    let mut p_sc_w = rule.p_sc_w(p_demand_w);
    if soc_sc < cfg.guards.soc_sc_low {
        p_sc_w = p_sc_w.min(0.0);
    }
    if soc_sc > cfg.guards.soc_sc_high {
        p_sc_w = p_sc_w.max(0.0);
    }
    let p_bat_w = p_demand_w - p_sc_w;
    finish(p_demand_w, p_sc_w, p_bat_w, Mode::PureRule(reason), limits)
}

/// Rejects the inputs no law can use: invalid limits, a non-finite demand or SOC.
pub(crate) fn screen(p_demand_w: f64, soc_sc: f64, limits: &PowerLimits) -> Result<(), Split> {
    if limits.validate().is_err() {
        let p_bat_w = if p_demand_w.is_finite() {
            p_demand_w
        } else {
            0.0
        };
        return Err(Split {
            p_bat_w,
            p_sc_w: 0.0,
            p_unserved_w: 0.0,
            mode: Mode::BatteryOnly(Fault::InvalidLimits),
            limited: false,
        });
    }
    if !p_demand_w.is_finite() {
        return Err(battery_only(0.0, Fault::NonFiniteDemand, limits));
    }
    if !soc_sc.is_finite() {
        return Err(battery_only(p_demand_w, Fault::NonFiniteSoc, limits));
    }
    Ok(())
}

/// Battery-only split of a finite demand under valid limits: SC target 0 W.
fn battery_only(p_demand_w: f64, fault: Fault, limits: &PowerLimits) -> Split {
    finish(
        p_demand_w,
        0.0,
        p_demand_w,
        Mode::BatteryOnly(fault),
        limits,
    )
}

/// Eq. (32)'s battery power if it balances `p_sc_w` against the demand up to rounding, else
/// the remainder `p_demand_w − p_sc_w` (an unbalanced reference sample, or overflow).
fn balanced_bat_w(p_demand_w: f64, p_sc_w: f64, p_bat_eq32_w: f64) -> f64 {
    let residual_w = p_demand_w - p_bat_eq32_w - p_sc_w;
    let scale_w = p_demand_w.abs() + p_bat_eq32_w.abs() + p_sc_w.abs();
    if residual_w.abs() <= BALANCE_RELATIVE_TOLERANCE * scale_w {
        p_bat_eq32_w
    } else {
        p_demand_w - p_sc_w
    }
}

/// Clips a law's split to the limits and labels it. A NaN SC target (overflowing inputs)
/// becomes battery-only.
fn finish(p_demand_w: f64, p_sc_w: f64, p_bat_w: f64, mode: Mode, limits: &PowerLimits) -> Split {
    let (p_sc_w, p_bat_w, mode) = if p_sc_w.is_nan() || p_bat_w.is_nan() {
        (0.0, p_demand_w, Mode::BatteryOnly(Fault::NonFiniteResult))
    } else {
        (p_sc_w, p_bat_w, mode)
    };
    let c = clip(p_demand_w, p_sc_w, p_bat_w, limits);
    Split {
        p_bat_w: c.p_bat_w,
        p_sc_w: c.p_sc_w,
        p_unserved_w: c.p_unserved_w,
        mode,
        limited: c.limited,
    }
}

#[cfg(test)]
mod tests {
    //! Each branch of Fig. 12, with the expected numbers worked out by hand in the comments.
    //! Reference sample: demand 100 kW = battery 40 kW + SC 60 kW; rule slope 0.6,
    //! intercept −5 kW; guards 51 % / 99 %; limits wide enough not to bind unless stated.
    use super::*;

    const RULE: Rule = Rule {
        slope: 0.6,
        intercept_w: -5_000.0,
    };

    fn cfg() -> ControllerConfig {
        ControllerConfig::default()
    }

    fn wide() -> PowerLimits {
        PowerLimits::new(-500_000.0, 500_000.0, -500_000.0, 500_000.0).unwrap()
    }

    fn point() -> ReferencePoint {
        ReferencePoint {
            p_demand_ref_w: 100_000.0,
            p_bat_ref_w: 40_000.0,
            p_sc_ref_w: 60_000.0,
        }
    }

    fn follow(p_demand_w: f64, soc_sc: f64) -> Split {
        follow_reference(p_demand_w, &point(), RULE, soc_sc, &cfg(), &wide())
    }

    fn assert_split(s: Split, p_bat_w: f64, p_sc_w: f64) {
        assert_eq!(
            (s.p_bat_w, s.p_sc_w, s.p_unserved_w),
            (p_bat_w, p_sc_w, 0.0),
            "{s:?}"
        );
    }

    #[test]
    fn zero_demand_error_reproduces_the_reference() {
        let s = follow(100_000.0, 0.8);
        assert_split(s, 40_000.0, 60_000.0);
        assert_eq!(s.mode, Mode::FollowReference);
        assert!(!s.limited);
    }

    #[test]
    fn positive_error_in_the_window_is_split_by_the_slope() {
        // ΔP = 120 − 100 = +20 kW: ΔP_sc = 0.6·20 = 12 kW, ΔP_bat = 8 kW.
        // P_sc = 60 + 12 = 72 kW, P_bat = 40 + 8 = 48 kW. The intercept plays no part.
        assert_split(follow(120_000.0, 0.8), 48_000.0, 72_000.0);
    }

    #[test]
    fn negative_error_in_the_window_is_split_by_the_slope() {
        // ΔP = 70 − 100 = −30 kW: ΔP_sc = −18 kW, ΔP_bat = −12 kW.
        // P_sc = 60 − 18 = 42 kW, P_bat = 40 − 12 = 28 kW.
        assert_split(follow(70_000.0, 0.8), 28_000.0, 42_000.0);
    }

    #[test]
    fn low_soc_sends_extra_demand_to_the_battery() {
        // SOC 0.50 < 0.51 and ΔP = +20 kW > 0: the battery takes it all.
        // P_sc = 60 kW, P_bat = 40 + 20 = 60 kW.
        assert_split(follow(120_000.0, 0.50), 60_000.0, 60_000.0);
    }

    #[test]
    fn low_soc_still_lets_the_sc_absorb_a_demand_drop() {
        // SOC 0.50 < 0.51 but ΔP = −30 kW < 0 (the SC discharges less): rule as usual,
        // P_sc = 42 kW, P_bat = 28 kW.
        assert_split(follow(70_000.0, 0.50), 28_000.0, 42_000.0);
    }

    #[test]
    fn high_soc_sends_surplus_to_the_battery() {
        // SOC 0.995 > 0.99 and ΔP = −30 kW < 0: the battery takes it all.
        // P_sc = 60 kW, P_bat = 40 − 30 = 10 kW.
        assert_split(follow(70_000.0, 0.995), 10_000.0, 60_000.0);
    }

    #[test]
    fn high_soc_still_lets_the_sc_cover_extra_demand() {
        // SOC 0.995 > 0.99 but ΔP = +20 kW > 0: rule as usual, P_sc = 72 kW, P_bat = 48 kW.
        assert_split(follow(120_000.0, 0.995), 48_000.0, 72_000.0);
    }

    #[test]
    fn guards_are_strict_inequalities() {
        // SOC exactly 0.51 is not below the guard: ΔP = +20 kW is split, P_sc = 72 kW.
        assert_split(follow(120_000.0, 0.51), 48_000.0, 72_000.0);
        // SOC exactly 0.99 is not above the guard: ΔP = −30 kW is split, P_sc = 42 kW.
        assert_split(follow(70_000.0, 0.99), 28_000.0, 42_000.0);
    }

    #[test]
    fn following_is_clipped_with_the_battery_taking_the_rest() {
        // ΔP = +200 kW: P_sc = 60 + 120 = 180 kW > SC max 150 kW → 150 kW;
        // P_bat = 300 − 150 = 150 kW (inside 200 kW).
        let limits = PowerLimits::new(-100_000.0, 200_000.0, -150_000.0, 150_000.0).unwrap();
        let s = follow_reference(300_000.0, &point(), RULE, 0.8, &cfg(), &limits);
        assert_split(s, 150_000.0, 150_000.0);
        assert!(s.limited);
        assert_eq!(s.mode, Mode::FollowReference);
    }

    #[test]
    fn unbalanced_reference_sample_lets_the_battery_take_the_imbalance() {
        // The DP could not serve 10 kW of its predicted 110 kW: 40 + 60 = 100 ≠ 110.
        // ΔP = 110 − 110 = 0, P_sc = 60 kW, battery takes the remainder 110 − 60 = 50 kW.
        let p = ReferencePoint {
            p_demand_ref_w: 110_000.0,
            ..point()
        };
        let s = follow_reference(110_000.0, &p, RULE, 0.8, &cfg(), &wide());
        assert_split(s, 50_000.0, 60_000.0);
    }

    #[test]
    fn pure_rule_in_the_window_applies_slope_and_intercept() {
        // P_sc = 0.6·100 − 5 = 55 kW, P_bat = 45 kW.
        let s = pure_rule(100_000.0, RULE, 0.8, &cfg(), &wide());
        assert_split(s, 45_000.0, 55_000.0);
        assert_eq!(s.mode, Mode::PureRule(FallbackReason::Standalone));
        // Regen −50 kW: P_sc = −30 − 5 = −35 kW, P_bat = −15 kW.
        assert_split(
            pure_rule(-50_000.0, RULE, 0.8, &cfg(), &wide()),
            -15_000.0,
            -35_000.0,
        );
    }

    #[test]
    fn pure_rule_below_low_guard_forbids_sc_discharge() {
        // Rule says 55 kW; SOC 0.50 < 0.51 → min(55, 0) = 0; battery 100 kW.
        assert_split(
            pure_rule(100_000.0, RULE, 0.50, &cfg(), &wide()),
            100_000.0,
            0.0,
        );
        // Charging is still allowed: −50 kW regen → SC −35 kW, battery −15 kW.
        assert_split(
            pure_rule(-50_000.0, RULE, 0.50, &cfg(), &wide()),
            -15_000.0,
            -35_000.0,
        );
    }

    #[test]
    fn pure_rule_above_high_guard_forbids_sc_charge() {
        // Rule says −35 kW for −50 kW regen; SOC 0.995 > 0.99 → max(−35, 0) = 0;
        // battery −50 kW.
        assert_split(
            pure_rule(-50_000.0, RULE, 0.995, &cfg(), &wide()),
            -50_000.0,
            0.0,
        );
        // The intercept alone would charge at standstill: 0.6·0 − 5 = −5 kW → 0.
        assert_split(pure_rule(0.0, RULE, 0.995, &cfg(), &wide()), 0.0, 0.0);
        // Discharging is still allowed: 100 kW → SC 55 kW, battery 45 kW.
        assert_split(
            pure_rule(100_000.0, RULE, 0.995, &cfg(), &wide()),
            45_000.0,
            55_000.0,
        );
    }

    #[test]
    fn pure_rule_is_clipped_and_excess_returns_to_the_sc() {
        // −400 kW regen: rule P_sc = −240 − 5 = −245 kW (inside −300 kW);
        // P_bat = −155 kW < −100 kW → −100 kW, SC takes −300 kW; nothing unserved.
        let limits = PowerLimits::new(-100_000.0, 400_000.0, -300_000.0, 300_000.0).unwrap();
        let s = pure_rule(-400_000.0, RULE, 0.8, &cfg(), &limits);
        assert_split(s, -100_000.0, -300_000.0);
        assert!(s.limited);
        // −500 kW regen: battery −100, SC −300, −100 kW to the friction brakes.
        let s = pure_rule(-500_000.0, RULE, 0.8, &cfg(), &limits);
        assert_eq!(
            (s.p_bat_w, s.p_sc_w, s.p_unserved_w),
            (-100_000.0, -300_000.0, -100_000.0)
        );
    }

    #[test]
    fn nan_demand_is_treated_as_zero_demand() {
        for f in [
            |p| follow_reference(p, &point(), RULE, 0.8, &cfg(), &wide()),
            |p| pure_rule(p, RULE, 0.8, &cfg(), &wide()),
        ] as [fn(f64) -> Split; 2]
        {
            for p in [f64::NAN, f64::INFINITY] {
                let s = f(p);
                assert_split(s, 0.0, 0.0);
                assert_eq!(s.mode, Mode::BatteryOnly(Fault::NonFiniteDemand));
            }
        }
    }

    #[test]
    fn nan_soc_runs_battery_only_within_limits() {
        let s = follow_reference(120_000.0, &point(), RULE, f64::NAN, &cfg(), &wide());
        assert_split(s, 120_000.0, 0.0);
        assert_eq!(s.mode, Mode::BatteryOnly(Fault::NonFiniteSoc));
        // Battery max 100 kW: the SC still covers the last 20 kW.
        let limits = PowerLimits::new(-100_000.0, 100_000.0, -50_000.0, 50_000.0).unwrap();
        let s = pure_rule(120_000.0, RULE, f64::NAN, &cfg(), &limits);
        assert_split(s, 100_000.0, 20_000.0);
        assert!(s.limited);
    }

    #[test]
    fn invalid_limits_give_the_battery_everything() {
        let crossed = PowerLimits {
            p_bat_min_w: 1.0,
            p_bat_max_w: -1.0,
            ..wide()
        };
        let s = pure_rule(120_000.0, RULE, 0.8, &cfg(), &crossed);
        assert_split(s, 120_000.0, 0.0);
        assert_eq!(s.mode, Mode::BatteryOnly(Fault::InvalidLimits));
        let nan = PowerLimits {
            p_sc_max_w: f64::NAN,
            ..wide()
        };
        let s = follow_reference(f64::NAN, &point(), RULE, f64::NAN, &cfg(), &nan);
        assert_split(s, 0.0, 0.0);
        assert_eq!(s.mode, Mode::BatteryOnly(Fault::InvalidLimits));
    }

    #[test]
    fn non_finite_rule_or_reference_runs_battery_only() {
        let bad = Rule {
            slope: f64::NAN,
            intercept_w: 0.0,
        };
        let s = pure_rule(100_000.0, bad, 0.8, &cfg(), &wide());
        assert_split(s, 100_000.0, 0.0);
        assert_eq!(s.mode, Mode::BatteryOnly(Fault::NonFiniteRule));
        let p = ReferencePoint {
            p_sc_ref_w: f64::INFINITY,
            ..point()
        };
        let s = follow_reference(100_000.0, &p, RULE, 0.8, &cfg(), &wide());
        assert_eq!(s.mode, Mode::BatteryOnly(Fault::NonFiniteRule));
    }

    #[test]
    fn absurd_magnitudes_never_give_nan() {
        let huge = f64::MAX;
        let limits = PowerLimits::new(-huge, huge, -huge, huge).unwrap();
        let rule = Rule {
            slope: huge,
            intercept_w: -huge,
        };
        let p = ReferencePoint {
            p_demand_ref_w: -huge,
            p_bat_ref_w: huge,
            p_sc_ref_w: -huge,
        };
        for s in [
            follow_reference(huge, &p, rule, 0.8, &cfg(), &limits),
            pure_rule(huge, rule, 0.8, &cfg(), &limits),
            pure_rule(-huge, rule, 0.8, &cfg(), &limits),
        ] {
            assert!(
                !s.p_bat_w.is_nan() && !s.p_sc_w.is_nan() && !s.p_unserved_w.is_nan(),
                "{s:?}"
            );
        }
    }
}
