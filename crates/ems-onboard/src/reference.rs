//! The reference plan sent by the cloud, its validation and its time lookup.

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::config::Rule;
use crate::limits::Store;
use crate::split::FallbackReason;

/// A reference plan from the cloud DP (paper §3.2.1, Fig. 10).
///
/// Sample `k` holds over `[start_s + k·dt_s, start_s + (k+1)·dt_s)` on the controller clock.
/// The plan is usable at `now_s` while `now_s < start_s + valid_for_s` (the paper follows the
/// first 60 s of a 1200 s plan) and the sample index lies inside the arrays.
///
/// The arrays are balanced, `p_demand_ref_w[k] = p_bat_ref_w[k] + p_sc_ref_w[k]` (the DP
/// builds `P_bat = P_demand − P_sc`); the acceptance check
/// ([`crate::PlanEnvelope::check`]) refuses a plan that is not. Should an unbalanced sample
/// reach the control law anyway (through [`Reference::validate`] alone), the battery takes the
/// remainder so the bus still gets its demand.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reference {
    /// Controller-clock time of sample 0, s.
    pub start_s: f64,
    /// Sample period, s (1 s in the paper).
    pub dt_s: f64,
    /// How long after `start_s` the plan may be followed, s.
    pub valid_for_s: f64,
    /// Predicted demand the DP planned for, W.
    pub p_demand_ref_w: Vec<f64>,
    /// Planned battery power, W.
    pub p_bat_ref_w: Vec<f64>,
    /// Planned SC power, W.
    pub p_sc_ref_w: Vec<f64>,
    /// Rule fitted to this plan; splits the demand error now, and becomes the fallback rule.
    /// `None`: the plan brought no rule (its fit was singular), the rule in force stays.
    pub rule: Option<Rule>,
}

/// One second of a [`Reference`]: the planned demand and split, W.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReferencePoint {
    /// Predicted demand, W.
    pub p_demand_ref_w: f64,
    /// Planned battery power, W.
    pub p_bat_ref_w: f64,
    /// Planned SC power, W.
    pub p_sc_ref_w: f64,
}

impl ReferencePoint {
    /// True if all three powers are finite.
    pub fn is_finite(&self) -> bool {
        self.p_demand_ref_w.is_finite()
            && self.p_bat_ref_w.is_finite()
            && self.p_sc_ref_w.is_finite()
    }
}

impl Reference {
    /// Number of samples (the length of each array once validated).
    pub fn len(&self) -> usize {
        self.p_demand_ref_w.len()
    }

    /// True if the plan has no samples (such a plan fails [`Reference::validate`]).
    pub fn is_empty(&self) -> bool {
        self.p_demand_ref_w.is_empty()
    }

    /// The structural part of the acceptance check, what the control law needs to run at all:
    /// finite `start_s`, `dt_s > 0` and `valid_for_s > 0` (both finite), non-empty arrays of
    /// equal length with finite entries, and a finite rule. Whether the values are possible for
    /// the bus is [`crate::PlanEnvelope::check`]'s job (which calls this first).
    pub fn validate(&self) -> Result<(), ReferenceError> {
        if !self.start_s.is_finite() {
            return Err(ReferenceError::NonFiniteStart {
                start_s: self.start_s,
            });
        }
        if !(self.dt_s.is_finite() && self.dt_s > 0.0) {
            return Err(ReferenceError::NonPositiveStep { dt_s: self.dt_s });
        }
        if !(self.valid_for_s.is_finite() && self.valid_for_s > 0.0) {
            return Err(ReferenceError::NonPositiveValidity {
                valid_for_s: self.valid_for_s,
            });
        }
        let (n_demand, n_bat, n_sc) = (
            self.p_demand_ref_w.len(),
            self.p_bat_ref_w.len(),
            self.p_sc_ref_w.len(),
        );
        if n_demand != n_bat || n_demand != n_sc {
            return Err(ReferenceError::LengthMismatch {
                p_demand_ref_len: n_demand,
                p_bat_ref_len: n_bat,
                p_sc_ref_len: n_sc,
            });
        }
        if n_demand == 0 {
            return Err(ReferenceError::Empty);
        }
        let arrays = [
            ("p_demand_ref_w", &self.p_demand_ref_w),
            ("p_bat_ref_w", &self.p_bat_ref_w),
            ("p_sc_ref_w", &self.p_sc_ref_w),
        ];
        for (array, values) in arrays {
            if let Some(index) = values.iter().position(|v| !v.is_finite()) {
                return Err(ReferenceError::NonFiniteSample {
                    array,
                    index,
                    value: values[index],
                });
            }
        }
        if let Some(rule) = self.rule.filter(|r| !r.is_finite()) {
            return Err(ReferenceError::NonFiniteRule(rule));
        }
        Ok(())
    }

    /// The sample index for `now_s`: `k = floor((now_s − start_s) / dt_s)`, usable if
    /// `0 <= k < len` and `now_s < start_s + valid_for_s`.
    ///
    /// Errors say why not: [`FallbackReason::NonFiniteTime`] for a NaN or infinite clock,
    /// [`FallbackReason::Expired`] past the validity, [`FallbackReason::OutOfRange`] before
    /// the start or past the arrays. Assumes a validated reference.
    pub fn index_at(&self, now_s: f64) -> Result<usize, FallbackReason> {
        if !now_s.is_finite() {
            return Err(FallbackReason::NonFiniteTime);
        }
        if now_s >= self.start_s + self.valid_for_s {
            return Err(FallbackReason::Expired);
        }
        let k = ((now_s - self.start_s) / self.dt_s).floor();
        // `k < len` as floats first: the cast below saturates, so this keeps huge `k` out.
        if k >= 0.0 && k < self.len() as f64 {
            Ok(k as usize)
        } else {
            Err(FallbackReason::OutOfRange)
        }
    }

    /// Sample `k`, if it exists.
    pub fn point(&self, k: usize) -> Option<ReferencePoint> {
        Some(ReferencePoint {
            p_demand_ref_w: *self.p_demand_ref_w.get(k)?,
            p_bat_ref_w: *self.p_bat_ref_w.get(k)?,
            p_sc_ref_w: *self.p_sc_ref_w.get(k)?,
        })
    }

    /// The sample for `now_s` (see [`Reference::index_at`]).
    pub fn point_at(&self, now_s: f64) -> Result<ReferencePoint, FallbackReason> {
        let k = self.index_at(now_s)?;
        self.point(k).ok_or(FallbackReason::OutOfRange)
    }
}

/// Why a [`Reference`] was rejected.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ReferenceError {
    /// `start_s` is NaN or infinite.
    NonFiniteStart {
        /// The rejected start time, s.
        start_s: f64,
    },
    /// `dt_s` is not a finite positive number.
    NonPositiveStep {
        /// The rejected sample period, s.
        dt_s: f64,
    },
    /// `valid_for_s` is not a finite positive number.
    NonPositiveValidity {
        /// The rejected validity, s.
        valid_for_s: f64,
    },
    /// The three arrays differ in length.
    LengthMismatch {
        /// Length of `p_demand_ref_w`.
        p_demand_ref_len: usize,
        /// Length of `p_bat_ref_w`.
        p_bat_ref_len: usize,
        /// Length of `p_sc_ref_w`.
        p_sc_ref_len: usize,
    },
    /// The arrays are empty.
    Empty,
    /// An array entry is NaN or infinite.
    NonFiniteSample {
        /// Name of the offending array.
        array: &'static str,
        /// Index of the first bad entry.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// The plan's rule has a non-finite coefficient.
    NonFiniteRule(Rule),
    /// The plan is sampled at another step than the controller's.
    StepMismatch {
        /// The plan's sample period, s.
        dt_s: f64,
        /// The controller's step, s.
        expected_s: f64,
    },
    /// `valid_for_s` is longer than the envelope allows.
    ValidityTooLong {
        /// The rejected validity, s.
        valid_for_s: f64,
        /// The longest accepted, s.
        max_s: f64,
    },
    /// The plan starts at a position outside the trip being driven.
    StartOutsideTrip {
        /// The plan's start, s.
        start_s: f64,
        /// Where the trip starts, s.
        trip_from_s: f64,
        /// Where it ends, s (infinite: no end known).
        trip_to_s: f64,
    },
    /// The plan starts later than now (beyond the rounding tolerance).
    StartsInFuture {
        /// The plan's start, s.
        start_s: f64,
        /// The controller's clock, s.
        now_s: f64,
    },
    /// The plan ended before now: nothing of it can be followed.
    Stale {
        /// Where its last sample ends, s.
        end_s: f64,
        /// The controller's clock, s.
        now_s: f64,
    },
    /// A reference power lies outside what the store can deliver or absorb.
    PowerOutOfRange {
        /// The store.
        store: Store,
        /// Index of the first bad sample.
        index: usize,
        /// Its power, W.
        value_w: f64,
        /// The accepted range, W.
        min_w: f64,
        /// The accepted range, W.
        max_w: f64,
    },
    /// `p_bat_ref_w + p_sc_ref_w` differs from `p_demand_ref_w` beyond the tolerance.
    Unbalanced {
        /// Index of the first bad sample.
        index: usize,
        /// `P_bat + P_sc − P_demand`, W.
        residual_w: f64,
        /// The largest accepted residual, W.
        tolerance_w: f64,
    },
    /// `soc_sc_ref` is not one sample longer than the power arrays.
    SocTrajectoryLength {
        /// Its length.
        len: usize,
        /// The length expected.
        expected: usize,
    },
    /// A planned SOC_sc lies outside the hard window (or is not finite).
    SocTrajectoryOutsideWindow {
        /// Index of the first bad sample.
        index: usize,
        /// Its value, fraction.
        soc_sc: f64,
        /// The accepted window, fractions.
        min: f64,
        /// The accepted window, fractions.
        max: f64,
    },
    /// The rule's slope lies outside the accepted range.
    RuleSlopeOutOfRange {
        /// The rejected slope, W/W.
        slope: f64,
        /// The accepted range, W/W.
        min: f64,
        /// The accepted range, W/W.
        max: f64,
    },
    /// The rule's intercept (the SC power at zero demand) lies outside the SC's power range.
    RuleInterceptOutOfRange {
        /// The rejected intercept, W.
        intercept_w: f64,
        /// The accepted range, W.
        min_w: f64,
        /// The accepted range, W.
        max_w: f64,
    },
    /// The plan's guards are not finite, not ordered or not inside the hard SOC_sc window.
    BadGuards {
        /// The rejected lower guard.
        soc_sc_low: f64,
        /// The rejected upper guard.
        soc_sc_high: f64,
        /// The window they must lie in, fractions.
        window_min: f64,
        /// The window they must lie in, fractions.
        window_max: f64,
    },
}

impl ReferenceError {
    /// A stable snake_case code of the reason, for counters and logs.
    pub fn reason(&self) -> &'static str {
        match self {
            ReferenceError::NonFiniteStart { .. } => "non_finite_start",
            ReferenceError::NonPositiveStep { .. } => "bad_dt",
            ReferenceError::NonPositiveValidity { .. } => "bad_validity",
            ReferenceError::LengthMismatch { .. } => "length_mismatch",
            ReferenceError::Empty => "empty",
            ReferenceError::NonFiniteSample { .. } => "non_finite_sample",
            ReferenceError::NonFiniteRule(_) => "non_finite_rule",
            ReferenceError::StepMismatch { .. } => "dt_mismatch",
            ReferenceError::ValidityTooLong { .. } => "validity_too_long",
            ReferenceError::StartOutsideTrip { .. } => "start_outside_trip",
            ReferenceError::StartsInFuture { .. } => "starts_in_future",
            ReferenceError::Stale { .. } => "stale",
            ReferenceError::PowerOutOfRange {
                store: Store::Battery,
                ..
            } => "battery_power_out_of_range",
            ReferenceError::PowerOutOfRange {
                store: Store::Supercapacitor,
                ..
            } => "sc_power_out_of_range",
            ReferenceError::Unbalanced { .. } => "unbalanced",
            ReferenceError::SocTrajectoryLength { .. } => "soc_ref_length",
            ReferenceError::SocTrajectoryOutsideWindow { .. } => "soc_ref_out_of_window",
            ReferenceError::RuleSlopeOutOfRange { .. } => "rule_slope_out_of_range",
            ReferenceError::RuleInterceptOutOfRange { .. } => "rule_intercept_out_of_range",
            ReferenceError::BadGuards { .. } => "bad_guards",
        }
    }
}

impl fmt::Display for ReferenceError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ReferenceError::NonFiniteStart { start_s } => {
                write!(
                    f,
                    "reference: start_s = {start_s}, expected a finite time in s"
                )
            }
            ReferenceError::NonPositiveStep { dt_s } => {
                write!(
                    f,
                    "reference: dt_s = {dt_s}, expected a finite period > 0 s"
                )
            }
            ReferenceError::NonPositiveValidity { valid_for_s } => write!(
                f,
                "reference: valid_for_s = {valid_for_s}, expected a finite duration > 0 s"
            ),
            ReferenceError::LengthMismatch {
                p_demand_ref_len,
                p_bat_ref_len,
                p_sc_ref_len,
            } => write!(
                f,
                "reference: arrays must have equal lengths, got p_demand_ref_w {p_demand_ref_len}, \
                 p_bat_ref_w {p_bat_ref_len}, p_sc_ref_w {p_sc_ref_len}"
            ),
            ReferenceError::Empty => write!(f, "reference: the arrays are empty"),
            ReferenceError::NonFiniteSample {
                array,
                index,
                value,
            } => write!(
                f,
                "reference: {array}[{index}] = {value}, expected a finite power in W"
            ),
            ReferenceError::NonFiniteRule(rule) => write!(
                f,
                "reference: rule must have finite coefficients, got slope = {} and \
                 intercept_w = {}",
                rule.slope, rule.intercept_w
            ),
            ReferenceError::StepMismatch { dt_s, expected_s } => write!(
                f,
                "reference: dt_s = {dt_s}, expected the controller's step {expected_s} s"
            ),
            ReferenceError::ValidityTooLong { valid_for_s, max_s } => write!(
                f,
                "reference: valid_for_s = {valid_for_s}, expected at most {max_s} s"
            ),
            ReferenceError::StartOutsideTrip {
                start_s,
                trip_from_s,
                trip_to_s,
            } => write!(
                f,
                "reference: start_s = {start_s}, expected a position of the trip being driven \
                 [{trip_from_s}, {trip_to_s}) s"
            ),
            ReferenceError::StartsInFuture { start_s, now_s } => write!(
                f,
                "reference: start_s = {start_s} lies in the future of the controller's clock \
                 ({now_s} s)"
            ),
            ReferenceError::Stale { end_s, now_s } => write!(
                f,
                "reference: ends at {end_s} s, before the controller's clock ({now_s} s)"
            ),
            ReferenceError::PowerOutOfRange {
                store,
                index,
                value_w,
                min_w,
                max_w,
            } => {
                let array = match store {
                    Store::Battery => "p_bat_ref_w",
                    Store::Supercapacitor => "p_sc_ref_w",
                };
                write!(
                    f,
                    "reference: {array}[{index}] = {value_w} W, expected a {store} power in \
                     [{min_w}, {max_w}] W"
                )
            }
            ReferenceError::Unbalanced {
                index,
                residual_w,
                tolerance_w,
            } => write!(
                f,
                "reference: p_bat_ref_w[{index}] + p_sc_ref_w[{index}] differs from \
                 p_demand_ref_w[{index}] by {residual_w} W, expected at most {tolerance_w} W"
            ),
            ReferenceError::SocTrajectoryLength { len, expected } => write!(
                f,
                "reference: soc_sc_ref has {len} samples, expected {expected} (one more than \
                 the power arrays)"
            ),
            ReferenceError::SocTrajectoryOutsideWindow {
                index,
                soc_sc,
                min,
                max,
            } => write!(
                f,
                "reference: soc_sc_ref[{index}] = {soc_sc}, expected a SOC fraction in \
                 [{min}, {max}]"
            ),
            ReferenceError::RuleSlopeOutOfRange { slope, min, max } => write!(
                f,
                "reference: rule slope = {slope}, expected a share in [{min}, {max}] W/W"
            ),
            ReferenceError::RuleInterceptOutOfRange {
                intercept_w,
                min_w,
                max_w,
            } => write!(
                f,
                "reference: rule intercept_w = {intercept_w} W, expected a supercapacitor power \
                 in [{min_w}, {max_w}] W"
            ),
            ReferenceError::BadGuards {
                soc_sc_low,
                soc_sc_high,
                window_min,
                window_max,
            } => write!(
                f,
                "reference: guards soc_sc_low = {soc_sc_low}, soc_sc_high = {soc_sc_high}, \
                 expected low < high, both in [{window_min}, {window_max}]"
            ),
        }
    }
}

impl std::error::Error for ReferenceError {}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan() -> Reference {
        Reference {
            start_s: 100.0,
            dt_s: 1.0,
            valid_for_s: 60.0,
            p_demand_ref_w: vec![10.0, 20.0, 30.0],
            p_bat_ref_w: vec![4.0, 8.0, 12.0],
            p_sc_ref_w: vec![6.0, 12.0, 18.0],
            rule: Some(Rule {
                slope: 0.6,
                intercept_w: 0.0,
            }),
        }
    }

    #[test]
    fn index_is_the_floor_of_elapsed_samples() {
        let r = plan();
        assert_eq!(r.index_at(100.0), Ok(0));
        assert_eq!(r.index_at(100.999), Ok(0));
        assert_eq!(r.index_at(101.0), Ok(1));
        assert_eq!(r.index_at(102.5), Ok(2));
        assert_eq!(
            r.point_at(101.0),
            Ok(ReferencePoint {
                p_demand_ref_w: 20.0,
                p_bat_ref_w: 8.0,
                p_sc_ref_w: 12.0
            })
        );
    }

    #[test]
    fn time_before_start_or_past_arrays_is_out_of_range() {
        let r = plan();
        assert_eq!(r.index_at(99.5), Err(FallbackReason::OutOfRange));
        // 103 s is inside the 60 s validity but past the 3 samples.
        assert_eq!(r.index_at(103.0), Err(FallbackReason::OutOfRange));
    }

    #[test]
    fn time_past_validity_is_expired_even_inside_the_arrays() {
        let mut r = plan();
        r.valid_for_s = 1.5;
        assert_eq!(r.index_at(101.4), Ok(1));
        assert_eq!(r.index_at(101.5), Err(FallbackReason::Expired));
        assert_eq!(r.index_at(1e300), Err(FallbackReason::Expired));
    }

    #[test]
    fn non_finite_time_is_reported() {
        let r = plan();
        assert_eq!(r.index_at(f64::NAN), Err(FallbackReason::NonFiniteTime));
        assert_eq!(
            r.index_at(f64::NEG_INFINITY),
            Err(FallbackReason::NonFiniteTime)
        );
    }

    #[test]
    fn each_invalid_field_is_rejected_by_name() {
        assert_eq!(plan().validate(), Ok(()));
        type Spoil = fn(&mut Reference);
        let cases: [(Spoil, &str); 8] = [
            (|r| r.start_s = f64::NAN, "start_s"),
            (|r| r.dt_s = 0.0, "dt_s"),
            (|r| r.dt_s = f64::INFINITY, "dt_s"),
            (|r| r.valid_for_s = -1.0, "valid_for_s"),
            (
                |r| {
                    r.p_bat_ref_w.pop();
                },
                "equal lengths",
            ),
            (|r| r.p_sc_ref_w[2] = f64::NAN, "p_sc_ref_w[2]"),
            (
                |r| {
                    r.rule = Some(Rule {
                        slope: 0.5,
                        intercept_w: f64::INFINITY,
                    })
                },
                "rule",
            ),
            (
                |r| {
                    r.p_demand_ref_w.clear();
                    r.p_bat_ref_w.clear();
                    r.p_sc_ref_w.clear();
                },
                "empty",
            ),
        ];
        for (spoil, named) in cases {
            let mut r = plan();
            spoil(&mut r);
            let err = r.validate().unwrap_err();
            assert!(err.to_string().contains(named), "{err} should name {named}");
        }
    }
}
