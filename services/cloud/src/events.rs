//! The live event stream of the dashboard: `GET /v1/events`, server-sent events.
//!
//! Handlers publish an [`Event`] where something an operator watches happens (a plan issued,
//! a trip report stored, a plan refused for overload); every open stream gets it. The hub is
//! a [`tokio::sync::broadcast`] channel: publishing never waits and costs nothing without a
//! subscriber; a stream that falls more than [`CAPACITY`] events behind skips what it missed
//! and is told how many (a `lagged` event), so a slow browser cannot slow the planner.
//!
//! On shutdown the server closes the hub ([`EventHub::close`]): every stream ends, so an open
//! dashboard does not hold the drain for its whole grace period.
//!
//! Events are a serde-tagged enum (`{"type": "plan_issued", …}`), the SSE event name is the
//! same tag, so new kinds (e.g. `model_retrained` from the learning loop) are one more variant.
//! Each replica streams its own events: behind a balancer the page sees those of the
//! replica it is connected to (the fleet table itself is read from the shared store).

use std::convert::Infallible;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use axum::extract::State;
use axum::response::sse::{Event as SseEvent, KeepAlive, Sse};
use futures_util::stream::{self, Stream};
use serde::Serialize;
use tokio::sync::{broadcast, watch};

use crate::server::AppState;

/// Events a stream may fall behind before it skips.
pub const CAPACITY: usize = 1024;

/// How often an idle stream sends a comment, so proxies keep it open.
const KEEP_ALIVE: Duration = Duration::from_secs(15);

/// Something that happened in the service, as the dashboard sees it.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Event {
    /// A plan was answered.
    PlanIssued {
        bus_id: String,
        route_id: String,
        plan_id: String,
        /// RFC 3339, UTC.
        issued_at: String,
        /// Trip position the plan starts at, s.
        position_s: f64,
        soc_sc: f64,
        /// Where the plan's rule came from: `fitted`, `previous_kept` or `unavailable`.
        rule_source: String,
        latency_ms: f64,
    },
    /// A trip report was stored (first time; a re-sent duplicate is not an event).
    TripReported {
        bus_id: String,
        trip_id: String,
        route_id: String,
        fallback_s: f64,
        rejected_plans: u64,
        settled_usd: f64,
    },
    /// A plan request was refused with 503 because the service is overloaded.
    Overload {
        bus_id: String,
        route_id: String,
        message: String,
    },
    /// A retrain trained a candidate PLF model (promoted or not: champion/challenger).
    ModelRetrained {
        candidate_version: u64,
        promoted: bool,
        /// The model plans use now.
        active_version: u64,
        challenger_rmse_pp: f64,
        champion_rmse_pp: f64,
        reason: String,
    },
}

impl Event {
    /// The SSE event name: the serde tag.
    pub fn kind(&self) -> &'static str {
        match self {
            Event::PlanIssued { .. } => "plan_issued",
            Event::TripReported { .. } => "trip_reported",
            Event::Overload { .. } => "overload",
            Event::ModelRetrained { .. } => "model_retrained",
        }
    }
}

/// One published event with its sequence number (the SSE `id`).
#[derive(Debug, Clone)]
pub struct Numbered {
    pub seq: u64,
    pub event: Event,
}

/// The publishing side, shared by the handlers.
#[derive(Debug, Clone)]
pub struct EventHub {
    tx: broadcast::Sender<Arc<Numbered>>,
    seq: Arc<AtomicU64>,
    closed: Arc<watch::Sender<bool>>,
}

impl Default for EventHub {
    fn default() -> Self {
        Self::new()
    }
}

impl EventHub {
    pub fn new() -> Self {
        let (tx, _) = broadcast::channel(CAPACITY);
        Self {
            tx,
            seq: Arc::new(AtomicU64::new(0)),
            closed: Arc::new(watch::channel(false).0),
        }
    }

    /// Ends every open stream (and any opened later): the service is shutting down.
    pub fn close(&self) {
        self.closed.send_replace(true);
    }

    /// Resolves once [`EventHub::close`] was called.
    fn closed(&self) -> impl std::future::Future<Output = ()> + Send + 'static {
        let mut rx = self.closed.subscribe();
        async move {
            let _ = rx.wait_for(|c| *c).await;
        }
    }

    /// Sends `event` to every open stream; never waits.
    pub fn publish(&self, event: Event) {
        let seq = self.seq.fetch_add(1, Ordering::Relaxed) + 1;
        // No subscriber is not an error: nobody is watching.
        let _ = self.tx.send(Arc::new(Numbered { seq, event }));
    }

    /// A new receiver of every event published from now on.
    pub fn subscribe(&self) -> broadcast::Receiver<Arc<Numbered>> {
        self.tx.subscribe()
    }

    /// How many events were published so far.
    pub fn published(&self) -> u64 {
        self.seq.load(Ordering::Relaxed)
    }
}

fn sse_event(n: &Numbered) -> SseEvent {
    SseEvent::default()
        .id(n.seq.to_string())
        .event(n.event.kind())
        .json_data(&n.event)
        // Serialising plain fields cannot fail; an empty event is harmless if it ever did.
        .unwrap_or_default()
}

/// The stream of one subscriber: a `hello` event first (so a client knows it is connected),
/// then every event; `lagged` with the count when it fell behind.
pub fn event_stream(hub: &EventHub) -> impl Stream<Item = Result<SseEvent, Infallible>> {
    let rx = hub.subscribe();
    let published = hub.published();
    let closed = Box::pin(hub.closed());
    let hello = SseEvent::default()
        .event("hello")
        .data(format!("{{\"published\":{published}}}"));
    let first = stream::once(async move { Ok(hello) });
    let rest = stream::unfold((rx, closed), |(mut rx, mut closed)| async move {
        let next = tokio::select! {
            r = rx.recv() => r,
            _ = &mut closed => return None,
        };
        let e = match next {
            Ok(n) => sse_event(&n),
            Err(broadcast::error::RecvError::Lagged(missed)) => SseEvent::default()
                .event("lagged")
                .data(format!("{{\"missed\":{missed}}}")),
            Err(broadcast::error::RecvError::Closed) => return None,
        };
        Some((Ok(e), (rx, closed)))
    });
    futures_util::StreamExt::chain(first, rest)
}

/// Live events (server-sent events: `hello`, then `plan_issued`, `trip_reported`,
/// `overload`, …; each `data` is the JSON event with its `type`). Role: viewer or admin.
#[utoipa::path(get, path = "/v1/events", security(("bearer" = [])), responses(
    (status = 200, description = "A stream of server-sent events: `hello`, then one per `Event` (the SSE event name is its `type`, its `data` the JSON `Event`), and `lagged` (`{\"missed\": n}`) when the stream fell behind", content_type = "text/event-stream", body = String),
    (status = 401, description = "No valid bearer token", body = ems_api::ErrorBody),
    (status = 403, description = "The token's role may not read events", body = ems_api::ErrorBody)))]
pub async fn events(
    State(s): State<Arc<AppState>>,
) -> Sse<impl Stream<Item = Result<SseEvent, Infallible>>> {
    Sse::new(event_stream(&s.events)).keep_alive(KeepAlive::new().interval(KEEP_ALIVE))
}

#[cfg(test)]
mod tests {
    use super::*;
    use futures_util::StreamExt;

    #[test]
    fn events_are_tagged_with_their_kind() {
        let e = Event::Overload {
            bus_id: "b".into(),
            route_id: "r".into(),
            message: "full".into(),
        };
        let v = serde_json::to_value(&e).unwrap();
        assert_eq!(v["type"], "overload");
        assert_eq!(v["type"], e.kind());
        assert_eq!(v["bus_id"], "b");
    }

    #[tokio::test]
    async fn a_stream_says_hello_then_relays_and_reports_lag() {
        let hub = EventHub::new();
        let mut s = Box::pin(event_stream(&hub));
        assert!(s.next().await.is_some(), "hello");
        hub.publish(Event::Overload {
            bus_id: "b".into(),
            route_id: "r".into(),
            message: "m".into(),
        });
        assert!(s.next().await.is_some());
        assert_eq!(hub.published(), 1);
        // Overflow a slow subscriber: it is told, and goes on with what is left.
        let mut rx = hub.subscribe();
        for _ in 0..CAPACITY + 5 {
            hub.publish(Event::Overload {
                bus_id: "b".into(),
                route_id: "r".into(),
                message: "m".into(),
            });
        }
        assert!(matches!(
            rx.recv().await,
            Err(broadcast::error::RecvError::Lagged(5))
        ));
        assert!(rx.recv().await.is_ok());
        // Closing the hub ends the stream.
        hub.close();
        while let Some(item) = s.next().await {
            assert!(item.is_ok());
        }
        let mut late = Box::pin(event_stream(&hub));
        assert!(late.next().await.is_some(), "hello");
        assert!(
            late.next().await.is_none(),
            "a stream opened after close ends at once"
        );
    }
}
