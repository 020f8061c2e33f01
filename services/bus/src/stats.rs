//! Request accounting shared by the planner tasks of one bus or a whole fleet:
//! plans received, failures by kind, and the latency of every answered plan
//! request in an HDR histogram (percentiles, not an average).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Duration;

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

use crate::client::ErrorKind;

/// Failed requests by kind (each attempt counts, retries included).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ErrorCounts {
    pub timeout: u64,
    pub connect: u64,
    pub http_4xx: u64,
    pub http_5xx: u64,
    pub rejected_503: u64,
}

impl ErrorCounts {
    /// All failures.
    pub fn total(&self) -> u64 {
        self.timeout + self.connect + self.http_4xx + self.http_5xx + self.rejected_503
    }
}

/// Latency percentiles, ms.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct LatencyMs {
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub max: f64,
}

/// Lock-free counters of one bus's (or a fleet's) planning requests.
#[derive(Debug, Default)]
pub struct Counters {
    plans: AtomicU64,
    failed_polls: AtomicU64,
    errors: [AtomicU64; 5],
}

fn slot(kind: ErrorKind) -> usize {
    match kind {
        ErrorKind::Timeout => 0,
        ErrorKind::Connect => 1,
        ErrorKind::Http4xx => 2,
        ErrorKind::Http5xx => 3,
        ErrorKind::Rejected503 => 4,
    }
}

impl Counters {
    /// A plan arrived.
    pub fn plan_received(&self) {
        self.plans.fetch_add(1, Ordering::Relaxed);
    }

    /// A poll ended without a plan (every attempt failed, or retrying was pointless).
    pub fn poll_failed(&self) {
        self.failed_polls.fetch_add(1, Ordering::Relaxed);
    }

    /// One attempt failed.
    pub fn error(&self, kind: ErrorKind) {
        self.errors[slot(kind)].fetch_add(1, Ordering::Relaxed);
    }

    /// Plans received so far.
    pub fn plans(&self) -> u64 {
        self.plans.load(Ordering::Relaxed)
    }

    /// Polls that got no plan.
    pub fn failed_polls(&self) -> u64 {
        self.failed_polls.load(Ordering::Relaxed)
    }

    /// Failures by kind so far.
    pub fn errors(&self) -> ErrorCounts {
        let e = |k| self.errors[slot(k)].load(Ordering::Relaxed);
        ErrorCounts {
            timeout: e(ErrorKind::Timeout),
            connect: e(ErrorKind::Connect),
            http_4xx: e(ErrorKind::Http4xx),
            http_5xx: e(ErrorKind::Http5xx),
            rejected_503: e(ErrorKind::Rejected503),
        }
    }
}

/// Fleet-wide accounting: [`Counters`] plus the latency histogram.
#[derive(Debug)]
pub struct Stats {
    pub counters: Counters,
    latency_us: Mutex<Histogram<u64>>,
}

/// Highest latency the histogram resolves, µs (longer ones are clamped to it).
const MAX_LATENCY_US: u64 = 600_000_000;

impl Default for Stats {
    fn default() -> Self {
        Self::new()
    }
}

impl Stats {
    /// Empty accounting (latencies 1 µs … 10 min at 3 significant digits).
    pub fn new() -> Self {
        let h = Histogram::new_with_bounds(1, MAX_LATENCY_US, 3)
            .expect("constant histogram bounds are valid");
        Self {
            counters: Counters::default(),
            latency_us: Mutex::new(h),
        }
    }

    /// Records the latency of one answered plan request.
    pub fn latency(&self, d: Duration) {
        let us = (d.as_micros() as u64).clamp(1, MAX_LATENCY_US);
        let mut h = self.latency_us.lock().unwrap_or_else(|e| e.into_inner());
        let _ = h.record(us);
    }

    /// Number of latencies recorded.
    pub fn samples(&self) -> u64 {
        self.latency_us
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .len()
    }

    /// Percentiles of the recorded latencies, ms (zeros when nothing was recorded).
    pub fn latency_ms(&self) -> LatencyMs {
        let h = self.latency_us.lock().unwrap_or_else(|e| e.into_inner());
        if h.is_empty() {
            return LatencyMs::default();
        }
        let ms = |us: u64| us as f64 / 1e3;
        LatencyMs {
            p50: ms(h.value_at_quantile(0.50)),
            p90: ms(h.value_at_quantile(0.90)),
            p99: ms(h.value_at_quantile(0.99)),
            max: ms(h.max()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_come_from_the_histogram() {
        let s = Stats::new();
        for ms in 1..=100 {
            s.latency(Duration::from_millis(ms));
        }
        let l = s.latency_ms();
        assert!((l.p50 - 50.0).abs() < 0.5, "{l:?}");
        assert!((l.p99 - 99.0).abs() < 0.5, "{l:?}");
        assert!((l.max - 100.0).abs() < 0.5, "{l:?}");
        assert_eq!(s.samples(), 100);
    }

    #[test]
    fn errors_are_counted_by_kind() {
        let c = Counters::default();
        c.error(ErrorKind::Rejected503);
        c.error(ErrorKind::Connect);
        c.error(ErrorKind::Connect);
        let e = c.errors();
        assert_eq!((e.rejected_503, e.connect, e.total()), (1, 2, 3));
    }
}
