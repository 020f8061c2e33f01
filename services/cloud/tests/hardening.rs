//! HTTP hardening: a half-sent request cannot stretch the shutdown beyond the grace period,
//! every response has a request id and is counted (unknown paths too), a wrong content type
//! is 415, and errors repeat only a short prefix of the input.

mod common;

use std::time::{Duration, Instant};

use common::{small_config, TestServer};
use ems_cloud::Config;
use serde_json::Value;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_half_sent_request_does_not_delay_shutdown_beyond_the_grace_period() {
    let mut srv = TestServer::start(Config {
        shutdown_grace_s: 1.0,
        // Far longer than the test: only the grace period can end these connections.
        header_read_timeout_s: 600.0,
        body_timeout_s: 600.0,
        ..small_config()
    })
    .await;
    // Half a body: the headers promise 500 bytes, 9 arrive.
    let mut half_body = tokio::net::TcpStream::connect(srv.addr).await.unwrap();
    half_body
        .write_all(
            b"POST /v1/plan HTTP/1.1\r\nHost: t\r\nContent-Type: application/json\r\nContent-Length: 500\r\n\r\n{\"bus_id\"",
        )
        .await
        .unwrap();
    // Half the headers.
    let mut half_head = tokio::net::TcpStream::connect(srv.addr).await.unwrap();
    half_head
        .write_all(b"GET /healthz HTTP/1.1\r\nHost: t\r\nX-Slow: ")
        .await
        .unwrap();
    // Both connections are accepted and held by the server before shutdown starts.
    assert_eq!(srv.get("/healthz").await.0, 200);
    let t0 = Instant::now();
    srv.trigger_shutdown();
    let handle = srv.handle.take().unwrap();
    tokio::time::timeout(Duration::from_secs(60), handle)
        .await
        .expect("the server stops")
        .unwrap()
        .unwrap();
    let took = t0.elapsed();
    println!("shutdown with two half-open clients took {took:?} (grace 1 s)");
    assert!(
        took < Duration::from_secs(11),
        "shutdown took {took:?}: grace 1 s + 10 s slack"
    );
    // The server closed both connections.
    for stream in [&mut half_body, &mut half_head] {
        let mut buf = [0u8; 256];
        let n = tokio::time::timeout(Duration::from_secs(10), stream.read(&mut buf))
            .await
            .expect("the connection is closed, not left hanging")
            .unwrap_or(0);
        // Closed without an answer, or with an error answer; never a success.
        assert!(n == 0 || !String::from_utf8_lossy(&buf[..n]).contains(" 200 "));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn responses_carry_a_request_id_and_every_one_is_counted() {
    let srv = TestServer::start(small_config()).await;
    let r = srv.client.get(srv.url("/healthz")).send().await.unwrap();
    let id = r
        .headers()
        .get("x-request-id")
        .expect("x-request-id")
        .clone();
    assert!(id.len() >= 16, "{id:?}");
    let r = srv
        .client
        .get(srv.url("/healthz"))
        .header("x-request-id", "client-chosen-1")
        .send()
        .await
        .unwrap();
    assert_eq!(r.headers().get("x-request-id").unwrap(), "client-chosen-1");
    for _ in 0..3 {
        assert_eq!(srv.get("/no/such/path").await.0, 404);
    }
    let r = srv.client.delete(srv.url("/v1/plan")).send().await.unwrap();
    assert_eq!(r.status(), 405);
    let v: Value = r.json().await.unwrap();
    assert_eq!(v["error"]["code"], "method_not_allowed");
    let text = srv.metrics_text().await;
    assert!(
        text.contains(r#"ems_http_requests_total{route="unmatched",method="GET",status="404"} 3"#),
        "{text}"
    );
    assert!(
        text.contains(r#"ems_http_requests_total{route="/healthz",method="GET",status="200"} 2"#),
        "{text}"
    );
    assert!(text.contains(r#"status="405""#), "{text}");
    srv.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_route_upload_needs_json_or_csv_and_errors_echo_little() {
    let srv = TestServer::start(small_config()).await;
    let csv = "time_s,speed_mps\n0,0\n1,5\n2,0\n";
    for (ct, want) in [
        (Some("text/plain"), 415),
        (None, 415),
        (Some("application/x-www-form-urlencoded"), 415),
        (Some("text/csv; charset=utf-8"), 200),
    ] {
        let mut req = srv.client.put(srv.url("/v1/routes/csv-1")).body(csv);
        if let Some(ct) = ct {
            req = req.header("content-type", ct);
        }
        let r = req.send().await.unwrap();
        assert_eq!(r.status().as_u16(), want, "{ct:?}");
        let v: Value = r.json().await.unwrap();
        if want == 415 {
            assert_eq!(v["error"]["code"], "unsupported_media_type", "{v}");
        }
    }
    // A long route id that reaches the handler is answered with a short prefix of it.
    let long = "x".repeat(60_000);
    let r = srv
        .client
        .get(srv.url(&format!("/v1/routes/{long}")))
        .send()
        .await
        .unwrap();
    let status = r.status().as_u16();
    let v: Value = r.json().await.unwrap();
    assert_eq!(
        (status, v["error"]["code"].as_str()),
        (404, Some("unknown_route")),
        "{v}"
    );
    let message = v["error"]["message"].as_str().unwrap();
    assert!(message.len() < 300, "{} bytes of message", message.len());
    assert!(
        message.contains(&"x".repeat(64)) && !message.contains(&"x".repeat(65)),
        "{message}"
    );
    // A 1 MB one (more than any client library sends: raw bytes) is refused with a short
    // answer, never echoed.
    let mut raw = tokio::net::TcpStream::connect(srv.addr).await.unwrap();
    let request = format!(
        "GET /v1/routes/{} HTTP/1.1\r\nHost: t\r\n\r\n",
        "x".repeat(1 << 20)
    );
    // The server may answer and close before it has read everything: a failed write is fine.
    let _ = raw.write_all(request.as_bytes()).await;
    let mut answer = Vec::new();
    let _ = tokio::time::timeout(Duration::from_secs(30), raw.read_to_end(&mut answer)).await;
    let answer = String::from_utf8_lossy(&answer);
    assert!(answer.len() < 1024, "{} bytes answered", answer.len());
    assert!(!answer.contains(&"x".repeat(65)), "{answer}");
    assert!(
        answer.is_empty() || answer.starts_with("HTTP/1.1 4"),
        "{answer}"
    );
    // `..` and friends are not route ids.
    for bad in ["..", ".hidden", "a%2Fb"] {
        let r = srv
            .client
            .put(srv.url(&format!("/v1/routes/{bad}")))
            .header("content-type", "text/csv")
            .body(csv)
            .send()
            .await
            .unwrap();
        assert!(r.status().is_client_error(), "{bad}: {}", r.status());
        assert_ne!(r.status(), 200);
    }
    srv.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_and_silent_connections_are_closed_after_the_header_read_timeout() {
    let srv = TestServer::start(Config {
        header_read_timeout_s: 1.0,
        ..small_config()
    })
    .await;
    // A keep-alive connection that asked once and then says nothing more.
    let mut idle = tokio::net::TcpStream::connect(srv.addr).await.unwrap();
    idle.write_all(b"GET /healthz HTTP/1.1\r\nHost: t\r\n\r\n")
        .await
        .unwrap();
    // A connection that never sends a byte.
    let mut silent = tokio::net::TcpStream::connect(srv.addr).await.unwrap();
    let t0 = Instant::now();
    let mut answer = Vec::new();
    // The first read returns the answer; the connection stays open (keep-alive) until the
    // server closes it: read_to_end ends only then.
    // 20 s: far beyond the 1 s configured, short of hyper's own 30 s default.
    tokio::time::timeout(Duration::from_secs(20), idle.read_to_end(&mut answer))
        .await
        .expect("the idle connection is closed by the server")
        .unwrap();
    assert!(String::from_utf8_lossy(&answer).starts_with("HTTP/1.1 200"));
    let mut nothing = Vec::new();
    let _ = tokio::time::timeout(Duration::from_secs(20), silent.read_to_end(&mut nothing))
        .await
        .expect("the silent connection is closed by the server");

    println!(
        "idle connections closed after {:?} (timeout 1 s)",
        t0.elapsed()
    );
    srv.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_beyond_the_limit_wait_until_one_closes() {
    let srv = TestServer::start(Config {
        max_connections: 1,
        // Far longer than the test: only the client can end the first connection.
        header_read_timeout_s: 600.0,
        ..small_config()
    })
    .await;
    // The one permitted connection, held open without a request. The server accepts it as
    // soon as it is made (its permit is free); a short pause lets the accept loop take it.
    let holder = tokio::net::TcpStream::connect(srv.addr).await.unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    // A second connection: the kernel completes it (listen backlog), the server does not
    // serve it while the first holds the only permit.
    let mut waiting = tokio::net::TcpStream::connect(srv.addr).await.unwrap();
    waiting
        .write_all(b"GET /healthz HTTP/1.1\r\nHost: t\r\nConnection: close\r\n\r\n")
        .await
        .unwrap();
    let mut buf = Vec::new();
    let early = tokio::time::timeout(Duration::from_secs(2), waiting.read_to_end(&mut buf)).await;
    assert!(
        early.is_err() && buf.is_empty(),
        "a connection beyond max_connections was served: {:?}",
        String::from_utf8_lossy(&buf)
    );
    // The first closes: the waiting one is served.
    drop(holder);
    tokio::time::timeout(Duration::from_secs(30), waiting.read_to_end(&mut buf))
        .await
        .expect("the waiting connection is served once a permit is free")
        .unwrap();
    assert!(
        String::from_utf8_lossy(&buf).starts_with("HTTP/1.1 200"),
        "{}",
        String::from_utf8_lossy(&buf)
    );
    srv.stop().await.unwrap();
}
