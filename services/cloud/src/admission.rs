//! Deadline-aware admission of DP solves.
//!
//! A bus says how long it will wait (`x-request-deadline-ms`, default the service's request
//! timeout). A solve that cannot finish before then is worth nothing to it: the bus falls
//! back to its rule at the timeout and asks again later. So instead of a fixed queue bound
//! the service estimates, when a solve is asked for, when it would finish — the solves
//! already admitted, shared out over the workers, each taking a pessimistic solve time (the
//! running mean plus twice the running mean deviation) — and refuses at once (503 +
//! `Retry-After`) the one that would finish after [`BUDGET_SHARE`] of the client's budget
//! (the rest is for the roll-out, the answer's way back and the estimate's error). A solve
//! that waited in the queue past its deadline anyway (the estimate was short) is dropped
//! when a worker picks it up, in receding mode; a shared-mode table is still solved, as it
//! serves every later bus of its condition.

use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;

/// Weight of the newest solve time in the running mean and deviation.
const EWMA_WEIGHT: f64 = 0.2;

/// Share of the client's remaining wait a solve may take to be admitted.
pub const BUDGET_SHARE: f64 = 0.8;

/// The admission state of one DP pool.
#[derive(Debug)]
pub struct Admission {
    workers: usize,
    /// Solves admitted and not finished (pending or running).
    pending: AtomicUsize,
    /// Running mean of the solve time, s, as f64 bits; 0 until the first solve is measured.
    mean_solve_s: AtomicU64,
    /// Running mean absolute deviation of the solve time, s, as f64 bits.
    dev_solve_s: AtomicU64,
}

/// Why a solve was refused: what the 503 says.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refusal {
    /// When the solve would have finished, s from now.
    pub expected_finish_s: f64,
    /// When a worker is expected to be free for a new solve, s from now (`Retry-After`).
    pub retry_after_s: f64,
}

/// The decision for a new solve, given `pending` solves ahead of it on `workers` workers
/// that take `mean_solve_s` each (`None`: none measured yet) and a client that waits
/// `budget_s`. Without a measurement only a solve that starts at once is admitted.
pub fn decide(
    pending: usize,
    workers: usize,
    mean_solve_s: Option<f64>,
    budget_s: f64,
) -> Result<(), Refusal> {
    let workers = workers.max(1);
    // Rounds of solves that must finish before this one starts, then its own.
    let rounds_ahead = pending / workers;
    match mean_solve_s {
        None if pending < workers => Ok(()),
        None => Err(Refusal {
            expected_finish_s: f64::INFINITY,
            retry_after_s: 1.0,
        }),
        Some(solve_s) => {
            let expected_finish_s = (rounds_ahead as f64 + 1.0) * solve_s;
            if expected_finish_s <= budget_s {
                Ok(())
            } else {
                Err(Refusal {
                    expected_finish_s,
                    retry_after_s: rounds_ahead as f64 * solve_s,
                })
            }
        }
    }
}

impl Admission {
    /// Admission for a pool of `workers` threads.
    pub fn new(workers: usize) -> Self {
        Self {
            workers: workers.max(1),
            pending: AtomicUsize::new(0),
            mean_solve_s: AtomicU64::new(0),
            dev_solve_s: AtomicU64::new(0),
        }
    }

    /// The measured mean solve time, s (`None` before the first solve).
    pub fn mean_solve_s(&self) -> Option<f64> {
        let s = f64::from_bits(self.mean_solve_s.load(Ordering::Relaxed));
        (s > 0.0).then_some(s)
    }

    /// The solve time admission plans with: mean plus twice the mean deviation, s (`None`
    /// before the first solve).
    pub fn planned_solve_s(&self) -> Option<f64> {
        let dev = f64::from_bits(self.dev_solve_s.load(Ordering::Relaxed));
        self.mean_solve_s().map(|m| m + 2.0 * dev)
    }

    /// Solves admitted and not finished.
    pub fn pending(&self) -> usize {
        self.pending.load(Ordering::Relaxed)
    }

    /// Admits a solve for a client that waits `budget_s` more, or says why not. The count is
    /// taken before the estimate, so two requests racing for the last slot cannot both see
    /// it free.
    pub fn try_admit(self: &Arc<Self>, budget_s: f64) -> Result<AdmitTicket, Refusal> {
        let ahead = self.pending.fetch_add(1, Ordering::AcqRel);
        match decide(
            ahead,
            self.workers,
            self.planned_solve_s(),
            BUDGET_SHARE * budget_s,
        ) {
            Ok(()) => Ok(AdmitTicket {
                admission: self.clone(),
            }),
            Err(refusal) => {
                self.pending.fetch_sub(1, Ordering::AcqRel);
                Err(refusal)
            }
        }
    }

    /// Records a finished solve's time in the running mean.
    pub fn record_solve(&self, solve_s: f64) {
        if !(solve_s.is_finite() && solve_s >= 0.0) {
            return;
        }
        // A lost race drops one sample from the means; nothing else depends on them.
        let dev = f64::from_bits(self.dev_solve_s.load(Ordering::Relaxed));
        let (mean, dev) = match self.mean_solve_s() {
            None => (solve_s.max(f64::MIN_POSITIVE), 0.0),
            Some(m) => (
                (m + EWMA_WEIGHT * (solve_s - m)).max(f64::MIN_POSITIVE),
                dev + EWMA_WEIGHT * ((solve_s - m).abs() - dev),
            ),
        };
        self.mean_solve_s.store(mean.to_bits(), Ordering::Relaxed);
        self.dev_solve_s.store(dev.to_bits(), Ordering::Relaxed);
    }
}

/// An admitted solve: releases its place when dropped (finished, failed or abandoned).
#[derive(Debug)]
pub struct AdmitTicket {
    admission: Arc<Admission>,
}

impl Drop for AdmitTicket {
    fn drop(&mut self) {
        self.admission.pending.fetch_sub(1, Ordering::AcqRel);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn without_a_measurement_only_a_solve_that_starts_at_once_is_admitted() {
        assert!(decide(0, 2, None, 0.001).is_ok());
        assert!(decide(1, 2, None, 0.001).is_ok());
        let r = decide(2, 2, None, 100.0).unwrap_err();
        assert_eq!(r.retry_after_s, 1.0);
    }

    #[test]
    fn a_solve_is_admitted_when_the_rounds_ahead_finish_in_time() {
        // 0.4 s per solve on 2 workers: 3 ahead = 1 round, then its own: 0.8 s.
        assert!(decide(3, 2, Some(0.4), 0.8).is_ok());
        let r = decide(3, 2, Some(0.4), 0.79).unwrap_err();
        assert!((r.expected_finish_s - 0.8).abs() < 1e-12);
        assert!((r.retry_after_s - 0.4).abs() < 1e-12);
        // 4 ahead = 2 rounds: 1.2 s.
        assert!(decide(4, 2, Some(0.4), 1.0).is_err());
        assert!(decide(4, 2, Some(0.4), 1.25).is_ok());
    }

    #[test]
    fn tickets_hold_their_place_until_dropped() {
        let a = Arc::new(Admission::new(1));
        let t = a.try_admit(1.0).unwrap();
        assert_eq!(a.pending(), 1);
        // Nothing measured and the worker taken: refused, and the count is restored.
        assert!(a.try_admit(1000.0).is_err());
        assert_eq!(a.pending(), 1);
        drop(t);
        assert_eq!(a.pending(), 0);
        a.record_solve(0.5);
        assert_eq!(a.mean_solve_s(), Some(0.5));
        a.record_solve(1.5);
        assert!((a.mean_solve_s().unwrap() - 0.7).abs() < 1e-12);
        // Mean 0.7 s, mean deviation 0.2 s: planned 1.1 s per solve.
        assert!((a.planned_solve_s().unwrap() - 1.1).abs() < 1e-12);
        let _t = a.try_admit(1.4).unwrap();
        // One ahead on one worker: 2.2 s > 0.8 × 2.7 s; admitted with 0.8 × 2.8 s.
        assert!(a.try_admit(2.7).is_err());
        assert!(a.try_admit(2.8).is_ok());
    }
}
