//! Volume rendering (the study's Eq. 2): alpha compositing of densities and colours along
//! a ray, its analytic backward pass, and the guards that keep both finite.
//!
//! With optical depths x_i = σ_i δ_i and X_i = Σ_{k≤i} x_k, transmittance is
//! T_i = exp(−X_{i−1}) (Mip-NeRF's exp-of-cumsum form: no products of tiny factors),
//! weights w_i = T_i (1 − e^{−x_i}), colour C = Σ w_i c_i + bg · T_n.
//! Generic over f32 (hot path) and f64 (test references).

use num_traits::Float;

/// NeRF's length of the last, unbounded interval (δ_last = 1e10: docs/methods.md, "Volume
/// rendering").
pub const LAST_DELTA: f32 = 1e10;

/// How sample positions bound the intervals.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Spacing {
    /// n points; δ_i = t_{i+1} − t_i and the last interval is unbounded (NeRF).
    Points,
    /// n + 1 fenceposts bounding n intervals (Mip-NeRF).
    Intervals,
}

impl Spacing {
    /// Where a point field evaluates sample `k` of a ray's positions `t`: the point, or the
    /// interval's midpoint.
    #[inline]
    pub fn eval_depth(self, t: &[f32], k: usize) -> f32 {
        match self {
            Spacing::Points => t[k],
            Spacing::Intervals => 0.5 * (t[k] + t[k + 1]),
        }
    }
}

/// Interval lengths in world units (δ·‖d‖) and the representative depth of each sample
/// (the point itself, or the interval midpoint). `t` must be sorted.
pub fn deltas_and_mids<F: Float>(
    t: &[F],
    spacing: Spacing,
    dir_norm: F,
    delta: &mut [F],
    mid: &mut [F],
) {
    let n = delta.len();
    match spacing {
        Spacing::Points => {
            debug_assert_eq!(t.len(), n);
            for i in 0..n {
                let d = if i + 1 < n {
                    t[i + 1] - t[i]
                } else {
                    F::from(LAST_DELTA).unwrap()
                };
                delta[i] = d.max(F::zero()) * dir_norm;
                mid[i] = t[i];
            }
        }
        Spacing::Intervals => {
            debug_assert_eq!(t.len(), n + 1);
            for i in 0..n {
                delta[i] = (t[i + 1] - t[i]).max(F::zero()) * dir_norm;
                mid[i] = (t[i] + t[i + 1]) * F::from(0.5).unwrap();
            }
        }
    }
}

/// `safe_optical_depth`: x = σ·δ with NaN or negative density treated as empty space and
/// zero-length intervals contributing nothing (so ∞·0 cannot make NaN). May be +∞.
#[inline]
pub fn safe_optical_depth<F: Float>(sigma: F, delta: F) -> F {
    if !(sigma > F::zero()) || !(delta > F::zero()) {
        return F::zero();
    }
    let x = sigma * delta;
    if x.is_nan() {
        F::zero()
    } else {
        x
    }
}

/// The result of compositing one ray.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Composite<F> {
    pub rgb: [F; 3],
    /// Accumulated opacity Σ w_i ∈ [0, 1].
    pub acc: F,
    /// Expected depth Σ w_i t_i / acc, clipped to the sample range; the far end when
    /// nothing was hit (acc ≈ 0), never NaN.
    pub depth: F,
}

/// Composites one ray. `weights` receives w_i (length n). Colours that are not finite are
/// treated as 0 so that a bad network output cannot poison the pixel.
pub fn composite<F: Float>(
    sigma: &[F],
    rgb: &[[F; 3]],
    delta: &[F],
    mid: &[F],
    background: Option<F>,
    weights: &mut [F],
) -> Composite<F> {
    composite_impl(sigma, rgb, delta, mid, background, weights, None)
}

/// [`composite`], also keeping the transmittances T_0..T_n (`transmittance`, length n + 1)
/// for [`composite_backward_from`]: a training pass then evaluates no exponential twice.
pub fn composite_keeping<F: Float>(
    sigma: &[F],
    rgb: &[[F; 3]],
    delta: &[F],
    mid: &[F],
    background: Option<F>,
    weights: &mut [F],
    transmittance: &mut [F],
) -> Composite<F> {
    assert_eq!(
        transmittance.len(),
        sigma.len() + 1,
        "T_0..T_n: n + 1 of them"
    );
    composite_impl(
        sigma,
        rgb,
        delta,
        mid,
        background,
        weights,
        Some(transmittance),
    )
}

fn composite_impl<F: Float>(
    sigma: &[F],
    rgb: &[[F; 3]],
    delta: &[F],
    mid: &[F],
    background: Option<F>,
    weights: &mut [F],
    mut transmittance: Option<&mut [F]>,
) -> Composite<F> {
    let n = sigma.len();
    let mut out_rgb = [F::zero(); 3];
    let mut acc = F::zero();
    let mut depth_sum = F::zero();
    let mut cum = F::zero(); // X_{i−1}
    for i in 0..n {
        let x = safe_optical_depth(sigma[i], delta[i]);
        let t_i = (-cum).exp();
        if let Some(t) = transmittance.as_deref_mut() {
            t[i] = t_i;
        }
        let w = t_i * (-(-x).exp_m1());
        let w = if w.is_finite() {
            w.max(F::zero())
        } else {
            F::zero()
        };
        weights[i] = w;
        for c in 0..3 {
            let v = rgb[i][c];
            if v.is_finite() {
                out_rgb[c] = out_rgb[c] + w * v;
            }
        }
        acc = acc + w;
        depth_sum = depth_sum + w * mid[i];
        cum = cum + x;
    }
    let acc = acc.min(F::one());
    if background.is_some() || transmittance.is_some() {
        let t_end = (-cum).exp();
        if let Some(t) = transmittance {
            t[n] = t_end;
        }
        if let Some(bg) = background {
            for c in out_rgb.iter_mut() {
                *c = *c + bg * t_end;
            }
        }
    }
    let (lo, hi) = if n > 0 {
        (mid[0], mid[n - 1])
    } else {
        (F::zero(), F::zero())
    };
    let depth = if acc > F::from(1e-10).unwrap() {
        (depth_sum / acc).max(lo).min(hi)
    } else {
        hi
    };
    Composite {
        rgb: out_rgb,
        acc,
        depth,
    }
}

/// Backward pass of [`composite`]: given dL/dC (`grad_rgb`), writes dL/dσ_i and dL/dc_i.
/// Composites the ray again for its weights and transmittances (see
/// [`composite_backward_from`], which takes those of the forward).
#[allow(clippy::too_many_arguments)]
pub fn composite_backward<F: Float>(
    sigma: &[F],
    rgb: &[[F; 3]],
    delta: &[F],
    background: Option<F>,
    grad_rgb: [F; 3],
    grad_sigma: &mut [F],
    grad_colour: &mut [[F; 3]],
) {
    let n = sigma.len();
    let (mut weights, mut trans) = (vec![F::zero(); n], vec![F::zero(); n + 1]);
    let mid = vec![F::zero(); n];
    composite_keeping(
        sigma,
        rgb,
        delta,
        &mid,
        background,
        &mut weights,
        &mut trans,
    );
    composite_backward_from(
        sigma,
        rgb,
        delta,
        &weights,
        &trans,
        background,
        grad_rgb,
        grad_sigma,
        grad_colour,
    );
}

/// Backward pass of [`composite_keeping`], from its weights and transmittances T_0..T_n:
/// given dL/dC (`grad_rgb`), writes dL/dσ_i and dL/dc_i.
///
/// dC/dc_i = w_i, and dC/dx_j = T_{j+1} c_j − (Σ_{i>j} w_i c_i + bg·T_n), so one reverse
/// scan suffices; dL/dσ_j = δ_j · dL/dx_j (0 where the optical-depth guard applied).
#[allow(clippy::too_many_arguments)]
pub fn composite_backward_from<F: Float>(
    sigma: &[F],
    rgb: &[[F; 3]],
    delta: &[F],
    weights: &[F],
    transmittance: &[F],
    background: Option<F>,
    grad_rgb: [F; 3],
    grad_sigma: &mut [F],
    grad_colour: &mut [[F; 3]],
) {
    let n = sigma.len();
    assert_eq!(weights.len(), n, "one weight per sample");
    assert_eq!(transmittance.len(), n + 1, "T_0..T_n: n + 1 of them");
    // Suffix S_j = Σ_{i>j} w_i c_i + bg·T_n, accumulated from the back.
    let mut suffix = [F::zero(); 3];
    if let Some(bg) = background {
        suffix = [bg * transmittance[n]; 3];
    }
    for j in (0..n).rev() {
        let t_next = transmittance[j + 1];
        let w = weights[j];
        let mut g_x = F::zero();
        for c in 0..3 {
            let col = if rgb[j][c].is_finite() {
                rgb[j][c]
            } else {
                F::zero()
            };
            grad_colour[j][c] = if rgb[j][c].is_finite() {
                grad_rgb[c] * w
            } else {
                F::zero()
            };
            g_x = g_x + grad_rgb[c] * (t_next * col - suffix[c]);
            suffix[c] = suffix[c] + w * col;
        }
        let x = safe_optical_depth(sigma[j], delta[j]);
        let guarded = x == F::zero() && !(sigma[j] > F::zero() && delta[j] > F::zero());
        let g = if guarded || !delta[j].is_finite() {
            F::zero()
        } else {
            g_x * delta[j]
        };
        grad_sigma[j] = if g.is_finite() { g } else { F::zero() };
    }
}
