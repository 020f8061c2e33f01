//! The forward roll-out: follow the optimal policy of a [`ValueTable`] from any
//! step and SOC, giving the reference profiles and the cost split.

use hess_model::StageCost;
use serde::{Deserialize, Serialize};

use crate::config::DpError;
use crate::kernel::NO_CONTROL;
use crate::solver::{interpolate, ValueTable};

/// One step of a plan.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlanStep {
    /// Demand the plan assumed, W.
    pub p_demand_w: f64,
    /// Battery terminal power, W (positive = discharging).
    pub p_bat_w: f64,
    /// Supercapacitor terminal power, W (positive = discharging).
    pub p_sc_w: f64,
    /// Battery pack current, A.
    pub i_bat_a: f64,
    /// Supercapacitor pack current, A.
    pub i_sc_a: f64,
    /// Cost of this step, USD.
    pub cost: StageCost,
}

/// The optimal trajectory from a start state: the reference a bus follows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// Step of the table's profile the plan starts at.
    pub start_step: usize,
    /// Steps of the plan.
    pub steps: Vec<PlanStep>,
    /// SOC_sc at each step boundary (one more entry than `steps`).
    pub soc_sc: Vec<f64>,
    /// Battery SOC at each step boundary, integrated from the planned currents.
    pub soc_bat: Vec<f64>,
    /// Sum of the stage costs, USD.
    pub cost: StageCost,
    /// Terminal cost (settlement or penalty), USD, when the plan reaches the end of the profile (else 0).
    pub terminal_penalty_usd: f64,
    /// Optimal cost-to-go the table predicts at the start state, USD.
    pub value_at_start_usd: f64,
    /// Table cost-to-go at the final state (0 at the end of the profile), USD.
    pub value_at_end_usd: f64,
}

impl Plan {
    /// Battery power of each step, W.
    pub fn p_bat_w(&self) -> Vec<f64> {
        self.steps.iter().map(|s| s.p_bat_w).collect()
    }

    /// Supercapacitor power of each step, W.
    pub fn p_sc_w(&self) -> Vec<f64> {
        self.steps.iter().map(|s| s.p_sc_w).collect()
    }

    /// Demand of each step, W.
    pub fn p_demand_w(&self) -> Vec<f64> {
        self.steps.iter().map(|s| s.p_demand_w).collect()
    }

    /// Stage costs plus terminal penalty, USD: comparable with `value_at_start_usd`
    /// when the plan runs to the end of the profile.
    pub fn total_usd(&self) -> f64 {
        self.cost.total_usd() + self.terminal_penalty_usd
    }
}

/// Control levels searched beyond the grid neighbours' optimal controls.
const BRACKET_MARGIN: usize = 4;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Search {
    Bracketed,
    Full,
}

impl ValueTable {
    /// Follows the optimal policy from step `start_step` at `soc_sc` (any value
    /// on the grid's range, not only grid points) for at most `max_steps` steps
    /// (clipped at the end of the profile). Each step evaluates every control at
    /// the *continuous* state against the interpolated cost-to-go of the next step.
    pub fn roll_out(
        &self,
        start_step: usize,
        soc_sc: f64,
        max_steps: usize,
    ) -> Result<Plan, DpError> {
        self.roll_out_with(start_step, soc_sc, max_steps, Search::Bracketed)
    }

    /// [`Self::roll_out`] evaluating *every* control at every step, instead of
    /// the controls around the grid neighbours' optimal ones. Slower; the two
    /// agree (tested), this one is the reference.
    pub fn roll_out_full_search(
        &self,
        start_step: usize,
        soc_sc: f64,
        max_steps: usize,
    ) -> Result<Plan, DpError> {
        self.roll_out_with(start_step, soc_sc, max_steps, Search::Full)
    }

    /// The controls worth evaluating from continuous state `x` at step `k`: those between
    /// the optimal controls of the two grid states around `x` (stored by the backward pass),
    /// widened by [`BRACKET_MARGIN`] levels on each side. The optimal policy moves smoothly
    /// with the state, so the continuous optimum lies there; searching ~10 controls instead
    /// of ~200 makes a roll-out (one per bus per minute in the cloud) an order of magnitude
    /// cheaper.
    fn bracket(&self, k: usize, x: f64, blo: usize, bhi: usize) -> (usize, usize) {
        let ns = self.soc_grid().len();
        let pos = (x - self.soc_grid()[0]) / self.grid_step();
        let i = (pos.floor().max(0.0) as usize).min(ns - 2);
        let row = &self.policy[k * ns..(k + 1) * ns];
        match (row[i], row[i + 1]) {
            (a, b) if a != NO_CONTROL && b != NO_CONTROL => {
                let (a, b) = (usize::from(a), usize::from(b));
                (
                    a.min(b).saturating_sub(BRACKET_MARGIN).max(blo),
                    (a.max(b) + BRACKET_MARGIN + 1).min(bhi),
                )
            }
            // A neighbour with no feasible control: search everything.
            _ => (blo, bhi),
        }
    }

    fn roll_out_with(
        &self,
        start_step: usize,
        soc_sc: f64,
        max_steps: usize,
        search: Search,
    ) -> Result<Plan, DpError> {
        let n = self.steps();
        if start_step >= n {
            return Err(DpError::BadInput {
                field: "start_step",
                reason: format!("{start_step} is not before the profile's end ({n} steps)"),
            });
        }
        let grid = self.soc_grid();
        let (x_lo, x_hi) = (grid[0], grid[grid.len() - 1]);
        if !(soc_sc.is_finite() && soc_sc >= x_lo && soc_sc <= x_hi) {
            return Err(DpError::BadInput {
                field: "soc_sc",
                reason: format!("{soc_sc} is outside the DP grid [{x_lo}, {x_hi}]"),
            });
        }
        let value_at_start_usd =
            self.value_usd(start_step, soc_sc)
                .ok_or(DpError::NoFeasibleControl {
                    step: start_step,
                    soc_sc,
                    p_demand_w: self.p_demand_w[start_step],
                })?;
        let end = start_step.saturating_add(max_steps).min(n);
        let model = &self.setup.model;
        let sc = &model.supercap;
        let dt = self.config.dt_s;
        let window = model.sc_soft_window();
        let dx = self.grid_step();
        let mut plan = Plan {
            start_step,
            steps: Vec::with_capacity(end - start_step),
            soc_sc: vec![soc_sc],
            soc_bat: vec![self.soc_bat],
            cost: StageCost::default(),
            terminal_penalty_usd: 0.0,
            value_at_start_usd,
            value_at_end_usd: 0.0,
        };
        let mut x = soc_sc;
        let mut soc_bat = self.soc_bat;
        for k in start_step..end {
            let p_dem = self.p_demand_w[k];
            let (bat_cost, blo, bhi) = self.battery_step(k);
            let next = self.row(k + 1);
            let (jlo, jhi) = if search == Search::Full {
                (blo, bhi)
            } else {
                self.bracket(k, x, blo, bhi)
            };
            let mut best: Option<(f64, usize, f64, f64)> = None;
            for (j, (&p_sc, &b)) in self
                .p_sc_grid()
                .iter()
                .zip(bat_cost)
                .enumerate()
                .take(jhi)
                .skip(jlo)
            {
                let Ok(i_sc) = sc.current_a(x, p_sc) else {
                    continue;
                };
                let xn = sc.next_soc(x, i_sc, dt);
                let Some(v) = interpolate(next, x_lo, dx, xn) else {
                    continue;
                };
                let c = b
                    + model.cost.loss_usd(i_sc, sc.resistance_ohm(), dt)
                    + model.cost.sc_penalty_usd(xn, window)
                    + v;
                if c < best.map_or(f64::INFINITY, |b| b.0) {
                    best = Some((c, j, i_sc, xn));
                }
            }
            let (_, j, i_sc, xn) = best.ok_or(DpError::NoFeasibleControl {
                step: k,
                soc_sc: x,
                p_demand_w: p_dem,
            })?;
            let p_sc = self.p_sc_grid()[j];
            let p_bat = p_dem - p_sc;
            // The same expression the battery side priced this control with
            // (it was feasible there, so this succeeds).
            let i_bat = self.battery.current_a(p_bat).unwrap_or(f64::NAN);
            let r_bat = self.battery.resistance_for(p_bat);
            let soc_bat_next = model.battery.next_soc(soc_bat, i_bat, dt);
            let cost = StageCost {
                aging_usd: model.cost.aging_usd(i_bat, self.age_factor, dt),
                electric_usd: model.cost.loss_usd(i_bat, r_bat, dt)
                    + model.cost.loss_usd(i_sc, sc.resistance_ohm(), dt),
                // The backward pass priced the battery window at the held SOC;
                // the roll-out reports the window on the integrated SOC.
                penalty_usd: model.cost.sc_penalty_usd(xn, window)
                    + model.cost.bat_penalty_usd(soc_bat_next, model.bat_window()),
            };
            plan.cost += cost;
            plan.steps.push(PlanStep {
                p_demand_w: p_dem,
                p_bat_w: p_bat,
                p_sc_w: p_sc,
                i_bat_a: i_bat,
                i_sc_a: i_sc,
                cost,
            });
            x = xn;
            soc_bat = soc_bat_next;
            plan.soc_sc.push(x);
            plan.soc_bat.push(soc_bat);
        }
        if end == n {
            plan.terminal_penalty_usd = self.terminal_usd(x);
        } else {
            plan.value_at_end_usd = self.value_usd(end, x).unwrap_or(f64::INFINITY);
        }
        Ok(plan)
    }
}
