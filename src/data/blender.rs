//! One split of a Blender-format (nerf_synthetic) dataset (docs/conventions.md,
//! "Blender layout").
//!
//! `<dir>/transforms_{split}.json` holds `camera_angle_x` (horizontal field of view, radians)
//! and `frames[]`, each with `file_path` (relative to `<dir>`, without extension: `.png` is
//! appended) and `transform_matrix` (4×4 camera-to-world, row-major, OpenGL axes: +x right,
//! +y up, the camera looks down −z). Other keys (`rotation`, …) are ignored.
//!
//! [`DatasetSplit::open_blender`] validates everything that can be checked without decoding pixels
//! (the JSON, every pose, that every image exists, its size from the PNG header), so a bad
//! dataset is refused before anything is written. Pixels are decoded one image at a time by
//! [`DatasetSplit::load_image`], so a split of 100 images at 800×800 is never in memory
//! at once. Every error is one message naming the file and the field or frame.

use anyhow::{bail, Context, Result};
use glam::Mat4;
use serde_json::Value;
use std::path::{Path, PathBuf};

use crate::data::camera::{focal_from_fov_x, Camera};
use crate::io::image::{read_png, RgbaImage};

/// Tolerance on |RᵀR − I| for a pose's rotation block.
pub const ROTATION_TOLERANCE: f64 = 1e-3;
/// Tolerance on the last row of a pose being exactly (0, 0, 0, 1).
const LAST_ROW_TOLERANCE: f64 = 1e-6;

/// One frame of a split.
#[derive(Clone, Debug)]
pub struct Frame {
    /// Position in the split's `frames[]`.
    pub index: usize,
    /// `file_path` as written in the JSON (`./train/r_0`).
    pub file_path: String,
    /// File stem of the image (`r_0`), unique within the split.
    pub name: String,
    /// The PNG on disk.
    pub image_path: PathBuf,
    /// Camera-to-world rigid transform, OpenGL axes.
    pub c2w: Mat4,
}

impl Frame {
    /// The pose as a row-major 4×4 (the JSON's layout, and the manifest's).
    pub fn c2w_rows(&self) -> [[f32; 4]; 4] {
        self.c2w.transpose().to_cols_array_2d()
    }
}

/// A validated split: the shared intrinsics and the frames, images not yet decoded.
/// Blender datasets ([`DatasetSplit::open_blender`]) and LLFF captures ([`super::llff`]) both
/// open into this; `prep` works from it alone.
#[derive(Clone, Debug)]
pub struct DatasetSplit {
    /// Dataset directory (holds `transforms_{split}.json`, or `poses_bounds.npy`).
    pub dir: PathBuf,
    /// Split name (`train`, `val`, `test`).
    pub split: String,
    /// The file the poses come from (`transforms_{split}.json` or `poses_bounds.npy`),
    /// named in messages.
    pub transforms_path: PathBuf,
    /// Horizontal field of view in radians.
    pub camera_angle_x: f32,
    /// Size shared by every image of the split, in pixels (after `shrink` and cropping).
    pub width: u32,
    pub height: u32,
    /// Full-resolution focal length in pixels, `0.5·W / tan(0.5·camera_angle_x)`.
    pub focal: f32,
    /// Principal point in pixels (W/2, H/2 of the uncropped image).
    pub cx: f32,
    pub cy: f32,
    /// Decoded images are area-averaged over `shrink`×`shrink` blocks (1: used as they
    /// are), then cropped to `width`×`height` from the top-left corner.
    pub shrink: u32,
    /// Size of the decoded images, before `shrink` and cropping.
    pub source_size: (u32, u32),
    /// Rays go through this NDC projection (forward-facing scenes); `None`: world rays.
    pub ndc: Option<crate::data::camera::NdcProjection>,
    /// Ray bounds the dataset prescribes (LLFF: (0, 1) in NDC, or from the depth bounds),
    /// overriding the scene config's; `None`: the scene config's near and far.
    pub bounds: Option<(f32, f32)>,
    pub frames: Vec<Frame>,
}

/// `<dir>/transforms_{split}.json`.
pub fn transforms_path(dir: &Path, split: &str) -> PathBuf {
    dir.join(format!("transforms_{split}.json"))
}

impl DatasetSplit {
    /// Reads and validates `transforms_{split}.json` and the image headers.
    ///
    /// `levels` is the number of pyramid levels the split is meant for: width and height
    /// must be divisible by 2^(levels−1), so that every level has whole pixels, each the
    /// exact average of a 2^j×2^j block, aligned with full resolution. Images that are not
    /// are refused rather than cropped (cropping would silently move the principal point).
    pub fn open_blender(dir: &Path, split: &str, levels: u32) -> Result<Self> {
        let path = transforms_path(dir, split);
        let p = path.display();
        if !path.is_file() {
            bail!(
                "{p}: no such file (expected the transforms of split '{split}' \
                 of a Blender-format dataset in {})",
                dir.display()
            );
        }
        let root = read_json(&path)?;
        let obj = root
            .as_object()
            .with_context(|| format!("{p}: expected a JSON object at the top level"))?;

        let fov = camera_angle_x(obj, &path)?;
        let frames = frame_values(obj, &path)?
            .iter()
            .enumerate()
            .map(|(i, fv)| parse_frame(dir, &path, i, fv))
            .collect::<Result<Vec<_>>>()?;
        check_unique_names(&frames, &path)?;
        let (width, height) = common_image_size(&frames, &path)?;
        check_size(&frames[0].image_path, width, height, levels)?;

        let camera_angle_x = fov as f32;
        Ok(Self {
            dir: dir.to_path_buf(),
            split: split.to_string(),
            transforms_path: path,
            camera_angle_x,
            width,
            height,
            focal: focal_from_fov_x(camera_angle_x, width),
            cx: 0.5 * width as f32,
            cy: 0.5 * height as f32,
            shrink: 1,
            source_size: (width, height),
            ndc: None,
            bounds: None,
            frames,
        })
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// The full-resolution camera of frame `i`.
    pub fn camera(&self, i: usize) -> Camera {
        Camera {
            cx: self.cx,
            cy: self.cy,
            ..Camera::new(self.frames[i].c2w, self.width, self.height, self.focal)
        }
    }

    /// Decodes frame `i` as straight RGBA in [0, 1] (sRGB-encoded colour), shrunk and
    /// cropped to the split's size. Gray, RGB without alpha and 16-bit PNGs (and JPEGs)
    /// are normalised by [`read_png`] (alpha 1 when absent).
    pub fn load_image(&self, i: usize) -> Result<RgbaImage> {
        let f = &self.frames[i];
        let img = read_png(&f.image_path).with_context(|| {
            format!("frames[{}] of {}", f.index, self.transforms_path.display())
        })?;
        if (img.width, img.height) != self.source_size {
            bail!(
                "{}: decoded as {}×{}, expected {}×{} like the rest of the split \
                 (frames[{}] of {})",
                f.image_path.display(),
                img.width,
                img.height,
                self.source_size.0,
                self.source_size.1,
                f.index,
                self.transforms_path.display()
            );
        }
        let img = if self.shrink > 1 {
            crate::data::pyramid::shrink(&img, self.shrink)
        } else {
            img
        };
        Ok(crate::data::pyramid::crop(img, self.width, self.height))
    }
}

/// Reads a transforms file as JSON.
fn read_json(path: &Path) -> Result<Value> {
    let p = path.display();
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {p}"))?;
    // Python's json.dump writes NaN / Infinity, which JSON (and serde_json) rejects.
    // Read them as null so the error below can say which matrix entry is non-finite.
    serde_json::from_str(&nonfinite_to_null(&text)).with_context(|| format!("{p}: malformed JSON"))
}

/// The transforms' `camera_angle_x`: a horizontal field of view in (0, π).
fn camera_angle_x(obj: &serde_json::Map<String, Value>, path: &Path) -> Result<f64> {
    let p = path.display();
    let fov = match obj.get("camera_angle_x") {
        None => {
            bail!("{p}: field camera_angle_x is missing (the horizontal field of view in radians)")
        }
        Some(v) => v
            .as_f64()
            .with_context(|| format!("{p}: field camera_angle_x = {v}: expected a number"))?,
    };
    if !(fov > 0.0 && fov < std::f64::consts::PI) {
        bail!(
            "{p}: field camera_angle_x = {fov}: expected a horizontal field of view in radians, \
             0 < camera_angle_x < π"
        );
    }
    Ok(fov)
}

/// The transforms' `frames`: a non-empty array.
fn frame_values<'a>(obj: &'a serde_json::Map<String, Value>, path: &Path) -> Result<&'a [Value]> {
    let p = path.display();
    let frames_v = match obj.get("frames") {
        None => bail!("{p}: field frames is missing"),
        Some(Value::Array(a)) => a,
        Some(_) => bail!("{p}: field frames: expected an array of frames"),
    };
    if frames_v.is_empty() {
        bail!("{p}: field frames is empty: a split needs at least one image");
    }
    Ok(frames_v)
}

/// Unique names: the level images are written as images/d{j}/<name>.png.
fn check_unique_names(frames: &[Frame], path: &Path) -> Result<()> {
    let p = path.display();
    let mut names: Vec<(&str, usize)> = frames.iter().map(|f| (f.name.as_str(), f.index)).collect();
    names.sort();
    for w in names.windows(2) {
        if w[0].0 == w[1].0 {
            bail!(
                "{p}: frames[{}] and frames[{}] have the same image name '{}': \
                 names must be unique within a split",
                w[0].1,
                w[1].1,
                w[0].0
            );
        }
    }
    Ok(())
}

/// The size every image of the split has. From the PNG headers only (cheap); pixels are
/// decoded later, one at a time.
fn common_image_size(frames: &[Frame], path: &Path) -> Result<(u32, u32)> {
    let p = path.display();
    let mut size: Option<(u32, u32)> = None;
    for f in frames {
        let (w, h) = image::image_dimensions(&f.image_path).with_context(|| {
            format!(
                "{}: truncated or corrupt image (frames[{}] of {p})",
                f.image_path.display(),
                f.index
            )
        })?;
        match size {
            None => size = Some((w, h)),
            Some((w0, h0)) if (w, h) != (w0, h0) => bail!(
                "{}: image is {w}×{h} but {} (frames[0]) is {w0}×{h0}: \
                 all images of a split must have the same size (frames[{}] of {p})",
                f.image_path.display(),
                frames[0].image_path.display(),
                f.index
            ),
            _ => {}
        }
    }
    Ok(size.expect("frames is not empty"))
}

/// Checks that a size fits the pyramid (divisible by 2^(levels−1)) and the uint16 pixel tables.
pub(crate) fn check_size(image: &Path, width: u32, height: u32, levels: u32) -> Result<()> {
    if !(1..=crate::data::pyramid::MAX_LEVELS).contains(&levels) {
        bail!(
            "--levels {levels}: expected 1 to {}",
            crate::data::pyramid::MAX_LEVELS
        );
    }
    let k = 1u32 << (levels - 1);
    if width == 0 || height == 0 || !width.is_multiple_of(k) || !height.is_multiple_of(k) {
        bail!(
            "{}: the split's images are {width}×{height}, not divisible by {k}: \
             {levels} pyramid levels halve the image {} times, \
             and every level must have whole pixels, \
             each the average of a {k}×{k} block aligned with full resolution \
             (crop or pad the dataset to a multiple of {k}, or use fewer --levels)",
            image.display(),
            levels - 1
        );
    }
    if width > 65536 || height > 65536 {
        bail!(
            "{}: {width}×{height} is too large: pixel_x / pixel_y are stored as uint16",
            image.display()
        );
    }
    Ok(())
}

fn parse_frame(dir: &Path, path: &Path, i: usize, fv: &Value) -> Result<Frame> {
    let p = path.display();
    let fo = fv
        .as_object()
        .with_context(|| format!("{p}: frames[{i}]: expected an object"))?;
    let file_path = match fo.get("file_path") {
        None => bail!("{p}: frames[{i}]: field file_path is missing"),
        Some(Value::String(s)) if !s.is_empty() => s.clone(),
        Some(v) => bail!("{p}: frames[{i}]: field file_path = {v}: expected a non-empty string"),
    };
    let what = format!("{p}: frames[{i}] (file_path '{file_path}')");
    let m = match fo.get("transform_matrix") {
        None => bail!("{what}: field transform_matrix is missing"),
        Some(v) => {
            parse_matrix(v).map_err(|e| anyhow::anyhow!("{what}: field transform_matrix{e}"))?
        }
    };
    check_rigid(&m).map_err(|e| {
        anyhow::anyhow!(
            "{what}: field transform_matrix is not a rigid camera-to-world transform: {e}"
        )
    })?;

    // nerf_synthetic omits the extension; tolerate datasets that include it.
    let with_png = dir.join(format!("{file_path}.png"));
    let image_path = if !with_png.is_file()
        && file_path.to_ascii_lowercase().ends_with(".png")
        && dir.join(&file_path).is_file()
    {
        dir.join(&file_path)
    } else {
        with_png
    };
    if !image_path.is_file() {
        bail!("{what}: image {} not found", image_path.display());
    }
    let name = image_path
        .file_stem()
        .and_then(|s| s.to_str())
        .filter(|s| !s.is_empty())
        .with_context(|| {
            format!(
                "{what}: cannot take an image name from {}",
                image_path.display()
            )
        })?
        .to_string();

    let rows = m.map(|r| r.map(|v| v as f32));
    Ok(Frame {
        index: i,
        file_path,
        name,
        image_path,
        c2w: Mat4::from_cols_array_2d(&rows).transpose(),
    })
}

/// A 4×4 array of finite numbers, row-major. The error says which entry is wrong.
fn parse_matrix(v: &Value) -> std::result::Result<[[f64; 4]; 4], String> {
    let rows = v
        .as_array()
        .filter(|r| r.len() == 4)
        .ok_or_else(|| format!(" = {}: expected a 4×4 array of numbers", short(v)))?;
    let mut m = [[0.0; 4]; 4];
    for (r, row) in rows.iter().enumerate() {
        let row = row
            .as_array()
            .filter(|c| c.len() == 4)
            .ok_or_else(|| format!(" row {r} = {}: expected 4 numbers", short(row)))?;
        for (c, x) in row.iter().enumerate() {
            let val = match x {
                Value::Null => {
                    return Err(format!(
                        "[{r}][{c}] is not a finite number (NaN, Infinity or null)"
                    ))
                }
                Value::Number(n) => n.as_f64().unwrap_or(f64::NAN),
                other => return Err(format!("[{r}][{c}] = {}: expected a number", short(other))),
            };
            if !val.is_finite() || !(val as f32).is_finite() {
                return Err(format!("[{r}][{c}] = {val} is not a finite 32-bit number"));
            }
            m[r][c] = val;
        }
    }
    Ok(m)
}

/// Rotation block orthonormal with determinant +1 (within [`ROTATION_TOLERANCE`]) and last row
/// (0, 0, 0, 1).
pub(crate) fn check_rigid(m: &[[f64; 4]; 4]) -> std::result::Result<(), String> {
    if (0..4).any(|c| (m[3][c] - if c == 3 { 1.0 } else { 0.0 }).abs() > LAST_ROW_TOLERANCE) {
        return Err(format!("last row is {:?}, expected [0, 0, 0, 1]", m[3]));
    }
    let mut worst: f64 = 0.0;
    for a in 0..3 {
        for b in 0..3 {
            let dot: f64 = (0..3).map(|r| m[r][a] * m[r][b]).sum();
            worst = worst.max((dot - if a == b { 1.0 } else { 0.0 }).abs());
        }
    }
    if worst > ROTATION_TOLERANCE {
        return Err(format!(
            "rotation block is not orthonormal \
             (max |RᵀR − I| = {worst:.3e} > {ROTATION_TOLERANCE:e}; scale or shear?)"
        ));
    }
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    if det < 0.0 {
        return Err(format!(
            "rotation block has determinant {det:.4}: a reflection, not a rotation"
        ));
    }
    Ok(())
}

/// A JSON value for an error message, cut to a readable length.
fn short(v: &Value) -> String {
    let s = v.to_string();
    if s.chars().count() > 60 {
        format!("{}…", s.chars().take(60).collect::<String>())
    } else {
        s
    }
}

/// Replaces the bare tokens `NaN`, `Infinity` and `-Infinity` (outside strings) with `null`.
fn nonfinite_to_null(text: &str) -> std::borrow::Cow<'_, str> {
    if !text.contains("NaN") && !text.contains("Infinity") {
        return std::borrow::Cow::Borrowed(text);
    }
    let b = text.as_bytes();
    let mut out = String::with_capacity(text.len());
    let (mut i, mut start, mut in_str, mut esc) = (0, 0, false, false);
    while i < b.len() {
        let c = b[i];
        if in_str {
            if esc {
                esc = false;
            } else if c == b'\\' {
                esc = true;
            } else if c == b'"' {
                in_str = false;
            }
            i += 1;
            continue;
        }
        if c == b'"' {
            in_str = true;
            i += 1;
            continue;
        }
        let rest = &b[i..];
        let token = [&b"-Infinity"[..], b"Infinity", b"NaN"]
            .into_iter()
            .find(|t| rest.starts_with(t));
        if let Some(t) = token {
            out.push_str(&text[start..i]);
            out.push_str("null");
            i += t.len();
            start = i;
        } else {
            i += 1;
        }
    }
    out.push_str(&text[start..]);
    std::borrow::Cow::Owned(out)
}
