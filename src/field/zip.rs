//! Zip-NeRF's anti-aliasing of a grid encoding (Barron et al. 2023, "Zip-NeRF:
//! Anti-Aliased Grid-Based Neural Radiance Fields", section 2): where each interval's
//! multisamples go, and how much of each level's features a sample of a given size keeps.
//!
//! - **Multisamples**: six points per interval [t0, t1] of a ray, on a hexagonal pattern
//!   around the ray: at distances t_j whose mean and variance are those of the conical
//!   frustum's Gaussian along the ray, and at a perpendicular offset ρ_j = r·t_j/√2 (r·/√2 for
//!   a cylinder) at angles 0, 120, 240, 180, 300, 60 degrees, so that the six points' mean
//!   is the Gaussian's mean and their perpendicular variance, averaged over the two
//!   perpendicular axes, the Gaussian's. Every other interval's pattern is mirrored and
//!   turned by 30 degrees (the paper's deterministic pattern; its training draws a random
//!   turn and flip instead, which we leave out so that a step depends on nothing but the
//!   seed of its rays).
//! - **Downweighting**: a sample of isotropic std σ (grid units of the unit cube) at a
//!   level of n cells along each axis keeps ω = erf(1/√(8 σ² n²)) of its features: the
//!   share, along each axis, of the Gaussian inside one cell centred on it. A sample far
//!   smaller than the level's cells keeps all of it; one much larger, close to nothing.
//!   Each multisample's σ is half its offset ρ_j (the paper's multiplier 0.5).

use crate::data::camera::RayShape;

/// Multisamples per interval.
pub const MULTISAMPLES: usize = 6;

/// The angles of the hexagonal pattern (sixths of a turn), in the paper's order: one of the
/// orderings whose six points have no preferred direction in their covariance.
const HEX_SIXTHS: [f32; MULTISAMPLES] = [0.0, 2.0, 4.0, 3.0, 5.0, 1.0];

/// Std of a multisample's Gaussian as a share of its offset from the ray (the paper's 0.5).
pub const SCALE_PER_OFFSET: f32 = 0.5;

/// The error function, to 1.5e−7 absolute (Abramowitz & Stegun 7.1.26), odd in x.
pub fn erf(x: f32) -> f32 {
    let a = x.abs() as f64;
    let t = 1.0 / (1.0 + 0.327_591_1 * a);
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let y = 1.0 - poly * (-a * a).exp();
    (y as f32).copysign(x)
}

/// The share ω of a level's features that a sample of std `sigma` (unit-cube units) keeps at
/// a level of `res` cells along each axis: erf(1/√(8 σ² n²)); 1 for σ = 0.
pub fn level_weight(sigma: f32, res: usize) -> f32 {
    let x = 8.0 * sigma * sigma * (res * res) as f32;
    if x > 0.0 {
        erf(x.sqrt().recip())
    } else {
        1.0
    }
}

/// Two unit vectors perpendicular to `d` and to each other (any such pair: the pattern's
/// turn about the ray does not matter to its moments).
fn perpendicular_basis(d: [f32; 3]) -> ([f32; 3], [f32; 3]) {
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        .sqrt()
        .max(f32::MIN_POSITIVE);
    let u = d.map(|v| v / n);
    // The axis least aligned with the ray, crossed with it.
    let axis = if u[0].abs() <= u[1].abs() && u[0].abs() <= u[2].abs() {
        [1.0, 0.0, 0.0]
    } else if u[1].abs() <= u[2].abs() {
        [0.0, 1.0, 0.0]
    } else {
        [0.0, 0.0, 1.0]
    };
    let cross = |a: [f32; 3], b: [f32; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let p = cross(u, axis);
    let pn = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
    let p1 = p.map(|v| v / pn);
    (p1, cross(u, p1))
}

/// A multisample's distance from the ray at depth `t`: r·t/√2 for a cone of base radius
/// r, r/√2 for a cylinder (six points on a circle of that radius have the disk's variance
/// across the ray).
pub fn offset(shape: RayShape, radius: f32, t: f32) -> f32 {
    std::f32::consts::FRAC_1_SQRT_2
        * match shape {
            RayShape::Cone => radius * t,
            RayShape::Cylinder => radius,
        }
}

/// The six multisamples of interval `k` ([t0, t1]) of the ray o + t·d of base radius
/// `radius` (at t = 1 for a cone, everywhere for a cylinder): their positions and their
/// offsets ρ_j from the ray.
pub fn hex_multisamples(
    o: [f32; 3],
    d: [f32; 3],
    shape: RayShape,
    radius: f32,
    t0: f32,
    t1: f32,
    k: usize,
) -> ([[f32; 3]; MULTISAMPLES], [f32; MULTISAMPLES]) {
    let (s, h) = (0.5 * (t0 + t1), 0.5 * (t1 - t0));
    let (p1, p2) = perpendicular_basis(d);
    let odd = k % 2 == 1;
    let mut pts = [[0f32; 3]; MULTISAMPLES];
    let mut offsets = [0f32; MULTISAMPLES];
    for j in 0..MULTISAMPLES {
        // Evenly spread in [−1, 1]: mean 0, variance 7/15.
        let u = 0.4 * j as f32 - 1.0;
        let t = match shape {
            // A cone's density along the ray grows as t²: the distances whose mean and
            // variance are the frustum's (mean s + 2sh²/(3s² + h²)).
            RayShape::Cone => {
                let spread = ((h * h - s * s).powi(2) + 4.0 * s.powi(4)).sqrt();
                let denom = (h * h + 3.0 * s * s).max(f32::MIN_POSITIVE);
                t0 + h / denom * (t1 * t1 + 2.0 * s * s + 3.0 / 7f32.sqrt() * u * spread)
            }
            // A cylinder is uniform along the ray: mean s, variance h²/3.
            RayShape::Cylinder => s + h * (5.0f32 / 7.0).sqrt() * u,
        };
        let rho = offset(shape, radius, t);
        let sixth = if odd {
            HEX_SIXTHS[MULTISAMPLES - 1 - j] + 0.5
        } else {
            HEX_SIXTHS[j]
        };
        let (sin, cos) = (sixth * std::f32::consts::FRAC_PI_3).sin_cos();
        for c in 0..3 {
            pts[j][c] = o[c] + t * d[c] + rho * (cos * p1[c] + sin * p2[c]);
        }
        offsets[j] = rho;
    }
    (pts, offsets)
}
