//! Tests of `msnerf::data::camera`'s forward-facing geometry: the NDC projection and NDC rays
//! (`msnerf::data::camera::NdcProjection`), the NDC pixel footprint (`ndc_footprint`) and the
//! cylinder moments Mip-NeRF uses for NDC rays (`msnerf::field::encoding::cylinder_moments`,
//! `frustum_gaussian(RayShape::Cylinder, …)`).
//!
//! Every expected value is computed here: the NDC formulas of docs/conventions.md ("NDC")
//! written out in f64, closed forms (near plane → −1, infinity → +1, one pixel = 2/W of NDC x), the
//! distance between neighbouring pixels' NDC rays measured directly, and Monte Carlo over
//! points drawn uniformly inside a cylinder. Fixed seeds throughout.

use glam::{Mat4, Vec3};
use msnerf::data::camera::RayShape;
use msnerf::data::camera::{footprint_at, look_at, ndc_footprint, Camera, NdcProjection};
use msnerf::field::encoding::{cylinder_moments, frustum_gaussian};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

// ------------------------------------------------------------------ f64 references

type V3 = [f64; 3];

fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn add_scaled(a: V3, s: f64, b: V3) -> V3 {
    [a[0] + s * b[0], a[1] + s * b[1], a[2] + s * b[2]]
}
fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}

/// Distance from point p to the line o + s·d, and the parameter s of the closest point.
fn line_distance(p: V3, o: V3, d: V3) -> (f64, f64) {
    let s = dot(sub(p, o), d) / dot(d, d);
    (norm(sub(p, add_scaled(o, s, d))), s)
}

/// The NDC image of a world point, from docs/conventions.md, "NDC" (sx = 2f/W, sy = 2f/H, near n).
fn ndc_point_ref(sx: f64, sy: f64, n: f64, p: V3) -> V3 {
    [-sx * p[0] / p[2], -sy * p[1] / p[2], 1.0 + 2.0 * n / p[2]]
}

/// The NDC ray of o + t·d from docs/conventions.md, "NDC": shift to the near plane, then project.
fn ndc_ray_ref(sx: f64, sy: f64, n: f64, o: V3, d: V3) -> (V3, V3) {
    let tn = -(n + o[2]) / d[2];
    let o = add_scaled(o, tn, d);
    let on = [-sx * o[0] / o[2], -sy * o[1] / o[2], 1.0 + 2.0 * n / o[2]];
    let dn = [
        -sx * (d[0] / d[2] - o[0] / o[2]),
        -sy * (d[1] / d[2] - o[1] / o[2]),
        -2.0 * n / o[2],
    ];
    (on, dn)
}

/// World ray of continuous pixel (u, v) of a camera, in f64 from its pose (OpenGL axes,
/// camera-space direction ((u − cx)/f, −(v − cy)/f, −1)).
fn camera_ray_f64(cam: &Camera, u: f64, v: f64) -> (V3, V3) {
    let m = cam.c2w.as_dmat4();
    let (f, cx, cy) = (cam.focal as f64, cam.cx as f64, cam.cy as f64);
    let dc = [(u - cx) / f, -(v - cy) / f, -1.0];
    let cols = [m.x_axis, m.y_axis, m.z_axis];
    let d = [0, 1, 2].map(|r| (0..3).map(|c| cols[c][r] * dc[c]).sum::<f64>());
    (m.w_axis.truncate().to_array(), d)
}

/// Mean distance at NDC parameter t from pixel (u, v)'s NDC ray to those of (u + 1, v)
/// and (u, v + 1), measured directly (f64 rays, f64 NDC).
fn neighbour_distance(cam: &Camera, sx: f64, sy: f64, u: f64, v: f64, t: f64) -> f64 {
    let at = |u: f64, v: f64| {
        let (o, d) = camera_ray_f64(cam, u, v);
        let (on, dn) = ndc_ray_ref(sx, sy, 1.0, o, d);
        add_scaled(on, t, dn)
    };
    let p = at(u, v);
    0.5 * (norm(sub(at(u + 1.0, v), p)) + norm(sub(at(u, v + 1.0), p)))
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

const W: u32 = 64;
const H: u32 = 48;
const F: f32 = 55.4;

fn ndc_of(cam: &Camera) -> NdcProjection {
    NdcProjection::new(cam.width as f64, cam.height as f64, cam.focal as f64, 1.0)
}

/// A camera moved off the reference one and tilted by a few degrees, as LLFF views are.
fn moved_camera() -> Camera {
    let eye = Vec3::new(0.31, -0.18, 0.12);
    let target = Vec3::new(-0.2, 0.35, -6.0); // ~6° off the −z axis
    Camera::new(look_at(eye, target, Vec3::new(0.05, 1.0, 0.0)), W, H, F)
}

// ------------------------------------------------------------------ NdcProjection::point

#[test]
fn projection_scales_are_two_focal_over_size() {
    let p = NdcProjection::new(64.0, 48.0, 55.4, 1.0);
    assert!(
        close(p.scale_x, 2.0 * 55.4 / 64.0, 1e-15) && close(p.scale_y, 2.0 * 55.4 / 48.0, 1e-15),
        "{p:?}"
    );
    assert_eq!(p.near, 1.0);
}

#[test]
fn near_plane_maps_to_ndc_z_minus_one() {
    let mut rng = Pcg64::seed_from_u64(1);
    for near in [1.0, 0.5, 3.0] {
        let p = NdcProjection::new(W as f64, H as f64, F as f64, near);
        for _ in 0..200 {
            let q = [rng.gen_range(-5.0..5.0), rng.gen_range(-5.0..5.0), -near];
            let z = p.point(q)[2];
            assert!(
                close(z, -1.0, 1e-14),
                "near {near}: point {q:?} → NDC z {z}"
            );
        }
    }
}

#[test]
fn points_at_infinity_map_to_ndc_z_plus_one_and_the_projected_direction() {
    let p = NdcProjection::new(W as f64, H as f64, F as f64, 1.0);
    let mut rng = Pcg64::seed_from_u64(2);
    for _ in 0..200 {
        let o = [
            rng.gen_range(-0.5..0.5),
            rng.gen_range(-0.5..0.5),
            rng.gen_range(-0.5..0.5),
        ];
        let d = [
            rng.gen_range(-0.6..0.6),
            rng.gen_range(-0.6..0.6),
            -rng.gen_range(0.5..2.0),
        ];
        let far = add_scaled(o, 1e12, d);
        let q = p.point(far);
        // As t → ∞ the point's image tends to (−sx·d_x/d_z, −sy·d_y/d_z, 1).
        let limit = [-p.scale_x * d[0] / d[2], -p.scale_y * d[1] / d[2], 1.0];
        for k in 0..3 {
            assert!(
                close(q[k], limit[k], 1e-9),
                "o {o:?} d {d:?}: NDC {q:?}, limit {limit:?}"
            );
        }
    }
}

#[test]
fn ndc_x_y_are_the_pixel_position_of_the_reference_camera() {
    // Reference camera: identity pose, principal point at the centre. A point that projects
    // to pixel (u, v) has NDC x = (2/W)(u − W/2), y = −(2/H)(v − H/2), whatever its depth.
    let cam = Camera::new(Mat4::IDENTITY, W, H, F);
    let p = ndc_of(&cam);
    let (w, h, f) = (W as f64, H as f64, F as f64);
    let mut rng = Pcg64::seed_from_u64(3);
    for _ in 0..200 {
        // Built from the pixel in f64: exact.
        let (u, v, depth) = (
            rng.gen_range(0.0..w),
            rng.gen_range(0.0..h),
            rng.gen_range(1.0..50.0),
        );
        let q = [
            (u - w / 2.0) / f * depth,
            -(v - h / 2.0) / f * depth,
            -depth,
        ];
        let n = p.point(q);
        assert!(
            close(n[0], 2.0 / w * (u - w / 2.0), 1e-12)
                && close(n[1], -2.0 / h * (v - h / 2.0), 1e-12),
            "pixel ({u}, {v}): NDC {n:?}"
        );
        assert!(
            close(n[2], 1.0 - 2.0 / depth, 1e-12),
            "depth {depth}: NDC z {}",
            n[2]
        );
        // Cross-check of the conventions against the crate's own camera projection (f32).
        let (pu, pv, pz) = cam
            .project(Vec3::new(q[0] as f32, q[1] as f32, q[2] as f32))
            .expect("in front");
        let (pu, pv) = (pu as f64, pv as f64);
        assert!(
            close(pu, u, 1e-3) && close(pv, v, 1e-3) && close(pz as f64, depth, 1e-4 * depth),
            "project: ({pu}, {pv}, {pz})"
        );
        assert!(
            close(n[0], 2.0 / w * (pu - w / 2.0), 1e-4)
                && close(n[1], -2.0 / h * (pv - h / 2.0), 1e-4)
        );
    }
}

#[test]
fn point_matches_the_reference_formula() {
    let p = NdcProjection::new(40.0, 24.0, 33.0, 1.0);
    let mut rng = Pcg64::seed_from_u64(4);
    for _ in 0..100 {
        let q = [
            rng.gen_range(-3.0..3.0),
            rng.gen_range(-3.0..3.0),
            -rng.gen_range(0.2..30.0),
        ];
        let (a, b) = (
            p.point(q),
            ndc_point_ref(2.0 * 33.0 / 40.0, 2.0 * 33.0 / 24.0, 1.0, q),
        );
        for k in 0..3 {
            assert!(
                close(a[k], b[k], 1e-12 * (1.0 + b[k].abs())),
                "{q:?}: {a:?} vs {b:?}"
            );
        }
    }
}

// ------------------------------------------------------------------ NdcProjection::ray

/// Random world rays heading into the scene (o near the origin, d_z < 0).
fn random_rays(seed: u64, n: usize) -> Vec<(V3, V3)> {
    let mut rng = Pcg64::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let o = [
                rng.gen_range(-0.4..0.4),
                rng.gen_range(-0.4..0.4),
                rng.gen_range(-0.4..0.4),
            ];
            let s = rng.gen_range(0.3..3.0);
            let d = [
                s * rng.gen_range(-0.7..0.7),
                s * rng.gen_range(-0.7..0.7),
                -s,
            ];
            (o, d)
        })
        .collect()
}

#[test]
fn ndc_ray_starts_on_ndc_near_plane_and_ends_at_infinity() {
    let p = NdcProjection::new(W as f64, H as f64, F as f64, 1.0);
    for (o, d) in random_rays(5, 300) {
        let (on, dn) = p.ray(o, d).expect("d_z < 0");
        assert!(close(on[2], -1.0, 1e-12), "origin z {}", on[2]);
        let end = add_scaled(on, 1.0, dn);
        let inf = [-p.scale_x * d[0] / d[2], -p.scale_y * d[1] / d[2], 1.0];
        for k in 0..3 {
            assert!(
                close(end[k], inf[k], 1e-12),
                "o {o:?} d {d:?}: t = 1 at {end:?}, infinity at {inf:?}"
            );
        }
        // The origin is the NDC image of the ray's near-plane crossing.
        let tn = -(1.0 + o[2]) / d[2];
        let want = ndc_point_ref(p.scale_x, p.scale_y, 1.0, add_scaled(o, tn, d));
        for k in 0..3 {
            assert!(close(on[k], want[k], 1e-12), "origin {on:?} vs {want:?}");
        }
    }
}

#[test]
fn ndc_ray_passes_through_the_ndc_images_of_the_world_ray_points() {
    let p = NdcProjection::new(W as f64, H as f64, F as f64, 1.0);
    let mut rng = Pcg64::seed_from_u64(6);
    for (o, d) in random_rays(7, 300) {
        let (on, dn) = p.ray(o, d).expect("d_z < 0");
        let tn = -(1.0 + o[2]) / d[2];
        let onear = add_scaled(o, tn, d);
        let mut ts: Vec<f64> = (0..8)
            .map(|_| tn + rng.gen_range(0.0f64..4.0).exp2() - 1.0)
            .collect();
        ts.sort_by(f64::total_cmp);
        let mut last = -1.0;
        for t in ts {
            let q = add_scaled(o, t, d);
            let img = ndc_point_ref(p.scale_x, p.scale_y, 1.0, q);
            let (dist, s) = line_distance(img, on, dn);
            assert!(
                dist < 1e-9,
                "o {o:?} d {d:?} t {t}: NDC point {img:?} is {dist:e} off the NDC ray"
            );
            assert!(
                (0.0..=1.0).contains(&s) && s >= last,
                "t {t}: NDC parameter {s} (previous {last})"
            );
            last = s;
            // Closed form: s = 1 − o'_z / q_z (o' the near-plane crossing), i.e. linear in
            // disparity.
            let want = 1.0 - onear[2] / q[2];
            assert!(
                close(s, want, 1e-12),
                "t {t}: NDC parameter {s}, closed form {want}"
            );
        }
    }
}

#[test]
fn ndc_ray_is_refused_for_rays_that_do_not_head_into_the_scene() {
    let p = NdcProjection::new(W as f64, H as f64, F as f64, 1.0);
    assert!(p.ray([0.0; 3], [0.1, 0.0, 0.0]).is_none());
    assert!(p.ray([0.0; 3], [0.0, 0.2, 0.5]).is_none());
    assert!(p.ray([0.0; 3], [0.0, 0.0, f64::NAN]).is_none());
    assert!(p.ray([0.0; 3], [0.0, 0.0, -1e-3]).is_some());
}

// ------------------------------------------------------------------ ndc_footprint

#[test]
fn reference_camera_footprint_is_one_pixel_of_ndc_and_constant_along_the_ray() {
    // Identity pose: every NDC ray of the image is parallel to NDC z, and neighbours are
    // 2/W apart in x and 2/H in y, so s(t) = (2/W + 2/H)/2 for every t.
    let cam = Camera::new(Mat4::IDENTITY, W, H, F);
    let p = ndc_of(&cam);
    let want = 0.5 * (2.0 / W as f64 + 2.0 / H as f64);
    for (i, j) in [(0, 0), (31, 23), (63, 47), (5, 40), (60, 2)] {
        let (u, v) = (i as f32 + 0.5, j as f32 + 0.5);
        let (s0, s1) = ndc_footprint(&cam, &p, u, v).expect("forward rays");
        assert!(
            close(s0 as f64, want, 1e-5 * want),
            "pixel ({i}, {j}): s0 {s0}, want {want}"
        );
        assert!(
            (s1 as f64).abs() < 1e-5 * want,
            "pixel ({i}, {j}): s1 {s1}, want 0"
        );
        // The NDC ray direction of this camera has no x/y component: the rays really are parallel.
        let (o, d) = cam.ray_at(u, v);
        let (_, dn) = p
            .ray(o.as_dvec3().to_array(), d.as_dvec3().to_array())
            .unwrap();
        assert!(
            dn[0].abs() < 1e-6 && dn[1].abs() < 1e-6 && close(dn[2], 2.0, 1e-12),
            "NDC direction {dn:?}"
        );
    }
}

#[test]
fn reference_camera_footprint_doubles_per_pyramid_level() {
    let cam = Camera::new(Mat4::IDENTITY, W, H, F);
    let p = ndc_of(&cam); // the projection is the same at every level
    for j in 0..4u32 {
        let c = cam.downscaled(j);
        let (w, h) = (c.width as f64, c.height as f64);
        let want = 0.5 * (2.0 / w + 2.0 / h);
        assert!(close(
            want,
            2f64.powi(j as i32) * 0.5 * (2.0 / W as f64 + 2.0 / H as f64),
            1e-15
        ));
        for (i, k) in [
            (0, 0),
            (c.width / 2, c.height / 3),
            (c.width - 1, c.height - 1),
        ] {
            let (s0, s1) = ndc_footprint(&c, &p, i as f32 + 0.5, k as f32 + 0.5).unwrap();
            assert!(
                close(s0 as f64, want, 1e-5 * want) && (s1 as f64).abs() < 1e-5 * want,
                "level {j} pixel ({i}, {k}): ({s0}, {s1}), want ({want}, 0)"
            );
        }
    }
}

#[test]
fn moved_camera_footprint_matches_neighbour_ray_distances() {
    let cam = moved_camera();
    let p = ndc_of(&cam);
    let (sx, sy) = (p.scale_x, p.scale_y);
    // The expected distances at t = 0 and 1 are exact: s(t) is defined by them. At t = 0.5
    // the true distance (the mean of two |Δo + tΔd|, convex in t) lies at or below the
    // chord; for this camera the gap is ~3e-6 relative (1e-4 asserted), while s changes
    // by ~11% between t = 0 and t = 1.
    let mut worst_mid: f64 = 0.0;
    let mut any_slope = false;
    for (i, j) in [(0, 0), (10, 37), (32, 24), (63, 0), (0, 47), (50, 45)] {
        let (u, v) = (i as f64 + 0.5, j as f64 + 0.5);
        let (s0, s1) = ndc_footprint(&cam, &p, u as f32, v as f32).unwrap();
        let (s0, s1) = (s0 as f64, s1 as f64);
        let d0 = neighbour_distance(&cam, sx, sy, u, v, 0.0);
        let d1 = neighbour_distance(&cam, sx, sy, u, v, 1.0);
        let dm = neighbour_distance(&cam, sx, sy, u, v, 0.5);
        assert!(
            close(s0, d0, 1e-4 * d0),
            "pixel ({i}, {j}): s0 {s0} vs distance at t=0 {d0}"
        );
        assert!(
            close(s0 + s1, d1, 1e-4 * d1),
            "pixel ({i}, {j}): s0 + s1 {} vs distance at t=1 {d1}",
            s0 + s1
        );
        let mid = s0 + 0.5 * s1;
        assert!(
            mid >= dm - 1e-4 * dm,
            "pixel ({i}, {j}): chord {mid} below the convex distance {dm}"
        );
        worst_mid = worst_mid.max((mid - dm).abs() / dm);
        // footprint_at evaluates the same line.
        assert!(close(
            footprint_at(s0 as f32, s1 as f32, 0.5) as f64,
            mid,
            1e-6 * mid
        ));
        any_slope |= (d1 - d0).abs() > 1e-3 * d0;
    }
    assert!(
        worst_mid < 1e-4,
        "s(0.5) is {worst_mid:e} (relative) from the measured distance"
    );
    // The moved camera's rays are not parallel in NDC: the test exercises a non-zero s1.
    assert!(
        any_slope,
        "the moved camera's footprint should change along the ray"
    );
}

#[test]
fn moved_camera_footprint_doubles_per_level_within_one_percent() {
    let cam = moved_camera();
    let p = ndc_of(&cam);
    for j in 0..3u32 {
        let (a, b) = (cam.downscaled(j), cam.downscaled(j + 1));
        // Pixel (x, y) of level j + 1 is centred at the corner shared by pixels (2x, 2y) ..
        // (2x + 1, 2y + 1) of level j: compare at the same point of the image.
        for (x, y) in [
            (0u32, 0u32),
            (b.width / 2, b.height / 2),
            (b.width - 1, b.height - 1),
        ] {
            let (sb, _) = ndc_footprint(&b, &p, x as f32 + 0.5, y as f32 + 0.5).unwrap();
            let (sa, _) =
                ndc_footprint(&a, &p, 2.0 * x as f32 + 1.0, 2.0 * y as f32 + 1.0).unwrap();
            let r = sb as f64 / sa as f64;
            assert!(
                (r - 2.0).abs() < 0.02,
                "level {j}→{}: pixel ({x}, {y}) s0 ratio {r}",
                j + 1
            );
        }
    }
}

#[test]
fn ndc_footprint_is_none_for_a_camera_looking_away() {
    let cam = Camera::new(
        look_at(Vec3::ZERO, Vec3::new(0.0, 0.0, 5.0), Vec3::Y),
        W,
        H,
        F,
    );
    assert!(ndc_footprint(&cam, &ndc_of(&cam), 10.5, 10.5).is_none());
}

// ------------------------------------------------------------------ cylinder moments

#[test]
fn cylinder_moments_are_the_uniform_segment_closed_forms() {
    for (t0, t1, r) in [
        (0.0f32, 1.0f32, 0.01f32),
        (0.2, 0.25, 0.003),
        (0.9, 0.9001, 0.5),
        (2.0, 6.0, 1.0),
        (0.0, 0.0, 0.0),
    ] {
        let (m, vt, vr) = cylinder_moments(t0, t1, r);
        let (a, b, rr) = (t0 as f64, t1 as f64, r as f64);
        let (wm, wvt, wvr) = (0.5 * (a + b), (b - a).powi(2) / 12.0, rr * rr / 4.0);
        assert!(
            close(m as f64, wm, 1e-6 * (1.0 + wm)),
            "[{t0}, {t1}]: mean {m} vs {wm}"
        );
        assert!(
            close(vt as f64, wvt, 1e-5 * wvt + 1e-30),
            "[{t0}, {t1}]: t variance {vt} vs {wvt}"
        );
        assert!(
            close(vr as f64, wvr, 1e-5 * wvr + 1e-30),
            "r {r}: radial variance {vr} vs {wvr}"
        );
    }
}

/// Orthonormal vectors perpendicular to the unit vector n.
fn perpendicular_basis(n: V3) -> (V3, V3) {
    let a = if n[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    let e1 = add_scaled(a, -dot(a, n), n);
    let l = norm(e1);
    let e1 = [e1[0] / l, e1[1] / l, e1[2] / l];
    let e2 = [
        n[1] * e1[2] - n[2] * e1[1],
        n[2] * e1[0] - n[0] * e1[2],
        n[0] * e1[1] - n[1] * e1[0],
    ];
    (e1, e2)
}

#[test]
fn cylinder_moments_match_monte_carlo_over_the_segment() {
    // Points uniform in the volume of a cylinder segment: t uniform, radius √U·r, angle uniform.
    let mut rng = Pcg64::seed_from_u64(8);
    let n = 200_000;
    for (t0, t1, r) in [(0.1f64, 0.3f64, 0.02f64), (0.0, 1.0, 0.2)] {
        let (mut st, mut st2, mut sx2, mut sy2) = (0.0, 0.0, 0.0, 0.0);
        for _ in 0..n {
            let t = rng.gen_range(t0..t1);
            let rho = r * rng.gen::<f64>().sqrt();
            let phi = rng.gen_range(0.0..std::f64::consts::TAU);
            st += t;
            st2 += t * t;
            sx2 += (rho * phi.cos()).powi(2);
            sy2 += (rho * phi.sin()).powi(2);
        }
        let nf = n as f64;
        let mean = st / nf;
        let var = st2 / nf - mean * mean;
        let (m, vt, vr) = cylinder_moments(t0 as f32, t1 as f32, r as f32);
        // Monte-Carlo standard errors are ~0.3% at this n: 2% is > 6 of them.
        assert!(
            close(m as f64, mean, 0.01 * (t1 - t0)),
            "mean {m} vs MC {mean}"
        );
        assert!(
            close(vt as f64, var, 0.02 * var),
            "t variance {vt} vs MC {var}"
        );
        for (axis, s) in [("x", sx2), ("y", sy2)] {
            let mc = s / nf;
            assert!(
                close(vr as f64, mc, 0.02 * mc),
                "radial variance {vr} vs MC {mc} along {axis}"
            );
        }
    }
}

#[test]
fn cylinder_gaussian_matches_monte_carlo_in_world_space() {
    // frustum_gaussian(Cylinder): mean o + t̄·d and the diagonal of
    // σt²·d dᵀ + σr²(I − d̂ d̂ᵀ), compared with points drawn in the world.
    let o = [0.1f64, -0.2, -1.0];
    let d = [0.3f64, -0.4, 2.0]; // unnormalised, as NDC directions are
    let (t0, t1, r) = (0.3f64, 0.45f64, 0.05f64);
    let l = norm(d);
    let dh = [d[0] / l, d[1] / l, d[2] / l];
    let (e1, e2) = perpendicular_basis(dh);
    let mut rng = Pcg64::seed_from_u64(9);
    let n = 200_000;
    let (mut s1, mut s2) = ([0.0f64; 3], [0.0f64; 3]);
    for _ in 0..n {
        let t = rng.gen_range(t0..t1);
        let rho = r * rng.gen::<f64>().sqrt();
        let phi = rng.gen_range(0.0..std::f64::consts::TAU);
        let q = add_scaled(
            add_scaled(add_scaled(o, t, d), rho * phi.cos(), e1),
            rho * phi.sin(),
            e2,
        );
        for k in 0..3 {
            s1[k] += q[k];
            s2[k] += q[k] * q[k];
        }
    }
    let of = o.map(|v| v as f32);
    let df = d.map(|v| v as f32);
    let (mean, var) = frustum_gaussian(RayShape::Cylinder, of, df, t0 as f32, t1 as f32, r as f32);
    for k in 0..3 {
        let m = s1[k] / n as f64;
        let v = s2[k] / n as f64 - m * m;
        // 5 Monte-Carlo standard errors of the mean.
        assert!(
            close(mean[k] as f64, m, 5.0 * (v / n as f64).sqrt() + 1e-6),
            "mean[{k}] {} vs MC {m}",
            mean[k]
        );
        assert!(
            close(var[k] as f64, v, 0.03 * v),
            "var[{k}] {} vs MC {v}",
            var[k]
        );
    }
}
