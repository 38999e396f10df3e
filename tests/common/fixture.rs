//! Synthetic datasets in the Blender layout, for the tests (and the ignored lego-sized
//! benchmark of `tests/prep.rs`).
//!
//! [`write_split`] writes `transforms_{split}.json` and `{split}/r_{i}.png`: RGBA 8-bit
//! images of a textured, anti-aliased blob (a few discs, analytic edge coverage) on a
//! transparent background whose stored RGB is [`FixtureSpec::transparent_rgb`] (black, as
//! in most renders), seen by cameras on a ring around the origin. The pictures are not
//! renders of one 3-D scene — prep does not care — but they exercise what the pyramid
//! must get right: silhouettes with partial alpha, fully transparent and opaque areas,
//! and high-frequency texture. Deterministic for a given spec.

use anyhow::Result;
use glam::{Mat4, Vec3};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use std::path::Path;

use msnerf::data::camera::look_at;
use msnerf::io::image::write_png_rgba8;

/// What to generate.
#[derive(Clone, Debug)]
pub struct FixtureSpec {
    pub width: u32,
    pub height: u32,
    pub images: usize,
    pub seed: u64,
    /// Horizontal field of view in radians (lego's by default).
    pub camera_angle_x: f32,
    /// Distance of the cameras from the origin.
    pub distance: f32,
    /// RGB stored in fully transparent pixels.
    pub transparent_rgb: [u8; 3],
}

impl Default for FixtureSpec {
    fn default() -> Self {
        Self {
            width: 16,
            height: 16,
            images: 2,
            seed: 0,
            camera_angle_x: 0.691_111_2,
            distance: 4.0,
            transparent_rgb: [0, 0, 0],
        }
    }
}

/// Camera-to-world of frame `i` of `n`: on a tilted ring of radius `distance`, looking at the
/// origin.
pub fn ring_pose(i: usize, n: usize, distance: f32) -> Mat4 {
    let phi = std::f32::consts::TAU * i as f32 / n.max(1) as f32 + 0.3;
    let elev = 0.35 + 0.25 * (i as f32 * 1.7).sin();
    let eye = distance * Vec3::new(elev.cos() * phi.cos(), elev.cos() * phi.sin(), elev.sin());
    look_at(eye, Vec3::ZERO, Vec3::Z)
}

/// The 8-bit straight RGBA pixels of image `i` (row-major).
pub fn image_rgba(spec: &FixtureSpec, i: usize) -> Vec<u8> {
    let mut rng =
        rand_pcg::Pcg64::seed_from_u64(spec.seed.wrapping_mul(1_000_003).wrapping_add(i as u64));
    let (w, h) = (spec.width as f32, spec.height as f32);
    let s = w.min(h);
    // A few overlapping discs: centre, radius (pixels).
    let discs: Vec<(f32, f32, f32)> = (0..3)
        .map(|_| {
            (
                w * rng.gen_range(0.3..0.7),
                h * rng.gen_range(0.3..0.7),
                s * rng.gen_range(0.12..0.3),
            )
        })
        .collect();
    let c0: [f32; 3] = [
        rng.gen_range(0.0..1.0),
        rng.gen_range(0.0..1.0),
        rng.gen_range(0.0..1.0),
    ];
    let c1: [f32; 3] = [
        rng.gen_range(0.0..1.0),
        rng.gen_range(0.0..1.0),
        rng.gen_range(0.0..1.0),
    ];
    let check = (s / rng.gen_range(6.0..20.0)).max(1.0);
    let noise_seed: u64 = rng.gen();
    let tr = spec.transparent_rgb;
    let mut out = vec![0u8; (spec.width * spec.height * 4) as usize];
    out.par_chunks_mut((spec.width * 4) as usize)
        .enumerate()
        .for_each(|(y, row)| {
            for x in 0..spec.width as usize {
                let (px, py) = (x as f32 + 0.5, y as f32 + 0.5);
                // Signed distance (pixels) to the union of discs → analytic coverage of the
                // pixel.
                let d = discs
                    .iter()
                    .map(|&(cx, cy, r)| ((px - cx).powi(2) + (py - cy).powi(2)).sqrt() - r)
                    .fold(f32::MAX, f32::min);
                let a = (0.5 - d).clamp(0.0, 1.0);
                let p = &mut row[4 * x..4 * x + 4];
                if a == 0.0 {
                    p.copy_from_slice(&[tr[0], tr[1], tr[2], 0]);
                    continue;
                }
                let odd = ((px / check).floor() as i64 + (py / check).floor() as i64) & 1 == 1;
                let base = if odd { c1 } else { c0 };
                // Per-pixel hash noise: texture at the finest scale.
                let hsh = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
                    ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
                    ^ noise_seed;
                let hsh = (hsh ^ (hsh >> 29)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
                let n = ((hsh >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.3;
                for k in 0..3 {
                    p[k] = ((base[k] + n).clamp(0.0, 1.0) * 255.0).round() as u8;
                }
                p[3] = (a * 255.0).round() as u8;
            }
        });
    out
}

/// Writes one split: `<dir>/transforms_{split}.json` and `<dir>/{split}/r_{i}.png`.
pub fn write_split(dir: &Path, split: &str, spec: &FixtureSpec) -> Result<()> {
    let mut frames = Vec::with_capacity(spec.images);
    for i in 0..spec.images {
        let rgba = image_rgba(spec, i);
        write_png_rgba8(
            &dir.join(split).join(format!("r_{i}.png")),
            spec.width,
            spec.height,
            &rgba,
        )?;
        let rows = ring_pose(i, spec.images, spec.distance)
            .transpose()
            .to_cols_array_2d();
        frames.push(serde_json::json!({
            "file_path": format!("./{split}/r_{i}"),
            "rotation": 0.012566370614359171,
            "transform_matrix": rows,
        }));
    }
    let json = serde_json::json!({ "camera_angle_x": spec.camera_angle_x, "frames": frames });
    msnerf::io::write_json(&msnerf::data::blender::transforms_path(dir, split), &json)
}
