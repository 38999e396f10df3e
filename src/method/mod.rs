//! A method: everything that decides how a ray becomes network inputs and a pixel —
//! vanilla NeRF, the scale-conditioned variants, Mip-NeRF, or any recombination of their
//! parts. A method file (`pipelines/methods/*.toml`) is resolved once, at load, against
//! the preset's sample counts into a [`Method`] of enums; combinations that do not make
//! sense are errors there. The render and train layers ask the method (evaluations per
//! ray, sample placement in [`placement`], the fields and their input encodings,
//! activations, loss weights) and never read a method's name or flags themselves.

pub mod placement;

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

use crate::config::check::{self, Origin};
use crate::config::{
    load_method, DensityActivation, MethodConfig, ModelConfig, PositionKind, PresetConfig,
    SamplerKind, SamplingConfig, ScaleKind,
};
use crate::data::camera::footprint_at;
use crate::data::manifest::RayTable;
use crate::field::networks::Networks;
use crate::field::{self, activations, Encoding};
use crate::ray::volume::Spacing;

pub use crate::field::inputs::{PositionEncoding, ScaleInput, ZipParts, DIRECTION_BANDS};

/// Which MLP evaluates which pass.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum NetworkLayout {
    /// A coarse and a fine MLP (NeRF).
    CoarseFine,
    /// One MLP for both passes (Mip-NeRF).
    Shared,
}

/// Where samples go along a ray, and how the fine pass resamples the coarse weights.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Sampler {
    /// NeRF: points; the fine points are drawn from the coarse weights over the bins
    /// between coarse midpoints, and with `merge` the fine pass evaluates coarse ∪ fine.
    Points { merge: bool, padding: f32 },
    /// Mip-NeRF: fenceposts bounding intervals; the fine fenceposts are drawn from the
    /// coarse weights, blurred first (max of neighbours, then mean) with `blur`.
    Intervals { blur: bool, padding: f32 },
}

/// Raw density output → density: `activation(raw + bias)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Density {
    pub activation: DensityActivation,
    pub bias: f32,
}

/// How the passes' errors make the loss.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LossWeights {
    /// Weight of the coarse pass (the fine pass weighs 1).
    pub coarse: f32,
    /// Weight each ray by its level's 4^level multiplier (Mip-NeRF's area loss).
    pub area_weighted: bool,
}

/// A method resolved against a preset's sample counts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Method {
    pub name: String,
    pub position: PositionEncoding,
    pub scale: ScaleInput,
    pub networks: NetworkLayout,
    pub sampler: Sampler,
    /// Coarse and fine samples per ray (points, or intervals).
    pub samples: SamplingConfig,
    pub density: Density,
    /// Colour = sigmoid(raw)·(1 + 2p) − p.
    pub colour_padding: f32,
    pub loss: LossWeights,
}

impl Method {
    /// Loads a method file by name or path and resolves it for `preset`.
    pub fn load(name_or_path: &str, preset: &PresetConfig) -> Result<Self> {
        let (source, cfg) = load_method(name_or_path)?;
        Self::resolve(&cfg, Origin::File(&source), preset)
    }

    /// Checks a method file's fields and combines them, with the preset's sample counts
    /// for this method, into a method. `origin` names the file in messages.
    pub fn resolve(cfg: &MethodConfig, origin: Origin, preset: &PresetConfig) -> Result<Self> {
        check::one_of(
            origin,
            "direction_bands",
            cfg.direction_bands,
            &[DIRECTION_BANDS],
        )?;
        let coarse_weight = check::real(
            origin,
            "coarse_loss_weight",
            cfg.coarse_loss_weight,
            0.0,
            100.0,
        )?;
        let method = Method {
            name: cfg.name.clone(),
            position: resolve_position(cfg, origin)?,
            scale: resolve_scale(cfg, origin)?,
            networks: if cfg.shared_mlp {
                NetworkLayout::Shared
            } else {
                NetworkLayout::CoarseFine
            },
            sampler: resolve_sampler(cfg, origin)?,
            samples: preset.sampling_for(&cfg.name),
            density: Density {
                activation: cfg.density_activation,
                bias: check::real(origin, "density_bias", cfg.density_bias, -100.0, 100.0)?,
            },
            colour_padding: check::real(origin, "rgb_padding", cfg.rgb_padding, 0.0, 0.5)?,
            loss: LossWeights {
                coarse: coarse_weight,
                area_weighted: cfg.use_lossmult,
            },
        };
        Ok(method)
    }

    /// The method with its data-dependent parts taken from the training rays: for
    /// `scale_log`, s_ref = the mean footprint of the full-resolution rays at their near
    /// bound. Other methods are returned unchanged.
    pub fn with_footprint_reference(mut self, table: &RayTable) -> Result<Self> {
        if let ScaleInput::Log { reference, .. } = &mut self.scale {
            let (mut sum, mut n) = (0f64, 0usize);
            for i in (0..table.len()).filter(|&i| table.level[i] == 0) {
                let [s0, s1] = table.footprint[i];
                sum += footprint_at(s0, s1, table.near[i]) as f64;
                n += 1;
            }
            let s = (sum / n.max(1) as f64) as f32;
            if !(s.is_finite() && s > 0.0) {
                bail!(
                    "method '{}': the footprint of the full-resolution training rays at their \
                     near bound is {s}, no reference for scale_input = \"log\"",
                    self.name
                );
            }
            *reference = s;
        }
        Ok(self)
    }

    /// The method with `offset` added to its density bias (`train --density-bias-offset`).
    pub fn with_density_bias_offset(mut self, offset: f32) -> Result<Self> {
        check::real(Origin::Flag, "density-bias-offset", offset, -100.0, 100.0)?;
        self.density.bias += offset;
        Ok(self)
    }

    /// The method with other sample counts (render sweeps), checked as the flag `flag`.
    pub fn with_samples(mut self, n_coarse: usize, n_fine: usize, flag: &str) -> Result<Self> {
        self.samples = SamplingConfig {
            n_coarse: check::count(Origin::Flag, flag, n_coarse, 2, check::MAX_SAMPLES)?,
            n_fine: check::count(Origin::Flag, flag, n_fine, 1, check::MAX_SAMPLES)?,
        };
        Ok(self)
    }

    /// The encodings of the fields' inputs.
    pub fn encoding(&self) -> Encoding {
        Encoding {
            position: self.position,
            scale: self.scale,
        }
    }

    /// Width of the position features (the footprint features included): 63 (nerf), 64
    /// (scale_raw), 71 (scale_pe), 96 (mipnerf) with the default bands.
    pub fn position_features(&self) -> usize {
        self.encoding().position_features()
    }

    /// Width of the footprint features, the last columns of the position features.
    pub fn scale_features(&self) -> usize {
        self.encoding().scale_features()
    }

    /// Samples are points or the fenceposts of intervals.
    pub fn spacing(&self) -> Spacing {
        match self.sampler {
            Sampler::Points { .. } => Spacing::Points,
            Sampler::Intervals { .. } => Spacing::Intervals,
        }
    }

    /// Network evaluations per ray: (coarse pass, fine pass).
    pub fn evals_per_ray(&self) -> (usize, usize) {
        let SamplingConfig { n_coarse, n_fine } = self.samples;
        match self.sampler {
            Sampler::Points { merge: true, .. } => (n_coarse, n_coarse + n_fine),
            Sampler::Points { merge: false, .. } | Sampler::Intervals { .. } => (n_coarse, n_fine),
        }
    }

    /// Density and dσ/draw for one raw network output.
    #[inline]
    pub fn density(&self, raw: f32) -> (f32, f32) {
        activations::density(raw + self.density.bias, self.density.activation)
    }

    /// Colour channel and dc/draw for one raw network output.
    #[inline]
    pub fn colour(&self, raw: f32) -> (f32, f32) {
        activations::colour(raw, self.colour_padding)
    }

    /// The coarse pass's weight in the loss (the fine pass weighs 1).
    pub fn coarse_loss_weight(&self) -> f32 {
        self.loss.coarse
    }

    /// A ray's weight in the loss, given its level's loss multiplier 4^level.
    pub fn ray_weight(&self, lossmult: f32) -> f32 {
        if self.loss.area_weighted {
            lossmult
        } else {
            1.0
        }
    }

    /// The method's fields for a preset's `[model]` (the backbone and its size), seeded
    /// (same seed → same parameters).
    pub fn build_networks(&self, model: &ModelConfig, seed: u64) -> Result<Networks> {
        let backbone = model.backbone(Origin::Flag, "")?;
        field::check_inputs(&backbone, &self.encoding())
            .map_err(|e| anyhow::anyhow!("method '{}': {e}", self.name))?;
        let build = |k: u64| {
            field::build(
                &backbone,
                self.encoding(),
                seed.wrapping_mul(2).wrapping_add(k),
            )
        };
        Ok(Networks {
            coarse: build(1)?,
            fine: match self.networks {
                NetworkLayout::CoarseFine => Some(build(2)?),
                NetworkLayout::Shared => None,
            },
            occupancy: None,
        })
    }
}

/// An error for a field given where it does not apply.
fn not_for(origin: Origin, field: &str, what: &str) -> Result<()> {
    bail!(
        "{}: {field} does not apply to {what}: remove it",
        origin.source()
    )
}

fn resolve_position(cfg: &MethodConfig, origin: Origin) -> Result<PositionEncoding> {
    let zip_fields = [
        ("zip_downweight", cfg.zip_downweight),
        ("zip_multisample", cfg.zip_multisample),
        ("zip_scale_feature", cfg.zip_scale_feature),
    ];
    let bands = |min: usize| -> Result<usize> {
        if let Some((name, _)) = zip_fields.iter().find(|(_, v)| v.is_some()) {
            not_for(origin, name, "a position encoding other than \"hash\"")?;
        }
        let Some(bands) = cfg.position_bands else {
            bail!(
                "{}: position_encoding = \"{}\" needs position_bands",
                origin.source(),
                if min == 0 { "pe" } else { "ipe" }
            );
        };
        check::count(origin, "position_bands", bands, min, 16)
    };
    Ok(match cfg.position_encoding {
        PositionKind::Pe => PositionEncoding::Pe { bands: bands(0)? },
        PositionKind::Ipe => PositionEncoding::Ipe { degrees: bands(1)? },
        PositionKind::Hash => {
            if cfg.position_bands.is_some() {
                not_for(
                    origin,
                    "position_bands",
                    "position_encoding = \"hash\" (the grid's levels are the model's)",
                )?;
            }
            let zip = ZipParts {
                downweight: cfg.zip_downweight.unwrap_or(false),
                multisample: cfg.zip_multisample.unwrap_or(false),
                scale_feature: cfg.zip_scale_feature.unwrap_or(false),
            };
            if zip.any() && cfg.sampler != SamplerKind::Intervals {
                bail!(
                    "{}: zip_downweight / zip_multisample / zip_scale_feature read each \
                     interval's conical frustum: they need sampler = \"intervals\"",
                    origin.source()
                );
            }
            if zip.scale_feature && !zip.downweight {
                bail!(
                    "{}: zip_scale_feature = true appends the downweighting's ω: it needs \
                     zip_downweight = true",
                    origin.source()
                );
            }
            PositionEncoding::Hash { zip }
        }
    })
}

fn resolve_scale(cfg: &MethodConfig, origin: Origin) -> Result<ScaleInput> {
    let multiplier =
        |m: Option<f32>| check::positive(origin, "scale_multiplier", m.unwrap_or(1.0), 1e6);
    Ok(match cfg.scale_input {
        ScaleKind::None => {
            if cfg.scale_bands.is_some() || cfg.scale_multiplier.is_some() {
                not_for(
                    origin,
                    "scale_bands / scale_multiplier",
                    "scale_input = \"none\"",
                )?;
            }
            ScaleInput::None
        }
        ScaleKind::Raw => {
            if cfg.scale_bands.is_some() {
                not_for(origin, "scale_bands", "scale_input = \"raw\"")?;
            }
            ScaleInput::Raw {
                multiplier: multiplier(cfg.scale_multiplier)?,
            }
        }
        ScaleKind::Log => {
            if cfg.scale_multiplier.is_some() {
                not_for(
                    origin,
                    "scale_multiplier",
                    "scale_input = \"log\" (s is divided by s_ref)",
                )?;
            }
            let Some(bands) = cfg.scale_bands else {
                bail!(
                    "{}: scale_input = \"log\" needs scale_bands",
                    origin.source()
                );
            };
            ScaleInput::Log {
                bands: check::count(origin, "scale_bands", bands, 1, 16)?,
                reference: 0.0,
            }
        }
        ScaleKind::Pe => {
            let Some(bands) = cfg.scale_bands else {
                bail!(
                    "{}: scale_input = \"pe\" needs scale_bands",
                    origin.source()
                );
            };
            ScaleInput::Pe {
                bands: check::count(origin, "scale_bands", bands, 1, 16)?,
                multiplier: multiplier(cfg.scale_multiplier)?,
            }
        }
    })
}

fn resolve_sampler(cfg: &MethodConfig, origin: Origin) -> Result<Sampler> {
    let padding = check::real(origin, "resample_padding", cfg.resample_padding, 0.0, 1.0)?;
    Ok(match cfg.sampler {
        SamplerKind::Points => {
            if cfg.position_encoding == PositionKind::Ipe {
                bail!(
                    "{}: sampler = \"points\" with position_encoding = \"ipe\": the integrated \
                     encoding needs intervals (sampler = \"intervals\")",
                    origin.source()
                );
            }
            if cfg.resample_blur.is_some() {
                not_for(origin, "resample_blur", "points (sampler = \"points\")")?;
            }
            let Some(merge) = cfg.merge_coarse_samples else {
                bail!(
                    "{}: sampler = \"points\" needs merge_coarse_samples",
                    origin.source()
                );
            };
            Sampler::Points { merge, padding }
        }
        SamplerKind::Intervals => {
            if cfg.merge_coarse_samples.is_some() {
                not_for(
                    origin,
                    "merge_coarse_samples",
                    "intervals (sampler = \"intervals\")",
                )?;
            }
            Sampler::Intervals {
                blur: cfg.resample_blur.unwrap_or(false),
                padding,
            }
        }
    })
}
