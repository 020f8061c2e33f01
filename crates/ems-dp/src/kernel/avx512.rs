//! The certified kernel with a 16-control AVX-512 window (study `dp-speed`,
//! `CertFast`): the same minimum as the scalar kernels, bit for bit.
//!
//! Why it is faster than the scalar window: the 16 costs of a window come from
//! contiguous loads of the table rows, and the next values they interpolate
//! from two contiguous 8-value loads of the next row and an in-register
//! two-source permute — no gathers (those cost as much as the scalar loop).
//! This works because 8 neighbouring controls of a state reach at most 16
//! neighbouring grid points (checked per state when the setup is built:
//! `CertData::ok16`; other states take the scalar-equivalent full scan). The
//! certificates use boundaries inside the window, so they read only lines the
//! window already loaded, and states run in two interleaved warm-start chains
//! so that one chain's latency hides the other's.
//!
//! Every `unsafe` here is either a call of a `#[target_feature]` function,
//! sound because the module is entered only after [`super::avx512_detected`],
//! or an unchecked load whose bounds are argued at the load.

use std::arch::x86_64::*;

use super::{Counters, StepCtx, INF, NONE};

/// Window width (two 8-lane halves) and where it starts below the previous
/// state's best control.
const W: usize = 16;
const BELOW: usize = 6;
/// Re-centre the window by this many controls while its minimum lies within
/// 2 of an edge, at most `MAX_MOVES` times.
const MOVE: usize = 10;
const MAX_MOVES: usize = 8;
/// Interleaved warm-start chains (2 was best in the study: 34 vs 37 ms for 1).
const CHAINS: usize = 2;

/// Runs the kernel over states `i0 .. i0 + out.len()`.
pub(super) fn certified(
    c: &StepCtx<'_>,
    i0: usize,
    out: &mut [f64],
    args: &mut [super::Arg],
    n: &mut Counters,
) {
    assert!(
        super::avx512_detected(),
        "AVX-512 kernel without AVX-512F/VL"
    );
    debug_assert!(c.next.len() >= c.sc.lo.len() + super::NEXT_PAD);
    // SAFETY: AVX-512F/VL are present (asserted above), which is all the
    // target features of `states` require.
    unsafe { states(c, i0, out, args, n) }
}

#[target_feature(enable = "avx512f,avx512vl")]
unsafe fn states(
    c: &StepCtx<'_>,
    i0: usize,
    out: &mut [f64],
    args: &mut [super::Arg],
    n: &mut Counters,
) {
    let len = out.len().div_ceil(CHAINS);
    let mut prev = [NONE; CHAINS];
    let mut counters = *n;
    for t in 0..len {
        for (r, p) in prev.iter_mut().enumerate() {
            let o = r * len + t;
            if o < out.len() {
                // SAFETY: same target features as this function.
                let (v, a) = unsafe { one(c, i0 + o, *p, &mut counters) };
                out[o] = v;
                args[o] = super::store_arg(a);
                *p = a;
            }
        }
    }
    *n = counters;
}

/// c at the 8 controls j..j+8 of the row starting at table index `row`:
/// the scalar expression, lane by lane, with next[m] and next[m+1] taken
/// from the 16 next values starting at the half's smallest index.
///
/// SAFETY (caller): AVX-512F/VL; j + 8 ≤ the state's feasible `hi` (so the row
/// and battery loads are in bounds) and the state is `ok16`.
#[target_feature(enable = "avx512f,avx512vl")]
#[inline]
unsafe fn half(c: &StepCtx<'_>, row: usize, j: usize) -> __m512d {
    let q = row + j;
    let st = c.sc;
    // SAFETY: q + 8 ≤ row + hi ≤ the table's length, j + 8 ≤ nc (caller).
    unsafe {
        let idxv = _mm256_loadu_si256(st.idx.as_ptr().add(q) as *const __m256i);
        // idx is non-increasing in j (ok16 implies ok), so lane 7 holds the
        // smallest index and every lane's offset is 0..15 (ok16).
        let mb = *st.idx.get_unchecked(q + 7) as usize;
        let o = _mm512_sub_epi64(_mm512_cvtepu32_epi64(idxv), _mm512_set1_epi64(mb as i64));
        // mb + 16 ≤ ns − 2 + 16 < ns + NEXT_PAD: inside the padded next row.
        let nx = c.next.as_ptr().add(mb);
        let lo_w = _mm512_loadu_pd(nx);
        let hi_w = _mm512_loadu_pd(nx.add(8));
        let v0 = _mm512_permutex2var_pd(lo_w, o, hi_w);
        let v1 = _mm512_permutex2var_pd(lo_w, _mm512_add_epi64(o, _mm512_set1_epi64(1)), hi_w);
        let bc = _mm512_loadu_pd(c.bat.as_ptr().add(j));
        let sc = _mm512_loadu_pd(st.cost.as_ptr().add(q));
        let w = _mm512_loadu_pd(st.w.as_ptr().add(q));
        // ((bat + sc) + next[m]) + w·(next[m+1] − next[m]): the scalar order;
        // v1 − v0 is the same subtraction that made dv[m].
        let v = _mm512_add_pd(
            _mm512_add_pd(_mm512_add_pd(bc, sc), v0),
            _mm512_mul_pd(w, _mm512_sub_pd(v1, v0)),
        );
        // NaN lanes (0·∞ at the feasibility border) become ∞: never a minimum,
        // as in the scalar `c < best`.
        _mm512_min_pd(v, _mm512_set1_pd(INF))
    }
}

/// Minimum over controls wl..wl+16 of a row and the first lane holding it.
///
/// SAFETY (caller): as [`half`] with j = wl and j = wl + 8.
#[target_feature(enable = "avx512f,avx512vl")]
#[inline]
unsafe fn window(c: &StepCtx<'_>, row: usize, wl: usize) -> (f64, usize) {
    // SAFETY: forwarded from the caller.
    let (a, b) = unsafe { (half(c, row, wl), half(c, row, wl + 8)) };
    let m = _mm512_reduce_min_pd(_mm512_min_pd(a, b));
    let mv = _mm512_set1_pd(m);
    let ka = _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(a, mv) as u32;
    let kb = _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(b, mv) as u32;
    // All lanes ∞ gives m = ∞ and lane 0: the caller falls back to a scan.
    (m, ((ka | (kb << 8)).trailing_zeros() as usize).min(W - 1))
}

/// First strict minimum over controls lo..hi of state i and its control, by
/// AVX-512 gathers (the full-scan fallback).
///
/// SAFETY (caller): AVX-512F/VL; lo..hi within the state's feasible range.
#[target_feature(enable = "avx512f,avx512vl")]
unsafe fn scan_arg(c: &StepCtx<'_>, i: usize, lo: usize, hi: usize) -> (f64, usize) {
    if lo >= hi {
        return (INF, NONE);
    }
    let base = i * c.nc;
    let st = c.sc;
    let len = hi - lo;
    let mut best = _mm512_set1_pd(INF);
    // Per lane, the position of the lane's first strict minimum.
    let mut bpos = _mm512_set1_epi64(-1);
    let mut pos = _mm512_setr_epi64(0, 1, 2, 3, 4, 5, 6, 7);
    let mut q = 0;
    while q < len {
        let k: __mmask8 = if q + 8 <= len {
            0xff
        } else {
            ((1u32 << (len - q)) - 1) as u8
        };
        // SAFETY: masked lanes are not read; unmasked ones are controls
        // lo + q .. hi of row i (table, battery) and their next indices m,
        // m < ns − 1, index `next` and `dv` (both longer than ns − 1).
        let v = unsafe {
            let m = _mm256_maskz_loadu_epi32(k, st.idx.as_ptr().add(base + lo + q) as *const i32);
            let nx = _mm512_mask_i32gather_pd::<8>(_mm512_setzero_pd(), k, m, c.next.as_ptr());
            let d = _mm512_mask_i32gather_pd::<8>(_mm512_setzero_pd(), k, m, c.dv.as_ptr());
            let s = _mm512_add_pd(
                _mm512_add_pd(
                    _mm512_maskz_loadu_pd(k, c.bat.as_ptr().add(lo + q)),
                    _mm512_maskz_loadu_pd(k, st.cost.as_ptr().add(base + lo + q)),
                ),
                nx,
            );
            _mm512_add_pd(
                s,
                _mm512_mul_pd(
                    _mm512_maskz_loadu_pd(k, st.w.as_ptr().add(base + lo + q)),
                    d,
                ),
            )
        };
        let lt = _mm512_mask_cmp_pd_mask::<_CMP_LT_OQ>(k, v, best);
        best = _mm512_mask_mov_pd(best, lt, v);
        bpos = _mm512_mask_mov_epi64(bpos, lt, pos);
        pos = _mm512_add_epi64(pos, _mm512_set1_epi64(8));
        q += 8;
    }
    let b = _mm512_reduce_min_pd(best);
    if b == INF {
        return (INF, NONE);
    }
    // The first control holding the minimum: the smallest position among
    // the lanes whose own first minimum equals it.
    let eq = _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(best, _mm512_set1_pd(b));
    (b, lo + _mm512_mask_reduce_min_epi64(eq, bpos) as usize)
}

/// One state, warm-started at the previous state's best control `prev`.
///
/// SAFETY (caller): AVX-512F/VL; `c.next` padded by `NEXT_PAD`.
#[target_feature(enable = "avx512f,avx512vl")]
#[inline]
unsafe fn one(c: &StepCtx<'_>, i: usize, prev: usize, n: &mut Counters) -> (f64, usize) {
    let (lo, hi) = c.range(i);
    if lo >= hi {
        return (INF, NONE);
    }
    let row = i * c.nc;
    if prev == NONE || hi - lo < W || !c.cert.ok16[i] || c.bat_curv == f64::NEG_INFINITY {
        n.states_scanned += 1;
        n.evals += (hi - lo) as u64;
        // SAFETY: lo..hi is the state's feasible range.
        return unsafe { scan_arg(c, i, lo, hi) };
    }
    let mut wl = prev.saturating_sub(BELOW).clamp(lo, hi - W);
    // SAFETY: lo ≤ wl ≤ hi − 16 and the state is ok16 (checked above).
    let (mut best, mut lane) = unsafe { window(c, row, wl) };
    let mut windows = 1;
    for _ in 0..MAX_MOVES {
        let left = lane <= 2 && wl > lo;
        let right = lane >= W - 3 && wl + W < hi;
        if !(left || right) {
            break;
        }
        wl = if left {
            wl.saturating_sub(MOVE).max(lo)
        } else {
            (wl + MOVE).min(hi - W)
        };
        // SAFETY: wl stays in lo..=hi − 16.
        (best, lane) = unsafe { window(c, row, wl) };
        windows += 1;
    }
    n.evals += (W * windows) as u64;
    if best == INF {
        n.states_scanned += 1;
        n.evals += (hi - lo) as u64;
        // SAFETY: as above.
        return unsafe { scan_arg(c, i, lo, hi) };
    }
    n.states_windowed += 1;
    let mut arg = wl + lane;
    // The right certificate's boundary is the window's control 14, covering
    // 14.. (14 and 15 already evaluated, so a bound over them is harmless);
    // the left one's is control 1, covering ..=1. Both read cached lines.
    if wl + W < hi {
        n.sides += 1;
        if !c.right_side_is_worse(i, wl + W - 2, hi, best) {
            n.sides_scanned += 1;
            n.evals += (hi - wl - W) as u64;
            // SAFETY: wl + 16 .. hi is inside the feasible range.
            let (v, a) = unsafe { scan_arg(c, i, wl + W, hi) };
            if v < best {
                best = v;
                arg = a;
            }
        }
    }
    if wl > lo {
        n.sides += 1;
        if !c.left_side_is_worse(i, lo, wl + 1, best) {
            n.sides_scanned += 1;
            n.evals += (wl - lo) as u64;
            // SAFETY: lo .. wl is inside the feasible range.
            let (v, a) = unsafe { scan_arg(c, i, lo, wl) };
            if v <= best && a != NONE {
                best = v;
                arg = a;
            }
        }
    }
    (best, arg)
}
