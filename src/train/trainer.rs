//! One training step: a batch drawn uniformly over every ray of every image and scale,
//! the coarse and fine passes forward and backward on data-parallel shards, the
//! multiscale loss, and Adam.
//!
//! Each shard runs its rays in micro-batches ([`micro_batch_rows`]), so that a pass's
//! layer outputs are still in the caches when its backward reads them.
//!
//! Determinism: iteration k draws everything (ray indices, jitter) from a stream seeded by
//! (seed, k), a ray's jitter keyed by its index in its shard (the same in any split into
//! micro-batches), micro-batches of a fixed size add their gradients in order, whichever
//! thread ran them, and shard gradients are summed in shard order, so the same seed and
//! shard count (by default the thread count) give the same bits.

use anyhow::{Context, Result};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use crate::config::PresetConfig;
use crate::data::manifest::RayTable;
use crate::field::networks::Networks;
use crate::field::{Field, SampleGeometry};
use crate::method::Method;
use crate::metrics::mse_to_psnr;
use crate::ray::batch::RayBatch;
use crate::ray::sampling::Samples;
use crate::render::chunked::{single_thread_pools, tasks_in_turn};
use crate::render::pass::{composite_pass, PassOutput, Supervision};
use crate::train::optim::Adam;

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
    /// Updating the occupancy grid (0 without one).
    pub occupancy: f64,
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
        self.occupancy += o.occupancy;
        self.total += o.total;
    }
}

/// The state of a run: networks, optimisers, data.
pub struct Trainer {
    pub method: Method,
    pub preset: PresetConfig,
    pub nets: Networks,
    pub opts: Vec<Adam>,
    pub background: Option<f32>,
    /// Shards of a batch (as many as rayon has threads, unless set).
    shards: usize,
    /// The single-threaded pools that run the shards' micro-batches (one per shard, unless
    /// set).
    pools: Vec<rayon::ThreadPool>,
    /// Network rows per micro-batch of a shard, when set; else [`micro_batch_rows`].
    micro_batch_rows: Option<usize>,
    spare: SpareGrads,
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

/// Zeroed gradient buffers for the passes and the shards' sums, each MLP's (coarse or
/// shared, then fine) given back once added and reused from step to step: a fresh buffer
/// for every pass cost the paper step thousands of page faults more (2.4 MB a buffer).
struct SpareGrads {
    /// Every MLP's parameter sizes.
    sizes: Vec<Vec<usize>>,
    /// The buffers given back, per MLP.
    free: Vec<Mutex<Vec<Vec<Vec<f32>>>>>,
}

impl SpareGrads {
    fn new(nets: &mut Networks) -> Self {
        let sizes: Vec<Vec<usize>> = nets
            .param_layout()
            .iter()
            .map(|l| l.iter().map(|(_, n)| *n).collect())
            .collect();
        let free = sizes.iter().map(|_| Mutex::new(Vec::new())).collect();
        Self { sizes, free }
    }

    /// A zeroed buffer per parameter of MLP `net`.
    fn take(&self, net: usize) -> Vec<Vec<f32>> {
        match self.free[net].lock().expect("spare gradients").pop() {
            Some(mut g) => {
                g.iter_mut().for_each(|p| p.fill(0.0));
                g
            }
            None => self.sizes[net].iter().map(|&n| vec![0f32; n]).collect(),
        }
    }

    fn give(&self, net: usize, g: Vec<Vec<f32>>) {
        self.free[net].lock().expect("spare gradients").push(g);
    }
}

impl Trainer {
    pub fn new(method: Method, preset: PresetConfig, background: Option<f32>) -> Result<Self> {
        let mut nets = method.build_networks(&preset.model, preset.train.seed)?;
        let opts = nets
            .param_layout()
            .iter()
            .map(|l| Adam::new(&l.iter().map(|(_, n)| *n).collect::<Vec<_>>()))
            .collect();
        let spare = SpareGrads::new(&mut nets);
        let mut trainer = Self {
            method,
            preset,
            nets,
            opts,
            background,
            shards: 1,
            pools: Vec::new(),
            micro_batch_rows: None,
            spare,
        };
        trainer.set_shards(rayon::current_num_threads())?;
        Ok(trainer)
    }

    /// Uses `n` data-parallel shards per step (default: rayon's thread count; 1 = the
    /// whole batch through one pass, whose matrix products still use every thread).
    pub fn set_shards(&mut self, n: usize) -> Result<()> {
        self.set_threads(n)?;
        self.shards = n.max(1);
        Ok(())
    }

    /// Runs the shards' micro-batches on `n` threads (default: one per shard). The shards
    /// fix the draws and the order of every sum, so any `n` gives the same bits.
    pub fn set_threads(&mut self, n: usize) -> Result<()> {
        self.pools = single_thread_pools(n).context("cannot start the training threads")?;
        Ok(())
    }

    /// Runs each shard's rays in micro-batches of about `rows` network rows (at least one
    /// ray each; `usize::MAX`: the whole shard at once). The same draws and losses either
    /// way; the gradients differ by their summation order only.
    pub fn set_micro_batch_rows(&mut self, rows: usize) {
        self.micro_batch_rows = Some(rows.max(1));
    }

    /// One step at iteration `it` with learning rate `lr`, the batch drawn uniformly from
    /// every ray of the table, or from the rays `subset` (the centre crop) when given.
    pub fn step(
        &mut self,
        table: &RayTable,
        subset: Option<&[u32]>,
        it: usize,
        lr: f32,
    ) -> StepStats {
        let t_step = Instant::now();
        let seed = iteration_seed(self.preset.train.seed, it);
        let mut rng = Pcg64::seed_from_u64(seed);
        let b = self.preset.train.batch_rays;
        let idx: Vec<usize> = match subset {
            Some(rays) => (0..b)
                .map(|_| rays[rng.gen_range(0..rays.len())] as usize)
                .collect(),
            None => (0..b).map(|_| rng.gen_range(0..table.len())).collect(),
        };
        let lossmult_sum: f32 = idx
            .iter()
            .map(|&i| self.method.ray_weight(table.lossmult[i]))
            .sum();
        let (results, mut times) = self.run_shards(table, &idx, lossmult_sum, seed);
        let mut results = results.into_iter();
        let first = results.next().expect("at least one shard");
        let (mut grads, mut loss, mut sse) = (first.grads, first.loss, first.sse);
        for r in results {
            for (k, shard_grads) in r.grads.into_iter().enumerate() {
                add_into(&mut grads[k], &shard_grads);
                self.spare.give(k, shard_grads);
            }
            loss += r.loss;
            sse += r.sse;
        }
        let train_psnr = mse_to_psnr(sse / (3 * b) as f64);
        let finite = loss.is_finite() && grads.iter().flatten().flatten().all(|g| g.is_finite());
        if finite {
            clip_global_norm(&mut grads, self.preset.train.safeguards.grad_max_norm);
        }
        let t_opt = Instant::now();
        if finite {
            for (k, net) in self.nets.mlps_mut().into_iter().enumerate() {
                self.opts[k].update(net.params_mut(), &grads[k], lr);
            }
        }
        times.optimizer = t_opt.elapsed().as_secs_f64();
        let t_occ = Instant::now();
        self.update_occupancy(it);
        times.occupancy = t_occ.elapsed().as_secs_f64();
        for (k, g) in grads.into_iter().enumerate() {
            self.spare.give(k, g);
        }
        times.total = t_step.elapsed().as_secs_f64();
        StepStats {
            loss,
            train_psnr,
            applied: finite,
            times,
        }
    }

    /// Updates the occupancy grid from the fields' density when its schedule asks for it
    /// at iteration `it` (the draws seeded by the run's seed and `it`).
    fn update_occupancy(&mut self, it: usize) {
        let Some(mut grid) = self.nets.occupancy.take() else {
            return;
        };
        if grid.wants_update(it) {
            let cell = grid.cell_size();
            let h = cell[0].max(cell[1]).max(cell[2]);
            let (nets, method) = (&self.nets, &self.method);
            let seed = self.preset.train.seed;
            Arc::make_mut(&mut grid).update(it, seed, |p| {
                crate::render::density::density_at(nets, method, p, h)
            });
        }
        self.nets.occupancy = Some(grid);
    }

    /// Data parallel over the cores: the batch is split into one shard of rays per thread
    /// and each shard into micro-batches, and every micro-batch (its coarse and fine
    /// passes, on one thread, so that dfdx's single-threaded parts leave no core idle) is a
    /// task that whichever thread is free takes next, each thread with its own copy of the
    /// networks. A static split of shards to threads waited on the core the host slowed
    /// (one shard 5–25 % behind the other in most of a bench's steps). Returns each
    /// shard's sums, as if its micro-batches had run in turn ([`ShardSums`]), and the
    /// breakdown of the busiest thread.
    fn run_shards(
        &mut self,
        table: &RayTable,
        idx: &[usize],
        lossmult_sum: f32,
        seed: u64,
    ) -> (Vec<ShardResult>, StepTimes) {
        let shards = self.shards.clamp(1, idx.len());
        let per = idx.len().div_ceil(shards);
        let job = StepJob {
            method: &self.method,
            background: self.background,
            table,
            lossmult_sum,
        };
        let (coarse, fine) = self.method.evals_per_ray();
        let rows = self
            .micro_batch_rows
            .unwrap_or_else(|| micro_batch_rows(&self.nets));
        let rays = (rows / coarse.max(fine)).max(1);
        let tasks: Vec<MicroBatch> = idx
            .chunks(per)
            .enumerate()
            .flat_map(|(shard, ids)| {
                let seed = iteration_seed(seed, shard);
                ids.chunks(rays)
                    .enumerate()
                    .map(move |(j, ids)| MicroBatch {
                        shard,
                        ids,
                        first_ray: j * rays,
                        seed,
                    })
            })
            .collect();
        let spare = &self.spare;
        // A thread's time breakdown, its total the sum of its tasks' wall time.
        let run = |(nets, times): &mut (&mut Networks, StepTimes), i: usize| {
            let t = Instant::now();
            let result = job.run_rays(nets, &tasks[i], spare, times);
            times.total += t.elapsed().as_secs_f64();
            result
        };
        let (results, times): (Vec<MicroBatchResult>, Vec<StepTimes>) = if shards == 1 {
            // On the caller, whose pool's threads share its passes' rows.
            let mut state = (&mut self.nets, StepTimes::default());
            let results = (0..tasks.len()).map(|i| run(&mut state, i)).collect();
            (results, vec![state.1])
        } else {
            let workers = self.pools.len().clamp(1, tasks.len());
            let mut clones: Vec<Networks> =
                (0..workers).map(|_| self.nets.clone_networks()).collect();
            let mut states: Vec<(&mut Networks, StepTimes)> = clones
                .iter_mut()
                .map(|nets| (nets, StepTimes::default()))
                .collect();
            let results = tasks_in_turn(&self.pools, &mut states, tasks.len(), run);
            (results, states.into_iter().map(|(_, t)| t).collect())
        };
        // Each shard's micro-batches in order (the tasks list them shard by shard).
        let mut sums: Vec<ShardSums> = (0..idx.chunks(per).len())
            .map(|_| ShardSums::new(spare.sizes.len()))
            .collect();
        for (task, result) in tasks.iter().zip(results) {
            sums[task.shard].add(result, spare);
        }
        let sums = sums.into_iter().map(|s| s.finish(spare)).collect();
        // Threads run concurrently: report the busiest one's breakdown.
        let slowest = times
            .into_iter()
            .max_by(|a, b| a.total.total_cmp(&b.total))
            .unwrap_or_default();
        (sums, slowest)
    }
}

/// `acc += g`, parameter by parameter.
fn add_into(acc: &mut [Vec<f32>], g: &[Vec<f32>]) {
    for (a, v) in acc.iter_mut().zip(g) {
        a.iter_mut().zip(v).for_each(|(a, v)| *a += v);
    }
}

/// A shard's sums, from its micro-batches' results in order: each MLP's gradients pass
/// after pass, the losses and squared errors likewise, as if the passes had added into
/// one zeroed accumulator in turn. A pass's gradients were formed from zero (0 + g, never
/// −0), so its first pass's buffer stands for that accumulator after it, bit for bit.
struct ShardSums {
    grads: Vec<Option<Vec<Vec<f32>>>>,
    loss: f64,
    sse: f64,
}

impl ShardSums {
    fn new(mlps: usize) -> Self {
        Self {
            grads: (0..mlps).map(|_| None).collect(),
            loss: 0.0,
            sse: 0.0,
        }
    }

    /// Adds the shard's next micro-batch.
    fn add(&mut self, r: MicroBatchResult, spare: &SpareGrads) {
        for (net, g) in r.passes {
            match &mut self.grads[net] {
                None => self.grads[net] = Some(g),
                Some(acc) => {
                    add_into(acc, &g);
                    spare.give(net, g);
                }
            }
        }
        self.loss += r.loss;
        self.sse += r.sse;
    }

    /// The sums (zeros for an MLP no pass used).
    fn finish(self, spare: &SpareGrads) -> ShardResult {
        let grads = self
            .grads
            .into_iter()
            .enumerate()
            .map(|(net, g)| g.unwrap_or_else(|| spare.take(net)))
            .collect();
        ShardResult {
            grads,
            loss: self.loss,
            sse: self.sse,
        }
    }
}

/// Guard `clip_global_norm`: scales every gradient by `max_norm / ‖g‖` when the global
/// L2 norm over all parameters exceeds `max_norm` (0: off).
pub fn clip_global_norm(grads: &mut [Vec<Vec<f32>>], max_norm: f32) {
    if max_norm <= 0.0 {
        return;
    }
    let norm = grads
        .iter()
        .flatten()
        .flatten()
        .map(|&g| (g as f64) * (g as f64))
        .sum::<f64>()
        .sqrt();
    if norm > max_norm as f64 {
        let scale = (max_norm as f64 / norm) as f32;
        grads
            .iter_mut()
            .flatten()
            .flatten()
            .for_each(|g| *g *= scale);
    }
}

/// Network rows per micro-batch of a shard (in its larger pass), for networks whose
/// kept activations of that many rows fit [`MICRO_BATCH_BYTES`]. A pass keeps every layer
/// output for its backward: over a large shard (the bench's 65,536-sample step of the
/// `cpu` network: 32k rows a shard, 1.4 KB of activations a row, 46 MB) they stream out
/// to memory and the backward reads them back; a micro-batch's are still in the caches.
/// The `cpu` preset's own batch (256 rays: 4096 rows a shard) is one micro-batch.
/// Measured in one process, steps alternated (2 shards, min of 10): the 65,536-sample
/// `cpu` step of nerf 0.124 → 0.088 CPU s, of mipnerf 0.130 → 0.113, flat from 1536 to
/// 4096 rows.
pub const MICRO_BATCH_ROWS: usize = 4096;

/// The most kept activations a micro-batch may have: a core's share of the caches. A
/// wider network runs its shards whole: `paper`'s 9.7 KB a row fit only 860 rows (4.5
/// rays), and its step was slower in micro-batches (1024 rows: +6 %, steps alternated in
/// one process; 4096 rows, 40 MB each: bench step 1.02–1.06 → 1.13–1.19 s, separate
/// processes alternated).
pub const MICRO_BATCH_BYTES: usize = 8 << 20;

/// The default micro-batch of a shard for these networks (coarse and fine share their
/// shape): [`MICRO_BATCH_ROWS`] rows when their activations fit [`MICRO_BATCH_BYTES`],
/// else the whole shard.
pub fn micro_batch_rows(nets: &Networks) -> usize {
    let kept = nets.coarse.cost().map_or(0, |c| c.kept_floats_per_row);
    let bytes = 4 * kept * MICRO_BATCH_ROWS;
    if bytes <= MICRO_BATCH_BYTES {
        MICRO_BATCH_ROWS
    } else {
        usize::MAX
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
}

/// A micro-batch of a shard: rays `ids`, the shard's rays `first_ray..` (for their
/// jitter), drawn from the shard's `seed`.
struct MicroBatch<'a> {
    shard: usize,
    ids: &'a [usize],
    first_ray: usize,
    seed: u64,
}

/// What a micro-batch produced: each pass's parameter gradients, formed from zero, with
/// the index of its network (coarse or shared 0, fine 1), in pass order; its loss and the
/// Σ squared error of its fine colours.
struct MicroBatchResult {
    passes: Vec<(usize, Vec<Vec<f32>>)>,
    loss: f64,
    sse: f64,
}

/// What every micro-batch of a step shares.
struct StepJob<'a> {
    method: &'a Method,
    background: Option<f32>,
    table: &'a RayTable,
    /// Σ of the rays' loss weights over the whole batch (the loss normaliser).
    lossmult_sum: f32,
}

impl StepJob<'_> {
    /// The coarse and fine passes of a micro-batch, each pass's parameter gradients into
    /// a zeroed buffer of its network's from `spare`.
    fn run_rays(
        &self,
        nets: &mut Networks,
        task: &MicroBatch,
        spare: &SpareGrads,
        times: &mut StepTimes,
    ) -> MicroBatchResult {
        let MicroBatch {
            ids: idx,
            first_ray,
            seed,
            ..
        } = *task;
        let method = self.method;
        let mut t = Instant::now();
        let mut batch = RayBatch::gather(self.table, idx);
        if let Some(grid) = &nets.occupancy {
            grid.tighten(&mut batch);
        }
        let target: Vec<[f32; 3]> = idx.iter().map(|&i| self.table.rgb[i]).collect();
        let lossmult: Vec<f32> = idx
            .iter()
            .map(|&i| method.ray_weight(self.table.lossmult[i]))
            .collect();
        let sup = |weight| Supervision {
            target: &target,
            lossmult: &lossmult,
            lossmult_sum: self.lossmult_sum,
            weight,
        };

        let coarse = method.coarse_samples_from(&batch, Some(seed ^ 0xC0A5), first_ray);
        times.sampling += lap(&mut t);
        let mut coarse_grads = spare.take(0);
        let (cpass, closs) = self.pass(
            nets.coarse.as_mut(),
            &batch,
            &coarse,
            &sup(method.coarse_loss_weight()),
            &mut coarse_grads,
            times,
            &mut t,
        );

        // Fine pass on resampled depths (no gradient through the resampling).
        let fine_seed = Some(seed ^ 0xF1E);
        let fine = method.fine_samples_from(&batch, &coarse, &cpass.weights, fine_seed, first_ray);
        times.sampling += lap(&mut t);
        let fine_index = nets.fine_index();
        let fine_net = match nets.fine.as_mut() {
            Some(f) => f.as_mut(),
            None => nets.coarse.as_mut(),
        };
        let mut fine_grads = spare.take(fine_index);
        let (fpass, floss) = self.pass(
            fine_net,
            &batch,
            &fine,
            &sup(1.0),
            &mut fine_grads,
            times,
            &mut t,
        );
        let mut sse = 0f64;
        for (p, q) in fpass.rgb.iter().zip(&target) {
            for c in 0..3 {
                sse += ((p[c] - q[c]) as f64).powi(2);
            }
        }
        MicroBatchResult {
            passes: vec![(0, coarse_grads), (fine_index, fine_grads)],
            loss: method.coarse_loss_weight() as f64 * closs + floss,
            sse,
        }
    }

    /// One supervised pass: features, the network forward, compositing and its loss, and
    /// the network backward, adding the parameter gradients into `grads`.
    #[allow(clippy::too_many_arguments)]
    fn pass(
        &self,
        net: &mut dyn Field,
        batch: &RayBatch,
        samples: &Samples,
        sup: &Supervision,
        grads: &mut [Vec<f32>],
        times: &mut StepTimes,
        t: &mut Instant,
    ) -> (PassOutput, f64) {
        let mut result = None;
        let mut comp_s = 0.0;
        let pass_times = net.forward_backward(
            SampleGeometry::new(batch, samples),
            &mut |s, c| {
                let tc = Instant::now();
                let pg = composite_pass(
                    batch,
                    samples,
                    s,
                    c,
                    self.method,
                    self.background,
                    Some(sup),
                );
                result = Some((pg.out, pg.loss));
                comp_s += tc.elapsed().as_secs_f64();
                (pg.grad_sigma, pg.grad_rgb)
            },
            grads,
        );
        times.encoding += pass_times.encoding;
        times.mlp_forward += pass_times.forward;
        times.mlp_backward += pass_times.backward;
        times.compositing += comp_s;
        lap(t);
        result.expect("upstream called")
    }
}

/// Seconds since `t`, and restarts it.
fn lap(t: &mut Instant) -> f64 {
    let s = t.elapsed().as_secs_f64();
    *t = Instant::now();
    s
}
