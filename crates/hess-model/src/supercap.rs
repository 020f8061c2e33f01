//! Supercapacitor pack: capacitor + series resistance (eq. 8-11).

use crate::params::{ParamError, SupercapParams};
use crate::{current_from_power, Infeasible};

/// A supercapacitor pack of identical modules, series × parallel.
#[derive(Debug, Clone, PartialEq)]
pub struct SupercapPack {
    params: SupercapParams,
    max_voltage_v: f64,
    capacitance_f: f64,
    resistance_ohm: f64,
}

impl SupercapPack {
    /// Builds a pack from validated parameters.
    pub fn new(params: SupercapParams) -> Result<Self, ParamError> {
        let full = crate::HessParams {
            supercap: params.clone(),
            ..Default::default()
        };
        full.validate()?;
        let s = params.modules_series as f64;
        let p = params.strings_parallel as f64;
        Ok(Self {
            max_voltage_v: s * params.module_max_voltage_v,
            capacitance_f: params.module_capacitance_f * p / s,
            resistance_ohm: params.module_esr_ohm * s / p,
            params,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &SupercapParams {
        &self.params
    }

    /// Pack rated voltage, V.
    pub fn max_voltage_v(&self) -> f64 {
        self.max_voltage_v
    }

    /// Pack capacitance, F.
    pub fn capacitance_f(&self) -> f64 {
        self.capacitance_f
    }

    /// Pack series resistance, Ω.
    pub fn resistance_ohm(&self) -> f64 {
        self.resistance_ohm
    }

    /// Open-circuit voltage at `soc` (eq. 9), V.
    #[inline]
    pub fn ocv_v(&self, soc: f64) -> f64 {
        soc * self.max_voltage_v
    }

    /// Pack current that delivers `power_w` at the terminals (eq. 11), A.
    #[inline]
    pub fn current_a(&self, soc: f64, power_w: f64) -> Result<f64, Infeasible> {
        let i = current_from_power(self.ocv_v(soc), self.resistance_ohm, power_w)?;
        let lim = self.params.max_current_a;
        if i.abs() > lim {
            return Err(Infeasible::CurrentLimit {
                current_a: i,
                min_a: -lim,
                max_a: lim,
            });
        }
        Ok(i)
    }

    /// Terminal power at `soc` for a pack current, W (eq. 11).
    #[inline]
    pub fn power_w(&self, soc: f64, current_a: f64) -> f64 {
        self.ocv_v(soc) * current_a - self.resistance_ohm * current_a * current_a
    }

    /// SOC after `dt_s` at pack current `current_a` (eq. 8 / 18).
    #[inline]
    pub fn next_soc(&self, soc: f64, current_a: f64, dt_s: f64) -> f64 {
        soc - current_a * dt_s / (self.capacitance_f * self.max_voltage_v)
    }

    /// SOC change per ampere-second, 1/(A·s): `ΔSOC = −I·dt · this`.
    pub fn soc_per_coulomb(&self) -> f64 {
        1.0 / (self.capacitance_f * self.max_voltage_v)
    }

    /// Terminal power of one step of a settlement that brings SOC_sc from `soc`
    /// to `target` at (at most) `power_w` W, W (positive = discharging): the
    /// power that closes the gap exactly in `dt_s`, capped at `power_w`.
    pub fn settlement_power_w(&self, soc: f64, target: f64, power_w: f64, dt_s: f64) -> f64 {
        let i_exact = -(target - soc) / (self.soc_per_coulomb() * dt_s);
        let p_exact = self.power_w(soc, i_exact);
        if p_exact.abs() <= power_w {
            p_exact
        } else {
            power_w.copysign(p_exact)
        }
    }

    /// Terminal power range for one step of `dt_s` at `soc`, W (min, max): within
    /// the current limit, and such that the SOC stays inside `[soc_floor, soc_ceiling]`
    /// at the end of the step. Used by the onboard controller as its hard limits.
    pub fn power_limits_w(
        &self,
        soc: f64,
        dt_s: f64,
        soc_floor: f64,
        soc_ceiling: f64,
    ) -> (f64, f64) {
        let lim = self.params.max_current_a;
        let q = self.soc_per_coulomb() * dt_s;
        // Current that would take the SOC exactly to the floor (discharge) / ceiling (charge).
        let i_max = ((soc - soc_floor) / q).clamp(0.0, lim);
        let i_min = ((soc - soc_ceiling) / q).clamp(-lim, 0.0);
        // Discharge power peaks at I = OCV/(2R); never ask for more current than that.
        let i_max = i_max.min(self.ocv_v(soc) / (2.0 * self.resistance_ohm));
        (self.power_w(soc, i_min), self.power_w(soc, i_max))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pack() -> SupercapPack {
        SupercapPack::new(SupercapParams::default()).unwrap()
    }

    #[test]
    fn pack_values_match_table3() {
        let s = pack();
        // 20 × 27 V = 540 V; 140 F × 6 / 20 = 42 F; 6 mΩ × 20 / 6 = 20 mΩ
        assert_eq!(s.max_voltage_v(), 540.0);
        assert!((s.capacitance_f() - 42.0).abs() < 1e-12);
        assert!((s.resistance_ohm() - 0.02).abs() < 1e-12);
        assert!((s.ocv_v(0.8) - 432.0).abs() < 1e-12);
    }

    #[test]
    fn current_and_soc_by_hand() {
        let s = pack();
        // 100 kW at SOC 0.8: OCV 432, disc = 186624 - 4*0.02*1e5 = 178624,
        // sqrt = 422.6393, I = 2e5/(432+422.6393) = 234.0168 A
        let i = s.current_a(0.8, 100_000.0).unwrap();
        assert!((i - 234.0168).abs() < 1e-3, "{i}");
        // ΔSOC = -234.0168 / (42*540) = -0.0103182
        assert!((s.next_soc(0.8, i, 1.0) - (0.8 - 0.0103182)).abs() < 1e-6);
        // beyond 840 A is infeasible: 400 kW at SOC 0.5 (OCV 270 V) needs > 1481 A
        assert!(s.current_a(0.5, 400_000.0).is_err());
    }

    #[test]
    fn settlement_power_closes_small_gaps_exactly_and_caps_large_ones() {
        let s = pack();
        // Gap 0.001 below target at SOC 0.8: I = -0.001*22680 = -22.68 A,
        // P = 432*(-22.68) - 0.02*22.68² = -9797.76 - 10.29 = -9808.05 W (charging)
        let p = s.settlement_power_w(0.799, 0.8, 20_000.0, 1.0);
        let i = s.current_a(0.799, p).unwrap();
        assert!((s.next_soc(0.799, i, 1.0) - 0.8).abs() < 1e-12, "{p}");
        // A large gap is capped at the settlement power, with the right sign.
        assert_eq!(s.settlement_power_w(0.6, 0.8, 20_000.0, 1.0), -20_000.0);
        assert_eq!(s.settlement_power_w(0.95, 0.8, 20_000.0, 1.0), 20_000.0);
    }

    #[test]
    fn power_limits_keep_soc_inside_the_floor_and_ceiling() {
        let s = pack();
        let (lo, hi) = s.power_limits_w(0.505, 1.0, 0.50, 1.00);
        // Discharge until 0.50: I = 0.005*22680 = 113.4 A → P = 272.7*113.4 - 0.02*113.4² = 30666.9 W
        assert!((hi - 30_666.9).abs() < 0.5, "{hi}");
        // Charge at the full 840 A: P = 272.7*(-840) - 0.02*840² = -229068 - 14112 = -243180 W
        assert!((lo + 243_180.0).abs() < 0.5, "{lo}");
        let i = s.current_a(0.505, hi).unwrap();
        assert!(s.next_soc(0.505, i, 1.0) >= 0.50 - 1e-12);
    }
}
