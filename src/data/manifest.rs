//! `manifest.json` of a prepared split, and the ray table it describes.
//!
//! `prep` writes, per split, one `.npy` per ray attribute (rays ordered image-major, then
//! pyramid level, then row-major pixels) and a manifest listing every array with shape,
//! dtype and meaning, every (image, level) block with its offset into the tables, the
//! pyramid levels and the config used. Everything downstream reads the split through
//! [`SplitManifest::load`] and [`RayTable::load`], which check the arrays against it.

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::config::Background;
use crate::io::npy::{read_npy_header, read_rows, NpyHeader};

/// 2: `footprint.npy`, optional `viewdirs.npy`, `ray_shape` and `ndc` (forward-facing scenes).
pub const MANIFEST_VERSION: u32 = 2;

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ArrayInfo {
    /// File name inside the split directory (`origins.npy`).
    pub file: String,
    pub shape: Vec<usize>,
    /// numpy dtype string (`float32`, `uint8`, `uint16`, `uint32`).
    pub dtype: String,
    pub units: String,
    pub meaning: String,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct LevelInfo {
    pub level: u32,
    /// Downsampling factor 2^level.
    pub factor: u32,
    /// Loss multiplier 4^level: each scale then carries the same total weight.
    pub lossmult: f32,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ImageEntry {
    /// Index of the source image within the split.
    pub image: usize,
    /// Stem of the source file (`r_0`).
    pub name: String,
    pub level: u32,
    pub width: u32,
    pub height: u32,
    /// Focal length in pixels at this level.
    pub focal: f32,
    /// Camera-to-world 4×4, row-major, OpenGL axes.
    pub c2w: [[f32; 4]; 4],
    /// First ray of this block in the tables, and the number of rays (width × height).
    pub ray_offset: usize,
    pub ray_count: usize,
    /// The ground-truth image of this level, relative to the split directory.
    pub image_file: String,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct SplitManifest {
    pub format_version: u32,
    pub split: String,
    /// Dataset directory the split was prepared from.
    pub source: String,
    /// Scene name (config in `pipelines/scenes`).
    pub scene: String,
    /// Pyramid mode: `exact` or `mipnerf`.
    pub mode: String,
    pub background: Background,
    pub near: f32,
    pub far: f32,
    /// Cone (perspective rays) or cylinder (NDC rays): the pixel regions Mip-NeRF integrates.
    pub ray_shape: crate::data::camera::RayShape,
    /// The NDC projection the rays were mapped through, for forward-facing scenes; `None`
    /// when rays are in world space.
    pub ndc: Option<crate::data::camera::NdcProjection>,
    pub num_rays: usize,
    pub levels: Vec<LevelInfo>,
    pub images: Vec<ImageEntry>,
    /// Array name → description.
    pub arrays: std::collections::BTreeMap<String, ArrayInfo>,
    /// The prep options used, verbatim.
    pub config: serde_json::Value,
}

impl SplitManifest {
    pub fn path(split_dir: &Path) -> PathBuf {
        split_dir.join("manifest.json")
    }

    /// Reads a manifest and checks that every array it lists exists with the shape and
    /// dtype it claims (from the `.npy` header) and that the image blocks tile the tables.
    pub fn load(split_dir: &Path) -> Result<Self> {
        let path = Self::path(split_dir);
        if !path.is_file() {
            bail!(
                "{}: no manifest (run `prep` for this split first)",
                path.display()
            );
        }
        let m: SplitManifest = crate::io::read_json(&path)?;
        if m.format_version != MANIFEST_VERSION {
            bail!(
                "{}: format_version {}, expected {} \
                 (prepared by another msnerf version: rerun `prep`)",
                path.display(),
                m.format_version,
                MANIFEST_VERSION
            );
        }
        crate::data::table_check::check_manifest(&path, &m)?;
        let mut offset = 0;
        for e in &m.images {
            if e.ray_offset != offset || e.ray_count != (e.width * e.height) as usize {
                bail!(
                    "{}: image block {} level {} has offset {} and count {}, expected {} and {}",
                    path.display(),
                    e.name,
                    e.level,
                    e.ray_offset,
                    e.ray_count,
                    offset,
                    e.width * e.height
                );
            }
            offset += e.ray_count;
        }
        if offset != m.num_rays {
            bail!(
                "{}: image blocks cover {} rays but num_rays = {}",
                path.display(),
                offset,
                m.num_rays
            );
        }
        for (name, info) in &m.arrays {
            let file = split_dir.join(&info.file);
            let NpyHeader { dtype, shape, .. } = read_npy_header(&file)?;
            if dtype != info.dtype || shape != info.shape {
                bail!(
                    "{}: array '{}' ({}) is {} {:?} on disk but the manifest says {} {:?}",
                    path.display(),
                    name,
                    file.display(),
                    dtype,
                    shape,
                    info.dtype,
                    info.shape
                );
            }
            if shape.first() != Some(&m.num_rays) {
                bail!(
                    "{}: array '{}' has {} rows, expected num_rays = {}",
                    path.display(),
                    name,
                    shape.first().copied().unwrap_or(0),
                    m.num_rays
                );
            }
        }
        Ok(m)
    }

    pub fn array_path(&self, split_dir: &Path, name: &str) -> Result<PathBuf> {
        let info = self.arrays.get(name).with_context(|| {
            format!(
                "{}: no array '{}' in the manifest",
                Self::path(split_dir).display(),
                name
            )
        })?;
        Ok(split_dir.join(&info.file))
    }

    pub fn num_levels(&self) -> usize {
        self.levels.len()
    }

    /// The rays of the central `frac` of every image block, as nerf-pytorch's centre crop
    /// picks them (rows and columns `[H/2 − ⌊H/2·frac⌋, H/2 + ⌊H/2·frac⌋)`); a block
    /// too small to have a centre crop keeps all its rays.
    pub fn centre_rays(&self, frac: f32) -> Vec<u32> {
        let mut rays = Vec::new();
        for e in &self.images {
            let (w, h) = (e.width as usize, e.height as usize);
            let half = |n: usize| ((n / 2) as f32 * frac) as usize;
            let (dw, dh) = (half(w), half(h));
            let (cols, rows) = if dw == 0 || dh == 0 {
                (0..w, 0..h)
            } else {
                (w / 2 - dw..w / 2 + dw, h / 2 - dh..h / 2 + dh)
            };
            for y in rows {
                rays.extend(cols.clone().map(|x| (e.ray_offset + y * w + x) as u32));
            }
        }
        rays
    }
}

/// The per-ray tables of a split, in memory (struct of arrays).
#[derive(Clone, Debug, Default)]
pub struct RayTable {
    pub origins: Vec<[f32; 3]>,
    /// Unnormalised directions with camera-space depth component 1 (t = camera depth),
    /// or NDC directions (t ∈ [0, 1]) for forward-facing scenes.
    pub directions: Vec<[f32; 3]>,
    /// Unit world-space view directions: only NDC scenes store them (their `directions`
    /// are NDC); empty otherwise, and the view direction is `directions` normalised.
    pub viewdirs: Vec<[f32; 3]>,
    pub focal: Vec<f32>,
    /// Pixel footprint (s0, s1): s(t) = s0 + s1·t ([`crate::data::camera::footprint_at`]).
    pub footprint: Vec<[f32; 2]>,
    pub radius: Vec<f32>,
    pub near: Vec<f32>,
    pub far: Vec<f32>,
    pub level: Vec<u8>,
    pub rgb: Vec<[f32; 3]>,
    pub lossmult: Vec<f32>,
    pub shape: crate::data::camera::RayShape,
}

fn rows3(v: Vec<f32>) -> Vec<[f32; 3]> {
    v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

impl RayTable {
    /// Loads the whole tables the trainer needs, checked against the manifest.
    pub fn load(split_dir: &Path, m: &SplitManifest) -> Result<Self> {
        Self::load_range(split_dir, m, 0..m.num_rays)
    }

    /// Loads rows `range` of the tables (e.g. one image block for rendering), their values
    /// checked ([`crate::data::table_check`]).
    pub fn load_range(
        split_dir: &Path,
        m: &SplitManifest,
        range: std::ops::Range<usize>,
    ) -> Result<Self> {
        let (off, n) = (range.start, range.len());
        let f1 = |name: &str| read_rows::<f32>(&m.array_path(split_dir, name)?, 1, off, n);
        let f3 =
            |name: &str| read_rows::<f32>(&m.array_path(split_dir, name)?, 3, off, n).map(rows3);
        let t = RayTable {
            origins: f3("origins")?,
            directions: f3("directions")?,
            viewdirs: if m.arrays.contains_key("viewdirs") {
                f3("viewdirs")?
            } else {
                Vec::new()
            },
            focal: f1("focal")?,
            footprint: read_rows::<f32>(&m.array_path(split_dir, "footprint")?, 2, off, n)?
                .chunks_exact(2)
                .map(|c| [c[0], c[1]])
                .collect(),
            radius: f1("radius")?,
            near: f1("near")?,
            far: f1("far")?,
            level: read_rows::<u8>(&m.array_path(split_dir, "level")?, 1, off, n)?,
            rgb: f3("rgb")?,
            lossmult: f1("lossmult")?,
            shape: m.ray_shape,
        };
        crate::data::table_check::check_table(split_dir, m, &t, off)?;
        Ok(t)
    }

    pub fn len(&self) -> usize {
        self.origins.len()
    }

    pub fn is_empty(&self) -> bool {
        self.origins.is_empty()
    }
}
