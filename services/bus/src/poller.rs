//! The cloud as the trip loop's plan source: `POST /v1/routes/{route_id}/plan` over HTTP, in a task of its own.
//!
//! The trip loop and the poller talk through `watch` channels, so neither ever waits for the
//! other beyond what the loop allows:
//!
//! * at a poll tick the loop publishes the measured state ([`HttpPlanSource::request`]) and
//!   gives the answer at most `plan_grace_s` of that tick — the controller acts on schedule
//!   whatever the network does (or, in logical time, `wait_for_plans`, until the poll is
//!   answered or given up);
//! * the poller task turns each poll into requests with a deadline and retries (exponential
//!   backoff with jitter) for as long as the plan could still be used, publishes every answer
//!   that parses, and marks each poll done when it is answered, given up or superseded.

use std::sync::Arc;
use std::time::{Duration, Instant};

use ems_api::{PlanRequest, PlanResponse};
use ems_trip::{PlanSource, TripProbe};
use rand::SeedableRng;
use rand_xoshiro::SplitMix64;
use tokio::sync::watch;
use tokio::task::JoinHandle;

use crate::client::{CloudClient, RequestError, RetryPolicy};
use crate::stats::{Counters, Stats};

/// One poll: the state to plan for, numbered.
#[derive(Debug, Clone)]
struct Poll {
    seq: u64,
    request: PlanRequest,
}

/// An answer that parsed, with the poll it answers.
#[derive(Debug, Clone)]
struct Answer {
    seq: u64,
    plan: Arc<PlanResponse>,
}

/// How the poller retries and how long the loop waits.
#[derive(Debug, Clone)]
pub struct PollerSettings {
    /// Retries of one poll.
    pub retry: RetryPolicy,
    /// Seconds of simulated time between polls (a retry stops when the plan could no longer
    /// be followed for a while).
    pub poll_period_s: f64,
    /// Simulated seconds per wall second.
    pub time_scale: f64,
    /// How long a poll tick waits for its answer (wall time); `None`: until the poll is done.
    pub grace: Option<Duration>,
    /// Seed of the retry jitter.
    pub seed: u64,
}

/// The HTTP plan source of one trip. Dropping it stops its poller task.
pub struct HttpPlanSource {
    polls: watch::Sender<Option<Poll>>,
    answers: watch::Receiver<Option<Answer>>,
    done: watch::Receiver<u64>,
    grace: Option<Duration>,
    next_seq: u64,
    taken_seq: u64,
    task: JoinHandle<()>,
}

impl HttpPlanSource {
    /// Starts the poller task for one trip.
    pub fn start(
        client: CloudClient,
        settings: PollerSettings,
        stats: Arc<Stats>,
        counters: Arc<Counters>,
        probe: Arc<TripProbe>,
    ) -> Self {
        let (polls_tx, polls_rx) = watch::channel(None);
        let (answers_tx, answers_rx) = watch::channel(None);
        let (done_tx, done_rx) = watch::channel(0);
        let grace = settings.grace;
        let poller = Poller {
            client,
            settings,
            stats,
            counters,
            probe,
        };
        let task = tokio::spawn(poller.run(polls_rx, answers_tx, done_tx));
        Self {
            polls: polls_tx,
            answers: answers_rx,
            done: done_rx,
            grace,
            next_seq: 0,
            taken_seq: 0,
            task,
        }
    }
}

impl Drop for HttpPlanSource {
    fn drop(&mut self) {
        self.task.abort();
    }
}

impl PlanSource for HttpPlanSource {
    /// The source never fails for good: a cloud that is slow or gone is counted, not fatal.
    type Error = std::convert::Infallible;

    fn request(
        &mut self,
        request: &PlanRequest,
    ) -> impl std::future::Future<Output = Result<(), Self::Error>> + Send {
        self.next_seq += 1;
        let want = self.next_seq;
        self.polls.send_replace(Some(Poll {
            seq: want,
            request: request.clone(),
        }));
        let mut done = self.done.clone();
        let grace = self.grace;
        async move {
            let finished = done.wait_for(|d| *d >= want);
            match grace {
                // A closed channel (the poller is gone) ends the wait as well.
                Some(g) => {
                    let _ = tokio::time::timeout(g, finished).await;
                }
                None => {
                    let _ = finished.await;
                }
            }
            Ok(())
        }
    }

    fn take(&mut self) -> Option<Arc<PlanResponse>> {
        let newest = self.answers.borrow_and_update().clone()?;
        if newest.seq > self.taken_seq {
            self.taken_seq = newest.seq;
            Some(newest.plan)
        } else {
            None
        }
    }
}

/// What the poller task needs.
struct Poller {
    client: CloudClient,
    settings: PollerSettings,
    stats: Arc<Stats>,
    counters: Arc<Counters>,
    probe: Arc<TripProbe>,
}

impl Poller {
    fn failed(&self, e: &RequestError) {
        self.counters.error(e.kind());
        self.stats.counters.error(e.kind());
    }

    fn poll_failed(&self) {
        self.counters.poll_failed();
        self.stats.counters.poll_failed();
    }

    /// Answers polls until the trip drops its sender (or aborts the task).
    async fn run(
        self,
        mut polls: watch::Receiver<Option<Poll>>,
        answers: watch::Sender<Option<Answer>>,
        done: watch::Sender<u64>,
    ) {
        let mut rng = SplitMix64::seed_from_u64(self.settings.seed ^ 0x6a69_7474_6572);
        let mut answer_seq = 0;
        while polls.changed().await.is_ok() {
            let mut retry = 0u32;
            loop {
                // Always the newest state: a retry after a new poll asks for the new one.
                let Some(poll) = polls.borrow_and_update().clone() else {
                    break;
                };
                let bus = poll.request.bus_id.as_str();
                let t0 = Instant::now();
                let answer = self.client.plan(&poll.request).await;
                let elapsed = t0.elapsed();
                match answer {
                    Ok(plan) => {
                        self.stats.latency(elapsed);
                        self.counters.plan_received();
                        self.stats.counters.plan_received();
                        answer_seq += 1;
                        answers.send_replace(Some(Answer {
                            seq: answer_seq,
                            plan: Arc::new(plan),
                        }));
                        done.send_replace(poll.seq);
                        break;
                    }
                    Err(e) => {
                        self.failed(&e);
                        let delay = self.settings.retry.delay(retry, &mut rng, e.retry_after());
                        // Retry only while the plan could still be followed for a while.
                        let usable_until = poll.request.position_s + self.settings.poll_period_s;
                        let back_at =
                            self.probe.sim_s() + delay.as_secs_f64() * self.settings.time_scale;
                        if !e.retryable()
                            || retry + 1 >= self.settings.retry.max_attempts
                            || back_at >= usable_until
                        {
                            tracing::warn!(bus, t_s = poll.request.position_s, error = %e, attempts = retry + 1, "no plan this poll");
                            self.poll_failed();
                            done.send_replace(poll.seq);
                            break;
                        }
                        tracing::debug!(bus, t_s = poll.request.position_s, error = %e, ?delay, "plan request failed; retrying");
                        tokio::select! {
                            _ = tokio::time::sleep(delay) => retry += 1,
                            changed = polls.changed() => {
                                // A newer poll superseded this one: ask for it at once.
                                self.poll_failed();
                                done.send_replace(poll.seq);
                                if changed.is_err() {
                                    return;
                                }
                                retry = 0;
                                // `changed()` marked the new poll seen; it is still the current value.
                            }
                        }
                    }
                }
            }
        }
    }
}
