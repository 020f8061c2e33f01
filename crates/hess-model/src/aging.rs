//! Battery capacity fade: the semi-empirical cycle-life model (eq. 6) and its
//! per-step form (eq. 7).

use crate::params::CostParams;

/// Capacity fade of one cell as a function of C-rate and Ah throughput.
///
/// `Q_loss = a·exp(−(Ea − b·C)/(R·T))·Ah^z` (eq. 6). Differentiating with
/// respect to throughput and eliminating `Ah` gives the per-step increment
/// (eq. 7): `ΔQ = z·(a·exp(…))^(1/z)·Q^((z−1)/z)·|I|·Δt/3600`. Eq. (29) of the
/// paper drops the factor `z`; we keep eq. (7), the exact derivative.
#[derive(Debug, Clone, PartialEq)]
pub struct AgingModel {
    /// `a^(1/z)`.
    prefactor_pow: f64,
    /// `Ea / (R·T·z)`.
    activation: f64,
    /// `b / (R·T·z)`, per C.
    c_rate_coef: f64,
    /// `z`.
    exponent: f64,
    /// `(z − 1)/z`.
    q_exponent: f64,
    q_loss_fresh: f64,
    q_loss_eol: f64,
}

impl AgingModel {
    /// Precomputes the constant parts of eq. (7).
    pub fn new(p: &CostParams) -> Self {
        let rt = p.gas_constant_j_per_mol_k * p.battery_temperature_k;
        let z = p.aging_exponent;
        Self {
            prefactor_pow: p.aging_prefactor.powf(1.0 / z),
            activation: p.aging_activation_j_per_mol / (rt * z),
            c_rate_coef: p.aging_c_rate_j_per_mol / (rt * z),
            exponent: z,
            q_exponent: (z - 1.0) / z,
            q_loss_fresh: p.q_loss_fresh,
            q_loss_eol: p.q_loss_end_of_life,
        }
    }

    /// Capacity loss (fraction) after `ah` ampere-hours of cell throughput at a
    /// constant C-rate, eq. (6).
    pub fn q_loss_after(&self, c_rate: f64, ah: f64) -> f64 {
        (self.prefactor_pow * (-self.activation + self.c_rate_coef * c_rate).exp())
            .powf(self.exponent)
            * ah.powf(self.exponent)
    }

    /// `Q^((z−1)/z)`: the factor of eq. (7) that depends on the battery's age.
    /// Constant over a planning horizon, so callers compute it once.
    pub fn age_factor(&self, q_loss: f64) -> f64 {
        q_loss.max(self.q_loss_fresh).powf(self.q_exponent)
    }

    /// Increment of Q_loss (fraction) over `dt_s` at cell current `cell_current_a`
    /// (either sign: charging ages the cell too), eq. (7). `age_factor` from
    /// [`Self::age_factor`]; `cell_capacity_ah` turns current into C-rate.
    #[inline]
    pub fn delta_q_loss(
        &self,
        cell_current_a: f64,
        cell_capacity_ah: f64,
        age_factor: f64,
        dt_s: f64,
    ) -> f64 {
        let i = cell_current_a.abs();
        let c_rate = i / cell_capacity_ah;
        self.exponent
            * self.prefactor_pow
            * (-self.activation + self.c_rate_coef * c_rate).exp()
            * age_factor
            * i
            * dt_s
            / 3600.0
    }

    /// Q_loss (fraction) of a battery at a state of health in [0, 1]:
    /// SOH = 1 − Q_loss/Q_eol, with SOH = 1 mapped to the fresh value (eq. 7 diverges at 0).
    pub fn q_loss_from_soh(&self, soh: f64) -> f64 {
        (self.q_loss_eol * (1.0 - soh)).max(self.q_loss_fresh)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delta_q_loss_at_one_c_matches_hand_value() {
        let m = AgingModel::new(&CostParams::default());
        // 1 C (60 A cell), T = 298.15 K, R·T = 2478.968:
        // 0.0032*exp(-(15162-1516)/2478.968) = 0.0032*exp(-5.504711) = 0.0032*0.0040705 = 1.30256e-5
        // (1.30256e-5)^(1/0.824) = exp(ln(1.30256e-5)*1.213592) = exp(-13.6510) = 1.17849e-6
        // Q^(-0.176/0.824) at Q = 2e-5: exp(-10.81978*-0.213592) = exp(2.311019) = 10.0845
        // ΔQ = 0.824*1.17849e-6*10.0845*60/3600 = 1.63218e-7 per second
        let q = m.delta_q_loss(60.0, 60.0, m.age_factor(2e-5), 1.0);
        assert!((q / 1.63218e-7 - 1.0).abs() < 1e-3, "{q}");
        // Charging at the same magnitude ages equally.
        assert_eq!(q, m.delta_q_loss(-60.0, 60.0, m.age_factor(2e-5), 1.0));
    }

    #[test]
    fn eq7_is_the_derivative_of_eq6() {
        // Integrate eq. 7 from the Q reached after 100 Ah at 2 C for 1 more Ah and compare with eq. 6.
        let m = AgingModel::new(&CostParams::default());
        let q0 = m.q_loss_after(2.0, 100.0);
        let (mut q, n) = (q0, 3600);
        for _ in 0..n {
            // 120 A for 1/120 h per step in total 1 Ah → dt = 3600/120/n s
            q += m.delta_q_loss(120.0, 60.0, m.age_factor(q), 30.0 / n as f64);
        }
        let expect = m.q_loss_after(2.0, 101.0);
        assert!((q / expect - 1.0).abs() < 1e-6, "{q} vs {expect}");
    }

    #[test]
    fn older_batteries_fade_more_slowly() {
        let m = AgingModel::new(&CostParams::default());
        let fresh = m.delta_q_loss(60.0, 60.0, m.age_factor(m.q_loss_from_soh(1.0)), 1.0);
        let old = m.delta_q_loss(60.0, 60.0, m.age_factor(m.q_loss_from_soh(0.0)), 1.0);
        assert!(old < fresh);
        assert_eq!(m.q_loss_from_soh(0.0), 0.2);
        assert_eq!(m.q_loss_from_soh(1.0), 2e-5);
        assert!((m.q_loss_from_soh(0.5) - 0.1).abs() < 1e-15);
    }
}
