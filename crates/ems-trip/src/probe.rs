//! Where a running trip is, readable from other tasks (progress bars, tests).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Progress of a trip (or of several trips run with the same probe).
#[derive(Debug, Default)]
pub struct TripProbe {
    sim_s: AtomicU64,
    steps: AtomicU64,
    done: AtomicBool,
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
