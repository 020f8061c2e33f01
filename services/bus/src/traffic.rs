//! The *actual* trip a bus drives: the route's scheduled speed profile with
//! seeded traffic variation (speed noise while moving, longer or shorter
//! stops), and the HESS demand it causes at the bus's actual load.
//!
//! The cloud plans on the scheduled profile at the *predicted* load factor; the
//! bus meets this one. The difference is the prediction error the onboard
//! controller corrects (paper §3.2.3).

use hess_model::{BusModel, DriveCycle};
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use rand_xoshiro::SplitMix64;
use serde::{Deserialize, Serialize};

/// How much the actual trip departs from the schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrafficParams {
    /// Standard deviation of the multiplicative speed noise while moving, fraction (0.05 = 5 %).
    pub speed_noise_frac: f64,
    /// Correlation time of the speed noise, s (an AR(1) process: traffic is not white noise).
    pub speed_noise_corr_s: f64,
    /// Change of each stop's duration, s: uniform in (min, max), rounded; a stop keeps ≥ 1 s.
    pub stop_change_s: (f64, f64),
}

impl Default for TrafficParams {
    fn default() -> Self {
        Self {
            speed_noise_frac: 0.05,
            speed_noise_corr_s: 10.0,
            stop_change_s: (-8.0, 12.0),
        }
    }
}

impl TrafficParams {
    /// No variation at all: the actual trip is the scheduled one.
    pub fn none() -> Self {
        Self {
            speed_noise_frac: 0.0,
            speed_noise_corr_s: 10.0,
            stop_change_s: (0.0, 0.0),
        }
    }

    /// Checks the parameters once, naming the bad one.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.speed_noise_frac.is_finite() && (0.0..=0.5).contains(&self.speed_noise_frac)) {
            return Err(format!(
                "speed_noise_frac {} must be in [0, 0.5]",
                self.speed_noise_frac
            ));
        }
        if !(self.speed_noise_corr_s.is_finite() && self.speed_noise_corr_s >= 1.0) {
            return Err(format!(
                "speed_noise_corr_s {} must be >= 1 s",
                self.speed_noise_corr_s
            ));
        }
        let (lo, hi) = self.stop_change_s;
        if !(lo.is_finite() && hi.is_finite() && lo <= hi && lo > -600.0 && hi < 600.0) {
            return Err(format!(
                "stop_change_s ({lo}, {hi}) must be ordered and within ±600 s"
            ));
        }
        Ok(())
    }
}

/// Below this speed, m/s, the bus counts as standing (as `DriveCycle::stops`).
const STANDING_MPS: f64 = 0.1;

/// Deceleration of the final stop when traffic made the trip longer than the
/// schedule and it is cut to the schedule's length, m/s².
const END_BRAKE_MPS2: f64 = 1.0;

/// The actual speed profile of one trip on `route`, seeded by `seed`.
///
/// Stops (runs of standing samples) are lengthened or shortened, moving samples
/// get correlated multiplicative noise; the result is then fitted to the
/// route's length (trailing samples cut, or standing time added at the
/// terminus), so the trip clock and the route position the cloud plans for
/// stay the same scale. With [`TrafficParams::none`] the route comes back
/// unchanged.
pub fn actual_cycle(route: &DriveCycle, traffic: &TrafficParams, seed: u64) -> DriveCycle {
    let v = route.speed_mps();
    let g = route.grade_rad();
    let n = v.len();
    let mut rng = SplitMix64::seed_from_u64(seed ^ 0x7261_6666_6963_0001);
    let (lo, hi) = traffic.stop_change_s;
    let rho = (-1.0 / traffic.speed_noise_corr_s).exp();
    let innovation = (1.0 - rho * rho).sqrt();
    let mut noise = 0.0;
    let mut speed = Vec::with_capacity(n + 64);
    let mut grade = Vec::with_capacity(n + 64);
    let mut k = 0;
    while k < n {
        if v[k] <= STANDING_MPS {
            let run_end = (k..n).find(|&j| v[j] > STANDING_MPS).unwrap_or(n);
            let len = run_end - k;
            // The first and last standing runs are the termini: keep them, so the
            // trip starts and ends standing as scheduled.
            let change = if k == 0 || run_end == n || lo == hi {
                0
            } else {
                rng.random_range(lo..=hi).round() as i64
            };
            let new_len = (len as i64 + change).max(1) as usize;
            for j in 0..new_len {
                let src = (k + j).min(run_end - 1);
                speed.push(v[src].clamp(0.0, STANDING_MPS));
                grade.push(g[src]);
            }
            k = run_end;
        } else {
            noise = rho * noise + innovation * rng.sample::<f64, _>(StandardNormal);
            let factor = (1.0 + traffic.speed_noise_frac * noise).max(0.0);
            speed.push(v[k] * factor);
            grade.push(g[k]);
            k += 1;
        }
    }
    // Keep the schedule's length (the cloud plans by trip position): pad with
    // standing, or cut — and then brake to a stop at the end, as the route does,
    // instead of ending in motion.
    let cut = speed.len() > n;
    speed.resize(n, 0.0);
    let last_grade = grade.last().copied().unwrap_or(0.0);
    grade.resize(n, last_grade);
    if cut {
        let mut allowed = 0.0;
        for s in speed.iter_mut().rev() {
            if *s <= allowed {
                break;
            }
            *s = allowed;
            allowed += END_BRAKE_MPS2;
        }
    }
    // Every sample is finite and >= 0 by construction; should the checked
    // constructor still refuse, drive the schedule rather than fail the trip.
    DriveCycle::new(format!("{}-actual-{seed}", route.name()), speed, grade)
        .unwrap_or_else(|_| route.clone())
}

/// The HESS demand per step of `cycle` at load factor `plf`, W (eq. 1).
pub fn demand_w(model: &BusModel, cycle: &DriveCycle, plf: f64) -> Vec<f64> {
    model.vehicle.demand_profile_w(cycle, plf)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hess_model::SyntheticCycleParams;

    fn route() -> DriveCycle {
        DriveCycle::synthetic(&SyntheticCycleParams {
            duration_s: 600.0,
            ..Default::default()
        })
        .unwrap()
    }

    #[test]
    fn without_variation_the_actual_trip_is_the_schedule() {
        let r = route();
        assert_eq!(
            actual_cycle(&r, &TrafficParams::none(), 3).speed_mps(),
            r.speed_mps()
        );
    }

    #[test]
    fn traffic_varies_speeds_but_keeps_the_length_and_the_seed() {
        let r = route();
        let t = TrafficParams::default();
        let a = actual_cycle(&r, &t, 1);
        assert_eq!(a.speed_mps().len(), r.speed_mps().len());
        assert_ne!(a.speed_mps(), r.speed_mps());
        assert_eq!(a.speed_mps(), actual_cycle(&r, &t, 1).speed_mps());
        assert_ne!(a.speed_mps(), actual_cycle(&r, &t, 2).speed_mps());
        assert!(a.speed_mps().iter().all(|v| v.is_finite() && *v >= 0.0));
        // The distance stays within the noise of the schedule.
        let ratio = a.distance_m() / r.distance_m();
        assert!((0.8..1.2).contains(&ratio), "{ratio}");
    }

    #[test]
    fn a_trip_lengthened_by_long_stops_is_cut_and_still_ends_standing() {
        let r = route();
        // Every intermediate stop 30-60 s longer: the actual trip overruns the
        // schedule and is cut to its length.
        let t = TrafficParams {
            stop_change_s: (30.0, 60.0),
            ..Default::default()
        };
        for seed in 1..20 {
            let a = actual_cycle(&r, &t, seed);
            let v = a.speed_mps();
            assert_eq!(v.len(), r.speed_mps().len());
            assert_eq!(*v.last().unwrap(), 0.0, "seed {seed}: the trip ends moving");
            // the final stop brakes no harder than the end deceleration
            let k = v.len() - 1;
            assert!(
                v[k - 1] <= END_BRAKE_MPS2 + 1e-12,
                "seed {seed}: {} m/s before the end",
                v[k - 1]
            );
        }
    }

    #[test]
    fn bad_parameters_are_named() {
        let t = TrafficParams {
            speed_noise_frac: 2.0,
            ..Default::default()
        };
        assert!(t.validate().unwrap_err().contains("speed_noise_frac"));
    }
}
