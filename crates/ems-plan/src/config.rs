//! The planner's settings, with the paper's defaults (one definition, imported everywhere).

use ems_api::{PlanningMode, PLAN_HORIZON_S, PLAN_VALID_FOR_S};
use ems_dp::DpConfig;
use ems_onboard::SocGuards;
use serde::{Deserialize, Serialize};

use crate::error::PlanError;

/// Below this standard deviation of a horizon's demand, W, the rule fit is singular (a bus
/// standing at a terminus): the previous rule is kept.
pub const MIN_DEMAND_STD_W: f64 = 1_000.0;

/// Everything the pipeline needs besides the bus model.
///
/// Defaults: the paper's receding 1200 s horizon re-planned every 60 s (§3.2.1), the DP grid
/// and terminal condition of [`DpConfig::default`], the onboard guards 51 % / 99 % (§3.2.3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlannerConfig {
    /// DP grid, terminal condition and time step.
    pub dp: DpConfig,
    /// Shared full-trip tables or a receding DP per plan.
    pub mode: PlanningMode,
    /// Planning horizon, steps of the drive cycle (= s at 1 Hz).
    pub horizon_s: usize,
    /// How long a plan is followed before the bus asks again, s.
    pub valid_for_s: f64,
    /// Below this standard deviation of the horizon's demand, W, the rule fit is singular.
    pub min_demand_std_w: f64,
    /// SOC_sc guards sent with the rule.
    pub guards: SocGuards,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            dp: DpConfig::default(),
            mode: PlanningMode::Receding,
            horizon_s: PLAN_HORIZON_S,
            valid_for_s: PLAN_VALID_FOR_S,
            min_demand_std_w: MIN_DEMAND_STD_W,
            guards: SocGuards::DEFAULT,
        }
    }
}

impl PlannerConfig {
    /// Checks every setting once, naming the first bad one.
    pub fn validate(&self) -> Result<(), PlanError> {
        self.dp.validate()?;
        let bad = |field, reason: String| Err(PlanError::BadConfig { field, reason });
        if self.horizon_s == 0 {
            return bad("horizon_s", "must be >= 1 step".into());
        }
        if !(self.valid_for_s.is_finite() && self.valid_for_s > 0.0) {
            return bad(
                "valid_for_s",
                format!("{} must be a finite duration > 0 s", self.valid_for_s),
            );
        }
        if !(self.min_demand_std_w.is_finite() && self.min_demand_std_w >= 0.0) {
            return bad(
                "min_demand_std_w",
                format!("{} must be finite and >= 0 W", self.min_demand_std_w),
            );
        }
        self.guards.validate().map_err(|e| PlanError::BadConfig {
            field: "guards",
            reason: e.to_string(),
        })
    }
}
