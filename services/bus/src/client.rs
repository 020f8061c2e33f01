//! The bus's HTTP client of the cloud API: one request at a time with a
//! deadline, failures sorted into the kinds the fleet report counts, and the
//! retry schedule (exponential backoff with jitter).
//!
//! Retrying is the caller's loop ([`crate::poller`]'s task), because only
//! it knows whether a newer bus state has superseded the one being retried.

use std::time::Duration;

use ems_api::{ErrorBody, PlanRequest, PlanResponse, RouteDetail, RouteList, TripAck, TripReport};
use hess_model::DriveCycle;
use rand::{Rng, SeedableRng};
use rand_xoshiro::SplitMix64;
use serde::{Deserialize, Serialize};

/// How a request failed, sorted as the fleet report counts them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorKind {
    /// No answer within the deadline.
    Timeout,
    /// No connection, or it broke before an answer (the cloud is down or restarting).
    Connect,
    /// 4xx: the request itself was refused (a bug on the bus side; not retried).
    Http4xx,
    /// 5xx other than 503, or a 2xx answer the bus cannot use (a fault on the cloud side).
    Http5xx,
    /// 503: the cloud shed load (solve queue full) or is not ready yet.
    Rejected503,
}

/// A failed request.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RequestError {
    #[error("no answer within {0} ms")]
    Timeout(u64),
    #[error("cannot reach the cloud: {0}")]
    Connect(String),
    #[error("HTTP {status}: {message}")]
    Status {
        status: u16,
        message: String,
        /// `Retry-After` of a 503, s.
        retry_after_s: Option<u64>,
    },
    #[error("unusable answer: {0}")]
    InvalidAnswer(String),
}

impl RequestError {
    /// The report category.
    pub fn kind(&self) -> ErrorKind {
        match self {
            RequestError::Timeout(_) => ErrorKind::Timeout,
            RequestError::Connect(_) => ErrorKind::Connect,
            RequestError::Status { status: 503, .. } => ErrorKind::Rejected503,
            RequestError::Status { status, .. } if *status < 500 => ErrorKind::Http4xx,
            RequestError::Status { .. } | RequestError::InvalidAnswer(_) => ErrorKind::Http5xx,
        }
    }

    /// Whether asking again may help: everything but a 4xx.
    pub fn retryable(&self) -> bool {
        self.kind() != ErrorKind::Http4xx
    }

    /// The server's `Retry-After`, if it sent one.
    pub fn retry_after(&self) -> Option<Duration> {
        match self {
            RequestError::Status {
                retry_after_s: Some(s),
                ..
            } => Some(Duration::from_secs(*s)),
            _ => None,
        }
    }
}

/// Retries of one planning request (wall-clock times: the network runs in real time).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RetryPolicy {
    /// Attempts per poll, the first included.
    pub max_attempts: u32,
    /// Backoff before the first retry, ms; doubled for each further one.
    pub base_delay_ms: u64,
    /// Longest backoff, ms (also caps a server's `Retry-After`).
    pub max_delay_ms: u64,
}

impl Default for RetryPolicy {
    fn default() -> Self {
        Self {
            max_attempts: 4,
            base_delay_ms: 100,
            max_delay_ms: 2_000,
        }
    }
}

impl RetryPolicy {
    /// Backoff before retry number `retry` (0 = the first retry): "equal jitter",
    /// half of `min(max, base·2^retry)` fixed and half uniform, so buses that
    /// failed together do not come back together. A `Retry-After` is honoured
    /// up to `max_delay_ms`.
    pub fn delay(&self, retry: u32, rng: &mut impl Rng, retry_after: Option<Duration>) -> Duration {
        let exp = self
            .base_delay_ms
            .saturating_mul(1u64 << retry.min(30))
            .min(self.max_delay_ms);
        let jittered = exp as f64 * (0.5 + 0.5 * rng.random::<f64>());
        let floor = retry_after
            .map_or(0.0, |d| d.as_millis() as f64)
            .min(self.max_delay_ms as f64);
        Duration::from_secs_f64(jittered.max(floor) / 1e3)
    }
}

/// A bearer token for the cloud. `Debug` never shows it, and it is never logged.
#[derive(Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Token(String);

impl Token {
    /// A token from its text (surrounding whitespace dropped); `None` when empty.
    pub fn new(text: &str) -> Option<Self> {
        let t = text.trim();
        (!t.is_empty()).then(|| Self(t.to_owned()))
    }
}

impl std::fmt::Debug for Token {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Token(***)")
    }
}

/// A client of one cloud service.
#[derive(Debug, Clone)]
pub struct CloudClient {
    http: reqwest::Client,
    base: String,
    timeout: Duration,
    token: Option<Token>,
}

impl CloudClient {
    /// A client of the service at `server` (`http://host:port` or `https://…`)
    /// whose every request gives up after `timeout`. The connection pool is
    /// shared by clones, so one client serves a whole fleet.
    pub fn new(server: &str, timeout: Duration) -> anyhow::Result<Self> {
        let url = reqwest::Url::parse(server).map_err(|e| {
            anyhow::anyhow!("--server `{server}` is not a URL ({e}); e.g. http://127.0.0.1:8080")
        })?;
        anyhow::ensure!(
            matches!(url.scheme(), "http" | "https") && url.host().is_some(),
            "--server `{server}`: expected http://HOST:PORT or https://HOST:PORT"
        );
        anyhow::ensure!(!timeout.is_zero(), "the request timeout must be > 0 ms");
        // reqwest is built without a bundled TLS provider: use ring's (lighter
        // build than aws-lc-rs). Installing twice is harmless.
        // (ring has no post-quantum key exchange, hence rustls's deprecation
        // note; acceptable for a bus-to-depot API, and plain HTTP needs none.)
        #[allow(deprecated)]
        let _ = rustls::crypto::ring::default_provider().install_default();
        let http = reqwest::Client::builder()
            .connect_timeout(timeout)
            // Below the cloud's idle keep-alive timeout (30 s by default), so the client
            // drops an idle connection before the server closes it under a new request.
            .pool_idle_timeout(Duration::from_secs(20))
            .tcp_nodelay(true)
            .build()
            .map_err(|e| anyhow::anyhow!("building the HTTP client: {e}"))?;
        Ok(Self {
            http,
            base: server.trim_end_matches('/').to_owned(),
            timeout,
            token: None,
        })
    }

    /// The same client sending `token` as `Authorization: Bearer` with every request.
    pub fn with_token(mut self, token: Option<Token>) -> Self {
        self.token = token;
        self
    }

    fn authorized(&self, req: reqwest::RequestBuilder) -> reqwest::RequestBuilder {
        match &self.token {
            Some(t) => req.bearer_auth(&t.0),
            None => req,
        }
    }

    /// The request deadline.
    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    /// The same client (same connection pool) with another request deadline.
    pub fn with_timeout(mut self, timeout: Duration) -> anyhow::Result<Self> {
        anyhow::ensure!(!timeout.is_zero(), "the request timeout must be > 0 ms");
        self.timeout = timeout;
        Ok(self)
    }

    fn transport(&self, e: reqwest::Error) -> RequestError {
        if e.is_timeout() {
            RequestError::Timeout(self.timeout.as_millis() as u64)
        } else {
            // Refused, reset, closed mid-answer: all "the cloud is not there".
            let mut text = e.to_string();
            let mut source = std::error::Error::source(&e);
            while let Some(s) = source {
                text = format!("{text}: {s}");
                source = s.source();
            }
            RequestError::Connect(text)
        }
    }

    async fn answer<T: serde::de::DeserializeOwned>(
        &self,
        resp: reqwest::Response,
    ) -> Result<T, RequestError> {
        let status = resp.status();
        if status.is_success() {
            let bytes = resp.bytes().await.map_err(|e| self.transport(e))?;
            return serde_json::from_slice(&bytes)
                .map_err(|e| RequestError::InvalidAnswer(e.to_string()));
        }
        let retry_after_s = resp
            .headers()
            .get(reqwest::header::RETRY_AFTER)
            .and_then(|v| v.to_str().ok())
            .and_then(|s| s.trim().parse::<u64>().ok());
        let bytes = resp.bytes().await.unwrap_or_default();
        let message = match serde_json::from_slice::<ErrorBody>(&bytes) {
            Ok(b) => format!("{}: {}", b.error.code, b.error.message),
            Err(_) => String::from_utf8_lossy(&bytes).chars().take(200).collect(),
        };
        Err(RequestError::Status {
            status: status.as_u16(),
            message,
            retry_after_s,
        })
    }

    /// `POST /v1/routes/{route_id}/plan`, telling the service how long this client waits
    /// ([`ems_api::DEADLINE_HEADER`]): a plan that would come too late is refused at once
    /// and the bus keeps its rule instead of waiting out the timeout. The route is in the
    /// path (and in the body) so that a load balancer hashing on the path sends every plan
    /// of a route to the replica that holds its value tables.
    pub async fn plan(&self, req: &PlanRequest) -> Result<PlanResponse, RequestError> {
        let resp = self
            .authorized(self.http.post(self.plan_url(&req.route_id)))
            .timeout(self.timeout)
            .header(
                ems_api::DEADLINE_HEADER,
                self.timeout.as_millis().to_string(),
            )
            .json(req)
            .send()
            .await
            .map_err(|e| self.transport(e))?;
        self.answer(resp).await
    }

    /// The plan endpoint of `route_id` (the id percent-encoded as a path segment).
    pub fn plan_url(&self, route_id: &str) -> String {
        match reqwest::Url::parse(&self.base) {
            Ok(mut url) => {
                if let Ok(mut path) = url.path_segments_mut() {
                    path.pop_if_empty()
                        .extend(["v1", "routes", route_id, "plan"]);
                }
                url.to_string()
            }
            // `new` checked the base; keep the plain form should it ever not parse.
            Err(_) => format!("{}/v1/routes/{route_id}/plan", self.base),
        }
    }

    /// `POST /v1/trips`: one trip's report (idempotent per bus and trip id, so a retry after
    /// a lost answer is harmless).
    pub async fn post_trip(&self, report: &TripReport) -> Result<TripAck, RequestError> {
        let resp = self
            .authorized(self.http.post(format!("{}/v1/trips", self.base)))
            .timeout(self.timeout)
            .json(report)
            .send()
            .await
            .map_err(|e| self.transport(e))?;
        self.answer(resp).await
    }

    /// `GET /v1/routes`.
    pub async fn routes(&self) -> Result<RouteList, RequestError> {
        let resp = self
            .authorized(self.http.get(format!("{}/v1/routes", self.base)))
            .timeout(self.timeout)
            .send()
            .await
            .map_err(|e| self.transport(e))?;
        self.answer(resp).await
    }

    /// `GET /v1/routes/{id}`: the route's speed profile as a cycle.
    pub async fn route(&self, id: &str) -> Result<DriveCycle, RequestError> {
        let resp = self
            .authorized(self.http.get(format!("{}/v1/routes/{id}", self.base)))
            .timeout(self.timeout)
            .send()
            .await
            .map_err(|e| self.transport(e))?;
        let detail: RouteDetail = self.answer(resp).await?;
        // A flat route may come without grades; any other length mismatch is a bad answer.
        let grade = if detail.grade_rad.is_empty() {
            vec![0.0; detail.speed_mps.len()]
        } else if detail.grade_rad.len() == detail.speed_mps.len() {
            detail.grade_rad
        } else {
            return Err(RequestError::InvalidAnswer(format!(
                "route `{id}`: {} grades for {} speeds",
                detail.grade_rad.len(),
                detail.speed_mps.len()
            )));
        };
        DriveCycle::new(id, detail.speed_mps, grade)
            .map_err(|e| RequestError::InvalidAnswer(format!("route `{id}`: {e}")))
    }

    /// [`Self::route`], retried per `policy` while the cloud is unreachable or
    /// overloaded (a bus cannot leave without its route).
    pub async fn route_with_retries(
        &self,
        id: &str,
        policy: &RetryPolicy,
        seed: u64,
    ) -> anyhow::Result<DriveCycle> {
        let mut rng = SplitMix64::seed_from_u64(seed);
        let mut retry = 0;
        loop {
            match self.route(id).await {
                Ok(c) => return Ok(c),
                Err(e) if e.retryable() && retry + 1 < policy.max_attempts => {
                    tracing::warn!(route = id, error = %e, "fetching the route failed; retrying");
                    tokio::time::sleep(policy.delay(retry, &mut rng, e.retry_after())).await;
                    retry += 1;
                }
                Err(e) => anyhow::bail!("fetching route `{id}` from the cloud: {e}"),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_grows_is_capped_and_jittered() {
        let p = RetryPolicy::default();
        let mut rng = SplitMix64::seed_from_u64(1);
        let d0 = p.delay(0, &mut rng, None).as_millis();
        let d3 = p.delay(3, &mut rng, None).as_millis();
        let d10 = p.delay(10, &mut rng, None).as_millis();
        assert!((50..=100).contains(&d0), "{d0}");
        assert!((400..=800).contains(&d3), "{d3}");
        assert!((1000..=2000).contains(&d10), "{d10}");
        let a: Vec<_> = (0..8).map(|_| p.delay(2, &mut rng, None)).collect();
        assert!(
            a.windows(2).any(|w| w[0] != w[1]),
            "jitter must vary the delay"
        );
    }

    #[test]
    fn plans_go_to_the_route_path() {
        let c = CloudClient::new("http://127.0.0.1:8080/", Duration::from_secs(1)).unwrap();
        assert_eq!(
            c.plan_url("line-7.b_2"),
            "http://127.0.0.1:8080/v1/routes/line-7.b_2/plan"
        );
        let c = CloudClient::new("http://h:1/ems", Duration::from_secs(1)).unwrap();
        assert_eq!(c.plan_url("a b"), "http://h:1/ems/v1/routes/a%20b/plan");
    }

    #[test]
    fn retry_after_is_honoured_up_to_the_cap() {
        let p = RetryPolicy::default();
        let mut rng = SplitMix64::seed_from_u64(1);
        assert!(p.delay(0, &mut rng, Some(Duration::from_secs(1))) >= Duration::from_secs(1));
        assert!(p.delay(0, &mut rng, Some(Duration::from_secs(60))) <= Duration::from_secs(2));
    }

    #[test]
    fn errors_sort_into_the_report_kinds() {
        let st = |status| RequestError::Status {
            status,
            message: String::new(),
            retry_after_s: None,
        };
        assert_eq!(st(503).kind(), ErrorKind::Rejected503);
        assert_eq!(st(422).kind(), ErrorKind::Http4xx);
        assert_eq!(st(504).kind(), ErrorKind::Http5xx);
        assert_eq!(
            RequestError::InvalidAnswer("x".into()).kind(),
            ErrorKind::Http5xx
        );
        assert!(!st(404).retryable());
        assert!(st(503).retryable() && RequestError::Connect("x".into()).retryable());
    }

    #[test]
    fn a_bad_server_url_names_the_option() {
        let e = CloudClient::new("localhost:8080", Duration::from_secs(1))
            .unwrap_err()
            .to_string();
        assert!(e.contains("--server"), "{e}");
        assert!(CloudClient::new("ftp://x", Duration::from_secs(1)).is_err());
        assert!(CloudClient::new("http://127.0.0.1:9", Duration::from_secs(1)).is_ok());
    }
}
