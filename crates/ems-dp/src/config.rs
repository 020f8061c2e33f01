//! Grid and solver settings (paper §3.2.1; README "Conventions and defaults").

use serde::{Deserialize, Serialize};

/// Most supercapacitor power levels of a grid (a value table stores control indices as u16).
pub const MAX_CONTROL_LEVELS: usize = 65_533;

/// The discretisation of state and control.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DpGrid {
    /// Lowest SOC_sc on the grid (below the 0.50 window, so slack states exist).
    pub soc_sc_min: f64,
    /// Highest SOC_sc on the grid.
    pub soc_sc_max: f64,
    /// Number of SOC_sc grid points (551 = 0.1 % steps over 45-100 %).
    pub soc_sc_points: usize,
    /// Number of supercapacitor power levels (odd, so that P_sc = 0 is one of them).
    pub control_levels: usize,
    /// Largest |P_sc| on the control grid, W. `None`: what the pack delivers at
    /// full SOC and full current (≈ 439.5 kW for the default pack).
    pub p_sc_max_w: Option<f64>,
}

impl Default for DpGrid {
    fn default() -> Self {
        Self {
            soc_sc_min: 0.45,
            soc_sc_max: 1.00,
            soc_sc_points: 551,
            control_levels: 201,
            p_sc_max_w: None,
        }
    }
}

/// How the end of the profile is valued (the charge-sustaining condition
/// towards the fixed target `SOC_sc_target`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum TerminalCondition {
    /// Price the end state at what it costs to bring SOC_sc back to the target
    /// at `power_w` from (or into) the battery while the bus stands, with the
    /// same cost model. This is exactly the settlement the strategies are
    /// compared on (§4.5), so the DP minimises the settled cost.
    Settlement { power_w: f64 },
    /// A linear penalty on the shortfall below the target, USD per unit SOC.
    Penalty { weight_usd_per_soc: f64 },
}

/// Everything the solver needs besides the problem itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DpConfig {
    /// State and control grids.
    pub grid: DpGrid,
    /// Charge-sustaining terminal condition towards the target.
    pub terminal: TerminalCondition,
    /// Time step, s.
    pub dt_s: f64,
}

impl Default for DpConfig {
    fn default() -> Self {
        Self {
            grid: DpGrid::default(),
            terminal: TerminalCondition::Settlement {
                power_w: hess_model::SETTLEMENT_POWER_W,
            },
            dt_s: 1.0,
        }
    }
}

/// Which backward-pass kernel computes the minimum over the controls.
///
/// Every kernel gives the same value table, bit for bit: they evaluate the
/// same cost expression, in the same order, and differ only in *which*
/// controls they must evaluate to know the minimum. The choice is a speed
/// setting, never a change of results, so it is not part of [`DpConfig`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Kernel {
    /// Every feasible control of every state: the reference, and the fallback.
    Exhaustive,
    /// A window of controls around the neighbouring state's best control, and a
    /// convexity certificate that nothing outside it is better (a side is
    /// scanned in full when the certificate fails). Portable scalar code.
    Certified,
    /// [`Kernel::Certified`] with a 16-control AVX-512 window. Solving with it
    /// on a CPU without AVX-512F is an error ([`DpError::BadConfig`]).
    CertifiedAvx512,
    /// The fastest kernel this CPU runs: [`Kernel::CertifiedAvx512`] where
    /// AVX-512F is detected at run time, else [`Kernel::Certified`].
    #[default]
    Auto,
}

impl Kernel {
    /// Every kernel this CPU can run, the reference first ([`Kernel::Auto`]
    /// is not listed: it is one of the others).
    pub fn available() -> Vec<Kernel> {
        let mut v = vec![Kernel::Exhaustive, Kernel::Certified];
        if crate::kernel::avx512_detected() {
            v.push(Kernel::CertifiedAvx512);
        }
        v
    }

    /// The kernel [`Kernel::Auto`] stands for on this CPU (others: themselves).
    pub fn resolve(self) -> Kernel {
        match self {
            Kernel::Auto if crate::kernel::avx512_detected() => Kernel::CertifiedAvx512,
            Kernel::Auto => Kernel::Certified,
            k => k,
        }
    }

    /// Short stable name: `exhaustive`, `certified`, `certified-avx512`
    /// (`Auto` is named after what it resolves to).
    pub fn name(self) -> &'static str {
        match self.resolve() {
            Kernel::Exhaustive => "exhaustive",
            Kernel::Certified => "certified",
            _ => "certified-avx512",
        }
    }
}

/// How one solve uses threads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Parallelism {
    /// The whole solve on the calling thread. The default: a service that runs
    /// many solves at once (one per rayon worker) gets the most solves per
    /// second this way, because no step waits for other threads.
    #[default]
    Serial,
    /// Each step's states split into contiguous blocks on the current rayon
    /// pool (run inside `ThreadPool::install` to choose it). Lowers the latency
    /// of a *single* solve on an otherwise idle machine; costs throughput when
    /// several solves already keep the cores busy (a fork-join per step).
    States,
}

/// How to run a solve: speed settings that never change the result.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SolveOptions {
    /// Backward-pass kernel.
    pub kernel: Kernel,
    /// Threads of one solve.
    pub parallelism: Parallelism,
}

/// Why a plan could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DpError {
    #[error("DP setting `{field}`: {reason}")]
    BadConfig { field: &'static str, reason: String },
    #[error("DP input `{field}`: {reason}")]
    BadInput { field: &'static str, reason: String },
    #[error("no feasible control at step {step} from SOC_sc {soc_sc:.4}: demand {p_demand_w:.0} W is beyond both stores")]
    NoFeasibleControl {
        step: usize,
        soc_sc: f64,
        p_demand_w: f64,
    },
}

impl DpConfig {
    /// Checks the settings once.
    pub fn validate(&self) -> Result<(), DpError> {
        let g = &self.grid;
        let bad = |field, reason: String| Err(DpError::BadConfig { field, reason });
        if !(g.soc_sc_min.is_finite()
            && g.soc_sc_max.is_finite()
            && 0.0 <= g.soc_sc_min
            && g.soc_sc_min < g.soc_sc_max
            && g.soc_sc_max <= 1.0)
        {
            return bad(
                "grid.soc_sc_min/soc_sc_max",
                format!(
                    "need 0 <= min < max <= 1, got [{}, {}]",
                    g.soc_sc_min, g.soc_sc_max
                ),
            );
        }
        if !(3..=100_000).contains(&g.soc_sc_points) {
            return bad(
                "grid.soc_sc_points",
                format!("{} must be in 3..=100000", g.soc_sc_points),
            );
        }
        // The table stores each state's optimal control as a u16 (u16::MAX: none).
        if !(3..=MAX_CONTROL_LEVELS).contains(&g.control_levels)
            || g.control_levels.is_multiple_of(2)
        {
            return bad(
                "grid.control_levels",
                format!(
                    "{} must be odd and in 3..={MAX_CONTROL_LEVELS} (P_sc = 0 must be on the grid)",
                    g.control_levels
                ),
            );
        }
        if let Some(p) = g.p_sc_max_w {
            if !(p.is_finite() && p > 0.0) {
                return bad("grid.p_sc_max_w", format!("{p} must be finite and > 0"));
            }
        }
        match self.terminal {
            TerminalCondition::Settlement { power_w }
                if !(power_w.is_finite() && power_w > 0.0) =>
            {
                return bad(
                    "terminal.power_w",
                    format!("{power_w} must be finite and > 0"),
                );
            }
            TerminalCondition::Penalty {
                weight_usd_per_soc: w,
            } if !(w.is_finite() && w >= 0.0) => {
                return bad(
                    "terminal.weight_usd_per_soc",
                    format!("{w} must be finite and >= 0"),
                );
            }
            _ => {}
        }
        if !(self.dt_s.is_finite() && self.dt_s > 0.0) {
            return bad("dt_s", format!("{} must be finite and > 0", self.dt_s));
        }
        Ok(())
    }

    /// The same settings with `factor` times finer grids (for refinement studies).
    pub fn refined(&self, factor: usize) -> Self {
        let mut c = self.clone();
        c.grid.soc_sc_points = (self.grid.soc_sc_points - 1) * factor + 1;
        c.grid.control_levels = (self.grid.control_levels - 1) * factor + 1;
        c
    }
}
