//! The settings of one virtual bus trip, checked once ([`BusConfig::validate`]).

use chrono::{DateTime, FixedOffset, TimeZone};
use ems_onboard::ControllerConfig;
use serde::{Deserialize, Serialize};

use crate::client::RetryPolicy;
use crate::plant::PlantState;
use crate::traffic::TrafficParams;

/// Everything one bus trip needs besides the route and the cloud. Defaults:
/// start at SOC_bat 0.60, SOC_sc 0.80, new battery; re-plan
/// every 60 s; settle at 20 kW).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BusConfig {
    /// The bus's id (1..=64 printable characters).
    pub bus_id: String,
    /// The route the cloud knows the trip by.
    pub route_id: String,
    /// When the trip started, local time with its UTC offset (the cloud predicts the PLF from
    /// it); RFC 3339 in files.
    pub trip_start: DateTime<FixedOffset>,
    /// Simulated seconds per wall second (10 = ten times real time).
    pub time_scale: f64,
    /// Seed of the traffic variation and the retry jitter.
    pub seed: u64,
    /// Passenger load factor the bus actually carries (fraction).
    pub actual_plf: f64,
    /// Send `actual_plf` as the measured load (the cloud then plans for it instead of its prediction).
    pub send_observed_plf: bool,
    /// State of the stores at the start of the trip.
    pub start: PlantState,
    /// Charge-sustaining SOC_sc target the cloud plans towards and the trip is
    /// settled to; `None`: the trip's start SOC_sc (a fixed target: a receding plan
    /// aimed at the SOC of the moment would drift down).
    pub soc_sc_target: Option<f64>,
    /// Battery state of health (fraction; 1 = new).
    pub soh: f64,
    /// Trip position the bus starts at, s (a fleet joins trips under way).
    pub start_position_s: usize,
    /// Stop after this many simulated seconds even if the trip goes on.
    pub max_duration_s: Option<f64>,
    /// Re-plan period, simulated s.
    pub poll_period_s: f64,
    /// How much of a poll tick the loop waits for the answer, simulated s (< 1).
    pub plan_grace_s: f64,
    /// Logical time: at a poll tick the trip waits until the poll is answered or given up,
    /// however long that takes on the wall clock (simulation and tests, so a trip is the
    /// same on a loaded machine). A real bus never waits: keep `false`.
    pub wait_for_plans: bool,
    /// Deadline of one request, wall ms.
    pub request_timeout_ms: u64,
    /// Retries of one poll.
    pub retry: RetryPolicy,
    /// How the actual trip departs from the schedule.
    pub traffic: TrafficParams,
    /// Onboard guards and built-in rule: by default the DP's rule at PLF 0.5 on the reference
    /// route, the paper's pure rule-based strategy (`ems_onboard::Rule::DEFAULT` says where
    /// it came from; `crates/ems-sim/tests/fallback.rs` checks it against the DP), with the
    /// fallback's charge-sustaining correction.
    pub controller: ControllerConfig,
    /// Power of the post-trip SC settlement, W (20 kW: the settled cost of §4.5).
    pub settle_power_w: f64,
}

impl Default for BusConfig {
    fn default() -> Self {
        Self {
            bus_id: "bus-1".into(),
            route_id: "synthetic-1".into(),
            trip_start: default_trip_start(),
            time_scale: 1.0,
            seed: 1,
            actual_plf: 0.6,
            send_observed_plf: false,
            start: PlantState::TRIP_START,
            soc_sc_target: None,
            soh: 1.0,
            start_position_s: 0,
            max_duration_s: None,
            poll_period_s: ems_api::PLAN_PERIOD_S,
            plan_grace_s: 0.5,
            wait_for_plans: false,
            request_timeout_ms: 2_000,
            retry: RetryPolicy::default(),
            traffic: TrafficParams::default(),
            controller: ControllerConfig::default(),
            settle_power_w: hess_model::SETTLEMENT_POWER_W,
        }
    }
}

/// A Monday morning peak of the synthetic history: 2014-11-03 08:00 at UTC+8.
fn default_trip_start() -> DateTime<FixedOffset> {
    FixedOffset::east_opt(8 * 3600)
        .and_then(|tz| tz.with_ymd_and_hms(2014, 11, 3, 8, 0, 0).single())
        .expect("a fixed, valid date and offset")
}

/// Parses a trip start given on the command line or in the environment (RFC 3339 with offset).
pub fn parse_trip_start(text: &str) -> anyhow::Result<DateTime<FixedOffset>> {
    DateTime::parse_from_rfc3339(text)
        .map_err(|e| anyhow::anyhow!("--trip-start `{text}` is not RFC 3339 with offset ({e})"))
}

/// Largest accepted time scale (a simulated second must last ≥ 0.1 ms).
pub const MAX_TIME_SCALE: f64 = 10_000.0;

impl BusConfig {
    /// The charge-sustaining target in force: the configured one, else the trip's start SOC_sc.
    pub fn target_soc_sc(&self) -> f64 {
        self.soc_sc_target.unwrap_or(self.start.soc_sc)
    }

    /// Checks every setting once; the message names the option (as on the command line).
    pub fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(
            ems_api::valid_bus_id(&self.bus_id),
            "--bus-id must be 1..=64 printable characters"
        );
        anyhow::ensure!(
            ems_api::valid_route_id(&self.route_id),
            "--route `{}` is not a route id (1-64 of [A-Za-z0-9._-], not starting with `.`)",
            self.route_id
        );
        let frac = |name: &str, x: f64, lo: f64, hi: f64| {
            anyhow::ensure!(
                x.is_finite() && (lo..=hi).contains(&x),
                "{name} {x} must be in [{lo}, {hi}]"
            );
            Ok(())
        };
        frac("--time-scale", self.time_scale, 1e-3, MAX_TIME_SCALE)?;
        frac("--actual-plf", self.actual_plf, 0.0, 1.0)?;
        frac("--soc-bat", self.start.soc_bat, 0.1, 0.9)?;
        frac("--soc-sc", self.start.soc_sc, 0.5, 0.99)?;
        frac("--soh", self.soh, 0.0, 1.0)?;
        frac("--poll-period-s", self.poll_period_s, 1.0, 3600.0)?;
        frac("plan_grace_s", self.plan_grace_s, 0.0, 0.95)?;
        frac("settle_power_w", self.settle_power_w, 1.0, 1e6)?;
        if let Some(d) = self.max_duration_s {
            frac("--duration", d, 1.0, 1e7)?;
        }
        anyhow::ensure!(
            self.request_timeout_ms >= 1,
            "--request-timeout-ms must be >= 1"
        );
        anyhow::ensure!(
            self.retry.max_attempts >= 1,
            "retry.max_attempts must be >= 1"
        );
        self.traffic
            .validate()
            .map_err(|e| anyhow::anyhow!("traffic: {e}"))?;
        self.controller
            .validate()
            .map_err(|e| anyhow::anyhow!("controller: {e}"))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_config_is_valid() {
        BusConfig::default().validate().unwrap();
    }

    #[test]
    fn the_bus_ships_the_dp_rule_and_the_sustaining_fallback() {
        let c = BusConfig::default().controller;
        assert_eq!(c.default_rule, ems_onboard::Rule::DEFAULT);
        assert!(c.default_rule.slope > 0.9 && c.default_rule.intercept_w < -20_000.0);
        assert_eq!(
            c.fallback_sustain_w_per_soc,
            ControllerConfig::FALLBACK_SUSTAIN_W_PER_SOC
        );
    }

    #[test]
    fn bad_settings_name_their_option() {
        let c = BusConfig {
            time_scale: 0.0,
            ..Default::default()
        };
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("--time-scale"));
        assert!(parse_trip_start("8 am")
            .unwrap_err()
            .to_string()
            .contains("--trip-start"));
        assert_eq!(
            parse_trip_start("2014-11-03T08:00:00+08:00").unwrap(),
            BusConfig::default().trip_start
        );
        let c = BusConfig {
            actual_plf: f64::NAN,
            ..Default::default()
        };
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("--actual-plf"));
    }
}
