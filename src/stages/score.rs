//! The `score` stage: PSNR, SSIM and LPIPS of rendered images against a prepared split.
//!
//! For every (image, level) block of a split manifest, the render
//! `<render>/<name>_d<level>.exr` (linear RGB, plus A and Z which are ignored) is converted to
//! sRGB-encoded values clamped to [0, 1] and compared with the ground truth of that block in
//! the split's `rgb.npy` (sRGB-encoded, already composited on the background). Per-level
//! means are taken over images and "Avg" is the mean of the per-level means, as mipnerf's
//! evaluation does (docs/metrics.md, "Averages"). Results go to `scores.json` ([`Scores`]) and
//! `scores.md` ([`markdown_table`]), written atomically.
//!
//! A PSNR of identical images is +∞; it is stored in JSON as the string `"inf"` (JSON has no
//! infinity) and propagates to the means. SSIM is `null` for images smaller than the 11-px
//! SSIM window (and then so are the level mean and Avg), rather than failing the stage.
//!
//! LPIPS ([`crate::metrics::lpips`]) is computed when a network is given (`--lpips-weights`); its
//! backbone and weights are recorded in [`Scores::lpips`]. Without one every LPIPS value is
//! `null` and the table says `n/a`; an image smaller than the network takes (AlexNet: 31 px)
//! has `null` like SSIM's, shown as `—`.

use anyhow::{bail, Context, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::data::manifest::{ImageEntry, SplitManifest};
use crate::io::image::{linear_to_srgb, read_exr, read_png};
use crate::metrics;
use crate::metrics::lpips::LpipsNet;

/// Version of the `scores.json` layout.
pub const SCORES_VERSION: u32 = 1;

/// The scores of one rendered image at one pyramid level.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ImageScore {
    /// Index of the source image within the split.
    pub image: usize,
    /// Stem of the source file (`r_0`).
    pub name: String,
    pub level: u32,
    pub width: u32,
    pub height: u32,
    /// The render scored, relative to [`Scores::render`] (`r_0_d0.exr`).
    pub render_file: String,
    /// PSNR in dB (`"inf"` in JSON for a perfect render).
    #[serde(with = "metric_value")]
    pub psnr: f64,
    /// SSIM; `None` (`null`) if the image is smaller than the 11-px window.
    pub ssim: Option<f64>,
    /// LPIPS; `None` without weights or below the network's smallest input.
    #[serde(default)]
    pub lpips: Option<f64>,
    /// Ground-truth background pixels (coverage 0) and how many of them the render gets
    /// wrong by more than [`Scores::background_threshold`] ([`metrics::background_errors`]);
    /// `None` for a split prepared without coverage (`alpha.npy`).
    #[serde(default)]
    pub background_pixels: Option<u64>,
    #[serde(default)]
    pub background_off: Option<u64>,
}

/// Means over the images of one pyramid level.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct LevelScore {
    pub level: u32,
    /// Downsampling factor 2^level.
    pub factor: u32,
    /// Column label: `Full`, `1/2`, `1/4`, …
    pub label: String,
    pub num_images: usize,
    #[serde(with = "metric_value")]
    pub psnr: f64,
    pub ssim: Option<f64>,
    #[serde(default)]
    pub lpips: Option<f64>,
    /// Off background pixels over background pixels, pooled over the level's images;
    /// `None` where the level has no background pixels or the split no coverage.
    #[serde(default)]
    pub background_off_fraction: Option<f64>,
}

/// The metric values averaged over levels.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct MetricPair {
    #[serde(with = "metric_value")]
    pub psnr: f64,
    pub ssim: Option<f64>,
    #[serde(default)]
    pub lpips: Option<f64>,
}

/// Which LPIPS the scores hold.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct LpipsInfo {
    /// `alex` or `vgg` (the `lpips` package's `net=`).
    pub backbone: String,
    /// The weights file.
    pub weights: String,
    /// Set if the file holds seeded random weights: a check of the code path, not a
    /// perceptual distance.
    pub random_seed: Option<u64>,
}

impl LpipsInfo {
    pub fn of(net: &LpipsNet) -> LpipsInfo {
        LpipsInfo {
            backbone: net.backbone().name().to_string(),
            weights: match net.source() {
                crate::metrics::lpips::Source::File { path, .. } => path.clone(),
                crate::metrics::lpips::Source::Seed(s) => format!("seed {s}"),
            },
            random_seed: net.random_seed(),
        }
    }
}

/// Contents of `scores.json`: every image's scores, the per-level means and their average.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Scores {
    pub format_version: u32,
    /// Method name given with `--method`, if any.
    pub method: Option<String>,
    pub scene: String,
    pub split: String,
    /// The prepared split directory and the render directory, as given.
    pub prep: String,
    pub render: String,
    /// Per-level means, by increasing level.
    pub levels: Vec<LevelScore>,
    /// Mean of the per-level means (the study's "Avg").
    pub avg: MetricPair,
    /// The LPIPS network used; `None` (`null`): scored without LPIPS weights.
    #[serde(default)]
    pub lpips: Option<LpipsInfo>,
    /// Per (image, level), in manifest order (image-major).
    pub images: Vec<ImageScore>,
    /// The threshold of the background error (sRGB, max over channels); `None` when the
    /// split has no coverage.
    #[serde(default)]
    pub background_threshold: Option<f64>,
}

impl Scores {
    /// The name of this row in a table: the method if given, else the render directory.
    pub fn display_name(&self) -> String {
        self.method.clone().unwrap_or_else(|| self.render.clone())
    }
}

/// Label of a pyramid level's column: `Full` for factor 1, else `1/<factor>`.
pub fn level_label(factor: u32) -> String {
    if factor == 1 {
        "Full".to_string()
    } else {
        format!("1/{factor}")
    }
}

/// The render file that the `render` stage writes for one (image, level) block.
pub fn render_path(render_dir: &Path, entry: &ImageEntry) -> PathBuf {
    render_dir.join(format!("{}_d{}.exr", entry.name, entry.level))
}

// ------------------------------------------------------------------ image loading

/// Linear float channels → sRGB-encoded RGB clamped to [0, 1]. A NaN is an error naming `path`.
fn linear_channels_to_srgb(path: &Path, rgb: &[Vec<f32>]) -> Result<Vec<[f32; 3]>> {
    let n = rgb[0].len();
    let nan = rgb
        .iter()
        .map(|c| c.iter().filter(|v| v.is_nan()).count())
        .sum::<usize>();
    if nan > 0 {
        bail!(
            "{}: {nan} NaN values in R, G, B (a broken render; re-run `render`)",
            path.display()
        );
    }
    Ok((0..n)
        .map(|i| [0, 1, 2].map(|c| linear_to_srgb(rgb[c][i]).clamp(0.0, 1.0)))
        .collect())
}

/// Reads the R, G, B channels of an EXR (linear light) as sRGB-encoded values in [0, 1].
/// Other channels (A, Z) are ignored. Returns (width, height, pixels).
pub fn read_exr_srgb(path: &Path) -> Result<(usize, usize, Vec<[f32; 3]>)> {
    let (w, h, ch) = read_exr(path, &["R", "G", "B"])?;
    Ok((w, h, linear_channels_to_srgb(path, &ch)?))
}

/// Reads an image as sRGB-encoded RGB in [0, 1]: an `.exr` is linear light and converted
/// (its alpha is ignored: renders are already composited); anything else is read as a PNG,
/// whose straight alpha, if any, is composited over `background` (rgb·a + bg·(1 − a)).
pub fn read_image_srgb(path: &Path, background: f32) -> Result<(usize, usize, Vec<[f32; 3]>)> {
    if !path.is_file() {
        bail!("{}: no such file", path.display());
    }
    if path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("exr"))
    {
        return read_exr_srgb(path);
    }
    let img = read_png(path)?;
    let pixels = img
        .pixels
        .iter()
        .map(|p| [0, 1, 2].map(|c| p[c] * p[3] + background * (1.0 - p[3])))
        .collect();
    Ok((img.width as usize, img.height as usize, pixels))
}

/// The ground-truth colours of a split, read block by block from `rgb.npy` (a whole test
/// split at full resolution is gigabytes; one block is one image).
pub struct GroundTruth {
    path: PathBuf,
    /// `alpha.npy`, if the split was prepared with coverage.
    alpha: Option<PathBuf>,
}

impl GroundTruth {
    pub fn open(split_dir: &Path, m: &SplitManifest) -> Result<Self> {
        Ok(Self {
            path: m.array_path(split_dir, "rgb")?,
            alpha: if m.arrays.contains_key("alpha") {
                Some(m.array_path(split_dir, "alpha")?)
            } else {
                None
            },
        })
    }

    /// The coverage of rows `offset..offset + count`, if the split has it.
    pub fn alpha(&self, offset: usize, count: usize) -> Result<Option<Vec<f32>>> {
        match &self.alpha {
            Some(p) => {
                let alpha = crate::io::npy::read_rows::<f32>(p, 1, offset, count)?;
                crate::data::table_check::check_coverage(p, offset, &alpha)?;
                Ok(Some(alpha))
            }
            None => Ok(None),
        }
    }

    /// Rows `offset..offset + count` of the (N, 3) float32 table.
    pub fn block(&self, offset: usize, count: usize) -> Result<Vec<[f32; 3]>> {
        let v = crate::io::npy::read_rows::<f32>(&self.path, 3, offset, count)?;
        let px: Vec<[f32; 3]> = v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        crate::data::table_check::check_colours(&self.path, "rgb", offset, &px)?;
        Ok(px)
    }
}

// ------------------------------------------------------------------ scoring

/// PSNR, SSIM and LPIPS of one pair; SSIM is `None` below the 11-px window, LPIPS without
/// a network or below its smallest input.
fn psnr_ssim(
    pred: &[[f32; 3]],
    gt: &[[f32; 3]],
    width: usize,
    height: usize,
    lpips: Option<&LpipsNet>,
) -> Result<(f64, Option<f64>, Option<f64>)> {
    let psnr = metrics::psnr(pred, gt)?;
    let ssim = if width < metrics::SSIM_WINDOW || height < metrics::SSIM_WINDOW {
        None
    } else {
        Some(metrics::ssim(pred, gt, width, height)?)
    };
    let lpips = match lpips {
        Some(net) if width.min(height) >= net.min_side() => {
            Some(net.distance(pred, gt, width, height)?)
        }
        _ => None,
    };
    Ok((psnr, ssim, lpips))
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    s / n as f64
}

/// Mean of optional values: `None` if any is `None` (a partial mean would not be comparable).
fn mean_opt(values: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let v: Option<Vec<f64>> = values.collect();
    v.map(|v| mean(v.into_iter()))
}

fn score_entry(
    gt: &GroundTruth,
    render_dir: &Path,
    e: &ImageEntry,
    lpips: Option<&LpipsNet>,
) -> Result<ImageScore> {
    let path = render_path(render_dir, e);
    let (w, h, pred) = read_exr_srgb(&path)?;
    if (w, h) != (e.width as usize, e.height as usize) {
        bail!(
            "{}: render is {w}×{h} but image {} level {} of the split is {}×{}",
            path.display(),
            e.name,
            e.level,
            e.width,
            e.height
        );
    }
    let truth = gt.block(e.ray_offset, e.ray_count)?;
    let (psnr, ssim, lpips) = psnr_ssim(&pred, &truth, w, h, lpips)
        .with_context(|| format!("scoring {}", path.display()))?;
    let (background_pixels, background_off) = background_of(gt, e, &pred, &truth)?;
    Ok(ImageScore {
        image: e.image,
        name: e.name.clone(),
        level: e.level,
        width: e.width,
        height: e.height,
        render_file: path
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned()),
        psnr,
        ssim,
        lpips,
        background_pixels,
        background_off,
    })
}

/// The background error counts of one block ([`metrics::background_errors`] at
/// [`metrics::BACKGROUND_THRESHOLD`]); `None` without coverage.
fn background_of(
    gt: &GroundTruth,
    e: &ImageEntry,
    pred: &[[f32; 3]],
    truth: &[[f32; 3]],
) -> Result<(Option<u64>, Option<u64>)> {
    let Some(alpha) = gt.alpha(e.ray_offset, e.ray_count)? else {
        return Ok((None, None));
    };
    let px = metrics::background_errors(pred, truth, &alpha, metrics::BACKGROUND_THRESHOLD)?;
    let (n, off) = metrics::background_counts(&px);
    Ok((Some(n), Some(off)))
}

/// Scores every (image, level) render of `render_dir` against the prepared split in
/// `split_dir`. Fails, naming the file and the stage to run, if the split or any render is
/// missing, or if a render has the wrong size. LPIPS is computed with `lpips` if given.
pub fn score_split(
    split_dir: &Path,
    render_dir: &Path,
    method: Option<&str>,
    lpips: Option<&LpipsNet>,
) -> Result<Scores> {
    let m = SplitManifest::load(split_dir)?;
    if m.images.is_empty() {
        bail!(
            "{}: the split has no images",
            SplitManifest::path(split_dir).display()
        );
    }
    if !render_dir.is_dir() {
        bail!(
            "{}: no render directory (run `render` for split '{}' first)",
            render_dir.display(),
            m.split
        );
    }
    // All missing renders up front, in manifest order, so the message is deterministic.
    let missing: Vec<PathBuf> = m
        .images
        .iter()
        .map(|e| render_path(render_dir, e))
        .filter(|p| !p.is_file())
        .collect();
    if let Some(first) = missing.first() {
        let more = match missing.len() {
            1 => String::new(),
            n => format!(" (and {} more of {})", n - 1, m.images.len()),
        };
        bail!(
            "{}: render not found{more}; run `render` for split '{}' first",
            first.display(),
            m.split
        );
    }
    let gt = GroundTruth::open(split_dir, &m)?;
    let results: Vec<Result<ImageScore>> = m
        .images
        .par_iter()
        .map(|e| score_entry(&gt, render_dir, e, lpips))
        .collect();
    let images = results.into_iter().collect::<Result<Vec<_>>>()?;
    let render = render_dir.display().to_string();
    Ok(summarize(&m, split_dir, render, method, lpips, images))
}

/// The scores of a render with nothing in it: every pixel the scene's background (black
/// where it has none), what a collapsed run scores. The reference row of `compare.md`.
pub fn score_background(split_dir: &Path) -> Result<Scores> {
    let m = SplitManifest::load(split_dir)?;
    let gt = GroundTruth::open(split_dir, &m)?;
    let bg = m.background.colour().unwrap_or(0.0);
    let results: Vec<Result<ImageScore>> = m
        .images
        .par_iter()
        .map(|e| {
            let truth = gt.block(e.ray_offset, e.ray_count)?;
            let pred = vec![[bg; 3]; truth.len()];
            let (w, h) = (e.width as usize, e.height as usize);
            let (psnr, ssim, lpips) = psnr_ssim(&pred, &truth, w, h, None)?;
            let (background_pixels, background_off) = background_of(&gt, e, &pred, &truth)?;
            Ok(ImageScore {
                image: e.image,
                name: e.name.clone(),
                level: e.level,
                width: e.width,
                height: e.height,
                render_file: String::new(),
                psnr,
                ssim,
                lpips,
                background_pixels,
                background_off,
            })
        })
        .collect();
    let images = results.into_iter().collect::<Result<Vec<_>>>()?;
    let label = "background only".to_string();
    Ok(summarize(
        &m,
        split_dir,
        label.clone(),
        Some(&label),
        None,
        images,
    ))
}

/// Per-level means of image scores and their average, as [`Scores`].
fn summarize(
    m: &SplitManifest,
    split_dir: &Path,
    render: String,
    method: Option<&str>,
    lpips: Option<&LpipsNet>,
    images: Vec<ImageScore>,
) -> Scores {
    let mut level_ids: Vec<u32> = images.iter().map(|s| s.level).collect();
    level_ids.sort_unstable();
    level_ids.dedup();
    let levels: Vec<LevelScore> = level_ids
        .iter()
        .map(|&level| {
            let of_level = || images.iter().filter(move |s| s.level == level);
            let factor = m
                .levels
                .iter()
                .find(|l| l.level == level)
                .map_or(1u32 << level.min(31), |l| l.factor);
            LevelScore {
                level,
                factor,
                label: level_label(factor),
                num_images: of_level().count(),
                psnr: mean(of_level().map(|s| s.psnr)),
                ssim: mean_opt(of_level().map(|s| s.ssim)),
                lpips: mean_opt(of_level().map(|s| s.lpips)),
                background_off_fraction: pooled_fraction(of_level()),
            }
        })
        .collect();
    let avg = MetricPair {
        psnr: mean(levels.iter().map(|l| l.psnr)),
        ssim: mean_opt(levels.iter().map(|l| l.ssim)),
        lpips: mean_opt(levels.iter().map(|l| l.lpips)),
    };
    Scores {
        format_version: SCORES_VERSION,
        method: method.map(str::to_string),
        scene: m.scene.clone(),
        split: m.split.clone(),
        prep: split_dir.display().to_string(),
        render,
        levels,
        avg,
        lpips: lpips.map(LpipsInfo::of),
        background_threshold: images
            .iter()
            .any(|s| s.background_pixels.is_some())
            .then_some(metrics::BACKGROUND_THRESHOLD as f64),
        images,
    }
}

/// Σ off / Σ background pixels over `images`; `None` if any image lacks the counts or
/// there are no background pixels.
fn pooled_fraction<'a>(images: impl Iterator<Item = &'a ImageScore>) -> Option<f64> {
    let (mut n, mut off) = (0u64, 0u64);
    for s in images {
        n += s.background_pixels?;
        off += s.background_off?;
    }
    (n > 0).then(|| off as f64 / n as f64)
}

/// Writes `scores.json` and `scores.md` into `out_dir` (atomically); returns their paths.
pub fn write_scores(out_dir: &Path, scores: &Scores) -> Result<(PathBuf, PathBuf)> {
    let json = out_dir.join("scores.json");
    let md = out_dir.join("scores.md");
    crate::io::write_json(&json, scores)?;
    let text = format!(
        "# Scores: scene {}, split {}\n\nRender `{}`, ground truth `{}`. PSNR in dB; \
         SSIM as mipnerf (11-tap Gaussian, σ = 1.5); {}. \
         Avg = mean of the per-level means.\n\n{}",
        scores.scene,
        scores.split,
        scores.render,
        scores.prep,
        lpips_sentence(&[scores]),
        markdown_table(&[(scores.display_name(), scores)])
    );
    crate::io::write_bytes_atomic(&md, text.as_bytes())?;
    Ok((json, md))
}

/// Reads a `scores.json` written by [`write_scores`].
pub fn load_scores(path: &Path) -> Result<Scores> {
    let s: Scores = crate::io::read_json(path)?;
    if s.format_version != SCORES_VERSION {
        bail!(
            "{}: format_version {}, expected {}",
            path.display(),
            s.format_version,
            SCORES_VERSION
        );
    }
    Ok(s)
}

fn fmt_psnr(v: Option<f64>) -> String {
    match v {
        Some(v) if v == f64::INFINITY => "inf".to_string(),
        Some(v) => format!("{v:.3}"),
        None => "—".to_string(),
    }
}

fn fmt_ssim(v: Option<f64>) -> String {
    v.map_or("—".to_string(), |v| format!("{v:.4}"))
}

/// The LPIPS networks of `rows` (backbone, random seed), deduplicated, in row order.
fn lpips_nets<'a>(rows: impl IntoIterator<Item = &'a Scores>) -> Vec<(&'a str, Option<u64>)> {
    let mut nets: Vec<(&str, Option<u64>)> = Vec::new();
    for n in rows.into_iter().filter_map(|s| s.lpips.as_ref()) {
        if !nets.contains(&(n.backbone.as_str(), n.random_seed)) {
            nets.push((n.backbone.as_str(), n.random_seed));
        }
    }
    nets
}

fn backbone_label(name: &str) -> &str {
    crate::metrics::lpips::Backbone::from_name(name).map_or(name, |b| b.label())
}

/// The LPIPS block's label: `LPIPS-AlexNet↓` (lower is better), `(random weights)` when
/// the weights are the seeded ones, `LPIPS↓` without weights or with mixed networks.
fn lpips_label(rows: &[(String, &Scores)]) -> String {
    match lpips_nets(rows.iter().map(|(_, s)| *s)).as_slice() {
        [(b, None)] => format!("LPIPS-{}↓", backbone_label(b)),
        [(b, Some(_))] => format!("LPIPS-{}↓ (random weights)", backbone_label(b)),
        _ => "LPIPS↓".to_string(),
    }
}

/// A sentence on the LPIPS of `rows` for the text above a table.
pub fn lpips_sentence(rows: &[&Scores]) -> String {
    let nets = lpips_nets(rows.iter().copied());
    let without = rows.iter().any(|s| s.lpips.is_none());
    let mut parts: Vec<String> = nets
        .iter()
        .map(|&(b, seed)| {
            let min = crate::metrics::lpips::Backbone::from_name(b).map_or(0, |b| b.min_side());
            match seed {
                None => format!(
                    "LPIPS with the {} backbone (lpips 0.1; — below {min} px)",
                    backbone_label(b)
                ),
                Some(s) => format!(
                    "LPIPS with the {} backbone and RANDOM weights (seed {s}): \
                     a check of the computation, not a perceptual score (— below {min} px)",
                    backbone_label(b)
                ),
            }
        })
        .collect();
    if without {
        parts.push(
            "LPIPS n/a: scored without LPIPS weights (make lpips-weights, then rescore)".into(),
        );
    }
    format!("{}; lower is better", parts.join("; "))
}

/// A Markdown table in the study's layout, one row per (name, scores):
/// `Method | PSNR Full | 1/2 | 1/4 | 1/8 | Avg | SSIM Full | … | Avg |
/// LPIPS-AlexNet↓ Full | … | Avg`.
/// The level columns are the union of the rows' levels (a row without a level shows "—");
/// each row's Avg is its own mean over its levels. PSNR has 3 decimals, SSIM and LPIPS 4;
/// a row scored without LPIPS weights shows `n/a` in the LPIPS block.
pub fn markdown_table(rows: &[(String, &Scores)]) -> String {
    // Level → factor, over all rows, by increasing level.
    let mut cols: Vec<(u32, u32)> = rows
        .iter()
        .flat_map(|(_, s)| s.levels.iter().map(|l| (l.level, l.factor)))
        .collect();
    cols.sort_unstable();
    cols.dedup_by_key(|c| c.0);
    let labels: Vec<String> = cols.iter().map(|&(_, f)| level_label(f)).collect();
    let block = |metric: &str| -> Vec<String> {
        let mut v: Vec<String> = labels
            .iter()
            .enumerate()
            .map(|(i, l)| {
                if i == 0 {
                    format!("{metric} {l}")
                } else {
                    l.clone()
                }
            })
            .collect();
        v.push(if labels.is_empty() {
            format!("{metric} Avg")
        } else {
            "Avg".to_string()
        });
        v
    };
    let mut header = vec!["Method".to_string()];
    header.extend(block("PSNR"));
    header.extend(block("SSIM"));
    header.extend(block(&lpips_label(rows)));
    let mut out = format!("| {} |\n", header.join(" | "));
    out.push_str(&format!("|---|{}\n", "---:|".repeat(header.len() - 1)));
    for (name, s) in rows {
        let level = |l: u32| s.levels.iter().find(|x| x.level == l);
        let mut cells = vec![name.replace('|', "\\|")];
        cells.extend(
            cols.iter()
                .map(|&(l, _)| fmt_psnr(level(l).map(|x| x.psnr))),
        );
        cells.push(fmt_psnr(Some(s.avg.psnr)));
        cells.extend(
            cols.iter()
                .map(|&(l, _)| fmt_ssim(level(l).and_then(|x| x.ssim))),
        );
        cells.push(fmt_ssim(s.avg.ssim));
        if s.lpips.is_some() {
            cells.extend(
                cols.iter()
                    .map(|&(l, _)| fmt_ssim(level(l).and_then(|x| x.lpips))),
            );
            cells.push(fmt_ssim(s.avg.lpips));
        } else {
            cells.extend(std::iter::repeat_n("n/a".to_string(), cols.len() + 1));
        }
        out.push_str(&format!("| {} |\n", cells.join(" | ")));
    }
    out
}

// ------------------------------------------------------------------ single pair

/// Scores of a single prediction / ground-truth pair.
#[derive(Clone, Debug, PartialEq)]
pub struct PairScore {
    pub width: usize,
    pub height: usize,
    pub psnr: f64,
    /// `None` if the images are smaller than the 11-px SSIM window.
    pub ssim: Option<f64>,
    /// `None` without a network or below its smallest input.
    pub lpips: Option<f64>,
}

/// Scores one pair of image files (see [`read_image_srgb`] for the formats): `background`
/// (0 or 1) is what PNG alpha is composited over. The sizes must match. LPIPS is computed
/// with `lpips` if given.
pub fn score_pair(
    pred: &Path,
    gt: &Path,
    background: f32,
    lpips: Option<&LpipsNet>,
) -> Result<PairScore> {
    let (pw, ph, p) = read_image_srgb(pred, background)?;
    let (gw, gh, g) = read_image_srgb(gt, background)?;
    if (pw, ph) != (gw, gh) {
        bail!(
            "{} is {pw}×{ph} but {} is {gw}×{gh}: sizes must match",
            pred.display(),
            gt.display()
        );
    }
    let (psnr, ssim, lpips) = psnr_ssim(&p, &g, pw, ph, lpips)
        .with_context(|| format!("scoring {} against {}", pred.display(), gt.display()))?;
    Ok(PairScore {
        width: pw,
        height: ph,
        psnr,
        ssim,
        lpips,
    })
}

/// serde for metric values that may be ±∞ or NaN: finite values are JSON numbers, the others
/// the strings `"inf"`, `"-inf"`, `"nan"` (serde_json would write `null` and fail to read it).
mod metric_value {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else if v.is_nan() {
            s.serialize_str("nan")
        } else if *v > 0.0 {
            s.serialize_str("inf")
        } else {
            s.serialize_str("-inf")
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum V {
            Num(f64),
            Str(String),
        }
        match V::deserialize(d)? {
            V::Num(x) => Ok(x),
            V::Str(s) => match s.as_str() {
                "inf" => Ok(f64::INFINITY),
                "-inf" => Ok(f64::NEG_INFINITY),
                "nan" => Ok(f64::NAN),
                other => Err(serde::de::Error::custom(format!(
                    "expected a number, \"inf\", \"-inf\" or \"nan\", got \"{other}\""
                ))),
            },
        }
    }
}
