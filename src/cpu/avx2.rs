//! AVX2 + FMA: 8 f32 (4 f64) lanes. Its lanes for the products' tiles, the heads' 4-row
//! tree by shuffles, the octaves' blocks coordinate-major with an in-register transpose
//! into the rows, and the entry points of every kernel family, compiled with this set's
//! target features (the generic code they call is always inlined into them).

use super::gemm::{self, RawEpilogue, RawTerm};
use super::lanes::{from_fn, Lanes};
use super::octaves::{self, BlockBands, OctaveLayout, Scratch};
use super::octaves::{BLOCK, EXACT_DAMPING_EVERY, NEGLIGIBLE_DAMPING};
use super::sincos;
use std::arch::x86_64::*;

/// AVX2: one coordinate of eight points in two 256-bit vectors of f64, each lane
/// stepped and rounded as [`super::octaves::coordinate_bands`] does. A group's features are
/// written to the scratch feature-major, in the order of a row's positions, and go to
/// the rows eight at a time by [`transpose`], one store a row (the portable form's
/// scalar stores and its one coordinate at a time were 3–4× slower). Every point of
/// the block goes this way; those beyond the vector path are overwritten after.
pub(super) struct Avx2;

// The contract of every method is the trait's (crate::cpu::lanes).
impl Lanes for Avx2 {
    const V: usize = 8;
    const NV_MAX: usize = 2;
    const PACK_B: bool = true;
    type F = __m256;
    #[inline(always)]
    unsafe fn zero() -> __m256 {
        _mm256_setzero_ps()
    }
    #[inline(always)]
    unsafe fn splat(x: f32) -> __m256 {
        _mm256_set1_ps(x)
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> __m256 {
        _mm256_loadu_ps(p)
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: __m256) {
        _mm256_storeu_ps(p, v)
    }
    #[inline(always)]
    unsafe fn prefetch(p: *const f32) {
        _mm_prefetch::<_MM_HINT_T0>(p as *const i8)
    }
    #[inline(always)]
    unsafe fn fma(a: __m256, b: __m256, c: __m256) -> __m256 {
        _mm256_fmadd_ps(a, b, c)
    }
    #[inline(always)]
    unsafe fn add(a: __m256, b: __m256) -> __m256 {
        _mm256_add_ps(a, b)
    }
    #[inline(always)]
    unsafe fn relu(a: __m256) -> __m256 {
        _mm256_max_ps(a, _mm256_setzero_ps())
    }
    #[inline(always)]
    unsafe fn keep_where_positive(g: __m256, y: __m256) -> __m256 {
        _mm256_and_ps(g, _mm256_cmp_ps::<_CMP_GT_OQ>(y, _mm256_setzero_ps()))
    }
}

/// [`super::gemm::gemm_lanes`] on this instruction set.
///
/// # Safety
/// The contract of [`super::gemm::gemm_lanes`] (which [`super::gemm()`] checks), and this
/// instruction set runs on this CPU.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn gemm(
    m: usize,
    n: usize,
    terms: &[RawTerm],
    c: *mut f32,
    c_rs: usize,
    epi: &RawEpilogue,
) {
    gemm::gemm_lanes::<Avx2>(m, n, terms, c, c_rs, epi)
}

/// The density and colour heads ([`super::gemm::head_impl`]'s operations) on this
/// instruction set, by groups of 4 rows.
///
/// # Safety
/// The contract of [`super::gemm::head_impl`] (which [`super::head()`] checks), and this
/// instruction set runs on this CPU.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2,fma")]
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
    let group = |r0, o| head4(r0, k, o, x, x_rs, w, bias, out, out_rs);
    gemm::row_groups::<4>(rows, k, outs, x, x_rs, w, bias, out, out_rs, group)
}

/// Output `o` of rows r0..r0+4 with AVX2: each row's 16 partial sums in two registers
/// (the same chains as `head_impl`), then the pairwise tree of the four rows at once
/// by shuffles, each stage adding the same pairs as the scalar tree (lanes l and l+8,
/// l and l+4, then (0, 2) and (1, 3), then the two): the same bits.
///
/// # Safety
/// As [`super::gemm::head_impl`] for rows `r0..r0 + 4` (within its rows) and output `o`
/// (< outs), on a CPU that runs AVX2 and FMA (inlined into [`head`]).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn head4(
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
    let mut lo = [_mm256_setzero_ps(); 4];
    let mut hi = [_mm256_setzero_ps(); 4];
    for c in (0..k).step_by(16) {
        let (wl, wh) = (_mm256_loadu_ps(wo.add(c)), _mm256_loadu_ps(wo.add(c + 8)));
        for r in 0..4 {
            let xr = x.add((r0 + r) * x_rs + c);
            lo[r] = _mm256_fmadd_ps(_mm256_loadu_ps(xr), wl, lo[r]);
            hi[r] = _mm256_fmadd_ps(_mm256_loadu_ps(xr.add(8)), wh, hi[r]);
        }
    }
    // Lanes l + (l + 8): h[r] lane l of row r.
    let h: [__m256; 4] = from_fn(|r| _mm256_add_ps(lo[r], hi[r]));
    // l + (l + 4): q[t] holds rows 2t (lanes 0..4) and 2t + 1 (lanes 4..8).
    let q: [__m256; 2] = from_fn(|t| {
        let (a, b) = (h[2 * t], h[2 * t + 1]);
        let low = _mm256_permute2f128_ps::<0x20>(a, b);
        let high = _mm256_permute2f128_ps::<0x31>(a, b);
        _mm256_add_ps(low, high)
    });
    // (q0 + q2, q1 + q3): lanes [e0 e1] of rows 0, 2 in the lower half, 1, 3 upper.
    let e = _mm256_add_ps(
        _mm256_shuffle_ps::<0b01_00_01_00>(q[0], q[1]),
        _mm256_shuffle_ps::<0b11_10_11_10>(q[0], q[1]),
    );
    // e0 + e1: lanes 0, 1, 4, 5 hold rows 0, 2, 1, 3.
    let f = _mm256_add_ps(
        _mm256_shuffle_ps::<0b10_00_10_00>(e, e),
        _mm256_shuffle_ps::<0b11_01_11_01>(e, e),
    );
    let sums = _mm256_add_ps(f, _mm256_set1_ps(*bias.add(o)));
    let mut lanes = [0f32; 8];
    _mm256_storeu_ps(lanes.as_mut_ptr(), sums);
    for (r, lane) in [0, 4, 1, 5].into_iter().enumerate() {
        *out.add((r0 + r) * out_rs + o) = lanes[lane];
    }
}

/// [`super::sin_cos_slice`]'s lane loop compiled for this instruction set.
///
/// # Safety
/// This instruction set runs on this CPU (`x`, `s` and `c` of one length, as
/// [`super::sincos::sin_cos_blocks`] asserts).
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn sin_cos(x: &[f32], s: &mut [f32], c: &mut [f32]) {
    sincos::sin_cos_blocks(x, s, c)
}

/// [`super::octave_rows`]' blocks on this instruction set.
///
/// # Safety
/// This instruction set runs on this CPU, and the arguments are what
/// [`super::octave_rows`] checked (every row's extent in `out`, a one-run layout).
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn octave_rows(
    points: &[[f32; 3]],
    vars: Option<&[[f32; 3]]>,
    bands: usize,
    out: &mut [f32],
    stride: usize,
    layout: OctaveLayout,
    sc: &mut Scratch,
) {
    octaves::rows_impl::<Avx2>(points, vars, bands, out, stride, layout, sc)
}

/// Eight f64 lanes as two AVX vectors.
#[derive(Clone, Copy)]
struct F64x8(__m256d, __m256d);

impl F64x8 {
    /// # Safety
    /// `p` addresses 8 readable f64s; AVX runs on this CPU.
    #[inline(always)]
    unsafe fn load(p: *const f64) -> Self {
        F64x8(_mm256_loadu_pd(p), _mm256_loadu_pd(p.add(4)))
    }
    /// # Safety
    /// AVX runs on this CPU.
    #[inline(always)]
    unsafe fn mul(self, b: Self) -> Self {
        F64x8(_mm256_mul_pd(self.0, b.0), _mm256_mul_pd(self.1, b.1))
    }
    /// # Safety
    /// AVX runs on this CPU.
    #[inline(always)]
    unsafe fn add(self, b: Self) -> Self {
        F64x8(_mm256_add_pd(self.0, b.0), _mm256_add_pd(self.1, b.1))
    }
    /// # Safety
    /// AVX runs on this CPU.
    #[inline(always)]
    unsafe fn sub(self, b: Self) -> Self {
        F64x8(_mm256_sub_pd(self.0, b.0), _mm256_sub_pd(self.1, b.1))
    }
    /// Rounded to f32, to nearest even as `as f32`.
    ///
    /// # Safety
    /// AVX runs on this CPU.
    #[inline(always)]
    unsafe fn to_f32(self) -> __m256 {
        let lo = _mm256_castps128_ps256(_mm256_cvtpd_ps(self.0));
        _mm256_insertf128_ps::<1>(lo, _mm256_cvtpd_ps(self.1))
    }
}

impl BlockBands for Avx2 {
    const COORDINATE_MAJOR: bool = true;
    const CHAINS_DAMPINGS: bool = true;

    #[inline(always)]
    unsafe fn block(
        sc: &mut Scratch,
        damped: bool,
        n: usize,
        _vector_path: &[usize],
        bands: usize,
        rows: *mut f32,
        stride: usize,
        layout: OctaveLayout,
    ) {
        let Scratch {
            sd,
            cd,
            damp,
            features,
        } = sc;
        let feat = &mut features.0;
        let width = 6 * bands;
        let two = F64x8(_mm256_set1_pd(2.0), _mm256_set1_pd(2.0));
        let exponent = _mm256_set1_epi32(0x7f80_0000);
        // flush_subnormal: a zero exponent field (zeros and subnormals) becomes +0;
        // normal, infinite and NaN lanes are kept, as there.
        let flush = |r: __m256| {
            let field = _mm256_and_si256(_mm256_castps_si256(r), exponent);
            let zero = _mm256_cmpeq_epi32(field, _mm256_setzero_si256());
            _mm256_andnot_ps(_mm256_castsi256_ps(zero), r)
        };
        let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let tiny = _mm256_set1_pd(NEGLIGIBLE_DAMPING);
        for g0 in (0..n).step_by(8) {
            let lane = |k: usize| Self::lane(g0, k);
            let load = |a: &[f64], k: usize| F64x8::load(a.as_ptr().add(lane(k)));
            // Feature f's row of the group, unchecked: a one-run layout's positions
            // are below 6·bands ≤ the buffer's rows (`octave_rows` checked the layout).
            let feat_rows = feat.as_mut_ptr();
            let row_of = |f: usize| {
                debug_assert!(f < 6 * bands);
                (*feat_rows.add(f)).as_mut_ptr()
            };
            // Coordinate by coordinate: one chain's sines, cosines and dampings stay in
            // registers (all three coordinates' at once, 18 vectors, were spilled to the
            // stack every band).
            for k in 0..3 {
                let mut s = load(&sd[..], k);
                let mut c = load(&cd[..], k);
                // The coordinate's damping of the current band: the table's at the
                // exact bands, the fourth power of the band below's between (as in
                // `block_dampings`). Once all eight are below NEGLIGIBLE_DAMPING, the
                // coordinate's bands are +0 in all eight points from there on: the
                // dampings only fall (within 1e-12 relative), so every later product
                // would flush to +0 as well. The dampings of points past n are 1, never
                // below. (Band 0 is an exact band: its load replaces this placeholder.)
                let mut d = two;
                let mut live = bands;
                for l in 0..bands {
                    let at = l * layout.step + k;
                    if damped {
                        d = if l % EXACT_DAMPING_EVERY == 0 {
                            load(&damp[l], k)
                        } else {
                            let p2 = d.mul(d);
                            p2.mul(p2)
                        };
                        let lo = _mm256_cmp_pd::<_CMP_LT_OQ>(d.0, tiny);
                        let hi = _mm256_cmp_pd::<_CMP_LT_OQ>(d.1, tiny);
                        if _mm256_movemask_pd(_mm256_and_pd(lo, hi)) == 0b1111 {
                            live = l;
                            break;
                        }
                    }
                    let (rs, rc) = if damped {
                        (flush(s.mul(d).to_f32()), flush(c.mul(d).to_f32()))
                    } else {
                        (s.to_f32(), c.to_f32())
                    };
                    _mm256_store_ps(row_of(at), rs);
                    _mm256_store_ps(row_of(at + layout.cos_offset), rc);
                    // Sines (s + s)·c (2·s exactly, off the multipliers), cosines
                    // (c − s)(c + s).
                    let (a, b) = (s, c);
                    s = a.add(a).mul(b);
                    c = b.sub(a).mul(b.add(a));
                }
                let zero = _mm256_setzero_ps();
                for l in live..bands {
                    let at = l * layout.step + k;
                    _mm256_store_ps(row_of(at), zero);
                    _mm256_store_ps(row_of(at + layout.cos_offset), zero);
                }
            }
            // Eight features of the group at a time, transposed to eight of each row;
            // the features past the width (of the last eight) are stale, not stored.
            let points = (n - g0).min(8);
            let row: [*mut f32; 8] = from_fn(|g| rows.add((g0 + g) * stride + layout.first));
            // Unchecked as `row_of`: f0 + q < 6·bands rounded up to eight, ≤ the rows.
            let eight = |f0: usize| {
                transpose(from_fn(|q| {
                    _mm256_load_ps((*feat_rows.add(f0 + q)).as_ptr())
                }))
            };
            let whole = if points == 8 { width / 8 * 8 } else { 0 };
            for f0 in (0..whole).step_by(8) {
                let t = eight(f0);
                for g in 0..8 {
                    _mm256_storeu_ps(row[g].add(f0), t[g]);
                }
            }
            for f0 in (whole..width).step_by(8) {
                let t = eight(f0);
                let kept = (width - f0).min(8) as i32;
                let mask = _mm256_cmpgt_epi32(_mm256_set1_epi32(kept), lanes);
                for g in 0..points {
                    _mm256_maskstore_ps(row[g].add(f0), mask, t[g]);
                }
            }
        }
    }
}

/// The 8×8 transpose of f32 lanes: out[g] lane f = v[f] lane g.
///
/// # Safety
/// AVX runs on this CPU.
#[inline(always)]
unsafe fn transpose(v: [__m256; 8]) -> [__m256; 8] {
    let lo = |a, b| _mm256_unpacklo_ps(a, b);
    let hi = |a, b| _mm256_unpackhi_ps(a, b);
    // t[2m], t[2m + 1]: rows 2m and 2m + 1 interleaved, lanes 0, 1, 4, 5 and 2, 3, 6, 7.
    let t = [
        lo(v[0], v[1]),
        hi(v[0], v[1]),
        lo(v[2], v[3]),
        hi(v[2], v[3]),
        lo(v[4], v[5]),
        hi(v[4], v[5]),
        lo(v[6], v[7]),
        hi(v[6], v[7]),
    ];
    // u[q] (q < 4): lane q and lane q + 4 of rows 0–3; u[4 + q] the same of rows 4–7.
    let u = [
        _mm256_shuffle_ps::<0x44>(t[0], t[2]),
        _mm256_shuffle_ps::<0xEE>(t[0], t[2]),
        _mm256_shuffle_ps::<0x44>(t[1], t[3]),
        _mm256_shuffle_ps::<0xEE>(t[1], t[3]),
        _mm256_shuffle_ps::<0x44>(t[4], t[6]),
        _mm256_shuffle_ps::<0xEE>(t[4], t[6]),
        _mm256_shuffle_ps::<0x44>(t[5], t[7]),
        _mm256_shuffle_ps::<0xEE>(t[5], t[7]),
    ];
    [
        _mm256_permute2f128_ps::<0x20>(u[0], u[4]),
        _mm256_permute2f128_ps::<0x20>(u[1], u[5]),
        _mm256_permute2f128_ps::<0x20>(u[2], u[6]),
        _mm256_permute2f128_ps::<0x20>(u[3], u[7]),
        _mm256_permute2f128_ps::<0x31>(u[0], u[4]),
        _mm256_permute2f128_ps::<0x31>(u[1], u[5]),
        _mm256_permute2f128_ps::<0x31>(u[2], u[6]),
        _mm256_permute2f128_ps::<0x31>(u[3], u[7]),
    ]
}

// A group loads eight lanes of a block's arrays from its first point.
const _: () = assert!(
    BLOCK.is_multiple_of(8),
    "groups of eight points tile a block"
);
