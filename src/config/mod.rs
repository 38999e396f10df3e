//! Scene, method and preset configs (`pipelines/`).
//!
//! A config is named (`scale_pe`, `cpu`, `checkers`) or given as a path to a `.toml`.
//! Named configs are looked up in `./pipelines/<kind>/<name>.toml` first, so a user can
//! edit them, and fall back to the copies compiled into the binaries, so every stage runs
//! from any directory. Unknown names are an error that lists the valid ones.

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Config files compiled into the binaries: (kind, name, text).
const EMBEDDED: &[(&str, &str, &str)] = &[
    (
        "presets",
        "tiny",
        include_str!("../../pipelines/presets/tiny.toml"),
    ),
    (
        "presets",
        "cpu",
        include_str!("../../pipelines/presets/cpu.toml"),
    ),
    (
        "presets",
        "paper",
        include_str!("../../pipelines/presets/paper.toml"),
    ),
    (
        "methods",
        "nerf",
        include_str!("../../pipelines/methods/nerf.toml"),
    ),
    (
        "methods",
        "scale_raw",
        include_str!("../../pipelines/methods/scale_raw.toml"),
    ),
    (
        "methods",
        "scale_pe",
        include_str!("../../pipelines/methods/scale_pe.toml"),
    ),
    (
        "methods",
        "mipnerf",
        include_str!("../../pipelines/methods/mipnerf.toml"),
    ),
    (
        "scenes",
        "checkers",
        include_str!("../../pipelines/scenes/checkers.toml"),
    ),
    (
        "scenes",
        "lego",
        include_str!("../../pipelines/scenes/lego.toml"),
    ),
    (
        "scenes",
        "alcove",
        include_str!("../../pipelines/scenes/alcove.toml"),
    ),
    (
        "scenes",
        "fern",
        include_str!("../../pipelines/scenes/fern.toml"),
    ),
];

/// Names of the embedded configs of one kind (`presets`, `methods`, `scenes`).
pub fn embedded_names(kind: &str) -> Vec<&'static str> {
    EMBEDDED
        .iter()
        .filter(|(k, _, _)| *k == kind)
        .map(|(_, n, _)| *n)
        .collect()
}

/// Names available for a kind: the embedded ones plus any `./pipelines/<kind>/*.toml`.
pub fn available_names(kind: &str) -> Vec<String> {
    let mut names: Vec<String> = embedded_names(kind).iter().map(|s| s.to_string()).collect();
    if let Ok(rd) = std::fs::read_dir(Path::new("pipelines").join(kind)) {
        for e in rd.flatten() {
            let p = e.path();
            if p.extension().map_or(false, |x| x == "toml") {
                if let Some(stem) = p.file_stem().and_then(|s| s.to_str()) {
                    if !names.iter().any(|n| n == stem) {
                        names.push(stem.to_string());
                    }
                }
            }
        }
    }
    names.sort();
    names
}

/// Resolves a config by name or path to (source description, TOML text).
pub fn load_text(kind: &str, name_or_path: &str) -> Result<(String, String)> {
    let as_path = Path::new(name_or_path);
    if name_or_path.ends_with(".toml") || name_or_path.contains('/') {
        let text = std::fs::read_to_string(as_path)
            .with_context(|| format!("cannot read config file {}", as_path.display()))?;
        return Ok((as_path.display().to_string(), text));
    }
    let local: PathBuf = Path::new("pipelines")
        .join(kind)
        .join(format!("{name_or_path}.toml"));
    if local.is_file() {
        let text = std::fs::read_to_string(&local)
            .with_context(|| format!("cannot read config file {}", local.display()))?;
        return Ok((local.display().to_string(), text));
    }
    if let Some((_, _, text)) = EMBEDDED
        .iter()
        .find(|(k, n, _)| *k == kind && *n == name_or_path)
    {
        return Ok((
            format!("embedded pipelines/{kind}/{name_or_path}.toml"),
            text.to_string(),
        ));
    }
    let singular = kind.trim_end_matches('s');
    bail!(
        "unknown {singular} '{name_or_path}': valid {kind} are {}",
        available_names(kind).join(", ")
    )
}

fn parse<T: serde::de::DeserializeOwned>(kind: &str, name_or_path: &str) -> Result<(String, T)> {
    let (source, text) = load_text(kind, name_or_path)?;
    let value: T = toml::from_str(&text).with_context(|| format!("{source}: invalid config"))?;
    Ok((source, value))
}

// ---------------------------------------------------------------- scenes

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Background {
    /// Composite RGBA images over white (Blender objects).
    White,
    /// Composite over black.
    Black,
    /// Images carry no alpha (forward-facing captures): use RGB as is.
    None,
}

impl Background {
    /// The background colour for compositing, if any.
    pub fn colour(self) -> Option<f32> {
        match self {
            Background::White => Some(1.0),
            Background::Black => Some(0.0),
            Background::None => None,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SceneKind {
    /// Rendered by `synth` into the nerf_synthetic layout.
    Synthetic,
    /// A real nerf_synthetic (Blender) dataset on disk.
    Blender,
    /// A real LLFF forward-facing capture on disk (`poses_bounds.npy` + `images/`).
    Llff,
}

/// The on-disk layout of a scene's dataset.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DatasetFormat {
    /// `transforms_{split}.json` + RGBA PNGs (nerf_synthetic).
    #[default]
    Blender,
    /// `poses_bounds.npy` + `images/` (`images_N/`), LLFF.
    Llff,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneConfig {
    pub name: String,
    pub kind: SceneKind,
    /// Dataset directory for `blender` scenes (relative to the repository root).
    #[serde(default)]
    pub data: Option<String>,
    pub background: Background,
    /// Ray bounds in camera depth (t along the unnormalised direction).
    pub near: f32,
    pub far: f32,
    /// Dataset layout of a `synthetic` scene (what `synth` writes); `llff` scenes are LLFF
    /// and `blender` scenes Blender whatever this says (a contradiction is an error).
    #[serde(default)]
    pub format: Option<DatasetFormat>,
    /// The scene is forward-facing: rays are mapped to NDC (LLFF layout only).
    #[serde(default)]
    pub forward_facing: bool,
    /// LLFF: the images used are 1/factor of the originals (`images_<factor>/`, or
    /// `images/` shrunk at load). Default 4, as Mip-NeRF's LLFF config.
    #[serde(default)]
    pub factor: Option<u32>,
    /// Procedural description, read by `synth` (only for `synthetic` scenes).
    #[serde(default)]
    pub synth: Option<toml::Value>,
}

impl SceneConfig {
    /// The layout of the scene's dataset on disk.
    pub fn format(&self) -> DatasetFormat {
        match self.kind {
            SceneKind::Llff => DatasetFormat::Llff,
            SceneKind::Blender => DatasetFormat::Blender,
            SceneKind::Synthetic => self.format.unwrap_or_default(),
        }
    }
}

pub fn load_scene(name_or_path: &str) -> Result<SceneConfig> {
    let (source, scene): (String, SceneConfig) = parse("scenes", name_or_path)?;
    if !(scene.near >= 0.0 && scene.far > scene.near && scene.far.is_finite()) {
        bail!(
            "{source}: near = {} and far = {}: expected 0 <= near < far < inf",
            scene.near,
            scene.far
        );
    }
    if scene.kind == SceneKind::Synthetic && scene.synth.is_none() {
        bail!("{source}: a synthetic scene needs a [synth] table");
    }
    if let Some(f) = scene.format {
        if scene.kind != SceneKind::Synthetic && f != scene.format() {
            bail!("{source}: format = \"{}\" contradicts kind = \"{}\" (format is only for synthetic scenes)", format!("{f:?}").to_lowercase(), format!("{:?}", scene.kind).to_lowercase());
        }
    }
    if scene.forward_facing && scene.format() != DatasetFormat::Llff {
        bail!("{source}: forward_facing = true needs the LLFF layout (kind = \"llff\", or format = \"llff\" for a synthetic scene)");
    }
    if scene.factor.is_some() && scene.format() != DatasetFormat::Llff {
        bail!("{source}: factor is an LLFF setting (images_<factor>/); this scene is in the Blender layout");
    }
    if scene.factor == Some(0) {
        bail!("{source}: factor = 0: expected a downsampling factor >= 1");
    }
    Ok(scene)
}

// ---------------------------------------------------------------- methods

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PositionEncoding {
    /// Positional encoding of the sample point (NeRF), identity included.
    Pe,
    /// Integrated positional encoding over the conical frustum (Mip-NeRF), no identity.
    Ipe,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ScaleInput {
    None,
    /// s = z/f appended as one raw number.
    Raw,
    /// s encoded as [sin(2^l π s), cos(2^l π s)], l < scale_bands.
    Pe,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DensityActivation {
    Relu,
    Softplus,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MethodConfig {
    pub name: String,
    pub position_encoding: PositionEncoding,
    /// PE: bands 0..L−1; IPE: degrees 0..L−1.
    pub position_bands: usize,
    pub direction_bands: usize,
    pub scale_input: ScaleInput,
    pub scale_bands: usize,
    /// s is multiplied by this before it is fed (1 = the study's definition).
    pub scale_multiplier: f32,
    /// One MLP for coarse and fine (Mip-NeRF) instead of two.
    pub shared_mlp: bool,
    /// Fine pass evaluates coarse ∪ fine samples (NeRF) or only the resampled ones.
    pub merge_coarse_samples: bool,
    /// Weight each ray's loss by its level's 4^level multiplier (Mip-NeRF's area loss).
    pub use_lossmult: bool,
    pub coarse_loss_weight: f32,
    pub density_activation: DensityActivation,
    pub density_bias: f32,
    pub rgb_padding: f32,
    /// Blur the coarse weights (max of neighbours, then mean) before resampling.
    pub resample_blur: bool,
    pub resample_padding: f32,
}

impl MethodConfig {
    /// Width of the position features fed to the MLP: 63 (nerf), 64 (scale_raw),
    /// 71 (scale_pe), 96 (mipnerf) with the default bands.
    pub fn position_features(&self) -> usize {
        let pos = match self.position_encoding {
            PositionEncoding::Pe => 3 + 6 * self.position_bands,
            PositionEncoding::Ipe => 6 * self.position_bands,
        };
        pos + self.scale_features()
    }

    pub fn scale_features(&self) -> usize {
        match self.scale_input {
            ScaleInput::None => 0,
            ScaleInput::Raw => 1,
            ScaleInput::Pe => 2 * self.scale_bands,
        }
    }

    /// Width of the view-direction features (PE with identity): 27 for 4 bands.
    pub fn direction_features(&self) -> usize {
        3 + 6 * self.direction_bands
    }

    /// Samples are intervals between fenceposts (Mip-NeRF) rather than points (NeRF).
    pub fn uses_intervals(&self) -> bool {
        self.position_encoding == PositionEncoding::Ipe
    }
}

pub const METHOD_NAMES: &[&str] = &["nerf", "scale_raw", "scale_pe", "mipnerf"];

pub fn load_method(name_or_path: &str) -> Result<MethodConfig> {
    let (_, m): (String, MethodConfig) = parse("methods", name_or_path)?;
    Ok(m)
}

// ---------------------------------------------------------------- presets

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    pub width: usize,
    pub depth: usize,
    pub skip: usize,
    pub view_width: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SamplingConfig {
    pub n_coarse: usize,
    pub n_fine: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    pub iterations: usize,
    pub batch_rays: usize,
    pub lr_init: f32,
    pub lr_final: f32,
    pub val_every: usize,
    pub val_rays_per_scale: usize,
    pub checkpoint_every: usize,
    pub log_every: usize,
    pub seed: u64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenderConfig {
    pub chunk_rays: usize,
}

/// Per-method overrides inside a preset (`[methods.mipnerf.sampling]`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MethodOverride {
    #[serde(default)]
    pub sampling: Option<SamplingConfig>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PresetConfig {
    pub name: String,
    pub model: ModelConfig,
    pub sampling: SamplingConfig,
    pub train: TrainConfig,
    pub render: RenderConfig,
    #[serde(default)]
    pub methods: std::collections::BTreeMap<String, MethodOverride>,
}

/// Hidden widths the model code is compiled for (dfdx layer widths are types).
pub const SUPPORTED_WIDTHS: &[usize] = &[32, 64, 128, 256];

impl PresetConfig {
    /// The sample counts for a method, with the preset's per-method override applied.
    pub fn sampling_for(&self, method: &str) -> SamplingConfig {
        self.methods
            .get(method)
            .and_then(|o| o.sampling.clone())
            .unwrap_or_else(|| self.sampling.clone())
    }
}

pub fn load_preset(name_or_path: &str) -> Result<PresetConfig> {
    let (source, p): (String, PresetConfig) = parse("presets", name_or_path)?;
    let m = &p.model;
    if !SUPPORTED_WIDTHS.contains(&m.width) || m.view_width * 2 != m.width {
        bail!(
            "{source}: model.width = {} and model.view_width = {}: expected width in {:?} and view_width = width / 2",
            m.width, m.view_width, SUPPORTED_WIDTHS
        );
    }
    if m.depth < 2 || m.skip == 0 || m.skip >= m.depth {
        bail!("{source}: model.depth = {} and model.skip = {}: expected depth >= 2 and 0 < skip < depth", m.depth, m.skip);
    }
    let t = &p.train;
    if t.iterations == 0 || t.batch_rays == 0 || !(t.lr_init > 0.0 && t.lr_final > 0.0) {
        bail!("{source}: train.iterations, train.batch_rays, train.lr_init and train.lr_final must be positive");
    }
    for (name, s) in std::iter::once(("", &p.sampling)).chain(
        p.methods
            .iter()
            .filter_map(|(k, o)| o.sampling.as_ref().map(|s| (k.as_str(), s))),
    ) {
        if s.n_coarse < 2 {
            bail!(
                "{source}: sampling.n_coarse = {} {name}: expected at least 2",
                s.n_coarse
            );
        }
    }
    Ok(p)
}
