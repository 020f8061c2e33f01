//! Where a running trip is and what its plans went through, readable from other tasks while it
//! runs (progress bars, the bus's status endpoint, tests).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Mutex;

use crate::log::RejectedPlans;

/// Progress of a trip (or of several trips run with the same probe).
#[derive(Debug, Default)]
pub struct TripProbe {
    sim_s: AtomicU64,
    steps: AtomicU64,
    done: AtomicBool,
    installed: AtomicU64,
    rejected: Mutex<RejectedPlans>,
}

impl TripProbe {
    /// The trip position of the step being simulated, s.
    pub fn sim_s(&self) -> f64 {
        f64::from_bits(self.sim_s.load(Ordering::Relaxed))
    }

    /// Steps simulated so far (over every trip run with this probe).
    pub fn steps(&self) -> u64 {
        self.steps.load(Ordering::Relaxed)
    }

    /// True once the last trip driven with this probe has ended.
    pub fn is_done(&self) -> bool {
        self.done.load(Ordering::Relaxed)
    }

    /// Plans installed so far (over every trip run with this probe).
    pub fn plans_installed(&self) -> u64 {
        self.installed.load(Ordering::Relaxed)
    }

    /// Plans refused so far, by reason (over every trip run with this probe).
    pub fn rejected_plans(&self) -> RejectedPlans {
        self.rejected
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    pub(crate) fn installed(&self) {
        self.installed.fetch_add(1, Ordering::Relaxed);
    }

    /// Counts one refused plan under `reason` (the trip loop does, for every plan its check
    /// refuses; a check outside the loop may record here too).
    pub fn count_rejected(&self, reason: &str) {
        self.rejected
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .count(reason);
    }

    pub(crate) fn at(&self, t_s: f64) {
        self.done.store(false, Ordering::Relaxed);
        self.sim_s.store(t_s.to_bits(), Ordering::Relaxed);
    }

    pub(crate) fn stepped(&self) {
        self.steps.fetch_add(1, Ordering::Relaxed);
    }

    pub(crate) fn finished(&self) {
        self.done.store(true, Ordering::Relaxed);
    }
}
