//! The virtual HESS of one bus: the *actual* battery and supercapacitor states,
//! integrated from the currents the commanded powers draw, and the cost they
//! accumulate.
//!
//! One plant serves both the in-process simulation (`ems-sim`) and the vehicle
//! binary (`ems-bus`), so a bus trip against the cloud and a simulation of it
//! are priced by the same code. It depends only on the physics and on the
//! onboard controller's types, never on the solver.
//!
//! The plant is also where the controller's physical bounds come from, since the
//! controller (serde-only) has no physics: the hard [`PowerLimits`] of every step
//! ([`Plant::limits`]), the power range that keeps SOC_sc inside the onboard
//! guards at the end of a step ([`Plant::guarded_limits`]), and the envelope a
//! received plan must lie in ([`Plant::envelope`]).

use ems_onboard::{PlanEnvelope, PlanTolerances, PowerLimits, SocGuards};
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

impl PlantState {
    /// Where every compared trip starts (§4.5): SOC_bat 0.60, SOC_sc 0.80.
    pub const TRIP_START: PlantState = PlantState {
        soc_bat: hess_model::TRIP_START_SOC_BAT,
        soc_sc: hess_model::TRIP_START_SOC_SC,
    };
}

/// What a trip cost and where it left the stores: the figures every strategy, simulated or
/// driven, is reported and compared on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TripCost {
    /// Cost of the trip itself, USD, split.
    pub cost: StageCost,
    /// Cost of bringing SOC_sc back to its target afterwards, USD ([`settle`]).
    pub settlement: StageCost,
    /// `cost + settlement`, USD: the figure strategies are compared on.
    pub settled_usd: f64,
    /// SOC_sc at the start of the trip.
    pub soc_sc_start: f64,
    /// SOC_sc at the end of the trip (before settlement).
    pub soc_sc_end: f64,
    /// Lowest SOC_sc during the trip.
    pub soc_sc_min: f64,
    /// Highest SOC_sc during the trip.
    pub soc_sc_max: f64,
    /// Battery SOC at the end of the trip.
    pub soc_bat_end: f64,
    /// Highest battery C-rate.
    pub peak_c_rate: f64,
    /// Highest battery C-rate while charging (its limit is 1 C; discharging 3 C).
    #[serde(default)]
    pub peak_charge_c_rate: f64,
    /// Demand neither store could serve, J (0 in normal operation).
    pub unserved_j: f64,
}

/// One simulated step.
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
    start: PlantState,
    state: PlantState,
    age_factor: f64,
    dt_s: f64,
    total: StageCost,
    peak_c_rate: f64,
    peak_charge_c_rate: f64,
    unserved_j: f64,
    soc_sc_min: f64,
    soc_sc_max: f64,
    sc_hard_window: (f64, f64),
    series: Option<TimeSeries>,
}

impl Plant {
    /// A plant at `state` with a battery of capacity loss `q_loss` (fraction),
    /// stepped every `dt_s` seconds. It records no time series (see [`Self::recording`]).
    pub fn new(model: BusModel, state: PlantState, q_loss: f64, dt_s: f64) -> Self {
        let age_factor = model.cost.aging().age_factor(q_loss);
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
            start: state,
            state,
            age_factor,
            dt_s,
            total: StageCost::default(),
            peak_c_rate: 0.0,
            peak_charge_c_rate: 0.0,
            unserved_j: 0.0,
            soc_sc_min: state.soc_sc,
            soc_sc_max: state.soc_sc,
            sc_hard_window,
            series: None,
        }
    }

    /// The same plant, recording a 1 Hz [`TimeSeries`] of every step.
    pub fn recording(mut self) -> Self {
        self.series = Some(TimeSeries {
            soc_bat: vec![self.state.soc_bat],
            soc_sc: vec![self.state.soc_sc],
            ..Default::default()
        });
        self
    }

    /// The bus model.
    pub fn model(&self) -> &BusModel {
        &self.model
    }

    /// Present state.
    pub fn state(&self) -> PlantState {
        self.state
    }

    /// The state the plant was built in.
    pub fn start(&self) -> PlantState {
        self.start
    }

    /// The trip's cost so far and its settlement to `target_soc_sc` at `settle_power_w` (W).
    pub fn trip_cost(&self, target_soc_sc: f64, settle_power_w: f64) -> TripCost {
        let settlement = settle(self, target_soc_sc, settle_power_w);
        let cost = self.total;
        TripCost {
            cost,
            settlement,
            settled_usd: cost.total_usd() + settlement.total_usd(),
            soc_sc_start: self.start.soc_sc,
            soc_sc_end: self.state.soc_sc,
            soc_sc_min: self.soc_sc_min,
            soc_sc_max: self.soc_sc_max,
            soc_bat_end: self.state.soc_bat,
            peak_c_rate: self.peak_c_rate,
            peak_charge_c_rate: self.peak_charge_c_rate,
            unserved_j: self.unserved_j,
        }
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

    /// Lowest and highest SOC_sc seen, start state included.
    pub fn soc_sc_range(&self) -> (f64, f64) {
        (self.soc_sc_min, self.soc_sc_max)
    }

    /// The recorded series (empty unless built with [`Self::recording`]).
    pub fn series(&self) -> Option<&TimeSeries> {
        self.series.as_ref()
    }

    /// The supercapacitor SOC window the hard limits enforce (fractions).
    pub fn sc_hard_window(&self) -> (f64, f64) {
        self.sc_hard_window
    }

    /// Hard power limits for the next step, W: the battery's current limits at
    /// its SOC, the supercapacitor's current limit and hard window.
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
            sc_guard: None,
        }
    }

    /// [`Self::limits`] with the supercapacitor power range that leaves SOC_sc
    /// inside `guards` (within the hard window) at the end of the next step — the
    /// same current-limit and SOC arithmetic as the hard limits, with the guards
    /// as floor and ceiling. The controller keeps the SC inside it unless the
    /// battery cannot carry the rest ([`PowerLimits::sc_guard`]).
    pub fn guarded_limits(&self, guards: &SocGuards) -> PowerLimits {
        let (lo, hi) = self.sc_hard_window;
        let (gmin, gmax) = self.model.supercap.power_limits_w(
            self.state.soc_sc,
            self.dt_s,
            guards.soc_sc_low.max(lo),
            guards.soc_sc_high.min(hi),
        );
        PowerLimits {
            sc_guard: Some(ems_onboard::GuardPower {
                p_sc_min_w: gmin,
                p_sc_max_w: gmax,
            }),
            ..self.limits()
        }
    }

    /// What a plan may ask of this bus ([`PlanEnvelope`], default tolerances),
    /// derived from the models: the loosest power bounds over every state the
    /// stores can be in, since a plan is made for one state and followed in
    /// another.
    ///
    /// * Battery: the power at its charge (1 C) and discharge (3 C) current
    ///   limits, over battery SOC 0..1 in 0.1 % steps (the open-circuit voltage
    ///   and resistance tables are piecewise linear, the step resolves them).
    ///   Default pack: −336 kW .. +860 kW.
    /// * Supercapacitor: the power at its current limit at its rated voltage
    ///   (SOC 1), the most it can deliver or absorb at any state. Default pack:
    ///   −467.7 kW .. +439.5 kW (the DP's control grid spans ±439.5 kW).
    /// * SOC_sc window: the hard window the limits enforce ([`Self::sc_hard_window`]).
    /// * Step: this plant's `dt_s`. Positions: from 0, no end (a trip loop narrows
    ///   it to the trip it drives, [`PlanEnvelope::for_span`]).
    pub fn envelope(&self) -> PlanEnvelope {
        let battery = &self.model.battery;
        let (mut p_bat_min_w, mut p_bat_max_w) = (0.0_f64, 0.0_f64);
        for i in 0..=1000 {
            let (lo, hi) = battery
                .operating_point(f64::from(i) / 1000.0)
                .power_limits_w();
            p_bat_min_w = p_bat_min_w.min(lo);
            p_bat_max_w = p_bat_max_w.max(hi);
        }
        let sc = &self.model.supercap;
        let soc_rated = sc.params().soc_max;
        let i_max = sc.params().max_current_a;
        // Discharge power peaks at I = OCV/(2R): never count a current beyond it.
        let i_dch = i_max.min(sc.ocv_v(soc_rated) / (2.0 * sc.resistance_ohm()));
        let (soc_sc_min, soc_sc_max) = self.sc_hard_window;
        PlanEnvelope {
            p_bat_min_w,
            p_bat_max_w,
            p_sc_min_w: sc.power_w(soc_rated, -i_max),
            p_sc_max_w: sc.power_w(soc_rated, i_dch),
            soc_sc_min,
            soc_sc_max,
            dt_s: self.dt_s,
            position_min_s: 0.0,
            position_max_s: None,
            tolerances: PlanTolerances::default(),
        }
    }

    /// Applies one step: `p_demand_w` at the DC bus, `p_bat_w` and `p_sc_w` as
    /// commanded (positive = discharging). The powers are clamped to
    /// [`Self::limits`] (a plant cannot exceed its physics); what does not fit
    /// is counted as unserved.
    pub fn step(&mut self, p_demand_w: f64, p_bat_w: f64, p_sc_w: f64) -> StepRecord {
        let lim = self.limits();
        let p_sc = p_sc_w.clamp(lim.p_sc_min_w, lim.p_sc_max_w);
        let p_bat = p_bat_w.clamp(lim.p_bat_min_w, lim.p_bat_max_w);
        let unserved = p_demand_w - p_bat - p_sc;
        let dt = self.dt_s;
        let m = &self.model;
        let op = m.battery.operating_point(self.state.soc_bat);
        // Within the limits both currents exist; the limit current stands in
        // only if rounding put the power a hair outside.
        let i_bat = op.current_a(p_bat).unwrap_or(if p_bat > 0.0 {
            op.max_discharge_current_a
        } else {
            -op.max_charge_current_a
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
        if i_bat < 0.0 {
            self.peak_charge_c_rate = self.peak_charge_c_rate.max(m.battery.c_rate(i_bat));
        }
        self.unserved_j += unserved.abs() * dt;
        self.soc_sc_min = self.soc_sc_min.min(soc_sc);
        self.soc_sc_max = self.soc_sc_max.max(soc_sc);
        if let Some(s) = &mut self.series {
            s.p_demand_w.push(p_demand_w);
            s.p_bat_w.push(p_bat);
            s.p_sc_w.push(p_sc);
            s.soc_bat.push(soc_bat);
            s.soc_sc.push(soc_sc);
            s.cumulative_cost_usd.push(self.total.total_usd());
        }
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

/// Cost of bringing the supercapacitor from the plant's SOC back to `target`
/// at `power_w` (W) from (or into) the battery while the bus stands, priced
/// with the same cost model (the "settled" cost of §4.5). The plant itself is
/// not changed.
pub fn settle(plant: &Plant, target: f64, power_w: f64) -> StageCost {
    let mut p = plant.clone();
    p.series = None;
    let start = p.total();
    let sc = p.model().supercap.clone();
    // A 20 kW settlement moves SOC_sc by < 0.1 % a second: this bound is
    // generous and also stops a run whose target cannot be reached.
    for _ in 0..100_000 {
        let x = p.state().soc_sc;
        let gap = target - x;
        if gap.abs() < 1e-9 {
            break;
        }
        let p_sc = sc.settlement_power_w(x, target, power_w, p.dt_s);
        let before = x;
        p.step(0.0, -p_sc, p_sc);
        if (p.state().soc_sc - before).abs() < 1e-15 {
            break; // the limits allow no progress
        }
    }
    let end = p.total();
    StageCost {
        aging_usd: end.aging_usd - start.aging_usd,
        electric_usd: end.electric_usd - start.electric_usd,
        penalty_usd: end.penalty_usd - start.penalty_usd,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plant(soc_sc: f64) -> Plant {
        let model = BusModel::default();
        let q = model.cost.aging().q_loss_from_soh(1.0);
        Plant::new(
            model,
            PlantState {
                soc_bat: 0.6,
                soc_sc,
            },
            q,
            1.0,
        )
    }

    #[test]
    fn discharging_the_supercap_lowers_its_soc_and_costs_money() {
        let mut p = plant(0.8);
        let c = p.step(60_000.0, 20_000.0, 40_000.0).cost;
        assert!(p.state().soc_sc < 0.8);
        assert!(p.state().soc_bat < 0.6);
        assert!(c.total_usd() > 0.0);
        assert_eq!(p.soc_sc_range().0, p.state().soc_sc);
    }

    #[test]
    fn the_hard_window_keeps_the_supercap_above_half() {
        let mut p = plant(0.505);
        for _ in 0..20 {
            p.step(300_000.0, 0.0, 300_000.0);
        }
        assert!(p.state().soc_sc >= 0.5 - 1e-9, "{}", p.state().soc_sc);
        assert!(p.unserved_j() > 0.0);
    }

    #[test]
    fn settling_a_drained_supercap_costs_more_than_none() {
        let mut p = plant(0.8);
        for _ in 0..30 {
            p.step(80_000.0, 0.0, 80_000.0);
        }
        let s = settle(&p, 0.8, hess_model::SETTLEMENT_POWER_W);
        assert!(s.total_usd() > 0.0);
        let c = p.trip_cost(0.8, hess_model::SETTLEMENT_POWER_W);
        assert_eq!(c.settlement, s);
        assert_eq!(c.settled_usd, p.total().total_usd() + s.total_usd());
        assert_eq!((c.soc_sc_start, c.soc_sc_end), (0.8, p.state().soc_sc));
        assert_eq!(
            settle(&plant(0.8), 0.8, hess_model::SETTLEMENT_POWER_W).total_usd(),
            0.0
        );
    }
}

#[cfg(test)]
mod envelope_tests {
    use super::*;

    fn plant(soc_sc: f64) -> Plant {
        Plant::new(
            BusModel::default(),
            PlantState {
                soc_bat: 0.6,
                soc_sc,
            },
            2e-5,
            1.0,
        )
    }

    #[test]
    fn the_envelope_is_the_stores_current_limits_at_their_extreme_voltages() {
        let e = plant(0.8).envelope();
        e.validate().unwrap();
        // SC at 540 V and ±840 A with 20 mΩ: 540·840 − 0.02·840² = 453 600 − 14 112 W
        // discharging, −453 600 − 14 112 W charging.
        assert!((e.p_sc_max_w - 439_488.0).abs() < 1e-6, "{e:?}");
        assert!((e.p_sc_min_w + 467_712.0).abs() < 1e-6, "{e:?}");
        // Battery at SOC 1 (cell OCV 3.530 V, 217 in series: 766.0 V): 1260 A discharging
        // through R_dch(0.9) = 31 · 2.13 mΩ = 66.0 mΩ gives 766.0·1260 − 0.066·1260² ≈ 860 kW;
        // 420 A charging through R_chg(0.9) = 31 · 2.67 mΩ = 82.8 mΩ ≈ −336 kW.
        assert!((e.p_bat_max_w - 860_400.0).abs() < 2_000.0, "{e:?}");
        assert!((e.p_bat_min_w + 336_300.0).abs() < 2_000.0, "{e:?}");
        // Every state's own limits lie inside it.
        for soc_bat in [0.1, 0.6, 0.9] {
            let p = Plant::new(
                BusModel::default(),
                PlantState {
                    soc_bat,
                    soc_sc: 0.99,
                },
                2e-5,
                1.0,
            );
            let l = p.limits();
            assert!(e.p_bat_min_w <= l.p_bat_min_w && l.p_bat_max_w <= e.p_bat_max_w);
            assert!(e.p_sc_min_w <= l.p_sc_min_w && l.p_sc_max_w <= e.p_sc_max_w);
        }
        assert_eq!((e.soc_sc_min, e.soc_sc_max), (0.50, 0.99));
        assert_eq!(e.dt_s, 1.0);
    }

    #[test]
    fn the_guard_range_lands_soc_sc_on_the_guard() {
        let p = plant(0.52);
        let l = p.guarded_limits(&SocGuards::DEFAULT);
        let (_, p_max) = l.sc_guard_range_w().unwrap();
        // Discharging at the range's top for one second ends exactly at the 0.51 guard.
        let mut q = p.clone();
        q.step(p_max, 0.0, p_max);
        assert!(
            (q.state().soc_sc - 0.51).abs() < 1e-9,
            "{}",
            q.state().soc_sc
        );
        assert!(
            p_max < l.p_sc_max_w,
            "the guard binds before the hard floor"
        );
        // Below the guard the SC may not discharge at all.
        let below = plant(0.505).guarded_limits(&SocGuards::DEFAULT);
        assert!(below.sc_guard_range_w().unwrap().1.abs() < 1e-6);
    }

    #[test]
    fn charging_c_rate_is_tracked_apart() {
        let mut p = plant(0.8);
        p.step(-100_000.0, -100_000.0, 0.0);
        p.step(300_000.0, 300_000.0, 0.0);
        let c = p.trip_cost(0.8, 20_000.0);
        assert!(
            c.peak_charge_c_rate > 0.0 && c.peak_charge_c_rate < c.peak_c_rate,
            "{c:?}"
        );
    }
}

#[cfg(test)]
mod series_tests {
    use super::*;

    #[test]
    fn a_recording_plant_keeps_one_sample_per_step_and_balances_power() {
        let model = BusModel::default();
        let mut p = Plant::new(
            model,
            PlantState {
                soc_bat: 0.6,
                soc_sc: 0.8,
            },
            2e-5,
            1.0,
        )
        .recording();
        for k in 0..10 {
            let d = 50_000.0 * (k as f64 - 4.0);
            let r = p.step(d, 0.5 * d, 0.5 * d);
            assert!((r.p_bat_w + r.p_sc_w + r.p_unserved_w - d).abs() < 1e-9);
        }
        let s = p.series().unwrap();
        assert_eq!(s.p_bat_w.len(), 10);
        assert_eq!(s.soc_sc.len(), 11);
        assert_eq!(
            *s.cumulative_cost_usd.last().unwrap(),
            p.total().total_usd()
        );
        assert!(Plant::new(
            BusModel::default(),
            PlantState {
                soc_bat: 0.6,
                soc_sc: 0.8
            },
            2e-5,
            1.0
        )
        .series()
        .is_none());
    }

    #[test]
    fn hard_window_is_the_physical_floor_and_the_planning_ceiling() {
        let p = Plant::new(
            BusModel::default(),
            PlantState {
                soc_bat: 0.6,
                soc_sc: 0.8,
            },
            2e-5,
            1.0,
        );
        assert_eq!(p.sc_hard_window(), (0.50, 0.99));
        // At the ceiling the supercapacitor may not charge.
        let top = Plant::new(
            BusModel::default(),
            PlantState {
                soc_bat: 0.6,
                soc_sc: 0.99,
            },
            2e-5,
            1.0,
        );
        assert!(top.limits().p_sc_min_w.abs() < 1e-6);
    }
}
