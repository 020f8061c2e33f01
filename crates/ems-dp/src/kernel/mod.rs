//! The backward pass's inner loop: for each state of one step, the minimum over
//! the controls of stage cost + interpolated cost-to-go,
//!
//! ```text
//! c(i, j) = bat(j) + sc(i, j) + next[m] + w·(next[m+1] − next[m]),   m = idx(i, j),
//! ```
//!
//! computed by every kernel with the same expression in the same order, so
//! each c is the same double everywhere and the minimum is too: kernels differ
//! only in which controls they must evaluate to *know* the minimum.
//!
//! # The certified kernel
//!
//! The best control moves little from one state to the next, so a window of a
//! few controls around the previous state's best one almost always holds the
//! minimum. That alone is a heuristic (the policy is not monotone on real
//! cycles, and the cost has several local minima in up to 1 % of the states:
//! study `dp-speed`); a **certificate** turns it into an exact method. For
//! the controls right of a boundary control b (the left side is the mirror
//! image), write pos = m + w for the next state's grid position (it falls as j
//! grows) and move the window penalty to the next-state side:
//!
//! ```text
//! c(j) = bat(j) + L(j) + W(pos(j)),   W = V + PEN   (V: interpolated next row)
//! ```
//!
//! (L, the rest of the supercapacitor cost, is the loss; see `setup::CertData`.)
//!
//! Every control j ≥ b reaches only positions pos ≤ P = idx(b) + 1, on grid
//! intervals idx(last control) ..= P − 1. If s is the largest slope of W on
//! those intervals (a sparse table of the next row's slopes gives it in O(1);
//! the penalty's slope is known: −w, 0 or +w), then W(pos) ≥ W(P) + s·(pos − P)
//! and
//!
//! ```text
//! c(j) ≥ f(j) + W(P) − s·P,    f(j) = bat(j) + L(j) + s·pos(j).
//! ```
//!
//! f is convex in j when bat_curv + L_curv + s·pos_curv ≥ 0 (the battery's
//! curvature is measured once per step, the state's once per table, all as
//! bounds that include their own rounding). A convex f with f(b+1) ≥ f(b) is
//! non-decreasing from b on, so f(b) + W(P) − s·P bounds every control of the
//! side. If that bound exceeds the window's best (by a relative 1e-12 of the
//! magnitudes involved, four orders above the rounding of these sums), no
//! control of the side can be better and it needs no evaluation. If any
//! condition fails the side is scanned in full — the safeguard that keeps the
//! result the exhaustive minimum (it is needed: about 1 % of sides, and some
//! of those do hold the minimum).

use crate::setup::{CertData, ScTable};

#[cfg(target_arch = "x86_64")]
mod avx512;

/// "No control": the argmin of a state with no finite cost.
pub(crate) const NONE: usize = usize::MAX;

const INF: f64 = f64::INFINITY;

/// Unit round-off of f64.
const U: f64 = f64::EPSILON / 2.0;

/// Relative slack of the certificate's comparisons, of the magnitudes of the
/// terms compared: a few dozen roundings of those sums are ≈ 1e-15 of them.
const REL: f64 = 1e-12;

/// Spare `next` values after the row: the AVX-512 window loads 16 values from
/// a state's smallest index, which may pass the row's end.
pub(crate) const NEXT_PAD: usize = 32;

/// Scalar window: controls `prev − WINDOW_BELOW .. prev − WINDOW_BELOW + WINDOW`.
/// The policy moves up by a control or two between neighbouring states far
/// more often than down (study `dp-speed`: window −3..+4).
const WINDOW: usize = 8;
const WINDOW_BELOW: usize = 3;
/// Controls the scalar window keeps on each side of its minimum.
const EDGE: usize = 2;

/// Whether this CPU runs the AVX-512 kernel (AVX-512F and VL).
pub(crate) fn avx512_detected() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("avx512vl")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// A kernel that runs on this CPU (what [`crate::Kernel`] resolves to).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Resolved {
    Exhaustive,
    Certified,
    /// Only constructed after [`avx512_detected`] returned true.
    CertifiedAvx512,
}

/// Work done by the kernel, summed over states and steps.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Counters {
    /// (state, control) costs evaluated.
    pub evals: u64,
    /// States scanned in full without a window (no warm start, or the state
    /// cannot be certified).
    pub states_scanned: u64,
    /// States that went through the window and its certificates.
    pub states_windowed: u64,
    /// Sides of a window that had controls beyond it, and of those the sides
    /// whose certificate failed, so they were scanned in full.
    pub sides: u64,
    pub sides_scanned: u64,
}

impl std::ops::AddAssign for Counters {
    fn add_assign(&mut self, o: Self) {
        self.evals += o.evals;
        self.states_scanned += o.states_scanned;
        self.states_windowed += o.states_windowed;
        self.sides += o.sides;
        self.sides_scanned += o.sides_scanned;
    }
}

/// Min and max of the next row's slopes over any run of grid intervals, in
/// O(1) per query: a sparse table rebuilt each step (levels × states).
pub(crate) struct SlopeTable {
    levels: usize,
    stride: usize,
    /// Level p, entry m: min / max of dv over intervals m .. m + 2^p. A non-finite
    /// slope (an infeasible next state) is −∞ in `min` and +∞ in `max`, so any
    /// bound over it fails its finiteness check. Entries past the row stay ∓∞.
    min: Vec<f64>,
    max: Vec<f64>,
}

impl SlopeTable {
    pub(crate) fn new(ns: usize, levels: usize) -> Self {
        let stride = ns + (1 << levels) + 8;
        Self {
            levels,
            stride,
            min: vec![f64::NEG_INFINITY; levels * stride],
            max: vec![INF; levels * stride],
        }
    }

    /// Rebuilds the table for the slopes `dv` (dv[m] = next[m+1] − next[m]).
    pub(crate) fn build(&mut self, dv: &[f64]) {
        let ns = dv.len();
        for (m, &d) in dv[..ns - 1].iter().enumerate() {
            let f = d.is_finite();
            self.min[m] = if f { d } else { f64::NEG_INFINITY };
            self.max[m] = if f { d } else { INF };
        }
        self.min[ns - 1] = f64::NEG_INFINITY;
        self.max[ns - 1] = INF;
        let stride = self.stride;
        for p in 1..self.levels {
            let h = 1 << (p - 1);
            let (a, b) = self.min.split_at_mut(p * stride);
            let a = &a[(p - 1) * stride..(p - 1) * stride + ns + h];
            for (m, o) in b[..ns].iter_mut().enumerate() {
                let (x, y) = (a[m], a[m + h]);
                *o = if x < y { x } else { y };
            }
            let (a, b) = self.max.split_at_mut(p * stride);
            let a = &a[(p - 1) * stride..(p - 1) * stride + ns + h];
            for (m, o) in b[..ns].iter_mut().enumerate() {
                let (x, y) = (a[m], a[m + h]);
                *o = if x > y { x } else { y };
            }
        }
    }

    /// The two cells covering intervals a..=b (a ≤ b, span below 2^levels).
    #[inline(always)]
    fn cells(&self, a: usize, b: usize) -> (usize, usize) {
        let len = b - a + 1;
        let p = (usize::BITS - 1 - len.leading_zeros()) as usize;
        debug_assert!(p < self.levels);
        (p * self.stride + a, p * self.stride + b + 1 - (1 << p))
    }

    /// Smallest slope over intervals a..=b.
    #[inline(always)]
    pub(crate) fn min(&self, a: usize, b: usize) -> f64 {
        let (x, y) = self.cells(a, b);
        self.min[x].min(self.min[y])
    }

    /// Largest slope over intervals a..=b.
    #[inline(always)]
    pub(crate) fn max(&self, a: usize, b: usize) -> f64 {
        let (x, y) = self.cells(a, b);
        self.max[x].max(self.max[y])
    }
}

/// Lower bound of the second difference in j of the battery cost on its
/// feasible range `lo..hi` (including the rounding of its computation), or −∞
/// when there is none to bound (fewer than 3 controls, or a gap).
pub(crate) fn battery_curvature(bat: &[f64], lo: usize, hi: usize) -> f64 {
    if hi < lo + 3 {
        return f64::NEG_INFINITY;
    }
    let (mut curv, mut mag) = (INF, 0.0f64);
    for j in lo + 1..hi - 1 {
        let d2 = (bat[j + 1] - bat[j]) - (bat[j] - bat[j - 1]);
        if !d2.is_finite() {
            return f64::NEG_INFINITY;
        }
        curv = curv.min(d2);
    }
    for &b in &bat[lo..hi] {
        mag = mag.max(b.abs());
    }
    curv - 16.0 * U * mag
}

/// Everything one step's kernel reads.
pub(crate) struct StepCtx<'a> {
    pub sc: &'a ScTable,
    pub cert: &'a CertData,
    pub nc: usize,
    /// Battery cost of each control (∞ where infeasible), feasible `blo..bhi`.
    pub bat: &'a [f64],
    pub blo: usize,
    pub bhi: usize,
    /// [`battery_curvature`] of `bat`.
    pub bat_curv: f64,
    /// Next step's values, followed by [`NEXT_PAD`] spare +∞.
    pub next: &'a [f64],
    /// dv[m] = next[m+1] − next[m] (dv[ns−1] = 0, never used).
    pub dv: &'a [f64],
    pub slopes: &'a SlopeTable,
}

impl StepCtx<'_> {
    /// Feasible controls of state `i` at this step.
    #[inline(always)]
    fn range(&self, i: usize) -> (usize, usize) {
        (
            (self.sc.lo[i] as usize).max(self.blo),
            (self.sc.hi[i] as usize).min(self.bhi),
        )
    }

    /// c(i, j): the one expression every kernel evaluates.
    #[inline(always)]
    fn eval(&self, i: usize, j: usize) -> f64 {
        let q = i * self.nc + j;
        let m = self.sc.idx[q] as usize;
        self.bat[j] + self.sc.cost[q] + self.next[m] + self.sc.w[q] * self.dv[m]
    }

    /// First strict minimum over lo..hi and its control (`NONE` if none is finite).
    #[inline(always)]
    fn scan_arg(&self, i: usize, lo: usize, hi: usize) -> (f64, usize) {
        let (mut best, mut arg) = (INF, NONE);
        if lo < hi {
            let base = i * self.nc;
            let idx = &self.sc.idx[base + lo..base + hi];
            let w = &self.sc.w[base + lo..base + hi];
            let sc_cost = &self.sc.cost[base + lo..base + hi];
            let bc = &self.bat[lo..hi];
            for q in 0..idx.len() {
                let m = idx[q] as usize;
                let c = bc[q] + sc_cost[q] + self.next[m] + w[q] * self.dv[m];
                if c < best {
                    best = c;
                    arg = lo + q;
                }
            }
        }
        (best, arg)
    }

    /// f(j) = bat(j) + L(j) + s·pos(j) of the certificate.
    #[inline(always)]
    fn f(&self, row: usize, j: usize, s: f64) -> f64 {
        let q = row + j;
        let pos = self.sc.idx[q] as f64 + self.sc.w[q];
        self.bat[j] + self.cert.l_at(self.sc.cost[q], pos) + s * pos
    }

    /// Certificate that no control `b..hi` of state `i` costs less than `best`
    /// (see the module doc); `b < hi`.
    #[inline(always)]
    fn right_side_is_worse(&self, i: usize, b: usize, hi: usize, best: f64) -> bool {
        let row = i * self.nc;
        let p = self.sc.idx[row + b] as usize + 1;
        let pf = p as f64;
        let c = self.cert;
        let s = self.slopes.max(c.mfar_r[i] as usize, p - 1) + c.pen_slope_max_below(pf);
        let wp = self.next[p] + c.pen_at(pf);
        self.side_bound_holds(i, row, b, (b + 1 < hi).then_some(b + 1), s, pf, wp, best)
    }

    /// The mirror image: no control `lo..=b` costs less than `best`.
    #[inline(always)]
    fn left_side_is_worse(&self, i: usize, lo: usize, b: usize, best: f64) -> bool {
        let row = i * self.nc;
        let p = self.sc.idx[row + b] as usize;
        let pf = p as f64;
        let c = self.cert;
        let s = self.slopes.min(p, c.mfar_l[i] as usize) + c.pen_slope_min_above(pf);
        let wp = self.next[p] + c.pen_at(pf);
        self.side_bound_holds(i, row, b, (b > lo).then(|| b - 1), s, pf, wp, best)
    }

    /// The common part of both sides: f convex, non-decreasing away from the
    /// window from `b` to `b_next`, and f(b) + W(P) − s·P above `best`.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn side_bound_holds(
        &self,
        i: usize,
        row: usize,
        b: usize,
        b_next: Option<usize>,
        s: f64,
        p: f64,
        wp: f64,
        best: f64,
    ) -> bool {
        // Every condition is computed and combined with a non-short-circuit
        // `&`: fewer branches to mispredict (the study's `CertFast`), and all
        // operations are plain arithmetic on values already loaded. Written as
        // `x >= 0` tests so that a NaN anywhere fails the certificate.
        let convex = self.bat_curv + self.cert.curv_lb(i, s) >= 0.0;
        let f0 = self.f(row, b, s);
        let scale = f0.abs() + s.abs() * p;
        let f1 = b_next.map_or(INF, |b1| self.f(row, b1, s));
        let rising = f1 - f0 >= REL * scale;
        let bound = f0 + wp - s * p;
        let above = bound > best + REL * (best.abs() + wp.abs() + scale) + 4.0 * self.cert.pen_eps;
        s.is_finite() & wp.is_finite() & convex & rising & above
    }
}

/// The stored form of a control index: [`NO_CONTROL`] for none.
pub(crate) type Arg = u16;

/// A state with no feasible control, in a stored policy.
pub(crate) const NO_CONTROL: Arg = Arg::MAX;

/// `arg` (a control index or [`NONE`]) in its stored form; the grid validation keeps
/// control indices below [`NO_CONTROL`].
#[inline(always)]
pub(crate) fn store_arg(arg: usize) -> Arg {
    if arg == NONE {
        NO_CONTROL
    } else {
        arg as Arg
    }
}

/// Runs kernel `k` over states `i0 .. i0 + out.len()` of one step, writing
/// their minima to `out` and their (first) minimising controls to `args`. The
/// states form one warm-start chain.
pub(crate) fn run(
    k: Resolved,
    c: &StepCtx<'_>,
    i0: usize,
    out: &mut [f64],
    args: &mut [Arg],
    n: &mut Counters,
) {
    debug_assert_eq!(out.len(), args.len());
    match k {
        Resolved::Exhaustive => exhaustive(c, i0, out, args, n),
        Resolved::Certified => certified(c, i0, out, args, n),
        Resolved::CertifiedAvx512 => {
            #[cfg(target_arch = "x86_64")]
            avx512::certified(c, i0, out, args, n);
            #[cfg(not(target_arch = "x86_64"))]
            unreachable!("AVX-512 is never detected off x86_64");
        }
    }
}

fn exhaustive(c: &StepCtx<'_>, i0: usize, out: &mut [f64], args: &mut [Arg], n: &mut Counters) {
    for (o, (v, a)) in out.iter_mut().zip(args.iter_mut()).enumerate() {
        let (lo, hi) = c.range(i0 + o);
        if lo < hi {
            n.states_scanned += 1;
            n.evals += (hi - lo) as u64;
        }
        let (best, arg) = c.scan_arg(i0 + o, lo, hi);
        *v = best;
        *a = store_arg(arg);
    }
}

fn certified(c: &StepCtx<'_>, i0: usize, out: &mut [f64], args: &mut [Arg], n: &mut Counters) {
    let mut prev = NONE;
    for (o, (v, a)) in out.iter_mut().zip(args.iter_mut()).enumerate() {
        let (best, arg) = certified_state(c, i0 + o, prev, n);
        *v = best;
        *a = store_arg(arg);
        prev = arg;
    }
}

/// One state of the scalar certified kernel, warm-started at the previous
/// state's best control `prev`: the minimum and its (first) control.
#[inline(always)]
fn certified_state(c: &StepCtx<'_>, i: usize, prev: usize, n: &mut Counters) -> (f64, usize) {
    let (lo, hi) = c.range(i);
    if lo >= hi {
        return (INF, NONE);
    }
    if prev == NONE || !c.cert.ok[i] || c.bat_curv == f64::NEG_INFINITY {
        n.states_scanned += 1;
        n.evals += (hi - lo) as u64;
        return c.scan_arg(i, lo, hi);
    }
    let mut wl = prev
        .saturating_sub(WINDOW_BELOW)
        .min(hi.saturating_sub(WINDOW))
        .max(lo);
    let mut wh = (wl + WINDOW).min(hi);
    let (mut best, mut arg) = c.scan_arg(i, wl, wh);
    if arg == NONE {
        n.states_scanned += 1;
        n.evals += (hi - lo) as u64;
        return c.scan_arg(i, lo, hi);
    }
    // Widen the window while its minimum is within EDGE of an edge: the
    // certificate bounds the controls beyond an edge by f at the edge, a
    // bound that is tight only with the minimum well inside.
    while arg < wl + EDGE && wl > lo {
        wl -= 1;
        let v = c.eval(i, wl);
        if v < best {
            best = v;
            arg = wl;
        }
    }
    while arg + EDGE >= wh && wh < hi {
        let v = c.eval(i, wh);
        wh += 1;
        if v < best {
            best = v;
            arg = wh - 1;
        }
    }
    n.states_windowed += 1;
    n.evals += (wh - wl) as u64;
    if wh < hi {
        n.sides += 1;
        if !c.right_side_is_worse(i, wh, hi, best) {
            n.sides_scanned += 1;
            n.evals += (hi - wh) as u64;
            let (v, a) = c.scan_arg(i, wh, hi);
            if v < best {
                best = v;
                arg = a;
            }
        }
    }
    if wl > lo {
        n.sides += 1;
        if !c.left_side_is_worse(i, lo, wl - 1, best) {
            n.sides_scanned += 1;
            n.evals += (wl - lo) as u64;
            let (v, a) = c.scan_arg(i, lo, wl);
            // Ties go to the left side: its controls come first.
            if v <= best && a != NONE {
                best = v;
                arg = a;
            }
        }
    }
    (best, arg)
}
