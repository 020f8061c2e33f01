//! `ems-cloud` binary: parse the configuration, set up logging, listen, serve until
//! SIGTERM/SIGINT (bounded by `--shutdown-grace-s`).

use anyhow::Context;
use clap::Parser;

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let config = ems_cloud::Args::parse().resolve()?;
    let _telemetry =
        ems_cloud::telemetry::init(config.log_format, config.otlp_endpoint.as_deref())?;
    let listener = tokio::net::TcpListener::bind(config.bind)
        .await
        .with_context(|| format!("binding {}", config.bind))?;
    ems_cloud::serve(config, listener, ems_cloud::shutdown_signal()).await
}
