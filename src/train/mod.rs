//! The training loop: batches drawn uniformly over every ray of every image and scale,
//! coarse and fine passes, the multiscale loss, Adam with exponential decay, periodic
//! validation per scale, checkpoints, exact resume.
//!
//! Determinism: iteration k draws everything (ray indices, jitter) from a stream seeded by
//! (seed, k), and the optimiser state is checkpointed, so a run interrupted and resumed
//! ends with the same weights as an uninterrupted one (same seed and thread count).

pub mod optim;

use anyhow::{bail, Context, Result};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use crate::config::{MethodConfig, PresetConfig, SamplingConfig};
use crate::data::manifest::{RayTable, SplitManifest};
use crate::field::mlp::build_field;
use crate::io::checkpoint::{self, CheckpointMeta};
use crate::render::pass::{self, Networks, RayBatch, Supervision};
use crate::train::optim::{learning_rate, Adam};

/// Builds the networks of a method for a preset, seeded.
pub fn build_networks(method: &MethodConfig, preset: &PresetConfig) -> Result<Networks> {
    let m = &preset.model;
    let in_f = method.position_features();
    if method.direction_features() != crate::field::mlp::DIR_FEATURES {
        bail!(
            "method '{}': direction_bands = {}, expected 4 (27 direction features)",
            method.name,
            method.direction_bands
        );
    }
    let seed = preset.train.seed;
    let coarse = build_field(
        in_f,
        m.width,
        m.depth,
        m.skip,
        seed.wrapping_mul(2).wrapping_add(1),
    )?;
    let fine = if method.shared_mlp {
        None
    } else {
        Some(build_field(
            in_f,
            m.width,
            m.depth,
            m.skip,
            seed.wrapping_mul(2).wrapping_add(2),
        )?)
    };
    Ok(Networks { coarse, fine })
}

fn optimisers(nets: &mut Networks) -> Vec<Adam> {
    checkpoint::param_layout(nets)
        .iter()
        .map(|l| Adam::new(&l.iter().map(|(_, n)| *n).collect::<Vec<_>>()))
        .collect()
}

/// Options of one training run.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// The prepared dataset: contains `train/` and `val/` split directories.
    pub prep_dir: PathBuf,
    pub out_dir: PathBuf,
    pub method: MethodConfig,
    pub preset: PresetConfig,
    /// Continue from `out_dir/checkpoint.npz` if it exists.
    pub resume: bool,
    /// Overrides of the preset (None = preset value).
    pub iterations: Option<usize>,
    pub checkpoint_every: Option<usize>,
    /// Multiplies the learning rate (stress tests of the non-finite guard).
    pub lr_scale: f32,
    /// Added to the method's density bias (stress tests).
    pub density_bias_offset: f32,
    /// Show a progress bar.
    pub progress: bool,
}

/// What a run wrote and measured.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TrainSummary {
    pub checkpoint: PathBuf,
    pub log: PathBuf,
    pub iterations: usize,
    pub elapsed_seconds: f64,
    pub skipped_steps: usize,
    pub interrupted: bool,
    pub final_train_psnr: f64,
    /// Last validation PSNR per level.
    pub val_psnr: Vec<f64>,
    pub num_params: usize,
}

/// One row of `train_log.csv`.
#[derive(Clone, Debug)]
pub struct LogRow {
    pub iteration: usize,
    pub loss: f64,
    pub train_psnr: f64,
    pub lr: f32,
    pub elapsed: f64,
    pub val_psnr: Option<Vec<f64>>,
    pub note: String,
}

fn log_header(levels: usize) -> String {
    let mut h = "iteration,loss,train_psnr,lr,elapsed_s".to_string();
    for j in 0..levels {
        h.push_str(&format!(",val_psnr_d{j}"));
    }
    h.push_str(",note\n");
    h
}

fn write_log(path: &Path, levels: usize, rows: &[LogRow]) -> Result<()> {
    let mut s = log_header(levels);
    for r in rows {
        s.push_str(&format!(
            "{},{:.6e},{:.4},{:.6e},{:.3}",
            r.iteration, r.loss, r.train_psnr, r.lr, r.elapsed
        ));
        for j in 0..levels {
            match &r.val_psnr {
                Some(v) => s.push_str(&format!(",{:.4}", v[j])),
                None => s.push(','),
            }
        }
        s.push_str(&format!(",{}\n", r.note));
    }
    crate::io::write_bytes_atomic(path, s.as_bytes())
}

/// Reads back a log written by [`write_log`], keeping rows up to `max_iteration` (resume).
fn read_log(path: &Path, levels: usize, max_iteration: usize) -> Vec<LogRow> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Vec::new();
    };
    let mut rows = Vec::new();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() < 6 + levels {
            continue;
        }
        let Ok(iteration) = f[0].parse::<usize>() else {
            continue;
        };
        if iteration > max_iteration {
            continue;
        }
        let val: Vec<f64> = f[5..5 + levels]
            .iter()
            .filter_map(|v| v.parse().ok())
            .collect();
        rows.push(LogRow {
            iteration,
            loss: f[1].parse().unwrap_or(f64::NAN),
            train_psnr: f[2].parse().unwrap_or(f64::NAN),
            lr: f[3].parse().unwrap_or(0.0),
            elapsed: f[4].parse().unwrap_or(0.0),
            val_psnr: if val.len() == levels { Some(val) } else { None },
            note: f[5 + levels..].join(","),
        });
    }
    rows
}

/// −10·log10(mse); +inf for a perfect match.
pub fn mse_to_psnr(mse: f64) -> f64 {
    if mse <= 0.0 {
        f64::INFINITY
    } else {
        -10.0 * mse.log10()
    }
}

/// A fixed validation subset: `per_level` rays of each level, chosen with a fixed seed.
pub struct ValidationSet {
    pub levels: usize,
    pub batch: RayBatch,
    pub target: Vec<[f32; 3]>,
    pub level: Vec<u8>,
}

impl ValidationSet {
    pub fn new(table: &RayTable, levels: usize, per_level: usize, seed: u64) -> Self {
        let mut rng = Pcg64::seed_from_u64(seed ^ 0x5A11_DA7E);
        let mut idx = Vec::new();
        for j in 0..levels {
            let of_level: Vec<usize> = (0..table.len())
                .filter(|&i| table.level[i] as usize == j)
                .collect();
            if of_level.is_empty() {
                continue;
            }
            for _ in 0..per_level {
                idx.push(of_level[rng.gen_range(0..of_level.len())]);
            }
        }
        Self {
            levels,
            batch: RayBatch::gather(table, &idx),
            target: idx.iter().map(|&i| table.rgb[i]).collect(),
            level: idx.iter().map(|&i| table.level[i]).collect(),
        }
    }

    /// PSNR per level of the fine pass.
    pub fn evaluate(
        &self,
        nets: &Networks,
        method: &MethodConfig,
        sampling: &SamplingConfig,
        bg: Option<f32>,
        chunk: usize,
    ) -> Vec<f64> {
        let mut sse = vec![0f64; self.levels];
        let mut cnt = vec![0usize; self.levels];
        let n = self.batch.len();
        let mut start = 0;
        while start < n {
            let end = (start + chunk).min(n);
            let b = self.batch.rows(start..end);
            let (_, fine, _, _) = pass::render_batch(nets, method, sampling, bg, &b);
            for (k, i) in (start..end).enumerate() {
                let j = self.level[i] as usize;
                for c in 0..3 {
                    let e = (fine.rgb[k][c] - self.target[i][c]) as f64;
                    sse[j] += e * e;
                }
                cnt[j] += 3;
            }
            start = end;
        }
        sse.iter()
            .zip(&cnt)
            .map(|(s, &c)| {
                if c == 0 {
                    f64::NAN
                } else {
                    mse_to_psnr(s / c as f64)
                }
            })
            .collect()
    }
}

/// Result of one optimisation step.
pub struct StepStats {
    pub loss: f64,
    pub train_psnr: f64,
    pub applied: bool,
    pub times: StepTimes,
}

/// Where a step's time went, in seconds (the benchmark's breakdown).
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct StepTimes {
    pub sampling: f64,
    pub encoding: f64,
    pub mlp_forward: f64,
    pub mlp_backward: f64,
    pub compositing: f64,
    pub optimizer: f64,
    pub total: f64,
}

impl std::ops::AddAssign for StepTimes {
    fn add_assign(&mut self, o: Self) {
        self.sampling += o.sampling;
        self.encoding += o.encoding;
        self.mlp_forward += o.mlp_forward;
        self.mlp_backward += o.mlp_backward;
        self.compositing += o.compositing;
        self.optimizer += o.optimizer;
        self.total += o.total;
    }
}

/// The state of a run: networks, optimisers, data.
pub struct Trainer {
    pub method: MethodConfig,
    pub preset: PresetConfig,
    pub sampling: SamplingConfig,
    pub nets: Networks,
    pub opts: Vec<Adam>,
    pub background: Option<f32>,
    /// One single-threaded pool per shard of a batch (as many as rayon has threads).
    pools: Vec<rayon::ThreadPool>,
}

/// The seed of iteration k's random stream.
pub fn iteration_seed(seed: u64, iteration: usize) -> u64 {
    let mut z = seed
        ^ (iteration as u64)
            .wrapping_add(1)
            .wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Trainer {
    pub fn new(
        method: MethodConfig,
        preset: PresetConfig,
        background: Option<f32>,
    ) -> Result<Self> {
        let mut nets = build_networks(&method, &preset)?;
        let opts = optimisers(&mut nets);
        let sampling = preset.sampling_for(&method.name);
        let mut trainer = Self {
            method,
            preset,
            sampling,
            nets,
            opts,
            background,
            pools: Vec::new(),
        };
        trainer.set_shards(rayon::current_num_threads())?;
        Ok(trainer)
    }

    /// Uses `n` data-parallel shards per step (default: rayon's thread count; 1 = the
    /// whole batch through one pass, whose matrix products still use every thread).
    pub fn set_shards(&mut self, n: usize) -> Result<()> {
        self.pools = pass::single_thread_pools(n).context("cannot start the training threads")?;
        Ok(())
    }

    /// One step at iteration `it` with learning rate `lr`.
    pub fn step(&mut self, table: &RayTable, it: usize, lr: f32) -> StepStats {
        let t_step = Instant::now();
        let seed = iteration_seed(self.preset.train.seed, it);
        let mut rng = Pcg64::seed_from_u64(seed);
        let b = self.preset.train.batch_rays;
        let idx: Vec<usize> = (0..b).map(|_| rng.gen_range(0..table.len())).collect();
        let lossmult_sum: f32 = idx
            .iter()
            .map(|&i| {
                if self.method.use_lossmult {
                    table.lossmult[i]
                } else {
                    1.0
                }
            })
            .sum();
        // Data parallel over the cores: each shard of rays runs the whole pass (encoding,
        // MLP, compositing) on one thread, so the single-threaded parts of dfdx (bias,
        // activation and reduction kernels) no longer leave the other core idle.
        // Gradients are summed in shard order: the same thread count gives the same bits.
        let shards = self.pools.len().clamp(1, b);
        let per = b.div_ceil(shards);
        let (method, sampling, bg) = (&self.method, &self.sampling, self.background);
        let results: Vec<ShardResult> = if shards == 1 {
            vec![shard_pass(
                &mut self.nets,
                method,
                sampling,
                bg,
                table,
                &idx,
                lossmult_sum,
                seed,
            )]
        } else {
            let mut clones: Vec<Networks> =
                (0..shards).map(|_| self.nets.clone_networks()).collect();
            std::thread::scope(|scope| {
                let handles: Vec<_> = clones
                    .iter_mut()
                    .zip(idx.chunks(per))
                    .zip(&self.pools)
                    .enumerate()
                    .map(|(k, ((nets, ids), pool))| {
                        let shard_seed = iteration_seed(seed, k);
                        scope.spawn(move || {
                            pool.install(|| {
                                shard_pass(
                                    nets,
                                    method,
                                    sampling,
                                    bg,
                                    table,
                                    ids,
                                    lossmult_sum,
                                    shard_seed,
                                )
                            })
                        })
                    })
                    .collect();
                handles
                    .into_iter()
                    .map(|h| h.join().expect("shard thread"))
                    .collect()
            })
        };
        let mut times = StepTimes::default();
        let mut grads = results[0].grads.clone();
        let (mut loss, mut sse) = (0f64, 0f64);
        for (k, r) in results.iter().enumerate() {
            if k > 0 {
                for (acc, g) in grads.iter_mut().flatten().zip(r.grads.iter().flatten()) {
                    acc.iter_mut().zip(g).for_each(|(a, v)| *a += v);
                }
            }
            loss += r.loss;
            sse += r.sse;
            // Shards run concurrently: report the slowest shard's breakdown.
            if r.times.total > times.total {
                times = r.times;
            }
        }
        let train_psnr = mse_to_psnr(sse / (3 * b) as f64);
        let finite = loss.is_finite() && grads.iter().flatten().flatten().all(|g| g.is_finite());
        let t_opt = Instant::now();
        if finite {
            let mut nets: Vec<&mut Box<dyn crate::field::mlp::Field>> = vec![&mut self.nets.coarse];
            if let Some(f) = self.nets.fine.as_mut() {
                nets.push(f);
            }
            for (k, net) in nets.into_iter().enumerate() {
                self.opts[k].update(net.params_mut(), &grads[k], lr);
            }
        }
        times.optimizer = t_opt.elapsed().as_secs_f64();
        times.total = t_step.elapsed().as_secs_f64();
        StepStats {
            loss,
            train_psnr,
            applied: finite,
            times,
        }
    }
}

/// What one shard of a training batch produced.
struct ShardResult {
    /// Parameter gradients per MLP (coarse or shared, then fine).
    grads: Vec<Vec<Vec<f32>>>,
    /// Its share of the total loss (normalised by the whole batch's Σ lossmult).
    loss: f64,
    /// Σ squared error of the fine colours (for the train PSNR).
    sse: f64,
    times: StepTimes,
}

/// The coarse and fine passes of rays `idx` of `table`, forward and backward.
#[allow(clippy::too_many_arguments)]
fn shard_pass(
    nets: &mut Networks,
    method: &MethodConfig,
    sampling: &SamplingConfig,
    bg: Option<f32>,
    table: &RayTable,
    idx: &[usize],
    lossmult_sum: f32,
    seed: u64,
) -> ShardResult {
    let t_all = Instant::now();
    let mut times = StepTimes::default();
    let lap = |t: &mut Instant| {
        let s = t.elapsed().as_secs_f64();
        *t = Instant::now();
        s
    };
    let mut t = Instant::now();
    let batch = RayBatch::gather(table, idx);
    let target: Vec<[f32; 3]> = idx.iter().map(|&i| table.rgb[i]).collect();
    let lossmult: Vec<f32> = idx
        .iter()
        .map(|&i| {
            if method.use_lossmult {
                table.lossmult[i]
            } else {
                1.0
            }
        })
        .collect();
    let layout = checkpoint::param_layout(nets);
    let mut grads: Vec<Vec<Vec<f32>>> = layout
        .iter()
        .map(|l| l.iter().map(|(_, n)| vec![0f32; *n]).collect())
        .collect();

    // Coarse pass.
    let coarse = pass::coarse_samples(&batch, method, sampling, Some(seed ^ 0xC0A5));
    times.sampling += lap(&mut t);
    let (x, d, n) = pass::features(&batch, &coarse, method);
    times.encoding += lap(&mut t);
    let sup_c = Supervision {
        target: &target,
        lossmult: &lossmult,
        lossmult_sum,
        weight: method.coarse_loss_weight,
    };
    let mut coarse_out = None;
    let mut comp_s = 0.0;
    let (f_s, b_s) = nets.coarse.forward_backward(
        x,
        d,
        n,
        &mut |s, c| {
            let tc = Instant::now();
            let pg = pass::composite_pass(&batch, &coarse, s, c, method, bg, Some(&sup_c));
            let g = (pg.grad_sigma, pg.grad_rgb);
            coarse_out = Some((pg.out, pg.loss));
            comp_s += tc.elapsed().as_secs_f64();
            g
        },
        &mut grads[0],
    );
    times.mlp_forward += f_s;
    times.mlp_backward += b_s;
    let (cpass, closs) = coarse_out.expect("upstream called");
    lap(&mut t);

    // Fine pass on resampled depths (no gradient through the resampling).
    let fine = pass::fine_samples(
        &batch,
        &coarse,
        &cpass.weights,
        method,
        sampling,
        Some(seed ^ 0xF1E),
    );
    times.sampling += lap(&mut t);
    let (x, d, n) = pass::features(&batch, &fine, method);
    times.encoding += lap(&mut t);
    let sup_f = Supervision {
        target: &target,
        lossmult: &lossmult,
        lossmult_sum,
        weight: 1.0,
    };
    let mut fine_out = None;
    let fine_index = if nets.fine.is_some() { 1 } else { 0 };
    let fine_net = match nets.fine.as_mut() {
        Some(f) => f,
        None => &mut nets.coarse,
    };
    let (f_s, b_s) = fine_net.forward_backward(
        x,
        d,
        n,
        &mut |s, c| {
            let tc = Instant::now();
            let pg = pass::composite_pass(&batch, &fine, s, c, method, bg, Some(&sup_f));
            let g = (pg.grad_sigma, pg.grad_rgb);
            fine_out = Some((pg.out, pg.loss));
            comp_s += tc.elapsed().as_secs_f64();
            g
        },
        &mut grads[fine_index],
    );
    times.mlp_forward += f_s;
    times.mlp_backward += b_s;
    times.compositing = comp_s;
    let (fpass, floss) = fine_out.expect("upstream called");
    let mut sse = 0f64;
    for (p, q) in fpass.rgb.iter().zip(&target) {
        for c in 0..3 {
            sse += ((p[c] - q[c]) as f64).powi(2);
        }
    }
    times.total = t_all.elapsed().as_secs_f64();
    ShardResult {
        grads,
        loss: method.coarse_loss_weight as f64 * closs + floss,
        sse,
        times,
    }
}

/// Paths of a run's outputs inside its directory.
pub fn checkpoint_path(out_dir: &Path) -> PathBuf {
    out_dir.join("checkpoint.npz")
}
pub fn log_path(out_dir: &Path) -> PathBuf {
    out_dir.join("train_log.csv")
}
pub fn summary_path(out_dir: &Path) -> PathBuf {
    out_dir.join("train_summary.json")
}

/// Trains a method on a prepared dataset. Checkpoints every `checkpoint_every`
/// iterations, at the end, and on SIGINT/SIGTERM (then returns with `interrupted`).
pub fn train(opts: &TrainOptions) -> Result<TrainSummary> {
    let mut method = opts.method.clone();
    method.density_bias += opts.density_bias_offset;
    let mut preset = opts.preset.clone();
    if let Some(n) = opts.iterations {
        preset.train.iterations = n;
    }
    if let Some(n) = opts.checkpoint_every {
        preset.train.checkpoint_every = n;
    }
    let total = preset.train.iterations;
    let train_dir = opts.prep_dir.join("train");
    let val_dir = opts.prep_dir.join("val");
    let manifest = SplitManifest::load(&train_dir)?;
    let table = RayTable::load(&train_dir, &manifest)?;
    if table.is_empty() {
        bail!("{}: the train split has no rays", train_dir.display());
    }
    let val_manifest = SplitManifest::load(&val_dir)?;
    let val_table = RayTable::load(&val_dir, &val_manifest)?;
    let levels = manifest.num_levels();
    let background = manifest.background.colour();
    let val_set = ValidationSet::new(
        &val_table,
        levels,
        preset.train.val_rays_per_scale,
        preset.train.seed,
    );
    drop(val_table);

    std::fs::create_dir_all(&opts.out_dir)
        .with_context(|| format!("cannot create {}", opts.out_dir.display()))?;
    let ckpt = checkpoint_path(&opts.out_dir);
    let log = log_path(&opts.out_dir);

    let mut trainer = Trainer::new(method.clone(), preset.clone(), background)?;
    let mut start = 0usize;
    let mut elapsed_before = 0.0;
    let mut skipped = 0usize;
    let mut rows = Vec::new();
    if opts.resume && ckpt.is_file() {
        let meta = checkpoint::read_meta(&ckpt)?;
        checkpoint::check_compatible(&ckpt, &meta, &opts.method, &opts.preset)?;
        checkpoint::load_into(&ckpt, &meta, &mut trainer.nets, Some(&mut trainer.opts))?;
        start = meta.iteration;
        elapsed_before = meta.elapsed_seconds;
        skipped = meta.skipped_steps;
        rows = read_log(&log, levels, start);
    }

    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("cannot install signal handler")?;
    }

    let pb = crate::io::progress::bar(opts.progress, (total - start.min(total)) as u64, "train");
    let t0 = Instant::now();
    let elapsed = |t0: &Instant| elapsed_before + t0.elapsed().as_secs_f64();
    let save = |trainer: &mut Trainer, it: usize, el: f64, skipped: usize| -> Result<()> {
        let meta = CheckpointMeta {
            format_version: checkpoint::CHECKPOINT_VERSION,
            method: opts.method.clone(),
            preset: opts.preset.clone(),
            scene: manifest.scene.clone(),
            iteration: it,
            elapsed_seconds: el,
            skipped_steps: skipped,
            adam_steps: trainer.opts.iter().map(|o| o.step).collect(),
            params: checkpoint::param_layout(&mut trainer.nets),
        };
        checkpoint::save(&ckpt, &meta, &mut trainer.nets, &trainer.opts)
    };

    if start == 0 && rows.is_empty() {
        // Iteration 0: the untrained network, so curves start where training starts.
        let v = val_set.evaluate(
            &trainer.nets,
            &trainer.method,
            &trainer.sampling,
            background,
            preset.render.chunk_rays,
        );
        rows.push(LogRow {
            iteration: 0,
            loss: f64::NAN,
            train_psnr: f64::NAN,
            lr: learning_rate(0, total, preset.train.lr_init, preset.train.lr_final)
                * opts.lr_scale,
            elapsed: 0.0,
            val_psnr: Some(v),
            note: "untrained".into(),
        });
        write_log(&log, levels, &rows)?;
    }
    let mut consecutive_bad = 0usize;
    let mut last_val = rows
        .iter()
        .rev()
        .find_map(|r| r.val_psnr.clone())
        .unwrap_or_default();
    let mut last_psnr = f64::NAN;
    let mut interrupted = false;
    let mut it = start;
    while it < total {
        if stop.load(Ordering::SeqCst) {
            interrupted = true;
            break;
        }
        let lr =
            learning_rate(it, total, preset.train.lr_init, preset.train.lr_final) * opts.lr_scale;
        let st = trainer.step(&table, it, lr);
        it += 1;
        last_psnr = st.train_psnr;
        let mut note = String::new();
        if !st.applied {
            skipped += 1;
            consecutive_bad += 1;
            note = format!(
                "skipped step: non-finite loss or gradient (loss = {})",
                st.loss
            );
            crate::io::progress::say(&pb, format!("iteration {it}: {note}"));
            if consecutive_bad >= 20 {
                rows.push(LogRow {
                    iteration: it,
                    loss: st.loss,
                    train_psnr: st.train_psnr,
                    lr,
                    elapsed: elapsed(&t0),
                    val_psnr: None,
                    note: "stopped: 20 consecutive non-finite steps".into(),
                });
                write_log(&log, levels, &rows)?;
                bail!(
                    "training diverged: 20 consecutive non-finite steps up to iteration {it}; the last good checkpoint is {} (lower the learning rate)",
                    ckpt.display()
                );
            }
        } else {
            consecutive_bad = 0;
        }
        let do_val = it % preset.train.val_every == 0 || it == total;
        let do_log = do_val || it % preset.train.log_every == 0 || !note.is_empty();
        if do_log {
            let val = if do_val {
                let v = val_set.evaluate(
                    &trainer.nets,
                    &trainer.method,
                    &trainer.sampling,
                    background,
                    preset.render.chunk_rays,
                );
                last_val = v.clone();
                Some(v)
            } else {
                None
            };
            rows.push(LogRow {
                iteration: it,
                loss: st.loss,
                train_psnr: st.train_psnr,
                lr,
                elapsed: elapsed(&t0),
                val_psnr: val.clone(),
                note,
            });
            write_log(&log, levels, &rows)?;
            pb.set_message(format!(
                "loss {:.2e}  psnr {:.2} dB",
                st.loss, st.train_psnr
            ));
            if let Some(v) = val {
                let vs: Vec<String> = v.iter().map(|p| format!("{p:.2}")).collect();
                crate::io::progress::say(
                    &pb,
                    format!(
                        "iteration {it} ({:.0} s): val PSNR per scale [{}] dB",
                        elapsed(&t0),
                        vs.join(", ")
                    ),
                );
            }
        }
        if it % preset.train.checkpoint_every == 0 || it == total {
            save(&mut trainer, it, elapsed(&t0), skipped)?;
        }
        pb.inc(1);
    }
    if interrupted {
        save(&mut trainer, it, elapsed(&t0), skipped)?;
        crate::io::progress::say(
            &pb,
            format!("interrupted at iteration {it}: checkpoint written; continue with --resume"),
        );
    }
    pb.finish_and_clear();
    let summary = TrainSummary {
        checkpoint: ckpt,
        log,
        iterations: it,
        elapsed_seconds: elapsed(&t0),
        skipped_steps: skipped,
        interrupted,
        final_train_psnr: last_psnr,
        val_psnr: last_val,
        num_params: trainer.nets.num_params(),
    };
    // Written only when training completed: `make` uses it as the stage's output.
    if !interrupted {
        crate::io::write_json(&summary_path(&opts.out_dir), &summary)?;
    }
    Ok(summary)
}
