//! LPIPS, the learned perceptual image distance of Zhang et al. 2018, as the `lpips` package
//! (version 0.1) computes it, on the CPU: this module owns the two networks (AlexNet, the
//! package's default, and VGG-16), their weights file, and the distance.
//!
//! What `lpips.LPIPS(net=…)(a, b, normalize=True)` computes, read from the package's source
//! (lpips 0.1.4, `lpips/lpips.py`, `lpips/pretrained_networks.py`) and torchvision's
//! (`models/alexnet.py`, `models/vgg.py`):
//! - inputs in [0, 1] (sRGB-encoded, as PSNR sees them) become `2x − 1`, then the
//!   ScalingLayer's `(x − shift) / scale`, shift = (−0.030, −0.088, −0.188),
//!   scale = (0.458, 0.448, 0.450) per RGB channel (float32 constants);
//! - the backbone's convolutions, each followed by a ReLU, with max-pooling (no padding,
//!   floor) between; five ReLU outputs are tapped, pooling comes after a tap:
//!   AlexNet: conv 11×11/4 pad 2 (64) → relu1 → pool 3/2 → conv 5×5 pad 2 (192) →
//!   relu2 → pool 3/2 → conv 3×3 pad 1 (384) → relu3 → conv 3×3 (256) → relu4 →
//!   conv 3×3 (256) → relu5 (the last pool of torchvision's `features` is not used);
//!   VGG-16: 3×3 pad 1 convs 64, 64 → relu1_2 → pool 2/2 → 128, 128 → relu2_2 → pool →
//!   256 ×3 → relu3_3 → pool → 512 ×3 → relu4_3 → pool → 512 ×3 → relu5_3;
//! - each tapped map is unit-normalised over channels per pixel, `f / (‖f‖ + 1e-10)`;
//! - per layer, the squared difference of the two images' normalised maps is weighted per
//!   channel by the layer's non-negative 1×1 linear weights (no bias), summed over channels
//!   and averaged over the map's pixels (`spatial_average`; no upsampling, `spatial=False`);
//! - the distance is the sum of the five layer values.
//!
//! The convolutions are im2col tiles of output rows times the weights through the `gemm`
//! crate (f32, as the package's own float32 default), tiles in parallel with rayon; the
//! normalisation and the reductions are in f64. Feature maps are height × width × channels.
//!
//! Weights come from an `.npz` written by `pipelines/lpips/lpips_weights.py` (`make
//! lpips-weights`): one float32 array per parameter under the names of
//! [`parameter_layout`], the ScalingLayer constants and a JSON `meta` entry; every name,
//! shape and the backbone are checked on load. [`seeded_parameters`] is the script's seeded
//! formula for random weights, bit for bit, which is how the tests compare this code with
//! the package without its downloaded weights.

use anyhow::{bail, Context, Result};
use ndarray::ArrayD;
use ndarray_npy::NpzReader;
use rayon::prelude::*;
use serde::Deserialize;
use std::collections::BTreeSet;
use std::fs::File;
use std::path::Path;

use crate::linalg::product_on_this_thread as product;

/// The ScalingLayer of lpips 0.1: `x' = (x − SHIFT) / SCALE` per RGB channel.
pub const SHIFT: [f32; 3] = [-0.030, -0.088, -0.188];
pub const SCALE: [f32; 3] = [0.458, 0.448, 0.450];
/// `normalize_tensor`'s epsilon.
pub const NORM_EPS: f64 = 1e-10;
/// The `format` and `version` of the weights file's meta entry.
pub const FILE_FORMAT: &str = "msnerf-lpips";
pub const FILE_VERSION: u32 = 1;

/// The network under the distance.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Backbone {
    /// AlexNet (the `lpips` default, `net='alex'`; what nerfstudio reports).
    Alex,
    /// VGG-16 (`net='vgg'`; what Mip-NeRF's tables report).
    Vgg,
}

impl Backbone {
    /// The package's `net=` name: `alex`, `vgg`.
    pub fn name(self) -> &'static str {
        match self {
            Backbone::Alex => "alex",
            Backbone::Vgg => "vgg",
        }
    }

    /// The network's usual name: `AlexNet`, `VGG-16`.
    pub fn label(self) -> &'static str {
        match self {
            Backbone::Alex => "AlexNet",
            Backbone::Vgg => "VGG-16",
        }
    }

    /// From the package's `net=` name.
    pub fn from_name(name: &str) -> Option<Backbone> {
        match name {
            "alex" => Some(Backbone::Alex),
            "vgg" | "vgg16" => Some(Backbone::Vgg),
            _ => None,
        }
    }

    fn convs(self) -> &'static [ConvSpec] {
        match self {
            Backbone::Alex => &ALEX_CONVS,
            Backbone::Vgg => &VGG_CONVS,
        }
    }

    fn ops(self) -> &'static [Op] {
        match self {
            Backbone::Alex => &ALEX_OPS,
            Backbone::Vgg => &VGG_OPS,
        }
    }

    /// Channels of the five tapped ReLU outputs.
    pub fn tap_channels(self) -> [usize; 5] {
        match self {
            Backbone::Alex => [64, 192, 384, 256, 256],
            Backbone::Vgg => [64, 128, 256, 512, 512],
        }
    }

    /// The size (pixels along one side) a feature map of an input side `n` has after every
    /// operation, or `None` if some layer gets less than its window.
    fn output_side(self, n: usize) -> Option<usize> {
        let convs = self.convs();
        self.ops().iter().try_fold(n, |n, op| match *op {
            Op::Conv(i) => {
                let c = &convs[i];
                (n + 2 * c.pad >= c.k).then(|| (n + 2 * c.pad - c.k) / c.stride + 1)
            }
            Op::Pool { k, s } => (n >= k).then(|| (n - k) / s + 1),
            Op::Tap => Some(n),
        })
    }

    /// The smallest width and height the network takes (AlexNet 31, VGG-16 16 px): below
    /// it a pooling window would be larger than its input, where the package fails too.
    pub fn min_side(self) -> usize {
        (1..)
            .find(|&n| self.output_side(n).is_some())
            .unwrap_or(usize::MAX)
    }
}

impl std::fmt::Display for Backbone {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.label())
    }
}

/// One convolution (always followed by a ReLU) as torchvision defines it.
struct ConvSpec {
    name: &'static str,
    cin: usize,
    cout: usize,
    k: usize,
    stride: usize,
    pad: usize,
}

const fn conv(
    name: &'static str,
    cin: usize,
    cout: usize,
    k: usize,
    stride: usize,
    pad: usize,
) -> ConvSpec {
    ConvSpec {
        name,
        cin,
        cout,
        k,
        stride,
        pad,
    }
}

const ALEX_CONVS: [ConvSpec; 5] = [
    conv("conv1", 3, 64, 11, 4, 2),
    conv("conv2", 64, 192, 5, 1, 2),
    conv("conv3", 192, 384, 3, 1, 1),
    conv("conv4", 384, 256, 3, 1, 1),
    conv("conv5", 256, 256, 3, 1, 1),
];

const VGG_CONVS: [ConvSpec; 13] = [
    conv("conv1_1", 3, 64, 3, 1, 1),
    conv("conv1_2", 64, 64, 3, 1, 1),
    conv("conv2_1", 64, 128, 3, 1, 1),
    conv("conv2_2", 128, 128, 3, 1, 1),
    conv("conv3_1", 128, 256, 3, 1, 1),
    conv("conv3_2", 256, 256, 3, 1, 1),
    conv("conv3_3", 256, 256, 3, 1, 1),
    conv("conv4_1", 256, 512, 3, 1, 1),
    conv("conv4_2", 512, 512, 3, 1, 1),
    conv("conv4_3", 512, 512, 3, 1, 1),
    conv("conv5_1", 512, 512, 3, 1, 1),
    conv("conv5_2", 512, 512, 3, 1, 1),
    conv("conv5_3", 512, 512, 3, 1, 1),
];

/// The forward pass as a program: convolution `i` + ReLU, max-pool, or tap (the current
/// map is one of the five LPIPS layers).
#[derive(Clone, Copy)]
enum Op {
    Conv(usize),
    Pool { k: usize, s: usize },
    Tap,
}

const POOL3: Op = Op::Pool { k: 3, s: 2 };
const POOL2: Op = Op::Pool { k: 2, s: 2 };

// lpips.pretrained_networks.alexnet: slice1 = features[0:2], slice2 = [2:5], slice3 = [5:8],
// slice4 = [8:10], slice5 = [10:12]; each slice's output is tapped.
const ALEX_OPS: [Op; 12] = [
    Op::Conv(0),
    Op::Tap,
    POOL3,
    Op::Conv(1),
    Op::Tap,
    POOL3,
    Op::Conv(2),
    Op::Tap,
    Op::Conv(3),
    Op::Tap,
    Op::Conv(4),
    Op::Tap,
];

// lpips.pretrained_networks.vgg16: slices end at features[4], [9], [16], [23], [30].
const VGG_OPS: [Op; 22] = [
    Op::Conv(0),
    Op::Conv(1),
    Op::Tap,
    POOL2,
    Op::Conv(2),
    Op::Conv(3),
    Op::Tap,
    POOL2,
    Op::Conv(4),
    Op::Conv(5),
    Op::Conv(6),
    Op::Tap,
    POOL2,
    Op::Conv(7),
    Op::Conv(8),
    Op::Conv(9),
    Op::Tap,
    POOL2,
    Op::Conv(10),
    Op::Conv(11),
    Op::Conv(12),
    Op::Tap,
];

// ------------------------------------------------------------------ parameters

/// What a parameter is, for the seeded formula's range.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    ConvWeight,
    ConvBias,
    Linear,
}

/// One parameter: its name in the weights file, its shape (PyTorch's layout) and values.
#[derive(Clone, Debug, PartialEq)]
pub struct Parameter {
    pub name: String,
    pub shape: Vec<usize>,
    pub values: Vec<f32>,
}

/// (name, shape, fan-in, kind) of every parameter, in file order: per convolution
/// `<conv>.weight` (out, in, kh, kw) and `<conv>.bias` (out), then `lin1.weight` …
/// `lin5.weight` (1, C, 1, 1). The position is the formula's tensor index.
fn layout(b: Backbone) -> Vec<(String, Vec<usize>, usize, Kind)> {
    let mut out = Vec::new();
    for c in b.convs() {
        let fan_in = c.cin * c.k * c.k;
        out.push((
            format!("{}.weight", c.name),
            vec![c.cout, c.cin, c.k, c.k],
            fan_in,
            Kind::ConvWeight,
        ));
        out.push((
            format!("{}.bias", c.name),
            vec![c.cout],
            fan_in,
            Kind::ConvBias,
        ));
    }
    for (i, c) in b.tap_channels().into_iter().enumerate() {
        out.push((
            format!("lin{}.weight", i + 1),
            vec![1, c, 1, 1],
            c,
            Kind::Linear,
        ));
    }
    out
}

/// (name, shape) of every parameter the weights file must hold for `b`, in file order.
pub fn parameter_layout(b: Backbone) -> Vec<(String, Vec<usize>)> {
    layout(b).into_iter().map(|(n, s, _, _)| (n, s)).collect()
}

fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seeded formula of `lpips_weights.seeded_values` (see that docstring): for element i
/// of tensor t, `h = splitmix64(splitmix64(splitmix64(seed) ^ t) ^ i)`, `u = h >> 40`;
/// conv weights `(u − 2²³)/2²³ · √(6/fan_in)`,
/// biases `(u − 2²³)/2²³ · √(1/fan_in)`, linear weights `u/2²⁴ · √(1/fan_in)`.
/// Exact in f32 up to the last product.
fn seeded_values(seed: u64, tensor: u64, n: usize, fan_in: usize, kind: Kind) -> Vec<f32> {
    let base = splitmix64(splitmix64(seed) ^ tensor);
    let gain = if kind == Kind::ConvWeight { 6.0 } else { 1.0 };
    let bound = (gain / fan_in as f64).sqrt() as f32;
    (0..n as u64)
        .map(|i| {
            let u = (splitmix64(base ^ i) >> 40) as f32;
            let unit = match kind {
                Kind::Linear => u / (1u32 << 24) as f32,
                _ => (u - (1u32 << 23) as f32) / (1u32 << 23) as f32,
            };
            unit * bound
        })
        .collect()
}

/// Every parameter of `b` drawn from the seeded formula, as
/// `pipelines/lpips/lpips_weights.py --random-seed SEED` writes them.
pub fn seeded_parameters(b: Backbone, seed: u64) -> Vec<Parameter> {
    layout(b)
        .into_iter()
        .enumerate()
        .map(|(t, (name, shape, fan_in, kind))| {
            let n = shape.iter().product();
            Parameter {
                values: seeded_values(seed, t as u64, n, fan_in, kind),
                name,
                shape,
            }
        })
        .collect()
}

/// `Σ bits(vᵢ)·(2i + 1) mod 2⁶⁴` over the f32 bit patterns, as
/// `lpips_weights.bits_checksum`: equal exactly when the values are equal bit for bit.
pub fn bits_checksum(values: &[f32]) -> u64 {
    values.iter().enumerate().fold(0u64, |acc, (i, v)| {
        acc.wrapping_add((v.to_bits() as u64).wrapping_mul(2 * i as u64 + 1))
    })
}

// ------------------------------------------------------------------ the network

/// A convolution's weights laid out for `im2col · W`: (k·k·cin) × cout, rows ordered
/// (ky, kx, ci), and its bias.
struct Conv {
    spec: &'static ConvSpec,
    weights: Vec<f32>,
    bias: Vec<f32>,
}

/// Where a network's weights came from.
#[derive(Clone, Debug, PartialEq)]
pub enum Source {
    /// A weights file; `seed` is set if it holds the seeded random weights.
    File {
        path: String,
        seed: Option<u64>,
        lpips_version: Option<String>,
    },
    /// [`LpipsNet::from_seed`].
    Seed(u64),
}

/// An LPIPS network with its weights.
pub struct LpipsNet {
    backbone: Backbone,
    convs: Vec<Conv>,
    lins: Vec<Vec<f32>>,
    source: Source,
}

#[derive(Deserialize)]
struct Meta {
    format: String,
    version: u32,
    backbone: String,
    weights: Option<String>,
    seed: Option<u64>,
    lpips: Option<String>,
}

/// The backbone a weights file's meta names, checked against the one `expected`.
fn meta_backbone(path: &Path, meta: &Meta, expected: Option<Backbone>) -> Result<Backbone> {
    let Some(backbone) = Backbone::from_name(&meta.backbone) else {
        bail!(
            "{}: meta backbone '{}', expected 'alex' or 'vgg'",
            path.display(),
            meta.backbone
        );
    };
    if let Some(e) = expected.filter(|&e| e != backbone) {
        bail!(
            "{}: holds the LPIPS {} weights (backbone '{}'), expected {} ('{}')",
            path.display(),
            backbone.label(),
            backbone.name(),
            e.label(),
            e.name()
        );
    }
    Ok(backbone)
}

/// Every wanted array is in the file, and nothing else is.
fn check_names(
    path: &Path,
    backbone: Backbone,
    names: &BTreeSet<String>,
    wanted: &[(&str, &[usize])],
) -> Result<()> {
    if let Some((name, shape)) = wanted.iter().find(|(n, _)| !names.contains(*n)) {
        let other = [Backbone::Alex, Backbone::Vgg]
            .into_iter()
            .find(|&o| o != backbone && names.contains(&parameter_layout(o)[0].0));
        let hint = other.map_or(String::new(), |o| {
            format!(
                " (the file holds LPIPS {} arrays: its meta is wrong)",
                o.label()
            )
        });
        bail!(
            "{}: array '{name}' (shape {shape:?}) missing from the LPIPS {} weights{hint}",
            path.display(),
            backbone.label()
        );
    }
    let known = |n: &str| n == "meta" || wanted.iter().any(|(w, _)| *w == n);
    if let Some(extra) = names.iter().find(|n| !known(n)) {
        bail!(
            "{}: unexpected array '{extra}' in an LPIPS {} weights file",
            path.display(),
            backbone.label()
        );
    }
    Ok(())
}

/// One parameter array of the file, checked for shape and finiteness.
fn read_parameter(
    path: &Path,
    npz: &mut NpzReader<File>,
    backbone: Backbone,
    name: &str,
    shape: &[usize],
) -> Result<Parameter> {
    let a = read_f32(path, npz, name)?;
    if a.shape() != shape {
        bail!(
            "{}: array '{name}' has shape {:?}, expected {shape:?} (LPIPS {})",
            path.display(),
            a.shape(),
            backbone.label()
        );
    }
    let values: Vec<f32> = a.iter().copied().collect();
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        bail!(
            "{}: array '{name}' has a non-finite value at flat index {i}",
            path.display()
        );
    }
    Ok(Parameter {
        name: name.to_string(),
        shape: shape.to_vec(),
        values,
    })
}

fn read_meta(path: &Path, npz: &mut NpzReader<File>) -> Result<Meta> {
    let bytes: ndarray::Array1<u8> = npz.by_name("meta.npy").with_context(|| {
        format!(
            "{}: no readable 'meta' array: not an LPIPS weights file of \
             pipelines/lpips/lpips_weights.py",
            path.display()
        )
    })?;
    let meta: Meta = serde_json::from_slice(bytes.as_slice().unwrap_or(&[]))
        .with_context(|| format!("{}: malformed 'meta' array (expected JSON)", path.display()))?;
    if meta.format != FILE_FORMAT {
        bail!(
            "{}: meta format '{}', expected '{FILE_FORMAT}'",
            path.display(),
            meta.format
        );
    }
    if meta.version != FILE_VERSION {
        bail!(
            "{}: meta version {}, expected {FILE_VERSION} (re-export with make lpips-weights)",
            path.display(),
            meta.version
        );
    }
    Ok(meta)
}

fn read_f32(path: &Path, npz: &mut NpzReader<File>, name: &str) -> Result<ArrayD<f32>> {
    npz.by_name(&format!("{name}.npy"))
        .with_context(|| format!("{}: array '{name}' is not a float32 array", path.display()))
}

impl LpipsNet {
    /// Reads a weights file, of either backbone (its meta entry says which).
    pub fn load(path: &Path) -> Result<LpipsNet> {
        Self::read(path, None)
    }

    /// Reads a weights file that must be of backbone `expected`.
    pub fn load_as(path: &Path, expected: Backbone) -> Result<LpipsNet> {
        Self::read(path, Some(expected))
    }

    fn read(path: &Path, expected: Option<Backbone>) -> Result<LpipsNet> {
        let f = File::open(path).with_context(|| {
            format!(
                "cannot open LPIPS weights {} (`make lpips-weights` writes them)",
                path.display()
            )
        })?;
        let mut npz = NpzReader::new(f)
            .with_context(|| format!("{}: not a readable .npz file", path.display()))?;
        let names: BTreeSet<String> = npz
            .names()
            .with_context(|| format!("{}: not a readable .npz file", path.display()))?
            .into_iter()
            .map(|n| n.strip_suffix(".npy").unwrap_or(&n).to_string())
            .collect();
        let meta = read_meta(path, &mut npz)?;
        let backbone = meta_backbone(path, &meta, expected)?;
        let layout = parameter_layout(backbone);
        let wanted: Vec<(&str, &[usize])> = layout
            .iter()
            .map(|(n, s)| (n.as_str(), s.as_slice()))
            .chain([
                ("scaling.shift", &[3usize][..]),
                ("scaling.scale", &[3usize][..]),
            ])
            .collect();
        check_names(path, backbone, &names, &wanted)?;
        let mut params = wanted
            .iter()
            .map(|&(name, shape)| read_parameter(path, &mut npz, backbone, name, shape))
            .collect::<Result<Vec<_>>>()?;
        for (p, want) in params[layout.len()..].iter().zip([SHIFT, SCALE]) {
            if p.values != want {
                bail!(
                    "{}: array '{}' is {:?}, expected lpips 0.1's {want:?}",
                    path.display(),
                    p.name,
                    p.values
                );
            }
        }
        params.truncate(layout.len());
        let source = Source::File {
            path: path.display().to_string(),
            seed: if meta.weights.as_deref() == Some("random") {
                meta.seed
            } else {
                None
            },
            lpips_version: meta.lpips,
        };
        Self::from_parameters(backbone, &params, source)
    }

    /// The network with the seeded random weights of [`seeded_parameters`].
    pub fn from_seed(backbone: Backbone, seed: u64) -> LpipsNet {
        Self::from_parameters(
            backbone,
            &seeded_parameters(backbone, seed),
            Source::Seed(seed),
        )
        .expect("the seeded parameters follow the layout")
    }

    /// The network with `params` (names and shapes as [`parameter_layout`], in any order).
    pub fn from_parameters(
        backbone: Backbone,
        params: &[Parameter],
        source: Source,
    ) -> Result<LpipsNet> {
        let find = |name: &str, shape: &[usize]| -> Result<&[f32]> {
            let p = params
                .iter()
                .find(|p| p.name == name)
                .with_context(|| format!("LPIPS {backbone}: parameter '{name}' missing"))?;
            if p.shape != shape || p.values.len() != shape.iter().product::<usize>() {
                bail!(
                    "LPIPS {backbone}: parameter '{name}' has shape {:?} ({} values), \
                     expected {shape:?}",
                    p.shape,
                    p.values.len()
                );
            }
            Ok(&p.values)
        };
        let mut convs = Vec::new();
        for spec in backbone.convs() {
            let (k, cin, cout) = (spec.k, spec.cin, spec.cout);
            let w = find(&format!("{}.weight", spec.name), &[cout, cin, k, k])?;
            let bias = find(&format!("{}.bias", spec.name), &[cout])?.to_vec();
            // (co, ci, ky, kx) → row (ky, kx, ci), column co.
            let mut weights = vec![0f32; k * k * cin * cout];
            for co in 0..cout {
                for ci in 0..cin {
                    for ky in 0..k {
                        for kx in 0..k {
                            weights[((ky * k + kx) * cin + ci) * cout + co] =
                                w[((co * cin + ci) * k + ky) * k + kx];
                        }
                    }
                }
            }
            convs.push(Conv {
                spec,
                weights,
                bias,
            });
        }
        let lins = backbone
            .tap_channels()
            .into_iter()
            .enumerate()
            .map(|(i, c)| Ok(find(&format!("lin{}.weight", i + 1), &[1, c, 1, 1])?.to_vec()))
            .collect::<Result<Vec<_>>>()?;
        Ok(LpipsNet {
            backbone,
            convs,
            lins,
            source,
        })
    }

    pub fn backbone(&self) -> Backbone {
        self.backbone
    }

    /// Where the weights came from.
    pub fn source(&self) -> &Source {
        &self.source
    }

    /// The seed if these are the seeded random weights (a check of the code, not a
    /// perceptual distance).
    pub fn random_seed(&self) -> Option<u64> {
        match self.source {
            Source::Seed(s) => Some(s),
            Source::File { seed, .. } => seed,
        }
    }

    /// The smallest width and height [`distance`](Self::distance) accepts.
    pub fn min_side(&self) -> usize {
        self.backbone.min_side()
    }

    /// The LPIPS distance of two images of `width` × `height` row-major sRGB-encoded pixels
    /// in [0, 1]; 0 for identical images, symmetric. Fails (naming the sizes) if the images
    /// are smaller than [`min_side`](Self::min_side) or do not hold width × height pixels,
    /// or if a value is not finite.
    pub fn distance(
        &self,
        a: &[[f32; 3]],
        b: &[[f32; 3]],
        width: usize,
        height: usize,
    ) -> Result<f64> {
        Ok(self.distance_layers(a, b, width, height)?.iter().sum())
    }

    /// The five layer terms whose sum is [`distance`](Self::distance) (the package's
    /// `retPerLayer=True`), in tap order.
    pub fn distance_layers(
        &self,
        a: &[[f32; 3]],
        b: &[[f32; 3]],
        width: usize,
        height: usize,
    ) -> Result<[f64; 5]> {
        let label = self.backbone.label();
        for (which, img) in [("first", a), ("second", b)] {
            if img.len() != width * height {
                bail!(
                    "LPIPS: the {which} image has {} pixels, expected {width}×{height} = {}",
                    img.len(),
                    width * height
                );
            }
            if img.iter().flatten().any(|v| !v.is_finite()) {
                bail!("LPIPS: the {which} image has non-finite values");
            }
        }
        let min = self.min_side();
        if width < min || height < min {
            bail!(
                "LPIPS ({label}) needs images of at least {min}×{min} px (its pooling windows \
                 outgrow smaller inputs); these are {width}×{height}"
            );
        }
        let (mut fa, mut fb) = (Map::input(a, width, height), Map::input(b, width, height));
        let mut out = [0.0; 5];
        let mut tap = 0;
        for op in self.backbone.ops() {
            match *op {
                Op::Conv(i) => {
                    let c = &self.convs[i];
                    (fa, fb) = rayon::join(|| fa.conv_relu(c), || fb.conv_relu(c));
                }
                Op::Pool { k, s } => {
                    (fa, fb) = rayon::join(|| fa.max_pool(k, s), || fb.max_pool(k, s));
                }
                Op::Tap => {
                    out[tap] = layer_distance(&fa, &fb, &self.lins[tap]);
                    tap += 1;
                }
            }
        }
        Ok(out)
    }
}

// ------------------------------------------------------------------ feature maps

/// A feature map, height × width × channels, row-major.
struct Map {
    w: usize,
    h: usize,
    c: usize,
    data: Vec<f32>,
}

/// Output pixels per im2col tile (whole rows, at least this many): each product packs the
/// whole weight matrix (up to 4608 × 512 floats), so a tile must have enough rows to pay
/// for it; measured: 64-pixel tiles ran VGG-16 at a third of the speed of these.
const TILE_PIXELS: usize = 768;

impl Map {
    /// The network input: `(2x − 1 − shift) / scale` per channel, in f32 as the package.
    fn input(px: &[[f32; 3]], w: usize, h: usize) -> Map {
        let data = px
            .iter()
            .flat_map(|p| [0, 1, 2].map(|c| (2.0 * p[c] - 1.0 - SHIFT[c]) / SCALE[c]))
            .collect();
        Map { w, h, c: 3, data }
    }

    /// Convolution (zero padding) + bias + ReLU: per tile of output rows, the im2col matrix
    /// (pixels × k·k·cin) times the (k·k·cin) × cout weights.
    fn conv_relu(&self, conv: &Conv) -> Map {
        let s = conv.spec;
        debug_assert_eq!(self.c, s.cin);
        let (k, st, p, cin, cout) = (s.k, s.stride, s.pad, s.cin, s.cout);
        let oh = (self.h + 2 * p - k) / st + 1;
        let ow = (self.w + 2 * p - k) / st + 1;
        let kk = k * k * cin;
        let rows_per_tile = TILE_PIXELS.div_ceil(ow).min(oh);
        let mut data = vec![0f32; oh * ow * cout];
        data.par_chunks_mut(rows_per_tile * ow * cout)
            .enumerate()
            .for_each_init(Vec::new, |col, (t, out)| {
                let y0 = t * rows_per_tile;
                let rows = out.len() / (ow * cout);
                // Reused between the tiles of one worker; every element is written below.
                col.resize(rows * ow * kk, 0.0);
                for r in 0..rows {
                    let oy = y0 + r;
                    for ox in 0..ow {
                        let dst = &mut col[(r * ow + ox) * kk..][..kk];
                        // Kernel columns that land inside the image: kx in lo..hi.
                        let x0 = ox * st;
                        let lo = p.saturating_sub(x0);
                        let hi = k.min((self.w + p).saturating_sub(x0));
                        for ky in 0..k {
                            let row = &mut dst[ky * k * cin..][..k * cin];
                            let iy = oy * st + ky;
                            if iy < p || iy - p >= self.h || lo >= hi {
                                row.fill(0.0); // zero padding
                                continue;
                            }
                            let src = ((iy - p) * self.w + x0 + lo - p) * cin;
                            row[..lo * cin].fill(0.0);
                            row[lo * cin..hi * cin]
                                .copy_from_slice(&self.data[src..src + (hi - lo) * cin]);
                            row[hi * cin..].fill(0.0);
                        }
                    }
                }
                product(col, &conv.weights, out, rows * ow, kk, cout);
                for px in out.chunks_exact_mut(cout) {
                    for (v, b) in px.iter_mut().zip(&conv.bias) {
                        *v = (*v + b).max(0.0);
                    }
                }
            });
        Map {
            w: ow,
            h: oh,
            c: cout,
            data,
        }
    }

    /// Max-pooling with window k and stride s, no padding, floor (PyTorch's defaults).
    fn max_pool(&self, k: usize, s: usize) -> Map {
        let (oh, ow, c) = ((self.h - k) / s + 1, (self.w - k) / s + 1, self.c);
        let mut data = vec![0f32; oh * ow * c];
        data.par_chunks_mut(ow * c)
            .enumerate()
            .for_each(|(oy, out)| {
                for ox in 0..ow {
                    let o = &mut out[ox * c..][..c];
                    o.fill(f32::NEG_INFINITY);
                    for y in oy * s..oy * s + k {
                        for x in ox * s..ox * s + k {
                            let i = &self.data[(y * self.w + x) * c..][..c];
                            for (o, &v) in o.iter_mut().zip(i) {
                                *o = o.max(v);
                            }
                        }
                    }
                }
            });
        Map {
            w: ow,
            h: oh,
            c,
            data,
        }
    }
}

/// One layer's term: the mean over pixels of `Σ_c w_c (f̂a_c − f̂b_c)²`,
/// `f̂ = f / (‖f‖ + ε)`. Row sums are added in row order, so the result does not depend
/// on the thread schedule.
fn layer_distance(a: &Map, b: &Map, lin: &[f32]) -> f64 {
    let c = a.c;
    let row_sums: Vec<f64> = a
        .data
        .par_chunks(a.w * c)
        .zip(b.data.par_chunks(b.w * c))
        .map(|(ra, rb)| {
            ra.chunks_exact(c)
                .zip(rb.chunks_exact(c))
                .map(|(pa, pb)| {
                    let norm = |p: &[f32]| p.iter().map(|&v| v as f64 * v as f64).sum::<f64>();
                    let ia = 1.0 / (norm(pa).sqrt() + NORM_EPS);
                    let ib = 1.0 / (norm(pb).sqrt() + NORM_EPS);
                    pa.iter()
                        .zip(pb)
                        .zip(lin)
                        .map(|((&x, &y), &w)| {
                            let d = x as f64 * ia - y as f64 * ib;
                            w as f64 * d * d
                        })
                        .sum::<f64>()
                })
                .sum::<f64>()
        })
        .collect();
    row_sums.iter().sum::<f64>() / (a.w * a.h) as f64
}
