//! Why a plan could not be made.

use ems_dp::DpError;

/// A planning failure; `field` names the input to blame.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// A setting of [`crate::PlannerConfig`] is invalid.
    #[error("planner setting `{field}`: {reason}")]
    BadConfig { field: &'static str, reason: String },
    /// An input of the plan (position, state, condition) is outside what can be planned.
    #[error("`{field}`: {reason}")]
    BadInput { field: &'static str, reason: String },
    /// The DP refused the problem or found no feasible control.
    #[error("{0}")]
    Dp(#[from] DpError),
}
