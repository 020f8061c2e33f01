//! The reference plan sent by the cloud, its validation and its time lookup.

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::config::Rule;
use crate::split::FallbackReason;

/// A reference plan from the cloud DP (paper §3.2.1, Fig. 10).
///
/// Sample `k` holds over `[start_s + k·dt_s, start_s + (k+1)·dt_s)` on the controller clock.
/// The plan is usable at `now_s` while `now_s < start_s + valid_for_s` (the paper follows the
/// first 60 s of a 1200 s plan) and the sample index lies inside the arrays.
///
/// The arrays are normally balanced, `p_demand_ref_w[k] = p_bat_ref_w[k] + p_sc_ref_w[k]`.
/// An unbalanced sample (say, the DP could not serve a predicted peak) is accepted: the
/// controller then lets the battery take the remainder so the bus still gets its demand.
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

    /// Checks what [`crate::OnboardController::install_reference`] requires: finite
    /// `start_s`, `dt_s > 0` and `valid_for_s > 0` (both finite), non-empty arrays of equal
    /// length with finite entries, and a finite rule.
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
