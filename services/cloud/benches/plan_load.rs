//! Measurements, not assertions on time: the latency of a cached plan and the
//! plans/s the service sustains with the default DP grid (551 × 201), client and
//! server in one process on this machine. Run with
//! `cargo bench -p ems-cloud --bench plan_load` (prints the figures; `-- receding-over
//! shared-over` runs only those scenarios, see `main`).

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

/// What an open-loop run over capacity saw.
struct OverCapacity {
    accepted_ms: Vec<f64>,
    refused_ms: Vec<f64>,
    /// 503s without a `Retry-After` header.
    without_retry_after: usize,
    /// Admitted, then not answered by their deadline: dropped in the queue (a 503 after
    /// the wait, receding) or timed out waiting for the solve (504).
    dropped_late: usize,
    wall_s: f64,
    /// The service's own count of refusals, and of those answered within 5 ms of the
    /// parsed request (`ems_plan_refusal_seconds`).
    server_refusals: (u64, u64),
}

/// The count and the ≤ 5 ms bucket of `ems_plan_refusal_seconds`.
fn server_refusals(metrics: &str) -> (u64, u64) {
    let value = |prefix: &str| {
        metrics
            .lines()
            .find(|l| l.starts_with(prefix))
            .and_then(|l| l.rsplit(' ').next())
            .and_then(|v| v.parse::<f64>().ok())
            .map_or(0, |v| v as u64)
    };
    (
        value("ems_plan_refusal_seconds_count"),
        value("ems_plan_refusal_seconds_bucket{le=\"0.005\"}"),
    )
}

const OVER_DEADLINE_MS: u64 = 1000;

/// Sends `arrivals` requests at `offered` per second, open loop (an arrival does not wait for
/// earlier answers, as a fleet's buses do not), each with the deadline header.
async fn open_loop(
    srv: &Arc<TestServer>,
    arrivals: usize,
    offered: f64,
    request: impl Fn(usize) -> serde_json::Value,
) -> OverCapacity {
    let before = server_refusals(&srv.metrics_text().await);
    let t0 = Instant::now();
    let mut tasks = Vec::new();
    for n in 0..arrivals {
        tokio::time::sleep_until((t0 + Duration::from_secs_f64(n as f64 / offered)).into()).await;
        let (srv, req) = (srv.clone(), request(n));
        tasks.push(tokio::spawn(async move {
            let t = Instant::now();
            let (status, headers, body) = srv
                .post_with_deadline("/v1/plan", &req, &OVER_DEADLINE_MS.to_string())
                .await;
            // A 503 after waiting in the queue is a late drop, not a refusal at once.
            let late = status == 504
                || (status == 503 && body.to_string().contains("before a DP worker was free"));
            (
                status,
                late,
                t.elapsed().as_secs_f64() * 1e3,
                headers.contains_key("retry-after"),
            )
        }));
    }
    let mut out = OverCapacity {
        accepted_ms: Vec::new(),
        refused_ms: Vec::new(),
        without_retry_after: 0,
        dropped_late: 0,
        wall_s: 0.0,
        server_refusals: (0, 0),
    };
    for t in tasks {
        let (status, late, ms, retry_after) = t.await.unwrap();
        match status {
            _ if late => out.dropped_late += 1,
            200 => out.accepted_ms.push(ms),
            503 => {
                out.refused_ms.push(ms);
                out.without_retry_after += usize::from(!retry_after);
            }
            other => panic!("status {other}"),
        }
    }
    out.wall_s = t0.elapsed().as_secs_f64();
    let after = server_refusals(&srv.metrics_text().await);
    out.server_refusals = (after.0 - before.0, after.1 - before.1);

    out.accepted_ms.sort_by(f64::total_cmp);
    out.refused_ms.sort_by(f64::total_cmp);
    out
}

impl OverCapacity {
    fn print(&self, what: &str, capacity: f64, offered: f64) {
        let (ok, refused) = (&self.accepted_ms, &self.refused_ms);
        let late = ok
            .iter()
            .filter(|&&ms| ms > OVER_DEADLINE_MS as f64)
            .count();
        println!(
            "{what}: capacity {capacity:.1} plans/s (a solve each, saturated closed loop), offered {offered:.1}/s open loop, deadline {OVER_DEADLINE_MS} ms, {} requests in {:.1} s: {} accepted (p50 {:.0} ms, p99 {:.0} ms, max {:.0} ms, {late} past the deadline, {} late in the queue); {} refused (as the client saw them: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms, {} over 5 ms, {} without Retry-After; the service answered {} of its {} refusals within 5 ms)",
            ok.len() + refused.len() + self.dropped_late,
            self.wall_s,
            ok.len(),
            percentile(ok, 0.5),
            percentile(ok, 0.99),
            percentile(ok, 1.0),
            self.dropped_late,
            refused.len(),
            percentile(refused, 0.5),
            percentile(refused, 0.99),
            percentile(refused, 1.0),
            refused.iter().filter(|&&ms| ms > 5.0).count(),
            self.without_retry_after,
            self.server_refusals.1,
            self.server_refusals.0,
        );
    }
}

/// The service's capacity for requests that each need a solve, plans/s: a closed loop of
/// four clients (twice the workers) for 3 s, each request from `request(n)` with `n` from
/// `first`. Returns the capacity and the next unused `n`. (Solves side by side are slower
/// than one alone — they share the cores with the HTTP work and each other's memory
/// traffic — so the capacity is measured at saturation, not from one solve's time.)
async fn saturated_capacity(
    srv: &Arc<TestServer>,
    first: usize,
    request: impl Fn(usize) -> serde_json::Value + Send + Sync + 'static,
) -> (f64, usize) {
    let next = Arc::new(AtomicUsize::new(first));
    let request = Arc::new(request);
    let t0 = Instant::now();
    let stop = t0 + Duration::from_secs(3);
    let mut tasks = Vec::new();
    for _ in 0..4 {
        let (srv, next, request) = (srv.clone(), next.clone(), request.clone());
        tasks.push(tokio::spawn(async move {
            let mut done = 0usize;
            while Instant::now() < stop {
                let n = next.fetch_add(1, Ordering::Relaxed);
                let (status, _, v) = srv.post("/v1/plan", &request(n)).await;
                match status {
                    200 => done += 1,
                    // Before the first solve is measured only one that starts at once is
                    // admitted: wait a little for a worker.
                    503 => tokio::time::sleep(Duration::from_millis(5)).await,
                    _ => panic!("{v}"),
                }
            }
            done
        }));
    }
    let mut done = 0;
    for t in tasks {
        done += t.await.unwrap();
    }
    (
        done as f64 / t0.elapsed().as_secs_f64(),
        next.load(Ordering::Relaxed),
    )
}

/// Receding mode (a DP per request) at twice its capacity, open loop, with the bus's
/// deadline: every accepted plan should come within the deadline, the rest at once.
async fn receding_mode_over_capacity_with_a_deadline() {
    let srv = Arc::new(
        TestServer::start(Config {
            planning: PlanningMode::Receding,
            ..default_grid()
        })
        .await,
    );
    // Positions whose horizon is the full 1200 s, so every solve costs the same.
    let request = |n: usize| plan_request(&format!("bus-{n}"), ((n * 7) % 100) as f64, 0.7);
    let (capacity, next) = saturated_capacity(&srv, 0, request).await;
    let offered = 2.0 * capacity;
    let run = open_loop(&srv, (offered * 5.0) as usize, offered, |n| {
        request(next + n)
    })
    .await;
    run.print("receding at 2x", capacity, offered);
}

/// Shared mode beyond its capacity. A cached plan needs no solve, so shared mode's limit is
/// where every request needs a *new* table: a cold start over many routes (128 here: a restart, a
/// timetable change, a new model). Each request here asks for a condition nobody has asked
/// for — a fresh (route, SOC_sc target) pair, so there is no neighbouring table to answer
/// from — at twice the rate the pool can solve them, open loop. Every accepted plan should
/// come within the deadline, the rest at once.
async fn shared_mode_cold_routes_over_capacity() {
    const ROUTES: usize = 128;
    const TARGETS: usize = 8;
    let dir = tempfile::tempdir().expect("temporary routes dir");
    let cycle = hess_model::DriveCycle::synthetic(&hess_model::SyntheticCycleParams::default())
        .expect("the default synthetic cycle");
    let mut csv = String::from("time_s,speed_mps,grade_rad\n");
    for (k, (v, g)) in cycle.speed_mps().iter().zip(cycle.grade_rad()).enumerate() {
        csv.push_str(&format!("{k},{v},{g}\n"));
    }
    for r in 0..ROUTES {
        std::fs::write(dir.path().join(format!("cold-{r}.csv")), &csv).expect("route file");
    }
    let srv = Arc::new(
        TestServer::start(Config {
            routes_dir: Some(dir.path().to_path_buf()),
            ..default_grid()
        })
        .await,
    );
    let request = |k: usize| {
        let mut req = plan_request(&format!("bus-{k}"), 0.0, 0.8);
        req["route_id"] = format!("cold-{}", k % ROUTES).into();
        // Target bucket centres (0.05 wide above 0.6): one table each.
        req["soc_sc_target"] = (0.625 + 0.05 * (k / ROUTES % TARGETS) as f64).into();
        req
    };
    let (capacity, next) = saturated_capacity(&srv, 0, request).await;
    let offered = 2.0 * capacity;
    let arrivals = ((offered * 5.0) as usize).min(ROUTES * TARGETS - next);
    let run = open_loop(&srv, arrivals, offered, |n| request(next + n)).await;
    run.print("shared at 2x, cold routes", capacity, offered);
}

fn main() {
    // `cargo bench` passes `--bench`; any other argument names the scenarios to run
    // (`cached`, `shared`, `receding`, `receding-over`, `shared-over`), default all.
    let only: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let run = |name: &str| only.is_empty() || only.iter().any(|o| o == name);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("tokio runtime");
    rt.block_on(async {
        if run("cached") {
            cached_plan_latency_with_the_default_grid().await;
        }
        if run("shared") {
            load_shared_mode_plans_per_second().await;
        }
        if run("receding") {
            load_receding_mode_plans_per_second().await;
        }
        if run("receding-over") {
            receding_mode_over_capacity_with_a_deadline().await;
        }
        if run("shared-over") {
            shared_mode_cold_routes_over_capacity().await;
        }
    });
}
