//! What happened to plans and fallbacks during a trip: the bookkeeping of the loop.

use std::collections::BTreeMap;

use ems_api::{PlanResponse, TripProgress};
use ems_onboard::{Mode, OnboardController, PlanEnvelope, Rule, Split};
use serde::{Deserialize, Serialize};

use crate::probe::TripProbe;
use crate::route::{RouteChange, RouteCheck};

/// Plans the vehicle refused, counted by reason (a stable snake_case code).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct RejectedPlans(pub BTreeMap<String, u64>);

impl RejectedPlans {
    /// All rejections.
    pub fn total(&self) -> u64 {
        self.0.values().sum()
    }

    /// Counts one rejection; true if it is the first of its reason.
    pub fn count(&mut self, reason: &str) -> bool {
        let n = self.0.entry(reason.to_owned()).or_insert(0);
        *n += 1;
        *n == 1
    }

    /// Adds another tally to this one.
    pub fn merge(&mut self, other: &RejectedPlans) {
        for (reason, n) in &other.0 {
            *self.0.entry(reason.clone()).or_insert(0) += n;
        }
    }
}

/// The trip's record of plans and fallbacks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TripLog {
    /// Plans installed.
    pub plans_installed: u64,
    /// Trip positions at which a plan was installed, s.
    pub plans_installed_at_s: Vec<f64>,
    /// Plans refused by the vehicle's check, by reason ([`ems_onboard::ReferenceError::reason`],
    /// or `route_changed` for a plan about another route).
    pub rejected_plans: RejectedPlans,
    /// PLF the last installed plan was predicted for.
    pub predicted_plf: Option<f64>,
    /// Simulated seconds run on the pure rule (no valid plan).
    pub fallback_s: f64,
    /// Simulated seconds run battery-only after a measurement fault.
    pub battery_only_s: f64,
    /// Fallback spans `[start, end)`, s.
    pub fallback_spans_s: Vec<[f64; 2]>,
    /// The rule in force at the end of the trip.
    pub final_rule: Rule,
    #[serde(skip)]
    bus_id: String,
    #[serde(skip)]
    in_fallback: bool,
    #[serde(skip)]
    in_battery_only: bool,
}

impl TripLog {
    pub(crate) fn new(bus_id: &str) -> Self {
        Self {
            plans_installed: 0,
            plans_installed_at_s: Vec::new(),
            rejected_plans: RejectedPlans::default(),
            predicted_plf: None,
            fallback_s: 0.0,
            battery_only_s: 0.0,
            fallback_spans_s: Vec::new(),
            final_rule: Rule::DEFAULT,
            bus_id: bus_id.to_owned(),
            in_fallback: false,
            in_battery_only: false,
        }
    }

    /// Checks a plan — against the bus's envelope ([`PlanEnvelope::check`]), then against the
    /// route driven ([`RouteCheck`]) — and installs it, or counts and logs (once per
    /// reason and trip) why not. Runs once per plan received, not per step.
    pub(crate) fn offer(
        &mut self,
        ctrl: &mut OnboardController,
        envelope: &PlanEnvelope,
        route: &mut RouteCheck,
        plan: &PlanResponse,
        t_s: f64,
        probe: &TripProbe,
    ) {
        let bus = self.bus_id.as_str();
        // The envelope first: a malformed plan is named by what is wrong with it, and only a
        // plan possible for this bus can be about another route.
        let offer = plan.to_offer();
        let verdict = match envelope.check(&offer, t_s) {
            Err(e) => Err((e.reason(), e.to_string())),
            Ok(()) => match route.check(plan) {
                Err(change) => Err((RouteChange::REASON, change.to_string())),
                Ok(()) => ctrl
                    .offer(offer, envelope, t_s)
                    .map_err(|e| (e.reason(), e.to_string())),
            },
        };
        match verdict {
            Ok(()) => {
                route.installed(plan);
                self.plans_installed += 1;
                self.plans_installed_at_s.push(t_s);
                self.predicted_plf = Some(plan.predicted_plf);
                probe.installed();
            }
            Err((reason, error)) => {
                probe.count_rejected(reason);
                if self.rejected_plans.count(reason) {
                    tracing::warn!(bus, t_s, plan = %plan.plan_id, reason, error,
                        "plan rejected by the onboard check (further rejections for this reason are only counted)");
                }
            }
        }
    }

    /// Counts the mode of one step and logs the transitions.
    pub(crate) fn account(&mut self, split: &Split, ctrl: &OnboardController, t_s: f64, dt_s: f64) {
        let bus = self.bus_id.as_str();
        match split.mode {
            Mode::FollowReference => {
                if self.in_fallback {
                    self.in_fallback = false;
                    tracing::info!(bus, t_s, "plan valid again: following the cloud reference");
                }
            }
            Mode::PureRule(reason) => {
                self.fallback_s += dt_s;
                if self.in_fallback {
                    if let Some(span) = self.fallback_spans_s.last_mut() {
                        span[1] = t_s + dt_s;
                    }
                } else {
                    self.in_fallback = true;
                    self.fallback_spans_s.push([t_s, t_s + dt_s]);
                    let rule = ctrl.last_rule();
                    let origin = ctrl.rule_origin().describe();
                    let sustain_w_per_soc = ctrl.config().fallback_sustain_w_per_soc;
                    // A bus that starts before its first plan arrives is normal, not a fault
                    // (a fleet of thousands would otherwise start with a warning per bus).
                    let awaiting_first_plan = self.plans_installed == 0
                        && matches!(reason, ems_onboard::FallbackReason::NoPlan);
                    if awaiting_first_plan {
                        tracing::info!(
                            bus,
                            t_s,
                            "no plan yet: running the pure rule with {origin} until the first plan"
                        );
                    } else {
                        match ctrl.soc_sc_target().filter(|_| sustain_w_per_soc > 0.0) {
                            Some(soc_sc_target) => tracing::warn!(
                                bus,
                                t_s,
                                ?reason,
                                slope = rule.slope,
                                intercept_w = rule.intercept_w,
                                sustain_w_per_soc,
                                soc_sc_target,
                                "no valid plan: running the pure rule with {origin}, corrected \
                             towards the SOC_sc target"
                            ),
                            None => tracing::warn!(
                                bus,
                                t_s,
                                ?reason,
                                slope = rule.slope,
                                intercept_w = rule.intercept_w,
                                "no valid plan: running the pure rule with {origin}"
                            ),
                        }
                    }
                }
            }
            Mode::BatteryOnly(fault) => {
                self.battery_only_s += dt_s;
                if !self.in_battery_only {
                    tracing::error!(bus, t_s, ?fault, "measurement fault: battery only");
                }
            }
        }
        self.in_battery_only = matches!(split.mode, Mode::BatteryOnly(_));
    }

    /// The trip's running counters so far, with its cost so far as driven (USD: aging +
    /// electric + penalty): what a poll carries ([`ems_api::TripProgress`]), read from the
    /// fields the trip report is made of, so the two cannot disagree.
    pub fn progress(&self, cost_usd: f64) -> TripProgress {
        TripProgress {
            fallback_s: self.fallback_s,
            rejected_plans: self.rejected_plans.total(),
            plans_installed: self.plans_installed,
            cost_usd,
        }
    }

    pub(crate) fn close(&mut self, ctrl: &OnboardController) {
        self.final_rule = ctrl.last_rule();
    }
}

#[cfg(test)]
mod tests {
    use std::sync::{Arc, Mutex};

    use ems_onboard::{ControllerConfig, FallbackReason, Mode, OnboardController, Split};
    use tracing::{Level, Subscriber};
    use tracing_subscriber::layer::{Context, Layer, SubscriberExt};

    use super::TripLog;

    /// Records the level of every event.
    struct Levels(Arc<Mutex<Vec<Level>>>);

    impl<S: Subscriber> Layer<S> for Levels {
        fn on_event(&self, event: &tracing::Event<'_>, _: Context<'_, S>) {
            self.0.lock().unwrap().push(*event.metadata().level());
        }
    }

    fn pure_rule(reason: FallbackReason) -> Split {
        Split {
            p_bat_w: 0.0,
            p_sc_w: 0.0,
            p_unserved_w: 0.0,
            mode: Mode::PureRule(reason),
            limited: false,
        }
    }

    fn levels_of(f: impl FnOnce(&mut TripLog, &OnboardController)) -> Vec<Level> {
        let levels = Arc::new(Mutex::new(Vec::new()));
        let subscriber = tracing_subscriber::registry().with(Levels(levels.clone()));
        let ctrl = OnboardController::new(ControllerConfig::default()).unwrap();
        let mut log = TripLog::new("bus-1");
        tracing::subscriber::with_default(subscriber, || f(&mut log, &ctrl));
        let got = levels.lock().unwrap().clone();
        got
    }

    #[test]
    fn waiting_for_the_first_plan_is_info_and_losing_the_plan_is_a_warning() {
        // Before any plan: the normal start of a trip.
        let levels = levels_of(|log, ctrl| {
            log.account(&pure_rule(FallbackReason::NoPlan), ctrl, 0.0, 1.0);
            log.account(&pure_rule(FallbackReason::NoPlan), ctrl, 1.0, 1.0);
        });
        assert_eq!(levels, vec![Level::INFO]);
        assert_eq!(
            levels_of(|log, ctrl| {
                log.plans_installed = 1;
                log.account(&pure_rule(FallbackReason::NoPlan), ctrl, 90.0, 1.0);
            }),
            vec![Level::WARN]
        );
        // Any other reason is a warning even before the first plan.
        let other = levels_of(|log, ctrl| {
            log.account(&pure_rule(FallbackReason::Expired), ctrl, 0.0, 1.0);
        });
        assert_eq!(other, vec![Level::WARN]);
    }
}
