//! `ems-cloud` binary: parse the configuration, set up logging, listen, serve until
//! SIGTERM/SIGINT (bounded by `--shutdown-grace-s`). `ems-cloud healthcheck` instead checks a
//! running service on this host (the container health check; see `healthcheck`).

mod healthcheck;

use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;

fn main() -> anyhow::Result<ExitCode> {
    if std::env::args_os()
        .nth(1)
        .is_some_and(|a| a == "healthcheck")
    {
        let check = healthcheck::HealthcheckArgs::parse_from(std::env::args_os().skip(1));
        return Ok(match check.run() {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("unhealthy: {e}");
                ExitCode::FAILURE
            }
        });
    }
    serve()?;
    Ok(ExitCode::SUCCESS)
}

#[tokio::main]
async fn serve() -> anyhow::Result<()> {
    let config = ems_cloud::Args::parse().resolve()?;
    let _telemetry =
        ems_cloud::telemetry::init(config.log_format, config.otlp_endpoint.as_deref())?;
    let listener = tokio::net::TcpListener::bind(config.bind)
        .await
        .with_context(|| format!("binding {}", config.bind))?;
    ems_cloud::serve(config, listener, ems_cloud::shutdown_signal()).await
}
