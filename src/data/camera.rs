//! Pinhole cameras in the Blender / OpenGL convention (docs/conventions.md,
//! "Cameras and rays").
//!
//! Camera space: +x right, +y up, the camera looks down −z. `c2w` is camera-to-world.
//! Pixel (i, j) — column i, row j, row 0 at the top — has its centre at (i + 0.5, j + 0.5)
//! (Mip-NeRF's centred pixels: it keeps the pixels of all pyramid levels aligned, since
//! pixel i of level k covers full-resolution pixels 2^k·i .. 2^k·(i+1)).
//! Ray directions are *not* normalised: their camera-space z is −1, so the ray parameter
//! t equals camera-space depth, and the pixel footprint at a sample is simply s = t / f.

use glam::{Mat3, Mat4, Vec3, Vec4Swizzles};
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Camera-to-world rigid transform (OpenGL axes).
    pub c2w: Mat4,
    pub width: u32,
    pub height: u32,
    /// Focal length in pixels (square pixels: fx = fy).
    pub focal: f32,
    /// Principal point in pixels (usually width/2, height/2).
    pub cx: f32,
    pub cy: f32,
}

/// Focal length in pixels from the horizontal field of view: f = W / (2 tan(fov/2)).
pub fn focal_from_fov_x(camera_angle_x: f32, width: u32) -> f32 {
    0.5 * width as f32 / (0.5 * camera_angle_x).tan()
}

/// Camera-to-world matrix of a camera at `eye` looking at `target`, OpenGL axes
/// (the camera's −z points at the target, +y is as close to `up` as possible).
pub fn look_at(eye: Vec3, target: Vec3, up: Vec3) -> Mat4 {
    let back = (eye - target).normalize(); // camera +z
    let right = up.cross(back).normalize();
    let true_up = back.cross(right);
    Mat4::from_cols(
        right.extend(0.0),
        true_up.extend(0.0),
        back.extend(0.0),
        eye.extend(1.0),
    )
}

impl Camera {
    /// A camera with the principal point at the image centre.
    pub fn new(c2w: Mat4, width: u32, height: u32, focal: f32) -> Self {
        Self {
            c2w,
            width,
            height,
            focal,
            cx: 0.5 * width as f32,
            cy: 0.5 * height as f32,
        }
    }

    /// The camera of pyramid level `level`: width, height, focal and principal point
    /// divided by 2^level; the pose is unchanged. Sizes must be divisible by 2^level.
    pub fn downscaled(&self, level: u32) -> Self {
        let k = 1u32 << level;
        let kf = k as f32;
        Self {
            c2w: self.c2w,
            width: self.width / k,
            height: self.height / k,
            focal: self.focal / kf,
            cx: self.cx / kf,
            cy: self.cy / kf,
        }
    }

    pub fn origin(&self) -> Vec3 {
        self.c2w.w_axis.xyz()
    }

    pub fn rotation(&self) -> Mat3 {
        Mat3::from_mat4(self.c2w)
    }

    /// Camera-space direction through continuous pixel coordinates (u, v), z = −1.
    pub fn camera_dir(&self, u: f32, v: f32) -> Vec3 {
        Vec3::new(
            (u - self.cx) / self.focal,
            -(v - self.cy) / self.focal,
            -1.0,
        )
    }

    /// World-space ray through the centre of pixel (i, j): origin and the unnormalised
    /// direction whose camera-space depth component is 1.
    pub fn pixel_ray(&self, i: u32, j: u32) -> (Vec3, Vec3) {
        self.ray_at(i as f32 + 0.5, j as f32 + 0.5)
    }

    /// World-space ray through continuous pixel coordinates (u, v) (no +0.5 added).
    pub fn ray_at(&self, u: f32, v: f32) -> (Vec3, Vec3) {
        (self.origin(), self.rotation() * self.camera_dir(u, v))
    }

    /// Projects a world point: continuous pixel coordinates (u, v) and camera depth z > 0,
    /// or `None` when the point is behind the camera.
    pub fn project(&self, p: Vec3) -> Option<(f32, f32, f32)> {
        let w2c = self.c2w.inverse();
        let pc = w2c.transform_point3(p);
        let depth = -pc.z;
        if depth <= 0.0 {
            return None;
        }
        let u = self.cx + self.focal * pc.x / depth;
        let v = self.cy - self.focal * pc.y / depth;
        Some((u, v, depth))
    }
}

/// Pixel footprint s = z / f (the study's Eq. 3): world-space size of one pixel at camera
/// depth z for focal length f in pixels. Guarded (`safe_footprint`): f is clamped to at
/// least `f32::MIN_POSITIVE`, and the result to [0, f32::MAX], so f → ∞ gives 0 and
/// z → 0 gives 0, never NaN.
pub fn footprint(depth: f32, focal: f32) -> f32 {
    let s = depth.max(0.0) / focal.max(f32::MIN_POSITIVE);
    if s.is_finite() {
        s
    } else if s.is_nan() {
        0.0
    } else {
        f32::MAX
    }
}

/// Mip-NeRF's cone base radius at t = 1 for focal f: the distance between neighbouring
/// pixel directions (exactly 1/f, docs/conventions.md, "Pixel footprint") times 2/√12.
pub fn cone_radius(focal: f32) -> f32 {
    (1.0 / focal.max(f32::MIN_POSITIVE)) * (2.0 / 12f32.sqrt())
}

/// The pixel footprint at ray parameter t, s(t) = s0 + s1·t (`safe_footprint_at`):
/// the distance between this pixel's ray and its neighbour's at the same t, in the
/// coordinates the network sees. Blender scenes: (s0, s1) = (0, 1/f), so s = t/f
/// exactly as [`footprint`]; NDC scenes: see [`ndc_footprint`]. Negative, NaN and
/// overflowing values are clamped like [`footprint`]'s.
pub fn footprint_at(s0: f32, s1: f32, t: f32) -> f32 {
    let s = s0 + s1 * t.max(0.0);
    if s.is_nan() {
        0.0
    } else {
        s.clamp(0.0, f32::MAX)
    }
}

/// The normalised device coordinates of forward-facing scenes (docs/conventions.md, "NDC"):
/// the perspective projection of the reference camera (the recentred world frame: camera at
/// the origin looking down −z) that maps its near plane z = −`near` to NDC z = −1 and
/// z = −∞ to +1, and its field of view to x, y ∈ [−1, 1]. Straight lines stay straight, so
/// a ray maps to a ray, and the NDC ray parameter t ∈ [0, 1] is linear in disparity.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct NdcProjection {
    /// 2f/W and 2f/H of the reference camera (independent of the resolution: the ratio
    /// of focal length to image size is the same at every pyramid level).
    pub scale_x: f64,
    pub scale_y: f64,
    /// Distance of the near plane (1 after the bounds rescaling, as the references use).
    pub near: f64,
}

impl NdcProjection {
    /// The projection of a camera of `width`×`height` pixels and focal `focal` (pixels).
    pub fn new(width: f64, height: f64, focal: f64, near: f64) -> Self {
        Self {
            scale_x: 2.0 * focal / width,
            scale_y: 2.0 * focal / height,
            near,
        }
    }

    /// The NDC image of a world point p with p_z < 0 (in front of the reference camera).
    pub fn point(&self, p: [f64; 3]) -> [f64; 3] {
        [
            -self.scale_x * p[0] / p[2],
            -self.scale_y * p[1] / p[2],
            1.0 + 2.0 * self.near / p[2],
        ]
    }

    /// The NDC ray (origin, direction) of the world ray o + t·d: the origin is moved
    /// along the ray onto the near plane first, so the NDC ray starts at z = −1 (t = 0)
    /// and reaches z = +1 (the point at infinity) at t = 1. Needs d_z < 0 (the ray heads
    /// into the scene); `None` otherwise.
    pub fn ray(&self, o: [f64; 3], d: [f64; 3]) -> Option<([f64; 3], [f64; 3])> {
        if !(d[2] < 0.0) {
            return None;
        }
        let t_near = -(self.near + o[2]) / d[2];
        let o = [
            o[0] + t_near * d[0],
            o[1] + t_near * d[1],
            o[2] + t_near * d[2],
        ];
        let origin = [
            -self.scale_x * o[0] / o[2],
            -self.scale_y * o[1] / o[2],
            1.0 + 2.0 * self.near / o[2],
        ];
        let direction = [
            -self.scale_x * (d[0] / d[2] - o[0] / o[2]),
            -self.scale_y * (d[1] / d[2] - o[1] / o[2]),
            -2.0 * self.near / o[2],
        ];
        Some((origin, direction))
    }
}

/// The NDC pixel footprint (s0, s1) of pixel (u, v) of `cam` (continuous coordinates of
/// its centre): s(t) = s0 + s1·t approximates the distance, at NDC ray parameter t,
/// between this pixel's NDC ray and those of its right and lower neighbours (the mean of
/// the two), exactly at t = 0 (the near plane) and t = 1 (infinity). It is the same
/// quantity as Blender's s = z/f — the size of one pixel measured in the coordinates the
/// network is fed — only those coordinates are NDC here. For the reference camera the
/// NDC rays of one image are parallel and s = (2/W + 2/H)/2 at every t (one pixel is 2/W
/// of NDC x and 2/H of NDC y); for cameras moved off it, nearly so. `None` if a ray does
/// not head into the scene.
pub fn ndc_footprint(cam: &Camera, ndc: &NdcProjection, u: f32, v: f32) -> Option<(f32, f32)> {
    ndc_pixel_ray(cam, ndc, u, v).map(|(_, _, footprint)| footprint)
}

/// An NDC ray: origin, direction, and the pixel footprint (s0, s1).
pub type NdcPixelRay = ([f64; 3], [f64; 3], (f32, f32));

/// The NDC ray (origin, direction) through pixel coordinates (u, v) of `cam`, with its
/// footprint (s0, s1) as [`ndc_footprint`] defines it: the centre ray is converted once
/// and serves both.
pub fn ndc_pixel_ray(cam: &Camera, ndc: &NdcProjection, u: f32, v: f32) -> Option<NdcPixelRay> {
    let ray = |u: f32, v: f32| {
        let (o, d) = cam.ray_at(u, v);
        ndc.ray(o.as_dvec3().to_array(), d.as_dvec3().to_array())
    };
    let (o, d) = ray(u, v)?;
    let (ox, dx) = ray(u + 1.0, v)?;
    let (oy, dy) = ray(u, v + 1.0)?;
    let dist = |a: [f64; 3], b: [f64; 3], t: f64, da: [f64; 3], db: [f64; 3]| -> f64 {
        (0..3)
            .map(|k| (a[k] + t * da[k]) - (b[k] + t * db[k]))
            .map(|x| x * x)
            .sum::<f64>()
            .sqrt()
    };
    let at = |t: f64| 0.5 * (dist(ox, o, t, dx, d) + dist(oy, o, t, dy, d));
    let (s_near, s_far) = (at(0.0), at(1.0));
    Some((o, d, (s_near as f32, (s_far - s_near) as f32)))
}

/// The shape of the region a pixel's ray stands for (Mip-NeRF's `ray_shape`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RayShape {
    /// A cone with its apex at the ray origin, radius `radius`·t (perspective rays).
    #[default]
    Cone,
    /// A cylinder of constant radius `radius`: rays in NDC, where one image's pixel
    /// rays are (nearly) parallel and a pixel keeps its size along the ray.
    Cylinder,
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
