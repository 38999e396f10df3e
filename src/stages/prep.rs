//! The prep stage: a Blender dataset or an LLFF capture → per-split multiscale ray tables.
//!
//! For each split, `<out>/<split>/` receives:
//! - `images/d{j}/<name>.png`: level j of every image, as [`ImageEntry::image_file`] names
//!   it — composited RGB in exact mode, straight RGBA in mipnerf mode (as Mip-NeRF's
//!   converter writes it; the ground truth is then its composite, which `rgb.npy` holds);
//! - one plain `.npy` (C order, little-endian, version 1.0: `numpy.load` opens it) per ray
//!   attribute, rays ordered image-major, then level, then row-major pixels — see
//!   [`array_infos`] for each file's shape, dtype, units and convention;
//! - `manifest.json` ([`SplitManifest`]), written last, after every table has been renamed
//!   into place, so an interrupted prep never leaves a manifest pointing at missing or
//!   stale tables (a previous manifest is removed before anything else is written).
//!
//! Images are decoded one at a time and the tables streamed ([`NpyStreamWriter`]), so memory
//! stays at a few blocks of rays whatever the split's size. Ray generation and the pyramid are
//! parallel (rayon) and the output is deterministic.

use anyhow::{bail, Context, Result};
use rayon::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::config::{Background, DatasetFormat, SceneConfig};
use crate::data::camera::RayShape;
use crate::data::camera::{cone_radius, ndc_pixel_ray, Camera, NdcProjection};
use crate::data::llff::LlffOptions;
use crate::data::manifest::{ArrayInfo, ImageEntry, SplitManifest, MANIFEST_VERSION};
use crate::data::pyramid::{self, Level, Mode, ModeComparison};
use crate::data::DatasetSplit;
use crate::io::npy::NpyStreamWriter;

/// What to prepare. `near`, `far` and `background` normally come from the scene config
/// ([`PrepOptions::new`]).
#[derive(Clone, Debug, Serialize)]
pub struct PrepOptions {
    /// Dataset directory (`transforms_{split}.json`, or an LLFF `poses_bounds.npy`).
    pub data: PathBuf,
    /// Output root: split `s` is written to `<out>/<s>/`.
    pub out: PathBuf,
    /// Scene name, recorded in the manifest.
    pub scene: String,
    pub mode: Mode,
    pub splits: Vec<String>,
    /// Number of pyramid levels (4: full, 1/2, 1/4, 1/8).
    pub levels: u32,
    /// Background the images are composited over.
    pub background: Background,
    /// Ray bounds in camera depth (t along the unnormalised direction); LLFF captures
    /// prescribe their own ([`crate::data::llff`]), which replace these.
    pub near: f32,
    pub far: f32,
    /// Dataset layout, and for LLFF how it is read (factor, hold-out, NDC).
    pub format: DatasetFormat,
    pub llff: LlffOptions,
    /// Only these views of the test split (indices into its frames); None: all.
    pub test_views: Option<Vec<usize>>,
    /// Draw a progress bar on stderr.
    #[serde(skip)]
    pub progress: bool,
}

impl PrepOptions {
    /// Options for `scene` with the defaults: exact mode, train/val/test, 4 levels.
    pub fn new(data: &Path, out: &Path, scene: &SceneConfig) -> Self {
        Self {
            data: data.to_path_buf(),
            out: out.to_path_buf(),
            scene: scene.name.clone(),
            mode: Mode::Exact,
            splits: ["train", "val", "test"].map(String::from).to_vec(),
            levels: pyramid::DEFAULT_LEVELS,
            background: scene.background,
            near: scene.near,
            far: scene.far,
            format: scene.format(),
            llff: LlffOptions {
                factor: scene.factor.unwrap_or(4),
                ndc: scene.forward_facing,
                ..LlffOptions::default()
            },
            test_views: scene.test_views.clone(),
            progress: false,
        }
    }
}

/// What was written for one split.
#[derive(Clone, Debug)]
pub struct SplitSummary {
    pub split: String,
    /// `<out>/<split>`.
    pub dir: PathBuf,
    pub images: usize,
    /// Rays of each level, summed over images.
    pub rays_per_level: Vec<usize>,
    pub num_rays: usize,
    /// Every file written, relative to `dir` (tables, level images, manifest).
    pub files: Vec<String>,
    /// Total size of the `.npy` tables in bytes.
    pub table_bytes: u64,
    pub seconds: f64,
}

/// What a whole prep run wrote.
#[derive(Clone, Debug)]
pub struct PrepSummary {
    pub splits: Vec<SplitSummary>,
    pub seconds: f64,
    /// Peak resident memory of this process (VmHWM), if the OS reports it.
    pub peak_rss_bytes: Option<u64>,
}

/// Number of rays of one image over `levels` levels: Σ_j (W/2^j)(H/2^j).
pub fn rays_per_image(width: u32, height: u32, levels: u32) -> usize {
    (0..levels)
        .map(|j| {
            let (w, h) = pyramid::level_size(width, height, j);
            w as usize * h as usize
        })
        .sum()
}

/// Peak resident set size of this process in bytes, from `VmHWM` in `/proc/self/status`.
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Every table prep writes, for `n` rays: name → file, shape, numpy dtype, units, meaning.
/// This is the documentation of the `.npy` files and goes verbatim into the manifest.
/// With `ndc`, origins and directions are NDC and `viewdirs` is added.
pub fn array_infos(n: usize, ndc: bool) -> BTreeMap<String, ArrayInfo> {
    let a = |name: &str, cols: usize, dtype: &str, units: &str, meaning: &str| {
        let shape = if cols == 1 { vec![n] } else { vec![n, cols] };
        (
            name.to_string(),
            ArrayInfo {
                file: format!("{name}.npy"),
                shape,
                dtype: dtype.into(),
                units: units.into(),
                meaning: meaning.into(),
            },
        )
    };
    let mut infos: BTreeMap<String, ArrayInfo> = if ndc {
        [
            a(
                "origins",
                3,
                "float32",
                "NDC",
                "ray origin in normalised device coordinates of the reference (average) \
                 camera: the world ray moved onto the near plane z = -1 (world) and projected, \
                 so origins have NDC z = -1 (docs/conventions.md, \"NDC\")",
            ),
            a(
                "directions",
                3,
                "float32",
                "NDC per unit of t",
                "NDC ray direction: origin + 1·direction is the NDC image of the world ray's \
                 point at infinity (NDC z = +1), so t ∈ [0, 1] is linear in disparity",
            ),
            a(
                "viewdirs",
                3,
                "float32",
                "unit vector",
                "world-space unit view direction of the ray (recentred world, OpenGL axes), \
                 fed to the direction encoding as the references do",
            ),
            a(
                "radius",
                1,
                "float32",
                "NDC units",
                "Mip-NeRF cylinder radius 2/√12 · s0: NDC rays of one image are (nearly) \
                 parallel, so the pixel's region is a cylinder (ray_shape)",
            ),
            a(
                "footprint",
                2,
                "float32",
                "NDC units, NDC units per unit of t",
                "(s0, s1): pixel footprint s(t) = s0 + s1·t = mean distance, at NDC parameter t, \
                 to the NDC rays of the right and lower neighbour pixels \
                 (exact at t = 0 and t = 1); about 1/W + 1/H at level size W×H \
                 (NDC spans the view with 2/W per pixel across, 2/H up): \
                 the pixel's size in the coordinates the MLP sees",
            ),
            a(
                "near",
                1,
                "float32",
                "NDC t",
                "near bound of the ray: 0 (the near plane)",
            ),
            a(
                "far",
                1,
                "float32",
                "NDC t",
                "far bound of the ray: 1 (infinity)",
            ),
        ]
        .into_iter()
        .collect()
    } else {
        [
            a(
                "origins",
                3,
                "float32",
                "world units",
                "ray origin = camera centre, world coordinates (the c2w translation)",
            ),
            a(
                "directions",
                3,
                "float32",
                "world units per unit of camera depth",
                "ray direction, NOT normalised: c2w rotation × \
                 ((x + 0.5 − cx)/f, −(y + 0.5 − cy)/f, −1) at the ray's level \
                 (OpenGL camera: +x right, +y up, looking down −z; pixel centres at +0.5), \
                 so camera-space z = −1 and t = camera depth",
            ),
            a(
                "radius",
                1,
                "float32",
                "world units per unit of t",
                "Mip-NeRF base cone radius 2/√12 · (1/focal) = 1/(√3 · focal): \
                 the cone's radius at t = 1 along the unnormalised direction",
            ),
            a(
                "footprint",
                2,
                "float32",
                "world units, world units per unit of t",
                "(s0, s1) = (0, 1/focal): pixel footprint s(t) = s0 + s1·t = t/f, \
                 the distance between neighbouring pixel rays at camera depth t",
            ),
            a(
                "near",
                1,
                "float32",
                "camera depth (t)",
                "near bound of the ray, from the scene config",
            ),
            a(
                "far",
                1,
                "float32",
                "camera depth (t)",
                "far bound of the ray, from the scene config",
            ),
        ]
        .into_iter()
        .collect()
    };
    infos.extend([
        a(
            "focal",
            1,
            "float32",
            "pixels",
            "focal length at the ray's level, f0 / 2^level",
        ),
        a(
            "level",
            1,
            "uint8",
            "pyramid level",
            "pyramid level j of the ray: 0 = full resolution, j = 1/2^j",
        ),
        a(
            "image",
            1,
            "uint32",
            "index",
            "index of the source image within the split (frames[] order)",
        ),
        a(
            "pixel_x",
            1,
            "uint16",
            "pixels",
            "column of the ray's pixel at its level (0 = left)",
        ),
        a(
            "pixel_y",
            1,
            "uint16",
            "pixels",
            "row of the ray's pixel at its level (0 = top)",
        ),
        a(
            "rgb",
            3,
            "float32",
            "sRGB-encoded, [0, 1]",
            "target colour = the ground truth of the ray's pixel, composited over the background \
             (see config.ground_truth)",
        ),
        a(
            "alpha",
            1,
            "float32",
            "coverage, [0, 1]",
            "ground-truth coverage of the ray's pixel at its level (exact: area-mean alpha; \
             mipnerf: quantised alpha / 255; 1 for images without alpha): 0 = background only",
        ),
        a(
            "lossmult",
            1,
            "float32",
            "weight",
            "loss multiplier 4^level: every scale carries the same total weight",
        ),
    ]);
    infos
}

/// How `rgb.npy` and the level images relate, per mode (recorded in the manifest's config).
fn ground_truth_note(mode: Mode) -> &'static str {
    match mode {
        Mode::Exact => {
            "exact: level j = area average over 2^j×2^j blocks of premultiplied linear-light \
             RGBA, composited over the background in linear light (none: un-premultiplied), \
             sRGB-encoded, rounded to 8 bits; image_file is that RGB PNG and rgb = its value / 255"
        }
        Mode::Mipnerf => {
            "mipnerf: level j = iterated 2×2 f32 means of straight sRGB RGBA \
             (Mip-NeRF convert_blender_data.py), truncated to 8 bits; \
             image_file is that straight RGBA PNG; rgb = r·a + bg·(1 − a) of its values / 255 \
             (f32; no background: r), i.e. the ground truth is the composited RGBA image, \
             not re-quantised"
        }
    }
}

/// Checks the options and opens (validates) every split; nothing is written.
pub fn open_splits(opts: &PrepOptions) -> Result<Vec<DatasetSplit>> {
    let splits = open_all_views(opts)?;
    splits
        .into_iter()
        .map(|s| match &opts.test_views {
            Some(views) if s.split == "test" => select_views(s, views),
            _ => Ok(s),
        })
        .collect()
}

/// The split with only the frames `views`, in that order.
fn select_views(mut split: DatasetSplit, views: &[usize]) -> Result<DatasetSplit> {
    let n = split.frames.len();
    if let Some(bad) = views.iter().find(|&&v| v >= n) {
        bail!(
            "test_views: view {bad} does not exist: {} has {n} test views (0..{})",
            split.transforms_path.display(),
            n.saturating_sub(1)
        );
    }
    split.frames = views.iter().map(|&v| split.frames[v].clone()).collect();
    Ok(split)
}

fn open_all_views(opts: &PrepOptions) -> Result<Vec<DatasetSplit>> {
    if opts.splits.is_empty() {
        bail!("--splits is empty: name at least one split (train, val, test)");
    }
    for (i, s) in opts.splits.iter().enumerate() {
        if s.is_empty()
            || !s
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            bail!("--splits: '{s}' is not a split name (letters, digits, '_' or '-')");
        }
        if opts.splits[..i].contains(s) {
            bail!("--splits: '{s}' is listed twice");
        }
    }
    if !(opts.near >= 0.0 && opts.far > opts.near && opts.far.is_finite()) {
        bail!(
            "near = {} and far = {}: expected 0 <= near < far < inf",
            opts.near,
            opts.far
        );
    }
    if !opts.data.is_dir() {
        bail!(
            "{}: dataset directory not found (--data, or `data` in the scene config)",
            opts.data.display()
        );
    }
    match opts.format {
        DatasetFormat::Blender => opts
            .splits
            .iter()
            .map(|s| DatasetSplit::open_blender(&opts.data, s, opts.levels))
            .collect(),
        DatasetFormat::Llff => {
            let all = crate::data::llff::open(&opts.data, &opts.llff, opts.levels)?;
            opts.splits
                .iter()
                .map(|s| {
                    all.iter()
                        .find(|x| &x.split == s)
                        .cloned()
                        .with_context(|| {
                            format!(
                                "--splits: an LLFF capture has the splits train, val (= test) \
                                 and test, not '{s}'"
                            )
                        })
                })
                .collect()
        }
    }
}

/// Prepares every split in `opts.splits`. All splits are validated before anything is written.
pub fn run(opts: &PrepOptions) -> Result<PrepSummary> {
    let start = Instant::now();
    crate::io::ensure_writable_dir(&opts.out, "--out")?;
    let splits = open_splits(opts)?;
    let mut out = Vec::new();
    for split in &splits {
        out.push(prep_split(split, opts)?);
    }
    Ok(PrepSummary {
        splits: out,
        seconds: start.elapsed().as_secs_f64(),
        peak_rss_bytes: peak_rss_bytes(),
    })
}

/// Measures exact vs mipnerf ground truth on every split in `opts.splits`; writes nothing.
pub fn compare(opts: &PrepOptions) -> Result<Vec<ModeComparison>> {
    open_splits(opts)?
        .iter()
        .map(|s| pyramid::compare_modes(s, opts.levels, opts.background))
        .collect()
}

/// The streamed tables of one split (see [`array_infos`]).
struct Tables {
    origins: NpyStreamWriter<f32>,
    directions: NpyStreamWriter<f32>,
    viewdirs: Option<NpyStreamWriter<f32>>,
    footprint: NpyStreamWriter<f32>,
    focal: NpyStreamWriter<f32>,
    radius: NpyStreamWriter<f32>,
    near: NpyStreamWriter<f32>,
    far: NpyStreamWriter<f32>,
    level: NpyStreamWriter<u8>,
    image: NpyStreamWriter<u32>,
    pixel_x: NpyStreamWriter<u16>,
    pixel_y: NpyStreamWriter<u16>,
    rgb: NpyStreamWriter<f32>,
    alpha: NpyStreamWriter<f32>,
    lossmult: NpyStreamWriter<f32>,
}

impl Tables {
    fn create(dir: &Path, infos: &BTreeMap<String, ArrayInfo>) -> Result<Self> {
        fn w<T: crate::io::npy::NpyElement>(
            dir: &Path,
            infos: &BTreeMap<String, ArrayInfo>,
            name: &str,
        ) -> Result<NpyStreamWriter<T>> {
            let info = &infos[name];
            NpyStreamWriter::create(&dir.join(&info.file), &info.shape)
        }
        Ok(Self {
            origins: w(dir, infos, "origins")?,
            directions: w(dir, infos, "directions")?,
            viewdirs: if infos.contains_key("viewdirs") {
                Some(w(dir, infos, "viewdirs")?)
            } else {
                None
            },
            footprint: w(dir, infos, "footprint")?,
            focal: w(dir, infos, "focal")?,
            radius: w(dir, infos, "radius")?,
            near: w(dir, infos, "near")?,
            far: w(dir, infos, "far")?,
            level: w(dir, infos, "level")?,
            image: w(dir, infos, "image")?,
            pixel_x: w(dir, infos, "pixel_x")?,
            pixel_y: w(dir, infos, "pixel_y")?,
            rgb: w(dir, infos, "rgb")?,
            alpha: w(dir, infos, "alpha")?,
            lossmult: w(dir, infos, "lossmult")?,
        })
    }

    /// Appends the rays of one (image, level) block.
    fn write(&mut self, b: &RayBlock, (near, far): (f32, f32)) -> Result<()> {
        let n = b.pixel_x.len();
        self.origins.write(&b.origins)?;
        self.directions.write(&b.directions)?;
        if let Some(v) = &mut self.viewdirs {
            v.write(&b.viewdirs)?;
        }
        self.footprint.write(&b.footprint)?;
        self.focal.write(&vec![b.focal; n])?;
        self.radius.write(&b.radius)?;
        self.near.write(&vec![near; n])?;
        self.far.write(&vec![far; n])?;
        self.level.write(&vec![b.level as u8; n])?;
        self.image.write(&vec![b.image; n])?;
        self.pixel_x.write(&b.pixel_x)?;
        self.pixel_y.write(&b.pixel_y)?;
        self.rgb.write(&b.rgb)?;
        self.alpha.write(&b.alpha)?;
        self.lossmult.write(&vec![pyramid::lossmult(b.level); n])
    }

    /// Checks every table is complete and renames them into place.
    fn finish(self) -> Result<()> {
        self.origins.finish()?;
        self.directions.finish()?;
        if let Some(v) = self.viewdirs {
            v.finish()?;
        }
        self.footprint.finish()?;
        self.focal.finish()?;
        self.radius.finish()?;
        self.near.finish()?;
        self.far.finish()?;
        self.level.finish()?;
        self.image.finish()?;
        self.pixel_x.finish()?;
        self.pixel_y.finish()?;
        self.rgb.finish()?;
        self.alpha.finish()?;
        self.lossmult.finish()
    }
}

/// The rays of one image at one level, row-major pixels; every vector flattened.
struct RayBlock {
    image: u32,
    level: u32,
    focal: f32,
    /// (n·3): world origins, or NDC origins.
    origins: Vec<f32>,
    /// (n·3): unnormalised world directions (camera z = −1), or NDC directions.
    directions: Vec<f32>,
    /// (n·3): world unit view directions, NDC only (empty otherwise).
    viewdirs: Vec<f32>,
    /// (n·2): footprint (s0, s1).
    footprint: Vec<f32>,
    /// (n): Mip-NeRF radius (cone at t = 1, or cylinder).
    radius: Vec<f32>,
    pixel_x: Vec<u16>,
    pixel_y: Vec<u16>,
    /// (n·3) flattened.
    rgb: Vec<f32>,
    /// (n): ground-truth coverage.
    alpha: Vec<f32>,
}

/// One pixel's ray as the tables store it (see [`array_infos`]).
struct PixelRay {
    origin: [f32; 3],
    direction: [f32; 3],
    viewdir: [f32; 3],
    footprint: [f32; 2],
    radius: f32,
}

/// The ray of pixel (x, y): world (Blender) or NDC (forward-facing) — NDC needs every ray
/// to head into the scene (d_z < 0 in the recentred frame); a camera that does not is an error.
fn pixel_ray(cam: &Camera, ndc: Option<&NdcProjection>, x: u32, y: u32) -> Result<PixelRay> {
    let (o, d) = cam.pixel_ray(x, y);
    let Some(p) = ndc else {
        return Ok(PixelRay {
            origin: o.to_array(),
            direction: d.to_array(),
            viewdir: [0.0; 3],
            footprint: [0.0, 1.0 / cam.focal],
            radius: cone_radius(cam.focal),
        });
    };
    let (u, v) = (x as f32 + 0.5, y as f32 + 0.5);
    let fail = || {
        anyhow::anyhow!(
            "pixel ({x}, {y}): its ray does not head into the scene \
             (world d_z >= 0 after recentring): cannot map it to NDC; \
             is the capture really forward-facing?"
        )
    };
    let (on, dn, (s0, s1)) = ndc_pixel_ray(cam, p, u, v).ok_or_else(fail)?;
    Ok(PixelRay {
        origin: on.map(|c| c as f32),
        direction: dn.map(|c| c as f32),
        viewdir: crate::data::camera::safe_normalize(d.to_array()),
        footprint: [s0, s1],
        radius: s0 * (2.0 / 12f32.sqrt()),
    })
}

impl RayBlock {
    fn new(image: u32, cam: &Camera, level: &Level, ndc: Option<&NdcProjection>) -> Result<Self> {
        let (w, h) = (cam.width as usize, cam.height as usize);
        let rays: Vec<PixelRay> = (0..w * h)
            .into_par_iter()
            .map(|i| pixel_ray(cam, ndc, (i % w) as u32, (i / w) as u32))
            .collect::<Result<_>>()?;
        Ok(RayBlock {
            image,
            level: level.level,
            focal: cam.focal,
            origins: rays.iter().flat_map(|r| r.origin).collect(),
            directions: rays.iter().flat_map(|r| r.direction).collect(),
            viewdirs: if ndc.is_some() {
                rays.iter().flat_map(|r| r.viewdir).collect()
            } else {
                Vec::new()
            },
            footprint: rays.iter().flat_map(|r| r.footprint).collect(),
            radius: rays.iter().map(|r| r.radius).collect(),
            pixel_x: (0..h).flat_map(|_| 0..w as u16).collect(),
            pixel_y: (0..h as u16)
                .flat_map(|y| std::iter::repeat_n(y, w))
                .collect(),
            rgb: level.rgb.iter().flatten().copied().collect(),
            alpha: level.alpha.clone(),
        })
    }
}

/// The level image's path relative to the split directory, the same in both modes so
/// that tools can find it without the manifest (the reference converter's own naming,
/// `{i:03d}_d{j}.png`, would only help a byte comparison, which works on contents).
fn image_file(name: &str, level: u32) -> String {
    format!("images/d{level}/{name}.png")
}

/// Prepares one (already validated) split into `<out>/<split>/`. On error, the files this
/// call wrote are removed, so no partial split is left behind.
pub fn prep_split(split: &DatasetSplit, opts: &PrepOptions) -> Result<SplitSummary> {
    let start = Instant::now();
    let dir = opts.out.join(&split.split);
    std::fs::create_dir_all(&dir)
        .with_context(|| format!("cannot create output directory {}", dir.display()))?;
    // The old manifest would describe tables about to be replaced: remove it first.
    let manifest_path = SplitManifest::path(&dir);
    if manifest_path.exists() {
        std::fs::remove_file(&manifest_path)
            .with_context(|| format!("cannot remove old {}", manifest_path.display()))?;
    }
    let mut written: Vec<String> = Vec::new();
    match write_split(split, opts, &dir, &mut written) {
        Ok(mut summary) => {
            summary.seconds = start.elapsed().as_secs_f64();
            Ok(summary)
        }
        Err(e) => {
            for f in &written {
                let _ = std::fs::remove_file(dir.join(f));
            }
            // Directories this call created, if now empty (remove_dir refuses non-empty ones).
            for j in 0..opts.levels {
                let _ = std::fs::remove_dir(dir.join(format!("images/d{j}")));
            }
            let _ = std::fs::remove_dir(dir.join("images"));
            let _ = std::fs::remove_dir(&dir);
            Err(e)
        }
    }
}

fn write_split(
    split: &DatasetSplit,
    opts: &PrepOptions,
    dir: &Path,
    written: &mut Vec<String>,
) -> Result<SplitSummary> {
    let plan = TablePlan::of(split, opts);
    let tables = Tables::create(dir, &plan.infos)?;
    let bar = progress_bar(split, opts.progress);
    let mut images = LevelImages::new(split, opts, dir, written);
    let tables = images.write_overlapped(tables, plan.bounds, &bar)?;
    bar.finish_and_clear();
    let LevelImages {
        entries,
        rays_per_level,
        written,
        ..
    } = images;
    written.extend(plan.infos.values().map(|a| a.file.clone()));
    tables.finish()?;

    let manifest = split_manifest(split, opts, &plan, entries);
    written.push("manifest.json".into());
    crate::io::write_json(&SplitManifest::path(dir), &manifest)?;
    // The contract downstream relies on: the manifest loads and matches the tables on disk.
    SplitManifest::load(dir)?;

    let table_bytes = plan
        .infos
        .values()
        .filter_map(|a| std::fs::metadata(dir.join(&a.file)).ok())
        .map(|m| m.len())
        .sum();
    Ok(SplitSummary {
        split: split.split.clone(),
        dir: dir.to_path_buf(),
        images: split.len(),
        rays_per_level,
        num_rays: plan.num_rays,
        files: written.clone(),
        table_bytes,
        seconds: 0.0,
    })
}

/// The tables of a split, fixed before any image is read: the ray count, each file's
/// description and the ray bounds.
struct TablePlan {
    num_rays: usize,
    infos: BTreeMap<String, ArrayInfo>,
    bounds: (f32, f32),
}

impl TablePlan {
    fn of(split: &DatasetSplit, opts: &PrepOptions) -> Self {
        let per_image = rays_per_image(split.width, split.height, opts.levels);
        let n = per_image * split.len();
        Self {
            num_rays: n,
            infos: array_infos(n, split.ndc.is_some()),
            bounds: split.bounds.unwrap_or((opts.near, opts.far)),
        }
    }
}

/// The bar counting a split's images (hidden unless asked for).
fn progress_bar(split: &DatasetSplit, show: bool) -> indicatif::ProgressBar {
    let bar = if show {
        indicatif::ProgressBar::new(split.len() as u64)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{prefix:>5} [{wide_bar}] {pos}/{len} images, {elapsed_precise} elapsed, \
             ETA {eta_precise}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    bar.set_prefix(split.split.clone());
    bar
}

/// A level image, its rays and the path its PNG is written to.
type LevelBlock = (Level, RayBlock, PathBuf);

/// Makes the level images and ray blocks of a split, image by image, and records what the
/// manifest and the summary say of them.
struct LevelImages<'a> {
    split: &'a DatasetSplit,
    opts: &'a PrepOptions,
    dir: &'a Path,
    /// Files of the split directory, recorded before they are written.
    written: &'a mut Vec<String>,
    entries: Vec<ImageEntry>,
    rays_per_level: Vec<usize>,
    /// Rays of the images made so far: where the next block starts in the tables.
    offset: usize,
}

impl<'a> LevelImages<'a> {
    fn new(
        split: &'a DatasetSplit,
        opts: &'a PrepOptions,
        dir: &'a Path,
        written: &'a mut Vec<String>,
    ) -> Self {
        Self {
            split,
            opts,
            dir,
            written,
            entries: Vec::with_capacity(split.len() * opts.levels as usize),
            rays_per_level: vec![0usize; opts.levels as usize],
            offset: 0,
        }
    }

    /// Makes every image's blocks and writes them into `tables` (and the PNGs), then
    /// returns the tables, not yet finished.
    fn write_overlapped(
        &mut self,
        mut tables: Tables,
        bounds: (f32, f32),
        bar: &indicatif::ProgressBar,
    ) -> Result<Tables> {
        // Two stages overlap: this thread decodes an image and builds its pyramid and rays
        // (in parallel), a writer thread appends the previous image's blocks to the tables.
        // The channel holds one image, so at most three images' rays are in memory.
        let (tx, rx) = std::sync::mpsc::sync_channel::<Vec<LevelBlock>>(1);
        std::thread::scope(|scope| -> Result<Tables> {
            let writer = scope.spawn(move || -> Result<Tables> {
                for blocks in rx {
                    for (lv, block, png) in &blocks {
                        lv.write_png(png)?;
                        tables.write(block, bounds)?;
                    }
                }
                Ok(tables)
            });
            let produced = (|| -> Result<()> {
                for i in 0..self.split.frames.len() {
                    let blocks = self.image_blocks(i)?;
                    if tx.send(blocks).is_err() {
                        break; // the writer stopped on an error, which join reports
                    }
                    bar.inc(1);
                }
                Ok(())
            })();
            drop(tx);
            let written_tables = writer
                .join()
                .map_err(|_| anyhow::anyhow!("the table writer thread panicked"))?;
            produced?;
            written_tables
        })
    }

    /// Image `i`: decoded, its pyramid built, one block per level.
    fn image_blocks(&mut self, i: usize) -> Result<Vec<LevelBlock>> {
        let (split, opts) = (self.split, self.opts);
        let frame = &split.frames[i];
        let img = split.load_image(i)?;
        let levels = pyramid::build(&img, opts.levels, opts.mode, opts.background)
            .with_context(|| format!("{}", frame.image_path.display()))?;
        drop(img);
        let cam0 = split.camera(i);
        let mut blocks = Vec::with_capacity(levels.len());
        for lv in levels {
            blocks.push(self.level_block(i, &cam0, lv)?);
        }
        Ok(blocks)
    }

    /// Level `lv` of image `i` (full-resolution camera `cam0`): its manifest entry, then its rays.
    fn level_block(&mut self, i: usize, cam0: &Camera, lv: Level) -> Result<LevelBlock> {
        let split = self.split;
        let frame = &split.frames[i];
        let cam = cam0.downscaled(lv.level);
        let file = image_file(&frame.name, lv.level);
        // Recorded before it is written: a half-written file is removed on error too.
        self.written.push(file.clone());
        let count = (cam.width * cam.height) as usize;
        self.entries.push(ImageEntry {
            image: i,
            name: frame.name.clone(),
            level: lv.level,
            width: cam.width,
            height: cam.height,
            focal: cam.focal,
            c2w: frame.c2w_rows(),
            ray_offset: self.offset,
            ray_count: count,
            image_file: file.clone(),
        });
        self.offset += count;
        self.rays_per_level[lv.level as usize] += count;
        let block = RayBlock::new(i as u32, &cam, &lv, split.ndc.as_ref()).with_context(|| {
            format!(
                "{} (image {}, level {})",
                split.transforms_path.display(),
                frame.name,
                lv.level
            )
        })?;
        Ok((lv, block, self.dir.join(file)))
    }
}

/// The split's `manifest.json`: the tables of `plan`, the level images of `entries`.
fn split_manifest(
    split: &DatasetSplit,
    opts: &PrepOptions,
    plan: &TablePlan,
    entries: Vec<ImageEntry>,
) -> SplitManifest {
    SplitManifest {
        format_version: MANIFEST_VERSION,
        split: split.split.clone(),
        source: std::fs::canonicalize(&split.dir)
            .unwrap_or_else(|_| split.dir.clone())
            .display()
            .to_string(),
        scene: opts.scene.clone(),
        mode: opts.mode.name().to_string(),
        background: opts.background,
        near: plan.bounds.0,
        far: plan.bounds.1,
        ray_shape: if split.ndc.is_some() {
            RayShape::Cylinder
        } else {
            RayShape::Cone
        },
        ndc: split.ndc,
        num_rays: plan.num_rays,
        levels: pyramid::level_infos(opts.levels),
        images: entries,
        arrays: plan.infos.clone(),
        config: manifest_config(split, opts),
    }
}

/// The manifest's `config`: the options and the dataset's intrinsics it was prepared with.
fn manifest_config(split: &DatasetSplit, opts: &PrepOptions) -> serde_json::Value {
    serde_json::json!({
        "options": opts,
        "camera_angle_x": split.camera_angle_x,
        "full_resolution": [split.width, split.height],
        "focal_full_resolution": split.focal,
        "principal_point_full_resolution": [split.cx, split.cy],
        "format": opts.format,
        "llff": (opts.format == DatasetFormat::Llff).then(|| serde_json::json!({
            "factor": opts.llff.factor, "shrunk_at_load_by": split.shrink,
            "source_size": split.source_size,
            "hold": opts.llff.hold, "bd_factor": opts.llff.bd_factor, "ndc": opts.llff.ndc,
            "val_is_test": true,
        })),
        "ray_order": "image-major, then level, then row-major pixels",
        "ground_truth": ground_truth_note(opts.mode),
        "program": concat!("msnerf prep ", env!("CARGO_PKG_VERSION")),
    })
}

impl std::fmt::Display for PrepSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for s in &self.splits {
            let tables: Vec<&str> = s
                .files
                .iter()
                .filter(|f| f.ends_with(".npy"))
                .map(|f| f.trim_end_matches(".npy"))
                .collect();
            let pngs = s.files.iter().filter(|f| f.ends_with(".png")).count();
            writeln!(f, "{}: {} images → {}", s.split, s.images, s.dir.display())?;
            writeln!(f, "  manifest.json")?;
            writeln!(
                f,
                "  {} tables (.npy, {:.1} MiB): {}",
                tables.len(),
                s.table_bytes as f64 / (1u64 << 20) as f64,
                tables.join(", ")
            )?;
            writeln!(f, "  {pngs} level images under images/")?;
            let per: Vec<String> = s
                .rays_per_level
                .iter()
                .enumerate()
                .map(|(j, r)| format!("d{j} {r}"))
                .collect();
            writeln!(
                f,
                "  {} rays ({}) in {:.1} s",
                s.num_rays,
                per.join(", "),
                s.seconds
            )?;
        }
        let total: usize = self.splits.iter().map(|s| s.num_rays).sum();
        let rss = self.peak_rss_bytes.map_or("unknown".to_string(), |b| {
            format!("{:.0} MiB", b as f64 / (1u64 << 20) as f64)
        });
        write!(
            f,
            "total: {total} rays in {:.1} s wall, peak RSS {rss}",
            self.seconds
        )
    }
}
