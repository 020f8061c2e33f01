//! A minimal liveness endpoint for the fleet process (`GET /healthz` → 200),
//! so a container runtime can check it, with what the buses' plan acceptance
//! check refused so far: `{"status":"ok","plans_installed":N,"rejected_plans":{reason:n}}`.
//! Hand-written on a TCP listener: the vehicle binary stays free of a server framework.
//! [`probe`] is the other side, `ems-bus healthcheck`: the container health check done by the
//! binary itself, so the image needs no curl.

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use ems_trip::RejectedPlans;
use health_probe::ProbeError;
use serde::Serialize;

use crate::BusProbe;

/// The buses the health endpoint reports on: every trip registers its probe.
#[derive(Debug, Default)]
pub struct HealthSources {
    probes: Mutex<Vec<Arc<BusProbe>>>,
}

/// The body of `GET /healthz`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HealthBody {
    /// Always `ok` while the process answers.
    pub status: &'static str,
    /// Plans installed over every bus.
    pub plans_installed: u64,
    /// Plans the buses refused, by reason (`ems_onboard::ReferenceError::reason`, or
    /// `route_changed`).
    pub rejected_plans: RejectedPlans,
}

impl HealthSources {
    /// Adds a bus's probe.
    pub fn register(&self, probe: Arc<BusProbe>) {
        self.probes
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(probe);
    }

    /// The tallies over every registered bus.
    pub fn body(&self) -> HealthBody {
        let probes = self.probes.lock().unwrap_or_else(|e| e.into_inner());
        let mut rejected_plans = RejectedPlans::default();
        for p in probes.iter() {
            rejected_plans.merge(&p.rejected_plans());
        }
        HealthBody {
            status: "ok",
            plans_installed: probes.iter().map(|p| p.plans_installed()).sum(),
            rejected_plans,
        }
    }
}

use anyhow::Context;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpListener;

/// Binds `addr` and answers health checks on `sources` in the background until the process
/// exits.
pub async fn spawn(addr: SocketAddr, sources: Arc<HealthSources>) -> anyhow::Result<SocketAddr> {
    let listener = TcpListener::bind(addr)
        .await
        .with_context(|| format!("--health-bind {addr}: cannot listen"))?;
    let local = listener.local_addr()?;
    tokio::spawn(async move {
        loop {
            let Ok((mut sock, _)) = listener.accept().await else {
                continue;
            };
            let sources = sources.clone();
            tokio::spawn(async move {
                let mut buf = [0u8; 1024];
                // One read is enough for a probe's request line; a slow or
                // silent client only costs its own task.
                let n = match tokio::time::timeout(
                    std::time::Duration::from_secs(2),
                    sock.read(&mut buf),
                )
                .await
                {
                    Ok(Ok(n)) => n,
                    _ => return,
                };
                let head = String::from_utf8_lossy(&buf[..n]);
                let ok = head.starts_with("GET /healthz ") || head.starts_with("HEAD /healthz ");
                let reply = if ok {
                    let body = serde_json::to_string(&sources.body())
                        .unwrap_or_else(|_| r#"{"status":"ok"}"#.into());
                    format!(
                        "HTTP/1.1 200 OK\r\ncontent-type: application/json\r\n\
                         content-length: {}\r\nconnection: close\r\n\r\n{body}",
                        body.len()
                    )
                } else {
                    "HTTP/1.1 404 Not Found\r\ncontent-length: 0\r\nconnection: close\r\n\r\n"
                        .to_owned()
                };
                let _ = sock.write_all(reply.as_bytes()).await;
            });
        }
    });
    Ok(local)
}

/// `ems-bus healthcheck`: `GET /healthz` on the endpoint bound to `bind` (blocking, one
/// connection; an unspecified address is checked on loopback); `Ok` when it answers 200.
pub fn probe(bind: SocketAddr, timeout: std::time::Duration) -> Result<(), ProbeError> {
    health_probe::probe(health_probe::probe_addr(bind), "/healthz", timeout)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn healthz_answers_200_and_other_paths_404() {
        let sources = Arc::new(HealthSources::default());
        let addr = spawn("127.0.0.1:0".parse().unwrap(), sources.clone())
            .await
            .unwrap();
        for (path, status) in [("/healthz", "200"), ("/other", "404")] {
            let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
            s.write_all(format!("GET {path} HTTP/1.1\r\nhost: x\r\n\r\n").as_bytes())
                .await
                .unwrap();
            let mut out = String::new();
            s.read_to_string(&mut out).await.unwrap();
            assert!(
                out.starts_with(&format!("HTTP/1.1 {status}")),
                "{path}: {out}"
            );
        }
    }

    #[tokio::test]
    async fn the_probe_passes_on_a_running_endpoint_and_fails_without_one() {
        let addr = spawn("127.0.0.1:0".parse().unwrap(), Arc::default())
            .await
            .unwrap();
        let timeout = std::time::Duration::from_secs(30);
        tokio::task::spawn_blocking(move || probe(addr, timeout))
            .await
            .unwrap()
            .unwrap();
        let closed = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let gone = closed.local_addr().unwrap();
        drop(closed);
        let e = tokio::task::spawn_blocking(move || probe(gone, timeout))
            .await
            .unwrap()
            .unwrap_err();
        assert!(matches!(e, ProbeError::Connect { .. }), "{e}");
    }

    #[tokio::test]
    async fn healthz_reports_rejected_plans_by_reason() {
        let sources = Arc::new(HealthSources::default());
        let probe = Arc::new(BusProbe::default());
        sources.register(probe.clone());
        let addr = spawn("127.0.0.1:0".parse().unwrap(), sources.clone())
            .await
            .unwrap();
        probe.count_rejected("sc_power_out_of_range");
        probe.count_rejected("sc_power_out_of_range");
        probe.count_rejected("route_changed");
        let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
        s.write_all(b"GET /healthz HTTP/1.1\r\nhost: x\r\n\r\n")
            .await
            .unwrap();
        let mut out = String::new();
        s.read_to_string(&mut out).await.unwrap();
        let body = out.split("\r\n\r\n").nth(1).unwrap();
        let v: serde_json::Value = serde_json::from_str(body).unwrap();
        assert_eq!(v["status"], "ok");
        assert_eq!(v["rejected_plans"]["sc_power_out_of_range"], 2);
        assert_eq!(v["rejected_plans"]["route_changed"], 1);
    }
}
