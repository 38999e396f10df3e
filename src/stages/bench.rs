//! The benchmark suite (`make bench`): training-step and render throughput of every
//! method for the `cpu` and `paper` architectures, with a breakdown of where a step's
//! time goes, achieved GFLOP/s against matrix-product ceilings measured in the same run
//! with the same thread count — one at each architecture's own layer shape (W×W) and one
//! at the paper's 256 — and peak memory. It reports; it asserts nothing.
//!
//! Every time is measured twice: wall clock, and CPU seconds of the threads doing the work
//! (`clock_gettime`). On a machine other jobs share, wall time stretches with their load
//! while CPU time mostly does not, so the percentages of the ceilings are also given per
//! CPU second: the work's rate per core-second over the product's rate per core-second.

use anyhow::Result;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use std::time::Instant;

use crate::config::PresetConfig;
use crate::data::manifest::RayTable;
use crate::field::fused::FUSED_ROWS;
use crate::method::Method;
use crate::render::chunked::{release_cached_buffers, render_chunked, single_thread_pools};
use crate::train::trainer::{StepTimes, Trainer};

/// CPU seconds used by this process so far (every thread), NaN where the clock is missing.
pub fn process_cpu_seconds() -> f64 {
    cpu_clock(libc::CLOCK_PROCESS_CPUTIME_ID)
}

/// CPU seconds used by the calling thread so far.
pub fn thread_cpu_seconds() -> f64 {
    cpu_clock(libc::CLOCK_THREAD_CPUTIME_ID)
}

fn cpu_clock(clock: libc::clockid_t) -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec for the call's duration.
    if unsafe { libc::clock_gettime(clock, &mut ts) } == 0 {
        ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
    } else {
        f64::NAN
    }
}

/// Rays through a unit-ish scene from cameras on a sphere of radius 4, random targets:
/// the work per ray is what matters here, not what is learnt. Several tests draw their rays
/// here too; it stays in the library because `bench` runs on it.
pub fn synthetic_rays(n: usize, seed: u64) -> RayTable {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    let mut t = RayTable::default();
    for _ in 0..n {
        let az: f32 = rng.gen_range(0.0..std::f32::consts::TAU);
        let el: f32 = rng.gen_range(0.2..1.2);
        let eye = glam::Vec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin()) * 4.0;
        let c2w = crate::data::camera::look_at(eye, glam::Vec3::ZERO, glam::Vec3::Z);
        let cam = crate::data::camera::Camera::new(c2w, 128, 128, 178.0);
        let (o, d) = cam.pixel_ray(rng.gen_range(0..128), rng.gen_range(0..128));
        t.origins.push(o.into());
        t.directions.push(d.into());
        t.focal.push(178.0);
        t.footprint.push([0.0, 1.0 / 178.0]);
        t.radius.push(crate::data::camera::cone_radius(178.0));
        t.near.push(2.0);
        t.far.push(6.0);
        t.level.push(0);
        t.rgb.push([rng.gen(), rng.gen(), rng.gen()]);
        t.lossmult.push(1.0);
    }
    t
}

#[derive(Clone, Debug, Serialize)]
pub struct BenchRow {
    pub arch: String,
    pub method: String,
    /// Hidden width of the architecture (its own ceiling is measured at W×W).
    pub width: usize,
    /// Data-parallel shards per step (1 = one pass over the whole batch).
    pub shards: usize,
    pub threads: usize,
    pub batch_rays: usize,
    pub samples_per_step: usize,
    pub macs_per_sample: usize,
    /// Mean seconds per step, and its breakdown (wall clock; of the busiest thread).
    pub step: StepTimes,
    /// Mean CPU seconds per step, every thread of the process.
    pub step_cpu_s: f64,
    /// The fastest step's wall seconds (for comparisons with another program's fastest).
    pub step_best_s: f64,
    pub train_rays_per_s: f64,
    pub train_samples_per_s: f64,
    /// MLP FLOPs (6 × MACs × samples: forward + backward) over the MLP's forward+backward
    /// time, and over the whole step.
    pub mlp_gflops: f64,
    pub step_gflops: f64,
    /// The step's MLP FLOPs per CPU second (per core-second).
    pub step_gflops_per_cpu_s: f64,
    /// The render stage's path (`render_chunked`: chunks of the preset's `chunk_rays`,
    /// each chunk's sub-batches taken by one single-threaded pool per thread), forward
    /// only.
    pub render_rays_per_s: f64,
    pub render_gflops: f64,
    pub render_gflops_per_cpu_s: f64,
    /// Mean seconds of a render pass (four times a step's rays; up to three passes, as
    /// many as start within a second), wall and CPU.
    pub render_s: f64,
    pub render_cpu_s: f64,
    /// Minor page faults per timed training step (fresh, untouched memory), and the
    /// resident set after the configuration ran.
    pub faults_per_step: f64,
    pub rss_mib: f64,
    /// The architecture's own-width ceiling ([`ceiling_at`]) measured just before this
    /// configuration's steps and just after its render: the "% own" columns compare with
    /// their mean, so that a machine whose speed drifts during a run (a shared host) is
    /// compared with what it could do at the time.
    pub own_ceiling_before: Ceiling,
    pub own_ceiling_after: Ceiling,
}

impl BenchRow {
    /// The mean of the bracketing ceilings: (wall GFLOP/s, GFLOP per CPU second).
    pub fn own_ceiling(&self) -> (f64, f64) {
        let (a, b) = (&self.own_ceiling_before, &self.own_ceiling_after);
        (
            0.5 * (a.gflops() + b.gflops()),
            0.5 * (a.gflops_per_cpu_s() + b.gflops_per_cpu_s()),
        )
    }
}

/// A matrix-product ceiling at one layer shape: (65,536 × W)·(W × W) as one single-threaded
/// shard per thread, all at once (what data-parallel training runs), through two kernels,
/// each once as one product over all rows (operands streamed from memory) and once in
/// blocks of [`FUSED_ROWS`] rows whose operands stay in cache (what a layer of the fused
/// network sees).
#[derive(Clone, Debug, Serialize)]
pub struct Ceiling {
    pub width: usize,
    /// Through gemm 0.19's f32 kernels: summed GFLOP/s of the shards, and GFLOP per CPU
    /// second of a shard's thread (per core).
    pub gemm_gflops: f64,
    pub gemm_gflops_per_cpu_s: f64,
    /// The same in cache-resident blocks.
    pub gemm_blocked_gflops: f64,
    pub gemm_blocked_gflops_per_cpu_s: f64,
    /// Through the fused network's register-tiled kernel ([`crate::cpu::gemm`]).
    pub kernel_gflops: f64,
    pub kernel_gflops_per_cpu_s: f64,
    pub kernel_blocked_gflops: f64,
    pub kernel_blocked_gflops_per_cpu_s: f64,
}

impl Ceiling {
    /// The fastest of the four (wall, summed over shards): what this machine's cores do
    /// on this layer shape at best.
    pub fn gflops(&self) -> f64 {
        self.gemm_gflops
            .max(self.gemm_blocked_gflops)
            .max(self.kernel_gflops)
            .max(self.kernel_blocked_gflops)
    }
    /// The fastest of the four per CPU second (per core).
    pub fn gflops_per_cpu_s(&self) -> f64 {
        self.gemm_gflops_per_cpu_s
            .max(self.gemm_blocked_gflops_per_cpu_s)
            .max(self.kernel_gflops_per_cpu_s)
            .max(self.kernel_blocked_gflops_per_cpu_s)
    }
}

/// Every ceiling at width `width`, shards as threads.
pub fn ceiling_at(width: usize, rows: usize, reps: usize, shards: usize) -> Ceiling {
    let run = |f: &(dyn Fn(usize) -> (f64, f64) + Sync)| sharded_rates(rows, shards, f);
    let (gemm_gflops, gemm_gflops_per_cpu_s) = run(&|per| sgemm_rates(per, width, reps));
    let (gemm_blocked_gflops, gemm_blocked_gflops_per_cpu_s) =
        run(&|per| blocked_rates(per, width, FUSED_ROWS, reps, Product::Gemm));
    let (kernel_gflops, kernel_gflops_per_cpu_s) = run(&|per| kernel_rates(per, width, reps));
    let (kernel_blocked_gflops, kernel_blocked_gflops_per_cpu_s) =
        run(&|per| blocked_rates(per, width, FUSED_ROWS, reps, Product::Kernel));
    Ceiling {
        width,
        gemm_gflops,
        gemm_gflops_per_cpu_s,
        gemm_blocked_gflops,
        gemm_blocked_gflops_per_cpu_s,
        kernel_gflops,
        kernel_gflops_per_cpu_s,
        kernel_blocked_gflops,
        kernel_blocked_gflops_per_cpu_s,
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    pub threads: usize,
    /// (65,536 × 256)·(256 × 256) through the layers' kernel (gemm 0.19), same threads.
    pub sgemm_gflops: f64,
    /// The same rows split into one single-threaded shard per thread, all at once (what
    /// data-parallel training runs): the summed GFLOP/s.
    pub sgemm_sharded_gflops: f64,
    /// The sharded product through dfdx's own matmul (gemm 0.15), for comparison.
    pub dfdx_matmul_sharded_gflops: f64,
    /// One ceiling per architecture width measured (and 256, the paper's).
    pub ceilings: Vec<Ceiling>,
    pub rows: Vec<BenchRow>,
    pub peak_rss_mib: f64,
}

fn random_operands(n: usize, k: usize) -> (Vec<f32>, Vec<f32>) {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(0);
    let a: Vec<f32> = (0..n * k).map(|_| rng.gen_range(-1.0..1.0)).collect();
    let b: Vec<f32> = (0..k * k).map(|_| rng.gen_range(-1.0..1.0)).collect();
    (a, b)
}

/// The matrix-product ceiling: the median of `reps` (n×k)·(k×k) products through gemm
/// 0.19's kernels ([`crate::linalg::product`]), after two warm-up products, with rayon's
/// current thread count.
pub fn sgemm_ceiling(n: usize, k: usize, reps: usize) -> f64 {
    sgemm_rates(n, k, reps).0
}

/// [`sgemm_ceiling`]'s (wall GFLOP/s, GFLOP per CPU second of this thread).
fn sgemm_rates(n: usize, k: usize, reps: usize) -> (f64, f64) {
    let (a, b) = random_operands(n, k);
    let mut c = vec![0f32; n * k];
    median_rates(n, k, reps, || {
        crate::linalg::product(&a, &b, &mut c, n, k, k)
    })
}

/// The same product through the fused network's kernel on this thread (k a multiple of 16).
fn kernel_rates(n: usize, k: usize, reps: usize) -> (f64, f64) {
    let (a, b) = random_operands(n, k);
    let mut c = vec![0f32; n * k];
    median_rates(n, k, reps, || kernel_product(&a, &b, &mut c, n, k))
}

/// `c (n×k) = a (n×k) · b (k×k)` through the fused network's kernel.
fn kernel_product(a: &[f32], b: &[f32], c: &mut [f32], n: usize, k: usize) {
    use crate::cpu::{gemm, Epilogue, Term};
    let term = Term {
        a,
        a_rs: k,
        a_ks: 1,
        b,
        b_rs: k,
        b_grouped: false,
        k,
    };
    gemm(crate::cpu::detected(), n, k, &[term], c, k, Epilogue::STORE)
}

/// Which kernel a blocked ceiling runs.
#[derive(Clone, Copy)]
enum Product {
    Gemm,
    Kernel,
}

/// n rows' worth of (block×k)·(k×k) products on one block-sized, cache-resident A and C.
fn blocked_rates(n: usize, k: usize, block: usize, reps: usize, product: Product) -> (f64, f64) {
    let (a, b) = random_operands(block, k);
    let mut c = vec![0f32; block * k];
    let blocks = (n / block).max(1);
    median_rates(blocks * block, k, reps, || {
        for _ in 0..blocks {
            match product {
                Product::Gemm => crate::linalg::product(&a, &b, &mut c, block, k, k),
                Product::Kernel => kernel_product(&a, &b, &mut c, block, k),
            }
        }
    })
}

/// The same product through dfdx's own `matmul` (gemm 0.15, AVX2 at most on stable
/// Rust): what the network's products ran at before the per-layer fused dense layer
/// (docs/speed.md), for comparison.
pub fn dfdx_matmul_gflops(n: usize, k: usize, reps: usize) -> f64 {
    use dfdx::prelude::*;
    let dev = crate::field::mlp::device();
    let a: Tensor<(usize, usize), f32, _> = dev.sample_uniform_like(&(n, k));
    let b: Tensor<(usize, usize), f32, _> = dev.sample_uniform_like(&(k, k));
    let gflops = median_rates(n, k, reps, || drop(a.clone().matmul(b.clone()))).0;
    crate::field::mlp::release_cached_buffers();
    gflops
}

/// Median wall GFLOP/s and median GFLOP per thread-CPU second of `product`.
fn median_rates(n: usize, k: usize, reps: usize, mut product: impl FnMut()) -> (f64, f64) {
    let mut wall = Vec::new();
    let mut cpu = Vec::new();
    for i in 0..reps + 2 {
        let (t, c) = (Instant::now(), thread_cpu_seconds());
        product();
        // The first two are warm-up.
        if i >= 2 {
            wall.push(t.elapsed().as_secs_f64());
            cpu.push(thread_cpu_seconds() - c);
        }
    }
    let flops = 2.0 * (n * k * k) as f64;
    (
        flops / median(&mut wall) / 1e9,
        flops / median(&mut cpu) / 1e9,
    )
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|x, y| x.total_cmp(y));
    v[v.len() / 2]
}

/// The ceiling of `shards` data-parallel shards: each runs (n/shards × k)·(k × k) on its
/// own single-threaded pool, all at once, as training does; the summed GFLOP/s.
pub fn sgemm_sharded_ceiling(n: usize, k: usize, reps: usize, shards: usize) -> f64 {
    sharded_rates(n, shards, |per| sgemm_rates(per, k, reps)).0
}

/// [`dfdx_matmul_gflops`] as shards, like [`sgemm_sharded_ceiling`].
pub fn dfdx_matmul_sharded_gflops(n: usize, k: usize, reps: usize, shards: usize) -> f64 {
    sharded_rates(n, shards, |per| {
        (dfdx_matmul_gflops(per, k, reps), f64::NAN)
    })
    .0
}

/// Runs `rates` on one single-threaded pool per shard, all at once: the summed wall
/// GFLOP/s and the mean per-CPU-second rate.
fn sharded_rates(
    n: usize,
    shards: usize,
    rates: impl Fn(usize) -> (f64, f64) + Sync,
) -> (f64, f64) {
    let Ok(pools) = single_thread_pools(shards) else {
        return (f64::NAN, f64::NAN);
    };
    let per = n.div_ceil(shards.max(1));
    let rates = &rates;
    let all: Vec<(f64, f64)> = std::thread::scope(|scope| {
        let hs: Vec<_> = pools
            .iter()
            .map(|pool| scope.spawn(move || pool.install(|| rates(per))))
            .collect();
        hs.into_iter()
            .map(|h| h.join().expect("sgemm shard"))
            .collect()
    });
    let wall = all.iter().map(|r| r.0).sum();
    let cpu = all.iter().map(|r| r.1).sum::<f64>() / all.len() as f64;
    (wall, cpu)
}

/// Minor page faults of this process so far (field 10 of /proc/self/stat).
pub fn minor_faults() -> f64 {
    std::fs::read_to_string("/proc/self/stat")
        .ok()
        .and_then(|s| s.rsplit_once(')').map(|(_, rest)| rest.to_string()))
        .and_then(|rest| {
            rest.split_whitespace()
                .nth(7)
                .and_then(|v| v.parse::<f64>().ok())
        })
        .unwrap_or(f64::NAN)
}

fn status_mib(field: &str) -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with(field))
                .map(|l| l.to_string())
        })
        .and_then(|l| {
            l.split_whitespace()
                .nth(1)
                .and_then(|v| v.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// Peak resident set of this process, MiB.
pub fn peak_rss_mib() -> f64 {
    status_mib("VmHWM:")
}

/// Current resident set of this process, MiB.
pub fn rss_mib() -> f64 {
    status_mib("VmRSS:")
}

/// Repetitions of each product in a configuration's bracketing ceilings.
const BRACKET_REPS: usize = 5;

/// Benchmarks one method (resolved for `preset`) on one architecture: `steps` timed
/// training steps of about `samples` MLP evaluations each (after one warm-up step), then
/// rendering, between two measurements of the architecture's own-width ceiling.
pub fn bench_one(
    method: &Method,
    preset: &PresetConfig,
    samples: usize,
    steps: usize,
    shards: usize,
) -> Result<BenchRow> {
    let (coarse_evals, fine_evals) = method.evals_per_ray();
    let evals = coarse_evals + fine_evals;
    let mut p = preset.clone();
    p.train.batch_rays = (samples / evals).max(1);
    let table = synthetic_rays(100_000, 7);
    let mut trainer = Trainer::new(method.clone(), p.clone(), Some(1.0))?;
    trainer.set_shards(shards)?;
    let threads = rayon::current_num_threads();
    // The ceilings are products at the MLP's own layer width (the paper's for a backbone
    // without one).
    let width = preset.model.width.unwrap_or(256);
    let own_ceiling_before = ceiling_at(width, 65536, BRACKET_REPS, threads);
    let timed = time_steps(&mut trainer, &table, steps);
    let macs = trainer.nets.coarse.cost().map_or(0, |c| c.macs_per_sample);
    let samples_per_step = p.train.batch_rays * evals;
    let flops = 6.0 * macs as f64 * samples_per_step as f64;
    // Rendering through the render stage's path, four times the rays of a step (one chunk,
    // or a part of one: a paper chunk of 8192 rays is 2.5 TFLOP).
    let rays = (4 * p.train.batch_rays).min(table.len());
    let (render_s, render_cpu_s) = time_render(&trainer, &table, rays);
    let own_ceiling_after = ceiling_at(width, 65536, BRACKET_REPS, threads);
    let rss = rss_mib();
    // Each configuration has its own tensor shapes: drop the cached buffers of this one.
    release_cached_buffers();
    let render_flops = 2.0 * macs as f64 * (rays * evals) as f64;
    let step = timed.step;
    Ok(BenchRow {
        arch: preset.name.clone(),
        method: method.name.clone(),
        width,
        shards,
        threads,
        batch_rays: p.train.batch_rays,
        samples_per_step,
        macs_per_sample: macs,
        step,
        step_cpu_s: timed.cpu_s,
        step_best_s: timed.best_s,
        train_rays_per_s: p.train.batch_rays as f64 / step.total,
        train_samples_per_s: samples_per_step as f64 / step.total,
        mlp_gflops: flops / (step.mlp_forward + step.mlp_backward) / 1e9,
        step_gflops: flops / step.total / 1e9,
        step_gflops_per_cpu_s: flops / timed.cpu_s / 1e9,
        render_rays_per_s: rays as f64 / render_s,
        render_gflops: render_flops / render_s / 1e9,
        render_gflops_per_cpu_s: render_flops / render_cpu_s / 1e9,
        render_s,
        render_cpu_s,
        faults_per_step: timed.faults,
        rss_mib: rss,
        own_ceiling_before,
        own_ceiling_after,
    })
}

/// Means over the timed steps of a configuration.
struct TimedSteps {
    /// The breakdown (wall clock).
    step: StepTimes,
    /// CPU seconds of the whole process per step.
    cpu_s: f64,
    /// The fastest step's wall seconds.
    best_s: f64,
    /// Minor page faults per step.
    faults: f64,
}

/// One warm-up step, then `steps` timed ones.
fn time_steps(trainer: &mut Trainer, table: &RayTable, steps: usize) -> TimedSteps {
    trainer.step(table, None, 0, 1e-4);
    let mut acc = StepTimes::default();
    let (faults0, cpu0) = (minor_faults(), process_cpu_seconds());
    let mut best_s = f64::INFINITY;
    for it in 1..=steps {
        let times = trainer.step(table, None, it, 1e-4).times;
        best_s = best_s.min(times.total);
        acc += times;
    }
    let k = steps as f64;
    TimedSteps {
        step: StepTimes {
            sampling: acc.sampling / k,
            encoding: acc.encoding / k,
            mlp_forward: acc.mlp_forward / k,
            mlp_backward: acc.mlp_backward / k,
            compositing: acc.compositing / k,
            optimizer: acc.optimizer / k,
            occupancy: acc.occupancy / k,
            total: acc.total / k,
        },
        cpu_s: (process_cpu_seconds() - cpu0) / k,
        best_s,
        faults: (minor_faults() - faults0) / k,
    }
}

/// Most timed passes of a configuration's render (after a warm-up pass): one pass of a
/// `cpu` configuration lasts ~0.1 s, short enough for a moment of the shared host's to
/// move it.
const RENDER_PASSES: usize = 3;

/// Seconds after which no further render pass starts (a `paper` pass lasts ~3 s).
const RENDER_SECONDS: f64 = 1.0;

/// Mean wall and CPU seconds of a pass rendering the first `rays` rays of `table` through
/// the render stage's path (chunks of `chunk_rays`, their sub-batches taken by one
/// single-threaded pool per thread), forward only, deterministic; a first pass warms the
/// threads' buffers, then passes are timed until [`RENDER_PASSES`] have run or
/// [`RENDER_SECONDS`] have passed.
fn time_render(trainer: &Trainer, table: &RayTable, rays: usize) -> (f64, f64) {
    let render = || {
        render_chunked(
            &trainer.nets,
            &trainer.method,
            Some(1.0),
            table,
            0..rays,
            trainer.preset.render.chunk_rays,
            |_| {},
        )
    };
    render();
    let (t, cpu0) = (Instant::now(), process_cpu_seconds());
    let mut passes = 0;
    while passes == 0 || (passes < RENDER_PASSES && t.elapsed().as_secs_f64() < RENDER_SECONDS) {
        render();
        passes += 1;
    }
    let k = passes as f64;
    (
        t.elapsed().as_secs_f64() / k,
        (process_cpu_seconds() - cpu0) / k,
    )
}

impl BenchReport {
    /// The 256-wide matrix-product ceiling: the faster of one product on every thread and
    /// one single-threaded product per shard (gemm 0.19).
    pub fn ceiling(&self) -> f64 {
        self.sgemm_gflops.max(self.sgemm_sharded_gflops)
    }
}

fn pct(x: f64, of: f64) -> String {
    if x.is_finite() && of.is_finite() && of > 0.0 {
        format!("{:.0}%", 100.0 * x / of)
    } else {
        "–".into()
    }
}

/// The columns of a configuration's row in [`markdown`].
const ROW_HEADER: [&str; 26] = [
    "arch",
    "method",
    "shards",
    "samples/step",
    "step s",
    "best step s",
    "step CPU s",
    "sampling",
    "encoding",
    "enc %",
    "MLP fwd",
    "MLP bwd",
    "compositing",
    "optimizer",
    "MLP GFLOP/s",
    "step GFLOP/s",
    "own ceiling before → after",
    "% own (wall)",
    "% own (CPU)",
    "% 256 (wall)",
    "render rays/s",
    "render GFLOP/s",
    "render % own (wall)",
    "render % own (CPU)",
    "faults/step",
    "RSS MiB",
];

/// The report as Markdown: the ceilings, then one row per configuration.
pub fn markdown(r: &BenchReport) -> String {
    let mut s = format!(
        "threads {}; 65536×256·256×256 through gemm 0.19: {:.1} GFLOP/s on {} threads, \
         {:.1} GFLOP/s as {} one-thread shards; dfdx's matmul (gemm 0.15) as shards \
         {:.1} GFLOP/s; peak RSS {:.0} MiB\n\n",
        r.threads,
        r.sgemm_gflops,
        r.threads,
        r.sgemm_sharded_gflops,
        r.threads,
        r.dfdx_matmul_sharded_gflops,
        r.peak_rss_mib
    );
    s.push_str(&ceiling_table(&r.ceilings));
    s.push_str(
        "\nPercentages: of the fastest ceiling at the architecture's own width (\"own\": the \
         mean of its measurements just before and just after each configuration, GFLOP/s in \
         the \"own ceiling\" column; the table above is the run's start) and of gemm's one \
         product at 256 (\"256\"); \"wall\" compares GFLOP/s, \"CPU\" GFLOP per CPU second \
         (robust to other load).\n\n",
    );
    s.push_str(&table_row(ROW_HEADER.map(String::from)));
    s.push_str(&format!(
        "|---|---|{}\n",
        "---:|".repeat(ROW_HEADER.len() - 2)
    ));
    for x in &r.rows {
        s.push_str(&table_row(row_cells(r, x)));
    }
    s
}

fn table_row(cells: impl IntoIterator<Item = String>) -> String {
    format!(
        "| {} |\n",
        cells.into_iter().collect::<Vec<_>>().join(" | ")
    )
}

/// One configuration's cells, in [`ROW_HEADER`] order.
fn row_cells(r: &BenchReport, x: &BenchRow) -> Vec<String> {
    let t = &x.step;
    let (own_wall, own_cpu) = x.own_ceiling();
    let f = |v: f64, digits: usize| format!("{v:.digits$}");
    vec![
        x.arch.clone(),
        x.method.clone(),
        x.shards.to_string(),
        x.samples_per_step.to_string(),
        f(t.total, 3),
        f(x.step_best_s, 3),
        f(x.step_cpu_s, 3),
        f(t.sampling, 3),
        f(t.encoding, 3),
        pct(t.encoding, t.total),
        f(t.mlp_forward, 3),
        f(t.mlp_backward, 3),
        f(t.compositing, 3),
        f(t.optimizer, 3),
        f(x.mlp_gflops, 1),
        f(x.step_gflops, 1),
        format!(
            "{:.1} → {:.1}",
            x.own_ceiling_before.gflops(),
            x.own_ceiling_after.gflops()
        ),
        pct(x.step_gflops, own_wall),
        pct(x.step_gflops_per_cpu_s, own_cpu),
        pct(x.step_gflops, r.ceiling()),
        f(x.render_rays_per_s, 0),
        f(x.render_gflops, 1),
        pct(x.render_gflops, own_wall),
        pct(x.render_gflops_per_cpu_s, own_cpu),
        f(x.faults_per_step, 0),
        f(x.rss_mib, 0),
    ]
}

/// The ceilings as a table, each product as GFLOP/s (summed over the shards) and GFLOP per
/// CPU second (per core).
fn ceiling_table(ceilings: &[Ceiling]) -> String {
    let mut s = String::from(
        "| ceiling: 65536×W·W×W as shards, GFLOP/s (GFLOP per CPU s, per core) \
         | gemm 0.19, one product | gemm 0.19, cached blocks | fused kernel, one product \
         | fused kernel, cached blocks |\n|---|---:|---:|---:|---:|\n",
    );
    let pair = |g: f64, c: f64| format!("{g:.1} ({c:.1})");
    for c in ceilings {
        s.push_str(&table_row([
            format!("W = {}", c.width),
            pair(c.gemm_gflops, c.gemm_gflops_per_cpu_s),
            pair(c.gemm_blocked_gflops, c.gemm_blocked_gflops_per_cpu_s),
            pair(c.kernel_gflops, c.kernel_gflops_per_cpu_s),
            pair(c.kernel_blocked_gflops, c.kernel_blocked_gflops_per_cpu_s),
        ]));
    }
    s
}
