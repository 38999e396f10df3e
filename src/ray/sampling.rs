//! Sample placement along rays: stratified samples and hierarchical (inverse-CDF)
//! resampling (docs/methods.md, "Sampling").
//!
//! Notation: `t` are ray parameters (camera depth, since directions have z = −1).
//! NeRF uses *points* t_0..t_{n−1}; Mip-NeRF uses *fenceposts* t_0..t_n bounding n
//! intervals. All outputs are sorted, finite and inside [near, far].

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

use crate::ray::volume::Spacing;

/// NeRF's stratified points: `n` points of linspace(near, far, n); with `jitter`, each is
/// moved uniformly inside [lower, upper], the midpoints to its neighbours (the first and
/// last keep the endpoints). Writes into `out` (length n).
pub fn stratified_points<R: Rng>(
    near: f32,
    far: f32,
    n: usize,
    jitter: Option<&mut R>,
    out: &mut [f32],
) {
    debug_assert_eq!(out.len(), n);
    linspace(near, far, out);
    if let Some(rng) = jitter {
        jitter_in_midpoints(out, near, far, rng);
    }
}

/// Mip-NeRF's stratified fenceposts: n + 1 points of linspace(near, far, n+1), each
/// jittered within its midpoint bounds when `jitter` is given (out has length n + 1).
pub fn stratified_fenceposts<R: Rng>(
    near: f32,
    far: f32,
    n_intervals: usize,
    jitter: Option<&mut R>,
    out: &mut [f32],
) {
    debug_assert_eq!(out.len(), n_intervals + 1);
    stratified_points(near, far, n_intervals + 1, jitter, out)
}

fn linspace(a: f32, b: f32, out: &mut [f32]) {
    let n = out.len();
    if n == 0 {
        return;
    }
    if n == 1 {
        out[0] = a;
        return;
    }
    let step = (b - a) / (n - 1) as f32;
    for (i, o) in out.iter_mut().enumerate() {
        *o = a + step * i as f32;
    }
    out[n - 1] = b;
}

fn jitter_in_midpoints<R: Rng>(t: &mut [f32], near: f32, far: f32, rng: &mut R) {
    let n = t.len();
    if n < 2 {
        return;
    }
    // Bounds from the unjittered positions (copied first: each bound needs both neighbours).
    let base: Vec<f32> = t.to_vec();
    for i in 0..n {
        let lo = if i == 0 {
            base[0]
        } else {
            0.5 * (base[i - 1] + base[i])
        };
        let hi = if i == n - 1 {
            base[n - 1]
        } else {
            0.5 * (base[i] + base[i + 1])
        };
        let u: f32 = rng.gen();
        t[i] = (lo + (hi - lo) * u).clamp(near, far);
    }
}

/// How the uniform variates of inverse-CDF sampling are drawn.
pub enum Variates<'a, R: Rng> {
    /// Deterministic: linspace(0, 1 − ε, n) (render time).
    Deterministic,
    /// Stratified: u_k = (k + U[0,1)) / n, clipped below 1 (train time).
    Stratified(&'a mut R),
}

/// Draws `out.len()` samples from the piecewise-constant density with bin edges `edges`
/// (length m + 1, sorted) and non-negative `weights` (length m), by inverting its CDF.
///
/// Guards (each tested): NaN, infinite or negative weights count as 0; `padding` is added
/// to every weight; if the total is still below 1e-5 the weights are topped up uniformly
/// (so all-zero weights give a uniform density, as Mip-NeRF does); u < 1 always, so the
/// search never runs off the last bin; zero-width bins cannot divide by zero. The output
/// is sorted and lies in [edges[0], edges[m]].
pub fn sample_pdf<R: Rng>(
    edges: &[f32],
    weights: &[f32],
    padding: f32,
    variates: Variates<R>,
    out: &mut [f32],
) {
    let m = weights.len();
    debug_assert_eq!(edges.len(), m + 1);
    let n = out.len();
    if n == 0 {
        return;
    }
    if m == 0 {
        // No bins: the density is a point mass at the single edge (the CDF search below
        // needs at least one bin).
        out.fill(edges[0]);
        return;
    }
    let mut w: Vec<f64> = weights
        .iter()
        .map(|&x| if x.is_finite() && x > 0.0 { x as f64 } else { 0.0 } + padding.max(0.0) as f64)
        .collect();
    let total: f64 = w.iter().sum();
    if total < 1e-5 {
        let add = (1e-5 - total) / m as f64;
        w.iter_mut().for_each(|x| *x += add);
    }
    let total: f64 = w.iter().sum();
    // cdf[0] = 0, cdf[m] = 1 exactly.
    let mut cdf = Vec::with_capacity(m + 1);
    cdf.push(0.0f64);
    let mut acc = 0.0;
    for x in &w {
        acc += x / total;
        cdf.push(acc.min(1.0));
    }
    cdf[m] = 1.0;

    let one_minus = 1.0 - f64::from(f32::EPSILON);
    let mut variates = variates;
    let mut bin = 0usize;
    for k in 0..n {
        let u = match &mut variates {
            Variates::Deterministic => {
                if n == 1 {
                    0.5
                } else {
                    one_minus * k as f64 / (n - 1) as f64
                }
            }
            Variates::Stratified(rng) => {
                let j: f64 = rng.gen();
                ((k as f64 + j) / n as f64).min(one_minus)
            }
        };
        // u increases with k, so the bin search resumes where it stopped.
        while bin + 1 < m && cdf[bin + 1] <= u {
            bin += 1;
        }
        let (c0, c1) = (cdf[bin], cdf[bin + 1]);
        let frac = if c1 > c0 {
            ((u - c0) / (c1 - c0)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let (e0, e1) = (edges[bin] as f64, edges[bin + 1] as f64);
        out[k] = (e0 + frac * (e1 - e0)) as f32;
    }
    // Sorted by construction up to rounding; enforce it so callers can rely on it.
    for k in 1..n {
        if out[k] < out[k - 1] {
            out[k] = out[k - 1];
        }
    }
}

/// Mip-NeRF's weight blur before resampling: pad with the edge values, take the max of
/// each neighbouring pair (n + 1 values), then average adjacent maxima (n values).
pub fn blur_weights(w: &[f32], out: &mut [f32]) {
    let n = w.len();
    debug_assert_eq!(out.len(), n);
    let at = |i: isize| -> f32 {
        let i = i.clamp(0, n as isize - 1) as usize;
        let v = w[i];
        if v.is_finite() {
            v.max(0.0)
        } else {
            0.0
        }
    };
    for i in 0..n as isize {
        let left = at(i - 1).max(at(i));
        let right = at(i).max(at(i + 1));
        out[i as usize] = 0.5 * (left + right);
    }
}

/// Merges two sorted sample lists into `out` (sorted).
pub fn merge_sorted(a: &[f32], b: &[f32], out: &mut [f32]) {
    debug_assert_eq!(out.len(), a.len() + b.len());
    let (mut i, mut j) = (0, 0);
    for o in out.iter_mut() {
        if j >= b.len() || (i < a.len() && a[i] <= b[j]) {
            *o = a[i];
            i += 1;
        } else {
            *o = b[j];
            j += 1;
        }
    }
}

/// Sample positions of a batch: `per_ray` values of t per ray, ray-major (points, or the
/// fenceposts of intervals).
#[derive(Clone, Debug)]
pub struct Samples {
    pub per_ray: usize,
    pub t: Vec<f32>,
    pub spacing: Spacing,
}

impl Samples {
    /// Network evaluations per ray (points, or intervals between fenceposts).
    pub fn evals_per_ray(&self) -> usize {
        match self.spacing {
            Spacing::Points => self.per_ray,
            Spacing::Intervals => self.per_ray - 1,
        }
    }
    pub fn ray(&self, r: usize) -> &[f32] {
        &self.t[r * self.per_ray..(r + 1) * self.per_ray]
    }
}

/// A reproducible random stream per (seed, ray): results do not depend on thread count.
pub fn ray_rng(seed: u64, ray: usize) -> Pcg64 {
    Pcg64::seed_from_u64(
        seed ^ (ray as u64)
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .rotate_left(17),
    )
}

pub fn variates(rng: &mut Option<Pcg64>) -> Variates<'_, Pcg64> {
    match rng {
        Some(g) => Variates::Stratified(g),
        None => Variates::Deterministic,
    }
}
