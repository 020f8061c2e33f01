//! Battery pack: Rint model (eq. 3-5) built from a cell table, series × parallel.

use crate::params::{BatteryParams, ParamError};
use crate::{current_from_power, Infeasible};

/// A battery pack of identical cells; pack values derive from the cell tables.
#[derive(Debug, Clone, PartialEq)]
pub struct BatteryPack {
    params: BatteryParams,
    /// Pack resistance / cell resistance = series / parallel.
    r_scale: f64,
}

/// The pack's electrical operating point at one SOC: what the DP holds fixed
/// over a horizon (battery SOC moves < 3 % in 1200 s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatteryOperatingPoint {
    /// Pack open-circuit voltage, V.
    pub ocv_v: f64,
    /// Pack resistance when discharging, Ω.
    pub r_discharge_ohm: f64,
    /// Pack resistance when charging, Ω.
    pub r_charge_ohm: f64,
    /// Pack discharge current limit, A.
    pub max_discharge_current_a: f64,
    /// Pack charge current limit (magnitude), A.
    pub max_charge_current_a: f64,
}

impl BatteryOperatingPoint {
    /// Resistance that applies to a terminal power of this sign, Ω.
    #[inline]
    pub fn resistance_for(&self, power_w: f64) -> f64 {
        if power_w >= 0.0 {
            self.r_discharge_ohm
        } else {
            self.r_charge_ohm
        }
    }

    /// Pack current that delivers `power_w` at the terminals (eq. 5), A,
    /// or why it cannot (no real root, or beyond the current limits).
    #[inline]
    pub fn current_a(&self, power_w: f64) -> Result<f64, Infeasible> {
        let i = current_from_power(self.ocv_v, self.resistance_for(power_w), power_w)?;
        if i > self.max_discharge_current_a || i < -self.max_charge_current_a {
            return Err(Infeasible::CurrentLimit {
                current_a: i,
                min_a: -self.max_charge_current_a,
                max_a: self.max_discharge_current_a,
            });
        }
        Ok(i)
    }

    /// Terminal power range that respects the current limits, W (min, max).
    pub fn power_limits_w(&self) -> (f64, f64) {
        let p = |i: f64, r: f64| self.ocv_v * i - r * i * i;
        // Discharge power rises with current up to OCV/(2R), far above the limit here,
        // but cap at the vertex to stay correct for any pack.
        let i_dch = self
            .max_discharge_current_a
            .min(self.ocv_v / (2.0 * self.r_discharge_ohm));
        (
            p(-self.max_charge_current_a, self.r_charge_ohm),
            p(i_dch, self.r_discharge_ohm),
        )
    }
}

impl BatteryPack {
    /// Builds a pack from validated parameters.
    pub fn new(params: BatteryParams) -> Result<Self, ParamError> {
        let full = crate::HessParams {
            battery: params.clone(),
            ..Default::default()
        };
        full.validate()?;
        let r_scale = params.cells_series as f64 / params.strings_parallel as f64;
        Ok(Self { params, r_scale })
    }

    /// The parameters.
    pub fn params(&self) -> &BatteryParams {
        &self.params
    }

    /// Pack capacity, Ah (strings × cell capacity).
    pub fn capacity_ah(&self) -> f64 {
        self.params.strings_parallel as f64 * self.params.cell_capacity_ah
    }

    /// Pack open-circuit voltage at `soc`, V.
    pub fn ocv_v(&self, soc: f64) -> f64 {
        self.params.cells_series as f64 * self.params.cell_ocv_v.eval(soc)
    }

    /// Pack resistance at `soc` for a discharging (`true`) or charging current, Ω.
    pub fn resistance_ohm(&self, soc: f64, discharging: bool) -> f64 {
        let t = if discharging {
            &self.params.cell_r_discharge_ohm
        } else {
            &self.params.cell_r_charge_ohm
        };
        self.r_scale * t.eval(soc)
    }

    /// The electrical operating point at `soc`.
    pub fn operating_point(&self, soc: f64) -> BatteryOperatingPoint {
        BatteryOperatingPoint {
            ocv_v: self.ocv_v(soc),
            r_discharge_ohm: self.resistance_ohm(soc, true),
            r_charge_ohm: self.resistance_ohm(soc, false),
            max_discharge_current_a: self.params.max_discharge_current_a,
            max_charge_current_a: self.params.max_charge_current_a,
        }
    }

    /// Pack current for a terminal power at `soc` (eq. 5), A.
    pub fn current_a(&self, soc: f64, power_w: f64) -> Result<f64, Infeasible> {
        self.operating_point(soc).current_a(power_w)
    }

    /// Current through one cell for a pack current, A.
    pub fn cell_current_a(&self, pack_current_a: f64) -> f64 {
        pack_current_a / self.params.strings_parallel as f64
    }

    /// C-rate (magnitude) of a pack current: |I_cell| / cell capacity.
    pub fn c_rate(&self, pack_current_a: f64) -> f64 {
        self.cell_current_a(pack_current_a).abs() / self.params.cell_capacity_ah
    }

    /// SOC after `dt_s` at pack current `current_a` (eq. 3 / 17).
    pub fn next_soc(&self, soc: f64, current_a: f64, dt_s: f64) -> f64 {
        soc - current_a * dt_s / (3600.0 * self.capacity_ah())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pack() -> BatteryPack {
        BatteryPack::new(BatteryParams::default()).unwrap()
    }

    #[test]
    fn pack_values_scale_from_the_cell() {
        let b = pack();
        // OCV at 0.6: 217 * 3.303 = 716.751 V
        assert!((b.ocv_v(0.6) - 716.751).abs() < 1e-9);
        // OCV at 0.65: cell 3.303 + (3.311-3.303)*0.5 = 3.307 → 717.619 V
        assert!((b.ocv_v(0.65) - 717.619).abs() < 1e-9);
        // R_dch at 0.6: 217/7 * 2.21 mΩ = 31 * 0.00221 = 0.06851 Ω
        assert!((b.resistance_ohm(0.6, true) - 0.06851).abs() < 1e-12);
        // R_chg at 0.6: 31 * 0.00238 = 0.07378 Ω
        assert!((b.resistance_ohm(0.6, false) - 0.07378).abs() < 1e-12);
        assert_eq!(b.capacity_ah(), 420.0);
    }

    #[test]
    fn current_from_power_at_soc_060() {
        // P = 100 kW discharging, OCV 716.751, R 0.06851:
        // disc = 716.751² - 4*0.06851*1e5 = 513731.996 - 27404 = 486327.996
        // sqrt = 697.3722, I = 2e5/(716.751+697.3722) = 141.4303 A
        let i = pack().current_a(0.6, 100_000.0).unwrap();
        assert!((i - 141.4303).abs() < 1e-3, "{i}");
        // check eq. 5: OCV*I - R I² = P
        let p = 716.751 * i - 0.06851 * i * i;
        assert!((p - 100_000.0).abs() < 1e-6);
    }

    #[test]
    fn current_limits_are_typed_errors() {
        // 1 C charge = 420 A pack ≈ 300 kW: 400 kW charging exceeds it.
        assert!(matches!(
            pack().current_a(0.6, -400_000.0),
            Err(Infeasible::CurrentLimit { .. })
        ));
        // 3 C discharge = 1260 A pack: 716.751*1260 - 0.06851*1260² ≈ 794.3 kW; 850 kW exceeds it.
        assert!(matches!(
            pack().current_a(0.6, 850_000.0),
            Err(Infeasible::CurrentLimit { .. })
        ));
        let (lo, hi) = pack().operating_point(0.6).power_limits_w();
        // lo = 716.751*(-420) - 0.07378*420² = -301035.42 - 13014.79 = -314050.21
        assert!((lo + 314_050.21).abs() < 0.01, "{lo}");
        // hi = 716.751*1260 - 0.06851*1260² = 903106.26 - 108766.48 = 794339.78
        assert!((hi - 794_339.78).abs() < 0.01, "{hi}");
    }

    #[test]
    fn soc_and_c_rate() {
        let b = pack();
        // 420 A for 36 s out of 420 Ah: ΔSOC = 420*36/(3600*420) = 0.01
        assert!((b.next_soc(0.6, 420.0, 36.0) - 0.59).abs() < 1e-12);
        // 420 A pack = 60 A per cell = 1 C
        assert!((b.c_rate(-420.0) - 1.0).abs() < 1e-12);
    }
}
