//! Images: sRGB transfer functions, PNG in and out, EXR in and out.
//!
//! In memory an image is a row-major `Vec<[f32; 4]>` (straight, i.e. non-premultiplied,
//! RGBA) or `Vec<[f32; 3]>`, values in [0, 1]. PNG values are sRGB-encoded; EXR values are
//! linear light.

use anyhow::{bail, Context, Result};
use std::path::Path;

use crate::io::write_atomic;

/// sRGB-encoded value → linear light (IEC 61966-2-1).
pub fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Linear light → sRGB-encoded value. Negative input maps to 0 (no NaN from powf).
pub fn linear_to_srgb(c: f32) -> f32 {
    if c <= 0.003_130_8 {
        12.92 * c.max(0.0)
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

/// Rounds a [0,1] value to 8 bits (clamped; NaN → 0).
pub fn to_u8_round(v: f32) -> u8 {
    let v = if v.is_nan() { 0.0 } else { v.clamp(0.0, 1.0) };
    (v * 255.0 + 0.5) as u8
}

/// An RGBA image as loaded from disk.
#[derive(Clone, Debug)]
pub struct RgbaImage {
    pub width: u32,
    pub height: u32,
    /// Straight-alpha RGBA in [0, 1], sRGB-encoded colour, row-major.
    pub pixels: Vec<[f32; 4]>,
    /// Bits per channel of the source file (8 or 16).
    pub bit_depth: u8,
    /// Whether the file carried an alpha channel (if not, alpha is 1).
    pub had_alpha: bool,
}

/// Reads a PNG (8- or 16-bit; gray, gray+alpha, RGB or RGBA) as straight RGBA in [0,1].
/// Gray is replicated to RGB; a missing alpha channel becomes 1.
pub fn read_png(path: &Path) -> Result<RgbaImage> {
    let reader = image::ImageReader::open(path)
        .with_context(|| format!("cannot open image {}", path.display()))?
        .with_guessed_format()
        .with_context(|| format!("cannot read image {}", path.display()))?;
    let img = reader
        .decode()
        .with_context(|| format!("{}: truncated or corrupt image", path.display()))?;
    use image::ColorType::*;
    let (bit_depth, had_alpha) = match img.color() {
        L8 => (8, false),
        La8 => (8, true),
        Rgb8 => (8, false),
        Rgba8 => (8, true),
        L16 => (16, false),
        La16 => (16, true),
        Rgb16 => (16, false),
        Rgba16 => (16, true),
        other => bail!(
            "{}: unsupported pixel format {:?} (expected 8- or 16-bit gray, RGB or RGBA)",
            path.display(),
            other
        ),
    };
    let (width, height) = (img.width(), img.height());
    let pixels: Vec<[f32; 4]> = if bit_depth == 16 {
        img.into_rgba16()
            .pixels()
            .map(|p| [p[0], p[1], p[2], p[3]].map(|v| v as f32 / 65535.0))
            .collect()
    } else {
        img.into_rgba8()
            .pixels()
            .map(|p| [p[0], p[1], p[2], p[3]].map(|v| v as f32 / 255.0))
            .collect()
    };
    Ok(RgbaImage {
        width,
        height,
        pixels,
        bit_depth,
        had_alpha,
    })
}

/// Writes 8-bit RGBA values atomically as PNG.
pub fn write_png_rgba8(path: &Path, width: u32, height: u32, rgba: &[u8]) -> Result<()> {
    write_png_raw(path, width, height, rgba, image::ExtendedColorType::Rgba8)
}

/// Writes 8-bit RGB values atomically as PNG.
pub fn write_png_rgb8(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<()> {
    write_png_raw(path, width, height, rgb, image::ExtendedColorType::Rgb8)
}

fn write_png_raw(
    path: &Path,
    width: u32,
    height: u32,
    data: &[u8],
    color: image::ExtendedColorType,
) -> Result<()> {
    write_atomic(path, |tmp| {
        let f = std::fs::File::create(tmp)
            .with_context(|| format!("cannot create {}", tmp.display()))?;
        let enc = image::codecs::png::PngEncoder::new(std::io::BufWriter::new(f));
        use image::ImageEncoder;
        enc.write_image(data, width, height, color)
            .with_context(|| format!("cannot encode PNG {}", tmp.display()))
    })
}

/// Writes [0,1] sRGB-encoded RGB floats as an 8-bit PNG (rounded).
pub fn write_png_rgb_f32(path: &Path, width: u32, height: u32, rgb: &[[f32; 3]]) -> Result<()> {
    let bytes: Vec<u8> = rgb.iter().flat_map(|p| p.map(to_u8_round)).collect();
    write_png_rgb8(path, width, height, &bytes)
}

/// One named float channel of an EXR file.
pub struct ExrChannel<'a> {
    pub name: &'a str,
    pub values: Vec<f32>,
}

/// Writes float channels (row-major, width×height each) as a 32-bit float, losslessly
/// compressed EXR, atomically.
pub fn write_exr(
    path: &Path,
    width: usize,
    height: usize,
    channels: Vec<ExrChannel>,
) -> Result<()> {
    use exr::prelude::*;
    for c in &channels {
        if c.values.len() != width * height {
            bail!(
                "{}: channel {} has {} values, expected {}",
                path.display(),
                c.name,
                c.values.len(),
                width * height
            );
        }
    }
    let list: SmallVec<[AnyChannel<FlatSamples>; 4]> = channels
        .into_iter()
        .map(|c| AnyChannel::new(c.name, FlatSamples::F32(c.values)))
        .collect();
    let layer = Layer::new(
        (width, height),
        LayerAttributes::default(),
        Encoding::SMALL_LOSSLESS,
        AnyChannels::sort(list),
    );
    let image = Image::from_layer(layer);
    write_atomic(path, |tmp| {
        image
            .write()
            .to_file(tmp)
            .with_context(|| format!("cannot write EXR {}", tmp.display()))
    })
}

/// Reads the named float channels of the first layer of an EXR file. Returns (width, height,
/// channels in the order asked for). A missing channel is an error naming the file.
pub fn read_exr(path: &Path, names: &[&str]) -> Result<(usize, usize, Vec<Vec<f32>>)> {
    use exr::prelude::*;
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_file(path)
        .with_context(|| format!("{}: not a readable EXR file", path.display()))?;
    let layer = &image.layer_data;
    let size = layer.size;
    let mut out = Vec::with_capacity(names.len());
    for name in names {
        let ch = layer
            .channel_data
            .list
            .iter()
            .find(|c| c.name.to_string() == *name)
            .with_context(|| format!("{}: no channel named {name}", path.display()))?;
        out.push(ch.sample_data.values_as_f32().collect());
    }
    Ok((size.width(), size.height(), out))
}
