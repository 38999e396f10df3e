//! Input encodings: positional encoding (NeRF), footprint encoding (scale-conditioned
//! NeRF), integrated positional encoding over Gaussians (Mip-NeRF), and the guards
//! they need.
//!
//! Layouts follow the references (REFERENCE.md §4, §5):
//! - PE, NeRF layout: `[x, sin(2^0 x), cos(2^0 x), …, sin(2^{L−1} x), cos(2^{L−1} x)]`,
//!   each sin/cos over the 3 coordinates, frequencies without π (as in the code): 3 + 6L.
//! - Footprint PE (the study's Eq. 4, with π): `[sin(2^l π s), cos(2^l π s)]`, l < L.
//! - IPE, Mip-NeRF layout: `[sin(y)·e^{−v/2} for (l, xyz)] ++ [cos(y)·e^{−v/2}]` with
//!   y = 2^l μ, v = 4^l σ², l < L, no identity term: 6L.

use crate::data::camera::RayShape;

/// `safe_sin_cos`: sine and cosine that stay finite and accurate for any f32 argument.
///
/// Frequencies up to 2^15 times coordinates up to 1e4 give arguments near 3e8 rad, where
/// a naive range reduction (x mod 2π in f32) loses every digit. Two facts keep the error
/// bounded: the argument 2^l·x is exact in f32 (scaling by a power of two), and the
/// platform's `sinf`/`cosf` reduce the argument exactly (Payne–Hanek), so the result
/// is within about one f32 ulp of the f64 sine of the same f32 input. Non-finite input
/// (NaN, ±inf) gives (0, 0) instead of NaN.
#[inline]
pub fn safe_sin_cos(x: f32) -> (f32, f32) {
    if x.is_finite() {
        x.sin_cos()
    } else {
        (0.0, 0.0)
    }
}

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

/// Writes the NeRF positional encoding of `x` (identity included) into `out`
/// (length 3 + 6·bands).
pub fn positional_encoding(x: [f32; 3], bands: usize, out: &mut [f32]) {
    debug_assert_eq!(out.len(), pe_width(bands));
    out[..3].copy_from_slice(&x);
    for l in 0..bands {
        let freq = (1u32 << l) as f32;
        let base = 3 + 6 * l;
        for c in 0..3 {
            let (s, co) = safe_sin_cos(freq * x[c]);
            out[base + c] = s;
            out[base + 3 + c] = co;
        }
    }
}

/// Writes the study's footprint encoding `[sin(2^l π s), cos(2^l π s)]`, l < bands,
/// into `out` (length 2·bands).
pub fn footprint_encoding(s: f32, bands: usize, out: &mut [f32]) {
    debug_assert_eq!(out.len(), 2 * bands);
    for l in 0..bands {
        let (sn, co) = safe_sin_cos((1u32 << l) as f32 * std::f32::consts::PI * s);
        out[2 * l] = sn;
        out[2 * l + 1] = co;
    }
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
    let base = std::f32::consts::TAU / LOG_FOOTPRINT_PERIOD;
    for l in 0..bands {
        let (sn, co) = safe_sin_cos((1u32 << l) as f32 * base * x);
        out[2 * l] = sn;
        out[2 * l + 1] = co;
    }
}

/// Guard `safe_log_footprint`: log₂(s / s_ref), with s clamped to at least
/// s_ref·2^−16 (a footprint of 0, or NaN, would give −∞ or NaN): x ≥ −16.
pub fn safe_log_footprint(s: f32, reference: f32) -> f32 {
    let floor = reference * f32::powi(2.0, -16);
    let s = if s >= floor { s } else { floor };
    (s / reference).log2()
}

/// `safe_normalize`: unit vector of `d`. When ‖d‖² is not a normal f32 (lengths below
/// ~1e-19 or above ~1e19) `d` is first divided by its largest component, so the result is
/// still a unit vector; a zero or non-finite direction gives a finite (zero) vector rather
/// than NaN.
pub fn safe_normalize(d: [f32; 3]) -> [f32; 3] {
    let n2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
    if n2 >= f32::MIN_POSITIVE && n2.is_finite() {
        let inv = 1.0 / n2.sqrt();
        return [d[0] * inv, d[1] * inv, d[2] * inv];
    }
    let s = d[0].abs().max(d[1].abs()).max(d[2].abs());
    if !(s > 0.0 && s.is_finite() && d.iter().all(|v| v.is_finite())) {
        return [0.0; 3];
    }
    let e = [d[0] / s, d[1] / s, d[2] / s];
    let inv = 1.0 / (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
    [e[0] * inv, e[1] * inv, e[2] * inv]
}

/// Guard `flush_subnormal`: values below f32's normal range (|x| < 2^−126) become 0.
///
/// IPE's damping exp(−4^l σ²/2) of the high degrees lands in the subnormal range for a
/// band of variances before it underflows to 0, and every multiply-add with a subnormal
/// operand takes a microcode assist on x86: measured, the first layer's products on
/// Mip-NeRF's features ran ~5× slower than on NeRF's (the paper step 2.16 s vs 1.79 s).
/// The change is below 1.2e-38 in absolute value, far under any feature's resolution.
pub fn flush_subnormal(x: f32) -> f32 {
    if x.abs() < f32::MIN_POSITIVE {
        0.0
    } else {
        x
    }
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
    let half = 3 * degrees;
    for l in 0..degrees {
        let freq = (1u32 << l) as f32;
        let freq2 = freq * freq;
        for c in 0..3 {
            let y = freq * mean[c];
            // Variance clamped at 0: a negative rounding residue must not amplify. NaN is
            // tested before the clamp: f32::max returns the non-NaN operand, so a NaN
            // variance would otherwise become 0 and pass the feature through undamped.
            let v = freq2 * var[c];
            let damp = if v.is_nan() {
                0.0
            } else {
                (-0.5 * v.max(0.0)).exp()
            };
            let (sn, co) = safe_sin_cos(y);
            out[3 * l + c] = flush_subnormal(sn * damp);
            out[half + 3 * l + c] = flush_subnormal(co * damp);
        }
    }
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
    lift_gaussian(origin, d, frustum_moments(t0, t1, radius))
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
    match shape {
        RayShape::Cone => conical_frustum_gaussian(origin, d, t0, t1, radius),
        RayShape::Cylinder => lift_gaussian(origin, d, cylinder_moments(t0, t1, radius)),
    }
}

/// Moments of a cylinder segment [t0, t1] of radius r, uniform in its volume: mean t at
/// the midpoint, variance (t1 − t0)²/12 along the ray, r²/4 across it.
pub fn cylinder_moments(t0: f32, t1: f32, radius: f32) -> (f32, f32, f32) {
    let hw = 0.5 * (t1 - t0);
    (0.5 * (t0 + t1), hw * hw / 3.0, radius * radius / 4.0)
}

/// Lifts (t mean, t variance, radial variance) along direction d to a world-space
/// Gaussian with diagonal covariance: mean o + t̄·d, variance σ_t²·d_i² + σ_r²(1 − d_i²/‖d‖²).
fn lift_gaussian(
    origin: [f32; 3],
    d: [f32; 3],
    (t_mean, t_var, r_var): (f32, f32, f32),
) -> ([f32; 3], [f32; 3]) {
    let d2 = [d[0] * d[0], d[1] * d[1], d[2] * d[2]];
    let dn2 = (d2[0] + d2[1] + d2[2]).max(f32::MIN_POSITIVE);
    let mut mean = [0f32; 3];
    let mut var = [0f32; 3];
    for c in 0..3 {
        mean[c] = origin[c] + t_mean * d[c];
        var[c] = t_var * d2[c] + r_var * (1.0 - d2[c] / dn2).max(0.0);
    }
    (mean, var)
}

/// Moments of a conical frustum along t (stable form): (mean t, variance of t along the
/// ray, variance perpendicular to it). Exposed for tests.
///
/// Eq. 7 is evaluated through the scale-free ratios q = h²/(3μ² + h²) ∈ [0, 1] and
/// p = (12μ² − h²)/(3μ² + h²), computed on μ and h divided by the larger of the two:
/// t_mean = μ(1 + 2q), t_var = h²(1/3 − (4/15)qp), r_var = (rμ)²/4 + (rh)²(5/12 − (4/15)q).
/// Written with h⁴ and (3μ² + h²)² as in the paper, f32 intermediates underflow already at
/// t ≈ 1e-9 (and overflow at t ≈ 1e10), silently turning t_var into h²/3 or 0.
pub fn frustum_moments(t0: f32, t1: f32, radius: f32) -> (f32, f32, f32) {
    let mu = 0.5 * (t0 + t1);
    let hw = 0.5 * (t1 - t0);
    let scale = mu.abs().max(hw.abs());
    let (m, h) = if scale > 0.0 && scale.is_finite() {
        (mu / scale, hw / scale)
    } else {
        (mu, hw)
    };
    let denom = (3.0 * m * m + h * h).max(f32::MIN_POSITIVE);
    let q = h * h / denom;
    let p = (12.0 * m * m - h * h) / denom;
    let t_mean = mu + 2.0 * mu * q;
    let t_var = (hw * hw * (1.0 / 3.0 - (4.0 / 15.0) * q * p)).max(0.0);
    let (rm, rh) = (radius * mu, radius * hw);
    let r_var = rm * rm / 4.0 + rh * rh * (5.0 / 12.0 - (4.0 / 15.0) * q);
    (t_mean, t_var, r_var.max(0.0))
}
