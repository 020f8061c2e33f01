//! Longitudinal vehicle model: speed profile + load → HESS power demand (eq. 1-2).

use crate::cycle::DriveCycle;
use crate::params::{ParamError, VehicleParams};

/// A city bus body with its drivetrain efficiencies.
#[derive(Debug, Clone, PartialEq)]
pub struct Vehicle {
    params: VehicleParams,
}

impl Vehicle {
    /// Builds the model; `params` must already be valid (see [`crate::HessParams::validate`]).
    pub fn new(params: VehicleParams) -> Result<Self, ParamError> {
        let full = crate::HessParams {
            vehicle: params.clone(),
            ..Default::default()
        };
        full.validate()?;
        Ok(Self { params })
    }

    /// The parameters.
    pub fn params(&self) -> &VehicleParams {
        &self.params
    }

    /// Total mass at a passenger load factor, eq. (2), kg. `plf` is a fraction in [0, 1].
    pub fn mass_kg(&self, plf: f64) -> f64 {
        let p = &self.params;
        p.empty_mass_kg + p.person_mass_kg * p.max_passengers * plf
    }

    /// Mechanical power at the wheels over one step, W (positive = traction).
    ///
    /// `v0_mps`, `v1_mps`: speeds at the start and end of the step; `grade_rad`:
    /// road slope; `dt_s`: step length. Uses the mean speed and the mean
    /// acceleration over the step.
    pub fn wheel_power_w(
        &self,
        v0_mps: f64,
        v1_mps: f64,
        grade_rad: f64,
        plf: f64,
        dt_s: f64,
    ) -> f64 {
        let p = &self.params;
        let m = self.mass_kg(plf);
        let v = 0.5 * (v0_mps + v1_mps);
        let a = (v1_mps - v0_mps) / dt_s;
        let rolling = m * p.gravity_mps2 * p.rolling_resistance * v * grade_rad.cos();
        let aero = 0.5 * p.drag_coefficient * p.frontal_area_m2 * p.air_density_kgpm3 * v * v * v;
        let inertia = m * v * a;
        let climb = m * p.gravity_mps2 * v * grade_rad.sin();
        rolling + aero + inertia + climb
    }

    /// Electric power the HESS must deliver over one step, W, eq. (1):
    /// traction is divided by η_T·η_md, braking is multiplied by η_r; the
    /// auxiliary load is added on top.
    pub fn demand_w(&self, v0_mps: f64, v1_mps: f64, grade_rad: f64, plf: f64, dt_s: f64) -> f64 {
        let p = &self.params;
        let wheel = self.wheel_power_w(v0_mps, v1_mps, grade_rad, plf, dt_s);
        let electric = if wheel > 0.0 {
            wheel / (p.transmission_efficiency * p.motor_efficiency)
        } else {
            wheel * p.regen_efficiency
        };
        electric + p.auxiliary_power_w
    }

    /// Power demand of every step of a 1 Hz drive cycle at a constant PLF, W.
    /// A cycle of N speeds gives N−1 steps.
    pub fn demand_profile_w(&self, cycle: &DriveCycle, plf: f64) -> Vec<f64> {
        let v = cycle.speed_mps();
        let g = cycle.grade_rad();
        (0..cycle.steps())
            .map(|k| self.demand_w(v[k], v[k + 1], 0.5 * (g[k] + g[k + 1]), plf, cycle.dt_s()))
            .collect()
    }

    /// Power demand with a PLF that changes along the trip, W: one PLF per step
    /// (`cycle.steps()` values), or `None` when the lengths differ.
    pub fn demand_profile_varying_w(
        &self,
        cycle: &DriveCycle,
        plf_per_step: &[f64],
    ) -> Option<Vec<f64>> {
        if plf_per_step.len() != cycle.steps() {
            return None;
        }
        let v = cycle.speed_mps();
        let g = cycle.grade_rad();
        Some(
            (0..cycle.steps())
                .map(|k| {
                    self.demand_w(
                        v[k],
                        v[k + 1],
                        0.5 * (g[k] + g[k + 1]),
                        plf_per_step[k],
                        cycle.dt_s(),
                    )
                })
                .collect(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bus() -> Vehicle {
        Vehicle::new(VehicleParams::default()).unwrap()
    }

    #[test]
    fn mass_follows_eq2() {
        // 13500 + 70 * 145 * 1.0 = 23650 kg; at 0.5: 13500 + 5075 = 18575 kg.
        assert_eq!(bus().mass_kg(1.0), 23_650.0);
        assert_eq!(bus().mass_kg(0.5), 18_575.0);
        assert_eq!(bus().mass_kg(0.0), 13_500.0);
    }

    #[test]
    fn traction_demand_matches_hand_computation() {
        // v0 = 9, v1 = 11 m/s, flat, PLF 1, dt 1 s: v = 10, a = 2.
        // rolling = 23650*9.8*0.018*10 = 41718.6 W
        // aero    = 0.5*0.7*7.5*1.29*1000 = 3386.25 W
        // inertia = 23650*10*2 = 473000 W
        // wheel   = 518104.85 W; electric = 518104.85 / (0.9*0.85) = 677261.24 W
        let p = bus().demand_w(9.0, 11.0, 0.0, 1.0, 1.0);
        assert!((p - 677_261.24).abs() < 0.05, "{p}");
    }

    #[test]
    fn braking_demand_is_scaled_by_regen_efficiency() {
        // v0 = 11, v1 = 9, PLF 0: m = 13500, v = 10, a = -2.
        // rolling = 13500*9.8*0.018*10 = 23814; aero = 3386.25; inertia = -270000
        // wheel = -242799.75 W; electric = -242799.75*0.65 = -157819.84 W
        let p = bus().demand_w(11.0, 9.0, 0.0, 0.0, 1.0);
        assert!((p + 157_819.84).abs() < 0.01, "{p}");
    }

    #[test]
    fn grade_adds_climbing_power() {
        // Constant 10 m/s on a 0.05 rad slope, PLF 0:
        // rolling = 13500*9.8*0.018*10*cos(0.05) = 23814*0.99875 = 23784.24
        // climb = 13500*9.8*10*sin(0.05) = 1323000*0.0499792 = 66122.48
        // aero = 3386.25 → wheel = 93292.97 → electric /0.765 = 121951.6
        let p = bus().demand_w(10.0, 10.0, 0.05, 0.0, 1.0);
        assert!((p - 121_951.6).abs() < 0.5, "{p}");
    }

    #[test]
    fn standing_still_needs_only_auxiliary_power() {
        let mut params = VehicleParams::default();
        assert_eq!(
            Vehicle::new(params.clone())
                .unwrap()
                .demand_w(0.0, 0.0, 0.0, 1.0, 1.0),
            0.0
        );
        params.auxiliary_power_w = 5_000.0;
        assert_eq!(
            Vehicle::new(params)
                .unwrap()
                .demand_w(0.0, 0.0, 0.0, 1.0, 1.0),
            5_000.0
        );
    }

    #[test]
    fn higher_load_draws_more_power_when_accelerating() {
        let b = bus();
        assert!(b.demand_w(5.0, 6.0, 0.0, 1.0, 1.0) > b.demand_w(5.0, 6.0, 0.0, 0.0, 1.0));
    }
}
