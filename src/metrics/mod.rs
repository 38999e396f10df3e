//! Image metrics of the study: PSNR and SSIM, as mipnerf computes them (docs/metrics.md).
//!
//! Images are row-major `&[[f32; 3]]` slices of sRGB-encoded values in [0, 1] (max value 1).
//! Everything is accumulated in f64. Both metrics are symmetric in their two arguments.
//!
//! SSIM follows mipnerf's `compute_ssim` (= `tf.image.ssim`): a separable, normalised
//! 11-tap Gaussian window (σ = 1.5), 'valid' filtering per channel, variances clamped at 0
//! and the covariance at ±√(σ₀₀σ₁₁), C1 = 0.01², C2 = 0.03², and the mean of the
//! SSIM map over rows, columns and channels. It equals scikit-image's
//! `structural_similarity(a, b, gaussian_weights=True, sigma=1.5,
//! use_sample_covariance=False, data_range=1, channel_axis=-1)` (checked in
//! `tests/metrics.rs` against committed skimage values).
//!
//! LPIPS (a learned perceptual distance, AlexNet or VGG-16 features) is in [`lpips`].

pub mod lpips;

use anyhow::{bail, Result};
use rayon::prelude::*;

/// Number of taps of the SSIM window (offsets −5..=5); also the smallest image side SSIM accepts.
pub const SSIM_WINDOW: usize = 11;
/// Standard deviation of the SSIM Gaussian window, in pixels.
pub const SSIM_SIGMA: f64 = 1.5;
/// SSIM stabilisers for max value 1: C1 = (0.01·1)², C2 = (0.03·1)².
pub const SSIM_C1: f64 = 0.01 * 0.01;
pub const SSIM_C2: f64 = 0.03 * 0.03;

fn check_pair(a: &[[f32; 3]], b: &[[f32; 3]]) -> Result<()> {
    if a.len() != b.len() {
        bail!("images differ in size: {} vs {} pixels", a.len(), b.len());
    }
    if a.is_empty() {
        bail!("images are empty");
    }
    Ok(())
}

/// Mean squared error over all pixels × 3 channels, in f64.
/// Errors if the images differ in pixel count or are empty.
pub fn mse(a: &[[f32; 3]], b: &[[f32; 3]]) -> Result<f64> {
    check_pair(a, b)?;
    let sum: f64 = a
        .iter()
        .zip(b)
        .map(|(p, q)| {
            (0..3)
                .map(|c| {
                    let d = p[c] as f64 - q[c] as f64;
                    d * d
                })
                .sum::<f64>()
        })
        .sum();
    Ok(sum / (3 * a.len()) as f64)
}

/// PSNR in dB for max value 1: −10·log10(MSE). MSE = 0 gives `f64::INFINITY` (never NaN).
pub fn mse_to_psnr(mse: f64) -> f64 {
    if mse == 0.0 {
        f64::INFINITY
    } else {
        -10.0 * mse.log10()
    }
}

/// PSNR in dB between two images of the same size, max value 1: −10·log10(MSE) with the MSE
/// over all pixels × 3 channels in f64.
///
/// Identical images give `f64::INFINITY` (never NaN); a NaN pixel gives NaN. Errors if the
/// images differ in pixel count or are empty.
pub fn psnr(a: &[[f32; 3]], b: &[[f32; 3]]) -> Result<f64> {
    Ok(mse_to_psnr(mse(a, b)?))
}

/// The normalised 11-tap Gaussian of the SSIM window, offsets −5..=5.
pub fn ssim_kernel() -> [f64; SSIM_WINDOW] {
    let half = (SSIM_WINDOW / 2) as f64;
    let mut k = [0.0; SSIM_WINDOW];
    for (i, v) in k.iter_mut().enumerate() {
        let x = (i as f64 - half) / SSIM_SIGMA;
        *v = (-0.5 * x * x).exp();
    }
    let s: f64 = k.iter().sum();
    k.map(|v| v / s)
}

/// The SSIM map value at one pixel from the window statistics
/// `[E x, E y, E x², E y², E xy]`, with mipnerf's clamps.
pub fn ssim_from_moments(m: [f64; 5]) -> f64 {
    let [mu0, mu1, xx, yy, xy] = m;
    let s00 = (xx - mu0 * mu0).max(0.0);
    let s11 = (yy - mu1 * mu1).max(0.0);
    let s01 = xy - mu0 * mu1;
    // |σ01| ≤ √(σ00σ11) (Cauchy–Schwarz), which rounding can otherwise break.
    let bound = (s00 * s11).sqrt();
    // (Not f64::clamp, which panics on a NaN bound.)
    let s01 = if s01 > bound {
        bound
    } else if s01 < -bound {
        -bound
    } else {
        s01
    };
    let num = (2.0 * mu0 * mu1 + SSIM_C1) * (2.0 * s01 + SSIM_C2);
    let den = (mu0 * mu0 + mu1 * mu1 + SSIM_C1) * (s00 + s11 + SSIM_C2);
    num / den
}

/// Mean SSIM of two `width`×`height` row-major images (see the module doc for the exact
/// definition). The map has (width − 10) × (height − 10) values per channel.
///
/// Errors (no fallback) if either side is smaller than [`SSIM_WINDOW`] = 11 px, since the
/// 'valid' map would then be empty, or if the slices do not hold width × height pixels.
/// A NaN pixel gives NaN. Deterministic: row sums are reduced in a fixed order.
pub fn ssim(a: &[[f32; 3]], b: &[[f32; 3]], width: usize, height: usize) -> Result<f64> {
    check_pair(a, b)?;
    if a.len() != width * height {
        bail!(
            "images hold {} pixels, expected {width}×{height} = {}",
            a.len(),
            width * height
        );
    }
    if width < SSIM_WINDOW || height < SSIM_WINDOW {
        bail!(
            "SSIM needs images of at least {SSIM_WINDOW}×{SSIM_WINDOW} px, \
             got {width}×{height}"
        );
    }
    let k = ssim_kernel();
    let (wv, hv) = (width - SSIM_WINDOW + 1, height - SSIM_WINDOW + 1);
    let mut total = 0.0;
    let mut horiz = vec![[0.0f64; 5]; height * wv];
    for c in 0..3 {
        // Horizontal pass: the five moments filtered along each row (valid part only).
        horiz.par_chunks_mut(wv).enumerate().for_each(|(y, out)| {
            let row = y * width;
            for (x, o) in out.iter_mut().enumerate() {
                let mut m = [0.0f64; 5];
                for (t, &w) in k.iter().enumerate() {
                    let p = a[row + x + t][c] as f64;
                    let q = b[row + x + t][c] as f64;
                    m[0] += w * p;
                    m[1] += w * q;
                    m[2] += w * p * p;
                    m[3] += w * q * q;
                    m[4] += w * p * q;
                }
                *o = m;
            }
        });
        // Vertical pass and the map, one sum per output row.
        let row_sums: Vec<f64> = (0..hv)
            .into_par_iter()
            .map(|y| {
                let mut s = 0.0;
                for x in 0..wv {
                    let mut m = [0.0f64; 5];
                    for (t, &w) in k.iter().enumerate() {
                        let h = &horiz[(y + t) * wv + x];
                        for i in 0..5 {
                            m[i] += w * h[i];
                        }
                    }
                    s += ssim_from_moments(m);
                }
                s
            })
            .collect();
        total += row_sums.iter().sum::<f64>();
    }
    Ok(total / (3 * wv * hv) as f64)
}

/// The threshold of [`background_errors`]: a background pixel is *off* when some channel of
/// the render differs from the ground truth by more than this, in sRGB-encoded [0, 1].
/// 0.1 is 25 of 255 levels: far above 8-bit quantisation (1/255) and the residue a
/// converged background leaves (a few levels), and below the faintest grey speck that
/// reads as one against white (a pixel at 0.9 or darker).
pub const BACKGROUND_THRESHOLD: f32 = 0.1;

/// What [`background_errors`] makes of one pixel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BackgroundPixel {
    /// Ground-truth coverage above 0: part of the object, not counted.
    Object,
    /// Ground-truth background (coverage 0), rendered within the threshold.
    Clear,
    /// Ground-truth background rendered off by more than the threshold: a spurious pixel.
    Off,
}

/// Classifies every pixel of `pred` against `gt` (sRGB-encoded, [0, 1]) and the ground
/// truth's coverage `alpha`: background where `alpha` is exactly 0, and among those *off*
/// where max over channels |pred − gt| > `threshold`.
pub fn background_errors(
    pred: &[[f32; 3]],
    gt: &[[f32; 3]],
    alpha: &[f32],
    threshold: f32,
) -> Result<Vec<BackgroundPixel>> {
    check_pair(pred, gt)?;
    if alpha.len() != gt.len() {
        bail!(
            "coverage has {} pixels, the images {}",
            alpha.len(),
            gt.len()
        );
    }
    Ok(pred
        .iter()
        .zip(gt)
        .zip(alpha)
        .map(|((p, g), &a)| {
            if a != 0.0 {
                BackgroundPixel::Object
            } else if (0..3).any(|c| (p[c] - g[c]).abs() > threshold) {
                BackgroundPixel::Off
            } else {
                BackgroundPixel::Clear
            }
        })
        .collect())
}

/// (background pixels, off background pixels) of a classification.
pub fn background_counts(px: &[BackgroundPixel]) -> (u64, u64) {
    px.iter().fold((0, 0), |(n, off), p| match p {
        BackgroundPixel::Object => (n, off),
        BackgroundPixel::Clear => (n + 1, off),
        BackgroundPixel::Off => (n + 1, off + 1),
    })
}
