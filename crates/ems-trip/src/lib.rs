//! The trip of one bus at 1 Hz: the onboard controller (paper Fig. 12) splitting the *actual*
//! demand on a virtual HESS ([`ems_plant::Plant`]), a plan asked for at every poll tick, every
//! answer checked and installed, and the fallback to the pure rule counted.
//!
//! The loop is written once and runs in two worlds, which differ only in the two traits it is
//! generic over:
//!
//! * a [`PlanSource`] answers the poll: in the simulator the planning pipeline in process
//!   (`ems-sim`), on the vehicle the cloud over HTTP (`ems-bus`);
//! * a [`Ticker`] paces the steps: [`LogicalTime`] runs them back to back (simulation), a
//!   wall-clock interval runs them in (scaled) real time (the vehicle).
//!
//! So "a bus over HTTP and the simulation agree" is a property of one implementation given the
//! same plans, not a comparison of two. The loop never blocks on the network beyond what the
//! source allows per tick: the controller acts on schedule whatever the cloud does.

mod log;
mod probe;
mod replay;
mod route;

use std::future::Future;
use std::sync::Arc;

use ems_api::{PlanRequest, PlanResponse};
use ems_onboard::{ConfigError, ControllerConfig, OnboardController};
use ems_plant::Plant;
use route::RouteCheck;
use serde::{Deserialize, Serialize};

pub use log::{RejectedPlans, TripLog};
pub use probe::TripProbe;
pub use replay::{Recorder, Recording, Replay};
pub use route::RouteChange;

/// Where plans come from.
pub trait PlanSource {
    /// A failure that ends the trip (an in-process planner that cannot plan); a source that
    /// can recover (a cloud that is slow or gone) counts its failures itself instead.
    type Error: std::error::Error + Send + Sync + 'static;

    /// Asks for a plan for the state measured at a poll tick. Resolves when the answer has
    /// arrived or when the source stops waiting for it this tick; an answer that arrives later
    /// is picked up by [`PlanSource::take`] on a later tick.
    fn request(
        &mut self,
        request: &PlanRequest,
    ) -> impl Future<Output = Result<(), Self::Error>> + Send;

    /// The newest answer that has not been taken yet (older untaken ones are superseded).
    fn take(&mut self) -> Option<Arc<PlanResponse>>;
}

/// Paces the 1 Hz steps.
pub trait Ticker {
    /// Resolves when the next step is due.
    fn tick(&mut self) -> impl Future<Output = ()> + Send;
}

/// Logical time: every step is due at once (simulation).
#[derive(Debug, Clone, Copy, Default)]
pub struct LogicalTime;

impl Ticker for LogicalTime {
    fn tick(&mut self) -> impl Future<Output = ()> + Send {
        std::future::ready(())
    }
}

/// What a trip is, besides its demand and its plant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TripSpec {
    /// The bus (sent with every poll).
    pub bus_id: String,
    /// The route (sent with every poll).
    pub route_id: String,
    /// When the trip started, RFC 3339 with offset (the cloud predicts the PLF from it).
    pub trip_start: String,
    /// Battery state of health sent with every poll (fraction).
    pub soh: f64,
    /// Load factor measured on board, sent with every poll when known (fraction).
    pub observed_plf: Option<f64>,
    /// The trip's charge-sustaining SOC_sc target (fraction).
    pub soc_sc_target: f64,
    /// First step driven (a fleet joins trips under way).
    pub first_step: usize,
    /// One past the last step driven.
    pub last_step: usize,
    /// Step length, s.
    pub dt_s: f64,
    /// Steps between polls (the first poll is at `first_step`).
    pub poll_every_steps: usize,
    /// Onboard guards and built-in rule.
    pub controller: ControllerConfig,
    /// Version of the route driven, when the bus knows it (from its route fetch); `None`: the
    /// first plan installed pins it. A plan for another version is refused (`route_changed`).
    pub route_version: Option<u64>,
    /// Steps of the scheduled route, when known: a plan that does not fit it describes
    /// another trip and is refused (`route_changed`). (The actual trip's length, with traffic,
    /// may differ: that is the demand, not the route.)
    pub route_steps: Option<usize>,
}

/// Why a trip could not be driven.
#[derive(Debug, thiserror::Error)]
pub enum TripError<E: std::error::Error + 'static> {
    /// The trip's settings are inconsistent.
    #[error("trip `{field}`: {reason}")]
    BadSpec { field: &'static str, reason: String },
    /// The onboard controller's configuration is invalid.
    #[error("onboard controller: {0}")]
    Controller(#[from] ConfigError),
    /// The plan source failed for good.
    #[error("plan source: {0}")]
    Source(#[source] E),
}

impl TripSpec {
    /// The poll message for the plant's state at step `k` (before step `k` is driven), with
    /// what the trip has done so far: `log`'s counters and `plant`'s accumulated cost, the
    /// same sources the trip report is made of at the end.
    pub fn request(&self, k: usize, plant: &Plant, log: &TripLog) -> PlanRequest {
        let s = plant.state();
        PlanRequest {
            bus_id: self.bus_id.clone(),
            route_id: self.route_id.clone(),
            trip_start: self.trip_start.clone(),
            position_s: k as f64 * self.dt_s,
            soc_bat: s.soc_bat,
            soc_sc: s.soc_sc,
            soh: self.soh,
            observed_plf: self.observed_plf,
            soc_sc_target: Some(self.soc_sc_target),
            full_horizon: false,
            // The cloud's default, the paper's bus (the virtual plant is that bus).
            vehicle_type: None,
            trip_progress: Some(log.progress(plant.total().total_usd())),
        }
    }

    fn check<E: std::error::Error>(&self, demand_steps: usize) -> Result<(), TripError<E>> {
        let bad = |field, reason: String| Err(TripError::BadSpec { field, reason });
        if !(self.first_step < self.last_step && self.last_step <= demand_steps) {
            return bad(
                "first_step/last_step",
                format!(
                    "need first < last <= {demand_steps} (the demand's steps), got {} and {}",
                    self.first_step, self.last_step
                ),
            );
        }
        if self.poll_every_steps == 0 {
            return bad("poll_every_steps", "must be >= 1".into());
        }
        if !(self.dt_s.is_finite() && self.dt_s > 0.0) {
            return bad("dt_s", format!("{} must be finite and > 0 s", self.dt_s));
        }
        Ok(())
    }
}

/// Drives steps `first_step..last_step` of `actual_demand_w` (W per step) on `plant`.
///
/// At every poll tick the plant's state goes to `source`; every tick the newest answer is
/// checked — against the route driven and against the bus's envelope
/// ([`ems_plant::Plant::envelope`]) — and, if acceptable, installed; then the controller
/// splits the actual demand within the plant's limits and the plant integrates it. Returns
/// what happened to plans and fallbacks; the plant holds the states and costs.
pub async fn drive<S: PlanSource, T: Ticker>(
    spec: &TripSpec,
    actual_demand_w: &[f64],
    plant: &mut Plant,
    source: &mut S,
    ticker: &mut T,
    probe: &TripProbe,
) -> Result<TripLog, TripError<S::Error>> {
    spec.check(actual_demand_w.len())?;
    let mut ctrl = OnboardController::new(spec.controller.clone())?;
    ctrl.set_soc_sc_target(spec.soc_sc_target)?;
    // What a plan may ask of this bus, for the trip it drives: from the plant's physics.
    let envelope = plant.envelope().for_span(
        spec.first_step as f64 * spec.dt_s,
        spec.last_step as f64 * spec.dt_s,
    );
    let mut route = RouteCheck::new(
        spec.route_version,
        spec.route_steps.map(|n| n as f64 * spec.dt_s),
        spec.dt_s,
    );
    let mut log = TripLog::new(&spec.bus_id);
    for (k, &p_demand_w) in actual_demand_w
        .iter()
        .enumerate()
        .take(spec.last_step)
        .skip(spec.first_step)
    {
        ticker.tick().await;
        let t_s = k as f64 * spec.dt_s;
        probe.at(t_s);
        if (k - spec.first_step).is_multiple_of(spec.poll_every_steps) {
            source
                .request(&spec.request(k, plant, &log))
                .await
                .map_err(TripError::Source)?;
        }
        if let Some(plan) = source.take() {
            log.offer(&mut ctrl, &envelope, &mut route, &plan, t_s, probe);
        }
        // The hard limits, and the SC power that keeps SOC_sc inside the guards at the end of
        // the step: only a saturated battery lets the demand push SOC_sc past a guard.
        let limits = plant.guarded_limits(&spec.controller.guards);
        let split = ctrl.step(t_s, p_demand_w, plant.state().soc_sc, &limits);
        log.account(&split, &ctrl, t_s, spec.dt_s);
        plant.step(p_demand_w, split.p_bat_w, split.p_sc_w);
        probe.stepped();
    }
    probe.finished();
    log.close(&ctrl);
    Ok(log)
}

/// Runs a future that never waits (an in-process source under [`LogicalTime`]) to completion
/// on the calling thread.
///
/// The simulator is synchronous; its trip futures are always ready when polled, so a waker is
/// never needed. A future that does return `Pending` is polled again (it makes progress on
/// its own or the caller handed in a source that belongs on an async runtime).
pub fn run_ready<F: Future>(future: F) -> F::Output {
    let mut future = std::pin::pin!(future);
    let mut cx = std::task::Context::from_waker(std::task::Waker::noop());
    loop {
        if let std::task::Poll::Ready(out) = future.as_mut().poll(&mut cx) {
            return out;
        }
        std::thread::yield_now();
    }
}
