//! The extracted control rule and the controller's configuration (paper §3.2.2-3.2.3, "Rule extraction and
//! the onboard controller"), validated once in [`ControllerConfig::validate`].

use std::fmt;

use serde::{Deserialize, Serialize};

/// Linear rule `P_sc = slope · P_demand + intercept_w`, fitted in the cloud by least squares
/// to the DP trajectory (paper §3.2.2, Fig. 11).
///
/// Following a reference, only the `slope` is used: it splits the prediction error `ΔP`.
/// Without a reference both terms give the SC power directly.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Rule {
    /// Share of the demand (or of the demand error) given to the supercapacitor, W/W.
    pub slope: f64,
    /// SC power at zero demand, W (positive = the SC discharges).
    pub intercept_w: f64,
}

impl Rule {
    /// The built-in rule, used while no plan has brought a rule: the rule the cloud's DP
    /// yields at PLF 0.5 on the reference route — the paper's pure rule-based strategy
    /// (§4.5), `P_sc = 0.9554 · P_demand − 26.25 kW`.
    ///
    /// Where it comes from: `ems_sim::nominal_rule` — a full-trip DP on the embedded
    /// synthetic route (`DriveCycle::synthetic` with default parameters, 1314 s), default bus,
    /// new battery, from SOC_bat 0.60 / SOC_sc 0.80, at the nominal PLF 0.5, and the
    /// least-squares fit of its `P_sc` against `P_demand` (`ems_plan::fit_rule`). The fit gave
    /// slope 0.955441, intercept −26 251.2 W; the test `built_in_rule_is_still_the_dp_rule`
    /// (crates/ems-sim/tests) recomputes it and fails if the constant drifts from it.
    ///
    /// Why this one: with no plan the bus knows neither the route nor the load; the DP's rule
    /// at the middle load is the best single fixed rule the project has (the paper's baseline).
    /// A neutral split such as 0.5 · P_demand does not sustain SOC_sc (it drains the SC to
    /// its floor and costs 60 % more). With [`ControllerConfig::fallback_sustain_w_per_soc`]
    /// the fallback also holds its charge at other loads.
    pub const DEFAULT: Rule = Rule {
        slope: 0.9554,
        intercept_w: -26_251.0,
    };

    /// The rule's SC power for a demand, W: `slope · p_demand_w + intercept_w`.
    pub fn p_sc_w(&self, p_demand_w: f64) -> f64 {
        self.slope * p_demand_w + self.intercept_w
    }

    /// True if both coefficients are finite.
    pub fn is_finite(&self) -> bool {
        self.slope.is_finite() && self.intercept_w.is_finite()
    }
}

impl Default for Rule {
    /// [`Rule::DEFAULT`].
    fn default() -> Self {
        Rule::DEFAULT
    }
}

/// The SOC_sc buffer zones of §3.2.3: 1 % inside the supercapacitor's 50-100 % window at the
/// bottom, and at the DP's 99 % planning ceiling at the top.
///
/// Below `soc_sc_low` the SC may not be asked to discharge more, above `soc_sc_high` it may
/// not be asked to charge more. The cloud sends the guards it planned with beside its rule.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(default)]
pub struct SocGuards {
    /// Lower SOC_sc guard, fraction (default 0.51: the 50 % window plus a 1 % buffer).
    pub soc_sc_low: f64,
    /// Upper SOC_sc guard, fraction (default 0.99).
    pub soc_sc_high: f64,
}

impl SocGuards {
    /// The paper's guards: 51 % and 99 %.
    pub const DEFAULT: SocGuards = SocGuards {
        soc_sc_low: 0.51,
        soc_sc_high: 0.99,
    };

    /// Checks `0 <= soc_sc_low < soc_sc_high <= 1` (both finite).
    pub fn validate(&self) -> Result<(), ConfigError> {
        let in_unit = |x: f64| (0.0..=1.0).contains(&x);
        if !in_unit(self.soc_sc_low) || !in_unit(self.soc_sc_high) {
            return Err(ConfigError::SocGuardOutsideUnitInterval {
                soc_sc_low: self.soc_sc_low,
                soc_sc_high: self.soc_sc_high,
            });
        }
        if self.soc_sc_low >= self.soc_sc_high {
            return Err(ConfigError::SocGuardsNotIncreasing {
                soc_sc_low: self.soc_sc_low,
                soc_sc_high: self.soc_sc_high,
            });
        }
        Ok(())
    }
}

impl Default for SocGuards {
    /// [`SocGuards::DEFAULT`].
    fn default() -> Self {
        SocGuards::DEFAULT
    }
}

/// Parameters of the onboard controller; defaults from §3.2.3 of the paper.
///
/// Check it with [`ControllerConfig::validate`] (done by [`crate::OnboardController::new`]);
/// the pure functions [`crate::follow_reference`] and [`crate::pure_rule`] trust it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ControllerConfig {
    /// The SOC_sc guards (serialised inline: `soc_sc_low`, `soc_sc_high`).
    #[serde(flatten)]
    pub guards: SocGuards,
    /// Rule used when no rule was ever received (default [`Rule::DEFAULT`], see there why).
    pub default_rule: Rule,
    /// Charge-sustaining correction of the pure-rule *fallback*, W per unit of SOC_sc
    /// (default [`ControllerConfig::FALLBACK_SUSTAIN_W_PER_SOC`]; 0 turns it off): while no
    /// plan is followed and a SOC_sc target is set
    /// ([`crate::OnboardController::set_soc_sc_target`]), the rule's intercept is raised by
    /// `fallback_sustain_w_per_soc · (SOC_sc − target)`, so a bus that never hears from the
    /// cloud drifts back towards the SOC_sc it is settled to instead of wherever the rule's
    /// bias takes it. The stand-alone rule-based strategy ([`crate::pure_rule`]) is not
    /// corrected.
    pub fallback_sustain_w_per_soc: f64,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        ControllerConfig {
            guards: SocGuards::DEFAULT,
            default_rule: Rule::DEFAULT,
            fallback_sustain_w_per_soc: Self::FALLBACK_SUSTAIN_W_PER_SOC,
        }
    }
}

impl ControllerConfig {
    /// Default of [`ControllerConfig::fallback_sustain_w_per_soc`], W per unit of SOC_sc.
    ///
    /// Why this value: 2e5 W per unit of SOC is 2 kW per percentage point, so 10 points away
    /// from the target shift the SC's share at standstill by 20 kW, the order of the built-in
    /// rule's own intercept (−26 kW): the correction refills a deficit over minutes of driving
    /// rather than in one stop, and is gone as soon as a plan is followed. Measured on the
    /// reference route with the built-in rule (README, "Trusting no plan"): without it a
    /// no-cloud trip at PLF 0.92 ends 17 points below its start (0.80 → 0.63); with 1e5 within
    /// 6 points, with 2e5 within 4 points at every PLF 0..1, at a settled cost between 9 %
    /// below and 0.6 % above the pure rule-based strategy; 4e5 overshoots (up to 3.5 % dearer).
    pub const FALLBACK_SUSTAIN_W_PER_SOC: f64 = 2e5;

    /// Checks the guards (see [`SocGuards::validate`]), a finite default rule and a finite,
    /// non-negative sustain gain.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.guards.validate()?;
        if !self.default_rule.is_finite() {
            return Err(ConfigError::NonFiniteDefaultRule(self.default_rule));
        }
        let k = self.fallback_sustain_w_per_soc;
        if !(k.is_finite() && k >= 0.0) {
            return Err(ConfigError::BadSustainGain(k));
        }
        Ok(())
    }
}

/// Why a [`ControllerConfig`] was rejected.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ConfigError {
    /// A SOC guard is NaN or outside `[0, 1]`.
    SocGuardOutsideUnitInterval {
        /// The rejected lower guard.
        soc_sc_low: f64,
        /// The rejected upper guard.
        soc_sc_high: f64,
    },
    /// `soc_sc_low >= soc_sc_high`.
    SocGuardsNotIncreasing {
        /// The rejected lower guard.
        soc_sc_low: f64,
        /// The rejected upper guard.
        soc_sc_high: f64,
    },
    /// The default rule has a non-finite coefficient.
    NonFiniteDefaultRule(Rule),
    /// `fallback_sustain_w_per_soc` is negative or not finite.
    BadSustainGain(f64),
    /// A SOC_sc target is not a fraction in `[0, 1]`.
    BadSocTarget(f64),
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConfigError::SocGuardOutsideUnitInterval {
                soc_sc_low,
                soc_sc_high,
            } => write!(
                f,
                "controller config: soc_sc_low = {soc_sc_low} and soc_sc_high = {soc_sc_high} \
                 must both be SOC fractions in [0, 1]"
            ),
            ConfigError::SocGuardsNotIncreasing {
                soc_sc_low,
                soc_sc_high,
            } => write!(
                f,
                "controller config: soc_sc_low = {soc_sc_low} must be below \
                 soc_sc_high = {soc_sc_high}"
            ),
            ConfigError::NonFiniteDefaultRule(rule) => write!(
                f,
                "controller config: default_rule must have finite coefficients, got slope = {} \
                 and intercept_w = {}",
                rule.slope, rule.intercept_w
            ),
            ConfigError::BadSustainGain(k) => write!(
                f,
                "controller config: fallback_sustain_w_per_soc = {k}, expected a finite gain \
                 >= 0 W per unit of SOC"
            ),
            ConfigError::BadSocTarget(x) => write!(
                f,
                "controller: SOC_sc target {x}, expected a SOC fraction in [0, 1]"
            ),
        }
    }
}

impl std::error::Error for ConfigError {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_config_matches_spec_and_is_valid() {
        let cfg = ControllerConfig::default();
        assert_eq!(cfg.guards.soc_sc_low, 0.51);
        assert_eq!(cfg.guards.soc_sc_high, 0.99);
        assert_eq!(cfg.default_rule, Rule::DEFAULT);
        assert_eq!(cfg.validate(), Ok(()));
        for k in [-1.0, f64::NAN, f64::INFINITY] {
            let bad = ControllerConfig {
                fallback_sustain_w_per_soc: k,
                ..ControllerConfig::default()
            };
            assert!(
                matches!(bad.validate(), Err(ConfigError::BadSustainGain(_))),
                "{k}"
            );
        }
    }

    #[test]
    fn guards_outside_unit_interval_or_nan_are_rejected() {
        for (low, high) in [
            (-0.1, 0.99),
            (0.51, 1.2),
            (f64::NAN, 0.99),
            (0.51, f64::NAN),
        ] {
            let cfg = ControllerConfig {
                guards: SocGuards {
                    soc_sc_low: low,
                    soc_sc_high: high,
                },
                ..ControllerConfig::default()
            };
            assert!(matches!(
                cfg.validate(),
                Err(ConfigError::SocGuardOutsideUnitInterval { .. })
            ));
        }
    }

    #[test]
    fn guards_in_wrong_order_are_rejected() {
        let cfg = ControllerConfig {
            guards: SocGuards {
                soc_sc_low: 0.99,
                soc_sc_high: 0.51,
            },
            ..ControllerConfig::default()
        };
        assert!(matches!(
            cfg.validate(),
            Err(ConfigError::SocGuardsNotIncreasing { .. })
        ));
    }

    #[test]
    fn non_finite_default_rule_is_rejected() {
        let cfg = ControllerConfig {
            default_rule: Rule {
                slope: f64::INFINITY,
                intercept_w: 0.0,
            },
            ..ControllerConfig::default()
        };
        let err = cfg.validate().unwrap_err();
        assert!(matches!(err, ConfigError::NonFiniteDefaultRule(_)));
        assert!(err.to_string().contains("default_rule"));
    }

    #[test]
    fn rule_evaluates_slope_times_demand_plus_intercept() {
        let rule = Rule {
            slope: 0.6,
            intercept_w: -2_000.0,
        };
        // 0.6 * 50 kW - 2 kW = 28 kW.
        assert_eq!(rule.p_sc_w(50_000.0), 28_000.0);
    }
}
