//! Test harness: the service in-process on an ephemeral loopback port.

#![allow(dead_code)]

use std::net::SocketAddr;
use std::sync::Arc;

use ems_cloud::{AppState, Config, ConstantPlf};
use ems_store::scratch::ScratchDatabase;
use serde_json::{json, Value};
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

/// A running service and a client for it.
pub struct TestServer {
    pub addr: SocketAddr,
    pub client: reqwest::Client,
    pub state: Arc<AppState>,
    shutdown: Option<oneshot::Sender<()>>,
    pub handle: Option<JoinHandle<anyhow::Result<()>>>,
    /// The store's database (a SQLite file in a temporary directory unless the config names one).
    pub db: Option<ScratchDatabase>,
}

/// A small DP grid so that a full-trip solve takes milliseconds.
pub fn small_config() -> Config {
    Config {
        bind: "127.0.0.1:0".parse().unwrap(),
        soc_sc_points: 111,
        control_levels: 41,
        workers: 2,
        ..Config::default()
    }
}

impl TestServer {
    /// Starts `config` with a constant PLF of 0.5 (ready at once).
    pub async fn start(config: Config) -> Self {
        Self::start_with(config, true).await
    }

    /// Starts `config`; with `ready` false no PLF model is installed. Unless the config names
    /// a database, the store is a fresh SQLite file.
    pub async fn start_with(mut config: Config, ready: bool) -> Self {
        let db = (config.database_url == ems_store::DEFAULT_DATABASE_URL).then(|| {
            let db = ScratchDatabase::sqlite();
            config.database_url = db.url.clone();
            db
        });
        let state = AppState::new(config).await.expect("valid test config");
        if ready {
            state.set_predictor(Arc::new(ConstantPlf {
                plf: 0.5,
                name: "constant 0.5".into(),
            }));
        }
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (tx, rx) = oneshot::channel::<()>();
        let handle = tokio::spawn(ems_cloud::serve_state(
            state.clone(),
            listener,
            async move {
                let _ = rx.await;
            },
        ));
        Self {
            addr,
            client: test_client(),
            state,
            shutdown: Some(tx),
            handle: Some(handle),
            db,
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("http://{}{}", self.addr, path)
    }

    /// POSTs JSON; returns status, headers and the JSON body.
    pub async fn post(&self, path: &str, body: &Value) -> (u16, reqwest::header::HeaderMap, Value) {
        let r = self
            .client
            .post(self.url(path))
            .json(body)
            .send()
            .await
            .unwrap();
        let status = r.status().as_u16();
        let headers = r.headers().clone();
        let v = r.json::<Value>().await.unwrap_or(Value::Null);
        (status, headers, v)
    }

    /// `post` with the client's deadline header.
    pub async fn post_with_deadline(
        &self,
        path: &str,
        body: &Value,
        deadline: &str,
    ) -> (u16, reqwest::header::HeaderMap, Value) {
        let r = self
            .client
            .post(self.url(path))
            .header(ems_api::DEADLINE_HEADER, deadline)
            .json(body)
            .send()
            .await
            .unwrap();
        let status = r.status().as_u16();
        let headers = r.headers().clone();
        let v = r.json::<Value>().await.unwrap_or(Value::Null);
        (status, headers, v)
    }

    pub async fn get(&self, path: &str) -> (u16, Value) {
        let r = self.client.get(self.url(path)).send().await.unwrap();
        let status = r.status().as_u16();
        (status, r.json::<Value>().await.unwrap_or(Value::Null))
    }

    pub async fn metrics_text(&self) -> String {
        self.client
            .get(self.url("/metrics"))
            .send()
            .await
            .unwrap()
            .text()
            .await
            .unwrap()
    }

    /// Asks for graceful shutdown and waits for the server to return.
    pub async fn stop(mut self) -> anyhow::Result<()> {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        self.handle.take().unwrap().await.unwrap()
    }

    pub fn trigger_shutdown(&mut self) {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
    }
}

/// A valid plan request on the default route.
pub fn plan_request(bus: &str, position_s: f64, soc_sc: f64) -> Value {
    json!({
        "bus_id": bus,
        "route_id": "synthetic-1",
        "trip_start": "2014-11-03T08:00:00+08:00",
        "position_s": position_s,
        "soc_bat": 0.6,
        "soc_sc": soc_sc,
        "soh": 0.9
    })
}

/// A plain HTTP client for the tests. When the whole workspace is built, cargo
/// unifies reqwest's features with `ems-bus`'s (`rustls-no-provider`), and
/// reqwest then needs a process-wide rustls crypto provider before it can build
/// a client; install the same one the bus installs (a no-op if one is set).
pub fn test_client() -> reqwest::Client {
    #[allow(deprecated)]
    let _ = rustls::crypto::ring::default_provider().install_default();
    reqwest::Client::new()
}

/// A gate the DP workers wait at before every solve (installed as the planner's solve hook):
/// a test holds solves there and releases them when it has checked what happens meanwhile —
/// logical ordering instead of sleeps and timing margins.
pub struct SolveGate {
    open: std::sync::Mutex<bool>,
    changed: std::sync::Condvar,
}

impl SolveGate {
    /// A closed gate, installed on `srv`'s planner.
    pub fn install_closed(srv: &TestServer) -> Arc<Self> {
        let gate = Arc::new(Self {
            open: std::sync::Mutex::new(false),
            changed: std::sync::Condvar::new(),
        });
        let g = gate.clone();
        srv.state
            .planner
            .set_solve_hook(Some(Arc::new(move || g.pass())));
        gate
    }

    fn pass(&self) {
        let mut open = self.open.lock().unwrap();
        while !*open {
            open = self.changed.wait(open).unwrap();
        }
    }

    /// Lets every held and later solve through.
    pub fn open(&self) {
        *self.open.lock().unwrap() = true;
        self.changed.notify_all();
    }

    /// Holds the solves that start from now on.
    pub fn close(&self) {
        *self.open.lock().unwrap() = false;
    }
}

/// Polls `cond` every 10 ms for up to 30 s (a generous bound for a loaded machine); panics
/// with `what` if it never holds.
pub async fn wait_until(what: &str, mut cond: impl FnMut() -> bool) {
    for _ in 0..3000 {
        if cond() {
            return;
        }
        tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    }
    panic!("{what} never happened");
}
