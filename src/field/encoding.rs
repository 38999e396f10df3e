//! Input encodings: positional encoding (NeRF), footprint encoding (scale-conditioned
//! NeRF), integrated positional encoding over Gaussians (Mip-NeRF), and the guards
//! they need.
//!
//! Layouts follow the references (docs/methods.md, "Positional encoding", "Mip-NeRF's
//! frustums and IPE"):
//! - PE, NeRF layout: `[x, sin(2^0 x), cos(2^0 x), …, sin(2^{L−1} x), cos(2^{L−1} x)]`,
//!   each sin/cos over the 3 coordinates, frequencies without π (as in the code): 3 + 6L.
//! - Footprint PE (the study's Eq. 4, with π): `[sin(2^l π s), cos(2^l π s)]`, l < L.
//! - IPE, Mip-NeRF layout: `[sin(y)·e^{−v/2} for (l, xyz)] ++ [cos(y)·e^{−v/2}]` with
//!   y = 2^l μ, v = 4^l σ², l < L, no identity term: 6L.
//!
//! The encoders work on many points at once ([`positional_encoding_rows`] and its
//! siblings, one row per point). PE and IPE write their bands straight into the rows
//! by the double-angle step ([`crate::cpu::octave_rows`]); the footprint encodings gather a
//! block's arguments, evaluate their sines and cosines in vector lanes ([`sin_cos_slice`],
//! in f64, correctly rounded to f32 but for ties closer than 8e-16) and scatter them into
//! the rows. The single-point functions are the same code on one row, so both give the
//! same bits.

use crate::cpu::{octave_rows, sin_cos_slice, OctaveLayout, MAX_OCTAVES};
use crate::data::camera::RayShape;
// The guards live with the vector sine and cosine that apply them; re-exported here, with
// the encodings that need them.
pub use crate::cpu::{flush_subnormal, safe_sin_cos};
pub use crate::data::camera::safe_normalize;

/// `safe_sin`: see [`safe_sin_cos`].
#[inline]
pub fn safe_sin(x: f32) -> f32 {
    safe_sin_cos(x).0
}

/// `safe_cos`: see [`safe_sin_cos`].
#[inline]
pub fn safe_cos(x: f32) -> f32 {
    safe_sin_cos(x).1
}

/// Width of the NeRF positional encoding of a 3-vector with identity: 3 + 6L.
pub const fn pe_width(bands: usize) -> usize {
    3 + 6 * bands
}

/// View-direction features: PE with 4 bands and identity.
pub const DIR_FEATURES: usize = pe_width(4);

/// Writes the NeRF positional encoding of `x` (identity included) into `out`
/// (length 3 + 6·bands).
pub fn positional_encoding(x: [f32; 3], bands: usize, out: &mut [f32]) {
    debug_assert_eq!(out.len(), pe_width(bands));
    positional_encoding_rows(&[x], bands, out, pe_width(bands));
}

/// Writes the study's footprint encoding `[sin(2^l π s), cos(2^l π s)]`, l < bands,
/// into `out` (length 2·bands).
pub fn footprint_encoding(s: f32, bands: usize, out: &mut [f32]) {
    debug_assert_eq!(out.len(), 2 * bands);
    footprint_encoding_rows(&[s], bands, out, 2 * bands);
}

/// Period, in units of x, of the lowest band of [`log_footprint_encoding`]: 16 pyramid
/// levels, so that every x the pyramid and the depth range produce (0 to about 8) has its
/// own feature vector.
pub const LOG_FOOTPRINT_PERIOD: f32 = 16.0;

/// The footprint encoding of `scale_log`: `[sin(2^l · 2π x / P), cos(2^l · 2π x / P)]`,
/// l < bands, with x = log₂(s / s_ref) and P = [`LOG_FOOTPRINT_PERIOD`]; periods of 16,
/// 8, 4 and 2 levels for 4 bands (the finest band flips sign from one level to the next).
pub fn log_footprint_encoding(x: f32, bands: usize, out: &mut [f32]) {
    debug_assert_eq!(out.len(), 2 * bands);
    log_footprint_encoding_rows(&[x], bands, out, 2 * bands);
}

/// Guard `safe_log_footprint`: log₂(s / s_ref), with s clamped to at least
/// s_ref·2^−16 (a footprint of 0, or NaN, would give −∞ or NaN): x ≥ −16.
pub fn safe_log_footprint(s: f32, reference: f32) -> f32 {
    let floor = reference * f32::powi(2.0, -16);
    let s = if s >= floor { s } else { floor };
    (s / reference).log2()
}

/// Values per block of the footprint encoders: one block's arguments (up to 16 per value)
/// fit a few KiB of scratch.
const ROWS_PER_BLOCK: usize = 16;
/// Frequency bands the batched encoders accept (the guards are tested up to 2^15): the
/// octaves' limit.
pub const MAX_BANDS: usize = MAX_OCTAVES;

/// [`positional_encoding`] of every point: row i of `out`, starting at `out[i * stride]`,
/// receives the 3 + 6·bands features of `points[i]`; the rest of each row is untouched.
pub fn positional_encoding_rows(points: &[[f32; 3]], bands: usize, out: &mut [f32], stride: usize) {
    let w = pe_width(bands);
    check_rows(points.len(), w, out.len(), stride, bands);
    if bands == 0 {
        for (i, p) in points.iter().enumerate() {
            out[i * stride..][..3].copy_from_slice(p);
        }
        return;
    }
    for (i, p) in points.iter().enumerate() {
        out[i * stride..][..3].copy_from_slice(p);
    }
    let layout = OctaveLayout {
        first: 3,
        step: 6,
        cos_offset: 3,
    };
    octave_rows(points, None, bands, out, stride, layout);
}

/// [`footprint_encoding`] of every footprint: row i (at `out[i * stride]`) receives the
/// 2·bands features of `s[i]`.
pub fn footprint_encoding_rows(s: &[f32], bands: usize, out: &mut [f32], stride: usize) {
    sine_bands_rows(s, std::f32::consts::PI, bands, out, stride)
}

/// [`log_footprint_encoding`] of every x = log₂(s / s_ref): row i (at `out[i * stride]`)
/// receives the 2·bands features of `x[i]`.
pub fn log_footprint_encoding_rows(x: &[f32], bands: usize, out: &mut [f32], stride: usize) {
    let base = std::f32::consts::TAU / LOG_FOOTPRINT_PERIOD;
    sine_bands_rows(x, base, bands, out, stride)
}

/// `[sin(2^l·base·v), cos(2^l·base·v)]`, l < bands, of every value into its row: the two
/// footprint encodings, which differ only in the base frequency.
fn sine_bands_rows(values: &[f32], base: f32, bands: usize, out: &mut [f32], stride: usize) {
    check_rows(values.len(), 2 * bands, out.len(), stride, bands);
    if bands == 0 {
        return;
    }
    with_scratch(|sc| {
        for (b, block) in values.chunks(ROWS_PER_BLOCK).enumerate() {
            for (&v, a) in block.iter().zip(sc.arg.chunks_exact_mut(bands)) {
                for (l, al) in a.iter_mut().enumerate() {
                    // Evaluated as (2^l·base)·v, as the one-value form always was.
                    *al = (1u32 << l) as f32 * base * v;
                }
            }
            let len = block.len() * bands;
            sin_cos_slice(&sc.arg[..len], &mut sc.sn[..len], &mut sc.cs[..len]);
            for i in 0..block.len() {
                let row = &mut out[(b * ROWS_PER_BLOCK + i) * stride..][..2 * bands];
                let (sn, cs) = (&sc.sn[i * bands..], &sc.cs[i * bands..]);
                for (l, pair) in row.chunks_exact_mut(2).enumerate() {
                    pair.copy_from_slice(&[sn[l], cs[l]]);
                }
            }
        }
    })
}

/// [`integrated_positional_encoding`] of every Gaussian: row i (at `out[i * stride]`)
/// receives the 6·degrees features of (`means[i]`, `vars[i]`).
pub fn integrated_positional_encoding_rows(
    means: &[[f32; 3]],
    vars: &[[f32; 3]],
    degrees: usize,
    out: &mut [f32],
    stride: usize,
) {
    assert_eq!(means.len(), vars.len(), "IPE: one variance per mean");
    check_rows(means.len(), 6 * degrees, out.len(), stride, degrees);
    if degrees == 0 {
        return;
    }
    let layout = OctaveLayout {
        first: 0,
        step: 3,
        cos_offset: 3 * degrees,
    };
    octave_rows(means, Some(vars), degrees, out, stride, layout);
}

fn check_rows(rows: usize, width: usize, out_len: usize, stride: usize, bands: usize) {
    assert!(
        bands <= MAX_BANDS,
        "{bands} frequency bands: at most {MAX_BANDS}"
    );
    assert!(
        width <= stride || rows <= 1,
        "rows of {width} features overlap at stride {stride}"
    );
    assert!(
        rows == 0 || out_len >= (rows - 1) * stride + width,
        "{rows} rows of {width} features at stride {stride} need more than {out_len} floats"
    );
}

/// Floats per scratch array: one footprint block's arguments or results.
const SCRATCH_LEN: usize = ROWS_PER_BLOCK * MAX_BANDS;

/// One footprint block's arguments and results.
struct Scratch {
    arg: Vec<f32>,
    sn: Vec<f32>,
    cs: Vec<f32>,
}

thread_local! {
    /// Allocated (and zeroed) once per thread, not per call: zeroing the arrays per block of
    /// 16 points cost as much as their sines (2.8 % of the cpu step in memset).
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::new(Scratch {
        arg: vec![0.0; SCRATCH_LEN],
        sn: vec![0.0; SCRATCH_LEN],
        cs: vec![0.0; SCRATCH_LEN],
    });
}

fn with_scratch<R>(f: impl FnOnce(&mut Scratch) -> R) -> R {
    SCRATCH.with(|s| f(&mut s.borrow_mut()))
}

/// Integrated positional encoding of a Gaussian with mean `mean` and diagonal covariance
/// `var` (Mip-NeRF Eq. 14): E[sin(2^l x)] = sin(2^l μ)·exp(−4^l σ²/2), likewise cos.
/// `out` has length 6·degrees. A zero variance gives plain PE (without identity); a huge,
/// infinite or NaN variance gives 0 (the feature is averaged away), never NaN.
pub fn integrated_positional_encoding(
    mean: [f32; 3],
    var: [f32; 3],
    degrees: usize,
    out: &mut [f32],
) {
    debug_assert_eq!(out.len(), 6 * degrees);
    integrated_positional_encoding_rows(&[mean], &[var], degrees, out, 6 * degrees);
}

/// Mean and variances of a conical frustum [t0, t1] of a cone with base radius `radius`
/// (at t = 1) along direction `d` (unnormalised), lifted to a 3-D Gaussian with diagonal
/// covariance (Mip-NeRF Eq. 7–8, the numerically stable μ/h form).
///
/// Returns (mean, diagonal variance). Guards: ‖d‖² clamped at f32::MIN_POSITIVE (a zero
/// direction gives d_i²/‖d‖² = 0, not NaN; the references' 1e-10 would also distort every
/// direction shorter than 1e-5); the moments are evaluated scale-free (see
/// [`frustum_moments`]), with the denominator clamped at f32::MIN_POSITIVE (t0 = t1 = 0).
pub fn conical_frustum_gaussian(
    origin: [f32; 3],
    d: [f32; 3],
    t0: f32,
    t1: f32,
    radius: f32,
) -> ([f32; 3], [f32; 3]) {
    RayLift::new(origin, d).segment(RayShape::Cone, t0, t1, radius)
}

/// Mean and diagonal variance of the segment [t0, t1] of a ray of shape `shape`.
pub fn frustum_gaussian(
    shape: RayShape,
    origin: [f32; 3],
    d: [f32; 3],
    t0: f32,
    t1: f32,
    radius: f32,
) -> ([f32; 3], [f32; 3]) {
    RayLift::new(origin, d).segment(shape, t0, t1, radius)
}

/// What [`frustum_gaussian`] computes once per ray: the origin, the direction, its squared
/// components and the share of each axis perpendicular to it, (1 − d_i²/‖d‖²) ≥ 0 (three
/// divisions a ray instead of a sample: a third of Mip-NeRF's frustum time).
#[derive(Clone, Copy, Debug)]
pub struct RayLift {
    origin: [f32; 3],
    d: [f32; 3],
    d2: [f32; 3],
    perp: [f32; 3],
}

impl RayLift {
    pub fn new(origin: [f32; 3], d: [f32; 3]) -> Self {
        let d2 = [d[0] * d[0], d[1] * d[1], d[2] * d[2]];
        let dn2 = (d2[0] + d2[1] + d2[2]).max(f32::MIN_POSITIVE);
        Self {
            origin,
            d,
            d2,
            perp: d2.map(|v| (1.0 - v / dn2).max(0.0)),
        }
    }

    /// [`frustum_gaussian`] of the segment [t0, t1] of this ray.
    pub fn segment(&self, shape: RayShape, t0: f32, t1: f32, radius: f32) -> ([f32; 3], [f32; 3]) {
        let (mean, var) = self.segments(shape, &[t0], &[t1], radius);
        (mean[0], var[0])
    }

    /// [`RayLift::segment`] of N segments [t0[i], t1[i]] at once, the same bits lane by
    /// lane: the moments in loops over the lanes, which the compiler vectorises (their
    /// two divisions a segment were scalar).
    #[inline(always)]
    pub fn segments<const N: usize>(
        &self,
        shape: RayShape,
        t0: &[f32; N],
        t1: &[f32; N],
        radius: f32,
    ) -> ([[f32; 3]; N], [[f32; 3]; N]) {
        let moments = match shape {
            RayShape::Cone => frustum_moment_lanes(t0, t1, radius),
            RayShape::Cylinder => cylinder_moment_lanes(t0, t1, radius),
        };
        self.lift(moments)
    }

    /// Lifts (t mean, t variance, radial variance) along the ray to a world-space Gaussian
    /// with diagonal covariance: mean o + t̄·d, variance σ_t²·d_i² + σ_r²(1 − d_i²/‖d‖²).
    #[inline(always)]
    fn lift<const N: usize>(
        &self,
        (t_mean, t_var, r_var): Lanes3<N>,
    ) -> ([[f32; 3]; N], [[f32; 3]; N]) {
        let mut mean = [[0f32; 3]; N];
        let mut var = [[0f32; 3]; N];
        for i in 0..N {
            for c in 0..3 {
                mean[i][c] = self.origin[c] + t_mean[i] * self.d[c];
                var[i][c] = t_var[i] * self.d2[c] + r_var[i] * self.perp[c];
            }
        }
        (mean, var)
    }
}

/// Three quantities of N segments, lane by lane.
type Lanes3<const N: usize> = ([f32; N], [f32; N], [f32; N]);

/// Moments of a cylinder segment [t0, t1] of radius r, uniform in its volume: mean t at
/// the midpoint, variance (t1 − t0)²/12 along the ray, r²/4 across it.
pub fn cylinder_moments(t0: f32, t1: f32, radius: f32) -> (f32, f32, f32) {
    let (m, vt, vr) = cylinder_moment_lanes(&[t0], &[t1], radius);
    (m[0], vt[0], vr[0])
}

/// [`cylinder_moments`] lane by lane.
#[inline(always)]
fn cylinder_moment_lanes<const N: usize>(t0: &[f32; N], t1: &[f32; N], radius: f32) -> Lanes3<N> {
    let mut out = ([0f32; N], [0f32; N], [radius * radius / 4.0; N]);
    for i in 0..N {
        let hw = 0.5 * (t1[i] - t0[i]);
        out.0[i] = 0.5 * (t0[i] + t1[i]);
        out.1[i] = hw * hw / 3.0;
    }
    out
}

/// Moments of a conical frustum along t (stable form): (mean t, variance of t along the
/// ray, variance perpendicular to it). Exposed for tests.
///
/// Eq. 7 is evaluated through the scale-free ratios q = h²/(3μ² + h²) ∈ [0, 1] and
/// p = (12μ² − h²)/(3μ² + h²), computed on μ and h divided by the larger of the two:
/// t_mean = μ(1 + 2q), t_var = h²(1/3 − (4/15)qp),
/// r_var = (rμ)²/4 + (rh)²(5/12 − (4/15)q).
/// Written with h⁴ and (3μ² + h²)² as in the paper, f32 intermediates underflow already at
/// t ≈ 1e-9 (and overflow at t ≈ 1e10), silently turning t_var into h²/3 or 0.
pub fn frustum_moments(t0: f32, t1: f32, radius: f32) -> (f32, f32, f32) {
    let (m, vt, vr) = frustum_moment_lanes(&[t0], &[t1], radius);
    (m[0], vt[0], vr[0])
}

/// [`frustum_moments`] lane by lane (both branches of the rescaling evaluated, then
/// selected, so that the loop vectorises).
#[inline(always)]
fn frustum_moment_lanes<const N: usize>(t0: &[f32; N], t1: &[f32; N], radius: f32) -> Lanes3<N> {
    let mut out = ([0f32; N], [0f32; N], [0f32; N]);
    for i in 0..N {
        let mu = 0.5 * (t0[i] + t1[i]);
        let hw = 0.5 * (t1[i] - t0[i]);
        let scale = mu.abs().max(hw.abs());
        let rescale = scale > 0.0 && scale.is_finite();
        let (m, h) = if rescale {
            (mu / scale, hw / scale)
        } else {
            (mu, hw)
        };
        let denom = (3.0 * m * m + h * h).max(f32::MIN_POSITIVE);
        let q = h * h / denom;
        let p = (12.0 * m * m - h * h) / denom;
        out.0[i] = mu + 2.0 * mu * q;
        out.1[i] = (hw * hw * (1.0 / 3.0 - (4.0 / 15.0) * q * p)).max(0.0);
        let (rm, rh) = (radius * mu, radius * hw);
        let r_var = rm * rm / 4.0 + rh * rh * (5.0 / 12.0 - (4.0 / 15.0) * q);
        out.2[i] = r_var.max(0.0);
    }
    out
}
