//! The onboard 1 Hz power-split controller of the cloud-planned energy management strategy
//! (paper §3.2.2-3.2.3, Fig. 12).
//!
//! # What
//! Every 60 s the cloud runs a dynamic programme (DP) over the *predicted* demand of the next
//! 1200 s and sends the bus a [`Reference`]: per-second reference powers `P_demand_ref`,
//! `P_bat_ref`, `P_sc_ref`, plus a linear [`Rule`] `P_sc = a·P_demand + b` fitted to the DP
//! result. Onboard, once a second, the [`OnboardController`] splits the *actual* demand between
//! the battery and the supercapacitor (SC):
//!
//! * **Following the reference** ([`follow_reference`]): the prediction error
//!   `ΔP = P_demand − P_demand_ref` (eq. 30) is split by the rule's slope,
//!   `ΔP_sc = a·ΔP`, `ΔP_bat = ΔP − ΔP_sc`, and added to the reference (eq. 31-32). Two
//!   guards keep the SC inside its window: below `soc_sc_low` (51 %) a positive `ΔP` (more
//!   discharge) and above `soc_sc_high` (99 %) a negative `ΔP` (more charge) go entirely to
//!   the battery.
//! * **Pure rule** ([`pure_rule`]): without a valid reference (no plan yet, plan expired,
//!   cloud unreachable) the controller applies `P_sc = a·P_demand + b` directly with the last
//!   rule it received, or [`ControllerConfig::default_rule`] if it never received one. The
//!   guards become "the SC may not discharge below 51 %, may not charge above 99 %".
//!
//! Either way the result is then clipped to the hard [`PowerLimits`] of this second, the
//! battery taking the remainder; what neither store can take is reported as
//! [`Split::p_unserved_w`] (traction power limited, or regenerative surplus sent to the
//! friction brakes). So `P_bat + P_sc + P_unserved = P_demand` always holds.
//!
//! # Trusting no plan
//! A plan from the cloud is installed only through [`OnboardController::offer`], which runs
//! the acceptance check [`PlanEnvelope::check`] once per plan: every value finite and possible
//! for *this* bus — powers inside the stores' ranges, the profiles balanced, the SOC
//! trajectory and the guards inside the hard window, the rule's slope and intercept inside
//! bounds derived from the vehicle, the step, validity and start sane. The envelope's physical
//! bounds come from the caller (`ems_plant::Plant::envelope`); each refusal is a typed
//! [`ReferenceError`] with a stable [`ReferenceError::reason`] code.
//!
//! # Why it looks like this
//! The controller runs on the vehicle control unit, so it is tiny (it depends on `serde`
//! only), never allocates in [`OnboardController::step`], never panics and never emits NaN:
//! a non-finite measurement or invalid limits put it in a documented
//! [`Mode::BatteryOnly`] state instead (see [`Fault`]). All logic is available as pure
//! functions so that simulators and the stand-alone rule-based strategy of §4.5 can use the
//! very same code without the state machine.
//!
//! # Conventions
//! SI units, with the unit in the field name (`_w` watts, `_s` seconds). Positive power
//! discharges a store (supplies the motor), negative power charges it;
//! `P_demand = P_bat + P_sc` at the DC bus. SOC values are fractions in `[0, 1]`.
//!
//! # Example
//! ```
//! use ems_onboard::{
//!     ControllerConfig, Mode, OnboardController, PlanEnvelope, PlanOffer, PowerLimits,
//!     Reference, Rule,
//! };
//!
//! let mut ctl = OnboardController::new(ControllerConfig::default()).unwrap();
//! // What this bus's stores can do (the caller derives it from its physics).
//! let envelope = PlanEnvelope {
//!     p_bat_min_w: -336_300.0,
//!     p_bat_max_w: 860_400.0,
//!     p_sc_min_w: -467_700.0,
//!     p_sc_max_w: 439_500.0,
//!     soc_sc_min: 0.50,
//!     soc_sc_max: 0.99,
//!     dt_s: 1.0,
//!     position_min_s: 0.0,
//!     position_max_s: None,
//!     tolerances: Default::default(),
//! };
//! let rule = Rule { slope: 0.6, intercept_w: -2_000.0 };
//! let reference = Reference {
//!     start_s: 0.0,
//!     dt_s: 1.0,
//!     valid_for_s: 60.0,
//!     p_demand_ref_w: vec![50_000.0; 1200],
//!     p_bat_ref_w: vec![20_000.0; 1200],
//!     p_sc_ref_w: vec![30_000.0; 1200],
//!     rule: Some(rule),
//! };
//! let offer = PlanOffer { reference, soc_sc_ref: None, guards: None };
//! ctl.offer(offer, &envelope, 0.0).unwrap();
//! let limits = PowerLimits::new(-150_000.0, 400_000.0, -300_000.0, 300_000.0).unwrap();
//! // The actual demand is 10 kW above the plan: the SC takes 0.6 of the difference.
//! let split = ctl.step(5.0, 60_000.0, 0.8, &limits);
//! assert_eq!(split.mode, Mode::FollowReference);
//! assert_eq!(split.p_sc_w, 36_000.0);
//! assert_eq!(split.p_bat_w, 24_000.0);
//! assert_eq!(split.p_unserved_w, 0.0);
//! ```

#![deny(missing_docs)]

mod config;
mod controller;
mod envelope;
mod limits;
mod reference;
mod split;

pub use config::{ConfigError, ControllerConfig, Rule, SocGuards};
pub use controller::{OnboardController, RuleOrigin};
pub use envelope::{EnvelopeError, PlanEnvelope, PlanOffer, PlanTolerances};
pub use limits::{GuardPower, LimitsError, PowerLimits, Store};
pub use reference::{Reference, ReferenceError, ReferencePoint};
pub use split::{follow_reference, pure_rule, FallbackReason, Fault, Mode, Split};
