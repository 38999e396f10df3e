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

use crate::checkpoint;
use crate::image_io::{self, ExrChannel};
use crate::manifest::{RayTable, SplitManifest};
use crate::renderer::{self, Networks};
use crate::train::build_networks;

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
    pub progress: bool,
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct RenderSummary {
    pub method: String,
    pub preset: String,
    pub files: Vec<PathBuf>,
    pub rays: usize,
    pub seconds: f64,
    pub rays_per_second: f64,
}

/// Loads a checkpoint into freshly built networks; returns them with its metadata.
pub fn load_networks(path: &Path) -> Result<(Networks, checkpoint::CheckpointMeta)> {
    let meta = checkpoint::read_meta(path)?;
    let mut nets = build_networks(&meta.method, &meta.preset)?;
    checkpoint::load_into(path, &meta, &mut nets, None)?;
    Ok((nets, meta))
}

pub fn render(opts: &RenderOptions) -> Result<RenderSummary> {
    let (nets, meta) = load_networks(&opts.checkpoint)?;
    let manifest = SplitManifest::load(&opts.split_dir)?;
    let sampling = meta.preset.sampling_for(&meta.method.name);
    let chunk = opts.chunk_rays.unwrap_or(meta.preset.render.chunk_rays);
    let background = manifest.background.colour();
    std::fs::create_dir_all(&opts.out_dir).with_context(|| format!("cannot create {}", opts.out_dir.display()))?;

    let entries: Vec<_> = manifest
        .images
        .iter()
        .filter(|e| opts.images.as_ref().map_or(true, |s| s.contains(&e.image)))
        .collect();
    let total_rays: usize = entries.iter().map(|e| e.ray_count).sum();
    let pb = crate::progress::bar(opts.progress, total_rays as u64, "render");
    let t0 = Instant::now();
    let mut files = Vec::new();
    for e in entries {
        // One image block at a time: memory stays bounded whatever the split size.
        let table = RayTable::load_range(&opts.split_dir, &manifest, e.ray_offset..e.ray_offset + e.ray_count)?;
        let out = renderer::render_chunked(
            &nets,
            &meta.method,
            &sampling,
            background,
            &table,
            0..e.ray_count,
            chunk,
            |n| pb.inc(n as u64),
        );
        let (w, h) = (e.width as usize, e.height as usize);
        let encoded: Vec<[f32; 3]> = out.rgb.iter().map(|p| p.map(|v| v.clamp(0.0, 1.0))).collect();
        let channel = |c: usize| encoded.iter().map(|p| image_io::srgb_to_linear(p[c])).collect::<Vec<f32>>();
        let stem = format!("{}_d{}", e.name, e.level);
        let exr = opts.out_dir.join(format!("{stem}.exr"));
        image_io::write_exr(
            &exr,
            w,
            h,
            vec![
                ExrChannel { name: "R", values: channel(0) },
                ExrChannel { name: "G", values: channel(1) },
                ExrChannel { name: "B", values: channel(2) },
                ExrChannel { name: "A", values: out.acc.clone() },
                ExrChannel { name: "Z", values: out.depth.clone() },
            ],
        )?;
        let png = opts.out_dir.join(format!("{stem}.png"));
        image_io::write_png_rgb_f32(&png, e.width, e.height, &encoded)?;
        files.push(exr);
        files.push(png);
    }
    pb.finish_and_clear();
    let seconds = t0.elapsed().as_secs_f64();
    let summary = RenderSummary {
        method: meta.method.name.clone(),
        preset: meta.preset.name.clone(),
        files,
        rays: total_rays,
        seconds,
        rays_per_second: total_rays as f64 / seconds.max(1e-9),
    };
    crate::io::write_json(&opts.out_dir.join("render_summary.json"), &summary)?;
    Ok(summary)
}
