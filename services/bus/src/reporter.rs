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

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    fn report(trip: &str) -> TripReport {
        TripReport {
            bus_id: "bus-1".into(),
            trip_id: trip.into(),
            route_id: "r".into(),
            trip_start: "2014-11-03T08:00:00+08:00".into(),
            from_s: 0.0,
            to_s: 100.0,
            cost: ems_api::StageCost {
                aging_usd: 1.0,
                electric_usd: 0.5,
                penalty_usd: 0.0,
            },
            settled_usd: 1.5,
            fallback_s: 0.0,
            rejected_plans: Default::default(),
            plans_installed: 2,
            observed_plf: Some(0.4),
        }
    }

    /// A cloud stand-in: answers each request on its own connection with the next status of
    /// `statuses` (then 201), recording the `Authorization` header it saw.
    async fn fake_cloud(statuses: Vec<u16>) -> (String, Arc<std::sync::Mutex<Vec<String>>>) {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let url = format!("http://{}", listener.local_addr().unwrap());
        let seen = Arc::new(std::sync::Mutex::new(Vec::new()));
        let log = seen.clone();
        tokio::spawn(async move {
            let mut statuses = statuses.into_iter();
            loop {
                let Ok((mut s, _)) = listener.accept().await else {
                    return;
                };
                let mut buf = vec![0u8; 64 * 1024];
                let mut n = 0;
                // Headers and the (small) body: read until the body's length has arrived.
                while let Ok(k) = s.read(&mut buf[n..]).await {
                    n += k;
                    let text = String::from_utf8_lossy(&buf[..n]).to_string();
                    if let Some((head, body)) = text.split_once("\r\n\r\n") {
                        let len = head
                            .lines()
                            .find_map(|l| {
                                l.to_ascii_lowercase()
                                    .strip_prefix("content-length:")
                                    .map(|v| v.trim().parse::<usize>().unwrap_or(0))
                            })
                            .unwrap_or(0);
                        if body.len() >= len {
                            let auth = head
                                .lines()
                                .find(|l| l.to_ascii_lowercase().starts_with("authorization:"))
                                .unwrap_or("")
                                .to_owned();
                            log.lock().unwrap().push(auth);
                            break;
                        }
                    }
                    if k == 0 {
                        break;
                    }
                }
                let status = statuses.next().unwrap_or(201);
                let body = if status == 201 {
                    r#"{"bus_id":"bus-1","trip_id":"t","created":true}"#.to_owned()
                } else {
                    r#"{"error":{"code":"x","message":"x","field":null}}"#.to_owned()
                };
                let answer = format!(
                    "HTTP/1.1 {status} X\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}",
                    body.len()
                );
                let _ = s.write_all(answer.as_bytes()).await;
            }
        });
        (url, seen)
    }

    fn quick() -> RetryPolicy {
        RetryPolicy {
            max_attempts: 4,
            base_delay_ms: 1,
            max_delay_ms: 5,
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_report_is_retried_after_server_errors_and_sent_with_the_token() {
        let (url, seen) = fake_cloud(vec![503, 500]).await;
        let client = CloudClient::new(&url, Duration::from_secs(10))
            .unwrap()
            .with_token(crate::client::Token::new("secret-t"));
        let reporter = TripReporter::start(client, quick(), 7);
        reporter.submit(report("t-1"));
        let tally = reporter.finish(Duration::from_secs(60)).await;
        assert_eq!(
            tally,
            ReportTally {
                sent: 1,
                failed: 0,
                unsent: 0
            }
        );
        let seen = seen.lock().unwrap();
        assert_eq!(seen.len(), 3, "two failures, then stored: {seen:?}");
        assert!(seen
            .iter()
            .all(|h| h.eq_ignore_ascii_case("authorization: Bearer secret-t")));
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_refused_report_is_not_retried_and_a_dead_cloud_leaves_it_failed() {
        let (url, seen) = fake_cloud(vec![422]).await;
        let client = CloudClient::new(&url, Duration::from_secs(10)).unwrap();
        let reporter = TripReporter::start(client, quick(), 7);
        reporter.submit(report("t-1"));
        let tally = reporter.finish(Duration::from_secs(60)).await;
        assert_eq!((tally.sent, tally.failed), (0, 1));
        assert_eq!(seen.lock().unwrap().len(), 1, "a 4xx is final");

        // Nothing listens: every attempt fails to connect, then the report counts as failed.
        let port = {
            let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
            l.local_addr().unwrap().port()
        };
        let client =
            CloudClient::new(&format!("http://127.0.0.1:{port}"), Duration::from_secs(5)).unwrap();
        let reporter = TripReporter::start(client, quick(), 7);
        // Submitting never waits, whatever the cloud does.
        for i in 0..100 {
            reporter.submit(report(&format!("t-{i}")));
        }
        let tally = reporter.finish(Duration::from_secs(60)).await;
        assert_eq!(tally.sent, 0);
        assert_eq!(tally.failed + tally.unsent, 100);
    }
}
