//! Trip reports to the cloud (`POST /v1/trips`), sent in the background.
//!
//! A bus hands its report over when a trip ends ([`TripReporter::submit`], which never
//! waits) and drives on; a task of the reporter sends each report with retries (exponential
//! backoff with jitter, as plans are retried) while other reports go out beside it. The
//! report is idempotent at the cloud (bus id + trip id), so a retry after an answer that was
//! lost on the way cannot count a trip twice. At the end of a run the owner waits for the
//! sends still under way, for a bounded time ([`TripReporter::finish`]).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use ems_api::TripReport;
use rand::SeedableRng;
use rand_xoshiro::SplitMix64;
use serde::{Deserialize, Serialize};
use tokio::sync::{mpsc, Semaphore};
use tokio::task::JoinHandle;

use crate::client::{CloudClient, RetryPolicy};

/// Reports sent at once (a fleet ends many trips together).
const CONCURRENT_SENDS: usize = 16;

/// What became of the trip reports of a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ReportTally {
    /// Stored by the cloud (or found stored: a retry of a report whose answer was lost).
    pub sent: u64,
    /// Refused (4xx) or still failing after every retry.
    pub failed: u64,
    /// Still unsent when the run's wait for them ended.
    pub unsent: u64,
}

#[derive(Debug, Default)]
struct Counts {
    submitted: AtomicU64,
    sent: AtomicU64,
    failed: AtomicU64,
}

/// The background sender of one run's trip reports.
pub struct TripReporter {
    tx: mpsc::UnboundedSender<TripReport>,
    task: JoinHandle<()>,
    counts: Arc<Counts>,
}

impl TripReporter {
    /// The default retry schedule of a report: it can wait far longer than a plan can.
    pub fn default_policy() -> RetryPolicy {
        RetryPolicy {
            max_attempts: 8,
            base_delay_ms: 200,
            max_delay_ms: 5_000,
        }
    }

    /// Starts the sender on the current runtime.
    pub fn start(client: CloudClient, policy: RetryPolicy, seed: u64) -> Self {
        let (tx, mut rx) = mpsc::unbounded_channel::<TripReport>();
        let counts = Arc::new(Counts::default());
        let c = counts.clone();
        let task = tokio::spawn(async move {
            let permits = Arc::new(Semaphore::new(CONCURRENT_SENDS));
            let mut sends = tokio::task::JoinSet::new();
            let mut n = 0u64;
            while let Some(report) = rx.recv().await {
                while sends.try_join_next().is_some() {}
                let Ok(permit) = permits.clone().acquire_owned().await else {
                    break;
                };
                n += 1;
                let (client, policy, counts) = (client.clone(), policy.clone(), c.clone());
                let seed = seed ^ n.wrapping_mul(0x9E37_79B9_7F4A_7C15);
                sends.spawn(async move {
                    let _permit = permit;
                    if send(&client, &policy, seed, &report).await {
                        counts.sent.fetch_add(1, Ordering::Relaxed);
                    } else {
                        counts.failed.fetch_add(1, Ordering::Relaxed);
                    }
                });
            }
            while sends.join_next().await.is_some() {}
        });
        Self { tx, task, counts }
    }

    /// Queues a report; never waits.
    pub fn submit(&self, report: TripReport) {
        self.counts.submitted.fetch_add(1, Ordering::Relaxed);
        if self.tx.send(report).is_err() {
            // The sender task is gone (it only ends after `finish`): count it unsent.
            tracing::warn!("trip report dropped: the reporter has stopped");
        }
    }

    /// Takes no more reports and waits for the ones under way, at most `within`.
    pub async fn finish(self, within: Duration) -> ReportTally {
        let Self { tx, task, counts } = self;
        drop(tx);
        let abort = task.abort_handle();
        if tokio::time::timeout(within, task).await.is_err() {
            abort.abort();
            tracing::warn!(?within, "trip reports still unsent when the wait ended");
        }
        let sent = counts.sent.load(Ordering::Relaxed);
        let failed = counts.failed.load(Ordering::Relaxed);
        ReportTally {
            sent,
            failed,
            unsent: counts
                .submitted
                .load(Ordering::Relaxed)
                .saturating_sub(sent + failed),
        }
    }
}

/// Sends one report with retries; true once the cloud has it.
async fn send(client: &CloudClient, policy: &RetryPolicy, seed: u64, report: &TripReport) -> bool {
    let mut rng = SplitMix64::seed_from_u64(seed);
    let mut retry = 0;
    loop {
        match client.post_trip(report).await {
            Ok(_) => return true,
            Err(e) if e.retryable() && retry + 1 < policy.max_attempts => {
                tracing::debug!(bus = %report.bus_id, trip = %report.trip_id, error = %e, "trip report failed; retrying");
                tokio::time::sleep(policy.delay(retry, &mut rng, e.retry_after())).await;
                retry += 1;
            }
            Err(e) => {
                tracing::warn!(bus = %report.bus_id, trip = %report.trip_id, error = %e, attempts = retry + 1, "trip report not delivered");
                return false;
            }
        }
    }
}
