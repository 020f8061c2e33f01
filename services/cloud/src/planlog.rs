//! The plan log: every plan issued, written to the store off the request's path.
//!
//! The plan log is best-effort telemetry, not an acknowledged write: a plan handler hands
//! its entry to a bounded queue and answers at once (never waiting for the database); a
//! writer task drains the queue in batches (one transaction each). When the queue is full
//! — the database is slower than the fleet — new entries are dropped and counted
//! (`ems_plan_log_dropped_total`); a batch that fails to commit is counted as dropped too.
//! On shutdown the writer drains what is queued within the grace period. What *is*
//! acknowledged to a client (routes, vehicle types, models, trip reports) is written in the
//! request, durably, before the answer.
//!
//! The writer lingers up to [`LINGER`] after the first entry of a batch before it commits, so a
//! fleet's plans go to disk as a few large transactions per second rather than one durable
//! commit (an fsync) per plan: at thousands of plans per second the per-commit cost, on the
//! same cores that plan, was a fifth of the service's throughput. A crash loses at most that
//! interval of a log that is best effort anyway.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use ems_store::{PlanLogEntry, Store};
use tokio::sync::mpsc;
use tokio::task::JoinHandle;

use crate::metrics::Metrics;

/// Most entries written in one transaction.
const BATCH: usize = 1000;

/// Longest wait, after the first entry of a batch, for more before the batch is written.
const LINGER: Duration = Duration::from_millis(200);

/// Pause after a failed batch before the next (the database may be restarting).
const RETRY_PAUSE: Duration = Duration::from_secs(1);

/// The queue's sending side and the writer task.
pub struct PlanLog {
    tx: mpsc::Sender<PlanLogEntry>,
    writer: Mutex<Option<JoinHandle<()>>>,
    stop: Arc<tokio::sync::Notify>,
    metrics: Arc<Metrics>,
}

impl PlanLog {
    /// Starts the writer task on the current runtime.
    pub fn start(store: Store, capacity: usize, metrics: Arc<Metrics>) -> Self {
        let (tx, rx) = mpsc::channel(capacity);
        let stop = Arc::new(tokio::sync::Notify::new());
        let writer = tokio::spawn(write_loop(store, rx, stop.clone(), metrics.clone()));
        Self {
            tx,
            writer: Mutex::new(Some(writer)),
            stop,
            metrics,
        }
    }

    /// Queues an entry; never waits (a full queue drops it, counted).
    pub fn record(&self, entry: PlanLogEntry) {
        if self.tx.try_send(entry).is_err() {
            self.metrics.plan_log_dropped.inc();
        }
    }

    /// Stops taking entries, writes what is queued and waits for the writer, at most `within`.
    pub async fn flush(&self, within: Duration) {
        self.stop.notify_one();
        let writer = self.writer.lock().unwrap_or_else(|e| e.into_inner()).take();
        if let Some(w) = writer {
            if tokio::time::timeout(within, w).await.is_err() {
                tracing::warn!("the plan log was not flushed within the grace period");
            }
        }
    }
}

async fn write_batch(store: &Store, batch: &mut Vec<PlanLogEntry>, metrics: &Metrics) -> bool {
    let n = batch.len() as u64;
    let ok = match store.append_plans(batch).await {
        Ok(()) => {
            metrics.plan_log_written.inc_by(n);
            true
        }
        Err(e) => {
            metrics.plan_log_dropped.inc_by(n);
            tracing::warn!(error = %e, entries = n, "a plan-log batch was not written");
            false
        }
    };
    batch.clear();
    ok
}

async fn write_loop(
    store: Store,
    mut rx: mpsc::Receiver<PlanLogEntry>,
    stop: Arc<tokio::sync::Notify>,
    metrics: Arc<Metrics>,
) {
    let mut batch = Vec::with_capacity(BATCH);
    loop {
        let first = tokio::select! {
            e = rx.recv() => e,
            _ = stop.notified() => None,
        };
        let Some(first) = first else { break };
        batch.push(first);
        let linger_until = tokio::time::Instant::now() + LINGER;
        let mut stopping = false;
        while batch.len() < BATCH {
            tokio::select! {
                e = tokio::time::timeout_at(linger_until, rx.recv()) => match e {
                    Ok(Some(e)) => batch.push(e),
                    // The linger is over, or every sender is gone.
                    Err(_) | Ok(None) => break,
                },
                _ = stop.notified() => {
                    stopping = true;
                    break;
                }
            }
        }
        if !write_batch(&store, &mut batch, &metrics).await && !stopping {
            tokio::time::sleep(RETRY_PAUSE).await;
        }
        if stopping {
            break;
        }
    }
    // Shutdown: write what is still queued.
    rx.close();
    while let Some(e) = rx.recv().await {
        batch.push(e);
        if batch.len() >= BATCH {
            write_batch(&store, &mut batch, &metrics).await;
        }
    }
    if !batch.is_empty() {
        write_batch(&store, &mut batch, &metrics).await;
    }
}
