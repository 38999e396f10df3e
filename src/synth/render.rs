//! Cameras of each split, shading, and supersampled rendering of one view.

use glam::{Mat3, Vec3};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use rayon::prelude::*;
use std::f32::consts::TAU;

use crate::data::camera::{focal_from_fov_x, look_at, Camera};
use crate::io::image::{linear_to_srgb, to_u8_round};

use super::geometry::{misses_sphere, occluded, trace, trace_among, Hit};
use super::spec::SynthScene;

/// A dataset split of the nerf_synthetic layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Split {
    Train,
    Val,
    Test,
}

impl Split {
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];

    /// The split's name in file names (`train`, `val`, `test`).
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }

    fn tag(self) -> u64 {
        match self {
            Split::Train => 1,
            Split::Val => 2,
            Split::Test => 3,
        }
    }
}

/// An 8-bit straight-alpha RGBA image, row-major, row 0 at the top.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Rgba8Image {
    pub width: u32,
    pub height: u32,
    /// 4 bytes a pixel: sRGB-encoded R, G, B, then linear coverage A; RGB is 0 where A is 0.
    pub data: Vec<u8>,
}

impl Rgba8Image {
    /// The pixel at column `i`, row `j`.
    pub fn pixel(&self, i: u32, j: u32) -> [u8; 4] {
        let k = 4 * (j as usize * self.width as usize + i as usize);
        [
            self.data[k],
            self.data[k + 1],
            self.data[k + 2],
            self.data[k + 3],
        ]
    }
}

/// SplitMix64's finaliser: a bijective mix, so distinct inputs give distinct seeds.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A seed derived from a chain of values (scene seed, purpose, split, index, ...).
fn derive(parts: &[u64]) -> u64 {
    parts.iter().fold(0x5EED_u64, |h, &p| mix(h ^ mix(p)))
}

const PURPOSE_POSE: u64 = 0x706f7365; // "pose"
const PURPOSE_JITTER: u64 = 0x6a697474; // "jitt"

/// The sample-jitter key of view `index` of `split` for `seed` (see [`SynthScene::render_view`]).
pub fn view_key(seed: u64, split: Split, index: u32) -> u64 {
    derive(&[seed, PURPOSE_JITTER, split.tag(), index as u64])
}

impl SynthScene {
    /// Focal length in pixels of every camera: `0.5·width / tan(0.5·camera_angle_x)`.
    pub fn focal(&self) -> f32 {
        focal_from_fov_x(self.camera.camera_angle_x, self.width)
    }

    /// The cameras of a split, each on the sphere of radius `camera.radius` looking at the
    /// origin with world +z up. Train and val: azimuth uniform in [0, 2π), elevation drawn
    /// uniformly by area between `camera.elevation_deg` (like nerf_synthetic's random
    /// upper-hemisphere views), from a generator seeded per (seed, split, view). Test: a
    /// regular orbit at `camera.test_elevation_deg`, azimuths 2π(k + ½)/n (independent of
    /// the seed, and distinct from the random train views).
    pub fn cameras(&self, split: Split) -> Vec<Camera> {
        let n = match split {
            Split::Train => self.n_train,
            Split::Val => self.n_val,
            Split::Test => self.n_test,
        };
        let focal = self.focal();
        let [lo, hi] = self.camera.elevation_deg.map(f32::to_radians);
        (0..n)
            .map(|k| {
                let (azimuth, elevation) = match split {
                    Split::Test => (
                        TAU * (k as f32 + 0.5) / n as f32,
                        self.camera.test_elevation_deg.to_radians(),
                    ),
                    Split::Train | Split::Val => {
                        let mut rng = Pcg64::seed_from_u64(derive(&[
                            self.seed,
                            PURPOSE_POSE,
                            split.tag(),
                            k as u64,
                        ]));
                        let azimuth = TAU * rng.gen::<f32>();
                        // Uniform by area on a spherical band: sin(elevation) is uniform.
                        let s = lo.sin() + (hi.sin() - lo.sin()) * rng.gen::<f32>();
                        (azimuth, s.clamp(-1.0, 1.0).asin())
                    }
                };
                let eye = self.camera.radius
                    * Vec3::new(
                        elevation.cos() * azimuth.cos(),
                        elevation.cos() * azimuth.sin(),
                        elevation.sin(),
                    );
                Camera::new(
                    look_at(eye, Vec3::ZERO, Vec3::Z),
                    self.width,
                    self.height,
                    focal,
                )
            })
            .collect()
    }

    /// The cameras of the forward-facing rig, in capture order (row by row from the top
    /// left of the grid): centres on the jittered grid across the viewing direction, each
    /// looking at the target moved by a random tilt; `None` for an orbit scene.
    pub fn forward_cameras(&self) -> Option<Vec<Camera>> {
        let rig = self.forward?;
        let focal = self.focal();
        let view = (rig.target - rig.centre).normalize();
        let right = view.cross(Vec3::Z).normalize();
        let up = right.cross(view);
        let dist = (rig.target - rig.centre).length();
        let [gx, gy] = rig.grid;
        let tilt = rig.tilt_deg.to_radians().tan() * dist;
        Some(
            (0..gx * gy)
                .map(|k| {
                    let (i, j) = (k % gx, k / gx);
                    let mut rng =
                        Pcg64::seed_from_u64(derive(&[self.seed, PURPOSE_POSE, 4, k as u64]));
                    let mut jit = |cells: u32, extent: f32| {
                        let cell = extent / cells as f32;
                        rng.gen_range(-rig.jitter..=rig.jitter) * cell
                    };
                    let (jx, jy) = (jit(gx, rig.spread[0]), jit(gy, rig.spread[1]));
                    let fx = (i as f32 + 0.5) / gx as f32 - 0.5;
                    let fy = 0.5 - (j as f32 + 0.5) / gy as f32;
                    let eye = rig.centre
                        + right * (fx * rig.spread[0] + jx)
                        + up * (fy * rig.spread[1] + jy);
                    let look = rig.target
                        + right * rng.gen_range(-tilt..=tilt)
                        + up * rng.gen_range(-tilt..=tilt);
                    Camera::new(look_at(eye, look, Vec3::Z), self.width, self.height, focal)
                })
                .collect(),
        )
    }

    /// Camera depths of the nearest surfaces through the pixel centres of a view, every
    /// `stride`-th pixel in each direction: (min, max), or `None` if nothing is hit. These
    /// stand for the bounds COLMAP's points give an LLFF capture.
    pub fn depth_bounds(&self, camera: &Camera, stride: u32) -> Option<(f32, f32)> {
        let stride = stride.max(1);
        let rows: Vec<u32> = (0..camera.height).step_by(stride as usize).collect();
        let per_row: Vec<Option<(f32, f32)>> = rows
            .par_iter()
            .map(|&j| {
                let mut b: Option<(f32, f32)> = None;
                for i in (0..camera.width).step_by(stride as usize) {
                    let (o, d) = camera.pixel_ray(i, j);
                    if let Some(hit) = self.trace(o, d) {
                        // d has camera-space depth 1: the hit's t is its depth.
                        let z = hit.t;
                        b = Some(b.map_or((z, z), |(lo, hi)| (lo.min(z), hi.max(z))));
                    }
                }
                b
            })
            .collect();
        per_row
            .into_iter()
            .flatten()
            .reduce(|a, b| (a.0.min(b.0), a.1.max(b.1)))
    }

    /// The nearest surface along a ray, or `None` for background.
    pub fn trace(&self, o: Vec3, d: Vec3) -> Option<Hit> {
        if misses_sphere(o, d, self.bound.0, self.bound.1) {
            return None;
        }
        trace(&self.primitives, o, d, 0.0)
    }

    /// Linear outgoing radiance at a hit seen along direction `d`: the sum of the declared
    /// terms only (see [`super::spec::Effect`]), clamped to [0, 1] (display range) so
    /// that averaging samples averages what a pixel can show.
    pub fn shade(&self, hit: &Hit, d: Vec3) -> Vec3 {
        let m = &self.materials[self.primitives[hit.primitive].material];
        let albedo = m.albedo.at(hit.point);
        let e = self.effects;
        let l = &self.light;
        // Seen from inside a surface (not for closed shapes seen from outside), shade the
        // side facing the viewer.
        let n = if hit.normal.dot(d) > 0.0 {
            -hit.normal
        } else {
            hit.normal
        };
        let mut c = Vec3::ZERO;
        if e.ambient {
            c += albedo * l.ambient;
        }
        if e.directional() {
            let ndl = n.dot(l.direction);
            // Offset the shadow ray's origin off the surface so it does not hit it again.
            let lit = ndl > 0.0
                && !(e.shadows
                    && occluded(&self.primitives, hit.point + 1e-4 * n, l.direction, 0.0));
            if lit {
                if e.lambert {
                    c += albedo * l.colour * ndl;
                }
                if e.specular && m.specular > 0.0 {
                    let h = (l.direction - d.normalize()).normalize();
                    c += l.colour * m.specular * n.dot(h).max(0.0).powf(m.shininess);
                }
            }
        }
        c.clamp(Vec3::ZERO, Vec3::ONE)
    }

    /// Renders one view: each pixel is the box-filtered area average of √spp × √spp
    /// stratified jittered samples over its square. Premultiplied linear colour and
    /// coverage are averaged; colour is then divided by coverage (straight alpha) and
    /// sRGB-encoded; RGB is 0 where alpha rounds to 0. The jitter of pixel (i, j) comes
    /// from a generator seeded by (`key`, j, i), so the image depends on `key` but not on
    /// how rayon schedules the rows. `on_row` is called once per finished row (progress).
    pub fn render_view(&self, camera: &Camera, key: u64, on_row: &(dyn Fn() + Sync)) -> Rgba8Image {
        self.render_view_culled(camera, key, on_row, true)
    }

    /// [`Self::render_view`] by brute force: every sample tests every primitive, with no
    /// screen-space culling. Slower; the reference that `render_view` must equal byte for
    /// byte (for tests).
    pub fn render_view_reference(&self, camera: &Camera, key: u64) -> Rgba8Image {
        self.render_view_culled(camera, key, &|| {}, false)
    }

    fn render_view_culled(
        &self,
        camera: &Camera,
        key: u64,
        on_row: &(dyn Fn() + Sync),
        cull: bool,
    ) -> Rgba8Image {
        let (w, h) = (camera.width as usize, camera.height as usize);
        let mut data = vec![0u8; 4 * w * h];
        if w == 0 || h == 0 {
            return Rgba8Image {
                width: camera.width,
                height: camera.height,
                data,
            };
        }
        let boxes = if cull {
            self.screen_boxes(camera)
        } else {
            vec![None; self.primitives.len()]
        };
        let sampler = PixelSampler::new(self, camera, key);
        data.par_chunks_mut(4 * w).enumerate().for_each(|(j, row)| {
            sampler.row(j, row, &boxes);
            on_row();
        });
        Rgba8Image {
            width: camera.width,
            height: camera.height,
            data,
        }
    }

    /// Conservative pixel-space bounds `[u0, u1, v0, v1]` of each primitive in a view: the
    /// box of its bounding box's projected corners (which contains the projection of the
    /// whole box when every corner is in front of the camera), widened by half a pixel
    /// against rounding. `None` (always test it) when a corner is not in front.
    fn screen_boxes(&self, camera: &Camera) -> Vec<Option<[f32; 4]>> {
        const MARGIN: f32 = 0.5;
        self.primitives
            .iter()
            .map(|p| {
                let (lo, hi) = p.shape.aabb();
                let mut b = [
                    f32::INFINITY,
                    f32::NEG_INFINITY,
                    f32::INFINITY,
                    f32::NEG_INFINITY,
                ];
                for k in 0..8 {
                    let corner = Vec3::new(
                        if k & 1 == 0 { lo.x } else { hi.x },
                        if k & 2 == 0 { lo.y } else { hi.y },
                        if k & 4 == 0 { lo.z } else { hi.z },
                    );
                    let (u, v, _) = camera.project(corner)?;
                    b = [b[0].min(u), b[1].max(u), b[2].min(v), b[3].max(v)];
                }
                Some([b[0] - MARGIN, b[1] + MARGIN, b[2] - MARGIN, b[3] + MARGIN])
            })
            .collect()
    }
}

/// What the pixels of one view share: the scene, the camera's origin and rotation, the
/// √spp × √spp strata, and the key the jitter generators are seeded from.
struct PixelSampler<'a> {
    scene: &'a SynthScene,
    camera: &'a Camera,
    key: u64,
    side: u32,
    inv_side: f32,
    inv_spp: f32,
    origin: Vec3,
    rot: Mat3,
}

impl<'a> PixelSampler<'a> {
    fn new(scene: &'a SynthScene, camera: &'a Camera, key: u64) -> Self {
        let side = (scene.spp as f64).sqrt().round() as u32;
        Self {
            scene,
            camera,
            key,
            side,
            inv_side: 1.0 / side as f32,
            inv_spp: 1.0 / (side * side) as f32,
            origin: camera.origin(),
            rot: camera.rotation(),
        }
    }

    /// Fills pixel row `j` (4 bytes a pixel, zeroed: transparent), testing each pixel only
    /// against the primitives whose screen box (`boxes`; `None`: always test) overlaps it.
    fn row(&self, j: usize, row: &mut [u8], boxes: &[Option<[f32; 4]>]) {
        let (v0, v1) = (j as f32, j as f32 + 1.0);
        let row_candidates: Vec<usize> = (0..self.scene.primitives.len())
            .filter(|&k| boxes[k].is_none_or(|b| b[2] <= v1 && b[3] >= v0))
            .collect();
        let mut candidates = Vec::with_capacity(row_candidates.len());
        for (i, px) in row.chunks_exact_mut(4).enumerate() {
            let (u0, u1) = (i as f32, i as f32 + 1.0);
            candidates.clear();
            candidates.extend(
                row_candidates
                    .iter()
                    .copied()
                    .filter(|&k| boxes[k].is_none_or(|b| b[0] <= u1 && b[1] >= u0)),
            );
            if candidates.is_empty() {
                continue; // nothing projects onto this pixel: transparent
            }
            if let Some(rgba) = self.pixel(i, j, &candidates) {
                px.copy_from_slice(&rgba);
            }
        }
    }

    /// Pixel (i, j) traced against `candidates`: straight-alpha sRGB RGBA, or `None` where
    /// alpha rounds to 0 (the pixel stays transparent, RGB 0).
    fn pixel(&self, i: usize, j: usize, candidates: &[usize]) -> Option<[u8; 4]> {
        let scene = self.scene;
        let mut rng = Pcg64::seed_from_u64(derive(&[self.key, j as u64, i as u64]));
        let mut sum = Vec3::ZERO;
        let mut hits = 0u32;
        for sy in 0..self.side {
            for sx in 0..self.side {
                let u = i as f32 + (sx as f32 + rng.gen::<f32>()) * self.inv_side;
                let v = j as f32 + (sy as f32 + rng.gen::<f32>()) * self.inv_side;
                let d = self.rot * self.camera.camera_dir(u, v);
                if misses_sphere(self.origin, d, scene.bound.0, scene.bound.1) {
                    continue;
                }
                if let Some(hit) = trace_among(
                    &scene.primitives,
                    candidates.iter().copied(),
                    self.origin,
                    d,
                    0.0,
                ) {
                    sum += scene.shade(&hit, d);
                    hits += 1;
                }
            }
        }
        let alpha = to_u8_round(hits as f32 * self.inv_spp);
        if alpha == 0 {
            return None;
        }
        // sum/spp is premultiplied; dividing by coverage hits/spp leaves sum/hits.
        let c = sum / hits as f32;
        Some([
            to_u8_round(linear_to_srgb(c.x)),
            to_u8_round(linear_to_srgb(c.y)),
            to_u8_round(linear_to_srgb(c.z)),
            alpha,
        ])
    }
}
