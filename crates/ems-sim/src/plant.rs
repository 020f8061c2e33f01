//! The virtual HESS: actual battery and supercapacitor states driven by the
//! powers a controller commands.

use ems_onboard::PowerLimits;
use hess_model::{BusModel, StageCost};
use serde::{Deserialize, Serialize};

/// The measured state of the stores.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlantState {
    /// Battery SOC (fraction).
    pub soc_bat: f64,
    /// Supercapacitor SOC (fraction of V_max).
    pub soc_sc: f64,
}

/// One simulated second.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    /// Actual demand, W.
    pub p_demand_w: f64,
    /// Battery power, W.
    pub p_bat_w: f64,
    /// Supercapacitor power, W.
    pub p_sc_w: f64,
    /// Demand neither store could serve (traction limited / friction braking), W.
    pub p_unserved_w: f64,
    /// Battery pack current, A.
    pub i_bat_a: f64,
    /// Cost of the step, USD.
    pub cost: StageCost,
}

/// 1 Hz time series of a run, for tables and plots.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TimeSeries {
    /// Actual demand, W.
    pub p_demand_w: Vec<f64>,
    /// Battery power, W.
    pub p_bat_w: Vec<f64>,
    /// Supercapacitor power, W.
    pub p_sc_w: Vec<f64>,
    /// Battery SOC at each step boundary (one more than the powers).
    pub soc_bat: Vec<f64>,
    /// Supercapacitor SOC at each step boundary.
    pub soc_sc: Vec<f64>,
    /// Cumulative cost after each step, USD.
    pub cumulative_cost_usd: Vec<f64>,
}

/// The actual stores of one bus.
#[derive(Debug, Clone)]
pub struct Plant {
    model: BusModel,
    state: PlantState,
    age_factor: f64,
    dt_s: f64,
    total: StageCost,
    peak_c_rate: f64,
    unserved_j: f64,
    series: TimeSeries,
    sc_hard_window: (f64, f64),
}

impl Plant {
    /// A plant at `state` with a battery of capacity loss `q_loss` (fraction).
    pub fn new(model: BusModel, state: PlantState, q_loss: f64, dt_s: f64) -> Self {
        let age_factor = model.cost.aging().age_factor(q_loss);
        let series = TimeSeries {
            soc_bat: vec![state.soc_bat],
            soc_sc: vec![state.soc_sc],
            ..Default::default()
        };
        // Every strategy gets the same usable supercapacitor window: the physical
        // floor (50 %) and the DP's planning ceiling (99 %). Letting a controller
        // use 99-100 % that the DP may not would compare unequal stores.
        let sc_hard_window = (
            model.supercap.params().soc_min,
            model
                .sc_soft_window()
                .1
                .min(model.supercap.params().soc_max),
        );
        Self {
            model,
            state,
            age_factor,
            dt_s,
            total: StageCost::default(),
            peak_c_rate: 0.0,
            unserved_j: 0.0,
            series,
            sc_hard_window,
        }
    }

    /// The supercapacitor SOC window the hard limits enforce (fractions).
    pub fn sc_hard_window(&self) -> (f64, f64) {
        self.sc_hard_window
    }

    /// The bus model.
    pub fn model(&self) -> &BusModel {
        &self.model
    }

    /// Present state.
    pub fn state(&self) -> PlantState {
        self.state
    }

    /// Cost so far, USD.
    pub fn total(&self) -> StageCost {
        self.total
    }

    /// Highest battery C-rate seen.
    pub fn peak_c_rate(&self) -> f64 {
        self.peak_c_rate
    }

    /// Energy neither store could serve, J.
    pub fn unserved_j(&self) -> f64 {
        self.unserved_j
    }

    /// The recorded series.
    pub fn series(&self) -> &TimeSeries {
        &self.series
    }

    /// Hard power limits for the next step: the battery's current limits at its
    /// SOC, and the supercapacitor's current limit and hard window.
    pub fn limits(&self) -> PowerLimits {
        let (bmin, bmax) = self
            .model
            .battery
            .operating_point(self.state.soc_bat)
            .power_limits_w();
        let (lo, hi) = self.sc_hard_window;
        let (smin, smax) = self
            .model
            .supercap
            .power_limits_w(self.state.soc_sc, self.dt_s, lo, hi);
        PowerLimits {
            p_bat_min_w: bmin,
            p_bat_max_w: bmax,
            p_sc_min_w: smin,
            p_sc_max_w: smax,
        }
    }

    /// Applies one step's split. The commanded powers must lie within
    /// [`Self::limits`]; they are clamped to them again here (a plant cannot
    /// exceed its physics), and what does not fit is recorded as unserved.
    pub fn step(&mut self, p_demand_w: f64, p_bat_w: f64, p_sc_w: f64) -> StepRecord {
        let lim = self.limits();
        let p_sc = p_sc_w.clamp(lim.p_sc_min_w, lim.p_sc_max_w);
        let p_bat = p_bat_w.clamp(lim.p_bat_min_w, lim.p_bat_max_w);
        let unserved = p_demand_w - p_bat - p_sc;
        let dt = self.dt_s;
        let m = &self.model;
        let op = m.battery.operating_point(self.state.soc_bat);
        // Within the limits both currents exist; fall back to the limit current
        // only if rounding put the power a hair outside.
        let i_bat = op.current_a(p_bat).unwrap_or_else(|_| {
            if p_bat > 0.0 {
                op.max_discharge_current_a
            } else {
                -op.max_charge_current_a
            }
        });
        let i_sc = m.supercap.current_a(self.state.soc_sc, p_sc).unwrap_or(0.0);
        let soc_sc = m.supercap.next_soc(self.state.soc_sc, i_sc, dt);
        let soc_bat = m.battery.next_soc(self.state.soc_bat, i_bat, dt);
        let cost = m.cost.stage(
            i_bat,
            op.resistance_for(p_bat),
            i_sc,
            m.supercap.resistance_ohm(),
            self.age_factor,
            dt,
            soc_sc,
            // The plant is judged on the physical window (50-100 %); the DP's
            // tighter soft window (50-99 %) is a planning margin, not a fault.
            (m.supercap.params().soc_min, m.supercap.params().soc_max),
            soc_bat,
            m.bat_window(),
        );
        self.state = PlantState { soc_bat, soc_sc };
        self.total += cost;
        self.peak_c_rate = self.peak_c_rate.max(m.battery.c_rate(i_bat));
        self.unserved_j += unserved.abs() * dt;
        let s = &mut self.series;
        s.p_demand_w.push(p_demand_w);
        s.p_bat_w.push(p_bat);
        s.p_sc_w.push(p_sc);
        s.soc_bat.push(soc_bat);
        s.soc_sc.push(soc_sc);
        s.cumulative_cost_usd.push(self.total.total_usd());
        StepRecord {
            p_demand_w,
            p_bat_w: p_bat,
            p_sc_w: p_sc,
            p_unserved_w: unserved,
            i_bat_a: i_bat,
            cost,
        }
    }
}
