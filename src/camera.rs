//! Pinhole cameras in the Blender / OpenGL convention (REFERENCE.md §1, §3).
//!
//! Camera space: +x right, +y up, the camera looks down −z. `c2w` is camera-to-world.
//! Pixel (i, j) — column i, row j, row 0 at the top — has its centre at (i + 0.5, j + 0.5)
//! (Mip-NeRF's centred pixels: it keeps the pixels of all pyramid levels aligned, since
//! pixel i of level k covers full-resolution pixels 2^k·i .. 2^k·(i+1)).
//! Ray directions are *not* normalised: their camera-space z is −1, so the ray parameter
//! t equals camera-space depth, and the pixel footprint at a sample is simply s = t / f.

use glam::{Mat3, Mat4, Vec3, Vec4Swizzles};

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
        Self { c2w, width, height, focal, cx: 0.5 * width as f32, cy: 0.5 * height as f32 }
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
        Vec3::new((u - self.cx) / self.focal, -(v - self.cy) / self.focal, -1.0)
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
/// pixel directions (exactly 1/f, REFERENCE.md §3) times 2/√12.
pub fn cone_radius(focal: f32) -> f32 {
    (1.0 / focal.max(f32::MIN_POSITIVE)) * (2.0 / 12f32.sqrt())
}
