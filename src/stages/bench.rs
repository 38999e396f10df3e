//! The benchmark suite (`make bench`): training-step and render throughput of every
//! method for the `cpu` and `paper` architectures, with a breakdown of where a step's
//! time goes, achieved GFLOP/s against a matrix-product ceiling measured in the same run
//! with the same thread count, and peak memory. It reports; it asserts nothing.

use anyhow::Result;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use std::time::Instant;

use crate::config::PresetConfig;
use crate::data::manifest::RayTable;
use crate::method::Method;
use crate::render::chunked::{release_cached_buffers, render_chunked, single_thread_pools};
use crate::train::trainer::{StepTimes, Trainer};

/// Rays through a unit-ish scene from cameras on a sphere of radius 4, random targets:
/// the work per ray is what matters here, not what is learnt.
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
    /// Data-parallel shards per step (1 = one pass over the whole batch).
    pub shards: usize,
    pub threads: usize,
    pub batch_rays: usize,
    pub samples_per_step: usize,
    pub macs_per_sample: usize,
    /// Mean seconds per step, and its breakdown.
    pub step: StepTimes,
    pub train_rays_per_s: f64,
    pub train_samples_per_s: f64,
    /// MLP FLOPs (6 × MACs × samples: forward + backward) over the MLP's forward+backward
    /// time, and over the whole step.
    pub mlp_gflops: f64,
    pub step_gflops: f64,
    /// The render stage's path (`render_chunked`: chunks of the preset's `chunk_rays`,
    /// each split into one shard per thread), forward only.
    pub render_rays_per_s: f64,
    pub render_gflops: f64,
    /// Minor page faults per timed training step (fresh, untouched memory), and the
    /// resident set after the configuration ran.
    pub faults_per_step: f64,
    pub rss_mib: f64,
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
    pub rows: Vec<BenchRow>,
    pub peak_rss_mib: f64,
}

/// The matrix-product ceiling: the median of `reps` (n×k)·(k×k) products through the
/// kernel the network's layers run on ([`crate::field::dense::product`], gemm 0.19), after two
/// warm-up products, with rayon's current thread count.
pub fn sgemm_ceiling(n: usize, k: usize, reps: usize) -> f64 {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(0);
    let a: Vec<f32> = (0..n * k).map(|_| rng.gen_range(-1.0..1.0)).collect();
    let b: Vec<f32> = (0..k * k).map(|_| rng.gen_range(-1.0..1.0)).collect();
    let mut c = vec![0f32; n * k];
    median_gflops(n, k, reps, || {
        crate::field::dense::product(&a, &b, &mut c, n, k, k)
    })
}

/// The same product through dfdx's own `matmul` (gemm 0.15, AVX2 at most on stable
/// Rust): what the network's products ran at before `dense`, for comparison.
pub fn dfdx_matmul_gflops(n: usize, k: usize, reps: usize) -> f64 {
    use dfdx::prelude::*;
    let dev = crate::field::mlp::device();
    let a: Tensor<(usize, usize), f32, _> = dev.sample_uniform_like(&(n, k));
    let b: Tensor<(usize, usize), f32, _> = dev.sample_uniform_like(&(k, k));
    let gflops = median_gflops(n, k, reps, || drop(a.clone().matmul(b.clone())));
    crate::field::mlp::release_cached_buffers();
    gflops
}

fn median_gflops(n: usize, k: usize, reps: usize, mut product: impl FnMut()) -> f64 {
    let mut times: Vec<f64> = (0..reps + 2)
        .map(|_| {
            let t = Instant::now();
            product();
            t.elapsed().as_secs_f64()
        })
        .skip(2)
        .collect();
    times.sort_by(|x, y| x.total_cmp(y));
    2.0 * (n * k * k) as f64 / times[times.len() / 2] / 1e9
}

/// The ceiling of `shards` data-parallel shards: each runs (n/shards × k)·(k × k) on its
/// own single-threaded pool, all at once, as training does; the summed GFLOP/s.
pub fn sgemm_sharded_ceiling(n: usize, k: usize, reps: usize, shards: usize) -> f64 {
    sharded(n, shards, |per| sgemm_ceiling(per, k, reps))
}

/// [`dfdx_matmul_gflops`] as shards, like [`sgemm_sharded_ceiling`].
pub fn dfdx_matmul_sharded_gflops(n: usize, k: usize, reps: usize, shards: usize) -> f64 {
    sharded(n, shards, |per| dfdx_matmul_gflops(per, k, reps))
}

fn sharded(n: usize, shards: usize, gflops: impl Fn(usize) -> f64 + Sync) -> f64 {
    let Ok(pools) = single_thread_pools(shards) else {
        return f64::NAN;
    };
    let per = n.div_ceil(shards.max(1));
    let gflops = &gflops;
    std::thread::scope(|scope| {
        let hs: Vec<_> = pools
            .iter()
            .map(|pool| scope.spawn(move || pool.install(|| gflops(per))))
            .collect();
        hs.into_iter().map(|h| h.join().expect("sgemm shard")).sum()
    })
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

/// Benchmarks one method (resolved for `preset`) on one architecture: `steps` timed
/// training steps of about `samples` MLP evaluations each (after one warm-up step), then
/// rendering.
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
    trainer.step(&table, None, 0, 1e-4);
    let mut acc = StepTimes::default();
    let faults0 = minor_faults();
    for it in 1..=steps {
        acc += trainer.step(&table, None, it, 1e-4).times;
    }
    let faults_per_step = (minor_faults() - faults0) / steps as f64;
    let k = steps as f64;
    let step = StepTimes {
        sampling: acc.sampling / k,
        encoding: acc.encoding / k,
        mlp_forward: acc.mlp_forward / k,
        mlp_backward: acc.mlp_backward / k,
        compositing: acc.compositing / k,
        optimizer: acc.optimizer / k,
        total: acc.total / k,
    };
    let macs = trainer.nets.coarse.macs_per_sample();
    let samples_per_step = p.train.batch_rays * evals;
    let flops = 6.0 * macs as f64 * samples_per_step as f64;
    // Rendering through the render stage's path (chunks of `chunk_rays`, each split into
    // one shard per thread), forward only, deterministic: four times the rays of a step
    // (one chunk, or a part of one: a paper chunk of 8192 rays is 2.5 TFLOP). A first pass
    // warms the shards' buffers.
    let rays = (4 * p.train.batch_rays).min(table.len());
    let render = || {
        render_chunked(
            &trainer.nets,
            method,
            Some(1.0),
            &table,
            0..rays,
            p.render.chunk_rays,
            |_| {},
        )
    };
    render();
    let t = Instant::now();
    render();
    let render_s = t.elapsed().as_secs_f64();
    let rss = rss_mib();
    // Each configuration has its own tensor shapes: drop the cached buffers of this one.
    release_cached_buffers();
    Ok(BenchRow {
        arch: preset.name.clone(),
        method: method.name.clone(),
        shards,
        threads: rayon::current_num_threads(),
        batch_rays: p.train.batch_rays,
        samples_per_step,
        macs_per_sample: macs,
        step,
        train_rays_per_s: p.train.batch_rays as f64 / step.total,
        train_samples_per_s: samples_per_step as f64 / step.total,
        mlp_gflops: flops / (step.mlp_forward + step.mlp_backward) / 1e9,
        step_gflops: flops / step.total / 1e9,
        render_rays_per_s: rays as f64 / render_s,
        render_gflops: 2.0 * macs as f64 * (rays * evals) as f64 / render_s / 1e9,
        faults_per_step,
        rss_mib: rss,
    })
}

impl BenchReport {
    /// The matrix-product ceiling the percentages are taken against: the faster of one
    /// product on every thread and one single-threaded product per shard.
    pub fn ceiling(&self) -> f64 {
        self.sgemm_gflops.max(self.sgemm_sharded_gflops)
    }
}

/// The report as a Markdown table.
pub fn markdown(r: &BenchReport) -> String {
    let mut s = format!(
        "threads {}, sgemm ceiling (65536×256·256×256 through the layers' kernel, gemm 0.19) {:.1} GFLOP/s; as {} one-thread shards {:.1} GFLOP/s (percentages: of the faster); dfdx's matmul (gemm 0.15) as shards {:.1} GFLOP/s; peak RSS {:.0} MiB\n\n",
        r.threads, r.sgemm_gflops, r.threads, r.sgemm_sharded_gflops, r.dfdx_matmul_sharded_gflops, r.peak_rss_mib
    );
    s.push_str("| arch | method | shards | samples/step | step s | sampling | encoding | MLP fwd | MLP bwd | compositing | optimizer | rays/s | samples/s | MLP GFLOP/s | step GFLOP/s | % ceiling | render rays/s | render GFLOP/s | render % ceiling | faults/step | RSS MiB |\n");
    s.push_str("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for x in &r.rows {
        let t = &x.step;
        s.push_str(&format!(
            "| {} | {} | {} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.0} | {:.0} | {:.1} | {:.1} | {:.0}% | {:.0} | {:.1} | {:.0}% | {:.0} | {:.0} |\n",
            x.arch, x.method, x.shards, x.samples_per_step, t.total, t.sampling, t.encoding, t.mlp_forward, t.mlp_backward, t.compositing, t.optimizer,
            x.train_rays_per_s, x.train_samples_per_s, x.mlp_gflops, x.step_gflops, 100.0 * x.step_gflops / r.ceiling(), x.render_rays_per_s,
            x.render_gflops, 100.0 * x.render_gflops / r.ceiling(), x.faults_per_step, x.rss_mib
        ));
    }
    s
}
