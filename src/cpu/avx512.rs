//! AVX-512 (F, DQ, VL) + FMA: 16 f32 (8 f64) lanes. Its lanes for the products' tiles,
//! the heads' 16-row tree by shuffles, the octaves' two points to a vector with masked
//! stores, and the entry points of every kernel family, compiled with this set's target
//! features (the generic code they call is always inlined into them).

use super::gemm::{self, RawEpilogue, RawTerm};
use super::lanes::{from_fn, Lanes};
use super::octaves::{self, ByPoints, OctaveLayout, PointBands, Scratch, DAMP_ROW, MAX_OCTAVES};
use super::sincos;
use std::arch::x86_64::*;

/// The AVX-512 instruction set: 16 f32 lanes of a 512-bit vector for the products, and
/// the octaves' two points to a pair of vectors (see [`PointBands`] below).
pub(super) struct Avx512;

// The contract of every method is the trait's (crate::cpu::lanes).
impl Lanes for Avx512 {
    const V: usize = 16;
    const NV_MAX: usize = 4;
    const PACK_B: bool = false;
    type F = __m512;
    #[inline(always)]
    unsafe fn zero() -> __m512 {
        _mm512_setzero_ps()
    }
    #[inline(always)]
    unsafe fn splat(x: f32) -> __m512 {
        _mm512_set1_ps(x)
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> __m512 {
        _mm512_loadu_ps(p)
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: __m512) {
        _mm512_storeu_ps(p, v)
    }
    #[inline(always)]
    unsafe fn prefetch(p: *const f32) {
        _mm_prefetch::<_MM_HINT_T0>(p as *const i8)
    }
    #[inline(always)]
    unsafe fn fma(a: __m512, b: __m512, c: __m512) -> __m512 {
        _mm512_fmadd_ps(a, b, c)
    }
    #[inline(always)]
    unsafe fn add(a: __m512, b: __m512) -> __m512 {
        _mm512_add_ps(a, b)
    }
    #[inline(always)]
    unsafe fn relu(a: __m512) -> __m512 {
        // maxps returns its second operand unless the first is greater: NaN, -0 → +0.
        _mm512_max_ps(a, _mm512_setzero_ps())
    }
    #[inline(always)]
    unsafe fn keep_where_positive(g: __m512, y: __m512) -> __m512 {
        let keep = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(y, _mm512_setzero_ps());
        _mm512_maskz_mov_ps(keep, g)
    }
}

/// [`super::gemm::gemm_lanes`] on this instruction set.
///
/// # Safety
/// The contract of [`super::gemm::gemm_lanes`] (which [`super::gemm()`] checks), and this
/// instruction set runs on this CPU.
#[target_feature(enable = "avx512f,avx512dq,avx512vl,fma")]
pub(super) unsafe fn gemm(
    m: usize,
    n: usize,
    terms: &[RawTerm],
    c: *mut f32,
    c_rs: usize,
    epi: &RawEpilogue,
) {
    gemm::gemm_lanes::<Avx512>(m, n, terms, c, c_rs, epi)
}

/// The density and colour heads ([`super::gemm::head_impl`]'s operations) on this
/// instruction set, by groups of 16 rows.
///
/// # Safety
/// The contract of [`super::gemm::head_impl`] (which [`super::head()`] checks), and this
/// instruction set runs on this CPU.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f,avx512dq,avx512vl,fma")]
pub(super) unsafe fn head(
    rows: usize,
    k: usize,
    outs: usize,
    x: *const f32,
    x_rs: usize,
    w: *const f32,
    bias: *const f32,
    out: *mut f32,
    out_rs: usize,
) {
    let group = |r0, o| head16(r0, k, o, x, x_rs, w, bias, out, out_rs);
    gemm::row_groups::<16>(rows, k, outs, x, x_rs, w, bias, out, out_rs, group)
}

/// Output `o` of rows r0..r0+16: each row's 16 partial sums in one register (the same
/// chains as `head_impl`), then the pairwise tree of all 16 rows at once by shuffles,
/// each stage adding the same pairs as the scalar tree (lanes l and l+8, l and l+4, then
/// (0, 2) and (1, 3), then the two halves): the same bits, a fifth of the instructions.
///
/// # Safety
/// As [`super::gemm::head_impl`] for rows `r0..r0 + 16` (within its rows) and output `o`
/// (< outs), on a CPU that runs AVX-512 F and FMA (inlined into [`head`]).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn head16(
    r0: usize,
    k: usize,
    o: usize,
    x: *const f32,
    x_rs: usize,
    w: *const f32,
    bias: *const f32,
    out: *mut f32,
    out_rs: usize,
) {
    let wo = w.add(o * k);
    let mut p = [_mm512_setzero_ps(); 16];
    for c in (0..k).step_by(16) {
        let wc = _mm512_loadu_ps(wo.add(c));
        for (r, acc) in p.iter_mut().enumerate() {
            let xc = _mm512_loadu_ps(x.add((r0 + r) * x_rs + c));
            *acc = _mm512_fmadd_ps(xc, wc, *acc);
        }
    }
    // Stage 1, lanes l + (l + 8): rows 2t, 2t+1 → h[t] (lanes 0..8 row 2t, 8..16 2t+1).
    let h: [__m512; 8] = from_fn(|t| {
        let (a, b) = (p[2 * t], p[2 * t + 1]);
        let lo = _mm512_shuffle_f32x4::<0b01_00_01_00>(a, b);
        let hi = _mm512_shuffle_f32x4::<0b11_10_11_10>(a, b);
        _mm512_add_ps(lo, hi)
    });
    // Stage 2, l + (l + 4): 128-bit lane i of q[m] is row 4m + i.
    let q: [__m512; 4] = from_fn(|m| {
        let (a, b) = (h[2 * m], h[2 * m + 1]);
        let lo = _mm512_shuffle_f32x4::<0b10_00_10_00>(a, b);
        let hi = _mm512_shuffle_f32x4::<0b11_01_11_01>(a, b);
        _mm512_add_ps(lo, hi)
    });
    // Stage 3, (q0 + q2, q1 + q3): lane i of e[t] holds rows 8t + i, then 8t + 4 + i.
    let e: [__m512; 2] = from_fn(|t| {
        let (a, b) = (q[2 * t], q[2 * t + 1]);
        let lo = _mm512_shuffle_ps::<0b01_00_01_00>(a, b);
        let hi = _mm512_shuffle_ps::<0b11_10_11_10>(a, b);
        _mm512_add_ps(lo, hi)
    });
    // Stage 4, e0 + e1: element 4i + j is row 4j + i; then the bias.
    let lo = _mm512_shuffle_ps::<0b10_00_10_00>(e[0], e[1]);
    let hi = _mm512_shuffle_ps::<0b11_01_11_01>(e[0], e[1]);
    let f = _mm512_add_ps(lo, hi);
    let rows_in_order = _mm512_setr_epi32(0, 4, 8, 12, 1, 5, 9, 13, 2, 6, 10, 14, 3, 7, 11, 15);
    let f = _mm512_permutexvar_ps(rows_in_order, f);
    let f = _mm512_add_ps(f, _mm512_set1_ps(*bias.add(o)));
    let at = out.add(r0 * out_rs + o);
    if out_rs == 1 {
        _mm512_storeu_ps(at, f);
    } else {
        let mut v = [0f32; 16];
        _mm512_storeu_ps(v.as_mut_ptr(), f);
        for (r, &val) in v.iter().enumerate() {
            *at.add(r * out_rs) = val;
        }
    }
}

/// [`super::sin_cos_slice`]'s lane loop compiled for this instruction set.
///
/// # Safety
/// This instruction set runs on this CPU (`x`, `s` and `c` of one length, as
/// [`super::sincos::sin_cos_blocks`] asserts).
#[target_feature(enable = "avx512f,avx512dq,avx512vl,fma")]
pub(super) unsafe fn sin_cos(x: &[f32], s: &mut [f32], c: &mut [f32]) {
    sincos::sin_cos_blocks(x, s, c)
}

/// [`super::octave_rows`]' blocks on this instruction set.
///
/// # Safety
/// This instruction set runs on this CPU, and the arguments are what
/// [`super::octave_rows`] checked (every row's extent in `out`, a one-run layout).
#[target_feature(enable = "avx512f,avx512dq,avx512vl,fma")]
pub(super) unsafe fn octave_rows(
    points: &[[f32; 3]],
    vars: Option<&[[f32; 3]]>,
    bands: usize,
    out: &mut [f32],
    stride: usize,
    layout: OctaveLayout,
    sc: &mut Scratch,
) {
    octaves::rows_impl::<ByPoints<Avx512>>(points, vars, bands, out, stride, layout, sc)
}

/// Two points' octave to a pair of 512-bit vectors, their sines [s₀ s₁ s₂ – s₀' s₁' s₂'
/// –] and their cosines alike: a sine's partner in the step is the same lane of the
/// other vector, so the step needs no permutation, and each operation steps both points
/// (one point's [s₀ s₁ s₂ –] in a 256-bit vector, one thread: IPE into an L1 block 54 →
/// 45 ns a point, PE in calls of 16 points 25 → 22; an 8-lane vector [s₀ s₁ s₂ c₀ c₁ c₂ –
/// –] with a partner permutation was slower still). A lone last point is paired with
/// itself and stored once. AVX-512 VL's masks store each point's three lanes, the upper
/// point's by a mask of lanes 4–6 at its row shifted back by four.
impl PointBands for Avx512 {
    #[inline(always)]
    unsafe fn bands<const G: usize>(
        s: [[f64; 3]; G],
        c: [[f64; 3]; G],
        damped: bool,
        damp: &[[f64; DAMP_ROW]; MAX_OCTAVES],
        j: [usize; G],
        bands: usize,
        row: [*mut f32; G],
        layout: OctaveLayout,
    ) {
        // Vector q holds points 2q and upper(q) (the same point when G is odd and q the
        // last pair).
        let pairs = G.div_ceil(2);
        let upper = |q: usize| (2 * q + 1).min(G - 1);
        let two_points = |v: [[f64; 3]; G], q: usize| {
            let (a, b) = (v[2 * q], v[upper(q)]);
            _mm512_setr_pd(a[0], a[1], a[2], 0.0, b[0], b[1], b[2], 0.0)
        };
        // Arrays of G (≥ the pairs used), so that no const expression is needed.
        let mut sv: [__m512d; G] = from_fn(|q| {
            if q < pairs {
                two_points(s, q)
            } else {
                _mm512_setzero_pd()
            }
        });
        let mut cv: [__m512d; G] = from_fn(|q| {
            if q < pairs {
                two_points(c, q)
            } else {
                _mm512_setzero_pd()
            }
        });
        let two = _mm512_set1_pd(2.0);
        let exponent = _mm256_set1_epi32(0x7f80_0000);
        // flush_subnormal: a zero exponent field (zeros and subnormals) becomes +0;
        // normal, infinite and NaN lanes are kept, as there.
        let flush = |r: __m256| {
            let normal = _mm256_test_epi32_mask(_mm256_castps_si256(r), exponent);
            _mm256_maskz_mov_ps(normal, r)
        };
        // Below the top band a point's three lanes go out as four: the fourth lands on
        // a position of the run that a later store of this loop writes (the next
        // band's, or this band's cosine), so only the top band needs the masks.
        let store = |q: usize, at: usize, v: __m256, top: bool| {
            if top {
                _mm256_mask_storeu_ps(row[2 * q].add(at), 0b0000_0111, v);
            } else {
                _mm_storeu_ps(row[2 * q].add(at), _mm256_castps256_ps128(v));
            }
            if 2 * q + 1 < G {
                if top {
                    let shifted = row[2 * q + 1].add(at).wrapping_sub(4);
                    _mm256_mask_storeu_ps(shifted, 0b0111_0000, v);
                } else {
                    _mm_storeu_ps(row[2 * q + 1].add(at), _mm256_extractf128_ps::<1>(v));
                }
            }
        };
        for l in 0..bands {
            let top = l + 1 == bands;
            for q in 0..pairs {
                let (rs, rc) = if damped {
                    let lo = _mm256_loadu_pd(damp[l].as_ptr().add(j[2 * q]));
                    let hi = _mm256_loadu_pd(damp[l].as_ptr().add(j[upper(q)]));
                    let d = _mm512_insertf64x4::<1>(_mm512_castpd256_pd512(lo), hi);
                    let rs = _mm512_cvtpd_ps(_mm512_mul_pd(sv[q], d));
                    let rc = _mm512_cvtpd_ps(_mm512_mul_pd(cv[q], d));
                    (flush(rs), flush(rc))
                } else {
                    (_mm512_cvtpd_ps(sv[q]), _mm512_cvtpd_ps(cv[q]))
                };
                let at = layout.sines(l);
                store(q, at, rs, top);
                store(q, at + layout.cos_offset, rc, top);
                // Sines (2·s)·c, cosines (c − s)(c + s).
                let (a, b) = (sv[q], cv[q]);
                sv[q] = _mm512_mul_pd(_mm512_mul_pd(two, a), b);
                cv[q] = _mm512_mul_pd(_mm512_sub_pd(b, a), _mm512_add_pd(b, a));
            }
        }
    }
}
