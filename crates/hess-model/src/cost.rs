//! Operating cost of one time step (eq. 16, 28-29): battery aging, resistive
//! energy loss and soft-constraint penalties, all in USD.

use serde::{Deserialize, Serialize};

use crate::aging::AgingModel;
use crate::params::CostParams;

/// Cost of a step (or a sum of steps), USD, split by cause.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct StageCost {
    /// Battery capacity fade priced at the battery cost, USD.
    pub aging_usd: f64,
    /// Resistive loss in both stores priced at the electricity cost, USD.
    pub electric_usd: f64,
    /// Soft-constraint penalties (SOC windows, terminal condition), USD.
    pub penalty_usd: f64,
}

impl StageCost {
    /// Sum of the parts, USD.
    pub fn total_usd(&self) -> f64 {
        self.aging_usd + self.electric_usd + self.penalty_usd
    }
}

impl std::ops::Add for StageCost {
    type Output = StageCost;
    fn add(self, o: StageCost) -> StageCost {
        StageCost {
            aging_usd: self.aging_usd + o.aging_usd,
            electric_usd: self.electric_usd + o.electric_usd,
            penalty_usd: self.penalty_usd + o.penalty_usd,
        }
    }
}

impl std::ops::AddAssign for StageCost {
    fn add_assign(&mut self, o: StageCost) {
        *self = *self + o;
    }
}

/// Prices the physical quantities of a step.
#[derive(Debug, Clone, PartialEq)]
pub struct CostModel {
    params: CostParams,
    aging: AgingModel,
    /// USD per unit Q_loss: battery price × pack capacity.
    usd_per_q_loss: f64,
    /// USD per joule of loss.
    usd_per_joule: f64,
    cell_capacity_ah: f64,
    strings_parallel: f64,
}

impl CostModel {
    /// `pack_capacity_ah`, `cell_capacity_ah` and `strings_parallel` come from the battery.
    pub fn new(
        params: CostParams,
        pack_capacity_ah: f64,
        cell_capacity_ah: f64,
        strings_parallel: u32,
    ) -> Self {
        Self {
            aging: AgingModel::new(&params),
            usd_per_q_loss: params.battery_price_usd_per_ah * pack_capacity_ah,
            usd_per_joule: params.electricity_price_usd_per_kwh / 3.6e6,
            cell_capacity_ah,
            strings_parallel: strings_parallel as f64,
            params,
        }
    }

    /// The parameters.
    pub fn params(&self) -> &CostParams {
        &self.params
    }

    /// The aging model.
    pub fn aging(&self) -> &AgingModel {
        &self.aging
    }

    /// Aging cost of a step at pack current `i_bat_a`, USD. `age_factor` from
    /// [`AgingModel::age_factor`] of the battery's Q_loss.
    #[inline]
    pub fn aging_usd(&self, i_bat_a: f64, age_factor: f64, dt_s: f64) -> f64 {
        let i_cell = i_bat_a / self.strings_parallel;
        self.usd_per_q_loss
            * self
                .aging
                .delta_q_loss(i_cell, self.cell_capacity_ah, age_factor, dt_s)
    }

    /// Cost of energy dissipated in a resistance, USD: `I²·R·dt` priced (eq. 28).
    #[inline]
    pub fn loss_usd(&self, current_a: f64, resistance_ohm: f64, dt_s: f64) -> f64 {
        current_a * current_a * resistance_ohm * dt_s * self.usd_per_joule
    }

    /// Cost of energy, USD, for `energy_j` joules.
    pub fn energy_usd(&self, energy_j: f64) -> f64 {
        energy_j * self.usd_per_joule
    }

    /// Penalty for a supercapacitor SOC outside its soft window (eq. 24, 27), USD.
    #[inline]
    pub fn sc_penalty_usd(&self, soc_sc: f64, window: (f64, f64)) -> f64 {
        self.params.w_sc_usd_per_soc * slack(soc_sc, window)
    }

    /// Penalty for a battery SOC outside its window (eq. 25-26), USD.
    #[inline]
    pub fn bat_penalty_usd(&self, soc_bat: f64, window: (f64, f64)) -> f64 {
        self.params.w_bat_usd_per_soc * slack(soc_bat, window)
    }

    /// The full cost of one step from the currents, resistances and the SOCs
    /// reached at its end.
    #[allow(clippy::too_many_arguments)]
    pub fn stage(
        &self,
        i_bat_a: f64,
        r_bat_ohm: f64,
        i_sc_a: f64,
        r_sc_ohm: f64,
        age_factor: f64,
        dt_s: f64,
        soc_sc_next: f64,
        sc_window: (f64, f64),
        soc_bat_next: f64,
        bat_window: (f64, f64),
    ) -> StageCost {
        StageCost {
            aging_usd: self.aging_usd(i_bat_a, age_factor, dt_s),
            electric_usd: self.loss_usd(i_bat_a, r_bat_ohm, dt_s)
                + self.loss_usd(i_sc_a, r_sc_ohm, dt_s),
            penalty_usd: self.sc_penalty_usd(soc_sc_next, sc_window)
                + self.bat_penalty_usd(soc_bat_next, bat_window),
        }
    }
}

/// Distance of `x` outside `[lo, hi]` (0 inside): the slack variable σ.
#[inline]
pub fn slack(x: f64, (lo, hi): (f64, f64)) -> f64 {
    (lo - x).max(0.0) + (x - hi).max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> CostModel {
        CostModel::new(CostParams::default(), 420.0, 60.0, 7)
    }

    #[test]
    fn aging_cost_of_one_second_at_one_c() {
        // 420 A pack = 60 A cell = 1 C: ΔQ = 1.63218e-7 (see aging tests);
        // cost = 1.63218e-7 * 694.4 USD/Ah * 420 Ah = 0.0476030 USD
        let m = model();
        let c = m.aging_usd(420.0, m.aging().age_factor(2e-5), 1.0);
        assert!((c / 0.047603 - 1.0).abs() < 1e-3, "{c}");
    }

    #[test]
    fn loss_cost_by_hand() {
        // 100 A through 0.1 Ω for 3600 s = 1000 W · 1 h = 1 kWh = 0.1685 USD
        assert!((model().loss_usd(100.0, 0.1, 3600.0) - 0.1685).abs() < 1e-12);
    }

    #[test]
    fn penalties_are_linear_in_the_slack() {
        let m = model();
        // 1 % below 0.50 costs 1000 * 0.01 = 10 USD
        assert!((m.sc_penalty_usd(0.49, (0.5, 0.99)) - 10.0).abs() < 1e-9);
        assert_eq!(m.sc_penalty_usd(0.75, (0.5, 0.99)), 0.0);
        assert!((m.bat_penalty_usd(0.92, (0.1, 0.9)) - 20.0).abs() < 1e-9);
    }

    #[test]
    fn stage_sums_its_parts() {
        let m = model();
        let af = m.aging().age_factor(2e-5);
        let s = m.stage(
            100.0,
            0.07,
            -50.0,
            0.02,
            af,
            1.0,
            0.6,
            (0.5, 0.99),
            0.6,
            (0.1, 0.9),
        );
        let expect = m.aging_usd(100.0, af, 1.0)
            + m.loss_usd(100.0, 0.07, 1.0)
            + m.loss_usd(-50.0, 0.02, 1.0);
        assert!((s.total_usd() - expect).abs() < 1e-15);
        assert_eq!(s.penalty_usd, 0.0);
    }
}
