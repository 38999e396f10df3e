//! Preset configs (`pipelines/presets/*.toml`): the network size, sample counts, training
//! budget and schedule, and the render chunk, shared by every method of a comparison.

use anyhow::Result;
use serde::{Deserialize, Serialize};

use super::check::{self, Origin};
use super::parse;
use super::ModelConfig;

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
    /// Safeguards of the references against early collapse (0 = off; docs/presets.md, "Safeguards").
    #[serde(default)]
    pub safeguards: Safeguards,
}

/// The references' safeguards against runs that collapse early, all off by default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Safeguards {
    /// Mip-NeRF's learning-rate warm-up: the rate is multiplied by
    /// `mult + (1 − mult)·sin(π/2 · min(step / lr_warmup_steps, 1))` (2500 and 0.01 there).
    pub lr_warmup_steps: usize,
    pub lr_warmup_mult: f32,
    /// nerf-pytorch's centre crop: for the first `precrop_iters` iterations rays are drawn
    /// only from the central `precrop_frac` of every image (500 and 0.5 for lego there).
    pub precrop_iters: usize,
    pub precrop_frac: f32,
    /// Global gradient-norm clipping (0: off; Mip-NeRF's `grad_max_norm`).
    pub grad_max_norm: f32,
}

impl Default for Safeguards {
    fn default() -> Self {
        Self {
            lr_warmup_steps: 0,
            lr_warmup_mult: 0.01,
            precrop_iters: 0,
            precrop_frac: 0.5,
            grad_max_norm: 0.0,
        }
    }
}

impl Safeguards {
    /// Iterations during which training is still warming up (the collapse guard waits).
    pub fn warmup(&self) -> usize {
        self.lr_warmup_steps.max(self.precrop_iters)
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenderConfig {
    pub chunk_rays: usize,
}

/// Per-method overrides inside a preset (`[methods.mipnerf.model]`,
/// `[methods.mipnerf.sampling]`, `[methods.mipnerf.train]`): how a method's authors train
/// it, beside the shared budget.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MethodOverride {
    #[serde(default)]
    pub model: Option<ModelOverride>,
    #[serde(default)]
    pub sampling: Option<SamplingConfig>,
    #[serde(default)]
    pub train: Option<TrainOverride>,
}

/// The model fields a method may set for itself in a preset: its initialisation (the
/// network's size is the shared budget).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelOverride {
    #[serde(default)]
    pub init: Option<String>,
}

/// The training fields a method may set for itself in a preset.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainOverride {
    #[serde(default)]
    pub lr_init: Option<f32>,
    #[serde(default)]
    pub lr_final: Option<f32>,
    #[serde(default)]
    pub safeguards: Option<Safeguards>,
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
    /// What one run of this preset asks a scheduler for (`make sweep`, Slurm); a preset
    /// without a `[resources]` table gets [`Resources::default`].
    #[serde(default)]
    pub resources: Resources,
    /// `[occupancy]`: an occupancy grid learned from the field's density narrows each ray's
    /// bounds to where the scene is (off without the table; not written when off, so the
    /// files of a run without it are what they were).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub occupancy: Option<OccupancyTable>,
}

/// The occupancy grid's schedule (`[occupancy]`), the published recipe by default
/// (instant-NGP's appendix E, nerfacc's `OccGridEstimator`): 128³ cells over the box of
/// the training rays, an update every 16 steps, every cell during the first 256, then a
/// quarter of them and the occupied ones; EMA decay 0.95; a cell is occupied when its
/// density exceeds min(mean, threshold / h): `threshold` is an opacity σ·h over one cell of
/// size h (nerfacc's σ·step with the step one cell), 0.01 by default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OccupancyTable {
    #[serde(default = "occupancy_defaults::resolution")]
    pub resolution: usize,
    #[serde(default = "occupancy_defaults::update_every")]
    pub update_every: usize,
    #[serde(default = "occupancy_defaults::warmup_steps")]
    pub warmup_steps: usize,
    #[serde(default = "occupancy_defaults::decay")]
    pub decay: f32,
    #[serde(default = "occupancy_defaults::threshold")]
    pub threshold: f32,
}

mod occupancy_defaults {
    pub fn resolution() -> usize {
        128
    }
    pub fn update_every() -> usize {
        16
    }
    pub fn warmup_steps() -> usize {
        256
    }
    pub fn decay() -> f32 {
        0.95
    }
    pub fn threshold() -> f32 {
        0.01
    }
}

/// The resources of one run (`[resources]`): `make sweep` runs each with `cpus` threads
/// (`RAYON_NUM_THREADS`), and on Slurm asks for `cpus` CPUs, `mem_gb` GiB and `minutes`
/// of wall time per job. Training, not these, decides the results: the same seed and
/// thread count give the same bits wherever a run is.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Resources {
    pub cpus: usize,
    pub mem_gb: usize,
    pub minutes: usize,
}

impl Default for Resources {
    fn default() -> Self {
        Self {
            cpus: 1,
            mem_gb: 2,
            minutes: 30,
        }
    }
}

impl PresetConfig {
    /// The preset as `method` trains with it: its per-method overrides applied (and the
    /// override table dropped, so a checkpoint records what was used).
    pub fn for_method(&self, method: &str) -> PresetConfig {
        let mut p = self.clone();
        if let Some(o) = self.methods.get(method) {
            if let Some(init) = o.model.as_ref().and_then(|m| m.init.as_ref()) {
                p.model.init = init.clone();
            }
            if let Some(s) = &o.sampling {
                p.sampling = s.clone();
            }
            if let Some(t) = &o.train {
                p.train.lr_init = t.lr_init.unwrap_or(p.train.lr_init);
                p.train.lr_final = t.lr_final.unwrap_or(p.train.lr_final);
                if let Some(g) = &t.safeguards {
                    p.train.safeguards = g.clone();
                }
            }
        }
        p.methods.clear();
        p
    }

    /// The sample counts for a method, with the preset's per-method override applied.
    pub fn sampling_for(&self, method: &str) -> SamplingConfig {
        self.methods
            .get(method)
            .and_then(|o| o.sampling.clone())
            .unwrap_or_else(|| self.sampling.clone())
    }
}

/// Reads a preset by name or path and checks every field.
pub fn load_preset(name_or_path: &str) -> Result<PresetConfig> {
    let (source, p): (String, PresetConfig) = parse("presets", name_or_path)?;
    p.check(Origin::File(&source))?;
    Ok(p)
}

/// Command-line overrides of a preset's training budget (`train --iterations …`).
#[derive(Clone, Debug, Default)]
pub struct PresetOverrides {
    pub iterations: Option<usize>,
    pub checkpoint_every: Option<usize>,
    /// Multiplies both learning rates.
    pub lr_scale: Option<f32>,
    /// Replaces `train.seed`: every random draw of the run (initial weights, ray batches,
    /// the validation subset) follows from it.
    pub seed: Option<u64>,
}

impl PresetConfig {
    /// Checks every field, and every per-method override as its method will train with
    /// it; `origin` names the file in messages.
    pub fn check(&self, origin: Origin) -> Result<()> {
        self.check_fields(origin, "")?;
        for name in self.methods.keys() {
            self.for_method(name)
                .check_fields(origin, &format!("methods.{name}."))?;
        }
        Ok(())
    }

    /// Checks the fields of one resolved preset; `prefix` names a per-method table.
    fn check_fields(&self, origin: Origin, prefix: &str) -> Result<()> {
        let f = |field: &str| format!("{prefix}{field}");
        self.model.backbone(origin, prefix)?;
        if let Some(o) = &self.occupancy {
            check::count(origin, "occupancy.resolution", o.resolution, 2, 512)?;
            check::count(
                origin,
                "occupancy.update_every",
                o.update_every,
                1,
                check::MAX_ITERATIONS,
            )?;
            check::count(
                origin,
                "occupancy.warmup_steps",
                o.warmup_steps,
                0,
                check::MAX_ITERATIONS,
            )?;
            check::real(origin, "occupancy.decay", o.decay, 0.01, 0.999)?;
            check::real(origin, "occupancy.threshold", o.threshold, 0.0, 1e6)?;
        }
        check::count(origin, "resources.cpus", self.resources.cpus, 1, 1024)?;
        check::count(origin, "resources.mem_gb", self.resources.mem_gb, 1, 4096)?;
        check::count(
            origin,
            "resources.minutes",
            self.resources.minutes,
            1,
            43200,
        )?;
        // Two coarse samples at least: the fine pass resamples between them.
        let s = &self.sampling;
        check::count(
            origin,
            &f("sampling.n_coarse"),
            s.n_coarse,
            2,
            check::MAX_SAMPLES,
        )?;
        check::count(
            origin,
            &f("sampling.n_fine"),
            s.n_fine,
            1,
            check::MAX_SAMPLES,
        )?;
        let t = &self.train;
        let periods = [
            ("train.iterations", t.iterations),
            ("train.val_every", t.val_every),
            ("train.checkpoint_every", t.checkpoint_every),
            ("train.log_every", t.log_every),
        ];
        for (field, v) in periods {
            check::count(origin, field, v, 1, check::MAX_ITERATIONS)?;
        }
        check::count(origin, "train.batch_rays", t.batch_rays, 1, check::MAX_RAYS)?;
        let per_scale = t.val_rays_per_scale;
        check::count(
            origin,
            "train.val_rays_per_scale",
            per_scale,
            1,
            check::MAX_RAYS,
        )?;
        check::positive(
            origin,
            &f("train.lr_init"),
            t.lr_init,
            check::MAX_LEARNING_RATE,
        )?;
        check::positive(
            origin,
            &f("train.lr_final"),
            t.lr_final,
            check::MAX_LEARNING_RATE,
        )?;
        let g = &t.safeguards;
        let sg = |field: &str| f(&format!("train.safeguards.{field}"));
        let most = check::MAX_ITERATIONS;
        check::count(origin, &sg("lr_warmup_steps"), g.lr_warmup_steps, 0, most)?;
        check::positive(origin, &sg("lr_warmup_mult"), g.lr_warmup_mult, 1.0)?;
        check::count(origin, &sg("precrop_iters"), g.precrop_iters, 0, most)?;
        check::positive(origin, &sg("precrop_frac"), g.precrop_frac, 1.0)?;
        check::real(origin, &sg("grad_max_norm"), g.grad_max_norm, 0.0, 1e6)?;
        let chunk = self.render.chunk_rays;
        check::count(origin, "render.chunk_rays", chunk, 1, check::MAX_RAYS)?;
        Ok(())
    }

    /// The preset with command-line overrides applied, each checked as its field is.
    pub fn with_overrides(&self, o: &PresetOverrides) -> Result<Self> {
        let mut p = self.clone();
        if let Some(n) = o.iterations {
            p.train.iterations =
                check::count(Origin::Flag, "iterations", n, 1, check::MAX_ITERATIONS)?;
        }
        if let Some(n) = o.checkpoint_every {
            p.train.checkpoint_every = check::count(
                Origin::Flag,
                "checkpoint-every",
                n,
                1,
                check::MAX_ITERATIONS,
            )?;
        }
        if let Some(s) = o.lr_scale {
            let s = check::positive(Origin::Flag, "lr-scale", s, 1e6)?;
            p.train.lr_init *= s;
            p.train.lr_final *= s;
        }
        if let Some(seed) = o.seed {
            p.train.seed = seed;
        }
        Ok(p)
    }
}
