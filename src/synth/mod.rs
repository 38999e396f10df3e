//! `synth`: renders a procedural scene into the nerf_synthetic (Blender) layout
//! (docs/conventions.md, "Blender layout").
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
    Albedo, CameraRig, Effect, Effects, ForwardRig, Light, Material, SynthOptions, SynthScene,
    DEFAULT_SPP, MAX_ELEVATION_DEG, MAX_SIZE, MAX_SPP,
};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::data::camera::Camera;
use crate::io::image::write_png_rgba8;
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

impl SynthSummary {
    /// What `scene` wrote under `out`, timed from `start`.
    fn of(
        scene: &SynthScene,
        out: &Path,
        transforms: Vec<PathBuf>,
        image_dirs: Vec<(PathBuf, u32)>,
        info: PathBuf,
        start: Instant,
    ) -> Self {
        Self {
            out_dir: out.to_path_buf(),
            transforms,
            image_dirs,
            info,
            width: scene.width,
            height: scene.height,
            spp: scene.spp,
            seed: scene.seed,
            elapsed: start.elapsed(),
        }
    }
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
    /// LLFF layout only: the factor of the pre-shrunk `images_<factor>/` folder.
    #[serde(skip_serializing_if = "Option::is_none")]
    factor: Option<u32>,
}

impl<'a> SynthInfo<'a> {
    fn of(scene: &'a SynthScene, factor: Option<u32>) -> Self {
        SynthInfo {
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
            factor,
        }
    }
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
pub fn render_dataset(
    scene: &SynthScene,
    out: &Path,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<SynthSummary> {
    if scene.forward.is_some() {
        return render_llff(scene, out, progress);
    }
    let start = Instant::now();
    crate::io::ensure_writable_dir(out, "--out")?;
    std::fs::create_dir_all(out)
        .with_context(|| format!("cannot create output directory {}", out.display()))?;
    for split in Split::ALL {
        let p = transforms_path(out, split);
        if p.exists() {
            std::fs::remove_file(&p)
                .with_context(|| format!("cannot remove old {}", p.display()))?;
        }
    }
    let mut all = Vec::new();
    let mut image_dirs = Vec::new();
    for split in Split::ALL {
        let cameras = scene.cameras(split);
        let dir = out.join(split.name());
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        let mut frames = Vec::with_capacity(cameras.len());
        for (k, cam) in cameras.iter().enumerate() {
            let img =
                scene.render_view(cam, view_key(scene.seed, split, k as u32), &|| progress(1));
            write_png_rgba8(
                &dir.join(format!("r_{k}.png")),
                img.width,
                img.height,
                &img.data,
            )?;
            frames.push(frame(split, k, cam));
        }
        image_dirs.push((dir, cameras.len() as u32));
        all.push((
            split,
            Transforms {
                camera_angle_x: scene.camera.camera_angle_x,
                frames,
            },
        ));
    }
    let info = out.join("synth_info.json");
    write_json(&info, &SynthInfo::of(scene, None))?;
    let mut transforms = Vec::new();
    for (split, t) in &all {
        let p = transforms_path(out, *split);
        write_json(&p, t)?;
        transforms.push(p);
    }
    Ok(SynthSummary::of(
        scene, out, transforms, image_dirs, info, start,
    ))
}

/// The 3×5 + 2 row LLFF stores for a camera with bounds (near, far) (docs/conventions.md,
/// "LLFF captures").
pub fn llff_pose(camera: &Camera, bounds: (f32, f32)) -> crate::data::llff::LlffPose {
    crate::data::llff::LlffPose::from_opengl(
        camera.c2w.as_dmat4(),
        camera.height as f64,
        camera.width as f64,
        camera.focal as f64,
        [bounds.0 as f64, bounds.1 as f64],
    )
}

/// Renders the forward-facing rig into the LLFF layout: `images/NNN.png` (8-bit RGB at
/// width×height, capture order = file-name order), `images_<factor>/NNN.png` (the same
/// images area-averaged by the scene's `factor` in linear light, as the pre-shrunk folders
/// LLFF's tools write), `poses_bounds.npy` (N×17 float64: the camera-to-world in LLFF's
/// [down, right, back] axes with (H, W, focal) of `images/`, then the nearest and farthest
/// surface depth seen through the pixel centres) and `synth_info.json`. Every view must be
/// covered by geometry (a capture has no transparent background). `poses_bounds.npy` is
/// removed first and written last, so an interrupted run leaves no complete-looking capture.
pub fn render_llff(
    scene: &SynthScene,
    out: &Path,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<SynthSummary> {
    let start = Instant::now();
    let cameras = scene
        .forward_cameras()
        .context("render_llff needs a forward-facing rig")?;
    crate::io::ensure_writable_dir(out, "--out")?;
    std::fs::create_dir_all(out)
        .with_context(|| format!("cannot create output directory {}", out.display()))?;
    let pb = crate::data::llff::poses_bounds_path(out);
    if pb.exists() {
        std::fs::remove_file(&pb).with_context(|| format!("cannot remove old {}", pb.display()))?;
    }
    let folders = LlffFolders::create(out, scene.forward.map_or(1, |f| f.factor))?;
    let mut rows = Vec::with_capacity(cameras.len() * 17);
    for (k, cam) in cameras.iter().enumerate() {
        let img = scene.render_view(cam, view_key(scene.seed, Split::Train, k as u32), &|| {
            progress(1)
        });
        check_fills_frame(scene, k, &img)?;
        folders.write(&format!("{k:03}.png"), &img)?;
        let bounds = scene
            .depth_bounds(cam, 1)
            .context("a view sees no geometry")?;
        rows.extend(llff_pose(cam, bounds).to_row());
    }
    let info = out.join("synth_info.json");
    write_json(&info, &SynthInfo::of(scene, Some(folders.factor)))?;
    let table =
        ndarray::Array2::from_shape_vec((cameras.len(), 17), rows).expect("17 values a view");
    crate::io::npy::write_npy(&pb, &table)?;
    let image_dirs = folders.image_dirs(cameras.len() as u32);
    Ok(SynthSummary::of(
        scene,
        out,
        vec![pb],
        image_dirs,
        info,
        start,
    ))
}

/// A capture has no transparent background: every pixel of a view must see geometry.
fn check_fills_frame(scene: &SynthScene, k: usize, img: &Rgba8Image) -> Result<()> {
    let uncovered = img.data.chunks_exact(4).filter(|p| p[3] < 255).count();
    if uncovered > 0 {
        anyhow::bail!(
            "{}: view {k}: {uncovered} pixels see no geometry: \
             a forward-facing capture must fill the frame \
             (extend the backdrop, or narrow synth.forward_facing)",
            scene.source
        );
    }
    Ok(())
}

/// The image folders of the LLFF layout: `images/`, and `images_<factor>/` when the
/// factor is above 1.
struct LlffFolders {
    full: PathBuf,
    small: PathBuf,
    factor: u32,
}

impl LlffFolders {
    fn create(out: &Path, factor: u32) -> Result<Self> {
        let full = out.join("images");
        let small = out.join(format!("images_{factor}"));
        std::fs::create_dir_all(&full)
            .with_context(|| format!("cannot create {}", full.display()))?;
        if factor > 1 {
            std::fs::create_dir_all(&small)
                .with_context(|| format!("cannot create {}", small.display()))?;
        }
        Ok(Self {
            full,
            small,
            factor,
        })
    }

    /// Writes one view as `name` in each folder: 8-bit RGB as rendered, then area-averaged
    /// by the factor.
    fn write(&self, name: &str, img: &Rgba8Image) -> Result<()> {
        let rgb: Vec<u8> = img
            .data
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect();
        crate::io::image::write_png_rgb8(&self.full.join(name), img.width, img.height, &rgb)?;
        if self.factor > 1 {
            let small = crate::data::pyramid::shrink(&as_decoded(img), self.factor);
            let bytes: Vec<u8> = small
                .pixels
                .iter()
                .flat_map(|p| [p[0], p[1], p[2]].map(crate::io::image::to_u8_round))
                .collect();
            crate::io::image::write_png_rgb8(
                &self.small.join(name),
                small.width,
                small.height,
                &bytes,
            )?;
        }
        Ok(())
    }

    /// The folders written, each holding `views` images.
    fn image_dirs(self, views: u32) -> Vec<(PathBuf, u32)> {
        let mut image_dirs = vec![(self.full, views)];
        if self.factor > 1 {
            image_dirs.push((self.small, views));
        }
        image_dirs
    }
}

/// A rendered view as a decoded 8-bit file reads, so that it shrinks as a loaded image would.
fn as_decoded(img: &Rgba8Image) -> crate::io::image::RgbaImage {
    crate::io::image::RgbaImage {
        width: img.width,
        height: img.height,
        pixels: img
            .data
            .chunks_exact(4)
            .map(|p| [p[0], p[1], p[2], p[3]].map(|v| v as f32 / 255.0))
            .collect(),
        bit_depth: 8,
        had_alpha: false,
    }
}
