//! The train stage: the loop around [`Trainer::step`] — periodic validation per scale,
//! the training log, checkpoints (every `checkpoint_every` iterations, at the end and on
//! SIGINT/SIGTERM), exact resume, and the guard against runs that diverge.
//!
//! A run interrupted and resumed ends with the same weights as an uninterrupted one (same
//! seed and thread count): iteration k's randomness depends on (seed, k) only, and the
//! optimiser state is checkpointed.

use anyhow::{bail, Context, Result};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use crate::config::PresetConfig;
use crate::data::manifest::{RayTable, SplitManifest};
use crate::io::progress;
use crate::io::run_dir::RunDir;
use crate::io::train_log::{LogRow, TrainLog};
use crate::method::Method;
use crate::ray::occupancy::{rays_box, OccupancyConfig, OccupancyGrid};
use crate::train::checkpoint::{self, CheckpointMeta};
use crate::train::collapse::{Collapse, CollapseGuard};
use crate::train::optim::{learning_rate, warmup_multiplier};
use crate::train::skip_guard::SkipGuard;
use crate::train::trainer::Trainer;
use crate::train::validation::{Validation, ValidationSet};

/// Options of one training run. `method` and `preset` are as trained: command-line
/// overrides are applied before (they are what the checkpoint records).
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// The prepared dataset: contains `train/` and `val/` split directories.
    pub prep_dir: PathBuf,
    pub out_dir: PathBuf,
    pub method: Method,
    pub preset: PresetConfig,
    /// Continue from `out_dir/checkpoint.npz` if it exists.
    pub resume: bool,
    /// Show a progress bar.
    pub progress: bool,
    /// Train on when the collapse guard fires (a warning instead of an error).
    pub allow_collapse: bool,
}

/// What a run wrote and measured.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TrainSummary {
    pub checkpoint: PathBuf,
    pub log: PathBuf,
    pub iterations: usize,
    pub elapsed_seconds: f64,
    pub skipped_steps: usize,
    /// Steps the run could have skipped before the guard stopped it ([`SkipGuard::allowed`]).
    pub skipped_steps_allowed: usize,
    pub interrupted: bool,
    pub final_train_psnr: f64,
    /// Last validation PSNR per level.
    pub val_psnr: Vec<f64>,
    /// What a render with no density scores on the same validation rays, per level.
    pub background_psnr: Vec<f64>,
    /// The collapse guard fired (the run went on because `--allow-collapse` was given).
    pub collapsed: bool,
    pub num_params: usize,
    /// The seed every random draw followed (`train.seed`, or `--seed`).
    pub seed: u64,
}

/// The prepared rays a run trains and validates on.
struct TrainingData {
    manifest: SplitManifest,
    table: RayTable,
    validation: ValidationSet,
    /// The rays of the images' centre crops, during the centre-crop warm-up.
    centre: Option<Vec<u32>>,
}

impl TrainingData {
    fn open(opts: &TrainOptions) -> Result<Self> {
        let train_dir = opts.prep_dir.join("train");
        let val_dir = opts.prep_dir.join("val");
        let manifest = SplitManifest::load(&train_dir)?;
        let table = RayTable::load(&train_dir, &manifest)?;
        if table.is_empty() {
            bail!("{}: the train split has no rays", train_dir.display());
        }
        let val_manifest = SplitManifest::load(&val_dir)?;
        let val_table = RayTable::load(&val_dir, &val_manifest)?;
        let t = &opts.preset.train;
        let validation = ValidationSet::new(
            &val_table,
            manifest.num_levels(),
            t.val_rays_per_scale,
            t.seed,
            manifest.background.colour(),
        );
        let g = &t.safeguards;
        let centre = (g.precrop_iters > 0).then(|| manifest.centre_rays(g.precrop_frac));
        Ok(Self {
            manifest,
            table,
            validation,
            centre,
        })
    }
}

/// A run in progress: the trainer, its log and its counters.
struct Run<'a> {
    opts: &'a TrainOptions,
    dir: RunDir,
    scene: String,
    trainer: Trainer,
    log: TrainLog,
    /// Iterations done, and seconds spent on them before this process started.
    iteration: usize,
    elapsed_before: f64,
    started: Instant,
    /// Steps skipped for a non-finite loss or gradient, and the guard that stops a run
    /// skipping too many.
    skips: SkipGuard,
    /// The last validation PSNR per level, and the last step's train PSNR.
    last_val: Vec<f64>,
    last_train_psnr: f64,
    guard: CollapseGuard,
    collapsed: bool,
}

impl Run<'_> {
    fn elapsed(&self) -> f64 {
        self.elapsed_before + self.started.elapsed().as_secs_f64()
    }

    fn learning_rate(&self, iteration: usize) -> f32 {
        let t = &self.opts.preset.train;
        let g = &t.safeguards;
        let warmup = warmup_multiplier(iteration, g.lr_warmup_steps, g.lr_warmup_mult);
        learning_rate(iteration, t.iterations, t.lr_init, t.lr_final) * warmup
    }

    fn validate(&self, data: &TrainingData) -> Validation {
        let chunk = self.opts.preset.render.chunk_rays;
        data.validation
            .evaluate(&self.trainer.nets, &self.trainer.method, chunk)
    }

    fn save(&mut self) -> Result<()> {
        let meta = CheckpointMeta {
            format_version: checkpoint::CHECKPOINT_VERSION,
            method: self.trainer.method.clone(),
            preset: self.opts.preset.clone(),
            scene: self.scene.clone(),
            iteration: self.iteration,
            elapsed_seconds: self.elapsed(),
            skipped_steps: self.skips.skipped(),
            adam_steps: self.trainer.opts.iter().map(|o| o.step).collect(),
            params: self.trainer.nets.param_layout(),
        };
        let t = &mut self.trainer;
        checkpoint::save(&self.dir.checkpoint(), &meta, &mut t.nets, &t.opts)
    }

    /// Continues from the checkpoint if asked and there is one; otherwise logs the
    /// untrained network's validation as iteration 0, so curves start where training does.
    fn start(&mut self, data: &TrainingData) -> Result<()> {
        let ckpt = self.dir.checkpoint();
        if self.opts.resume && ckpt.is_file() {
            let meta = checkpoint::read_meta(&ckpt)?;
            checkpoint::check_compatible(&ckpt, &meta, &self.trainer.method, &self.opts.preset)?;
            let t = &mut self.trainer;
            checkpoint::load_into(&ckpt, &meta, &mut t.nets, Some(&mut t.opts))?;
            self.iteration = meta.iteration;
            self.elapsed_before = meta.elapsed_seconds;
            self.skips = SkipGuard::new(self.opts.preset.train.iterations, meta.skipped_steps);
            if let Ok(mut log) = TrainLog::read(&self.dir.train_log()) {
                log.truncate_after(self.iteration);
                self.log.rows = log.rows;
            }
        }
        if self.iteration == 0 && self.log.rows.is_empty() {
            let v = self.validate(data);
            let bg: Vec<String> = self
                .guard
                .background_psnr()
                .iter()
                .map(|p| format!("{p:.4}"))
                .collect();
            self.log.rows.push(LogRow {
                iteration: 0,
                loss: f64::NAN,
                train_psnr: f64::NAN,
                lr: self.learning_rate(0),
                elapsed: 0.0,
                val_psnr: Some(v.psnr),
                note: format!("untrained; background-only PSNR {}", bg.join(" ")),
            });
            self.log.write(&self.dir.train_log())?;
        }
        Ok(())
    }
}

impl Run<'_> {
    /// One training step and what follows it: the guard against divergence, the log row
    /// and the validation when due, the checkpoint when due.
    fn iterate(&mut self, data: &TrainingData, pb: &indicatif::ProgressBar) -> Result<()> {
        let lr = self.learning_rate(self.iteration);
        let warming = self.iteration < self.opts.preset.train.safeguards.precrop_iters;
        let subset = data.centre.as_deref().filter(|_| warming);
        let st = self.trainer.step(&data.table, subset, self.iteration, lr);
        self.iteration += 1;
        let it = self.iteration;
        self.last_train_psnr = st.train_psnr;
        let mut row = LogRow {
            iteration: it,
            loss: st.loss,
            train_psnr: st.train_psnr,
            lr,
            elapsed: self.elapsed(),
            val_psnr: None,
            note: String::new(),
        };
        let failure = self.skips.observe(it, st.applied);
        if !st.applied {
            row.note = format!(
                "skipped step: non-finite loss or gradient (loss = {})",
                st.loss
            );
            progress::say(pb, format!("iteration {it}: {}", row.note));
        }
        if let Some(failure) = failure {
            row.note = format!("stopped: {} skipped steps", self.skips.skipped());
            self.log.rows.push(row);
            self.log.write(&self.dir.train_log())?;
            let ckpt = self.dir.checkpoint();
            let last = if ckpt.is_file() {
                format!("the last checkpoint, {}, is kept", ckpt.display())
            } else {
                "no checkpoint was written".to_string()
            };
            bail!("{failure}. {last}; log {}", self.dir.train_log().display());
        }
        let t = &self.opts.preset.train;
        let last = it == t.iterations;
        let do_val = it.is_multiple_of(t.val_every) || last;
        if do_val || it.is_multiple_of(t.log_every) || !row.note.is_empty() {
            if do_val {
                let v = self.validate(data);
                let vs: Vec<String> = v.psnr.iter().map(|p| format!("{p:.2}")).collect();
                let msg = format!(
                    "iteration {it} ({:.0} s): val PSNR per scale [{}] dB",
                    self.elapsed(),
                    vs.join(", ")
                );
                progress::say(pb, msg);
                row.elapsed = self.elapsed();
                self.last_val = v.psnr.clone();
                if let Some(collapse) = self.guard.observe(it, &v) {
                    self.on_collapse(&collapse, &mut row, pb)?;
                }
                row.val_psnr = Some(v.psnr);
            }
            self.log.rows.push(row);
            self.log.write(&self.dir.train_log())?;
            pb.set_message(format!(
                "loss {:.2e}  psnr {:.2} dB",
                st.loss, st.train_psnr
            ));
        }
        if it.is_multiple_of(t.checkpoint_every) || last {
            self.save()?;
        }
        Ok(())
    }
}

impl Run<'_> {
    /// A collapse: stops the run with the guard's message (after writing the log row and a
    /// checkpoint to look at), or with `--allow-collapse` says it once and goes on.
    fn on_collapse(
        &mut self,
        collapse: &Collapse,
        row: &mut LogRow,
        pb: &indicatif::ProgressBar,
    ) -> Result<()> {
        let first = !self.collapsed;
        self.collapsed = true;
        if self.opts.allow_collapse {
            row.note = "collapsed (--allow-collapse: going on)".into();
            if first {
                progress::say(pb, format!("warning: {collapse}"));
            }
            return Ok(());
        }
        row.note = "stopped: collapsed".into();
        row.val_psnr = Some(collapse.psnr.clone());
        self.log.rows.push(row.clone());
        self.log.write(&self.dir.train_log())?;
        self.save()?;
        bail!("{collapse}; log {}", self.dir.train_log().display())
    }
}

impl<'a> Run<'a> {
    /// A run of `opts` on `data`, before its start ([`Run::start`]).
    fn new(opts: &'a TrainOptions, data: &TrainingData) -> Result<Self> {
        let dir = RunDir::new(&opts.out_dir);
        std::fs::create_dir_all(dir.path())
            .with_context(|| format!("cannot create {}", dir.path().display()))?;
        let background = data.manifest.background.colour();
        // The method as trained: its data-dependent parts (scale_log's s_ref) from these rays.
        let method = opts.method.clone().with_footprint_reference(&data.table)?;
        let warmup = opts.preset.train.safeguards.warmup();
        let mut trainer = Trainer::new(method, opts.preset.clone(), background)?;
        if let Some(table) = &opts.preset.occupancy {
            // Over the box of every training sample (1 % margin): nothing a training ray
            // can place falls outside it.
            let (lo, hi) = rays_box(&data.table, 0.01)
                .context("the training rays span no box for the occupancy grid")?;
            // The threshold is an opacity: σ·h over one cell of size h (nerfacc's σ·step,
            // with the step a cell).
            let h = (0..3)
                .map(|c| (hi[c] - lo[c]) / table.resolution as f32)
                .fold(0f32, f32::max);
            let cfg = OccupancyConfig::from(table).with_step_threshold(table.threshold, h);
            let grid = OccupancyGrid::new(cfg, lo, hi)?;
            trainer.nets.occupancy = Some(Arc::new(grid));
        }
        Ok(Run {
            opts,
            dir,
            scene: data.manifest.scene.clone(),
            trainer,
            log: TrainLog::new(data.manifest.num_levels()),
            iteration: 0,
            elapsed_before: 0.0,
            started: Instant::now(),
            skips: SkipGuard::new(opts.preset.train.iterations, 0),
            last_val: Vec::new(),
            last_train_psnr: f64::NAN,
            guard: CollapseGuard::new(data.validation.background_psnr(), warmup),
            collapsed: false,
        })
    }

    /// What the run wrote and measured.
    fn summary(&self, interrupted: bool) -> TrainSummary {
        TrainSummary {
            checkpoint: self.dir.checkpoint(),
            log: self.dir.train_log(),
            iterations: self.iteration,
            elapsed_seconds: self.elapsed(),
            skipped_steps: self.skips.skipped(),
            skipped_steps_allowed: SkipGuard::allowed(self.opts.preset.train.iterations),
            interrupted,
            final_train_psnr: self.last_train_psnr,
            val_psnr: self.last_val.clone(),
            background_psnr: self.guard.background_psnr().to_vec(),
            collapsed: self.collapsed,
            num_params: self.trainer.nets.num_params(),
            seed: self.opts.preset.train.seed,
        }
    }
}

/// Trains a method on a prepared dataset. Checkpoints every `checkpoint_every`
/// iterations, at the end, and on SIGINT/SIGTERM (then returns with `interrupted`).
pub fn train(opts: &TrainOptions) -> Result<TrainSummary> {
    crate::io::ensure_writable_dir(&opts.out_dir, "--out")?;
    let data = TrainingData::open(opts)?;
    let mut run = Run::new(opts, &data)?;
    run.start(&data)?;
    run.last_val = run
        .log
        .validations()
        .last()
        .map(|(_, v)| v.to_vec())
        .unwrap_or_default();

    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("cannot install signal handler")?;
    }
    let total = opts.preset.train.iterations;
    let pb = progress::bar(
        opts.progress,
        (total - run.iteration.min(total)) as u64,
        "train",
    );
    run.started = Instant::now();
    let mut interrupted = false;
    while run.iteration < total {
        if stop.load(Ordering::SeqCst) {
            interrupted = true;
            break;
        }
        run.iterate(&data, &pb)?;
        pb.inc(1);
    }
    if interrupted {
        run.save()?;
        let it = run.iteration;
        progress::say(
            &pb,
            format!("interrupted at iteration {it}: checkpoint written; continue with --resume"),
        );
    }
    pb.finish_and_clear();
    let summary = run.summary(interrupted);
    // Written only when training completed: `make` uses it as the stage's output.
    if !interrupted {
        crate::io::write_json(&run.dir.train_summary(), &summary)?;
    }
    Ok(summary)
}
