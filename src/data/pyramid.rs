//! The multiscale pyramid: levels j = 0..L−1 (full, 1/2, 1/4, 1/8 for L = 4) of one image.
//!
//! Level j has size W/2^j × H/2^j, focal f/2^j and principal point (W/2^j)/2, so its pixel
//! i covers full-resolution pixels 2^j·i .. 2^j·(i+1) and its centre 2^j(i+0.5) is the
//! centre of that block: the levels are aligned. Its rays carry the loss multiplier 4^j, so
//! that each scale has the same total weight (both: docs/conventions.md, "Multiscale
//! pyramid").
//!
//! Two ways of making the levels ([`Mode`]):
//! - **exact** (default): each level is the true area average of the full image as a
//!   camera with bigger pixels would see it. Colour is converted to linear light and
//!   premultiplied by alpha; premultiplied colour and alpha are box-averaged over
//!   2^j×2^j blocks (in f64); the result is composited over the scene background in linear
//!   light (with no background it is un-premultiplied where alpha > 0), re-encoded to sRGB
//!   and rounded to 8 bits. The target is that 8-bit value / 255.
//! - **mipnerf**: Mip-NeRF's `convert_blender_data.py`, reproduced bit for bit: straight
//!   RGBA floats k/255 (f32), each level the 2×2 mean of the previous level's float image,
//!   every channel on its own, in numpy's f32 order ((a00 + a01) + a10) + a11, then × 1/4;
//!   saved as `uint8(v·255)`, i.e. truncated. Compositing happens when the level is loaded:
//!   target = rgb·a + bg·(1 − a) of the quantised level / 255, in f32.
//!
//! The modes differ (see [`compare_modes`]): mipnerf averages sRGB-encoded values instead of
//! light, averages straight rather than premultiplied colour — so at silhouettes whatever
//! colour the transparent pixels hold (black in most renders) bleeds into the edge and
//! darkens it on a white background — composites in sRGB space, and floors (a −0.5/255 bias).

use anyhow::{bail, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::OnceLock;

use crate::config::Background;
use crate::data::manifest::LevelInfo;
use crate::data::DatasetSplit;
use crate::io::image::{write_png_rgb8, write_png_rgba8, RgbaImage};

/// Mip-NeRF's number of levels (800, 400, 200, 100 px).
pub const DEFAULT_LEVELS: u32 = 4;
/// Largest number of levels (`level` is stored as uint8; 2^7 = 128 px blocks is plenty).
pub const MAX_LEVELS: u32 = 8;

/// How the lower levels are made. See the module documentation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// True area average of premultiplied linear light, composited, sRGB, rounded.
    Exact,
    /// Mip-NeRF's converter: iterated 2×2 means of straight sRGB RGBA, truncated to 8 bits.
    Mipnerf,
}

impl Mode {
    /// The name used on the command line and in the manifest (`exact`, `mipnerf`).
    pub fn name(self) -> &'static str {
        match self {
            Mode::Exact => "exact",
            Mode::Mipnerf => "mipnerf",
        }
    }
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Downsampling factor of level j: 2^j.
pub fn factor(level: u32) -> u32 {
    1 << level
}

/// Focal length in pixels at level j: f / 2^j.
pub fn level_focal(focal: f32, level: u32) -> f32 {
    focal / factor(level) as f32
}

/// Loss multiplier of level j: 4^j, the number of full-resolution pixels a level-j pixel
/// covers, so each scale's rays carry the same total weight.
pub fn lossmult(level: u32) -> f32 {
    (factor(level) * factor(level)) as f32
}

/// Size of level j: (W / 2^j, H / 2^j).
pub fn level_size(width: u32, height: u32, level: u32) -> (u32, u32) {
    (width >> level, height >> level)
}

/// The manifest's description of `levels` levels.
pub fn level_infos(levels: u32) -> Vec<LevelInfo> {
    (0..levels)
        .map(|j| LevelInfo {
            level: j,
            factor: factor(j),
            lossmult: lossmult(j),
        })
        .collect()
}

/// One level of one image.
#[derive(Clone, Debug)]
pub struct Level {
    pub level: u32,
    pub width: u32,
    pub height: u32,
    /// Ground truth and training target per pixel, row-major: sRGB-encoded, composited
    /// over the background, in [0, 1]. Exactly what `rgb.npy` holds for these rays.
    pub rgb: Vec<[f32; 3]>,
    /// Coverage per pixel: exact mode the area-mean alpha, mipnerf mode the quantised alpha / 255.
    pub alpha: Vec<f32>,
    /// The level as saved for inspection, 8 bits, row-major, interleaved: RGB composited
    /// (exact) or straight RGBA (mipnerf, as the reference writes it).
    pub bytes: Vec<u8>,
    /// 3 (RGB) or 4 (RGBA).
    pub channels: u8,
}

impl Level {
    /// Writes [`Level::bytes`] as a PNG, atomically.
    pub fn write_png(&self, path: &Path) -> Result<()> {
        match self.channels {
            3 => write_png_rgb8(path, self.width, self.height, &self.bytes),
            _ => write_png_rgba8(path, self.width, self.height, &self.bytes),
        }
    }
}

/// Builds `levels` levels of `img` in the given mode. The size must be divisible by 2^(levels−1).
pub fn build(
    img: &RgbaImage,
    levels: u32,
    mode: Mode,
    background: Background,
) -> Result<Vec<Level>> {
    if !(1..=MAX_LEVELS).contains(&levels) {
        bail!("{levels} pyramid levels: expected 1 to {MAX_LEVELS}");
    }
    let k = factor(levels - 1);
    if !img.width.is_multiple_of(k)
        || !img.height.is_multiple_of(k)
        || img.pixels.len() != (img.width * img.height) as usize
    {
        bail!(
            "a {}×{} image cannot make {levels} pyramid levels: its size must be divisible by {k}",
            img.width,
            img.height
        );
    }
    Ok(match mode {
        Mode::Exact => build_exact(img, levels, background),
        Mode::Mipnerf => build_mipnerf(img, levels, background),
    })
}

// ------------------------------------------------------------------ exact mode

/// sRGB-encoded → linear light, in f64 (IEC 61966-2-1, as `image::srgb_to_linear`).
pub fn srgb_to_linear_f64(c: f64) -> f64 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Linear light → sRGB-encoded, in f64; negative input gives 0.
pub fn linear_to_srgb_f64(l: f64) -> f64 {
    if l <= 0.003_130_8 {
        12.92 * l.max(0.0)
    } else {
        1.055 * l.powf(1.0 / 2.4) - 0.055
    }
}

/// Linear value of every code of an 8- or 16-bit channel (`read_png` gives code / (2^bits − 1)).
fn decode_lut(bit_depth: u8) -> &'static [f64] {
    static LUT8: OnceLock<Vec<f64>> = OnceLock::new();
    static LUT16: OnceLock<Vec<f64>> = OnceLock::new();
    let make = |max: usize| {
        (0..=max)
            .map(|k| srgb_to_linear_f64(k as f64 / max as f64))
            .collect::<Vec<_>>()
    };
    if bit_depth == 16 {
        LUT16.get_or_init(|| make(65535))
    } else {
        LUT8.get_or_init(|| make(255))
    }
}

/// Linear light → the nearest 8-bit sRGB code, i.e. round(255 · linear_to_srgb(l)) for l
/// clamped to [0, 1], without a `powf`: the code is the number of rounding thresholds
/// (the linear values of codes k + 0.5) at or below l, found by binary search.
pub fn encode_u8(l: f64) -> u8 {
    static THRESHOLDS: OnceLock<Vec<f64>> = OnceLock::new();
    let t = THRESHOLDS.get_or_init(|| {
        (0..255)
            .map(|k| srgb_to_linear_f64((k as f64 + 0.5) / 255.0))
            .collect()
    });
    t.partition_point(|&x| x <= l) as u8
}

fn build_exact(img: &RgbaImage, levels: u32, background: Background) -> Vec<Level> {
    let lut = decode_lut(img.bit_depth);
    let max = (lut.len() - 1) as f32;
    // Values from read_png are codes / max: look them up; anything else (an image made in
    // memory) is converted directly.
    let lin = |v: f32| {
        let code = (v.clamp(0.0, 1.0) * max).round();
        if code / max == v {
            lut[code as usize]
        } else {
            srgb_to_linear_f64(v.clamp(0.0, 1.0) as f64)
        }
    };
    // Premultiplied linear RGB and alpha.
    let mut premul: Vec<[f64; 4]> = img
        .pixels
        .par_iter()
        .map(|p| {
            let a = p[3] as f64;
            [lin(p[0]) * a, lin(p[1]) * a, lin(p[2]) * a, a]
        })
        .collect();
    // With no background, where a whole block is transparent, the straight mean is the
    // only colour there is.
    let mut straight: Option<Vec<[f64; 4]>> = background.colour().is_none().then(|| {
        img.pixels
            .par_iter()
            .map(|p| [lin(p[0]), lin(p[1]), lin(p[2]), 0.0])
            .collect()
    });
    let bg = background.colour().map(|c| srgb_to_linear_f64(c as f64));
    let (mut w, mut h) = (img.width as usize, img.height as usize);
    let mut out = Vec::with_capacity(levels as usize);
    for j in 0..levels {
        if j > 0 {
            premul = down2_f64(&premul, w, h);
            straight = straight.map(|s| down2_f64(&s, w, h));
            w /= 2;
            h /= 2;
        }
        let px: Vec<([u8; 3], f32)> = premul
            .par_iter()
            .enumerate()
            .map(|(i, p)| {
                let a = p[3];
                let c = |k: usize| match bg {
                    Some(b) => p[k] + b * (1.0 - a),
                    None if a > 0.0 => p[k] / a,
                    None => straight.as_ref().map_or(0.0, |s| s[i][k]),
                };
                let q = |k: usize| encode_u8(c(k));
                ([q(0), q(1), q(2)], a as f32)
            })
            .collect();
        out.push(Level {
            level: j,
            width: w as u32,
            height: h as u32,
            rgb: px
                .iter()
                .map(|(q, _)| q.map(|v| v as f32 / 255.0))
                .collect(),
            alpha: px.iter().map(|(_, a)| *a).collect(),
            bytes: px.iter().flat_map(|(q, _)| *q).collect(),
            channels: 3,
        });
    }
    out
}

/// Area average over k×k blocks (what a camera with k× bigger pixels sees), of
/// premultiplied linear light, returned as straight sRGB in [0, 1] (not quantised).
/// Used where a capture has no pre-shrunk `images_k/` folder. Sizes not divisible by
/// k drop the last partial block, as integer division of the size does.
pub fn shrink(img: &RgbaImage, k: u32) -> RgbaImage {
    let (k, w, h) = (k as usize, img.width as usize, img.height as usize);
    let (w2, h2) = (w / k, h / k);
    let lin = |v: f32| srgb_to_linear_f64(v.clamp(0.0, 1.0) as f64);
    let mut pixels = vec![[0f32; 4]; w2 * h2];
    pixels
        .par_chunks_mut(w2.max(1))
        .take(h2)
        .enumerate()
        .for_each(|(y, row)| {
            for (x, out) in row.iter_mut().enumerate() {
                let mut acc = [0f64; 4];
                for dy in 0..k {
                    for dx in 0..k {
                        let p = img.pixels[(k * y + dy) * w + k * x + dx];
                        let a = p[3] as f64;
                        for c in 0..3 {
                            acc[c] += lin(p[c]) * a;
                        }
                        acc[3] += a;
                    }
                }
                let a = acc[3] / (k * k) as f64;
                for c in 0..3 {
                    let straight = if acc[3] > 0.0 { acc[c] / acc[3] } else { 0.0 };
                    out[c] = linear_to_srgb_f64(straight) as f32;
                }
                out[3] = a as f32;
            }
        });
    RgbaImage {
        width: w2 as u32,
        height: h2 as u32,
        pixels,
        bit_depth: img.bit_depth,
        had_alpha: img.had_alpha,
    }
}

/// The top-left `width`×`height` of an image (unchanged when it is that size already).
pub fn crop(img: RgbaImage, width: u32, height: u32) -> RgbaImage {
    if (img.width, img.height) == (width, height) {
        return img;
    }
    let w = img.width as usize;
    let pixels = (0..height as usize)
        .flat_map(|y| img.pixels[y * w..y * w + width as usize].iter().copied())
        .collect();
    RgbaImage {
        width,
        height,
        pixels,
        ..img
    }
}

/// Each 2×2 block of a row-major w×h image (w, h even) reduced by `mean(a00, a01, a10, a11)`
/// per channel, rows in parallel: the one walk both pyramid modes share (they differ in
/// precision and summation order, which `mean` fixes).
fn down2_with<T>(
    src: &[[T; 4]],
    w: usize,
    h: usize,
    mean: impl Fn(T, T, T, T) -> T + Sync,
) -> Vec<[T; 4]>
where
    T: Copy + Default + Send + Sync,
{
    let (w2, h2) = (w / 2, h / 2);
    let mut dst = vec![[T::default(); 4]; w2 * h2];
    dst.par_chunks_mut(w2.max(1))
        .take(h2)
        .enumerate()
        .for_each(|(y, row)| {
            let (r0, r1) = (
                &src[2 * y * w..(2 * y + 1) * w],
                &src[(2 * y + 1) * w..(2 * y + 2) * w],
            );
            for (x, d) in row.iter_mut().enumerate() {
                for c in 0..4 {
                    d[c] = mean(
                        r0[2 * x][c],
                        r0[2 * x + 1][c],
                        r1[2 * x][c],
                        r1[2 * x + 1][c],
                    );
                }
            }
        });
    dst
}

/// 2×2 box mean of a row-major w×h image (w, h even), in f64.
fn down2_f64(src: &[[f64; 4]], w: usize, h: usize) -> Vec<[f64; 4]> {
    down2_with(src, w, h, |a, b, c, d| 0.25 * (a + b + c + d))
}

// ------------------------------------------------------------------ mipnerf mode

/// Mip-NeRF's `down2`: numpy's float32 `mean` over each 2×2 block, which accumulates
/// ((a00 + a01) + a10) + a11 and divides by 4 (checked against numpy 2.4 on 800×800).
pub fn down2_mipnerf(src: &[[f32; 4]], w: usize, h: usize) -> Vec<[f32; 4]> {
    down2_with(src, w, h, |a, b, c, d| (((a + b) + c) + d) * 0.25)
}

/// `np.uint8(v * 255)`: truncation (v is in [0, 1]; NaN → 0).
pub fn quantise_floor(v: f32) -> u8 {
    (v * 255.0) as u8
}

fn build_mipnerf(img: &RgbaImage, levels: u32, background: Background) -> Vec<Level> {
    let bg = background.colour();
    let (mut w, mut h) = (img.width as usize, img.height as usize);
    let mut cur: Vec<[f32; 4]> = img.pixels.clone();
    let mut out = Vec::with_capacity(levels as usize);
    for j in 0..levels {
        if j > 0 {
            cur = down2_mipnerf(&cur, w, h);
            w /= 2;
            h /= 2;
        }
        let q: Vec<[u8; 4]> = cur.par_iter().map(|p| p.map(quantise_floor)).collect();
        let rgb = q
            .par_iter()
            .map(|p| {
                let [r, g, b, a] = p.map(|v| v as f32 / 255.0);
                // The loader's composite, f32, in this order: rgb·a + (1 − a) for white.
                match bg {
                    Some(c) => [r, g, b].map(|v| v * a + c * (1.0 - a)),
                    None => [r, g, b],
                }
            })
            .collect();
        out.push(Level {
            level: j,
            width: w as u32,
            height: h as u32,
            rgb,
            alpha: q.iter().map(|p| p[3] as f32 / 255.0).collect(),
            bytes: q.iter().flatten().copied().collect(),
            channels: 4,
        });
    }
    out
}

// ------------------------------------------------------------------ comparison

/// Squared and signed differences (mipnerf − exact) over a set of pixels, all 3 channels.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RegionStats {
    /// Number of pixels (each with 3 channel values).
    pub pixels: u64,
    pub sum_sq: f64,
    pub sum_diff: f64,
    pub max_abs: f64,
}

impl RegionStats {
    fn add(&mut self, a: &[f32; 3], b: &[f32; 3]) {
        self.pixels += 1;
        for k in 0..3 {
            let d = a[k] as f64 - b[k] as f64;
            self.sum_sq += d * d;
            self.sum_diff += d;
            self.max_abs = self.max_abs.max(d.abs());
        }
    }

    /// Mean squared difference per channel value, in [0, 1] units.
    pub fn mse(&self) -> f64 {
        if self.pixels == 0 {
            0.0
        } else {
            self.sum_sq / (3 * self.pixels) as f64
        }
    }

    /// PSNR with peak 1 (∞ when identical, NaN for an empty region).
    pub fn psnr(&self) -> f64 {
        if self.pixels == 0 {
            f64::NAN
        } else {
            -10.0 * self.mse().log10()
        }
    }

    /// Mean signed difference mipnerf − exact, in 8-bit code units (negative: mipnerf darker).
    pub fn mean_diff_codes(&self) -> f64 {
        if self.pixels == 0 {
            0.0
        } else {
            255.0 * self.sum_diff / (3 * self.pixels) as f64
        }
    }
}

/// One level's differences, overall and by region of the exact coverage: opaque
/// (alpha = 1), silhouette (0 < alpha < 1: the block straddles an edge) and transparent.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LevelComparison {
    pub level: u32,
    pub all: RegionStats,
    pub opaque: RegionStats,
    pub silhouette: RegionStats,
    pub transparent: RegionStats,
}

/// How far the two modes' ground truths are apart on a split.
#[derive(Clone, Debug, PartialEq)]
pub struct ModeComparison {
    pub split: String,
    pub images: usize,
    pub width: u32,
    pub height: u32,
    pub background: Background,
    /// Source pixels with alpha = 0, and their mean stored RGB (sRGB-encoded): the colour
    /// straight-alpha averaging mixes into silhouettes.
    pub transparent_pixels: u64,
    pub source_pixels: u64,
    pub transparent_rgb_mean: [f64; 3],
    pub levels: Vec<LevelComparison>,
}

/// Adds one image's differences (`mipnerf` − `exact`, level by level) to `acc`.
pub fn accumulate_comparison(exact: &[Level], mipnerf: &[Level], acc: &mut Vec<LevelComparison>) {
    if acc.len() < exact.len() {
        acc.resize(exact.len(), LevelComparison::default());
    }
    for ((e, m), c) in exact.iter().zip(mipnerf).zip(acc.iter_mut()) {
        c.level = e.level;
        for i in 0..e.rgb.len().min(m.rgb.len()) {
            c.all.add(&m.rgb[i], &e.rgb[i]);
            let region = match e.alpha[i] {
                a if a >= 1.0 => &mut c.opaque,
                a if a <= 0.0 => &mut c.transparent,
                _ => &mut c.silhouette,
            };
            region.add(&m.rgb[i], &e.rgb[i]);
        }
    }
}

/// Builds both pyramids of every image of `split` (one image at a time) and measures how
/// far the mipnerf-mode ground truth is from the exact one, per level and region.
pub fn compare_modes(
    split: &DatasetSplit,
    levels: u32,
    background: Background,
) -> Result<ModeComparison> {
    let mut acc = Vec::new();
    let (mut transparent, mut source, mut trgb) = (0u64, 0u64, [0f64; 3]);
    for i in 0..split.len() {
        let img = split.load_image(i)?;
        source += img.pixels.len() as u64;
        for p in img.pixels.iter().filter(|p| p[3] == 0.0) {
            transparent += 1;
            for k in 0..3 {
                trgb[k] += p[k] as f64;
            }
        }
        let e = build(&img, levels, Mode::Exact, background)?;
        let m = build(&img, levels, Mode::Mipnerf, background)?;
        accumulate_comparison(&e, &m, &mut acc);
    }
    Ok(ModeComparison {
        split: split.split.clone(),
        images: split.len(),
        width: split.width,
        height: split.height,
        background,
        transparent_pixels: transparent,
        source_pixels: source,
        transparent_rgb_mean: trgb.map(|v| {
            if transparent > 0 {
                v / transparent as f64
            } else {
                0.0
            }
        }),
        levels: acc,
    })
}

impl std::fmt::Display for ModeComparison {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "exact vs mipnerf ground truth, split '{}': {} images of {}×{}, background {:?}; \
             d = mipnerf − exact",
            self.split, self.images, self.width, self.height, self.background
        )?;
        let t = &self.transparent_rgb_mean;
        writeln!(
            f,
            "transparent source pixels (alpha = 0): {:.1}% of all, \
             mean stored RGB {:.3} {:.3} {:.3}",
            100.0 * self.transparent_pixels as f64 / self.source_pixels.max(1) as f64,
            t[0],
            t[1],
            t[2]
        )?;
        writeln!(
            f,
            "regions by the exact level's coverage; PSNR in dB (peak 1), mean d in 8-bit codes"
        )?;
        writeln!(
            f,
            "{:<17}| {:<15}| {:<22}| {:<22}| {:<22}",
            "", "all pixels", "opaque (a = 1)", "silhouette (0<a<1)", "transparent (a = 0)"
        )?;
        writeln!(
            f,
            "{:>5} {:<11}| {:>6} {:>7} | {:>5} {:>7} {:>7} | {:>5} {:>7} {:>7} | {:>5} {:>7} {:>7}",
            "level",
            "size",
            "PSNR",
            "max|d|",
            "px%",
            "PSNR",
            "mean d",
            "px%",
            "PSNR",
            "mean d",
            "px%",
            "PSNR",
            "mean d"
        )?;
        for l in &self.levels {
            let col = |r: &RegionStats| {
                let share = 100.0 * r.pixels as f64 / l.all.pixels.max(1) as f64;
                if r.pixels == 0 {
                    format!("{share:>5.1} {:>7} {:>7}", "-", "-")
                } else {
                    format!(
                        "{share:>5.1} {:>7.2} {:>+7.2}",
                        r.psnr(),
                        r.mean_diff_codes()
                    )
                }
            };
            writeln!(
                f,
                "{:>5} {:<11}| {:>6.2} {:>7.3} | {} | {} | {}",
                l.level,
                format!("{}×{}", self.width >> l.level, self.height >> l.level),
                l.all.psnr(),
                l.all.max_abs,
                col(&l.opaque),
                col(&l.silhouette),
                col(&l.transparent)
            )?;
        }
        Ok(())
    }
}
