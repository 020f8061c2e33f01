//! One virtual bus on one trip: the shared trip loop (`ems-trip`, paper Fig. 12) against the
//! virtual HESS, paced by the (scaled) wall clock, with the cloud over HTTP as plan source.

use std::sync::Arc;
use std::time::Duration;

use ems_trip::{PlanSource, Recorder, Recording, Ticker, TripProbe, TripSpec};
use hess_model::{BusModel, DriveCycle};

use crate::client::CloudClient;
use crate::config::BusConfig;
use crate::plant::Plant;
use crate::poller::{HttpPlanSource, PollerSettings};
use crate::report::BusReport;
use crate::stats::{Counters, Stats};
use crate::traffic::{actual_cycle, demand_w};

/// Steps paced by a tokio interval: one step per `dt_s / time_scale` wall seconds; a late
/// step is caught up at once (the trip clock is simulated time, not the wall).
struct WallClock(tokio::time::Interval);

impl WallClock {
    fn new(step: Duration) -> Self {
        let mut interval = tokio::time::interval(step);
        interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
        Self(interval)
    }
}

impl Ticker for WallClock {
    fn tick(&mut self) -> impl std::future::Future<Output = ()> + Send {
        let tick = self.0.tick();
        async move {
            tick.await;
        }
    }
}

/// Runs one trip of `cfg` on the route the cloud serves (`GET /v1/routes/{id}`).
pub async fn run_bus(cfg: &BusConfig, client: &CloudClient) -> anyhow::Result<BusReport> {
    cfg.validate()?;
    let route = client
        .route_with_retries(&cfg.route_id, &cfg.retry, cfg.seed)
        .await?;
    run_trip(
        cfg,
        &route,
        client,
        Arc::new(Stats::new()),
        Arc::new(TripProbe::default()),
    )
    .await
}

/// Runs one trip of `cfg` on `route` (the scheduled speed profile), recording requests into
/// `stats` and progress into `probe`.
pub async fn run_trip(
    cfg: &BusConfig,
    route: &DriveCycle,
    client: &CloudClient,
    stats: Arc<Stats>,
    probe: Arc<TripProbe>,
) -> anyhow::Result<BusReport> {
    let (report, _) = drive_trip(cfg, route, client, stats, probe, |http| http).await?;
    Ok(report)
}

/// [`run_trip`], also returning the plans the trip took tick by tick: replayed in process
/// ([`ems_trip::Replay`]) they give the same trip again.
pub async fn run_trip_recording(
    cfg: &BusConfig,
    route: &DriveCycle,
    client: &CloudClient,
    stats: Arc<Stats>,
    probe: Arc<TripProbe>,
) -> anyhow::Result<(BusReport, Recording)> {
    let (report, recorder) = drive_trip(cfg, route, client, stats, probe, Recorder::new).await?;
    Ok((report, recorder.finish().0))
}

/// The trip, with the HTTP source wrapped by `wrap` (a recorder, or nothing).
async fn drive_trip<S: PlanSource>(
    cfg: &BusConfig,
    route: &DriveCycle,
    client: &CloudClient,
    stats: Arc<Stats>,
    probe: Arc<TripProbe>,
    wrap: impl FnOnce(HttpPlanSource) -> S,
) -> anyhow::Result<(BusReport, S)> {
    cfg.validate()?;
    let model = BusModel::default();
    let actual = demand_w(
        &model,
        &actual_cycle(route, &cfg.traffic, cfg.seed),
        cfg.actual_plf,
    );
    let steps = actual.len();
    anyhow::ensure!(
        cfg.start_position_s < steps,
        "start position {} s is not inside route `{}` ({steps} s)",
        cfg.start_position_s,
        cfg.route_id
    );
    let first = cfg.start_position_s;
    let last = match cfg.max_duration_s {
        Some(d) => (first + d.ceil() as usize).min(steps),
        None => steps,
    };
    let dt_s = route.dt_s();
    let q_loss = model.cost.aging().q_loss_from_soh(cfg.soh);
    let mut plant = Plant::new(model, cfg.start, q_loss, dt_s);
    let spec = TripSpec {
        bus_id: cfg.bus_id.clone(),
        route_id: cfg.route_id.clone(),
        trip_start: cfg.trip_start.to_rfc3339(),
        soh: cfg.soh,
        observed_plf: cfg.send_observed_plf.then_some(cfg.actual_plf),
        soc_sc_target: cfg.target_soc_sc(),
        first_step: first,
        last_step: last,
        dt_s,
        poll_every_steps: (cfg.poll_period_s / dt_s).round().max(1.0) as usize,
        controller: cfg.controller.clone(),
        // The version is pinned by the first plan installed (the route fetch gives the
        // profile only); the scheduled length is known: a plan for a longer or shorter
        // profile is refused (`route_changed`), counted and logged, and the trip goes on.
        route_version: None,
        route_steps: Some(route.steps()),
    };
    let client = client
        .clone()
        .with_timeout(Duration::from_millis(cfg.request_timeout_ms))?;
    let counters = Arc::new(Counters::default());
    let wall_step_s = dt_s / cfg.time_scale;
    let mut source = wrap(HttpPlanSource::start(
        client,
        PollerSettings {
            retry: cfg.retry.clone(),
            poll_period_s: cfg.poll_period_s,
            time_scale: cfg.time_scale,
            grace: (!cfg.wait_for_plans)
                .then(|| Duration::from_secs_f64(cfg.plan_grace_s * wall_step_s)),
            seed: cfg.seed,
        },
        stats,
        counters.clone(),
        probe.clone(),
    ));
    let mut clock = WallClock::new(Duration::from_secs_f64(wall_step_s));
    let log = ems_trip::drive(&spec, &actual, &mut plant, &mut source, &mut clock, &probe)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let report = BusReport {
        bus_id: cfg.bus_id.clone(),
        route_id: cfg.route_id.clone(),
        from_s: first as f64 * dt_s,
        to_s: last as f64 * dt_s,
        actual_plf: cfg.actual_plf,
        cost: plant.trip_cost(cfg.target_soc_sc(), cfg.settle_power_w),
        log,
        plans_received: counters.plans(),
        plans_failed: counters.failed_polls(),
        errors: counters.errors(),
    };
    Ok((report, source))
}
