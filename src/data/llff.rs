//! LLFF forward-facing captures (the layout COLMAP-based tools write;
//! docs/conventions.md, "LLFF captures").
//!
//! `<dir>/poses_bounds.npy` is N×17 (float64 or float32): per image a 3×5 matrix, row-major,
//! `[R | t | hwf]` whose last column is (height, width, focal) of the original images, then
//! the near and far depth bounds of the scene points seen from that camera. Images are the
//! files of `<dir>/images/` (PNG or JPEG) sorted by name, one per pose; a pre-shrunk folder
//! `<dir>/images_<factor>/` is used when present, otherwise `images/` is area-averaged by
//! `factor` at load time.
//!
//! What is done to the poses, in the order the references do it (nerf-pytorch
//! `load_llff_data`, Mip-NeRF's LLFF loader), each step in [`process_poses`]:
//! 1. axis order: LLFF stores the rotation columns as [down, right, back]; they become
//!    [right, up, back] (OpenGL, our camera convention) by `[c1, −c0, c2]`;
//! 2. rescale (`bd_factor` 0.75): translations and bounds × sc, sc = 1/(0.75·min bound), so
//!    the nearest scene point is at depth 1.33, beyond the NDC near plane at 1;
//! 3. recentre: every pose is left-multiplied by the inverse of the average pose (mean
//!    centre; z = normalised sum of z axes; x = normalise(Σ y × z); y = z × x), so the world
//!    frame is the average camera, looking down −z;
//! 4. split (`llffhold` 8): images 0, 8, 16, … are the test split, the rest train; there
//!    is no separate validation set in LLFF, so `val` is the test split (as the
//!    references validate on it).
//!
//! Forward-facing scenes are rendered in NDC ([`crate::data::camera::NdcProjection`], near plane
//! 1): rays t ∈ [0, 1]. Without NDC, rays span [0.9·min bound, max bound] (nerf-pytorch).
//! Sizes not divisible by 2^(levels−1) are cropped at the right and bottom (real captures
//! rarely are: fern's `images_8` is 504×378); the principal point stays where it was.

use anyhow::{bail, Context, Result};
use glam::{DMat4, DVec3, Mat4};
use std::path::{Path, PathBuf};

use super::blender::{check_rigid, DatasetSplit, Frame};
use crate::data::camera::NdcProjection;
use crate::io::npy::{read_npy_header, read_rows};

/// How a capture is read; the defaults are the references'.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct LlffOptions {
    /// Downsampling factor of the images used (4 in Mip-NeRF's config, 8 in nerf-pytorch's).
    pub factor: u32,
    /// Every `hold`-th image is held out for testing.
    pub hold: usize,
    /// The nearest bound is rescaled to 1/bd_factor.
    pub bd_factor: f64,
    /// Rays in NDC (forward-facing scenes).
    pub ndc: bool,
}

impl Default for LlffOptions {
    fn default() -> Self {
        Self {
            factor: 4,
            hold: 8,
            bd_factor: 0.75,
            ndc: true,
        }
    }
}

/// `<dir>/poses_bounds.npy`.
pub fn poses_bounds_path(dir: &Path) -> PathBuf {
    dir.join("poses_bounds.npy")
}

/// One row of `poses_bounds.npy`, as stored: the 3×5 `[R | t | hwf]` (LLFF axes) and bounds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LlffPose {
    pub matrix: [[f64; 5]; 3],
    pub bounds: [f64; 2],
}

impl LlffPose {
    /// The row of 17 values `poses_bounds.npy` holds.
    pub fn to_row(&self) -> [f64; 17] {
        let mut r = [0.0; 17];
        for i in 0..3 {
            r[5 * i..5 * i + 5].copy_from_slice(&self.matrix[i]);
        }
        r[15] = self.bounds[0];
        r[16] = self.bounds[1];
        r
    }

    /// A camera-to-world in OpenGL axes (+x right, +y up, +z back) as LLFF stores it:
    /// rotation columns [down, right, back] = [−y, x, z], with its hwf column.
    pub fn from_opengl(c2w: DMat4, height: f64, width: f64, focal: f64, bounds: [f64; 2]) -> Self {
        let (x, y, z, t) = (
            c2w.x_axis.truncate(),
            c2w.y_axis.truncate(),
            c2w.z_axis.truncate(),
            c2w.w_axis.truncate(),
        );
        let cols = [-y, x, z, t, DVec3::new(height, width, focal)];
        let matrix = [0, 1, 2].map(|r| cols.map(|c| c[r]));
        Self { matrix, bounds }
    }
}

/// Reads `poses_bounds.npy`: N rows of 17 finite numbers. Errors name the file and what is wrong.
pub fn read_poses_bounds(path: &Path) -> Result<Vec<LlffPose>> {
    if !path.is_file() {
        bail!(
            "{}: no such file (an LLFF capture holds poses_bounds.npy and images/)",
            path.display()
        );
    }
    let h = read_npy_header(path)?;
    if h.shape.len() != 2 || h.shape[1] != 17 {
        bail!(
            "{}: shape {:?}: expected [N, 17] \
             (per image a 3×5 pose [R | t | hwf], row-major, then the near and far bounds)",
            path.display(),
            h.shape
        );
    }
    let n = h.shape[0];
    if n == 0 {
        bail!("{}: no poses (shape [0, 17])", path.display());
    }
    let values: Vec<f64> = match h.dtype.as_str() {
        "float64" => read_rows::<f64>(path, 17, 0, n)?,
        "float32" => read_rows::<f32>(path, 17, 0, n)?
            .into_iter()
            .map(f64::from)
            .collect(),
        other => bail!(
            "{}: dtype {other}: expected float64 (or float32)",
            path.display()
        ),
    };
    let mut poses = Vec::with_capacity(n);
    for (i, row) in values.chunks_exact(17).enumerate() {
        if let Some(k) = row.iter().position(|v| !v.is_finite()) {
            bail!(
                "{}: row {i}, column {k} is {}: expected a finite number",
                path.display(),
                row[k]
            );
        }
        let matrix = [0, 1, 2].map(|r| [0, 1, 2, 3, 4].map(|c| row[5 * r + c]));
        let bounds = [row[15], row[16]];
        if !(bounds[0] > 0.0 && bounds[1] > bounds[0]) {
            bail!(
                "{}: row {i}: bounds (columns 15, 16) = {:?}: expected 0 < near < far",
                path.display(),
                bounds
            );
        }
        let [hh, ww, f] = [matrix[0][4], matrix[1][4], matrix[2][4]];
        if !(hh >= 1.0 && ww >= 1.0 && f > 0.0) {
            bail!(
                "{}: row {i}: hwf (column 4 of the 3×5 pose) = [{hh}, {ww}, {f}]: \
                 expected height, width >= 1 and focal > 0",
                path.display()
            );
        }
        let mut m4 = [[0.0; 4]; 4];
        for r in 0..3 {
            m4[r][..3].copy_from_slice(&matrix[r][..3]);
            m4[r][3] = matrix[r][3];
        }
        m4[3][3] = 1.0;
        check_rigid(&m4).map_err(|e| {
            anyhow::anyhow!(
                "{}: row {i}: the pose is not a rigid camera-to-world transform: {e}",
                path.display()
            )
        })?;
        poses.push(LlffPose { matrix, bounds });
    }
    Ok(poses)
}

/// The poses after the documented processing: OpenGL camera-to-world matrices in the
/// recentred, rescaled world, the rescaled bounds, and what was applied.
#[derive(Clone, Debug)]
pub struct ProcessedPoses {
    pub c2w: Vec<DMat4>,
    pub bounds: Vec<[f64; 2]>,
    /// The rescaling factor sc = 1/(bd_factor·min bound).
    pub scale: f64,
    /// The average pose (in the rescaled frame) whose inverse recentres the poses.
    pub average: DMat4,
}

/// Axis reorder → rescale → recentre (module docs, steps 1–3).
pub fn process_poses(poses: &[LlffPose], bd_factor: f64) -> ProcessedPoses {
    // 1. [down, right, back] → [right, up, back].
    let mut c2w: Vec<DMat4> = poses
        .iter()
        .map(|p| {
            let col = |c: usize| DVec3::new(p.matrix[0][c], p.matrix[1][c], p.matrix[2][c]);
            DMat4::from_cols(
                col(1).extend(0.0),
                (-col(0)).extend(0.0),
                col(2).extend(0.0),
                col(3).extend(1.0),
            )
        })
        .collect();
    // 2. Rescale translations and bounds.
    let min_bound = poses
        .iter()
        .map(|p| p.bounds[0])
        .fold(f64::INFINITY, f64::min);
    let scale = 1.0 / (bd_factor * min_bound);
    for m in &mut c2w {
        m.w_axis = (m.w_axis.truncate() * scale).extend(1.0);
    }
    let bounds: Vec<[f64; 2]> = poses
        .iter()
        .map(|p| [p.bounds[0] * scale, p.bounds[1] * scale])
        .collect();
    // 3. Recentre on the average pose.
    let average = average_pose(&c2w);
    let inv = average.inverse();
    for m in &mut c2w {
        *m = inv * *m;
    }
    ProcessedPoses {
        c2w,
        bounds,
        scale,
        average,
    }
}

/// The references' average pose: mean centre; z = normalise(Σ z axes); x = normalise(Σ y × z);
/// y = z × x.
pub fn average_pose(c2w: &[DMat4]) -> DMat4 {
    let n = c2w.len() as f64;
    let centre = c2w.iter().map(|m| m.w_axis.truncate()).sum::<DVec3>() / n;
    let z = c2w
        .iter()
        .map(|m| m.z_axis.truncate())
        .sum::<DVec3>()
        .normalize();
    let up = c2w.iter().map(|m| m.y_axis.truncate()).sum::<DVec3>();
    let x = up.cross(z).normalize();
    let y = z.cross(x);
    DMat4::from_cols(
        x.extend(0.0),
        y.extend(0.0),
        z.extend(0.0),
        centre.extend(1.0),
    )
}

/// Image files of a folder (png, jpg, jpeg; any case), sorted by name.
fn list_images(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot list {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                    ["png", "jpg", "jpeg"].contains(&e.to_ascii_lowercase().as_str())
                })
        })
        .collect();
    files.sort();
    Ok(files)
}

/// Opens a capture as its `train`, `val` (= test) and `test` splits, validated: the poses,
/// the image count against them, every image's size (headers only). Nothing is decoded.
/// `levels` is the number of pyramid levels the splits are meant for: sizes are cropped to
/// multiples of 2^(levels−1) (as [`DatasetSplit::open_blender`] requires them to be).
pub fn open(dir: &Path, opts: &LlffOptions, levels: u32) -> Result<Vec<DatasetSplit>> {
    if !dir.is_dir() {
        bail!(
            "{}: dataset directory not found (an LLFF capture: poses_bounds.npy and images/)",
            dir.display()
        );
    }
    if opts.factor == 0 || opts.hold == 0 {
        bail!(
            "LLFF factor and hold must be at least 1 (got factor {}, hold {})",
            opts.factor,
            opts.hold
        );
    }
    let pb = poses_bounds_path(dir);
    let poses = read_poses_bounds(&pb)?;
    let images = CaptureImages::find(dir, opts.factor)?;
    if images.files.len() != poses.len() {
        bail!(
            "{}: {} images (png/jpg) but {} has {} poses: \
             expected one image per pose, in file-name order",
            images.dir.display(),
            images.files.len(),
            pb.display(),
            poses.len()
        );
    }
    let source_size = images.common_size()?;
    let shrink = images.shrink;
    let (w_used, h_used) = (source_size.0 / shrink, source_size.1 / shrink);
    let focal = images.focal(&poses[0].matrix, (w_used, h_used))?;
    // Crop to whole pixels at every pyramid level.
    let k = crate::data::pyramid::factor(levels.max(1) - 1);
    let (width, height) = (w_used - w_used % k, h_used - h_used % k);
    super::blender::check_size(&images.files[0], width.max(1), height.max(1), levels)?;

    let processed = process_poses(&poses, opts.bd_factor);
    let ndc = opts
        .ndc
        .then(|| NdcProjection::new(w_used as f64, h_used as f64, focal, 1.0));
    let frames = capture_frames(dir, &images.files, &processed);
    let fov_x = 2.0 * (0.5 * w_used as f64 / focal).atan();
    let template = DatasetSplit {
        dir: dir.to_path_buf(),
        split: String::new(),
        transforms_path: pb,
        camera_angle_x: fov_x as f32,
        width,
        height,
        focal: focal as f32,
        cx: 0.5 * w_used as f32,
        cy: 0.5 * h_used as f32,
        shrink,
        source_size,
        ndc,
        bounds: Some(ray_bounds(&processed, opts.ndc)),
        frames: Vec::new(),
    };
    hold_out(&template, &frames, opts.hold)
}

/// The image files a capture is read from, and the factor they are shrunk by at load.
struct CaptureImages {
    dir: PathBuf,
    /// Sorted by name: the order of the poses.
    files: Vec<PathBuf>,
    /// 1 when the pre-shrunk folder is used.
    shrink: u32,
}

impl CaptureImages {
    /// The images: the pre-shrunk folder if there is one, else images/ shrunk at load.
    fn find(dir: &Path, factor: u32) -> Result<Self> {
        let shrunk_dir = dir.join(format!("images_{factor}"));
        let full_dir = dir.join("images");
        let (image_dir, shrink) = if factor > 1 && shrunk_dir.is_dir() {
            (shrunk_dir, 1)
        } else if full_dir.is_dir() {
            (full_dir, factor)
        } else if factor > 1 {
            bail!(
                "{}: neither images_{}/ nor images/ found (an LLFF capture holds its images \
                 in images/, optionally pre-shrunk copies in images_N/)",
                dir.display(),
                factor
            );
        } else {
            bail!(
                "{}: images/ not found (an LLFF capture holds its images in images/)",
                dir.display()
            );
        };
        let files = list_images(&image_dir)?;
        Ok(Self {
            dir: image_dir,
            files,
            shrink,
        })
    }

    /// The size every image has (from the headers), before shrinking.
    fn common_size(&self) -> Result<(u32, u32)> {
        let (files, image_dir) = (&self.files, &self.dir);
        let mut size: Option<(u32, u32)> = None;
        for (i, f) in files.iter().enumerate() {
            let wh = image::image_dimensions(f).with_context(|| {
                format!(
                    "{}: truncated or corrupt image (image {i} of {})",
                    f.display(),
                    image_dir.display()
                )
            })?;
            match size {
                None => size = Some(wh),
                Some(s) if s != wh => bail!(
                    "{}: image is {}×{} but {} is {}×{}: \
                     all images of a capture must have the same size",
                    f.display(),
                    wh.0,
                    wh.1,
                    files[0].display(),
                    s.0,
                    s.1
                ),
                _ => {}
            }
        }
        Ok(size.expect("at least one image"))
    }

    /// The focal of the images used (`w_used`×`h_used`) from the first pose's hwf, whose
    /// aspect ratio must be theirs.
    fn focal(&self, hwf: &[[f64; 5]; 3], (w_used, h_used): (u32, u32)) -> Result<f64> {
        // hwf's focal is of the original images (hwf's height), scaled by how much smaller
        // the images used are.
        let focal = hwf[2][4] * h_used as f64 / hwf[0][4];
        if (hwf[1][4] * h_used as f64 / hwf[0][4] - w_used as f64).abs()
            > 0.02 * w_used as f64 + 1.0
        {
            bail!(
                "{}: images are {}×{} (after shrinking by {}) but hwf says {}×{}: \
                 not the same aspect ratio (wrong images folder?)",
                self.dir.display(),
                w_used,
                h_used,
                self.shrink,
                hwf[1][4],
                hwf[0][4]
            );
        }
        Ok(focal)
    }
}

/// Ray bounds: (0, 1) in NDC, else [0.9·min bound, max bound] of the processed poses.
fn ray_bounds(processed: &ProcessedPoses, ndc: bool) -> (f32, f32) {
    if ndc {
        (0.0, 1.0)
    } else {
        let near = processed
            .bounds
            .iter()
            .map(|b| b[0])
            .fold(f64::INFINITY, f64::min)
            * 0.9;
        let far = processed.bounds.iter().map(|b| b[1]).fold(0.0, f64::max);
        (near as f32, far as f32)
    }
}

/// One frame per image file, in capture order, with its processed pose.
fn capture_frames(dir: &Path, files: &[PathBuf], processed: &ProcessedPoses) -> Vec<Frame> {
    files
        .iter()
        .enumerate()
        .map(|(i, f)| Frame {
            index: i,
            file_path: f.strip_prefix(dir).unwrap_or(f).display().to_string(),
            name: f
                .file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or("image")
                .to_string(),
            image_path: f.clone(),
            c2w: Mat4::from_cols_array(&processed.c2w[i].to_cols_array().map(|v| v as f32)),
        })
        .collect()
}

/// The `train`, `val` (= test) and `test` splits of `frames`: every `hold`-th frame is
/// held out for testing. `template` gives everything but the split name and the frames.
fn hold_out(template: &DatasetSplit, frames: &[Frame], hold: usize) -> Result<Vec<DatasetSplit>> {
    let split = |name: &str, keep: &dyn Fn(usize) -> bool| DatasetSplit {
        split: name.to_string(),
        frames: frames.iter().filter(|f| keep(f.index)).cloned().collect(),
        ..template.clone()
    };
    let test = split("test", &|i| i % hold == 0);
    let train = split("train", &|i| i % hold != 0);
    if train.frames.is_empty() {
        bail!(
            "{}: {} images leave none for training with every {hold}th held out",
            template.transforms_path.display(),
            frames.len()
        );
    }
    let val = DatasetSplit {
        split: "val".into(),
        ..test.clone()
    };
    Ok(vec![train, val, test])
}
