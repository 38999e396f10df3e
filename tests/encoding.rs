//! Tests of `msnerf::field::encoding` (PE, footprint PE, IPE, the conical-frustum Gaussian) and of
//! the footprint geometry in `msnerf::data::camera` (s = z/f, cone radius), against independent
//! references: f64 closed forms, exact Gauss–Legendre quadrature over the frustum, and
//! Monte Carlo over points drawn uniformly inside the frustum. Fixed seeds throughout.

// Test code: reference values are printed to full precision, parallel arrays share one
// index, and table-driven cases are tuples.
#![allow(
    clippy::excessive_precision,
    clippy::needless_range_loop,
    clippy::type_complexity
)]

use glam::Vec3;
use msnerf::data::camera::{cone_radius, focal_from_fov_x, footprint, look_at, Camera, RayShape};
use msnerf::field::encoding::{
    conical_frustum_gaussian, flush_subnormal, footprint_encoding, frustum_moments,
    integrated_positional_encoding, pe_width, positional_encoding, RayLift,
};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

// ------------------------------------------------------------------ references (f64)

/// NeRF PE of `x` in f64, built from the formula (not the implementation's loop):
/// [x, sin(2^0 x), cos(2^0 x), …], each sin/cos block over the 3 coordinates.
fn pe_ref(x: [f32; 3], bands: usize) -> Vec<f64> {
    let x = x.map(|v| v as f64);
    let mut out = x.to_vec();
    for l in 0..bands {
        let f = 2f64.powi(l as i32);
        out.extend(x.iter().map(|v| (f * v).sin()));
        out.extend(x.iter().map(|v| (f * v).cos()));
    }
    out
}

/// Mip-NeRF IPE in f64: [sin(2^l μ)e^{−4^l v/2} for (l, xyz)] ++ [cos(…)e^{−4^l v/2}].
fn ipe_ref(mean: [f32; 3], var: [f32; 3], degrees: usize) -> Vec<f64> {
    let mut s = Vec::new();
    let mut c = Vec::new();
    for l in 0..degrees {
        let f = 2f64.powi(l as i32);
        for k in 0..3 {
            let damp = (-0.5 * f * f * var[k] as f64).exp();
            s.push((f * mean[k] as f64).sin() * damp);
            c.push((f * mean[k] as f64).cos() * damp);
        }
    }
    s.extend(c);
    s
}

/// Exact moments of t for a conical frustum (density ∝ t² on [t0, t1]) by 3-point
/// Gauss–Legendre quadrature, which is exact for polynomials of degree ≤ 5 (every integrand
/// here has degree ≤ 4). Returns (E[t], Var[t], E[t²]). The variance is integrated as
/// ∫(t − E t)² t² dt, so it has no E[t²] − E[t]² cancellation.
fn frustum_quadrature(t0: f64, t1: f64) -> (f64, f64, f64) {
    let nodes = [-(0.6f64).sqrt(), 0.0, (0.6f64).sqrt()];
    let weights = [5.0 / 9.0, 8.0 / 9.0, 5.0 / 9.0];
    let (mu, h) = (0.5 * (t0 + t1), 0.5 * (t1 - t0));
    let integrate = |f: &dyn Fn(f64) -> f64| -> f64 {
        nodes
            .iter()
            .zip(weights)
            .map(|(&u, w)| w * f(mu + h * u))
            .sum::<f64>()
            * h
    };
    let z = integrate(&|t| t * t);
    let mean = integrate(&|t| t * t * t) / z;
    let var = integrate(&|t| t * t * (t - mean) * (t - mean)) / z;
    let et2 = integrate(&|t| t * t * t * t) / z;
    (mean, var, et2)
}

/// The naive (un-factored) frustum moments (docs/methods.md, "Mip-NeRF's frustums and
/// IPE"), in a float type of choice.
fn naive_moments_f64(t0: f64, t1: f64, r: f64) -> (f64, f64, f64) {
    let d3 = t1.powi(3) - t0.powi(3);
    let t_mean = 3.0 * (t1.powi(4) - t0.powi(4)) / (4.0 * d3);
    let et2 = 0.6 * (t1.powi(5) - t0.powi(5)) / d3;
    let r_var = r * r * 0.15 * (t1.powi(5) - t0.powi(5)) / d3;
    (t_mean, et2 - t_mean * t_mean, r_var)
}

fn naive_moments_f32(t0: f32, t1: f32, r: f32) -> (f32, f32, f32) {
    let d3 = t1.powi(3) - t0.powi(3);
    let t_mean = 3.0 * (t1.powi(4) - t0.powi(4)) / (4.0 * d3);
    let et2 = 0.6 * (t1.powi(5) - t0.powi(5)) / d3;
    let r_var = r * r * 0.15 * (t1.powi(5) - t0.powi(5)) / d3;
    (t_mean, et2 - t_mean * t_mean, r_var)
}

/// Orthonormal basis (e1, e2) of the plane perpendicular to `d`.
fn perp_basis(d: [f64; 3]) -> ([f64; 3], [f64; 3]) {
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    let u = [d[0] / n, d[1] / n, d[2] / n];
    let a = if u[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    let cross = |p: [f64; 3], q: [f64; 3]| {
        [
            p[1] * q[2] - p[2] * q[1],
            p[2] * q[0] - p[0] * q[2],
            p[0] * q[1] - p[1] * q[0],
        ]
    };
    let e1 = cross(u, a);
    let n1 = (e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2]).sqrt();
    let e1 = [e1[0] / n1, e1[1] / n1, e1[2] / n1];
    (e1, cross(u, e1))
}

/// One point drawn uniformly from the volume of the conical frustum
/// {o + t d + ρ(cos φ e1 + sin φ e2) : t ∈ [t0, t1], ρ ≤ r t}: t has density ∝ t² (the
/// disc area at t grows as t²), inverted as t = (t0³ + u(t1³ − t0³))^{1/3}; the point is
/// uniform in the disc of radius r·t (ρ = r t √u₂). The disc radius is r·t in world units:
/// `radius` is the spread of neighbouring *unnormalised* directions, so it is not rescaled
/// by ‖d‖ (docs/methods.md, "Mip-NeRF's frustums and IPE").
struct Frustum {
    o: [f64; 3],
    d: [f64; 3],
    t0: f64,
    t1: f64,
    r: f64,
    e1: [f64; 3],
    e2: [f64; 3],
}

impl Frustum {
    fn new(o: [f32; 3], d: [f32; 3], t0: f32, t1: f32, r: f32) -> Self {
        let d64 = d.map(|v| v as f64);
        let (e1, e2) = perp_basis(d64);
        Self {
            o: o.map(|v| v as f64),
            d: d64,
            t0: t0 as f64,
            t1: t1 as f64,
            r: r as f64,
            e1,
            e2,
        }
    }
    fn sample(&self, rng: &mut Pcg64) -> [f64; 3] {
        let (u1, u2, u3): (f64, f64, f64) = (rng.gen(), rng.gen(), rng.gen());
        let t = (self.t0.powi(3) + u1 * (self.t1.powi(3) - self.t0.powi(3))).cbrt();
        let rho = self.r * t * u2.sqrt();
        let phi = std::f64::consts::TAU * u3;
        let (c, s) = (rho * phi.cos(), rho * phi.sin());
        [0, 1, 2].map(|k| self.o[k] + t * self.d[k] + c * self.e1[k] + s * self.e2[k])
    }
}

// ------------------------------------------------------------------ PE

#[test]
fn pe_layout_and_values_match_f64_formula() {
    assert_eq!(pe_width(10), 63, "NeRF position PE: 3 + 6·10");
    assert_eq!(pe_width(4), 27, "NeRF direction PE: 3 + 6·4");
    let mut rng = Pcg64::seed_from_u64(1);
    let mut points: Vec<[f32; 3]> = vec![[0.0, 0.0, 0.0], [1.0, -2.0, 0.5], [-1.5, 1.25, 3.0]];
    points.extend((0..200).map(|_| [0, 1, 2].map(|_| rng.gen_range(-4.0f32..4.0))));
    let mut out = vec![0f32; 63];
    for p in points {
        positional_encoding(p, 10, &mut out);
        let reference = pe_ref(p, 10);
        assert_eq!(reference.len(), 63);
        // The identity block is copied exactly.
        assert_eq!(&out[..3], &p[..]);
        for (k, (&a, &b)) in out.iter().zip(&reference).enumerate() {
            // 2^l·x is exact in f32, so only the result's rounding is left: ≤ 6e-8 for
            // values in [−1, 1]. Tolerance 1e-7 (a swapped sin/cos or coordinate is O(1)).
            let err = (a as f64 - b).abs();
            assert!(err <= 1e-7, "PE feature {k} of {p:?}: {a} vs f64 {b}");
        }
    }
}

#[test]
fn footprint_encoding_matches_f64_formula() {
    // The study's footprint PE [sin(2^l π s), cos(2^l π s)], l < 4: 8 dims.
    let mut out = [0f32; 8];
    // Blender's s range at the four scales (docs/conventions.md, "Pixel footprint") plus
    // larger values.
    for &s in &[
        0.0f32, 0.0018, 0.0054, 0.0108, 0.0216, 0.0432, 0.1, 0.37, 1.0, 1.7,
    ] {
        footprint_encoding(s, 4, &mut out);
        for l in 0..4 {
            let y = 2f64.powi(l) * std::f64::consts::PI * s as f64;
            // The f32 argument (2^l·π_f32)·s carries π's rounding (2.8e-8 relative) and one
            // product rounding (6e-8): |err| ≤ 1e-7 + 2e-7·|y|.
            let tol = 1e-7 + 2e-7 * y.abs();
            let (a_s, a_c) = (out[2 * l as usize] as f64, out[2 * l as usize + 1] as f64);
            assert!(
                (a_s - y.sin()).abs() <= tol,
                "sin(2^{l} π {s}): {a_s} vs {}",
                y.sin()
            );
            assert!(
                (a_c - y.cos()).abs() <= tol,
                "cos(2^{l} π {s}): {a_c} vs {}",
                y.cos()
            );
        }
    }
}

// ------------------------------------------------------------------ IPE

#[test]
fn ipe_matches_closed_form_f64_at_all_degrees() {
    let mut rng = Pcg64::seed_from_u64(2);
    let mut out = vec![0f32; 96];
    for _ in 0..300 {
        let mean = [0, 1, 2].map(|_| rng.gen_range(-3.0f32..3.0));
        // Variances log-uniform over 1e-12 .. 1 so every degree sees damping from none to total.
        let var = [0, 1, 2].map(|_| 10f32.powf(rng.gen_range(-12.0f32..0.0)));
        integrated_positional_encoding(mean, var, 16, &mut out);
        for (k, (&a, b)) in out.iter().zip(ipe_ref(mean, var, 16)).enumerate() {
            // sin/cos of the exact f32 argument (6e-8) times an f32 exp (≤ 1.2e-7 relative)
            // and one product rounding: 5e-7 absolute.
            assert!(
                (a as f64 - b).abs() <= 5e-7,
                "IPE feature {k}: {a} vs f64 {b} (mean {mean:?}, var {var:?})"
            );
        }
    }
}

#[test]
fn ipe_features_are_never_subnormal_and_the_flush_moves_them_below_1e_38() {
    // Guard `flush_subnormal`. The damping of degree l is exp(−4^l v/2); it is subnormal
    // in f32 for 4^l v/2 in (87.3, 103.3). Variances are chosen on that band for every
    // degree (and across it), so that without the guard many features would be subnormal.
    assert_eq!(flush_subnormal(f32::MIN_POSITIVE), f32::MIN_POSITIVE);
    assert_eq!(flush_subnormal(-f32::MIN_POSITIVE), -f32::MIN_POSITIVE);
    assert_eq!(flush_subnormal(f32::MIN_POSITIVE / 2.0), 0.0);
    assert_eq!(flush_subnormal(-1e-45), 0.0);
    assert_eq!(flush_subnormal(0.75), 0.75);
    let mut rng = Pcg64::seed_from_u64(12);
    let mut out = vec![0f32; 96];
    let mut would_be_subnormal = 0;
    for l in 0..16 {
        for _ in 0..50 {
            let mean = [0, 1, 2].map(|_| rng.gen_range(-3.0f32..3.0));
            let var = [0, 1, 2].map(|_| rng.gen_range(170.0f32..210.0) / 4f32.powi(l));
            integrated_positional_encoding(mean, var, 16, &mut out);
            for (k, (&a, b)) in out.iter().zip(ipe_ref(mean, var, 16)).enumerate() {
                assert!(
                    a == 0.0 || a.abs() >= f32::MIN_POSITIVE,
                    "IPE feature {k} is subnormal: {a:e}"
                );
                // Within the closed form's tolerance where normal; below 1.2e-38 where flushed.
                assert!(
                    (a as f64 - b).abs() <= 5e-7,
                    "IPE feature {k}: {a} vs f64 {b}"
                );
                if a == 0.0 {
                    assert!(
                        b.abs() < f32::MIN_POSITIVE as f64 * 1.0001,
                        "feature {k} flushed from {b:e}"
                    );
                    would_be_subnormal += usize::from(b != 0.0 && (b as f32) != 0.0);
                }
            }
        }
    }
    assert!(
        would_be_subnormal > 100,
        "the variances did not reach the subnormal band ({would_be_subnormal})"
    );
}

#[test]
fn ipe_with_zero_variance_is_exactly_pe_of_the_mean() {
    // Mip-NeRF's layout is sin-block ++ cos-block, NeRF's interleaves per band and has the
    // identity; the values at the same (l, c) must be bit-identical.
    let mut rng = Pcg64::seed_from_u64(3);
    let (mut ipe, mut pe) = (vec![0f32; 96], vec![0f32; pe_width(16)]);
    for _ in 0..100 {
        let mean = [0, 1, 2].map(|_| rng.gen_range(-10.0f32..10.0));
        integrated_positional_encoding(mean, [0.0; 3], 16, &mut ipe);
        positional_encoding(mean, 16, &mut pe);
        for l in 0..16 {
            for c in 0..3 {
                assert_eq!(ipe[3 * l + c], pe[3 + 6 * l + c], "sin, l={l} c={c}");
                assert_eq!(
                    ipe[48 + 3 * l + c],
                    pe[3 + 6 * l + 3 + c],
                    "cos, l={l} c={c}"
                );
            }
        }
    }
}

#[test]
fn ipe_tends_to_pe_as_the_frustum_shrinks() {
    // Shrinking the cone radius and the interval together: each feature differs from PE of
    // the mean by at most 1 − e^{−v/2} ≤ v/2 (v = 4^l σ²), so the gap must shrink as k².
    let o = [0.3f32, -0.1, 0.7];
    let d = [0.4f32, -0.6, -1.0];
    let (mut ipe, mut pe) = (vec![0f32; 96], vec![0f32; pe_width(16)]);
    let mut prev_gap = f64::INFINITY;
    for &k in &[1e-1f32, 1e-2, 1e-3, 1e-4] {
        let (t0, t1, r) = (3.0, 3.0 + 0.5 * k, 0.2 * k);
        let (mean, var) = conical_frustum_gaussian(o, d, t0, t1, r);
        integrated_positional_encoding(mean, var, 16, &mut ipe);
        positional_encoding(mean, 16, &mut pe);
        let mut gap = 0f64; // max over degrees 0..=9 (where 4^l σ² stays below 1 at k ≤ 1e-2)
        for l in 0..16 {
            for c in 0..3 {
                let v = 4f64.powi(l as i32) * var[c] as f64;
                for (a, b) in [
                    (ipe[3 * l + c], pe[3 + 6 * l + c]),
                    (ipe[48 + 3 * l + c], pe[3 + 6 * l + 3 + c]),
                ] {
                    let diff = (a as f64 - b as f64).abs();
                    // The bound, with 3e-7 of f32 slack.
                    assert!(
                        diff <= 0.5 * v + 3e-7,
                        "k={k} l={l} c={c}: |IPE − PE| = {diff} > v/2 = {}",
                        0.5 * v
                    );
                    if l <= 9 {
                        gap = gap.max(diff);
                    }
                }
            }
        }
        assert!(
            gap < prev_gap.max(1e-6),
            "gap must shrink: {gap} after {prev_gap}"
        );
        prev_gap = gap;
    }
    assert!(
        prev_gap < 1e-3,
        "k = 1e-4: IPE ≈ PE at degrees ≤ 9, gap {prev_gap}"
    );

    // Degenerate frustum (t0 = t1, radius 0): zero variance, IPE is PE of o + t·d exactly.
    let (mean, var) = conical_frustum_gaussian(o, d, 2.5, 2.5, 0.0);
    assert_eq!(var, [0.0; 3]);
    assert_eq!(mean, [0, 1, 2].map(|c| o[c] + 2.5 * d[c]));
}

#[test]
fn ipe_of_perpendicular_coordinates_tends_to_pe_as_the_radius_shrinks() {
    // With the interval fixed, the along-ray variance stays, so only the coordinates
    // perpendicular to d see the radius alone: for d along −z, x and y have variance r_var
    // = r²E[t²]/4 and must converge to PE as r → 0, the gap bounded by v/2 = 4^l r_var/2
    // (∝ r²), while z keeps its along-ray damping.
    let (o, d) = ([0.2f32, -0.4, 1.0], [0.0f32, 0.0, -1.0]);
    let (mut ipe, mut pe) = (vec![0f32; 96], vec![0f32; pe_width(16)]);
    let mut prev = f64::INFINITY;
    for &r in &[1e-1f32, 1e-2, 1e-3, 1e-4, 1e-5, 0.0] {
        let (mean, var) = conical_frustum_gaussian(o, d, 2.0, 2.5, r);
        assert_eq!(var[0], var[1]);
        assert!(
            var[2] > 0.02,
            "the along-ray variance (≈ h²/3 = 0.0208) does not depend on r"
        );
        integrated_positional_encoding(mean, var, 16, &mut ipe);
        positional_encoding(mean, 16, &mut pe);
        let mut gap = 0f64; // degrees ≤ 5, coordinates x and y
        for l in 0..16 {
            for c in 0..2 {
                let v = 4f64.powi(l as i32) * var[c] as f64;
                for (a, b) in [
                    (ipe[3 * l + c], pe[3 + 6 * l + c]),
                    (ipe[48 + 3 * l + c], pe[3 + 6 * l + 3 + c]),
                ] {
                    let diff = (a as f64 - b as f64).abs();
                    assert!(
                        diff <= 0.5 * v + 3e-7,
                        "r={r} l={l} c={c}: |IPE − PE| = {diff} > v/2"
                    );
                    if l <= 5 {
                        gap = gap.max(diff);
                    }
                }
            }
        }
        assert!(gap <= prev, "r={r}: gap {gap} grew from {prev}");
        prev = gap;
        if r == 0.0 {
            assert_eq!(var[0], 0.0);
            assert_eq!(
                gap, 0.0,
                "radius 0: the perpendicular features are exactly PE"
            );
        }
    }
}

#[test]
fn ipe_matches_monte_carlo_over_the_frustum_at_low_frequencies() {
    // IPE is E[sin(2^l x)] under the Gaussian with the frustum's first two moments; the true
    // frustum average differs by the Gaussian approximation's error. To fourth order it is
    // set by the excess kurtosis κ of the spread: e^{−k²σ²/2}·|κ|(kσ)⁴/24, and the
    // frustum's marginals are uniform-like (κ = −6/5) or disc-like (κ = −1), i.e.
    // ≈ (kσ)⁴/20. Degrees 0..2 are compared on an exaggerated cone (radius 0.05, 100×
    // Blender's) where the damping is visible (kσ up to 0.64). MC: 1M points, standard error
    // ≤ 1/√(2·1M) = 7e-4.
    // Tolerance per feature: 3e-3 (4σ of MC) + 0.06·(kσ)⁴.
    let o = [0.1f32, -0.3, 0.2];
    let d = [0.6f32, -0.5, -0.9];
    let (t0, t1, r) = (2.0f32, 2.6, 0.05);
    let degrees = 3;
    let (mean, var) = conical_frustum_gaussian(o, d, t0, t1, r);
    let mut ipe = vec![0f32; 6 * degrees];
    integrated_positional_encoding(mean, var, degrees, &mut ipe);
    let fr = Frustum::new(o, d, t0, t1, r);
    let mut rng = Pcg64::seed_from_u64(4);
    let n = 1_000_000;
    let mut mc = vec![0f64; 6 * degrees];
    for _ in 0..n {
        let x = fr.sample(&mut rng);
        for l in 0..degrees {
            let f = 2f64.powi(l as i32);
            for c in 0..3 {
                mc[3 * l + c] += (f * x[c]).sin();
                mc[3 * degrees + 3 * l + c] += (f * x[c]).cos();
            }
        }
    }
    mc.iter_mut().for_each(|v| *v /= n as f64);
    let mut pe = vec![0f32; pe_width(degrees)];
    positional_encoding(mean, degrees, &mut pe);
    let (mut max_err, mut max_damping) = (0f64, 0f64);
    for l in 0..degrees {
        for c in 0..3 {
            for (i, p) in [
                (3 * l + c, 3 + 6 * l + c),
                (3 * degrees + 3 * l + c, 3 + 6 * l + 3 + c),
            ] {
                let err = (ipe[i] as f64 - mc[i]).abs();
                max_err = max_err.max(err);
                max_damping = max_damping.max((pe[p] as f64 - mc[i]).abs());
                let k_sigma = 2f64.powi(l as i32) * (var[c] as f64).sqrt();
                let tol = 3e-3 + 0.06 * k_sigma.powi(4);
                assert!(
                    err <= tol,
                    "degree {l}, coord {c}: IPE {} vs frustum MC {} (kσ = {k_sigma}, tol {tol})",
                    ipe[i],
                    mc[i]
                );
            }
        }
    }
    // Not vacuous: the frustum average is far from plain PE of the mean here.
    assert!(
        max_damping > 0.1,
        "PE of the mean is {max_damping} from MC; the case does not exercise IPE"
    );
    assert!(max_err < max_damping / 5.0);
}

// ------------------------------------------------------------------ frustum Gaussian

/// Frustums from narrow to wide, near the origin and far from it.
const FRUSTA: &[(f32, f32)] = &[
    (2.0, 2.03125), // one of Blender's 128 intervals on [2, 6]
    (2.0, 6.0),     // the whole ray
    (0.0, 1.0),     // a cone from its apex
    (0.5, 40.0),    // very wide
    (1e-3, 2e-3),   // tiny t
    (100.0, 100.5), // narrow and far: the naive form's failure region
    (5.9, 6.0),
];

#[test]
fn a_block_of_segments_is_each_segment_bit_for_bit() {
    // RayLift::segments runs the moments lane by lane over a block; every lane must be
    // RayLift::segment of its own interval, for both shapes, for intervals from 1e-30 to
    // 1e30 long and far, empty, reversed and not finite, and radii from 0 to 1e10.
    let mut rng = Pcg64::seed_from_u64(41);
    let special = [0.0, -0.0, 1e-30, 1e30, f32::MAX, f32::INFINITY, f32::NAN];
    for case in 0..400 {
        let pick = |rng: &mut Pcg64| {
            if rng.gen_bool(0.1) {
                special[rng.gen_range(0..special.len())]
            } else {
                10f32.powf(rng.gen_range(-30.0..30.0))
            }
        };
        let t0: [f32; 16] = std::array::from_fn(|_| pick(&mut rng));
        let t1: [f32; 16] = std::array::from_fn(|i| {
            if rng.gen_bool(0.9) {
                t0[i] * (1.0 + rng.gen_range(0.0..2.0f32))
            } else {
                pick(&mut rng)
            }
        });
        let o: [f32; 3] = std::array::from_fn(|_| rng.gen_range(-4.0..4.0));
        let d: [f32; 3] = std::array::from_fn(|_| rng.gen_range(-1.0..1.0));
        let radius = [0.0, 1e-4, 0.3, 1e10][case % 4];
        let lift = RayLift::new(o, d);
        for shape in [RayShape::Cone, RayShape::Cylinder] {
            let (mean, var) = lift.segments(shape, &t0, &t1, radius);
            for i in 0..16 {
                let (m1, v1) = lift.segment(shape, t0[i], t1[i], radius);
                let bits = |a: [f32; 3]| a.map(f32::to_bits);
                assert_eq!(
                    (bits(mean[i]), bits(var[i])),
                    (bits(m1), bits(v1)),
                    "case {case} {shape:?} lane {i}: [{}, {}] r {radius}",
                    t0[i],
                    t1[i]
                );
            }
        }
    }
}

#[test]
fn frustum_moments_match_exact_quadrature() {
    for &(t0, t1) in FRUSTA {
        let r = 0.01f32;
        let (t_mean, t_var, r_var) = frustum_moments(t0, t1, r);
        let (m, v, et2) = frustum_quadrature(t0 as f64, t1 as f64);
        // Perpendicular variance per axis: a uniform disc of radius r t has E[x²] = (r t)²/4,
        // averaged over t: r² E[t²]/4.
        let rv = (r as f64).powi(2) * et2 / 4.0;
        // Relative tolerances for the f32 stable form: mean 1e-6; variances 2e-5 (the stable
        // t_var subtracts two terms that differ by up to 2× at t0 = 0).
        let rel = |a: f32, b: f64| (a as f64 - b).abs() / b.abs();
        assert!(
            rel(t_mean, m) <= 1e-6,
            "[{t0}, {t1}]: t_mean {t_mean} vs {m}"
        );
        assert!(rel(t_var, v) <= 2e-5, "[{t0}, {t1}]: t_var {t_var} vs {v}");
        assert!(
            rel(r_var, rv) <= 2e-5,
            "[{t0}, {t1}]: r_var {r_var} vs {rv}"
        );
    }
}

#[test]
fn conical_frustum_gaussian_matches_monte_carlo() {
    // Diagonal of the 3-D covariance and the mean of points uniform in the frustum volume,
    // 400k points per case. Tolerance: 5 standard errors of each MC estimate (computed from
    // the sample's own second/fourth moments) plus f32 slack.
    let cases: &[([f32; 3], [f32; 3], f32, f32, f32)] = &[
        ([0.1, -0.3, 0.2], [0.6, -0.5, -0.9], 2.0, 2.6, 0.05),
        ([1.0, 2.0, -1.0], [0.0, 0.0, -1.0], 0.5, 3.0, 0.2), // axis-aligned d (zero components)
        // Blender-sized radius, ‖d‖ = 3.7
        ([0.0, 0.0, 4.0], [2.0, -1.0, -3.0], 1.0, 1.2, 5.2e-4),
    ];
    let n = 400_000;
    for (case, &(o, d, t0, t1, r)) in cases.iter().enumerate() {
        let (mean, var) = conical_frustum_gaussian(o, d, t0, t1, r);
        let fr = Frustum::new(o, d, t0, t1, r);
        let mut rng = Pcg64::seed_from_u64(10 + case as u64);
        let pts: Vec<[f64; 3]> = (0..n).map(|_| fr.sample(&mut rng)).collect();
        for c in 0..3 {
            let m: f64 = pts.iter().map(|p| p[c]).sum::<f64>() / n as f64;
            let m2: f64 = pts.iter().map(|p| (p[c] - m).powi(2)).sum::<f64>() / n as f64;
            let m4: f64 = pts.iter().map(|p| (p[c] - m).powi(4)).sum::<f64>() / n as f64;
            let se_mean = (m2 / n as f64).sqrt();
            let se_var = ((m4 - m2 * m2).max(0.0) / n as f64).sqrt();
            let tol_mean = 5.0 * se_mean + 1e-6 * (1.0 + m.abs());
            let tol_var = 5.0 * se_var + 1e-5 * m2 + 1e-12;
            assert!(
                (mean[c] as f64 - m).abs() <= tol_mean,
                "case {case} axis {c}: mean {} vs MC {m} ± {se_mean}",
                mean[c]
            );
            assert!(
                (var[c] as f64 - m2).abs() <= tol_var,
                "case {case} axis {c}: var {} vs MC {m2} ± {se_var}",
                var[c]
            );
        }
    }
}

#[test]
fn stable_and_naive_frustum_forms_agree_where_naive_is_well_conditioned() {
    // Random frustums with t in [0.5, 10] and width ≥ 5% of t0: the naive f64 form loses at
    // most ~1e-12 there, so the f32 stable form must match it to f32 accuracy (rel 2e-5).
    let mut rng = Pcg64::seed_from_u64(5);
    for _ in 0..500 {
        let t0 = rng.gen_range(0.5f32..10.0);
        let t1 = t0 * rng.gen_range(1.05f32..3.0);
        let r = rng.gen_range(1e-4f32..0.1);
        let (a, b, c) = frustum_moments(t0, t1, r);
        let (na, nb, nc) = naive_moments_f64(t0 as f64, t1 as f64, r as f64);
        let rel = |x: f32, y: f64| (x as f64 - y).abs() / y.abs();
        assert!(
            rel(a, na) <= 1e-6 && rel(b, nb) <= 2e-5 && rel(c, nc) <= 2e-5,
            "[{t0}, {t1}] r={r}: ({a}, {b}, {c}) vs naive ({na}, {nb}, {nc})"
        );
    }
    // Where it is not: a narrow frustum far away. The naive f32 variance is garbage (it
    // subtracts E[t]² ≈ 1e4 from E[t²] to get 0.02), the stable f32 form stays within 2e-5.
    let (t0, t1) = (100.0f32, 100.5f32);
    let (_, v_exact, _) = frustum_quadrature(t0 as f64, t1 as f64);
    let (_, v_stable, _) = frustum_moments(t0, t1, 0.0);
    let (_, v_naive32, _) = naive_moments_f32(t0, t1, 0.0);
    assert!(((v_stable as f64 - v_exact) / v_exact).abs() <= 2e-5);
    assert!(
        ((v_naive32 as f64 - v_exact) / v_exact).abs() > 0.05,
        "naive f32 variance {v_naive32} vs {v_exact}: expected it to fail"
    );
}

#[test]
fn frustum_gaussian_scales_with_the_direction() {
    // Scaling d by k scales the along-ray spread by k and leaves the perpendicular spread
    // (set by the radius, in world units) alone:
    // var_c = t_var d_c² + r_var (1 − d_c²/‖d‖²).
    // Checked against the formula in f64, down to tiny and up to huge directions.
    let (t0, t1, r) = (2.0f32, 2.25, 0.01);
    let (t_mean, t_var, r_var) = frustum_moments(t0, t1, r);
    for &k in &[1e-6f32, 1e-3, 1.0, 1e3, 1e6] {
        let d = [0.3 * k, -0.8 * k, -1.1 * k];
        let (mean, var) = conical_frustum_gaussian([0.0; 3], d, t0, t1, r);
        let n2: f64 = d.iter().map(|&v| (v as f64).powi(2)).sum();
        for c in 0..3 {
            let dc = d[c] as f64;
            let expect = t_var as f64 * dc * dc + r_var as f64 * (1.0 - dc * dc / n2);
            assert!(
                (var[c] as f64 - expect).abs() <= 1e-5 * expect,
                "k={k} axis {c}: var {} vs {expect}",
                var[c]
            );
            assert!(
                (mean[c] as f64 - t_mean as f64 * dc).abs() <= 1e-6 * (t_mean as f64 * dc).abs()
            );
        }
    }
}

// ------------------------------------------------------------------ footprint geometry

fn test_camera() -> Camera {
    let f = focal_from_fov_x(0.691_111_2, 800);
    Camera::new(
        look_at(Vec3::new(2.5, -3.0, 1.7), Vec3::new(0.0, 0.0, 0.2), Vec3::Z),
        800,
        800,
        f,
    )
}

/// Where the ray (o, d) meets the plane at camera depth z, in f64.
fn at_depth(cam: &Camera, o: Vec3, d: Vec3, z: f64) -> [f64; 3] {
    let fwd = -cam.c2w.z_axis; // the camera looks down −z
    let fwd = [fwd.x as f64, fwd.y as f64, fwd.z as f64];
    let d = [d.x as f64, d.y as f64, d.z as f64];
    let depth_per_t = fwd[0] * d[0] + fwd[1] * d[1] + fwd[2] * d[2];
    let t = z / depth_per_t;
    [
        o.x as f64 + t * d[0],
        o.y as f64 + t * d[1],
        o.z as f64 + t * d[2],
    ]
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[test]
fn footprint_equals_the_spacing_of_neighbouring_pixels_at_that_depth() {
    let cam0 = test_camera();
    for level in 0..4u32 {
        let cam = cam0.downscaled(level);
        let w = cam.width;
        // The f32 rays carry ~1e-7 absolute error per component; neighbouring directions
        // differ by 1/f, so their difference is good to ~2e-7·f relative: 5e-4 at 800 px
        // (f = 1111), 8x less per level down. Tolerance 2.5e-7·f + 1e-6.
        let tol = 2.5e-7 * cam.focal as f64 + 1e-6;
        for &(i, j) in &[
            (0, 0),
            (w / 2, w / 2),
            (w - 2, 3),
            (7, w - 2),
            (w / 3, 2 * w / 3),
        ] {
            let (o, d) = cam.pixel_ray(i, j);
            let (_, dx) = cam.pixel_ray(i + 1, j);
            let (_, dy) = cam.pixel_ray(i, j + 1);
            for &z in &[2.0f64, 4.0, 6.0] {
                let s = footprint(z as f32, cam.focal) as f64;
                // Every pixel, corners included: the spacing on a plane of constant depth is z/f.
                for (name, dn) in [("x", dx), ("y", dy)] {
                    let spacing = dist(at_depth(&cam, o, d, z), at_depth(&cam, o, dn, z));
                    assert!(
                        ((spacing - s) / s).abs() <= tol,
                        "level {level} pixel ({i},{j}) {name}-neighbour z={z}: spacing \
                         {spacing} vs s {s}"
                    );
                }
                assert!(((s - z / cam.focal as f64) / s).abs() <= 1e-6);
            }
        }
    }
}

#[test]
fn footprint_of_a_fixed_point_doubles_exactly_per_pyramid_level() {
    let cam0 = test_camera();
    let mut rng = Pcg64::seed_from_u64(6);
    for _ in 0..50 {
        let p = Vec3::new(
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-0.5..1.0),
        );
        let (u0, v0, z0) = cam0.project(p).expect("point in front of the camera");
        let mut prev: Option<(f32, f32, f32)> = None;
        for level in 0..4u32 {
            let cam = cam0.downscaled(level);
            let (u, v, z) = cam.project(p).unwrap();
            // The pose is shared, so the depth is bit-identical at every level.
            assert_eq!(z, z0);
            let s = footprint(z, cam.focal);
            if let Some((pu, pv, ps)) = prev {
                // f/2 and cx/2 are exact, so s, u and v scale by exactly 2 (bitwise).
                assert_eq!(s, 2.0 * ps, "level {level}: s = {s}, previous {ps}");
                assert_eq!(u, 0.5 * pu);
                assert_eq!(v, 0.5 * pv);
                // Centred pixels keep the pyramid aligned: the pixel holding p at this level
                // is the parent of the one at the level below.
                assert_eq!(u.floor() as i64, (pu.floor() as i64).div_euclid(2));
                assert_eq!(v.floor() as i64, (pv.floor() as i64).div_euclid(2));
            }
            prev = Some((u, v, s));
        }
        let s3 = footprint(z0, cam0.downscaled(3).focal);
        assert_eq!(s3, 8.0 * footprint(z0, cam0.focal));
        let _ = (u0, v0);
    }
}

#[test]
fn cone_radius_is_one_over_sqrt3_f() {
    let cam0 = test_camera();
    for level in 0..4u32 {
        let cam = cam0.downscaled(level);
        let f = cam.focal as f64;
        let r = cone_radius(cam.focal) as f64;
        assert!(
            (r - 1.0 / (3f64.sqrt() * f)).abs() <= 1e-6 * r,
            "f = {f}: radius {r}"
        );
        // Mip-NeRF's definition: distance between neighbouring (unnormalised) pixel
        // directions times 2/√12, the same for every pixel (f32 rays: tolerance as above).
        for &(i, j) in &[
            (0u32, 0u32),
            (cam.width / 2, cam.height / 3),
            (cam.width - 2, cam.height - 2),
        ] {
            let (_, d) = cam.pixel_ray(i, j);
            let (_, dn) = cam.pixel_ray(i + 1, j);
            let dx = ((d - dn).length()) as f64;
            let r_def = dx * 2.0 / 12f64.sqrt();
            assert!(
                ((r_def - r) / r).abs() <= 2.5e-7 * f + 1e-6,
                "level {level} pixel ({i},{j}): {r_def} vs {r}"
            );
        }
        // s = z/f = √3 × (cone radius at depth z).
        for &z in &[2.0f32, 6.0] {
            let s = footprint(z, cam.focal) as f64;
            assert!((s - 3f64.sqrt() * z as f64 * r).abs() <= 1e-6 * s);
        }
    }
    // Blender's values (docs/conventions.md, "Pixel footprint"): 5.196e-4 at 800 px and
    // 4.157e-3 at 100 px.
    assert!((cone_radius(cam0.focal) - 5.196e-4).abs() < 1e-7);
    assert!((cone_radius(cam0.downscaled(3).focal) - 4.157e-3).abs() < 1e-6);
}
