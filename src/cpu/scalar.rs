//! Portable code, for CPUs without AVX2: the lanes of the products' tiles as arrays of 8,
//! the octaves coordinate by coordinate, and the entry points of every kernel family
//! (fused multiply-adds through `f32::mul_add`, libm's `fma` where the CPU lacks them).

use super::gemm::{self, RawEpilogue, RawTerm};
use super::lanes::Lanes;
use super::octaves::{self, coordinate_bands, ByPoints, OctaveLayout, PointBands, Scratch};
use super::octaves::{DAMP_ROW, MAX_OCTAVES};
use super::sincos;

/// Portable code: the products in lanes of 8 (as AVX2's), the octaves coordinate by
/// coordinate with the operations of the vector forms, for CPUs without AVX2.
pub(super) struct Scalar;

// The contract of every method is the trait's (crate::cpu::lanes).
impl Lanes for Scalar {
    const V: usize = 8;
    const NV_MAX: usize = 2;
    const PACK_B: bool = false;
    type F = [f32; 8];
    #[inline(always)]
    unsafe fn zero() -> Self::F {
        [0.0; 8]
    }
    #[inline(always)]
    unsafe fn splat(x: f32) -> Self::F {
        [x; 8]
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> Self::F {
        std::ptr::read_unaligned(p as *const [f32; 8])
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: Self::F) {
        std::ptr::write_unaligned(p as *mut [f32; 8], v)
    }
    #[inline(always)]
    unsafe fn prefetch(_: *const f32) {}
    #[inline(always)]
    unsafe fn fma(a: Self::F, b: Self::F, c: Self::F) -> Self::F {
        std::array::from_fn(|l| a[l].mul_add(b[l], c[l]))
    }
    #[inline(always)]
    unsafe fn add(a: Self::F, b: Self::F) -> Self::F {
        std::array::from_fn(|l| a[l] + b[l])
    }
    #[inline(always)]
    unsafe fn relu(a: Self::F) -> Self::F {
        a.map(|v| if v > 0.0 { v } else { 0.0 })
    }
    #[inline(always)]
    unsafe fn keep_where_positive(g: Self::F, y: Self::F) -> Self::F {
        std::array::from_fn(|l| if y[l] > 0.0 { g[l] } else { 0.0 })
    }
}

impl PointBands for Scalar {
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
        for g in 0..G {
            for k in 0..3 {
                let row_k = row[g].add(k);
                let damp_k = |l: usize| damp[l][j[g] + k];
                coordinate_bands(s[g][k], c[g][k], None, damped, damp_k, bands, row_k, layout);
            }
        }
    }
}

/// [`super::gemm::gemm_lanes`] in portable code.
///
/// # Safety
/// The contract of [`super::gemm::gemm_lanes`] (which [`super::gemm()`] checks).
pub(super) unsafe fn gemm(
    m: usize,
    n: usize,
    terms: &[RawTerm],
    c: *mut f32,
    c_rs: usize,
    epi: &RawEpilogue,
) {
    gemm::gemm_lanes::<Scalar>(m, n, terms, c, c_rs, epi)
}

/// The density and colour heads in portable code.
///
/// # Safety
/// The contract of [`super::gemm::head_impl`] (which [`super::head()`] checks).
#[allow(clippy::too_many_arguments)]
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
    gemm::head_impl(rows, k, outs, x, x_rs, w, bias, out, out_rs)
}

/// [`super::sin_cos_slice`]'s lane loop in portable code (`unsafe` only to share the
/// instruction sets' signature in `dispatch!`).
///
/// # Safety
/// None beyond the instruction sets' (`x`, `s` and `c` of one length, as
/// [`super::sincos::sin_cos_blocks`] asserts).
pub(super) unsafe fn sin_cos(x: &[f32], s: &mut [f32], c: &mut [f32]) {
    sincos::sin_cos_blocks(x, s, c)
}

/// [`super::octave_rows`]' blocks in portable code.
///
/// # Safety
/// The arguments are what [`super::octave_rows`] checked (every row's extent in `out`, a
/// one-run layout).
pub(super) unsafe fn octave_rows(
    points: &[[f32; 3]],
    vars: Option<&[[f32; 3]]>,
    bands: usize,
    out: &mut [f32],
    stride: usize,
    layout: OctaveLayout,
    sc: &mut Scratch,
) {
    octaves::rows_impl::<ByPoints<Scalar>>(points, vars, bands, out, stride, layout, sc)
}
