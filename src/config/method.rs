//! Method configs (`pipelines/methods/*.toml`) as written: flat fields, read here and
//! turned into one checked, typed value by [`crate::method::Method::resolve`]. Fields that
//! only apply to some methods are optional, and giving one where it does not apply is an
//! error there (it would otherwise be silently ignored).

use anyhow::Result;
use serde::{Deserialize, Serialize};

use super::parse;

/// `position_encoding`: how a sample's position is fed to the MLP.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PositionKind {
    /// Positional encoding of the sample point (NeRF), identity included.
    Pe,
    /// Integrated positional encoding over the conical frustum (Mip-NeRF), no identity.
    Ipe,
    /// The backbone encodes the sample itself (the hash grid's levels, `[model] kind =
    /// "hashgrid"`), with Zip-NeRF's parts where `zip_*` ask for them.
    Hash,
}

/// `sampler`: where a ray's samples go, chosen independently of the position encoding
/// (except that IPE integrates over intervals, so it needs `"intervals"`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SamplerKind {
    /// Points (NeRF); a PE field is fed the point.
    Points,
    /// Fenceposts bounding intervals (Mip-NeRF); a PE field is fed each interval's midpoint.
    Intervals,
}

/// `scale_input`: what of the pixel footprint s is appended to the position features.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ScaleKind {
    None,
    /// s = z/f appended as one raw number.
    Raw,
    /// s encoded as [sin(2^l π s), cos(2^l π s)], l < scale_bands.
    Pe,
    /// log₂(s / s_ref) encoded with scale_bands bands (see [`crate::method::ScaleInput::Log`]).
    Log,
}

/// `density_activation`: raw network output → density.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DensityActivation {
    Relu,
    Softplus,
}

/// A method file as written. See `pipelines/methods/nerf.toml` for every field explained.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MethodConfig {
    pub name: String,
    pub position_encoding: PositionKind,
    /// PE: bands 0..L−1; IPE: degrees 0..L−1 (required for both; not for `"hash"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position_bands: Option<usize>,
    pub sampler: SamplerKind,
    pub direction_bands: usize,
    pub scale_input: ScaleKind,
    /// `scale_input = "pe"` only: frequency bands of the footprint encoding.
    #[serde(default)]
    pub scale_bands: Option<usize>,
    /// `scale_input` raw or pe only: s is multiplied by this before it is fed (1 = the
    /// study's definition).
    #[serde(default)]
    pub scale_multiplier: Option<f32>,
    /// One MLP for coarse and fine (Mip-NeRF) instead of two.
    pub shared_mlp: bool,
    /// Points (`sampler = "points"`) only: the fine pass evaluates coarse ∪ fine
    /// samples (NeRF) or only the resampled ones.
    #[serde(default)]
    pub merge_coarse_samples: Option<bool>,
    /// Weight each ray's loss by its level's 4^level multiplier (Mip-NeRF's area loss).
    pub use_lossmult: bool,
    pub coarse_loss_weight: f32,
    pub density_activation: DensityActivation,
    pub density_bias: f32,
    pub rgb_padding: f32,
    /// Intervals (`sampler = "intervals"`) only: blur the coarse weights (max of
    /// neighbours, then mean) before resampling.
    #[serde(default)]
    pub resample_blur: Option<bool>,
    pub resample_padding: f32,
    /// `position_encoding = "hash"` only, each needing intervals: Zip-NeRF's per-level
    /// downweighting, its hexagonal multisamples, its appended scale feature
    /// ([`crate::field::inputs::ZipParts`]; absent = off).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub zip_downweight: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub zip_multisample: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub zip_scale_feature: Option<bool>,
}

/// The methods shipped in `pipelines/methods/`.
pub const METHOD_NAMES: &[&str] = &["nerf", "scale_raw", "scale_pe", "scale_log", "mipnerf"];

/// The methods shipped for the hash-grid backbone (a preset with `[model] kind =
/// "hashgrid"`, such as `grid`): the grid alone, with the study's footprint input and ours,
/// and with Zip-NeRF's anti-aliasing.
pub const GRID_METHOD_NAMES: &[&str] = &["grid", "grid_scale_pe", "grid_scale_log", "zip"];

/// Reads a method file by name or path: (where it came from, its fields). Use
/// [`crate::method::Method::load`] for the checked method.
pub fn load_method(name_or_path: &str) -> Result<(String, MethodConfig)> {
    parse("methods", name_or_path)
}
