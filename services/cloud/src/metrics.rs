//! Prometheus metrics of the service (`GET /metrics`, OpenMetrics text).
//!
//! Counters are plain atomics inside prometheus-client types, so the planner
//! and tests can read them directly (e.g. "two buses caused one solve").

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{exponential_buckets, Histogram};
use prometheus_client::registry::Registry;

/// Labels of the request counter.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct RequestLabels {
    /// The matched route template, e.g. `/v1/routes/{id}`; `unmatched` for unknown paths.
    pub route: String,
    pub method: String,
    pub status: String,
}

/// Every metric the service exports.
#[derive(Debug)]
pub struct Metrics {
    registry: Registry,
    pub requests: Family<RequestLabels, Counter>,
    /// Wall time of a successful `POST /v1/plan`, s.
    pub plan_latency_s: Histogram,
    /// Wall time of a plan request refused with 503 (the deadline admission or the queue
    /// bound), from the parsed request to the refusal, s: how fast "not now" comes.
    pub plan_refusal_s: Histogram,
    /// Wall time of one DP backward pass, s.
    pub dp_solve_s: Histogram,
    pub dp_solves: Counter,
    pub cache_hits: Counter,
    pub cache_misses: Counter,
    /// Plans answered from the nearest other condition's table while their own was solved.
    pub cache_neighbour_hits: Counter,
    pub cache_evictions: Counter,
    pub cache_bytes: Gauge,
    /// Plans waiting for their table's solve (their own or one they joined).
    pub cache_waiting: Gauge,
    /// Solves holding a queue permit (waiting for a worker or running).
    pub queue_depth: Gauge,
    /// Solves running on a worker now.
    pub solves_in_flight: Gauge,
    pub rejected_overload: Counter,
    /// Plans refused at once because their solve would not finish before the deadline.
    pub rejected_deadline: Counter,
    /// Receding-mode solves dropped by their worker: the deadline passed while they waited.
    pub dropped_late: Counter,
    /// Plan-log entries committed to the store.
    pub plan_log_written: Counter,
    /// Plan-log entries lost (queue full or a failed batch).
    pub plan_log_dropped: Counter,
    /// Trip reports stored (duplicates not counted).
    pub trip_reports: Counter,
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    /// Creates and registers every metric.
    pub fn new() -> Self {
        let mut registry = Registry::with_prefix("ems");
        let requests = Family::<RequestLabels, Counter>::default();
        let plan_latency_s = Histogram::new(exponential_buckets(0.0005, 2.0, 16));
        let dp_solve_s = Histogram::new(exponential_buckets(0.001, 2.0, 16));
        // 0.156 ms to 320 ms; 5 ms (the refusal target) is a bucket bound.
        let plan_refusal_s = Histogram::new(exponential_buckets(0.000_156_25, 2.0, 12));
        let m = Self {
            requests,
            plan_latency_s,
            plan_refusal_s,
            dp_solve_s,
            dp_solves: Counter::default(),
            cache_hits: Counter::default(),
            cache_misses: Counter::default(),
            cache_neighbour_hits: Counter::default(),
            cache_evictions: Counter::default(),
            cache_bytes: Gauge::default(),
            cache_waiting: Gauge::default(),
            queue_depth: Gauge::default(),
            solves_in_flight: Gauge::default(),
            rejected_overload: Counter::default(),
            rejected_deadline: Counter::default(),
            dropped_late: Counter::default(),
            plan_log_written: Counter::default(),
            plan_log_dropped: Counter::default(),
            trip_reports: Counter::default(),
            registry: Registry::default(),
        };
        registry.register(
            "http_requests",
            "HTTP requests by route template, method and status",
            m.requests.clone(),
        );
        registry.register(
            "plan_latency_seconds",
            "Wall time of successful plan requests",
            m.plan_latency_s.clone(),
        );
        registry.register(
            "plan_refusal_seconds",
            "Wall time of plan requests refused with 503, from the parsed request to the answer",
            m.plan_refusal_s.clone(),
        );
        registry.register(
            "dp_solve_seconds",
            "Wall time of one DP backward pass",
            m.dp_solve_s.clone(),
        );
        registry.register("dp_solves", "DP backward passes run", m.dp_solves.clone());
        registry.register(
            "table_cache_hits",
            "Plans that reused a shared value table",
            m.cache_hits.clone(),
        );
        registry.register(
            "table_cache_misses",
            "Plans that had to solve a value table",
            m.cache_misses.clone(),
        );
        registry.register(
            "table_cache_neighbour_hits",
            "Plans answered from the nearest other condition's table while their own was solved",
            m.cache_neighbour_hits.clone(),
        );
        registry.register(
            "table_cache_evictions",
            "Value tables evicted for memory",
            m.cache_evictions.clone(),
        );
        registry.register(
            "table_cache_bytes",
            "Memory held by cached value tables",
            m.cache_bytes.clone(),
        );
        registry.register(
            "table_cache_waiting",
            "Plans waiting for their table's solve",
            m.cache_waiting.clone(),
        );
        registry.register(
            "dp_queue_depth",
            "DP solves pending or running",
            m.queue_depth.clone(),
        );
        registry.register(
            "dp_solves_in_flight",
            "DP solves running on a worker",
            m.solves_in_flight.clone(),
        );
        registry.register(
            "rejected_overload",
            "Plans answered 503 because the solve queue was full",
            m.rejected_overload.clone(),
        );
        registry.register(
            "rejected_deadline",
            "Plans answered 503 at once because their solve would finish after the client's deadline",
            m.rejected_deadline.clone(),
        );
        registry.register(
            "dropped_late",
            "Receding-mode solves not run because their deadline passed in the queue",
            m.dropped_late.clone(),
        );
        registry.register(
            "plan_log_written",
            "Plan-log entries committed to the store",
            m.plan_log_written.clone(),
        );
        registry.register(
            "plan_log_dropped",
            "Plan-log entries lost: queue full or a failed batch (the log is best effort)",
            m.plan_log_dropped.clone(),
        );
        registry.register(
            "trip_reports",
            "Trip reports stored (re-sent duplicates not counted)",
            m.trip_reports.clone(),
        );
        Self { registry, ..m }
    }

    /// OpenMetrics text of every metric.
    pub fn encode(&self) -> String {
        let mut out = String::new();
        // Writing into a String cannot fail.
        let _ = prometheus_client::encoding::text::encode(&mut out, &self.registry);
        out
    }

    /// Counts one answered request.
    pub fn count_request(&self, route: &str, method: &str, status: u16) {
        self.requests
            .get_or_create(&RequestLabels {
                route: route.to_owned(),
                method: method.to_owned(),
                status: status.to_string(),
            })
            .inc();
    }
}
