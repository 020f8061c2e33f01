//! [`DpSetup`]: everything of a solve that depends only on the bus, the grids
//! and the time step — the supercapacitor table and the certificate data —
//! built once and shared by every solve and every table made with it.
//!
//! The cloud solves one table per (route, load, battery state) with the same
//! bus and grid; rebuilding ~110 k (state, control) cells for each of them was
//! a tenth of the certified solve's time. [`DpSetup::shared`] keeps the last
//! few setups of the process, so the free [`crate::solve`] reuses them too.

use std::sync::{Arc, Mutex};

use hess_model::BusModel;

use crate::config::{DpConfig, DpError, DpGrid, SolveOptions};
use crate::solver::{DpProblem, ValueTable};

/// Unit round-off of f64 (half an ulp of 1).
const U: f64 = f64::EPSILON / 2.0;

/// What a fixed (state, control) pair does, independent of time: computed once.
#[derive(Debug)]
pub(crate) struct ScTable {
    /// Feasible controls of state i are `lo[i]..hi[i]` (contiguous: current,
    /// power and next-state limits are all monotone in P_sc).
    pub(crate) lo: Vec<u32>,
    pub(crate) hi: Vec<u32>,
    /// Left grid index of the next state, its interpolation weight, and the
    /// supercapacitor's share of the stage cost (loss + window penalty), at i*nc + j.
    pub(crate) idx: Vec<u32>,
    pub(crate) w: Vec<f64>,
    pub(crate) cost: Vec<f64>,
}

impl ScTable {
    fn bytes(&self) -> usize {
        (self.lo.len() + self.hi.len() + self.idx.len()) * 4 + (self.w.len() + self.cost.len()) * 8
    }
}

/// Per-state facts the convexity certificate needs (see `kernel`), measured
/// once per table.
///
/// The certificate splits a control's supercapacitor cost as
/// `cost = L + PEN(pos)`, with PEN the window penalty as a function of the
/// next grid position (piecewise linear, slopes −w, 0, +w per grid step) and
/// `L = cost − PEN(pos)` — by definition, so the split is exact whatever the
/// model's penalty; L is the loss up to the rounding of the penalty. PEN then
/// joins the next values on the next-state side, where its slopes are known.
/// All curvature bounds include the rounding of their own computation, so
/// they bound the exact second differences of the doubles the kernel uses.
#[derive(Debug)]
pub(crate) struct CertData {
    /// State may be certified by the scalar kernel: at least 3 feasible
    /// controls, finite L and position, next index non-increasing in j.
    pub(crate) ok: Vec<bool>,
    /// State may be certified by the 16-control AVX-512 window: `ok`, at least
    /// 16 controls, and any 8 neighbouring controls reach at most 16 grid points.
    pub(crate) ok16: Vec<bool>,
    /// Lower bound of the second difference in j of L.
    pub(crate) l_curv: Vec<f64>,
    /// Lower / upper bound of the second difference in j of the next position.
    pub(crate) pos_curv_min: Vec<f64>,
    pub(crate) pos_curv_max: Vec<f64>,
    /// Next-grid index of the last / first feasible control (the farthest
    /// intervals a right / left side can reach).
    pub(crate) mfar_r: Vec<u32>,
    pub(crate) mfar_l: Vec<u32>,
    /// Levels of the per-step sparse table of slopes: 2^levels exceeds the
    /// longest index span of any state.
    pub(crate) levels: usize,
    /// PEN's slope per grid step outside the soft window, USD.
    pub(crate) pen_w: f64,
    /// Soft window in grid units.
    pub(crate) win_lo: f64,
    pub(crate) win_hi: f64,
    /// Bound on the rounding of `cost − PEN(pos)` and of PEN itself, USD.
    pub(crate) pen_eps: f64,
}

impl CertData {
    /// PEN at grid position `pos`, USD.
    #[inline(always)]
    pub(crate) fn pen_at(&self, pos: f64) -> f64 {
        let a = self.win_lo - pos;
        let b = pos - self.win_hi;
        self.pen_w * ((if a > 0.0 { a } else { 0.0 }) + (if b > 0.0 { b } else { 0.0 }))
    }

    /// L = cost − PEN(pos) of a (state, control), from its table cell.
    #[inline(always)]
    pub(crate) fn l_at(&self, cost: f64, pos: f64) -> f64 {
        cost - self.pen_at(pos)
    }

    /// Largest slope of PEN (per grid step) on positions up to `p`.
    #[inline(always)]
    pub(crate) fn pen_slope_max_below(&self, p: f64) -> f64 {
        if p > self.win_hi {
            self.pen_w
        } else if p > self.win_lo {
            0.0
        } else {
            -self.pen_w
        }
    }

    /// Smallest slope of PEN (per grid step) on positions from `p` on.
    #[inline(always)]
    pub(crate) fn pen_slope_min_above(&self, p: f64) -> f64 {
        if p < self.win_lo {
            -self.pen_w
        } else if p < self.win_hi {
            0.0
        } else {
            self.pen_w
        }
    }

    /// Lower bound of the second difference of `L + s·pos` at state `i`.
    #[inline(always)]
    pub(crate) fn curv_lb(&self, i: usize, s: f64) -> f64 {
        let p = if s > 0.0 {
            self.pos_curv_min[i]
        } else {
            self.pos_curv_max[i]
        };
        self.l_curv[i] + s * p
    }

    fn bytes(&self) -> usize {
        self.ok.len() * 2
            + (self.l_curv.len() + self.pos_curv_min.len() + self.pos_curv_max.len()) * 8
            + (self.mfar_r.len() + self.mfar_l.len()) * 4
    }
}

/// The part of a DP that depends only on the bus, the grids and the time step:
/// state and control grids, the supercapacitor table and the certificate data.
///
/// Build it once ([`DpSetup::new`], or [`DpSetup::shared`] to reuse one the
/// process already has) and solve any number of problems with it; the tables
/// share it through an [`Arc`]. It is immutable, hence `Send + Sync`.
#[derive(Debug)]
pub struct DpSetup {
    pub(crate) model: BusModel,
    pub(crate) grid: DpGrid,
    pub(crate) dt_s: f64,
    pub(crate) soc_grid: Vec<f64>,
    pub(crate) p_sc_grid: Vec<f64>,
    pub(crate) sc: ScTable,
    pub(crate) cert: CertData,
}

/// Setups [`DpSetup::shared`] keeps (most recently used first): a service has
/// one bus model and one grid; tests and studies a handful.
const SHARED_SETUPS: usize = 4;

static SHARED: Mutex<Vec<Arc<DpSetup>>> = Mutex::new(Vec::new());

/// [`DpSetup::shared`] on the cache `cache` (a test can use its own).
fn shared_in(
    cache: &Mutex<Vec<Arc<DpSetup>>>,
    model: &BusModel,
    config: &DpConfig,
) -> Result<Arc<DpSetup>, DpError> {
    config.validate()?;
    // A poisoned lock only means another thread panicked while holding it; the
    // list is still a valid cache.
    let lookup = |list: &mut Vec<Arc<DpSetup>>| {
        let pos = list.iter().position(|s| s.fits(model, config))?;
        let s = list.remove(pos);
        list.insert(0, s.clone());
        Some(s)
    };
    if let Some(s) = lookup(&mut cache.lock().unwrap_or_else(|e| e.into_inner())) {
        return Ok(s);
    }
    // Built without the lock: other threads' solves need not wait. Two threads
    // may build the same setup at once; the first to insert it wins, so every
    // caller ends up sharing one.
    let built = Arc::new(DpSetup::build(model, config));
    let mut list = cache.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(s) = lookup(&mut list) {
        return Ok(s);
    }
    list.insert(0, built.clone());
    list.truncate(SHARED_SETUPS);
    Ok(built)
}
impl DpSetup {
    /// Builds the setup for `model` and the grid and time step of `config`
    /// (its terminal condition is a per-solve setting and is not used).
    pub fn new(model: &BusModel, config: &DpConfig) -> Result<Arc<Self>, DpError> {
        config.validate()?;
        Ok(Arc::new(Self::build(model, config)))
    }

    /// [`DpSetup::new`], reusing the setup of an earlier call with the same
    /// model, grid and time step if the process still keeps it (the last
    /// four are kept).
    pub fn shared(model: &BusModel, config: &DpConfig) -> Result<Arc<Self>, DpError> {
        shared_in(&SHARED, model, config)
    }

    /// Whether this setup is the one for `model` and `config`'s grid and time step.
    pub fn fits(&self, model: &BusModel, config: &DpConfig) -> bool {
        self.grid == config.grid
            && self.dt_s.to_bits() == config.dt_s.to_bits()
            && (std::ptr::eq(&self.model, model) || self.model == *model)
    }

    /// Solves `problem` with this setup. `problem.model` and `config`'s grid
    /// and time step must be the setup's ([`DpError::BadInput`] /
    /// [`DpError::BadConfig`] otherwise).
    pub fn solve(
        self: &Arc<Self>,
        problem: &DpProblem<'_>,
        config: &DpConfig,
        options: &SolveOptions,
    ) -> Result<ValueTable, DpError> {
        config.validate()?;
        if config.grid != self.grid || config.dt_s.to_bits() != self.dt_s.to_bits() {
            return Err(DpError::BadConfig {
                field: "grid/dt_s",
                reason: "differ from the grid and time step the DpSetup was built for".into(),
            });
        }
        if !(std::ptr::eq(&self.model, problem.model) || self.model == *problem.model) {
            return Err(DpError::BadInput {
                field: "model",
                reason: "differs from the bus model the DpSetup was built for".into(),
            });
        }
        crate::solver::solve_on(self, problem, config, options)
    }

    /// The bus model.
    pub fn model(&self) -> &BusModel {
        &self.model
    }

    /// SOC_sc grid points.
    pub fn soc_grid(&self) -> &[f64] {
        &self.soc_grid
    }

    /// Supercapacitor power levels, W.
    pub fn p_sc_grid(&self) -> &[f64] {
        &self.p_sc_grid
    }

    /// Bytes the setup holds (the supercapacitor table, the certificate data
    /// and the grids). Shared by every table solved with it, so counted here
    /// once and not in [`ValueTable::memory_bytes`].
    pub fn memory_bytes(&self) -> usize {
        std::mem::size_of::<Self>()
            + self.sc.bytes()
            + self.cert.bytes()
            + (self.soc_grid.len() + self.p_sc_grid.len()) * 8
    }

    pub(crate) fn grid_step(&self) -> f64 {
        let n = self.soc_grid.len();
        (self.soc_grid[n - 1] - self.soc_grid[0]) / (n - 1) as f64
    }

    fn build(model: &BusModel, config: &DpConfig) -> Self {
        let g = &config.grid;
        let ns = g.soc_sc_points;
        let nc = g.control_levels;
        let dx = (g.soc_sc_max - g.soc_sc_min) / (ns - 1) as f64;
        let soc_grid: Vec<f64> = (0..ns).map(|i| g.soc_sc_min + dx * i as f64).collect();
        let sc = &model.supercap;
        let i_max = sc.params().max_current_a;
        let p_sc_max = g.p_sc_max_w.unwrap_or_else(|| sc.power_w(1.0, i_max));
        let half = (nc / 2) as f64;
        let p_sc_grid: Vec<f64> = (0..nc)
            .map(|j| p_sc_max * (j as f64 - half) / half)
            .collect();
        let table = build_sc_table(model, config, &soc_grid, &p_sc_grid, dx);
        let cert = build_cert(model, &table, &soc_grid, nc, dx);
        Self {
            model: model.clone(),
            grid: g.clone(),
            dt_s: config.dt_s,
            soc_grid,
            p_sc_grid,
            sc: table,
            cert,
        }
    }
}

fn build_sc_table(
    model: &BusModel,
    config: &DpConfig,
    soc_grid: &[f64],
    p_sc_grid: &[f64],
    dx: f64,
) -> ScTable {
    let ns = soc_grid.len();
    let nc = p_sc_grid.len();
    let sc = &model.supercap;
    let r = sc.resistance_ohm();
    let window = model.sc_soft_window();
    let dt = config.dt_s;
    let x0 = soc_grid[0];
    let mut t = ScTable {
        lo: vec![0; ns],
        hi: vec![0; ns],
        idx: vec![0; ns * nc],
        w: vec![0.0; ns * nc],
        cost: vec![f64::INFINITY; ns * nc],
    };
    for (i, &x) in soc_grid.iter().enumerate() {
        let (mut lo, mut hi) = (nc, 0);
        for (j, &p) in p_sc_grid.iter().enumerate() {
            let Ok(cur) = sc.current_a(x, p) else {
                continue;
            };
            let xn = sc.next_soc(x, cur, dt);
            let pos = (xn - x0) / dx;
            if !(pos >= -1e-9 && pos <= (ns - 1) as f64 + 1e-9) {
                continue;
            }
            let m = (pos.floor().max(0.0) as usize).min(ns - 2);
            let q = i * nc + j;
            t.idx[q] = m as u32;
            t.w[q] = (pos - m as f64).clamp(0.0, 1.0);
            t.cost[q] = model.cost.loss_usd(cur, r, dt) + model.cost.sc_penalty_usd(xn, window);
            lo = lo.min(j);
            hi = hi.max(j + 1);
        }
        t.lo[i] = lo.min(hi) as u32;
        t.hi[i] = hi as u32;
    }
    t
}

/// Measures, per state, what the certificate needs (see [`CertData`]).
fn build_cert(model: &BusModel, st: &ScTable, soc_grid: &[f64], nc: usize, dx: f64) -> CertData {
    let ns = soc_grid.len();
    let x0 = soc_grid[0];
    let window = model.sc_soft_window();
    // PEN's slope: the model's penalty is w · slack(SOC) (hess_model), so w·dx
    // per grid step. Were it another shape, the split would still be exact
    // (L absorbs the difference) and only L's curvature would tell.
    let pen_w = model.params().cost.w_sc_usd_per_soc.abs() * dx;
    let win_lo = (window.0 - x0) / dx;
    let win_hi = (window.1 - x0) / dx;
    let mut c = CertData {
        ok: vec![false; ns],
        ok16: vec![false; ns],
        l_curv: vec![f64::NEG_INFINITY; ns],
        pos_curv_min: vec![f64::NEG_INFINITY; ns],
        pos_curv_max: vec![f64::INFINITY; ns],
        mfar_r: vec![0; ns],
        mfar_l: vec![0; ns],
        levels: 1,
        pen_w,
        win_lo,
        win_hi,
        pen_eps: 0.0,
    };
    // PEN over the grid is at most its value at an end; each of its few
    // operations and the subtraction in L round by u of that or of the cost.
    let pen_max = c.pen_at(0.0).max(c.pen_at((ns - 1) as f64));
    let cost_max = st
        .cost
        .iter()
        .filter(|v| v.is_finite())
        .fold(0.0f64, |a, &v| a.max(v.abs()));
    c.pen_eps = 8.0 * U * (pen_max + cost_max) + f64::MIN_POSITIVE;
    let mut maxspan = 2usize;
    for i in 0..ns {
        let (lo, hi) = (st.lo[i] as usize, st.hi[i] as usize);
        if hi <= lo {
            continue;
        }
        let row = i * nc;
        c.mfar_r[i] = st.idx[row + hi - 1];
        c.mfar_l[i] = st.idx[row + lo];
        if hi < lo + 3 {
            continue;
        }
        let pos = |j: usize| st.idx[row + j] as f64 + st.w[row + j];
        let l = |j: usize| c.l_at(st.cost[row + j], pos(j));
        let mut ok = (lo + 1..hi).all(|j| st.idx[row + j] <= st.idx[row + j - 1]);
        let (mut lc, mut pmin, mut pmax) = (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for j in lo + 1..hi - 1 {
            let d2l = (l(j + 1) - l(j)) - (l(j) - l(j - 1));
            let d2p = (pos(j + 1) - pos(j)) - (pos(j) - pos(j - 1));
            ok &= d2l.is_finite() && d2p.is_finite();
            lc = lc.min(d2l);
            pmin = pmin.min(d2p);
            pmax = pmax.max(d2p);
        }
        let (mut lmax, mut posmax) = (0.0f64, 0.0f64);
        for j in lo..hi {
            lmax = lmax.max(l(j).abs());
            posmax = posmax.max(pos(j).abs());
        }
        // A computed second difference of values up to M is within 4·u·M of
        // the exact one; 16·u·M bounds it with room for this arithmetic too.
        let l_curv = lc - 16.0 * U * lmax;
        let pmin = pmin - 16.0 * U * posmax;
        let pmax = pmax + 16.0 * U * posmax;
        ok &= l_curv.is_finite() && pmin.is_finite() && pmax.is_finite();
        if !ok {
            continue;
        }
        c.l_curv[i] = l_curv;
        c.pos_curv_min[i] = pmin;
        c.pos_curv_max[i] = pmax;
        c.ok[i] = true;
        // An 8-lane half of the AVX-512 window reads the next values of its
        // lanes from two contiguous 8-value loads starting at the half's
        // smallest index: every lane's m and m+1 must lie within those 16.
        c.ok16[i] =
            hi >= lo + 16 && (lo..=hi - 8).all(|j| st.idx[row + j] + 1 - st.idx[row + j + 7] < 16);
        maxspan = maxspan.max((st.idx[row + lo] - st.idx[row + hi - 1]) as usize + 2);
    }
    while (1usize << c.levels) <= maxspan {
        c.levels += 1;
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shared_setup_is_built_once_and_the_least_recent_is_dropped() {
        let cache = Mutex::new(Vec::new());
        let model = BusModel::default();
        let cfg = DpConfig::default();
        let a = shared_in(&cache, &model, &cfg).unwrap();
        let b = shared_in(&cache, &model.clone(), &cfg).unwrap();
        assert!(Arc::ptr_eq(&a, &b));
        // SHARED_SETUPS other grids push it out; then it is built anew.
        for extra in 0..SHARED_SETUPS {
            let mut other = cfg.clone();
            other.grid.soc_sc_points = 21 + 2 * extra;
            other.grid.control_levels = 11;
            shared_in(&cache, &model, &other).unwrap();
        }
        let c = shared_in(&cache, &model, &cfg).unwrap();
        assert!(!Arc::ptr_eq(&a, &c));
        assert!(c.fits(&model, &cfg));
    }
}
