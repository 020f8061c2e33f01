//! What the dashboard shows that the store does not keep, held in memory by each replica:
//! the service's health over the last hour (one sample per [`SAMPLE_EVERY`] of plans/s, p99
//! plan latency, table-cache hit rate, DP queue depth, overload refusals), each bus's
//! planned SOC_sc reference over its current trip, and the PLF by hour of the trips seen in
//! the last day, predicted vs observed, per route.
//!
//! Behind a balancer every replica knows only the plans it answered; the fleet table and the
//! plan log are read from the shared store instead ([`crate::fleet`]).

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use chrono::{DateTime, Timelike};
use serde::Serialize;

use crate::metrics::Metrics;

/// One service sample covers this much time.
pub const SAMPLE_EVERY: Duration = Duration::from_secs(10);

/// Samples kept: one hour.
pub const SAMPLES_KEPT: usize = 360;

/// The planned reference is kept every this many trip seconds.
pub const TRACE_STEP_S: f64 = 10.0;

/// Most reference points kept per bus (a longer trip keeps its latest part).
const TRACE_POINTS: usize = 4000;

/// Buses whose trace is kept; beyond, the one planned longest ago is forgotten.
const TRACED_BUSES: usize = 10_000;

/// PLF buckets older than this are forgotten, ms.
const PLF_WINDOW_MS: i64 = 86_400_000;

/// Latency histogram: bucket `i` holds latencies below `LAT_BASE_MS * LAT_GROWTH^(i+1)`.
const LAT_BASE_MS: f64 = 0.05;
const LAT_GROWTH: f64 = 1.1;
const LAT_BUCKETS: usize = 200;

/// One sample of the service's health.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ServiceSample {
    /// End of the sample's window, ms since the epoch.
    pub t_ms: i64,
    /// Length of the window, s (the last, current one is shorter).
    pub window_s: f64,
    pub plans_per_s: f64,
    /// 99th percentile of plan latency in the window, ms (within 10 %); none without plans.
    pub p99_latency_ms: Option<f64>,
    /// Plans that reused a cached table / all plans that looked one up; none without lookups.
    pub cache_hit_rate: Option<f64>,
    /// DP solves pending or running at the end of the window.
    pub queue_depth: i64,
    /// Plans refused with 503 (queue full or the solve would miss its deadline).
    pub overloads: u64,
}

/// The current window's plan latencies, as a log histogram.
struct Window {
    started_ms: i64,
    plans: u64,
    buckets: Vec<u32>,
    hits0: u64,
    misses0: u64,
    overloads0: u64,
}

impl Window {
    fn new(now_ms: i64, m: &Metrics) -> Self {
        Self {
            started_ms: now_ms,
            plans: 0,
            buckets: vec![0; LAT_BUCKETS],
            hits0: m.cache_hits.get() + m.cache_neighbour_hits.get(),
            misses0: m.cache_misses.get(),
            overloads0: overloads(m),
        }
    }

    fn p99_ms(&self) -> Option<f64> {
        if self.plans == 0 {
            return None;
        }
        let want = (self.plans as f64 * 0.99).ceil() as u64;
        let mut seen = 0u64;
        for (i, n) in self.buckets.iter().enumerate() {
            seen += u64::from(*n);
            if seen >= want {
                return Some(LAT_BASE_MS * LAT_GROWTH.powi(i as i32 + 1));
            }
        }
        Some(LAT_BASE_MS * LAT_GROWTH.powi(LAT_BUCKETS as i32))
    }

    fn sample(&self, now_ms: i64, m: &Metrics) -> ServiceSample {
        let window_s = ((now_ms - self.started_ms) as f64 / 1e3).max(1e-3);
        let hits = (m.cache_hits.get() + m.cache_neighbour_hits.get()).saturating_sub(self.hits0);
        let misses = m.cache_misses.get().saturating_sub(self.misses0);
        ServiceSample {
            t_ms: now_ms,
            window_s,
            plans_per_s: self.plans as f64 / window_s,
            p99_latency_ms: self.p99_ms(),
            cache_hit_rate: (hits + misses > 0).then(|| hits as f64 / (hits + misses) as f64),
            queue_depth: m.queue_depth.get(),
            overloads: overloads(m).saturating_sub(self.overloads0),
        }
    }
}

fn overloads(m: &Metrics) -> u64 {
    m.rejected_overload.get() + m.rejected_deadline.get() + m.dropped_late.get()
}

/// A bus's planned SOC_sc reference over its current trip.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct Trace {
    pub route_id: String,
    /// When the latest plan was recorded, ms since the epoch.
    pub updated_ms: i64,
    /// Trip positions, s, and the planned SOC_sc there: each plan's reference from its start
    /// on, replacing what the plan before had planned from there.
    pub position_s: Vec<f64>,
    pub soc_sc_ref: Vec<f64>,
}

/// Sums of one route's PLF at one hour of the day.
#[derive(Debug, Clone, Copy, Default)]
struct PlfSums {
    predicted: f64,
    predicted_n: u64,
    observed: f64,
    observed_n: u64,
    updated_ms: i64,
}

/// One route's PLF at one hour of the day (hour of the trip's start, the bus's local time).
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct PlfHour {
    pub route_id: String,
    pub hour: u32,
    /// Mean predicted PLF of the plans for trips starting that hour.
    pub predicted_plf: Option<f64>,
    pub plans: u64,
    /// Mean PLF the buses measured (`observed_plf` of plan requests and trip reports).
    pub observed_plf: Option<f64>,
    pub observations: u64,
}

struct Inner {
    window: Window,
    samples: VecDeque<ServiceSample>,
    traces: HashMap<String, Trace>,
    plf: BTreeMap<(String, u32), PlfSums>,
}

/// The in-memory state behind the dashboard's service, bus-reference and PLF views.
pub struct Live {
    metrics: Arc<Metrics>,
    inner: Mutex<Inner>,
}

/// What a plan contributes (borrowed from the request and the answer).
pub struct PlanSeen<'a> {
    pub bus_id: &'a str,
    pub route_id: &'a str,
    pub trip_start: &'a str,
    pub start_position_s: f64,
    pub dt_s: f64,
    pub soc_sc_ref: &'a [f64],
    pub predicted_plf: f64,
    pub observed_plf: Option<f64>,
    pub latency_s: f64,
}

/// The hour of day of an RFC 3339 time in its own offset.
fn local_hour(trip_start: &str) -> Option<u32> {
    DateTime::parse_from_rfc3339(trip_start)
        .ok()
        .map(|t| t.naive_local().hour())
}

impl Live {
    pub fn new(metrics: Arc<Metrics>) -> Self {
        let now = ems_store::now_ms();
        Self {
            inner: Mutex::new(Inner {
                window: Window::new(now, &metrics),
                samples: VecDeque::with_capacity(SAMPLES_KEPT),
                traces: HashMap::new(),
                plf: BTreeMap::new(),
            }),
            metrics,
        }
    }

    /// A new [`Live`] with its sampler task on the current runtime (closes a window every
    /// [`SAMPLE_EVERY`]); the task ends when the last other handle is dropped.
    pub fn start(metrics: Arc<Metrics>) -> Arc<Self> {
        let live = Arc::new(Self::new(metrics));
        let weak = Arc::downgrade(&live);
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(SAMPLE_EVERY);
            tick.tick().await;
            loop {
                tick.tick().await;
                match weak.upgrade() {
                    Some(live) => live.close_window(ems_store::now_ms()),
                    None => break,
                }
            }
        });
        live
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Ends the current sample window at `now_ms` and starts the next.
    pub fn close_window(&self, now_ms: i64) {
        let mut g = self.lock();
        let s = g.window.sample(now_ms, &self.metrics);
        if g.samples.len() == SAMPLES_KEPT {
            g.samples.pop_front();
        }
        g.samples.push_back(s);
        g.window = Window::new(now_ms, &self.metrics);
    }

    /// The samples of the last hour, oldest first, and the current window so far.
    pub fn samples(&self) -> Vec<ServiceSample> {
        let now = ems_store::now_ms();
        let g = self.lock();
        let mut out: Vec<_> = g.samples.iter().copied().collect();
        out.push(g.window.sample(now, &self.metrics));
        out
    }

    /// Notes an answered plan.
    pub fn plan(&self, p: &PlanSeen<'_>) {
        let now = ems_store::now_ms();
        let mut g = self.lock();
        let ms = p.latency_s * 1e3;
        let bucket = if ms > LAT_BASE_MS {
            ((ms / LAT_BASE_MS).ln() / LAT_GROWTH.ln()).floor() as usize
        } else {
            0
        };
        g.window.plans += 1;
        g.window.buckets[bucket.min(LAT_BUCKETS - 1)] += 1;

        if !g.traces.contains_key(p.bus_id) && g.traces.len() >= TRACED_BUSES {
            if let Some(oldest) = g
                .traces
                .iter()
                .min_by_key(|(_, t)| t.updated_ms)
                .map(|(k, _)| k.clone())
            {
                g.traces.remove(&oldest);
            }
        }
        let trace = g
            .traces
            .entry(p.bus_id.to_owned())
            .or_insert_with(|| Trace {
                route_id: p.route_id.to_owned(),
                updated_ms: now,
                position_s: Vec::new(),
                soc_sc_ref: Vec::new(),
            });
        // A new route, or a position before what was planned: a new trip.
        let keep = if trace.route_id != p.route_id {
            0
        } else {
            trace
                .position_s
                .partition_point(|x| *x < p.start_position_s)
        };
        if keep == 0
            || trace
                .position_s
                .first()
                .is_some_and(|x| *x > p.start_position_s)
        {
            trace.position_s.clear();
            trace.soc_sc_ref.clear();
        } else {
            trace.position_s.truncate(keep);
            trace.soc_sc_ref.truncate(keep);
        }
        trace.route_id = p.route_id.to_owned();
        trace.updated_ms = now;
        let stride = if p.dt_s > 0.0 {
            ((TRACE_STEP_S / p.dt_s).round() as usize).max(1)
        } else {
            1
        };
        for (k, soc) in p.soc_sc_ref.iter().enumerate().step_by(stride) {
            trace
                .position_s
                .push(p.start_position_s + k as f64 * p.dt_s);
            trace.soc_sc_ref.push(*soc);
        }
        if trace.position_s.len() > TRACE_POINTS {
            let cut = trace.position_s.len() - TRACE_POINTS;
            trace.position_s.drain(..cut);
            trace.soc_sc_ref.drain(..cut);
        }

        if let Some(hour) = local_hour(p.trip_start) {
            let sums = g.plf.entry((p.route_id.to_owned(), hour)).or_default();
            sums.predicted += p.predicted_plf;
            sums.predicted_n += 1;
            if let Some(o) = p.observed_plf {
                sums.observed += o;
                sums.observed_n += 1;
            }
            sums.updated_ms = now;
        }
    }

    /// Notes a PLF the bus measured (a trip report's `observed_plf`).
    pub fn observed(&self, route_id: &str, trip_start: &str, plf: f64) {
        let Some(hour) = local_hour(trip_start) else {
            return;
        };
        let mut g = self.lock();
        let sums = g.plf.entry((route_id.to_owned(), hour)).or_default();
        sums.observed += plf;
        sums.observed_n += 1;
        sums.updated_ms = ems_store::now_ms();
    }

    /// The planned reference of `bus_id`'s current trip, if this replica planned it.
    pub fn trace(&self, bus_id: &str) -> Option<Trace> {
        self.lock().traces.get(bus_id).cloned()
    }

    /// PLF by route and hour of the trips seen in the last day.
    pub fn plf_by_hour(&self) -> Vec<PlfHour> {
        let cutoff = ems_store::now_ms() - PLF_WINDOW_MS;
        let mut g = self.lock();
        g.plf.retain(|_, s| s.updated_ms >= cutoff);
        g.plf
            .iter()
            .map(|((route, hour), s)| PlfHour {
                route_id: route.clone(),
                hour: *hour,
                predicted_plf: (s.predicted_n > 0).then(|| s.predicted / s.predicted_n as f64),
                plans: s.predicted_n,
                observed_plf: (s.observed_n > 0).then(|| s.observed / s.observed_n as f64),
                observations: s.observed_n,
            })
            .collect()
    }
}

/// The SOC_sc a plan expects over what it sent: its `soc_sc_ref` when it carries one (a
/// `full_horizon` plan), else the supercapacitor model run over its SC power reference from
/// the state the bus sent (until a step the model cannot deliver).
pub fn planned_soc_sc(
    supercap: &hess_model::SupercapParams,
    soc_sc: f64,
    resp: &ems_api::PlanResponse,
) -> Vec<f64> {
    if !resp.soc_sc_ref.is_empty() {
        return resp.soc_sc_ref.clone();
    }
    let Ok(sc) = hess_model::SupercapPack::new(supercap.clone()) else {
        return vec![soc_sc];
    };
    let mut soc = soc_sc;
    let mut out = Vec::with_capacity(resp.p_sc_ref_w.len() + 1);
    out.push(soc);
    for p in &resp.p_sc_ref_w {
        let Ok(i) = sc.current_a(soc, *p) else { break };
        soc = sc.next_soc(soc, i, resp.dt_s);
        out.push(soc);
    }
    out
}

/// What the dashboard learns from an answered plan: the service sample, the bus's reference,
/// the PLF of its trip's hour and a `plan_issued` event.
pub(crate) fn plan_answered(
    s: &crate::server::AppState,
    req: &ems_api::PlanRequest,
    job: &crate::planner::PlanJob,
    resp: &ems_api::PlanResponse,
    latency_s: f64,
) {
    let reference = planned_soc_sc(&job.vehicle.params.supercap, job.state.soc_sc, resp);
    s.live.plan(&PlanSeen {
        bus_id: &job.bus_id,
        route_id: &job.route.id,
        trip_start: &req.trip_start,
        start_position_s: resp.start_position_s,
        dt_s: resp.dt_s,
        soc_sc_ref: &reference,
        predicted_plf: resp.predicted_plf,
        observed_plf: req.observed_plf,
        latency_s,
    });
    s.events.publish(crate::events::Event::PlanIssued {
        bus_id: job.bus_id.clone(),
        route_id: job.route.id.clone(),
        plan_id: resp.plan_id.clone(),
        issued_at: resp.issued_at.clone(),
        position_s: resp.start_position_s,
        soc_sc: job.state.soc_sc,
        rule_source: serde_json::to_value(resp.rule_source)
            .ok()
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_default(),
        latency_ms: latency_s * 1e3,
    });
}

/// An `overload` event when a plan was refused with 503 for load (not for a model still
/// loading).
pub(crate) fn plan_refused(
    s: &crate::server::AppState,
    req: &ems_api::PlanRequest,
    e: &crate::error::ApiError,
) {
    if e.code == "overloaded" {
        s.events.publish(crate::events::Event::Overload {
            bus_id: crate::error::echo(&req.bus_id),
            route_id: crate::error::echo(&req.route_id),
            message: e.message.clone(),
        });
    }
}

/// What the dashboard learns from a newly stored trip report.
pub(crate) fn trip_stored(s: &crate::server::AppState, r: &ems_api::TripReport) {
    if let Some(plf) = r.observed_plf {
        s.live.observed(&r.route_id, &r.trip_start, plf);
    }
    s.events.publish(crate::events::Event::TripReported {
        bus_id: r.bus_id.clone(),
        trip_id: r.trip_id.clone(),
        route_id: r.route_id.clone(),
        fallback_s: r.fallback_s,
        rejected_plans: r.rejected_plans.values().sum(),
        settled_usd: r.settled_usd,
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seen<'a>(pos: f64, reference: &'a [f64], latency_s: f64) -> PlanSeen<'a> {
        PlanSeen {
            bus_id: "b1",
            route_id: "r",
            trip_start: "2014-11-03T08:10:00+08:00",
            start_position_s: pos,
            dt_s: 1.0,
            soc_sc_ref: reference,
            predicted_plf: 0.4,
            observed_plf: Some(0.6),
            latency_s,
        }
    }

    #[test]
    fn a_later_plan_replaces_the_reference_from_its_start_and_a_new_trip_resets_it() {
        let live = Live::new(Arc::new(Metrics::new()));
        let a = vec![0.7; 100];
        live.plan(&seen(0.0, &a, 0.001));
        let t = live.trace("b1").unwrap();
        assert_eq!(
            t.position_s,
            vec![0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0]
        );
        let b = vec![0.8; 30];
        live.plan(&seen(60.0, &b, 0.001));
        let t = live.trace("b1").unwrap();
        assert_eq!(
            t.position_s,
            vec![0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0]
        );
        assert_eq!(t.soc_sc_ref[5], 0.7);
        assert_eq!(t.soc_sc_ref[6], 0.8);
        // Back to the start of the route: a new trip.
        live.plan(&seen(0.0, &b, 0.001));
        assert_eq!(live.trace("b1").unwrap().position_s, vec![0.0, 10.0, 20.0]);
    }

    #[test]
    fn samples_count_plans_and_their_p99_within_ten_percent() {
        let m = Arc::new(Metrics::new());
        let live = Live::new(m.clone());
        let r = [0.7];
        for i in 0..100 {
            let latency = if i == 99 { 0.5 } else { 0.002 };
            live.plan(&seen(0.0, &r, latency));
        }
        m.cache_hits.inc_by(3);
        m.cache_misses.inc();
        let s = live.samples();
        assert_eq!(s.len(), 1);
        let p99 = s[0].p99_latency_ms.unwrap();
        assert!((2.0..=2.2).contains(&p99), "{p99}");
        assert_eq!(s[0].cache_hit_rate, Some(0.75));
        live.close_window(ems_store::now_ms() + 10_000);
        let s = live.samples();
        assert_eq!(s.len(), 2);
        assert!(s[0].plans_per_s > 0.0);
        assert_eq!(s[1].p99_latency_ms, None, "the new window has no plans yet");
    }

    #[test]
    fn plf_is_averaged_by_route_and_trip_hour() {
        let live = Live::new(Arc::new(Metrics::new()));
        let r = [0.7];
        live.plan(&seen(0.0, &r, 0.001));
        live.observed("r", "2014-11-03T08:55:00+08:00", 0.8);
        live.observed("r", "not a time", 0.8);
        let h = live.plf_by_hour();
        assert_eq!(h.len(), 1);
        assert_eq!(h[0].hour, 8);
        assert_eq!(h[0].predicted_plf, Some(0.4));
        assert!((h[0].observed_plf.unwrap() - 0.7).abs() < 1e-12);
        assert_eq!(h[0].observations, 2);
    }
}
