//! Parameter sets with the paper's defaults (Tables 1-3; where the paper leaves a value
//! open, the choice is documented on the field and in the README).
//!
//! Every number the physics uses lives here, in plain serde structs with the
//! unit in each field name, so a user can change a bus without touching code.

use serde::{Deserialize, Serialize};

use crate::table::{Table1d, TableError};

/// Vehicle body and drivetrain (paper Table 1, eq. 1-2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VehicleParams {
    /// Empty vehicle mass, kg.
    pub empty_mass_kg: f64,
    /// Average mass of one passenger, kg.
    pub person_mass_kg: f64,
    /// Passengers on board at PLF = 1.
    pub max_passengers: f64,
    /// Gravitational acceleration, m/s².
    pub gravity_mps2: f64,
    /// Frontal area, m².
    pub frontal_area_m2: f64,
    /// Rolling resistance coefficient (dimensionless).
    pub rolling_resistance: f64,
    /// Aerodynamic drag coefficient (dimensionless).
    pub drag_coefficient: f64,
    /// Air density, kg/m³.
    pub air_density_kgpm3: f64,
    /// Transmission efficiency η_T (traction).
    pub transmission_efficiency: f64,
    /// Motor/drive efficiency η_md (traction).
    pub motor_efficiency: f64,
    /// Regenerative braking efficiency η_r.
    pub regen_efficiency: f64,
    /// Constant auxiliary electric load, W (0 by default, as in the paper).
    pub auxiliary_power_w: f64,
}

impl Default for VehicleParams {
    fn default() -> Self {
        Self {
            empty_mass_kg: 13_500.0,
            person_mass_kg: 70.0,
            max_passengers: 145.0,
            gravity_mps2: 9.8,
            frontal_area_m2: 7.5,
            rolling_resistance: 0.018,
            drag_coefficient: 0.7,
            air_density_kgpm3: 1.29,
            transmission_efficiency: 0.90,
            motor_efficiency: 0.85,
            regen_efficiency: 0.65,
            auxiliary_power_w: 0.0,
        }
    }
}

/// Battery pack: LiFePO4 cells in series × parallel strings (paper Table 2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BatteryParams {
    /// Cells in series.
    pub cells_series: u32,
    /// Parallel strings.
    pub strings_parallel: u32,
    /// Cell capacity, Ah.
    pub cell_capacity_ah: f64,
    /// Cell open-circuit voltage against SOC (V).
    pub cell_ocv_v: Table1d,
    /// Cell resistance when discharging, against SOC (Ω).
    pub cell_r_discharge_ohm: Table1d,
    /// Cell resistance when charging, against SOC (Ω).
    pub cell_r_charge_ohm: Table1d,
    /// Lower edge of the SOC window (fraction).
    pub soc_min: f64,
    /// Upper edge of the SOC window (fraction).
    pub soc_max: f64,
    /// Pack discharge current limit, A (positive).
    pub max_discharge_current_a: f64,
    /// Pack charge current limit, A (positive magnitude).
    pub max_charge_current_a: f64,
}

impl Default for BatteryParams {
    fn default() -> Self {
        let soc_ocv = vec![
            0.05, 0.10, 0.20, 0.30, 0.40, 0.50, 0.60, 0.70, 0.80, 0.90, 0.95, 1.00,
        ];
        let ocv = vec![
            3.065, 3.197, 3.234, 3.270, 3.292, 3.299, 3.303, 3.311, 3.334, 3.342, 3.345, 3.530,
        ];
        let soc_r = vec![0.10, 0.20, 0.30, 0.40, 0.50, 0.60, 0.70, 0.80, 0.90];
        let mohm = |v: [f64; 9]| v.iter().map(|m| m * 1e-3).collect::<Vec<_>>();
        let r_dch = mohm([3.08, 2.52, 2.44, 2.59, 2.39, 2.21, 2.09, 2.33, 2.13]);
        let r_chg = mohm([1.88, 2.07, 2.07, 2.09, 2.24, 2.38, 2.49, 2.34, 2.67]);
        Self {
            cells_series: 217,
            strings_parallel: 7,
            cell_capacity_ah: 60.0,
            cell_ocv_v: Table1d { x: soc_ocv, y: ocv },
            cell_r_discharge_ohm: Table1d {
                x: soc_r.clone(),
                y: r_dch,
            },
            cell_r_charge_ohm: Table1d { x: soc_r, y: r_chg },
            soc_min: 0.10,
            soc_max: 0.90,
            max_discharge_current_a: 1260.0,
            max_charge_current_a: 420.0,
        }
    }
}

/// Supercapacitor pack: modules in series × parallel strings (paper Table 3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SupercapParams {
    /// Modules in series.
    pub modules_series: u32,
    /// Parallel strings.
    pub strings_parallel: u32,
    /// Module rated voltage, V.
    pub module_max_voltage_v: f64,
    /// Module capacitance, F.
    pub module_capacitance_f: f64,
    /// Module equivalent series resistance, Ω.
    pub module_esr_ohm: f64,
    /// Pack current limit (both directions), A.
    pub max_current_a: f64,
    /// Physical SOC window (fraction of V_max): 50-100 %.
    pub soc_min: f64,
    /// Upper edge of the physical window.
    pub soc_max: f64,
}

impl Default for SupercapParams {
    fn default() -> Self {
        Self {
            modules_series: 20,
            strings_parallel: 6,
            module_max_voltage_v: 27.0,
            module_capacitance_f: 140.0,
            module_esr_ohm: 0.006,
            max_current_a: 840.0,
            soc_min: 0.50,
            soc_max: 1.00,
        }
    }
}

/// Aging and operating-cost parameters (eq. 6-7, 16, 28-29).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CostParams {
    /// Pre-exponential factor of eq. (6).
    pub aging_prefactor: f64,
    /// Activation energy term of eq. (6), J/mol.
    pub aging_activation_j_per_mol: f64,
    /// C-rate coefficient of eq. (6), J/mol per C.
    pub aging_c_rate_j_per_mol: f64,
    /// Ah-throughput exponent z of eq. (6).
    pub aging_exponent: f64,
    /// Battery temperature, K.
    pub battery_temperature_k: f64,
    /// Gas constant, J/(mol·K).
    pub gas_constant_j_per_mol_k: f64,
    /// Q_loss (fraction) that stands for a fresh battery: eq. (7) diverges at 0.
    pub q_loss_fresh: f64,
    /// Q_loss (fraction) at end of life (SOH = 0).
    pub q_loss_end_of_life: f64,
    /// Price of lost battery capacity, USD per Ah of pack capacity.
    pub battery_price_usd_per_ah: f64,
    /// Electricity price, USD/kWh.
    pub electricity_price_usd_per_kwh: f64,
    /// Weight of a supercapacitor SOC-window violation, USD per unit SOC per step.
    pub w_sc_usd_per_soc: f64,
    /// Weight of a battery SOC-window violation, USD per unit SOC per step.
    pub w_bat_usd_per_soc: f64,
    /// Lower edge of the supercapacitor's *soft* SOC window (penalised outside), fraction.
    pub sc_soft_soc_min: f64,
    /// Upper edge of the supercapacitor's soft window: the DP keeps 50-99 % (§3.2.1).
    pub sc_soft_soc_max: f64,
}

impl Default for CostParams {
    fn default() -> Self {
        Self {
            aging_prefactor: 0.0032,
            aging_activation_j_per_mol: 15_162.0,
            aging_c_rate_j_per_mol: 1_516.0,
            aging_exponent: 0.824,
            battery_temperature_k: 298.15,
            gas_constant_j_per_mol_k: 8.3145,
            q_loss_fresh: 2e-5,
            q_loss_end_of_life: 0.2,
            battery_price_usd_per_ah: 694.4,
            electricity_price_usd_per_kwh: 0.1685,
            w_sc_usd_per_soc: 1000.0,
            w_bat_usd_per_soc: 1000.0,
            sc_soft_soc_min: 0.50,
            sc_soft_soc_max: 0.99,
        }
    }
}

/// Everything that defines one bus and its HESS.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HessParams {
    pub vehicle: VehicleParams,
    pub battery: BatteryParams,
    pub supercap: SupercapParams,
    pub cost: CostParams,
}

/// A parameter set that cannot describe a physical bus.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    #[error("parameter `{field}`: {reason}")]
    Invalid { field: &'static str, reason: String },
    #[error(transparent)]
    Table(#[from] TableError),
}

pub(crate) fn positive(field: &'static str, v: f64) -> Result<(), ParamError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ParamError::Invalid {
            field,
            reason: format!("must be a finite number > 0, got {v}"),
        })
    }
}

pub(crate) fn fraction_window(field: &'static str, lo: f64, hi: f64) -> Result<(), ParamError> {
    if lo.is_finite()
        && hi.is_finite()
        && (0.0..=1.0).contains(&lo)
        && (0.0..=1.0).contains(&hi)
        && lo < hi
    {
        Ok(())
    } else {
        Err(ParamError::Invalid {
            field,
            reason: format!("window [{lo}, {hi}] must satisfy 0 <= min < max <= 1"),
        })
    }
}

impl HessParams {
    /// Checks every field once, so the models built from it cannot fail later.
    pub fn validate(&self) -> Result<(), ParamError> {
        let v = &self.vehicle;
        positive("vehicle.empty_mass_kg", v.empty_mass_kg)?;
        positive("vehicle.person_mass_kg", v.person_mass_kg)?;
        positive("vehicle.max_passengers", v.max_passengers)?;
        positive("vehicle.gravity_mps2", v.gravity_mps2)?;
        positive("vehicle.frontal_area_m2", v.frontal_area_m2)?;
        positive("vehicle.air_density_kgpm3", v.air_density_kgpm3)?;
        for (f, x) in [
            ("vehicle.transmission_efficiency", v.transmission_efficiency),
            ("vehicle.motor_efficiency", v.motor_efficiency),
            ("vehicle.regen_efficiency", v.regen_efficiency),
        ] {
            if !(x > 0.0 && x <= 1.0) {
                return Err(ParamError::Invalid {
                    field: f,
                    reason: format!("efficiency must be in (0, 1], got {x}"),
                });
            }
        }
        for (f, x) in [
            ("vehicle.rolling_resistance", v.rolling_resistance),
            ("vehicle.drag_coefficient", v.drag_coefficient),
            ("vehicle.auxiliary_power_w", v.auxiliary_power_w),
        ] {
            if !(x.is_finite() && x >= 0.0) {
                return Err(ParamError::Invalid {
                    field: f,
                    reason: format!("must be finite and >= 0, got {x}"),
                });
            }
        }
        let b = &self.battery;
        if b.cells_series == 0 || b.strings_parallel == 0 {
            return Err(ParamError::Invalid {
                field: "battery.cells_series",
                reason: "cell counts must be > 0".into(),
            });
        }
        positive("battery.cell_capacity_ah", b.cell_capacity_ah)?;
        positive("battery.max_discharge_current_a", b.max_discharge_current_a)?;
        positive("battery.max_charge_current_a", b.max_charge_current_a)?;
        b.cell_ocv_v.validate("battery.cell_ocv_v")?;
        b.cell_r_discharge_ohm
            .validate("battery.cell_r_discharge_ohm")?;
        b.cell_r_charge_ohm.validate("battery.cell_r_charge_ohm")?;
        if b.cell_ocv_v.y.iter().any(|&x| x <= 0.0) {
            return Err(ParamError::Invalid {
                field: "battery.cell_ocv_v",
                reason: "voltages must be > 0".into(),
            });
        }
        if b.cell_r_discharge_ohm
            .y
            .iter()
            .chain(&b.cell_r_charge_ohm.y)
            .any(|&x| x <= 0.0)
        {
            return Err(ParamError::Invalid {
                field: "battery.cell_r_*_ohm",
                reason: "resistances must be > 0".into(),
            });
        }
        fraction_window("battery.soc_min/soc_max", b.soc_min, b.soc_max)?;
        let s = &self.supercap;
        if s.modules_series == 0 || s.strings_parallel == 0 {
            return Err(ParamError::Invalid {
                field: "supercap.modules_series",
                reason: "module counts must be > 0".into(),
            });
        }
        positive("supercap.module_max_voltage_v", s.module_max_voltage_v)?;
        positive("supercap.module_capacitance_f", s.module_capacitance_f)?;
        positive("supercap.module_esr_ohm", s.module_esr_ohm)?;
        positive("supercap.max_current_a", s.max_current_a)?;
        fraction_window("supercap.soc_min/soc_max", s.soc_min, s.soc_max)?;
        let c = &self.cost;
        positive("cost.aging_prefactor", c.aging_prefactor)?;
        positive("cost.aging_exponent", c.aging_exponent)?;
        positive("cost.battery_temperature_k", c.battery_temperature_k)?;
        positive("cost.gas_constant_j_per_mol_k", c.gas_constant_j_per_mol_k)?;
        positive("cost.q_loss_fresh", c.q_loss_fresh)?;
        positive("cost.q_loss_end_of_life", c.q_loss_end_of_life)?;
        if c.q_loss_fresh >= c.q_loss_end_of_life {
            return Err(ParamError::Invalid {
                field: "cost.q_loss_fresh",
                reason: "must be below q_loss_end_of_life".into(),
            });
        }
        for (f, x) in [
            (
                "cost.aging_activation_j_per_mol",
                c.aging_activation_j_per_mol,
            ),
            ("cost.aging_c_rate_j_per_mol", c.aging_c_rate_j_per_mol),
            ("cost.battery_price_usd_per_ah", c.battery_price_usd_per_ah),
            (
                "cost.electricity_price_usd_per_kwh",
                c.electricity_price_usd_per_kwh,
            ),
            ("cost.w_sc_usd_per_soc", c.w_sc_usd_per_soc),
            ("cost.w_bat_usd_per_soc", c.w_bat_usd_per_soc),
        ] {
            if !(x.is_finite() && x >= 0.0) {
                return Err(ParamError::Invalid {
                    field: f,
                    reason: format!("must be finite and >= 0, got {x}"),
                });
            }
        }
        fraction_window(
            "cost.sc_soft_soc_min/sc_soft_soc_max",
            c.sc_soft_soc_min,
            c.sc_soft_soc_max,
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_round_trip_through_json() {
        let p = HessParams::default();
        p.validate().unwrap();
        let s = serde_json::to_string(&p).unwrap();
        let back: HessParams = serde_json::from_str(&s).unwrap();
        assert_eq!(p, back);
    }

    #[test]
    fn partial_json_fills_defaults_and_unknown_fields_are_rejected() {
        let p: HessParams =
            serde_json::from_str(r#"{"vehicle": {"empty_mass_kg": 12000}}"#).unwrap();
        assert_eq!(p.vehicle.empty_mass_kg, 12_000.0);
        assert_eq!(p.vehicle.max_passengers, 145.0);
        assert!(serde_json::from_str::<HessParams>(r#"{"vehicle": {"mass": 1}}"#).is_err());
    }

    #[test]
    fn invalid_values_name_the_field() {
        let mut p = HessParams::default();
        p.vehicle.regen_efficiency = 1.5;
        let e = p.validate().unwrap_err().to_string();
        assert!(e.contains("vehicle.regen_efficiency"), "{e}");
        let mut p = HessParams::default();
        p.cost.q_loss_fresh = 0.0;
        assert!(p
            .validate()
            .unwrap_err()
            .to_string()
            .contains("cost.q_loss_fresh"));
    }
}
