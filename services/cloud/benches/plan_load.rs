//! Measurements, not assertions on time: the latency of a cached plan and the
//! plans/s the service sustains with the default DP grid (551 × 201), client and
//! server in one process on this machine. Run with
//! `cargo bench -p ems-cloud --bench plan_load` (prints the figures).

#[path = "../tests/common/mod.rs"]
mod common;

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::{plan_request, TestServer};
use ems_cloud::{Config, PlanningMode};

fn default_grid() -> Config {
    Config {
        bind: "127.0.0.1:0".parse().unwrap(),
        ..Config::default()
    }
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

async fn cached_plan_latency_with_the_default_grid() {
    let srv = TestServer::start(default_grid()).await;
    let t0 = Instant::now();
    let (status, _, first) = srv.post("/v1/plan", &plan_request("warm", 0.0, 0.8)).await;
    assert_eq!(status, 200, "{first}");
    println!(
        "first plan (full-trip solve 551x201, {} steps): {:.1} ms, solve {:.1} ms",
        first["solver"]["horizon_steps"],
        t0.elapsed().as_secs_f64() * 1e3,
        first["solver"]["solve_ms"].as_f64().unwrap()
    );
    let (mut wall, mut rollout) = (Vec::new(), Vec::new());
    for i in 0..200 {
        let req = plan_request(
            &format!("bus-{i}"),
            (i * 6 % 1300) as f64,
            0.6 + 0.3 * ((i % 10) as f64 / 10.0),
        );
        let t = Instant::now();
        let (status, _, v) = srv.post("/v1/plan", &req).await;
        wall.push(t.elapsed().as_secs_f64() * 1e3);
        assert_eq!(status, 200);
        assert_eq!(v["solver"]["table_reused"], true);
        rollout.push(v["solver"]["rollout_ms"].as_f64().unwrap());
    }
    wall.sort_by(f64::total_cmp);
    rollout.sort_by(f64::total_cmp);
    println!(
        "cached plan, 200 sequential (HTTP round trip incl. JSON): p50 {:.2} ms, p95 {:.2} ms, max {:.2} ms; roll-out alone p50 {:.2} ms",
        percentile(&wall, 0.5),
        percentile(&wall, 0.95),
        percentile(&wall, 1.0),
        percentile(&rollout, 0.5)
    );
    srv.stop().await.unwrap();
}

/// Drives `clients` concurrent buses for `secs`; returns (plans, plans/s, p50 ms, p99 ms).
async fn load(srv: &Arc<TestServer>, clients: usize, secs: f64) -> (usize, f64, f64, f64) {
    let done = Arc::new(AtomicUsize::new(0));
    let deadline = Instant::now() + Duration::from_secs_f64(secs);
    let t0 = Instant::now();
    let mut tasks = Vec::new();
    for c in 0..clients {
        let (srv, done) = (srv.clone(), done.clone());
        tasks.push(tokio::spawn(async move {
            let mut lat = Vec::new();
            let mut i = 0usize;
            // Bounded in count and time.
            while Instant::now() < deadline && i < 100_000 {
                let req = plan_request(
                    &format!("bus-{c}"),
                    ((c * 37 + i * 60) % 1300) as f64,
                    0.6 + 0.03 * (i % 10) as f64,
                );
                let t = Instant::now();
                let (status, _, _) = srv.post("/v1/plan", &req).await;
                assert!(status == 200 || status == 503, "status {status}");
                if status == 200 {
                    lat.push(t.elapsed().as_secs_f64() * 1e3);
                    done.fetch_add(1, Ordering::Relaxed);
                }
                i += 1;
            }
            lat
        }));
    }
    let mut lat = Vec::new();
    for t in tasks {
        lat.extend(t.await.unwrap());
    }
    let n = done.load(Ordering::Relaxed);
    lat.sort_by(f64::total_cmp);
    (
        n,
        n as f64 / t0.elapsed().as_secs_f64(),
        percentile(&lat, 0.5),
        percentile(&lat, 0.99),
    )
}

async fn load_shared_mode_plans_per_second() {
    let srv = Arc::new(TestServer::start(default_grid()).await);
    assert_eq!(
        srv.post("/v1/plan", &plan_request("warm", 0.0, 0.8))
            .await
            .0,
        200
    );
    for clients in [8, 32] {
        let (n, rate, p50, p99) = load(&srv, clients, 5.0).await;
        println!("shared, {clients} clients, 5 s: {n} plans, {rate:.0} plans/s, p50 {p50:.2} ms, p99 {p99:.2} ms");
    }
}

async fn load_receding_mode_plans_per_second() {
    let srv = Arc::new(
        TestServer::start(Config {
            planning: PlanningMode::Receding,
            queue_bound: 64,
            ..default_grid()
        })
        .await,
    );
    let (n, rate, p50, p99) = load(&srv, 8, 5.0).await;
    println!(
        "receding, 8 clients, 5 s: {n} plans, {rate:.1} plans/s, p50 {p50:.1} ms, p99 {p99:.1} ms"
    );
}

/// Receding mode beyond its capacity with a client deadline: every accepted plan should
/// come within the deadline, and the refusals at once.
async fn receding_mode_over_capacity_with_a_deadline() {
    const DEADLINE_MS: u64 = 1000;
    let srv = Arc::new(
        TestServer::start(Config {
            planning: PlanningMode::Receding,
            ..default_grid()
        })
        .await,
    );
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut tasks = Vec::new();
    for c in 0..32usize {
        let srv = srv.clone();
        tasks.push(tokio::spawn(async move {
            let (mut ok, mut refused) = (Vec::new(), Vec::new());
            let mut i = 0usize;
            while Instant::now() < deadline && i < 100_000 {
                let req = plan_request(&format!("bus-{c}"), ((c * 37 + i * 60) % 1300) as f64, 0.7);
                let t = Instant::now();
                let (status, _, _) = srv
                    .post_with_deadline("/v1/plan", &req, &DEADLINE_MS.to_string())
                    .await;
                let ms = t.elapsed().as_secs_f64() * 1e3;
                match status {
                    200 => ok.push(ms),
                    503 => {
                        refused.push(ms);
                        // A bus would wait Retry-After; a short pause keeps the pressure on.
                        tokio::time::sleep(Duration::from_millis(20)).await;
                    }
                    other => panic!("status {other}"),
                }
                i += 1;
            }
            (ok, refused)
        }));
    }
    let (mut ok, mut refused) = (Vec::new(), Vec::new());
    for t in tasks {
        let (o, r) = t.await.unwrap();
        ok.extend(o);
        refused.extend(r);
    }
    ok.sort_by(f64::total_cmp);
    refused.sort_by(f64::total_cmp);
    let late = ok.iter().filter(|&&ms| ms > DEADLINE_MS as f64).count();
    println!(
        "receding, 32 clients, deadline {DEADLINE_MS} ms, 5 s: {} accepted (p50 {:.0} ms, p99 {:.0} ms, max {:.0} ms, {late} past the deadline); {} refused (p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms)",
        ok.len(),
        percentile(&ok, 0.5),
        percentile(&ok, 0.99),
        percentile(&ok, 1.0),
        refused.len(),
        percentile(&refused, 0.5),
        percentile(&refused, 0.99),
        percentile(&refused, 1.0),
    );
}

fn main() {
    // `cargo bench` passes `--bench`; nothing else is accepted.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("tokio runtime");
    rt.block_on(async {
        cached_plan_latency_with_the_default_grid().await;
        load_shared_mode_plans_per_second().await;
        load_receding_mode_plans_per_second().await;
        receding_mode_over_capacity_with_a_deadline().await;
    });
}
