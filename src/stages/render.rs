//! The render stage: a checkpoint and a split's ray tables in, one EXR (and a PNG preview)
//! per image per scale out.
//!
//! `<out>/<name>_d<level>.exr`: 32-bit float channels `R`, `G`, `B` (linear light, the
//! network's sRGB-encoded colour decoded; composited over the scene background as the
//! training targets are), `A` (accumulated opacity Σw ∈ [0,1]) and `Z` (expected camera
//! depth, the same units as the poses; the far end of the samples where nothing was hit).
//! `<out>/<name>_d<level>.png`: the sRGB preview.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::config::check::{self, Origin};
use crate::data::manifest::{ImageEntry, RayTable, SplitManifest};
use crate::field::networks::Networks;
use crate::io::image::{self, ExrChannel};
use crate::method::Method;
use crate::ray::batch::RayBatch;
use crate::ray::occupancy::OccupancyGrid;
use crate::render::chunked::{release_cached_buffers, render_chunked};
use crate::render::inspect::inspect_ray;
use crate::render::pass::PassOutput;
use crate::train::checkpoint::{self, load_networks};

#[derive(Clone, Debug)]
pub struct RenderOptions {
    pub checkpoint: PathBuf,
    /// A prepared split directory (contains manifest.json).
    pub split_dir: PathBuf,
    pub out_dir: PathBuf,
    /// Rays per network batch (None: the preset's).
    pub chunk_rays: Option<usize>,
    /// Only these image indices (None: all).
    pub images: Option<Vec<usize>>,
    /// Pixels whose every sample is dumped as `.npy` (see [`dump_pixel`]).
    pub dump: Vec<PixelRef>,
    pub progress: bool,
}

/// A pixel of a prepared split: image index, pyramid level, column, row.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PixelRef {
    pub image: usize,
    pub level: u32,
    pub x: u32,
    pub y: u32,
}

impl std::str::FromStr for PixelRef {
    type Err = String;
    /// `image:level:x:y`, e.g. `0:3:7:9`.
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let f: Vec<&str> = s.split(':').collect();
        let bad = || format!("pixel '{s}': expected image:level:x:y (four non-negative integers)");
        if f.len() != 4 {
            return Err(bad());
        }
        let n: Vec<u64> = f
            .iter()
            .map(|v| v.parse::<u64>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| bad())?;
        Ok(PixelRef {
            image: n[0] as usize,
            level: n[1] as u32,
            x: n[2] as u32,
            y: n[3] as u32,
        })
    }
}

/// Writes every coarse and fine sample of one pixel's ray into
/// `<out>/samples/<name>_d<level>_x<x>_y<y>/`: `{coarse,fine}_t.npy` (n,) sample depth
/// (interval midpoints for Mip-NeRF), `{coarse,fine}_footprint.npy` (n,) s = t/f,
/// `{coarse,fine}_density.npy` (n,) σ after activation, `{coarse,fine}_weight.npy` (n,)
/// compositing weights, and for Mip-NeRF `{coarse,fine}_mean.npy` / `_var.npy` (n,3)
/// frustum Gaussian means and diagonal variances (world units). All float32.
pub fn dump_pixel(
    nets: &Networks,
    meta: &checkpoint::CheckpointMeta,
    split_dir: &Path,
    manifest: &SplitManifest,
    px: PixelRef,
    out_dir: &Path,
) -> Result<PathBuf> {
    let e = manifest
        .images
        .iter()
        .find(|e| e.image == px.image && e.level == px.level)
        .with_context(|| {
            format!(
                "pixel {}:{}:{}:{}: the split has no image {} at level {}",
                px.image, px.level, px.x, px.y, px.image, px.level
            )
        })?;
    if px.x >= e.width || px.y >= e.height {
        anyhow::bail!(
            "pixel {}:{}:{}:{}: outside the {}×{} image {} at level {}",
            px.image,
            px.level,
            px.x,
            px.y,
            e.width,
            e.height,
            e.name,
            e.level
        );
    }
    let row = e.ray_offset + (px.y * e.width + px.x) as usize;
    let table = RayTable::load_range(split_dir, manifest, row..row + 1)?;
    let ray = RayBatch::slice(&table, 0..1);
    let (coarse, fine) = inspect_ray(nets, &meta.method, manifest.background.colour(), &ray);
    let dir = out_dir
        .join("samples")
        .join(format!("{}_d{}_x{}_y{}", e.name, e.level, px.x, px.y));
    for (pass, s) in [("coarse", &coarse), ("fine", &fine)] {
        let one = |name: &str, v: &[f32]| {
            crate::io::npy::write_npy(
                &dir.join(format!("{pass}_{name}.npy")),
                &ndarray::Array1::from(v.to_vec()),
            )
        };
        one("t", &s.t)?;
        one("footprint", &s.footprint)?;
        one("density", &s.density)?;
        one("weight", &s.weight)?;
        if !s.mean.is_empty() {
            for (name, v) in [("mean", &s.mean), ("var", &s.var)] {
                let flat: Vec<f32> = v.iter().flatten().copied().collect();
                let a = ndarray::Array2::from_shape_vec((v.len(), 3), flat).expect("n×3");
                crate::io::npy::write_npy(&dir.join(format!("{pass}_{name}.npy")), &a)?;
            }
        }
    }
    Ok(dir)
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct RenderSummary {
    pub method: String,
    pub preset: String,
    pub files: Vec<PathBuf>,
    pub rays: usize,
    pub seconds: f64,
    pub rays_per_second: f64,
    /// With an occupancy grid: the share of its cells that are occupied, and the mean share
    /// of each ray's [near, far] the grid kept (the samples a ray are that much denser).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub occupied_fraction: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kept_span: Option<f64>,
    /// With an occupancy grid: the mean number of a ray's coarse evaluations (the render's
    /// evenly spaced placement: points, or interval midpoints) in occupied cells, with the
    /// ray's bounds as the split gives them and as the grid narrows them; out of
    /// `n_coarse` each.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub coarse_samples_occupied: Option<OccupiedSamples>,
}

/// Coarse evaluations a ray in occupied cells, before and after the grid narrows it.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct OccupiedSamples {
    pub n_coarse: usize,
    pub untightened: f64,
    pub tightened: f64,
}

/// What an occupancy grid does to a table's rays, summed over them.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GridEffect {
    /// Σ of the share of [near, far] the grid keeps (a ray it leaves alone: 1).
    pub kept_span: f64,
    /// Σ of the coarse evaluations (the render's evenly spaced placement: points, or
    /// interval midpoints) in occupied cells, with the split's bounds and the narrowed ones.
    pub occupied_untightened: f64,
    pub occupied_tightened: f64,
}

/// [`GridEffect`] of `grid` on `table`'s rays for `method`'s coarse placement.
pub fn grid_effect(grid: &OccupancyGrid, method: &Method, table: &RayTable) -> GridEffect {
    let all: Vec<usize> = (0..table.len()).collect();
    let before = RayBatch::gather(table, &all);
    let mut after = before.clone();
    grid.tighten(&mut after);
    let kept_span = (0..before.len())
        .map(|r| ((after.far[r] - after.near[r]) / (before.far[r] - before.near[r])) as f64)
        .filter(|v| v.is_finite())
        .sum();
    let occupied = |batch: &RayBatch| -> f64 {
        let samples = method.coarse_samples(batch, None);
        let mut count = 0usize;
        for r in 0..batch.len() {
            let (o, d, t) = (batch.origins[r], batch.directions[r], samples.ray(r));
            for k in 0..samples.evals_per_ray() {
                let tk = samples.spacing.eval_depth(t, k);
                count += usize::from(grid.is_occupied_at([0, 1, 2].map(|c| o[c] + tk * d[c])));
            }
        }
        count as f64
    };
    GridEffect {
        kept_span,
        occupied_untightened: occupied(&before),
        occupied_tightened: occupied(&after),
    }
}

pub fn render(opts: &RenderOptions) -> Result<RenderSummary> {
    if let Some(c) = opts.chunk_rays {
        check::count(Origin::Flag, "chunk", c, 1, check::MAX_RAYS)?;
    }
    crate::io::ensure_writable_dir(&opts.out_dir, "--out")?;
    let (nets, meta) = load_networks(&opts.checkpoint)?;
    let manifest = SplitManifest::load(&opts.split_dir)?;
    let chunk = opts.chunk_rays.unwrap_or(meta.preset.render.chunk_rays);
    check_images_exist(opts, &manifest)?;
    let background = manifest.background.colour();
    let entries: Vec<_> = manifest
        .images
        .iter()
        .filter(|e| opts.images.as_ref().is_none_or(|s| s.contains(&e.image)))
        .collect();
    // Every block's rays are checked before the first image is written: a corrupt row in
    // the last block must not leave a directory of renders that looks half done. One
    // block in memory at a time; reading a split twice costs little next to rendering it.
    for e in &entries {
        RayTable::load_range(
            &opts.split_dir,
            &manifest,
            e.ray_offset..e.ray_offset + e.ray_count,
        )?;
    }
    std::fs::create_dir_all(&opts.out_dir)
        .with_context(|| format!("cannot create {}", opts.out_dir.display()))?;
    let total_rays: usize = entries.iter().map(|e| e.ray_count).sum();
    let pb = crate::io::progress::bar(opts.progress, total_rays as u64, "render");
    let t0 = Instant::now();
    let mut files = Vec::new();
    let mut effect = GridEffect::default();
    for e in entries {
        // One image block at a time: memory stays bounded whatever the split size.
        let table = RayTable::load_range(
            &opts.split_dir,
            &manifest,
            e.ray_offset..e.ray_offset + e.ray_count,
        )?;
        let out = render_chunked(
            &nets,
            &meta.method,
            background,
            &table,
            0..e.ray_count,
            chunk,
            |n| pb.inc(n as u64),
        );
        files.extend(write_image(&opts.out_dir, e, &out)?);
        if let Some(grid) = &nets.occupancy {
            let e = grid_effect(grid, &meta.method, &table);
            effect.kept_span += e.kept_span;
            effect.occupied_untightened += e.occupied_untightened;
            effect.occupied_tightened += e.occupied_tightened;
        }
        // Image blocks differ in size; keep the tensor cache from holding one set each.
        release_cached_buffers();
    }
    pb.finish_and_clear();
    let seconds = t0.elapsed().as_secs_f64();
    for px in &opts.dump {
        files.push(dump_pixel(
            &nets,
            &meta,
            &opts.split_dir,
            &manifest,
            *px,
            &opts.out_dir,
        )?);
    }
    let summary = RenderSummary {
        method: meta.method.name.clone(),
        preset: meta.preset.name.clone(),
        files,
        rays: total_rays,
        seconds,
        rays_per_second: total_rays as f64 / seconds.max(1e-9),
        occupied_fraction: nets.occupancy.as_ref().map(|g| g.occupied_fraction()),
        kept_span: nets
            .occupancy
            .as_ref()
            .map(|_| effect.kept_span / total_rays.max(1) as f64),
        coarse_samples_occupied: nets.occupancy.as_ref().map(|_| OccupiedSamples {
            n_coarse: meta.method.samples.n_coarse,
            untightened: effect.occupied_untightened / total_rays.max(1) as f64,
            tightened: effect.occupied_tightened / total_rays.max(1) as f64,
        }),
    };
    crate::io::write_json(&crate::io::run_dir::render_summary(&opts.out_dir), &summary)?;
    Ok(summary)
}

/// `--images`: every index asked for must be an image of the split.
fn check_images_exist(opts: &RenderOptions, manifest: &SplitManifest) -> Result<()> {
    if let Some(wanted) = &opts.images {
        if let Some(bad) = wanted
            .iter()
            .find(|&&i| !manifest.images.iter().any(|e| e.image == i))
        {
            anyhow::bail!(
                "flag --images {bad}: the split {} has no image {bad}",
                opts.split_dir.display()
            );
        }
    }
    Ok(())
}

/// Writes the render of image `e` as `<name>_d<level>.exr` and its `.png` preview;
/// returns their paths, in that order.
fn write_image(out_dir: &Path, e: &ImageEntry, out: &PassOutput) -> Result<[PathBuf; 2]> {
    let (w, h) = (e.width as usize, e.height as usize);
    let encoded: Vec<[f32; 3]> = out
        .rgb
        .iter()
        .map(|p| p.map(|v| v.clamp(0.0, 1.0)))
        .collect();
    let stem = format!("{}_d{}", e.name, e.level);
    let exr = out_dir.join(format!("{stem}.exr"));
    image::write_exr(&exr, w, h, exr_channels(&encoded, out))?;
    let png = out_dir.join(format!("{stem}.png"));
    image::write_png_rgb_f32(&png, e.width, e.height, &encoded)?;
    Ok([exr, png])
}

/// The EXR's channels: R, G, B (the network's sRGB `encoded` colour decoded to linear
/// light), A (accumulated opacity) and Z (expected depth).
fn exr_channels(encoded: &[[f32; 3]], out: &PassOutput) -> Vec<ExrChannel<'static>> {
    let channel = |c: usize| {
        encoded
            .iter()
            .map(|p| image::srgb_to_linear(p[c]))
            .collect::<Vec<f32>>()
    };
    vec![
        ExrChannel {
            name: "R",
            values: channel(0),
        },
        ExrChannel {
            name: "G",
            values: channel(1),
        },
        ExrChannel {
            name: "B",
            values: channel(2),
        },
        ExrChannel {
            name: "A",
            values: out.acc.clone(),
        },
        ExrChannel {
            name: "Z",
            values: out.depth.clone(),
        },
    ]
}
