//! `ems-cloud healthcheck`: the container health check, done by the binary itself so the
//! runtime image needs no curl (nor a shell). One `GET` over plain TCP to the service on this
//! host; healthy means `200`.
//!
//! The address comes from `EMS_BIND` (the container's own configuration), with an unspecified
//! address (`0.0.0.0`, `[::]`) checked on loopback.

use std::net::SocketAddr;
use std::time::Duration;

use health_probe::{probe, probe_addr, ProbeError};

/// `ems-cloud healthcheck`.
#[derive(Debug, Clone, clap::Parser)]
#[command(
    name = "ems-cloud healthcheck",
    about = "Checks the service on this host: exit 0 when GET PATH answers 200, else 1 (a container health check)"
)]
pub struct HealthcheckArgs {
    /// The service's listen address; 0.0.0.0 / [::] are checked on loopback.
    #[arg(long, env = "EMS_BIND", default_value = "127.0.0.1:8080")]
    pub bind: SocketAddr,
    /// Path to GET: /healthz (alive) or /readyz (ready to plan).
    #[arg(long, default_value = "/healthz", value_parser = parse_path)]
    pub path: String,
    /// Longest wait for the connection and for the answer, s.
    #[arg(long, default_value_t = 2.0, value_parser = parse_timeout_s)]
    pub timeout_s: f64,
}

fn parse_path(text: &str) -> Result<String, String> {
    if text.starts_with('/') && !text.chars().any(|c| c.is_whitespace() || c.is_control()) {
        Ok(text.to_owned())
    } else {
        Err(format!(
            "`{text}` must start with `/` and contain no spaces or control characters"
        ))
    }
}

fn parse_timeout_s(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(s) if s.is_finite() && (0.001..=600.0).contains(&s) => Ok(s),
        _ => Err(format!(
            "`{text}` must be a number of seconds in [0.001, 600]"
        )),
    }
}

impl HealthcheckArgs {
    /// Runs the check once.
    pub fn run(&self) -> Result<(), ProbeError> {
        probe(
            probe_addr(self.bind),
            &self.path,
            Duration::from_secs_f64(self.timeout_s),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[test]
    fn a_path_with_a_space_is_refused() {
        let e = HealthcheckArgs::try_parse_from(["healthcheck", "--path", "/x HTTP/1.0"])
            .unwrap_err()
            .to_string();
        assert!(e.contains("--path"), "{e}");
    }
}
