//! Recording the plans a trip took, and replaying them: what the cloud sent, offline.
//!
//! A [`Recorder`] wraps any source and notes, tick by tick, which plan the loop took (if
//! any); a [`Replay`] of that [`Recording`] hands the loop the same plans at the same ticks.
//! Given the same actual demand and start state the replayed trip is the recorded one, step
//! for step — which is how a trip driven over HTTP is checked against the simulator, and how
//! an operator can re-run a bus's trip from what it received.

use std::sync::Arc;

use ems_api::{PlanRequest, PlanResponse};

use crate::PlanSource;

/// The plans a trip took: entry `i` is what the `i`-th tick took (`None`: nothing new).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Recording {
    pub ticks: Vec<Option<Arc<PlanResponse>>>,
}

impl Recording {
    /// The plans taken, in order.
    pub fn plans(&self) -> impl Iterator<Item = &PlanResponse> {
        self.ticks.iter().flatten().map(|p| p.as_ref())
    }
}

/// A source that records what the loop takes from `inner`.
#[derive(Debug)]
pub struct Recorder<S> {
    inner: S,
    recording: Recording,
}

impl<S> Recorder<S> {
    /// Records `inner`.
    pub fn new(inner: S) -> Self {
        Self {
            inner,
            recording: Recording::default(),
        }
    }

    /// The recording so far, and the source.
    pub fn finish(self) -> (Recording, S) {
        (self.recording, self.inner)
    }
}

impl<S: PlanSource + Send> PlanSource for Recorder<S> {
    type Error = S::Error;

    fn request(
        &mut self,
        request: &PlanRequest,
    ) -> impl std::future::Future<Output = Result<(), Self::Error>> + Send {
        self.inner.request(request)
    }

    fn take(&mut self) -> Option<Arc<PlanResponse>> {
        let taken = self.inner.take();
        self.recording.ticks.push(taken.clone());
        taken
    }
}

/// A source that plays a [`Recording`] back, tick by tick; polls go nowhere.
#[derive(Debug)]
pub struct Replay {
    ticks: std::vec::IntoIter<Option<Arc<PlanResponse>>>,
}

impl Replay {
    /// Plays `recording` from its first tick.
    pub fn new(recording: Recording) -> Self {
        Self {
            ticks: recording.ticks.into_iter(),
        }
    }
}

impl PlanSource for Replay {
    /// A replay cannot fail.
    type Error = std::convert::Infallible;

    fn request(
        &mut self,
        _request: &PlanRequest,
    ) -> impl std::future::Future<Output = Result<(), Self::Error>> + Send {
        std::future::ready(Ok(()))
    }

    fn take(&mut self) -> Option<Arc<PlanResponse>> {
        self.ticks.next().flatten()
    }
}
