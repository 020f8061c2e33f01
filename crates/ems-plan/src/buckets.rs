//! Bucketing of table conditions: which buses share one full-trip value table.
//!
//! A fleet shares a table among the buses whose condition falls in the same bucket, solved
//! at the bucket's centre, so a bus is planned on a table up to half a bucket from its own
//! condition. The widths come from a measurement (`ems-lab buckets`: the settled cost a trip
//! loses on a neighbouring condition's table) and a tolerance of 0.05 % of the trip's cost:
//!
//! * **PLF**: uniform, 0.1 — the loss grows with the offset (0.039 % at 0.05 from the centre).
//! * **SOH**: uniform in `ln(1 − SOH)`, the battery's wear, 0.8 per bucket. The marginal
//!   aging cost of the battery model falls steeply with wear (a new battery's trip costs 3×
//!   that of one at SOH 0.98), so equal SOH steps are not equal cost steps: 0.001 of SOH
//!   already loses 0.01 % at SOH 1, while at SOH 0.7 an offset of 0.2 loses 0.015 %. Buckets
//!   of constant *relative* wear follow that; wear below [`MIN_WEAR`] counts as new.
//! * **Battery SOC**: uniform, 0.2 — the loss stays below 0.0001 % for offsets up to 0.2.
//! * **Charge-sustaining target**: uniform, 0.05 — below 0.001 % up to 0.05 from the centre
//!   for targets from 0.6 up; below 0.6, near the low guard (0.51), the cost of a trip turns
//!   sensitive to its table's target (0.16–0.43 % for 0.01–0.03 off around 0.57), so there
//!   the buckets are 0.01 wide ([`TableBuckets::soc_sc_target_fine_below`]).

use serde::{Deserialize, Serialize};

use crate::error::PlanError;
use crate::pipeline::TableCondition;

/// Battery wear (1 − SOH) below which a battery is treated as new: the bucket of the
/// smallest wear holds every SOH in [1 − MIN_WEAR, 1].
pub const MIN_WEAR: f64 = 1e-3;

/// Bucket widths of the table-cache key.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TableBuckets {
    /// PLF bucket width (fraction).
    pub plf: f64,
    /// SOH bucket width in `ln(1 − SOH)` (0.8: a bucket spans a factor e^0.8 ≈ 2.2 of wear).
    pub soh_wear_ln: f64,
    /// Battery-SOC bucket width (fraction).
    pub soc_bat: f64,
    /// Charge-sustaining-target bucket width (fraction of SOC_sc).
    pub soc_sc_target: f64,
    /// Targets below this SOC_sc get buckets of [`FINE_TARGET_BUCKET`] instead.
    pub soc_sc_target_fine_below: f64,
}

/// Width of a target bucket below [`TableBuckets::soc_sc_target_fine_below`].
pub const FINE_TARGET_BUCKET: f64 = 0.01;

impl Default for TableBuckets {
    fn default() -> Self {
        Self {
            plf: 0.1,
            soh_wear_ln: 0.8,
            soc_bat: 0.2,
            soc_sc_target: 0.05,
            soc_sc_target_fine_below: 0.6,
        }
    }
}

/// The bucket indices of a condition: equal keys share a table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct BucketKey {
    pub plf: i64,
    pub soh: i64,
    pub soc_bat: i64,
    pub soc_sc_target: i64,
}

/// Width-`w` bucket index of `x` and its centre.
fn uniform(x: f64, w: f64) -> (i64, f64) {
    let i = (x / w).round() as i64;
    (i, i as f64 * w)
}

impl TableBuckets {
    /// Every width finite and positive (PLF, battery SOC and target at most 1).
    pub fn validate(&self) -> Result<(), PlanError> {
        for (field, w, max) in [
            ("plf_bucket", self.plf, 1.0),
            ("soh_wear_bucket", self.soh_wear_ln, 10.0),
            ("soc_bat_bucket", self.soc_bat, 1.0),
            ("soc_sc_target_bucket", self.soc_sc_target, 1.0),
        ] {
            if !(w.is_finite() && w > 0.0 && w <= max) {
                return Err(PlanError::BadConfig {
                    field,
                    reason: format!("{w} must be a bucket width in (0, {max}]"),
                });
            }
        }
        if !(0.0..=1.0).contains(&self.soc_sc_target_fine_below) {
            return Err(PlanError::BadConfig {
                field: "soc_sc_target_fine_below",
                reason: format!(
                    "{} must be a SOC_sc fraction in [0, 1]",
                    self.soc_sc_target_fine_below
                ),
            });
        }
        Ok(())
    }

    /// The key of `c` and the condition its shared table is solved for (the bucket's
    /// centre; the target clamped to `target_range`, every fraction to [0, 1]).
    pub fn bucket(
        &self,
        c: TableCondition,
        target_range: (f64, f64),
    ) -> (BucketKey, TableCondition) {
        let (plf_i, plf_c) = uniform(c.plf, self.plf);
        let wear = (1.0 - c.soh).clamp(MIN_WEAR, 1.0);
        let (soh_i, wear_ln_c) = uniform(wear.ln(), self.soh_wear_ln);
        let (bat_i, bat_c) = uniform(c.soc_bat, self.soc_bat);
        // Fine buckets take negative indices, so the two zones never share a key.
        let (tgt_i, tgt_c) = if c.soc_sc_target < self.soc_sc_target_fine_below {
            let (i, centre) = uniform(c.soc_sc_target, FINE_TARGET_BUCKET);
            (-1 - i, centre)
        } else {
            uniform(c.soc_sc_target, self.soc_sc_target)
        };
        let key = BucketKey {
            plf: plf_i,
            soh: soh_i,
            soc_bat: bat_i,
            soc_sc_target: tgt_i,
        };
        let centre = TableCondition {
            plf: plf_c.clamp(0.0, 1.0),
            soh: (1.0 - wear_ln_c.exp()).clamp(0.0, 1.0),
            soc_bat: bat_c.clamp(0.0, 1.0),
            soc_sc_target: tgt_c.clamp(target_range.0, target_range.1),
        };
        (key, centre)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cond(plf: f64, soh: f64, soc_bat: f64, soc_sc_target: f64) -> TableCondition {
        TableCondition {
            plf,
            soh,
            soc_bat,
            soc_sc_target,
        }
    }

    #[test]
    fn uniform_buckets_round_to_the_nearest_centre() {
        let b = TableBuckets::default();
        let (k, c) = b.bucket(cond(0.535, 0.9, 0.61, 0.81), (0.45, 1.0));
        assert_eq!((k.plf, k.soc_bat, k.soc_sc_target), (5, 3, 16));
        assert!((c.plf - 0.5).abs() < 1e-12);
        assert!((c.soc_bat - 0.6).abs() < 1e-12);
        assert!((c.soc_sc_target - 0.8).abs() < 1e-12);
    }

    #[test]
    fn soh_buckets_are_narrow_for_new_batteries_and_wide_for_old_ones() {
        let b = TableBuckets::default();
        let key = |soh| b.bucket(cond(0.5, soh, 0.6, 0.8), (0.45, 1.0)).0.soh;
        // Every battery within MIN_WEAR of new shares one bucket, centred near new.
        assert_eq!(key(1.0), key(1.0 - MIN_WEAR));
        let new_centre = b.bucket(cond(0.5, 1.0, 0.6, 0.8), (0.45, 1.0)).1.soh;
        assert!(new_centre > 0.999 && new_centre < 1.0, "{new_centre}");
        // 0.995 and 0.99 differ (wear 0.005 and 0.01); 0.69 and 0.40 do not (wear 0.31, 0.6).
        assert_ne!(key(0.995), key(0.99));
        assert_eq!(key(0.69), key(0.40));
        // A centre is within half a bucket of its members, in ln(wear).
        for soh in [0.999, 0.98, 0.93, 0.8, 0.55, 0.2] {
            let c = b.bucket(cond(0.5, soh, 0.6, 0.8), (0.45, 1.0)).1.soh;
            let d = ((1.0 - c).ln() - (1.0_f64 - soh).ln()).abs();
            assert!(d <= 0.4 + 1e-12, "soh {soh}: centre {c}");
        }
    }

    #[test]
    fn targets_near_the_low_guard_get_fine_buckets() {
        let b = TableBuckets::default();
        let t = |x| b.bucket(cond(0.5, 0.9, 0.6, x), (0.45, 1.0));
        assert!((t(0.572).1.soc_sc_target - 0.57).abs() < 1e-12);
        assert_ne!(t(0.572).0, t(0.581).0);
        assert!((t(0.62).1.soc_sc_target - 0.6).abs() < 1e-12);
        assert_eq!(t(0.61).0, t(0.62).0);
        // The zones never share a key: 0.595 (fine) and 0.6 (coarse) differ.
        assert_ne!(t(0.595).0, t(0.6).0);
        // The centre stays on the grid.
        assert!((t(0.452).1.soc_sc_target - 0.45).abs() < 1e-12);
    }

    #[test]
    fn bad_widths_are_refused_by_name() {
        let b = TableBuckets {
            soh_wear_ln: 0.0,
            ..TableBuckets::default()
        };
        let e = b.validate().unwrap_err().to_string();
        assert!(e.contains("soh_wear_bucket"), "{e}");
        assert!(TableBuckets::default().validate().is_ok());
    }
}
