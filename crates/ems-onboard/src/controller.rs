//! The stateful onboard controller: holds the latest plan and rule, picks the law each second.

use crate::config::{ConfigError, ControllerConfig, Rule};
use crate::envelope::{PlanEnvelope, PlanOffer};
use crate::limits::PowerLimits;
use crate::reference::{Reference, ReferenceError};
use crate::split::{follow_reference, pure_rule_because, FallbackReason, Split};

/// The 1 Hz onboard controller of Fig. 12.
///
/// It keeps the last valid [`Reference`] and the last [`Rule`] received. Each
/// [`step`](OnboardController::step) follows the reference if it covers `now_s`, and otherwise
/// runs the pure rule with the last rule received (or the configured default rule if none
/// ever arrived). Stepping never allocates and never panics.
#[derive(Debug, Clone)]
pub struct OnboardController {
    config: ControllerConfig,
    reference: Option<Reference>,
    received_rule: Option<Rule>,
    soc_sc_target: Option<f64>,
}

/// Where the rule of the pure-rule fallback comes from ([`OnboardController::rule_origin`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RuleOrigin {
    /// The last plan that brought a rule.
    Received,
    /// [`ControllerConfig::default_rule`]: no plan brought a rule yet.
    BuiltIn,
}

impl RuleOrigin {
    /// For log lines: "the last rule received" or "the built-in rule".
    pub fn describe(self) -> &'static str {
        match self {
            RuleOrigin::Received => "the last rule received",
            RuleOrigin::BuiltIn => "the built-in rule",
        }
    }
}

impl OnboardController {
    /// A controller with no plan yet; fails if `config` does not validate.
    pub fn new(config: ControllerConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        Ok(OnboardController {
            config,
            reference: None,
            received_rule: None,
            soc_sc_target: None,
        })
    }

    /// Sets the SOC_sc the trip is settled to (fraction in `[0, 1]`): the pure-rule fallback
    /// corrects its intercept towards it
    /// ([`ControllerConfig::fallback_sustain_w_per_soc`]). Without a target it does not.
    pub fn set_soc_sc_target(&mut self, soc_sc_target: f64) -> Result<(), ConfigError> {
        if !(0.0..=1.0).contains(&soc_sc_target) {
            return Err(ConfigError::BadSocTarget(soc_sc_target));
        }
        self.soc_sc_target = Some(soc_sc_target);
        Ok(())
    }

    /// The SOC_sc target set with [`Self::set_soc_sc_target`].
    pub fn soc_sc_target(&self) -> Option<f64> {
        self.soc_sc_target
    }

    /// Checks a received plan against this bus's `envelope` at controller time `now_s` (s)
    /// and installs it if it passes ([`PlanEnvelope::check`]): the way a plan from outside
    /// the vehicle gets in. A refused plan leaves the old plan and rule in force.
    pub fn offer(
        &mut self,
        offer: PlanOffer<'_>,
        envelope: &PlanEnvelope,
        now_s: f64,
    ) -> Result<(), ReferenceError> {
        envelope.check(&offer, now_s)?;
        self.install(offer.reference);
        Ok(())
    }

    /// Installs a new plan, replacing the old one, and remembers its rule as the last rule
    /// received, checking only its structure ([`Reference::validate`]): for plans from a
    /// source the caller trusts. Plans from the cloud go through [`Self::offer`]. An invalid
    /// plan is rejected and the old plan and rule are kept.
    pub fn install_reference(&mut self, reference: Reference) -> Result<(), ReferenceError> {
        reference.validate()?;
        self.install(reference);
        Ok(())
    }

    fn install(&mut self, reference: Reference) {
        if let Some(rule) = reference.rule {
            self.received_rule = Some(rule);
        }
        self.reference = Some(reference);
    }

    /// One control step.
    ///
    /// * `now_s`: controller clock, s (the clock the plans' `start_s` refers to).
    /// * `p_demand_w`: the *actual* demand at the DC bus, W (positive = traction).
    /// * `soc_sc`: measured SC state of charge, fraction.
    /// * `limits`: hard limits of this second.
    ///
    /// Returns the split with its [`crate::Mode`]: following the reference, the pure rule with
    /// the reason for the fallback, or battery-only after a fault (see [`crate::Fault`]).
    pub fn step(
        &mut self,
        now_s: f64,
        p_demand_w: f64,
        soc_sc: f64,
        limits: &PowerLimits,
    ) -> Split {
        let fallback = match &self.reference {
            None => FallbackReason::NoPlan,
            Some(reference) => match reference.point_at(now_s) {
                Ok(point) => {
                    return follow_reference(
                        p_demand_w,
                        &point,
                        reference.rule.unwrap_or(self.last_rule()),
                        soc_sc,
                        &self.config,
                        limits,
                    )
                }
                Err(reason) => reason,
            },
        };
        pure_rule_because(
            fallback,
            p_demand_w,
            self.fallback_rule(soc_sc),
            soc_sc,
            &self.config,
            limits,
        )
    }

    /// The rule the fallback applies at `soc_sc`: [`Self::last_rule`] with the sustaining
    /// correction of its intercept, if a target is set. A non-finite SOC leaves the rule as
    /// it is (the law then runs battery-only anyway).
    fn fallback_rule(&self, soc_sc: f64) -> Rule {
        let rule = self.last_rule();
        let k = self.config.fallback_sustain_w_per_soc;
        match self.soc_sc_target {
            Some(target) if k > 0.0 && soc_sc.is_finite() => Rule {
                intercept_w: rule.intercept_w + k * (soc_sc - target),
                ..rule
            },
            _ => rule,
        }
    }

    /// The rule the pure-rule fallback uses now: the last one received, else the default rule.
    pub fn last_rule(&self) -> Rule {
        self.received_rule.unwrap_or(self.config.default_rule)
    }

    /// True once a plan brought a rule ([`Self::last_rule`] is then that rule, not the
    /// built-in one).
    pub fn has_received_rule(&self) -> bool {
        self.received_rule.is_some()
    }

    /// Where [`Self::last_rule`] comes from.
    pub fn rule_origin(&self) -> RuleOrigin {
        if self.has_received_rule() {
            RuleOrigin::Received
        } else {
            RuleOrigin::BuiltIn
        }
    }

    /// True if the installed plan covers `now_s` (see [`Reference::index_at`]).
    pub fn has_valid_reference(&self, now_s: f64) -> bool {
        self.reference
            .as_ref()
            .is_some_and(|r| r.index_at(now_s).is_ok())
    }

    /// The installed plan, valid or not.
    pub fn reference(&self) -> Option<&Reference> {
        self.reference.as_ref()
    }

    /// The configuration the controller was built with.
    pub fn config(&self) -> &ControllerConfig {
        &self.config
    }
}

#[cfg(test)]
mod tests {
    //! The state machine: which law and which rule is used when.
    use super::*;
    use crate::split::{Fault, Mode};

    const PLAN_RULE: Rule = Rule {
        slope: 0.6,
        intercept_w: -5_000.0,
    };

    fn wide() -> PowerLimits {
        PowerLimits::new(-500_000.0, 500_000.0, -500_000.0, 500_000.0).unwrap()
    }

    /// 3 s of plan from t = 10 s, valid 2.5 s: demand 100 kW = 40 kW battery + 60 kW SC.
    fn plan() -> Reference {
        Reference {
            start_s: 10.0,
            dt_s: 1.0,
            valid_for_s: 2.5,
            p_demand_ref_w: vec![100_000.0; 3],
            p_bat_ref_w: vec![40_000.0; 3],
            p_sc_ref_w: vec![60_000.0; 3],
            rule: Some(PLAN_RULE),
        }
    }

    /// A built-in rule with round numbers for the tests: `0.5 · P_demand`.
    const BUILT_IN: Rule = Rule {
        slope: 0.5,
        intercept_w: 0.0,
    };

    fn controller() -> OnboardController {
        OnboardController::new(ControllerConfig {
            default_rule: BUILT_IN,
            ..ControllerConfig::default()
        })
        .unwrap()
    }

    #[test]
    fn without_any_plan_the_default_rule_is_used() {
        let mut ctl = controller();
        assert_eq!(ctl.last_rule(), BUILT_IN);
        assert!(!ctl.has_valid_reference(0.0));
        // Built-in rule 0.5·P + 0: 100 kW → SC 50 kW, battery 50 kW.
        let s = ctl.step(0.0, 100_000.0, 0.8, &wide());
        assert_eq!(s.mode, Mode::PureRule(FallbackReason::NoPlan));
        assert_eq!((s.p_bat_w, s.p_sc_w), (50_000.0, 50_000.0));
    }

    #[test]
    fn a_valid_plan_is_followed() {
        let mut ctl = controller();
        ctl.install_reference(plan()).unwrap();
        assert!(ctl.has_valid_reference(11.0));
        assert_eq!(ctl.last_rule(), PLAN_RULE);
        // t = 11 s, ΔP = +20 kW: SC 60 + 12 = 72 kW, battery 40 + 8 = 48 kW.
        let s = ctl.step(11.0, 120_000.0, 0.8, &wide());
        assert_eq!(s.mode, Mode::FollowReference);
        assert_eq!((s.p_bat_w, s.p_sc_w), (48_000.0, 72_000.0));
    }

    #[test]
    fn an_expired_plan_falls_back_to_its_rule() {
        let mut ctl = controller();
        ctl.install_reference(plan()).unwrap();
        // t = 12.5 s = start + validity: expired although sample 2 exists.
        assert!(!ctl.has_valid_reference(12.5));
        // Plan rule 0.6·120 − 5 = 67 kW SC, battery 53 kW.
        let s = ctl.step(12.5, 120_000.0, 0.8, &wide());
        assert_eq!(s.mode, Mode::PureRule(FallbackReason::Expired));
        assert_eq!((s.p_bat_w, s.p_sc_w), (53_000.0, 67_000.0));
    }

    #[test]
    fn a_plan_that_has_not_started_falls_back_to_the_last_rule() {
        let mut ctl = controller();
        ctl.install_reference(plan()).unwrap();
        let s = ctl.step(9.0, 120_000.0, 0.8, &wide());
        assert_eq!(s.mode, Mode::PureRule(FallbackReason::OutOfRange));
        assert_eq!((s.p_bat_w, s.p_sc_w), (53_000.0, 67_000.0));
    }

    #[test]
    fn a_plan_shorter_than_its_validity_falls_back_past_its_end() {
        let mut ctl = controller();
        let mut r = plan();
        r.valid_for_s = 60.0;
        ctl.install_reference(r).unwrap();
        assert!(ctl.has_valid_reference(12.9));
        let s = ctl.step(13.0, 120_000.0, 0.8, &wide());
        assert_eq!(s.mode, Mode::PureRule(FallbackReason::OutOfRange));
    }

    #[test]
    fn an_invalid_plan_is_rejected_and_the_old_one_kept() {
        let mut ctl = controller();
        ctl.install_reference(plan()).unwrap();
        let mut bad = plan();
        bad.p_sc_ref_w[1] = f64::NAN;
        bad.rule = Some(Rule {
            slope: 0.1,
            intercept_w: 0.0,
        });
        assert!(matches!(
            ctl.install_reference(bad),
            Err(ReferenceError::NonFiniteSample { index: 1, .. })
        ));
        assert_eq!(ctl.reference(), Some(&plan()));
        assert_eq!(ctl.last_rule(), PLAN_RULE);
        let s = ctl.step(11.0, 120_000.0, 0.8, &wide());
        assert_eq!((s.mode, s.p_sc_w), (Mode::FollowReference, 72_000.0));
    }

    #[test]
    fn an_invalid_first_plan_leaves_the_default_rule() {
        let mut ctl = controller();
        let mut bad = plan();
        bad.dt_s = 0.0;
        assert!(ctl.install_reference(bad).is_err());
        assert_eq!(ctl.last_rule(), BUILT_IN);
        let s = ctl.step(11.0, 100_000.0, 0.8, &wide());
        assert_eq!(s.mode, Mode::PureRule(FallbackReason::NoPlan));
    }

    #[test]
    fn a_newer_plan_replaces_the_older_one() {
        let mut ctl = controller();
        ctl.install_reference(plan()).unwrap();
        let newer = Reference {
            start_s: 12.0,
            valid_for_s: 60.0,
            rule: Some(Rule {
                slope: 0.2,
                intercept_w: 1_000.0,
            }),
            ..plan()
        };
        ctl.install_reference(newer).unwrap();
        assert!(!ctl.has_valid_reference(11.0));
        // The old plan is gone: t = 11 s is before the new start, pure rule with the new rule
        // 0.2·100 + 1 = 21 kW.
        let s = ctl.step(11.0, 100_000.0, 0.8, &wide());
        assert_eq!(s.mode, Mode::PureRule(FallbackReason::OutOfRange));
        assert_eq!(s.p_sc_w, 21_000.0);
    }

    #[test]
    fn a_plan_without_rule_keeps_the_rule_in_force() {
        let mut ctl = controller();
        let mut bare = plan();
        bare.rule = None;
        ctl.install_reference(bare.clone()).unwrap();
        assert!(!ctl.has_received_rule(), "no rule came with the plan");
        assert_eq!(ctl.last_rule(), BUILT_IN);
        // Following with the built-in slope 0.5: ΔP = +20 kW → SC 60 + 10 = 70 kW.
        let s = ctl.step(11.0, 120_000.0, 0.8, &wide());
        assert_eq!((s.mode, s.p_sc_w), (Mode::FollowReference, 70_000.0));
        ctl.install_reference(plan()).unwrap();
        assert!(ctl.has_received_rule());
        ctl.install_reference(bare).unwrap();
        assert_eq!(
            ctl.last_rule(),
            PLAN_RULE,
            "a later bare plan keeps the received rule"
        );
    }

    #[test]
    fn nan_clock_falls_back_to_the_rule() {
        let mut ctl = controller();
        ctl.install_reference(plan()).unwrap();
        let s = ctl.step(f64::NAN, 100_000.0, 0.8, &wide());
        assert_eq!(s.mode, Mode::PureRule(FallbackReason::NonFiniteTime));
        assert_eq!(s.p_sc_w, 55_000.0);
    }

    #[test]
    fn nan_measurements_run_battery_only_in_every_mode() {
        let mut ctl = controller();
        let s = ctl.step(0.0, f64::NAN, 0.8, &wide());
        assert_eq!(s.mode, Mode::BatteryOnly(Fault::NonFiniteDemand));
        ctl.install_reference(plan()).unwrap();
        let s = ctl.step(11.0, 100_000.0, f64::NAN, &wide());
        assert_eq!(s.mode, Mode::BatteryOnly(Fault::NonFiniteSoc));
        assert_eq!((s.p_bat_w, s.p_sc_w, s.p_unserved_w), (100_000.0, 0.0, 0.0));
    }

    #[test]
    fn an_invalid_config_is_rejected() {
        let cfg = ControllerConfig {
            guards: crate::SocGuards {
                soc_sc_low: 0.99,
                soc_sc_high: 0.51,
            },
            ..ControllerConfig::default()
        };
        assert!(OnboardController::new(cfg).is_err());
    }
    /// Envelope wide enough for [`plan`], at 1 Hz, trip over 0..100 s.
    fn envelope() -> PlanEnvelope {
        PlanEnvelope {
            p_bat_min_w: -300_000.0,
            p_bat_max_w: 800_000.0,
            p_sc_min_w: -450_000.0,
            p_sc_max_w: 450_000.0,
            soc_sc_min: 0.5,
            soc_sc_max: 0.99,
            dt_s: 1.0,
            position_min_s: 0.0,
            position_max_s: Some(100.0),
            tolerances: Default::default(),
        }
    }

    fn offered(reference: Reference) -> PlanOffer<'static> {
        PlanOffer {
            reference,
            soc_sc_ref: None,
            guards: None,
        }
    }

    #[test]
    fn an_offered_plan_is_installed_only_if_it_passes_the_check() {
        let mut ctl = controller();
        ctl.offer(offered(plan()), &envelope(), 10.0).unwrap();
        assert_eq!(ctl.reference(), Some(&plan()));
        let mut absurd = plan();
        absurd.p_sc_ref_w = vec![1e308; 3];
        absurd.rule = Some(Rule {
            slope: 1e9,
            intercept_w: 0.0,
        });
        let err = ctl.offer(offered(absurd), &envelope(), 10.0).unwrap_err();
        assert_eq!(err.reason(), "sc_power_out_of_range");
        // The old plan and its rule stay in force.
        assert_eq!(ctl.reference(), Some(&plan()));
        assert_eq!(ctl.last_rule(), PLAN_RULE);
    }

    #[test]
    fn an_absurd_first_plan_leaves_the_built_in_rule() {
        let mut ctl = controller();
        let mut absurd = plan();
        absurd.rule = Some(Rule {
            slope: -50.0,
            intercept_w: -5e6,
        });
        assert!(ctl.offer(offered(absurd), &envelope(), 10.0).is_err());
        assert!(!ctl.has_received_rule());
        assert_eq!(ctl.last_rule(), BUILT_IN);
    }

    #[test]
    fn the_fallback_is_pulled_towards_the_soc_target() {
        let mut ctl = OnboardController::new(ControllerConfig {
            default_rule: BUILT_IN,
            fallback_sustain_w_per_soc: 2e5,
            ..ControllerConfig::default()
        })
        .unwrap();
        // No target: the rule as it is, 0.5·100 kW = 50 kW.
        assert_eq!(ctl.step(0.0, 100_000.0, 0.6, &wide()).p_sc_w, 50_000.0);
        ctl.set_soc_sc_target(0.8).unwrap();
        assert_eq!(ctl.soc_sc_target(), Some(0.8));
        // SOC 0.6, 0.2 below the target: intercept 2e5 · (0.6 − 0.8) = −40 kW → SC 10 kW.
        let s = ctl.step(0.0, 100_000.0, 0.6, &wide());
        assert!((s.p_sc_w - 10_000.0).abs() < 1e-6, "{s:?}");
        // SOC 0.9 above it: +20 kW → SC 70 kW.
        let s = ctl.step(0.0, 100_000.0, 0.9, &wide());
        assert!((s.p_sc_w - 70_000.0).abs() < 1e-6, "{s:?}");
        // Following a plan is not corrected: ΔP = +20 kW → SC 60 + 12 = 72 kW.
        ctl.install_reference(plan()).unwrap();
        let s = ctl.step(11.0, 120_000.0, 0.6, &wide());
        assert_eq!((s.mode, s.p_sc_w), (Mode::FollowReference, 72_000.0));
        assert!(ctl.set_soc_sc_target(1.5).is_err());
        assert!(ctl.set_soc_sc_target(f64::NAN).is_err());
    }

    #[test]
    fn the_rule_origin_says_whether_a_rule_was_received() {
        let mut ctl = controller();
        assert_eq!(ctl.rule_origin(), RuleOrigin::BuiltIn);
        assert_eq!(ctl.rule_origin().describe(), "the built-in rule");
        ctl.install_reference(plan()).unwrap();
        assert_eq!(ctl.rule_origin(), RuleOrigin::Received);
    }

    #[test]
    fn the_guard_range_keeps_the_sc_above_the_low_guard_unless_the_battery_is_saturated() {
        let mut ctl = controller();
        // The SC may discharge 5 kW at most before reaching the guard.
        let limits = PowerLimits::new(-150_000.0, 400_000.0, -300_000.0, 300_000.0)
            .unwrap()
            .with_sc_guard(-300_000.0, 5_000.0)
            .unwrap();
        // Rule 0.5·100 kW = 50 kW → 5 kW, the battery 95 kW.
        let s = ctl.step(0.0, 100_000.0, 0.52, &limits);
        assert_eq!((s.p_sc_w, s.p_bat_w), (5_000.0, 95_000.0));
        assert!(s.limited);
        // 500 kW: the battery gives its 400 kW, the demand forces the SC to 100 kW.
        let s = ctl.step(0.0, 500_000.0, 0.52, &limits);
        assert_eq!(
            (s.p_bat_w, s.p_sc_w, s.p_unserved_w),
            (400_000.0, 100_000.0, 0.0)
        );
        // Following a plan too: reference SC 60 kW → 5 kW.
        ctl.install_reference(plan()).unwrap();
        let s = ctl.step(11.0, 100_000.0, 0.52, &limits);
        assert_eq!(
            (s.mode, s.p_sc_w, s.p_bat_w),
            (Mode::FollowReference, 5_000.0, 95_000.0)
        );
    }
}
