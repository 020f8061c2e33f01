//! Nothing acknowledged is lost: the `ems-cloud` binary, killed with SIGKILL during a burst
//! of 1 000 concurrent route and trip-report writes, restarted on the same database, holds
//! every write it acknowledged — and answers plans for its stored routes. Once on SQLite,
//! once on PostgreSQL (`EMS_TEST_DATABASE_URL`, ignored without it).
//!
//! The kill is triggered by the acknowledgement that reaches a count (not by a timer), so
//! the test is the same on a loaded machine; every wait has a generous bound.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ems_store::scratch::ScratchDatabase;
use serde_json::{json, Value};

const ADMIN: &str = "durability-admin";
const FLEET: &str = "durability-fleet";
const WRITES: usize = 1000;
/// The acknowledgement that triggers the kill.
const KILL_AT: usize = 300;
const BUSES: usize = 50;

/// A running `ems-cloud` process.
struct Cloud {
    child: Child,
    addr: SocketAddr,
}

impl Cloud {
    /// Starts the binary on `url` (a small DP grid, the instant average PLF model) and waits
    /// until it is ready.
    async fn start(url: &str, dir: &std::path::Path) -> Self {
        std::fs::write(dir.join("admin"), ADMIN).unwrap();
        std::fs::write(dir.join("fleet"), FLEET).unwrap();
        let mut child = Command::new(env!("CARGO_BIN_EXE_ems-cloud"))
            .args(["--bind", "127.0.0.1:0", "--database-url", url])
            .args([
                "--plf-kind",
                "average",
                "--soc-sc-points",
                "111",
                "--control-levels",
                "41",
            ])
            .args(["--workers", "1", "--log-format", "json"])
            .arg("--admin-token-file")
            .arg(dir.join("admin"))
            .arg("--fleet-token-file")
            .arg(dir.join("fleet"))
            .current_dir(dir)
            // The binary reads EMS_* settings: none of the test environment's may leak in.
            .env_remove("EMS_DATA_DIR")
            .env_remove("EMS_DATABASE_URL")
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("ems-cloud starts");
        let stderr = child.stderr.take().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        // Reads the log until the process ends (so its pipe never fills), reporting the
        // listening address.
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if let Ok(v) = serde_json::from_str::<Value>(&line) {
                    if v["fields"]["message"] == "ems-cloud listening" {
                        let _ =
                            tx.send(v["fields"]["addr"].as_str().unwrap_or_default().to_owned());
                    }
                }
            }
        });
        let addr: SocketAddr = rx
            .recv_timeout(Duration::from_secs(120))
            .expect("ems-cloud logs its address")
            .parse()
            .unwrap();
        let cloud = Self { child, addr };
        #[allow(deprecated)]
        let _ = rustls::crypto::ring::default_provider().install_default();
        let client = reqwest::Client::new();
        let t0 = Instant::now();
        loop {
            let ready = client
                .get(cloud.url("/readyz"))
                .send()
                .await
                .map(|r| r.status() == 200)
                .unwrap_or(false);
            if ready {
                break;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(120),
                "ems-cloud never became ready"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        cloud
    }

    fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }
}

impl Drop for Cloud {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// What the service acknowledged.
#[derive(Debug, Clone)]
enum Ack {
    Route {
        id: String,
        version: u64,
        top_speed: f64,
    },
    Trip {
        bus: String,
        trip: String,
    },
}

fn route_body(i: usize) -> (String, Value, f64) {
    let top = 5.0 + (i % 40) as f64 * 0.25;
    let speeds: Vec<f64> = (0..120)
        .map(|k| top * (std::f64::consts::PI * k as f64 / 119.0).sin().abs())
        .collect();
    // What a reader finds: the highest sample (not `top`, which no integer k reaches).
    let highest = speeds.iter().copied().fold(0.0, f64::max);
    (format!("r-{i}"), json!({ "speed_mps": speeds }), highest)
}

fn trip_body(i: usize) -> (String, String, Value) {
    let bus = format!("bus-{}", i % BUSES);
    let trip = format!("trip-{i}");
    let v = json!({
        "bus_id": bus, "trip_id": trip, "route_id": "synthetic-1",
        "trip_start": "2014-11-03T08:00:00+08:00", "from_s": 0.0, "to_s": 1314.0,
        "cost": {"aging_usd": 1.0, "electric_usd": 0.5, "penalty_usd": 0.0},
        "settled_usd": 1.5 + i as f64 * 1e-3, "fallback_s": 2.0,
        "rejected_plans": {"stale": 1}, "observed_plf": 0.4
    });
    (bus, trip, v)
}

async fn kill_during_a_burst_of_writes_loses_no_acknowledged_one(url: &str) {
    // reqwest's features unify with ems-bus's (`rustls-no-provider`) in a workspace build:
    // a process-wide crypto provider must be installed before a client is built.
    #[allow(deprecated)]
    let _ = rustls::crypto::ring::default_provider().install_default();
    let dir = tempfile::tempdir().unwrap();
    let mut cloud = Cloud::start(url, dir.path()).await;
    let client = reqwest::Client::builder()
        .pool_max_idle_per_host(WRITES)
        .timeout(Duration::from_secs(120))
        .build()
        .unwrap();
    let acks = Arc::new(Mutex::new(Vec::<Ack>::new()));
    let count = Arc::new(AtomicUsize::new(0));
    let kill = Arc::new(tokio::sync::Notify::new());
    let mut writes = tokio::task::JoinSet::new();
    for i in 0..WRITES {
        let (client, acks, count, kill) =
            (client.clone(), acks.clone(), count.clone(), kill.clone());
        let base = cloud.url("");
        writes.spawn(async move {
            let (req, ack) = if i % 2 == 0 {
                let (id, body, top) = route_body(i);
                let req = client
                    .put(format!("{base}/v1/routes/{id}"))
                    .bearer_auth(ADMIN)
                    .json(&body);
                (
                    req,
                    Ack::Route {
                        id,
                        version: 0,
                        top_speed: top,
                    },
                )
            } else {
                let (bus, trip, body) = trip_body(i);
                let req = client
                    .post(format!("{base}/v1/trips"))
                    .bearer_auth(FLEET)
                    .json(&body);
                (req, Ack::Trip { bus, trip })
            };
            let Ok(resp) = req.send().await else { return };
            if !resp.status().is_success() {
                return;
            }
            // Acknowledged only once the whole answer arrived.
            let Ok(v) = resp.json::<Value>().await else {
                return;
            };
            let ack = match ack {
                Ack::Route { id, top_speed, .. } => Ack::Route {
                    id,
                    version: v["version"].as_u64().unwrap_or(0),
                    top_speed,
                },
                a => a,
            };
            acks.lock().unwrap().push(ack);
            if count.fetch_add(1, Ordering::SeqCst) + 1 == KILL_AT {
                kill.notify_one();
            }
        });
    }
    tokio::time::timeout(Duration::from_secs(300), kill.notified())
        .await
        .expect("the burst reached the kill point");
    cloud.child.kill().unwrap(); // SIGKILL
    cloud.child.wait().unwrap();
    while writes.join_next().await.is_some() {}
    let acked = acks.lock().unwrap().clone();
    println!(
        "{} of {WRITES} writes acknowledged before the kill",
        acked.len()
    );
    assert!(acked.len() >= KILL_AT);
    assert!(
        acked.len() < WRITES,
        "the kill came after the burst: nothing was in flight"
    );

    let cloud = Cloud::start(url, dir.path()).await;
    let mut trips_by_bus = std::collections::HashMap::<String, Vec<String>>::new();
    for bus in 0..BUSES {
        let bus = format!("bus-{bus}");
        let v: Value = client
            .get(cloud.url(&format!("/v1/trips?bus_id={bus}&limit=1000")))
            .bearer_auth(ADMIN)
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        let ids = v["trips"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| t["report"]["trip_id"].as_str().unwrap().to_owned())
            .collect();
        trips_by_bus.insert(bus, ids);
    }
    let mut lost = Vec::new();
    let mut a_route = None;
    for ack in &acked {
        match ack {
            Ack::Route {
                id,
                version,
                top_speed,
            } => {
                let r = client
                    .get(cloud.url(&format!("/v1/routes/{id}")))
                    .bearer_auth(FLEET)
                    .send()
                    .await
                    .unwrap();
                let status = r.status();
                let ok = status == 200 && {
                    let v: Value = r.json().await.unwrap();
                    let top = v["speed_mps"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .filter_map(Value::as_f64)
                        .fold(0.0, f64::max);
                    v["summary"]["version"].as_u64() == Some(*version)
                        && (top - top_speed).abs() < 1e-9
                };
                if ok {
                    a_route = Some(id.clone());
                } else {
                    lost.push(format!("route {id} v{version} ({status})"));
                }
            }
            Ack::Trip { bus, trip } => {
                if !trips_by_bus.get(bus).is_some_and(|ids| ids.contains(trip)) {
                    lost.push(format!("trip {bus}/{trip}"));
                }
            }
        }
    }
    assert!(lost.is_empty(), "acknowledged but lost: {lost:?}");
    // The restarted service plans on a route it only knows from the store.
    let route = a_route.expect("a route was acknowledged");
    let mut plan = json!({
        "bus_id": "bus-after", "route_id": route, "trip_start": "2014-11-03T08:00:00+08:00",
        "position_s": 10.0, "soc_bat": 0.6, "soc_sc": 0.8, "soh": 1.0
    });
    plan["route_id"] = json!(route);
    let r = client
        .post(cloud.url("/v1/plan"))
        .bearer_auth(FLEET)
        .json(&plan)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let v: Value = r.json().await.unwrap();
    assert_eq!(v["route_version"], 1, "{v}");
    assert!(v["model_version"].as_u64().unwrap() >= 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sqlite_kill_9_during_writes_loses_no_acknowledged_write() {
    let db = ScratchDatabase::sqlite();
    kill_during_a_burst_of_writes_loses_no_acknowledged_one(&db.url).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs EMS_TEST_DATABASE_URL"]
async fn postgres_kill_9_during_writes_loses_no_acknowledged_write() {
    let db = ScratchDatabase::postgres().await;
    kill_during_a_burst_of_writes_loses_no_acknowledged_one(&db.url).await;
}
