//! Harness of the end-to-end tests: the cloud service (`ems-cloud`) in-process
//! on a loopback port, with a small DP grid and a constant PLF so tests are
//! fast and deterministic, that can be stopped and restarted on the same port.
//!
//! The tests themselves live in `tests/*.rs`, one scenario a file (cargo runs
//! the files one after another, so the scenarios do not compete for the CPU).

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use ems_cloud::routes::RouteSource;
use ems_cloud::{AppState, Config, ConstantPlf};
use ems_store::scratch::ScratchDatabase;
use hess_model::{DriveCycle, SyntheticCycleParams};
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

/// The PLF every test cloud predicts.
pub const PREDICTED_PLF: f64 = 0.5;

/// A small DP grid (0.5 % SOC steps, 41 power levels) so a full-trip solve takes milliseconds.
pub fn small_config() -> Config {
    Config {
        bind: SocketAddr::from(([127, 0, 0, 1], 0)),
        soc_sc_points: 111,
        control_levels: 41,
        workers: 2,
        ..Config::default()
    }
}

/// A short synthetic route of `duration_s` seconds.
pub fn short_route(seed: u64, duration_s: f64) -> DriveCycle {
    DriveCycle::synthetic(&SyntheticCycleParams {
        seed,
        duration_s,
        ..Default::default()
    })
    .expect("valid synthetic route parameters")
}

/// A running in-process cloud, on a store of its own (a SQLite file in a temporary
/// directory) that outlives restarts.
pub struct TestCloud {
    pub addr: SocketAddr,
    pub config: Config,
    _db: ScratchDatabase,
    routes: Vec<(String, DriveCycle)>,
    state: Option<Arc<AppState>>,
    shutdown: Option<oneshot::Sender<()>>,
    handle: Option<JoinHandle<anyhow::Result<()>>>,
}

impl TestCloud {
    /// Starts `config` on an ephemeral loopback port with `routes` added.
    pub async fn start(
        mut config: Config,
        routes: Vec<(String, DriveCycle)>,
    ) -> anyhow::Result<Self> {
        let db = ScratchDatabase::sqlite();
        config.database_url = db.url.clone();
        let mut cloud = Self {
            addr: config.bind,
            config,
            _db: db,
            routes,
            state: None,
            shutdown: None,
            handle: None,
        };
        cloud.listen(SocketAddr::from(([127, 0, 0, 1], 0))).await?;
        Ok(cloud)
    }

    async fn listen(&mut self, addr: SocketAddr) -> anyhow::Result<()> {
        let state = AppState::new(self.config.clone()).await?;
        state.set_predictor(Arc::new(ConstantPlf {
            plf: PREDICTED_PLF,
            name: format!("constant {PREDICTED_PLF}"),
        }));
        for (id, cycle) in &self.routes {
            state
                .routes
                .put(id, cycle.clone(), RouteSource::Api)
                .await
                .map_err(|e| anyhow::anyhow!("storing route {id}: {e}"))?;
        }
        let listener = tokio::net::TcpListener::bind(addr).await?;
        self.addr = listener.local_addr()?;
        let (tx, rx) = oneshot::channel::<()>();
        self.handle = Some(tokio::spawn(ems_cloud::serve_state(
            state.clone(),
            listener,
            async move {
                let _ = rx.await;
            },
        )));
        self.state = Some(state);
        self.shutdown = Some(tx);
        Ok(())
    }

    /// `http://127.0.0.1:PORT`.
    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// The running service's state (its store, metrics, catalogues); `None` when stopped.
    pub fn state(&self) -> Option<Arc<AppState>> {
        self.state.clone()
    }

    /// Graceful stop (in-flight plans finish); waits at most 10 s for it.
    pub async fn stop(&mut self) -> anyhow::Result<()> {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        if let Some(h) = self.handle.take() {
            tokio::time::timeout(Duration::from_secs(10), h)
                .await??
                .map_err(|e| anyhow::anyhow!("{e:#}"))?;
        }
        self.state = None;
        Ok(())
    }

    /// A fresh service (empty caches, as after a process restart) on the same port and store.
    pub async fn restart(&mut self) -> anyhow::Result<()> {
        self.stop().await?;
        let addr = self.addr;
        // The port was just released; binding again may need a moment.
        let mut last = None;
        for _ in 0..50 {
            match self.listen(addr).await {
                Ok(()) => return Ok(()),
                Err(e) => last = Some(e),
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        Err(last.unwrap_or_else(|| anyhow::anyhow!("could not rebind {addr}")))
    }
}
