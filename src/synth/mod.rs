//! `synth`: renders a procedural scene into the nerf_synthetic (Blender) layout
//! (REFERENCE.md §1).
//!
//! Output, in one directory: `transforms_{train,val,test}.json` (`camera_angle_x` in
//! radians; `frames` of `file_path` "./train/r_0" without extension, `rotation` 0, and
//! the 4×4 camera-to-world `transform_matrix`, OpenGL axes, rows as arrays), the
//! straight-alpha RGBA 8-bit PNGs `train/r_0.png` ..., transparent where there is no
//! geometry (alpha 0 and RGB 0, as Blender exports), and `synth_info.json` recording the
//! settings used.
//!
//! Pixels are true area averages (box filter, stratified jittered supersampling, linear
//! premultiplied colour averaged with coverage), so box-downsampling the images gives
//! anti-aliased ground truth at 1/2, 1/4, 1/8. Output is a function of the seed alone:
//! jitter is seeded per (view, row), never per thread.
//!
//! The scene is the `[synth]` table of a scene config ([`SynthScene`]); it declares the
//! shading terms ([`Effect`]) and nothing else is simulated.

mod geometry;
mod render;
mod spec;

pub use geometry::{Hit, Primitive, Shape};
pub use render::{view_key, Rgba8Image, Split};
pub use spec::{
    Albedo, CameraRig, Effect, Effects, Light, Material, SynthOptions, SynthScene, DEFAULT_SPP, MAX_ELEVATION_DEG,
    MAX_SIZE, MAX_SPP,
};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::camera::Camera;
use crate::image_io::write_png_rgba8;
use crate::io::write_json;

/// One frame of a `transforms_*.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    /// "./<split>/r_<k>", no extension.
    pub file_path: String,
    /// Unused by loaders; 0.
    pub rotation: f32,
    /// Camera-to-world, OpenGL axes, row-major (each inner array is a row).
    pub transform_matrix: [[f32; 4]; 4],
}

/// The contents of a `transforms_*.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Transforms {
    /// Horizontal field of view in radians.
    pub camera_angle_x: f32,
    pub frames: Vec<Frame>,
}

/// What a dataset render wrote.
#[derive(Clone, Debug)]
pub struct SynthSummary {
    pub out_dir: PathBuf,
    /// The three `transforms_*.json`, in train, val, test order.
    pub transforms: Vec<PathBuf>,
    /// Each split's image directory and its number of images.
    pub image_dirs: Vec<(PathBuf, u32)>,
    /// `synth_info.json`.
    pub info: PathBuf,
    pub width: u32,
    pub height: u32,
    pub spp: u32,
    pub seed: u64,
    pub elapsed: Duration,
}

/// `synth_info.json`: the settings a dataset was rendered with.
#[derive(Serialize)]
struct SynthInfo<'a> {
    scene: &'a str,
    source: &'a str,
    width: u32,
    height: u32,
    n_train: u32,
    n_val: u32,
    n_test: u32,
    seed: u64,
    spp: u32,
    effects: Vec<Effect>,
    camera_angle_x: f32,
    focal: f32,
    radius: f32,
}

/// The frame of a camera as written to the transforms file.
pub fn frame(split: Split, index: usize, camera: &Camera) -> Frame {
    let m = camera.c2w;
    Frame {
        file_path: format!("./{}/r_{index}", split.name()),
        rotation: 0.0,
        transform_matrix: [0, 1, 2, 3].map(|r| m.row(r).to_array()),
    }
}

/// The path of a split's transforms file in `out`.
pub fn transforms_path(out: &Path, split: Split) -> PathBuf {
    out.join(format!("transforms_{}.json", split.name()))
}

/// Renders every view of every split of `scene` into `out` (created if needed).
/// `progress` is called with 1 for each pixel row finished, out of
/// [`SynthScene::total_rows`], from rayon's threads.
///
/// Each file is written atomically. Old transforms files in `out` are removed first and
/// the new ones are written after all images, so an interrupted run never leaves a
/// complete-looking dataset that mixes old and new images.
pub fn render_dataset(scene: &SynthScene, out: &Path, progress: &(dyn Fn(u64) + Sync)) -> Result<SynthSummary> {
    let start = Instant::now();
    std::fs::create_dir_all(out).with_context(|| format!("cannot create output directory {}", out.display()))?;
    for split in Split::ALL {
        let p = transforms_path(out, split);
        if p.exists() {
            std::fs::remove_file(&p).with_context(|| format!("cannot remove old {}", p.display()))?;
        }
    }
    let mut all = Vec::new();
    let mut image_dirs = Vec::new();
    for split in Split::ALL {
        let cameras = scene.cameras(split);
        let dir = out.join(split.name());
        std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let mut frames = Vec::with_capacity(cameras.len());
        for (k, cam) in cameras.iter().enumerate() {
            let img = scene.render_view(cam, view_key(scene.seed, split, k as u32), &|| progress(1));
            write_png_rgba8(&dir.join(format!("r_{k}.png")), img.width, img.height, &img.data)?;
            frames.push(frame(split, k, cam));
        }
        image_dirs.push((dir, cameras.len() as u32));
        all.push((split, Transforms { camera_angle_x: scene.camera.camera_angle_x, frames }));
    }
    let info = out.join("synth_info.json");
    write_json(
        &info,
        &SynthInfo {
            scene: &scene.name,
            source: &scene.source,
            width: scene.width,
            height: scene.height,
            n_train: scene.n_train,
            n_val: scene.n_val,
            n_test: scene.n_test,
            seed: scene.seed,
            spp: scene.spp,
            effects: scene.effects.list(),
            camera_angle_x: scene.camera.camera_angle_x,
            focal: scene.focal(),
            radius: scene.camera.radius,
        },
    )?;
    let mut transforms = Vec::new();
    for (split, t) in &all {
        let p = transforms_path(out, *split);
        write_json(&p, t)?;
        transforms.push(p);
    }
    Ok(SynthSummary {
        out_dir: out.to_path_buf(),
        transforms,
        image_dirs,
        info,
        width: scene.width,
        height: scene.height,
        spp: scene.spp,
        seed: scene.seed,
        elapsed: start.elapsed(),
    })
}
