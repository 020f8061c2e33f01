//! The plan acceptance check: a plan is installed only if every value in it is finite and
//! physically possible for *this* bus.
//!
//! The cloud is not trusted. A man in the middle, a buggy deployment or a corrupted value
//! table can send well-formed JSON carrying absurd numbers (`±1e308` W, a rule slope of `1e9`),
//! and the controller would follow them until the hard limits clip the result — a cloud that is
//! wrong would then be worse than no cloud at all. [`PlanEnvelope::check`] runs once per
//! received plan (not per control step) and names the first thing wrong with a typed
//! [`ReferenceError`] whose [`ReferenceError::reason`] is a stable code for counters and logs.
//!
//! The physical bounds come from the bus's battery and supercapacitor models, which this
//! serde-only crate does not have: the caller derives them from its physics
//! (`ems_plant::Plant::envelope` does) and hands them in. The slack the check allows is
//! [`PlanTolerances`], with documented defaults.

use serde::{Deserialize, Serialize};

use crate::config::SocGuards;
use crate::limits::Store;
use crate::reference::{Reference, ReferenceError};

/// What a plan may ask of this bus, W, s and SOC fractions.
///
/// Every bound is the loosest over the states the bus can be in (a plan is made for one state
/// and followed a minute later in another), so a plan the cloud's DP can produce always lies
/// inside it; what lies outside is not a plan for this vehicle. Check it with
/// [`PlanEnvelope::validate`]; [`PlanEnvelope::check`] trusts it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanEnvelope {
    /// Largest battery charging power, as a negative number, W: the charge current limit
    /// (1 C) at the highest open-circuit voltage the pack can have.
    pub p_bat_min_w: f64,
    /// Largest battery discharging power, W: the discharge current limit (3 C) at the highest
    /// open-circuit voltage.
    pub p_bat_max_w: f64,
    /// Largest supercapacitor charging power, as a negative number, W: the current limit at
    /// the rated voltage.
    pub p_sc_min_w: f64,
    /// Largest supercapacitor discharging power, W: the current limit at the rated voltage.
    pub p_sc_max_w: f64,
    /// Lowest SOC_sc the hard limits allow (the physical floor), fraction.
    pub soc_sc_min: f64,
    /// Highest SOC_sc the hard limits allow, fraction.
    pub soc_sc_max: f64,
    /// The controller's step, s: a plan must be sampled at it.
    pub dt_s: f64,
    /// Earliest trip position a plan may start at, s (where the bus started driving).
    pub position_min_s: f64,
    /// Trip position a plan must start before, s (the end of the trip being driven);
    /// `None`: no end known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position_max_s: Option<f64>,
    /// The slack of the check.
    #[serde(default)]
    pub tolerances: PlanTolerances,
}

/// The slack [`PlanEnvelope::check`] allows; defaults documented per field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PlanTolerances {
    /// Relative margin on every power bound (default 0.01): the envelope is computed at the
    /// extreme states, a plan at a nearby one with another parameter set's rounding; 1 % of a
    /// bound (a few kW) separates those from absurd values (MW, 1e308 W) by orders of magnitude.
    pub power_margin_frac: f64,
    /// Largest accepted `|P_bat_ref + P_sc_ref − P_demand_ref|`, W (default 1 W): the DP builds
    /// `P_bat = P_demand − P_sc`, so a sample is balanced up to the float rounding of a sum of
    /// MW-sized numbers (1e-10 W); a watt is far above that and far below any physical effect.
    pub balance_tolerance_w: f64,
    /// Slack on the SOC_sc window for the planned trajectory and the guards, fraction
    /// (default 0.005): rounding room around the window's edges, where the DP's soft
    /// constraint makes every further 1 % cost 10 USD a second.
    pub soc_tolerance: f64,
    /// Lowest accepted rule slope, W/W (default 0): a negative slope charges the
    /// supercapacitor when the demand rises, the opposite of what it is on the bus for.
    pub rule_slope_min: f64,
    /// Highest accepted rule slope, W/W (default 1.5): above 1 the battery charges while the
    /// demand rises (the supercapacitor over-delivers); the DP's fits lie at 0.85–0.97 on every
    /// cycle of the project, and 1.5 leaves room for an unusual route without admitting a
    /// rule that drives the battery harder than the demand itself.
    pub rule_slope_max: f64,
    /// Longest accepted `valid_for_s`, s (default 3600: three 1200 s planning horizons). A plan
    /// is followed for 60 s by default and never past its own arrays; a longer validity is a
    /// wrong unit or a corrupted field, and would keep a stale plan in force.
    pub max_valid_for_s: f64,
    /// How far a plan's `start_s` may lie in the future of the controller's clock, s (default
    /// 1, one step): a plan answers a poll made at or before now, so it starts at or before now
    /// up to the rounding of the position to whole steps.
    pub start_tolerance_s: f64,
    /// Largest accepted `|dt_s − PlanEnvelope::dt_s|`, s (default 1e-9: rounding only).
    pub dt_tolerance_s: f64,
}

impl Default for PlanTolerances {
    fn default() -> Self {
        Self {
            power_margin_frac: 0.01,
            balance_tolerance_w: 1.0,
            soc_tolerance: 0.005,
            rule_slope_min: 0.0,
            rule_slope_max: 1.5,
            max_valid_for_s: 3_600.0,
            start_tolerance_s: 1.0,
            dt_tolerance_s: 1e-9,
        }
    }
}

/// A plan as received, before it is installed: the [`Reference`] the controller keeps and the
/// parts of the wire plan it checks but does not keep.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanOffer<'a> {
    /// The reference to install.
    pub reference: Reference,
    /// The planned SOC_sc at every step boundary (one more than the power arrays); `None`
    /// if the source sends no trajectory.
    pub soc_sc_ref: Option<&'a [f64]>,
    /// The guards the plan was made with, if the source sends them. The controller keeps its
    /// own guards; a plan whose guards are not a valid pair inside the hard window is not a
    /// plan for this bus.
    pub guards: Option<SocGuards>,
}

/// Why a [`PlanEnvelope`] cannot be used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnvelopeError {
    /// The offending field.
    pub field: &'static str,
    /// Its value.
    pub value: f64,
}

impl std::fmt::Display for EnvelopeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "plan envelope: {} = {} is not finite or not ordered with its pair",
            self.field, self.value
        )
    }
}

impl std::error::Error for EnvelopeError {}

/// `x` widened by `margin` of its magnitude, away from zero on the side of `sign`.
fn widen(x: f64, margin_frac: f64, sign: f64) -> f64 {
    x + sign * margin_frac * x.abs()
}

impl PlanEnvelope {
    /// The same envelope for a trip driven over positions `[from_s, to_s)`.
    pub fn for_span(mut self, from_s: f64, to_s: f64) -> Self {
        self.position_min_s = from_s;
        self.position_max_s = Some(to_s);
        self
    }

    /// Checks that every bound is finite, pairs are ordered (`min <= 0 <= max` for the powers,
    /// the SOC window inside `[0, 1]`) and the tolerances are non-negative.
    pub fn validate(&self) -> Result<(), EnvelopeError> {
        let t = &self.tolerances;
        let bad = |field, value| Err(EnvelopeError { field, value });
        let finite = [
            ("p_bat_min_w", self.p_bat_min_w),
            ("p_bat_max_w", self.p_bat_max_w),
            ("p_sc_min_w", self.p_sc_min_w),
            ("p_sc_max_w", self.p_sc_max_w),
            ("soc_sc_min", self.soc_sc_min),
            ("soc_sc_max", self.soc_sc_max),
            ("dt_s", self.dt_s),
            ("position_min_s", self.position_min_s),
            ("rule_slope_min", t.rule_slope_min),
            ("rule_slope_max", t.rule_slope_max),
        ];
        for (field, value) in finite {
            if !value.is_finite() {
                return bad(field, value);
            }
        }
        let non_negative = [
            ("power_margin_frac", t.power_margin_frac),
            ("balance_tolerance_w", t.balance_tolerance_w),
            ("soc_tolerance", t.soc_tolerance),
            ("max_valid_for_s", t.max_valid_for_s),
            ("start_tolerance_s", t.start_tolerance_s),
            ("dt_tolerance_s", t.dt_tolerance_s),
        ];
        for (field, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return bad(field, value);
            }
        }
        if !(self.p_bat_min_w <= 0.0 && 0.0 <= self.p_bat_max_w) {
            return bad("p_bat_min_w", self.p_bat_min_w);
        }
        if !(self.p_sc_min_w <= 0.0 && 0.0 <= self.p_sc_max_w) {
            return bad("p_sc_min_w", self.p_sc_min_w);
        }
        if !(0.0 <= self.soc_sc_min && self.soc_sc_min < self.soc_sc_max && self.soc_sc_max <= 1.0)
        {
            return bad("soc_sc_min", self.soc_sc_min);
        }
        if self.dt_s <= 0.0 {
            return bad("dt_s", self.dt_s);
        }
        if t.rule_slope_min > t.rule_slope_max {
            return bad("rule_slope_min", t.rule_slope_min);
        }
        if let Some(end) = self.position_max_s {
            if !(end.is_finite() && end > self.position_min_s) {
                return bad("position_max_s", end);
            }
        }
        Ok(())
    }

    /// The accepted range of a store's power (and of the rule's intercept for the
    /// supercapacitor), W: the envelope widened by the power margin.
    pub fn power_range_w(&self, store: Store) -> (f64, f64) {
        let m = self.tolerances.power_margin_frac;
        let (lo, hi) = match store {
            Store::Battery => (self.p_bat_min_w, self.p_bat_max_w),
            Store::Supercapacitor => (self.p_sc_min_w, self.p_sc_max_w),
        };
        (widen(lo, m, -1.0), widen(hi, m, 1.0))
    }

    /// The acceptance check of a plan received at controller time `now_s`, s. In order:
    ///
    /// 1. the structure ([`Reference::validate`]: finite start, `dt_s > 0`, `valid_for_s > 0`,
    ///    equal non-empty array lengths, finite samples and rule);
    /// 2. `dt_s` equal to the controller's step; `valid_for_s <= max_valid_for_s`;
    /// 3. the start: inside the trip being driven, not in the future beyond
    ///    `start_tolerance_s`, and not so far in the past that the plan has ended;
    /// 4. every `P_bat_ref` and `P_sc_ref` inside the stores' power range
    ///    ([`Self::power_range_w`]), and `P_bat_ref + P_sc_ref = P_demand_ref` within
    ///    `balance_tolerance_w`;
    /// 5. `soc_sc_ref`, if sent: one sample more than the powers, each inside the hard SOC_sc
    ///    window ± `soc_tolerance`;
    /// 6. the rule, if sent: slope in `[rule_slope_min, rule_slope_max]`, intercept (the SC
    ///    power the rule asks at zero demand) inside the SC's power range — the SC cannot
    ///    deliver or absorb more at any state, so a DP trajectory, whose SC powers all lie in
    ///    that range and whose demands include standing still, cannot be fitted by a line
    ///    outside it;
    /// 7. the guards, if sent: finite, `soc_sc_low < soc_sc_high`, both inside the hard window
    ///    ± `soc_tolerance`.
    ///
    /// The first failure is returned. Allocation-free; linear in the plan's length.
    pub fn check(&self, offer: &PlanOffer<'_>, now_s: f64) -> Result<(), ReferenceError> {
        let r = &offer.reference;
        let t = &self.tolerances;
        r.validate()?;
        if (r.dt_s - self.dt_s).abs() > t.dt_tolerance_s {
            return Err(ReferenceError::StepMismatch {
                dt_s: r.dt_s,
                expected_s: self.dt_s,
            });
        }
        if r.valid_for_s > t.max_valid_for_s {
            return Err(ReferenceError::ValidityTooLong {
                valid_for_s: r.valid_for_s,
                max_s: t.max_valid_for_s,
            });
        }
        self.check_start(r, now_s)?;
        self.check_powers(r)?;
        if let Some(soc) = offer.soc_sc_ref {
            self.check_soc_trajectory(r, soc)?;
        }
        if let Some(rule) = r.rule {
            let (slope_lo, slope_hi) = (t.rule_slope_min, t.rule_slope_max);
            if !(slope_lo..=slope_hi).contains(&rule.slope) {
                return Err(ReferenceError::RuleSlopeOutOfRange {
                    slope: rule.slope,
                    min: slope_lo,
                    max: slope_hi,
                });
            }
            let (lo, hi) = self.power_range_w(Store::Supercapacitor);
            if !(lo..=hi).contains(&rule.intercept_w) {
                return Err(ReferenceError::RuleInterceptOutOfRange {
                    intercept_w: rule.intercept_w,
                    min_w: lo,
                    max_w: hi,
                });
            }
        }
        if let Some(g) = offer.guards {
            let (lo, hi) = self.soc_window();
            let inside = |x: f64| (lo..=hi).contains(&x);
            if !(inside(g.soc_sc_low) && inside(g.soc_sc_high) && g.soc_sc_low < g.soc_sc_high) {
                return Err(ReferenceError::BadGuards {
                    soc_sc_low: g.soc_sc_low,
                    soc_sc_high: g.soc_sc_high,
                    window_min: lo,
                    window_max: hi,
                });
            }
        }
        Ok(())
    }

    /// The hard SOC_sc window widened by the SOC tolerance, fractions.
    fn soc_window(&self) -> (f64, f64) {
        let tol = self.tolerances.soc_tolerance;
        (self.soc_sc_min - tol, self.soc_sc_max + tol)
    }

    fn check_start(&self, r: &Reference, now_s: f64) -> Result<(), ReferenceError> {
        let outside = r.start_s < self.position_min_s - self.tolerances.start_tolerance_s
            || self.position_max_s.is_some_and(|end| r.start_s >= end);
        if outside {
            return Err(ReferenceError::StartOutsideTrip {
                start_s: r.start_s,
                trip_from_s: self.position_min_s,
                trip_to_s: self.position_max_s.unwrap_or(f64::INFINITY),
            });
        }
        // A NaN clock accepts nothing: the comparisons below are written to fail on NaN.
        if !(..=now_s + self.tolerances.start_tolerance_s).contains(&r.start_s) {
            return Err(ReferenceError::StartsInFuture {
                start_s: r.start_s,
                now_s,
            });
        }
        let end_s = r.start_s + r.len() as f64 * r.dt_s;
        if end_s.partial_cmp(&now_s) != Some(std::cmp::Ordering::Greater) {
            return Err(ReferenceError::Stale { end_s, now_s });
        }
        Ok(())
    }

    fn check_powers(&self, r: &Reference) -> Result<(), ReferenceError> {
        for (store, values) in [
            (Store::Battery, &r.p_bat_ref_w),
            (Store::Supercapacitor, &r.p_sc_ref_w),
        ] {
            let (lo, hi) = self.power_range_w(store);
            if let Some(index) = values.iter().position(|p| !(lo..=hi).contains(p)) {
                return Err(ReferenceError::PowerOutOfRange {
                    store,
                    index,
                    value_w: values[index],
                    min_w: lo,
                    max_w: hi,
                });
            }
        }
        let tol = self.tolerances.balance_tolerance_w;
        let samples = r
            .p_demand_ref_w
            .iter()
            .zip(&r.p_bat_ref_w)
            .zip(&r.p_sc_ref_w);
        for (index, ((&d, &b), &s)) in samples.enumerate() {
            let residual_w = b + s - d;
            if !(..=tol).contains(&residual_w.abs()) {
                return Err(ReferenceError::Unbalanced {
                    index,
                    residual_w,
                    tolerance_w: tol,
                });
            }
        }
        Ok(())
    }

    fn check_soc_trajectory(&self, r: &Reference, soc: &[f64]) -> Result<(), ReferenceError> {
        if soc.len() != r.len() + 1 {
            return Err(ReferenceError::SocTrajectoryLength {
                len: soc.len(),
                expected: r.len() + 1,
            });
        }
        let (lo, hi) = self.soc_window();
        if let Some(index) = soc.iter().position(|x| !(lo..=hi).contains(x)) {
            return Err(ReferenceError::SocTrajectoryOutsideWindow {
                index,
                soc_sc: soc[index],
                min: lo,
                max: hi,
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    //! One test per rejection reason, each spoiling one field of a plan the check accepts.
    use super::*;
    use crate::config::Rule;

    /// The default bus's envelope as `ems_plant` derives it (battery −336..+860 kW, SC
    /// −468..+439 kW, hard window 50–99 %), at 1 Hz, for a trip over positions 0..1314 s.
    fn envelope() -> PlanEnvelope {
        PlanEnvelope {
            p_bat_min_w: -336_300.0,
            p_bat_max_w: 860_400.0,
            p_sc_min_w: -467_700.0,
            p_sc_max_w: 439_500.0,
            soc_sc_min: 0.50,
            soc_sc_max: 0.99,
            dt_s: 1.0,
            position_min_s: 0.0,
            position_max_s: Some(1314.0),
            tolerances: PlanTolerances::default(),
        }
    }

    /// Ten seconds from t = 120 s: demand 100 kW = battery 40 kW + SC 60 kW, SOC_sc falling
    /// from 0.80 by 0.01 a second.
    fn reference() -> Reference {
        Reference {
            start_s: 120.0,
            dt_s: 1.0,
            valid_for_s: 60.0,
            p_demand_ref_w: vec![100_000.0; 10],
            p_bat_ref_w: vec![40_000.0; 10],
            p_sc_ref_w: vec![60_000.0; 10],
            rule: Some(Rule {
                slope: 0.95,
                intercept_w: -26_000.0,
            }),
        }
    }

    fn soc() -> Vec<f64> {
        (0..=10).map(|k| 0.80 - 0.01 * f64::from(k)).collect()
    }

    const NOW_S: f64 = 125.0;

    /// The check's verdict on the good plan spoiled by `spoil`.
    fn verdict(spoil: impl FnOnce(&mut Reference, &mut Vec<f64>, &mut SocGuards)) -> &'static str {
        let (mut r, mut s, mut g) = (reference(), soc(), SocGuards::DEFAULT);
        spoil(&mut r, &mut s, &mut g);
        let offer = PlanOffer {
            reference: r,
            soc_sc_ref: Some(&s),
            guards: Some(g),
        };
        match envelope().check(&offer, NOW_S) {
            Ok(()) => "accepted",
            Err(e) => {
                // Every message names what was wrong.
                assert!(!e.to_string().is_empty());
                e.reason()
            }
        }
    }

    #[test]
    fn a_plan_the_dp_could_make_is_accepted() {
        envelope().validate().unwrap();
        assert_eq!(verdict(|_, _, _| {}), "accepted");
        // Without the optional parts too.
        let offer = PlanOffer {
            reference: Reference {
                rule: None,
                ..reference()
            },
            soc_sc_ref: None,
            guards: None,
        };
        assert_eq!(envelope().check(&offer, NOW_S), Ok(()));
        // Exactly at the bounds: the full SC range, a balance off by a watt, slope 1.5.
        assert_eq!(
            verdict(|r, _, _| {
                r.p_sc_ref_w[0] = 439_500.0;
                r.p_demand_ref_w[0] = 40_000.0 + 439_500.0 - 1.0;
                r.rule = Some(Rule {
                    slope: 1.5,
                    intercept_w: -467_700.0,
                });
            }),
            "accepted"
        );
    }

    #[test]
    fn a_structural_fault_keeps_its_reason() {
        assert_eq!(
            verdict(|r, _, _| r.p_sc_ref_w[3] = f64::NAN),
            "non_finite_sample"
        );
        assert_eq!(
            verdict(|r, _, _| r.start_s = f64::INFINITY),
            "non_finite_start"
        );
        assert_eq!(
            verdict(|r, _, _| {
                r.p_bat_ref_w.pop();
            }),
            "length_mismatch"
        );
        assert_eq!(
            verdict(|r, _, _| {
                r.p_demand_ref_w.clear();
                r.p_bat_ref_w.clear();
                r.p_sc_ref_w.clear();
            }),
            "empty"
        );
        assert_eq!(verdict(|r, _, _| r.valid_for_s = 0.0), "bad_validity");
        assert_eq!(verdict(|r, _, _| r.valid_for_s = -60.0), "bad_validity");
        assert_eq!(verdict(|r, _, _| r.dt_s = 0.0), "bad_dt");
        assert_eq!(
            verdict(|r, _, _| {
                r.rule = Some(Rule {
                    slope: f64::NAN,
                    intercept_w: 0.0,
                })
            }),
            "non_finite_rule"
        );
    }

    #[test]
    fn a_plan_sampled_at_another_step_is_rejected() {
        assert_eq!(verdict(|r, _, _| r.dt_s = 0.5), "dt_mismatch");
        assert_eq!(verdict(|r, _, _| r.dt_s = 1.0 + 1e-6), "dt_mismatch");
    }

    #[test]
    fn a_validity_beyond_three_horizons_is_rejected() {
        assert_eq!(verdict(|r, _, _| r.valid_for_s = 3_600.0), "accepted");
        assert_eq!(
            verdict(|r, _, _| r.valid_for_s = 3_601.0),
            "validity_too_long"
        );
        assert_eq!(
            verdict(|r, _, _| r.valid_for_s = 1e300),
            "validity_too_long"
        );
    }

    #[test]
    fn a_start_outside_the_trip_is_rejected() {
        // Before the trip (beyond the 1 s rounding) and at or past its end.
        assert_eq!(verdict(|r, _, _| r.start_s = -2.0), "start_outside_trip");
        assert_eq!(verdict(|r, _, _| r.start_s = 1314.0), "start_outside_trip");
    }

    #[test]
    fn a_plan_starting_in_the_future_is_rejected() {
        // now = 125 s: a start at 126 s is rounding, one at 126.5 s is the future.
        assert_eq!(verdict(|r, _, _| r.start_s = 126.0), "accepted");
        assert_eq!(verdict(|r, _, _| r.start_s = 126.5), "starts_in_future");
        assert_eq!(verdict(|r, _, _| r.start_s = 1000.0), "starts_in_future");
    }

    #[test]
    fn a_plan_that_ended_before_now_is_rejected() {
        // 10 samples from 115 s end at 125 s = now: nothing left to follow.
        assert_eq!(verdict(|r, _, _| r.start_s = 115.5), "accepted");
        assert_eq!(verdict(|r, _, _| r.start_s = 115.0), "stale");
    }

    #[test]
    fn battery_powers_beyond_its_limits_are_rejected() {
        for p in [1e308, -1e308, 900_000.0, -345_000.0] {
            assert_eq!(
                verdict(|r, _, _| {
                    r.p_bat_ref_w[2] = p;
                    r.p_demand_ref_w[2] = p + 60_000.0;
                }),
                "battery_power_out_of_range",
                "{p}"
            );
        }
    }

    #[test]
    fn supercapacitor_powers_beyond_its_limits_are_rejected() {
        for p in [1e308, -1e308, 450_000.0, -480_000.0] {
            assert_eq!(
                verdict(|r, _, _| {
                    r.p_sc_ref_w[2] = p;
                    r.p_demand_ref_w[2] = p + 40_000.0;
                }),
                "sc_power_out_of_range",
                "{p}"
            );
        }
    }

    #[test]
    fn unbalanced_samples_are_rejected() {
        assert_eq!(verdict(|r, _, _| r.p_demand_ref_w[4] += 0.5), "accepted");
        assert_eq!(verdict(|r, _, _| r.p_demand_ref_w[4] += 2.0), "unbalanced");
        assert_eq!(verdict(|r, _, _| r.p_demand_ref_w[9] = 1e308), "unbalanced");
    }

    #[test]
    fn a_soc_trajectory_of_the_wrong_length_is_rejected() {
        assert_eq!(
            verdict(|_, s, _| {
                s.pop();
            }),
            "soc_ref_length"
        );
        assert_eq!(verdict(|_, s, _| s.clear()), "soc_ref_length");
        assert_eq!(verdict(|_, s, _| s.push(0.7)), "soc_ref_length");
    }

    #[test]
    fn a_soc_trajectory_outside_the_window_is_rejected() {
        assert_eq!(verdict(|_, s, _| s[10] = 0.496), "accepted");
        for x in [0.49, 1.2, -0.1, f64::NAN, f64::INFINITY] {
            assert_eq!(verdict(|_, s, _| s[5] = x), "soc_ref_out_of_window", "{x}");
        }
    }

    #[test]
    fn absurd_rule_slopes_are_rejected() {
        for slope in [1e9, -50.0, -0.01, 1.51] {
            assert_eq!(
                verdict(|r, _, _| {
                    r.rule = Some(Rule {
                        slope,
                        intercept_w: 0.0,
                    })
                }),
                "rule_slope_out_of_range",
                "{slope}"
            );
        }
    }

    #[test]
    fn absurd_rule_intercepts_are_rejected() {
        for intercept_w in [-5e6, 5e6, 480_000.0, -480_000.0] {
            assert_eq!(
                verdict(|r, _, _| {
                    r.rule = Some(Rule {
                        slope: 0.9,
                        intercept_w,
                    })
                }),
                "rule_intercept_out_of_range",
                "{intercept_w}"
            );
        }
    }

    #[test]
    fn inverted_or_out_of_window_guards_are_rejected() {
        for (low, high) in [
            (0.99, 0.51),
            (0.51, 0.51),
            (0.40, 0.99),
            (0.51, 1.20),
            (f64::NAN, 0.99),
        ] {
            assert_eq!(
                verdict(|_, _, g| {
                    *g = SocGuards {
                        soc_sc_low: low,
                        soc_sc_high: high,
                    }
                }),
                "bad_guards",
                "{low} {high}"
            );
        }
    }

    #[test]
    fn a_nan_clock_accepts_nothing() {
        let offer = PlanOffer {
            reference: reference(),
            soc_sc_ref: None,
            guards: None,
        };
        assert_eq!(
            envelope().check(&offer, f64::NAN).unwrap_err().reason(),
            "starts_in_future"
        );
    }

    #[test]
    fn an_inconsistent_envelope_is_refused_by_field() {
        let mut e = envelope();
        e.p_sc_max_w = -1.0;
        assert_eq!(e.validate().unwrap_err().field, "p_sc_min_w");
        let mut e = envelope();
        e.tolerances.soc_tolerance = f64::NAN;
        assert_eq!(e.validate().unwrap_err().field, "soc_tolerance");
        let mut e = envelope();
        e.position_max_s = Some(-5.0);
        assert_eq!(e.validate().unwrap_err().field, "position_max_s");
    }
}
