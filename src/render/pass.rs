//! From rays to pixels: sample placement, network input features, compositing, and the
//! hierarchical coarse → fine pass, shared by training, validation and the render stage.
//!
//! Everything here is method-generic: what differs between `nerf`, `scale_raw`,
//! `scale_pe` and `mipnerf` is read from the [`MethodConfig`] (encoding, footprint input,
//! points vs intervals, activations, resampling).

use rand::SeedableRng;
use rand_pcg::Pcg64;
use rayon::prelude::*;

use crate::config::{MethodConfig, PositionEncoding, SamplingConfig, ScaleInput};
use crate::field::activations;
use crate::field::encoding;
use crate::field::mlp::{Field, DIR_FEATURES};
use crate::ray::sampling::{self, Variates};
use crate::ray::volume::{self, Spacing};

/// A batch of rays, gathered from a ray table (struct of arrays). See
/// [`crate::data::manifest::RayTable`] for what each column means.
#[derive(Clone, Debug, Default)]
pub struct RayBatch {
    pub origins: Vec<[f32; 3]>,
    pub directions: Vec<[f32; 3]>,
    /// Unit view directions for the direction encoding; empty = normalised `directions`
    /// (NDC scenes carry the world directions here, their `directions` being NDC).
    pub viewdirs: Vec<[f32; 3]>,
    /// Pixel footprint s(t) = s0 + s1·t as (s0, s1) ([`crate::data::camera::footprint_at`]).
    pub footprint: Vec<[f32; 2]>,
    pub radius: Vec<f32>,
    pub near: Vec<f32>,
    pub far: Vec<f32>,
    /// Cone (perspective rays) or cylinder (NDC rays), for Mip-NeRF's frustums.
    pub shape: encoding::RayShape,
}

/// `v[i]` for every index; empty stays empty (an absent optional column).
fn pick<T: Copy>(v: &[T], indices: impl Iterator<Item = usize>) -> Vec<T> {
    if v.is_empty() {
        Vec::new()
    } else {
        indices.map(|i| v[i]).collect()
    }
}

impl RayBatch {
    pub fn len(&self) -> usize {
        self.origins.len()
    }
    pub fn is_empty(&self) -> bool {
        self.origins.is_empty()
    }
    /// Gathers rows `indices` of a ray table.
    pub fn gather(table: &crate::data::manifest::RayTable, indices: &[usize]) -> Self {
        let ix = || indices.iter().copied();
        Self {
            origins: pick(&table.origins, ix()),
            directions: pick(&table.directions, ix()),
            viewdirs: pick(&table.viewdirs, ix()),
            footprint: pick(&table.footprint, ix()),
            radius: pick(&table.radius, ix()),
            near: pick(&table.near, ix()),
            far: pick(&table.far, ix()),
            shape: table.shape,
        }
    }
    /// Rays `range` of this batch.
    pub fn rows(&self, range: std::ops::Range<usize>) -> Self {
        let ix = || range.clone();
        Self {
            origins: pick(&self.origins, ix()),
            directions: pick(&self.directions, ix()),
            viewdirs: pick(&self.viewdirs, ix()),
            footprint: pick(&self.footprint, ix()),
            radius: pick(&self.radius, ix()),
            near: pick(&self.near, ix()),
            far: pick(&self.far, ix()),
            shape: self.shape,
        }
    }
    /// Rows `range` of a ray table.
    pub fn slice(table: &crate::data::manifest::RayTable, range: std::ops::Range<usize>) -> Self {
        Self::gather(table, &range.collect::<Vec<_>>())
    }
    /// The unit view direction of ray r.
    pub fn viewdir(&self, r: usize) -> [f32; 3] {
        match self.viewdirs.get(r) {
            Some(v) => *v,
            None => encoding::safe_normalize(self.directions[r]),
        }
    }
}

/// The networks of a method: two MLPs (NeRF) or one shared by both levels (Mip-NeRF).
pub struct Networks {
    pub coarse: Box<dyn Field>,
    /// `None` when the method shares one MLP between the coarse and fine levels.
    pub fine: Option<Box<dyn Field>>,
}

impl Networks {
    /// A copy for another thread: the weight buffers are shared (read-only during a pass).
    pub fn clone_networks(&self) -> Networks {
        Networks {
            coarse: self.coarse.clone_box(),
            fine: self.fine.as_ref().map(|f| f.clone_box()),
        }
    }
    pub fn fine(&self) -> &dyn Field {
        self.fine.as_deref().unwrap_or(self.coarse.as_ref())
    }
    pub fn num_params(&self) -> usize {
        self.coarse.num_params() + self.fine.as_ref().map_or(0, |f| f.num_params())
    }
}

/// Sample positions of a batch: `per_ray` values of t per ray, ray-major.
#[derive(Clone, Debug)]
pub struct Samples {
    pub per_ray: usize,
    pub t: Vec<f32>,
    pub spacing: Spacing,
}

impl Samples {
    /// Network evaluations per ray (points, or intervals between fenceposts).
    pub fn evals_per_ray(&self) -> usize {
        match self.spacing {
            Spacing::Points => self.per_ray,
            Spacing::Intervals => self.per_ray - 1,
        }
    }
    pub fn ray(&self, r: usize) -> &[f32] {
        &self.t[r * self.per_ray..(r + 1) * self.per_ray]
    }
}

/// A reproducible random stream per (seed, ray): results do not depend on thread count.
pub fn ray_rng(seed: u64, ray: usize) -> Pcg64 {
    Pcg64::seed_from_u64(
        seed ^ (ray as u64)
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .rotate_left(17),
    )
}

fn variates(rng: &mut Option<Pcg64>) -> Variates<'_, Pcg64> {
    match rng {
        Some(g) => Variates::Stratified(g),
        None => Variates::Deterministic,
    }
}

fn spacing_of(method: &MethodConfig) -> Spacing {
    if method.uses_intervals() {
        Spacing::Intervals
    } else {
        Spacing::Points
    }
}

/// Coarse samples: stratified (jittered when `seed` is given, else evenly spaced).
pub fn coarse_samples(
    batch: &RayBatch,
    method: &MethodConfig,
    sampling: &SamplingConfig,
    seed: Option<u64>,
) -> Samples {
    let spacing = spacing_of(method);
    let per_ray = match spacing {
        Spacing::Points => sampling.n_coarse,
        Spacing::Intervals => sampling.n_coarse + 1,
    };
    let mut t = vec![0f32; batch.len() * per_ray];
    t.par_chunks_mut(per_ray).enumerate().for_each(|(r, out)| {
        let (near, far) = (batch.near[r], batch.far[r]);
        match seed {
            Some(s) => {
                sampling::stratified_points(near, far, per_ray, Some(&mut ray_rng(s, r)), out)
            }
            None => sampling::stratified_points::<Pcg64>(near, far, per_ray, None, out),
        }
    });
    Samples {
        per_ray,
        t,
        spacing,
    }
}

/// Fine samples by inverse-CDF resampling of the coarse weights (`weights`: coarse
/// evaluations per ray, ray-major). NeRF: bins between coarse midpoints, interior weights,
/// merged with the coarse points. Mip-NeRF: blurred weights over the coarse intervals,
/// new fenceposts only.
pub fn fine_samples(
    batch: &RayBatch,
    coarse: &Samples,
    weights: &[f32],
    method: &MethodConfig,
    sampling: &SamplingConfig,
    seed: Option<u64>,
) -> Samples {
    let n_c = coarse.evals_per_ray();
    let spacing = coarse.spacing;
    let per_ray = match spacing {
        Spacing::Points if method.merge_coarse_samples => coarse.per_ray + sampling.n_fine,
        Spacing::Points => sampling.n_fine,
        Spacing::Intervals => sampling.n_fine + 1,
    };
    let mut t = vec![0f32; batch.len() * per_ray];
    t.par_chunks_mut(per_ray).enumerate().for_each(|(r, out)| {
        let tc = coarse.ray(r);
        let w = &weights[r * n_c..(r + 1) * n_c];
        let mut rng = seed.map(|s| ray_rng(s ^ 0xF1E5_F1E5, r));
        match spacing {
            Spacing::Points => {
                // Bins between the coarse midpoints; the end weights have no bin (NeRF).
                let edges: Vec<f32> = tc.windows(2).map(|p| 0.5 * (p[0] + p[1])).collect();
                let interior = &w[1..n_c - 1];
                let mut new = vec![0f32; sampling.n_fine];
                if n_c >= 3 {
                    sampling::sample_pdf(
                        &edges,
                        interior,
                        method.resample_padding,
                        variates(&mut rng),
                        &mut new,
                    );
                } else {
                    sampling::stratified_points::<Pcg64>(
                        tc[0],
                        tc[n_c - 1],
                        sampling.n_fine,
                        None,
                        &mut new,
                    );
                }
                if method.merge_coarse_samples {
                    sampling::merge_sorted(tc, &new, out);
                } else {
                    out.copy_from_slice(&new);
                }
            }
            Spacing::Intervals => {
                let mut blurred = vec![0f32; n_c];
                if method.resample_blur {
                    sampling::blur_weights(w, &mut blurred);
                } else {
                    blurred.copy_from_slice(w);
                }
                sampling::sample_pdf(
                    tc,
                    &blurred,
                    method.resample_padding,
                    variates(&mut rng),
                    out,
                );
            }
        }
    });
    Samples {
        per_ray,
        t,
        spacing,
    }
}

/// Network inputs for every evaluation of a pass: position features (rows of
/// `method.position_features()`) and view-direction features (rows of 27).
pub fn features(
    batch: &RayBatch,
    samples: &Samples,
    method: &MethodConfig,
) -> (Vec<f32>, Vec<f32>, usize) {
    let in_f = method.position_features();
    let evals = samples.evals_per_ray();
    let n = batch.len() * evals;
    let mut x = vec![0f32; n * in_f];
    let mut d = vec![0f32; n * DIR_FEATURES];
    let pos_w = in_f - method.scale_features();
    x.par_chunks_mut(evals * in_f)
        .zip(d.par_chunks_mut(evals * DIR_FEATURES))
        .enumerate()
        .for_each(|(r, (xr, dr))| {
            let o = batch.origins[r];
            let dir = batch.directions[r];
            let t = samples.ray(r);
            let mut dir_enc = [0f32; DIR_FEATURES];
            encoding::positional_encoding(batch.viewdir(r), method.direction_bands, &mut dir_enc);
            for k in 0..evals {
                let row = &mut xr[k * in_f..(k + 1) * in_f];
                let depth = match method.position_encoding {
                    PositionEncoding::Pe => {
                        let p = [
                            o[0] + t[k] * dir[0],
                            o[1] + t[k] * dir[1],
                            o[2] + t[k] * dir[2],
                        ];
                        encoding::positional_encoding(p, method.position_bands, &mut row[..pos_w]);
                        t[k]
                    }
                    PositionEncoding::Ipe => {
                        let (mean, var) = encoding::frustum_gaussian(
                            batch.shape,
                            o,
                            dir,
                            t[k],
                            t[k + 1],
                            batch.radius[r],
                        );
                        encoding::integrated_positional_encoding(
                            mean,
                            var,
                            method.position_bands,
                            &mut row[..pos_w],
                        );
                        0.5 * (t[k] + t[k + 1])
                    }
                };
                // The footprint at the sample: s = t/f for perspective rays (t is camera depth,
                // directions have z = −1), the NDC pixel size for NDC rays.
                let [s0, s1] = batch.footprint[r];
                let s = crate::data::camera::footprint_at(s0, s1, depth) * method.scale_multiplier;
                match method.scale_input {
                    ScaleInput::None => {}
                    ScaleInput::Raw => row[pos_w] = s,
                    ScaleInput::Pe => {
                        encoding::footprint_encoding(s, method.scale_bands, &mut row[pos_w..])
                    }
                }
                dr[k * DIR_FEATURES..(k + 1) * DIR_FEATURES].copy_from_slice(&dir_enc);
            }
        });
    (x, d, n)
}

/// Composited pixels of one pass.
#[derive(Clone, Debug, Default)]
pub struct PassOutput {
    pub rgb: Vec<[f32; 3]>,
    pub depth: Vec<f32>,
    pub acc: Vec<f32>,
    /// Compositing weights, evaluations per ray, ray-major.
    pub weights: Vec<f32>,
}

/// Supervision of one pass: targets, per-ray loss multipliers and the loss weight.
pub struct Supervision<'a> {
    pub target: &'a [[f32; 3]],
    pub lossmult: &'a [f32],
    /// Σ lossmult over the batch (the loss normaliser).
    pub lossmult_sum: f32,
    /// This level's weight in the total loss (Mip-NeRF: 0.1 coarse, 1 fine).
    pub weight: f32,
}

/// Per-pass results of a training pass: pixels, the weighted loss, raw-output gradients.
pub struct PassGrad {
    pub out: PassOutput,
    /// Σ_r m_r Σ_c (C − C*)² / (3 Σ m): the multiscale weighted per-channel MSE.
    pub loss: f64,
    pub grad_sigma: Vec<f32>,
    pub grad_rgb: Vec<f32>,
}

/// Composites every ray of a pass from raw network outputs; with `sup`, also the loss and
/// dL/d(raw outputs) through activations and compositing.
pub fn composite_pass(
    batch: &RayBatch,
    samples: &Samples,
    raw_sigma: &[f32],
    raw_rgb: &[f32],
    method: &MethodConfig,
    background: Option<f32>,
    sup: Option<&Supervision>,
) -> PassGrad {
    let evals = samples.evals_per_ray();
    let n_rays = batch.len();
    let mut out = PassOutput {
        rgb: vec![[0.0; 3]; n_rays],
        depth: vec![0.0; n_rays],
        acc: vec![0.0; n_rays],
        weights: vec![0.0; n_rays * evals],
    };
    let with_grad = sup.is_some();
    let mut grad_sigma = vec![0f32; if with_grad { n_rays * evals } else { 0 }];
    let mut grad_rgb = vec![0f32; if with_grad { n_rays * evals * 3 } else { 0 }];
    let mut ray_loss = vec![0f64; n_rays];

    let per_ray = |r: usize,
                   rgb_o: &mut [f32; 3],
                   depth_o: &mut f32,
                   acc_o: &mut f32,
                   w_o: &mut [f32],
                   gs_o: &mut [f32],
                   gc_o: &mut [f32],
                   loss_o: &mut f64| {
        let dir = batch.directions[r];
        let dir_norm = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]).sqrt();
        let mut sigma = vec![0f32; evals];
        let mut dsigma = vec![0f32; evals];
        let mut col = vec![[0f32; 3]; evals];
        let mut dcol = vec![[0f32; 3]; evals];
        for k in 0..evals {
            let i = r * evals + k;
            let (s, ds) = activations::density(raw_sigma[i], method);
            sigma[k] = s;
            dsigma[k] = ds;
            for c in 0..3 {
                let (v, dv) = activations::colour(raw_rgb[3 * i + c], method.rgb_padding);
                col[k][c] = v;
                dcol[k][c] = dv;
            }
        }
        let mut delta = vec![0f32; evals];
        let mut mid = vec![0f32; evals];
        volume::deltas_and_mids(
            samples.ray(r),
            samples.spacing,
            dir_norm,
            &mut delta,
            &mut mid,
        );
        let comp = volume::composite(&sigma, &col, &delta, &mid, background, w_o);
        *rgb_o = comp.rgb;
        *depth_o = comp.depth;
        *acc_o = comp.acc;
        if let Some(sup) = sup {
            let m = sup.lossmult[r];
            let norm = 3.0 * sup.lossmult_sum;
            let mut g = [0f32; 3];
            let mut l = 0f64;
            for c in 0..3 {
                let e = comp.rgb[c] - sup.target[r][c];
                l += (m * e * e) as f64;
                g[c] = sup.weight * 2.0 * m * e / norm;
            }
            *loss_o = l / norm as f64;
            let mut gsig = vec![0f32; evals];
            let mut gcol = vec![[0f32; 3]; evals];
            volume::composite_backward(&sigma, &col, &delta, background, g, &mut gsig, &mut gcol);
            for k in 0..evals {
                gs_o[k] = gsig[k] * dsigma[k];
                for c in 0..3 {
                    gc_o[3 * k + c] = gcol[k][c] * dcol[k][c];
                }
            }
        }
    };

    if with_grad {
        out.rgb
            .par_iter_mut()
            .zip(out.depth.par_iter_mut())
            .zip(out.acc.par_iter_mut())
            .zip(out.weights.par_chunks_mut(evals))
            .zip(grad_sigma.par_chunks_mut(evals))
            .zip(grad_rgb.par_chunks_mut(3 * evals))
            .zip(ray_loss.par_iter_mut())
            .enumerate()
            .for_each(|(r, ((((((c, d), a), w), gs), gc), l))| per_ray(r, c, d, a, w, gs, gc, l));
    } else {
        out.rgb
            .par_iter_mut()
            .zip(out.depth.par_iter_mut())
            .zip(out.acc.par_iter_mut())
            .zip(out.weights.par_chunks_mut(evals))
            .zip(ray_loss.par_iter_mut())
            .enumerate()
            .for_each(|(r, ((((c, d), a), w), l))| per_ray(r, c, d, a, w, &mut [], &mut [], l));
    }
    // Serial sum: the same order whatever the thread count.
    let loss = ray_loss.iter().sum();
    PassGrad {
        out,
        loss,
        grad_sigma,
        grad_rgb,
    }
}

/// Renders rays without gradients (deterministic samples): the coarse and fine passes.
/// Returns (coarse, fine, coarse samples, fine samples).
pub fn render_batch(
    nets: &Networks,
    method: &MethodConfig,
    sampling: &SamplingConfig,
    background: Option<f32>,
    batch: &RayBatch,
) -> (PassOutput, PassOutput, Samples, Samples) {
    let coarse = coarse_samples(batch, method, sampling, None);
    let (x, d, n) = features(batch, &coarse, method);
    let (s, c) = nets.coarse.forward(x, d, n);
    let cpass = composite_pass(batch, &coarse, &s, &c, method, background, None).out;
    let fine = fine_samples(batch, &coarse, &cpass.weights, method, sampling, None);
    let (x, d, n) = features(batch, &fine, method);
    let (s, c) = nets.fine().forward(x, d, n);
    let fpass = composite_pass(batch, &fine, &s, &c, method, background, None).out;
    (cpass, fpass, coarse, fine)
}

/// `n` single-threaded pools, one per data-parallel shard (training and rendering).
pub fn single_thread_pools(
    n: usize,
) -> Result<Vec<rayon::ThreadPool>, rayon::ThreadPoolBuildError> {
    (0..n.max(1))
        .map(|_| rayon::ThreadPoolBuilder::new().num_threads(1).build())
        .collect()
}

/// One single-threaded pool per core, for data-parallel rendering (see
/// `Trainer::step` for why shards beat one multi-threaded pass on dfdx). If the pools
/// cannot be started, rendering falls back to one pass.
fn shard_pools() -> &'static [rayon::ThreadPool] {
    static POOLS: std::sync::OnceLock<Vec<rayon::ThreadPool>> = std::sync::OnceLock::new();
    POOLS.get_or_init(|| single_thread_pools(rayon::current_num_threads()).unwrap_or_default())
}

/// Empties the tensor caches of this thread and of the rendering shards (see
/// [`crate::field::mlp::release_cached_buffers`]).
pub fn release_cached_buffers() {
    crate::field::mlp::release_cached_buffers();
    for p in shard_pools() {
        p.install(crate::field::mlp::release_cached_buffers);
    }
}

/// Renders many rays in chunks of `chunk` rays (bounded memory), each chunk split into one
/// shard per core; returns the fine pass, in ray order.
#[allow(clippy::too_many_arguments)]
pub fn render_chunked(
    nets: &Networks,
    method: &MethodConfig,
    sampling: &SamplingConfig,
    background: Option<f32>,
    table: &crate::data::manifest::RayTable,
    range: std::ops::Range<usize>,
    chunk: usize,
    mut on_chunk: impl FnMut(usize),
) -> PassOutput {
    let pools = shard_pools();
    let mut out = PassOutput::default();
    let mut start = range.start;
    while start < range.end {
        let end = (start + chunk.max(1)).min(range.end);
        let n = end - start;
        let shards = pools.len().clamp(1, n);
        let parts: Vec<PassOutput> = if shards == 1 {
            vec![
                render_batch(
                    nets,
                    method,
                    sampling,
                    background,
                    &RayBatch::slice(table, start..end),
                )
                .1,
            ]
        } else {
            std::thread::scope(|scope| {
                let handles: Vec<_> = (0..shards)
                    .map(|k| {
                        let (a, b) = (start + k * n / shards, start + (k + 1) * n / shards);
                        let nets = nets.clone_networks();
                        let pool = &pools[k];
                        scope.spawn(move || {
                            pool.install(move || {
                                render_batch(
                                    &nets,
                                    method,
                                    sampling,
                                    background,
                                    &RayBatch::slice(table, a..b),
                                )
                                .1
                            })
                        })
                    })
                    .collect();
                handles
                    .into_iter()
                    .map(|h| h.join().expect("render shard"))
                    .collect()
            })
        };
        for fine in parts {
            out.rgb.extend(fine.rgb);
            out.depth.extend(fine.depth);
            out.acc.extend(fine.acc);
        }
        on_chunk(end - start);
        start = end;
    }
    out
}

/// Every sample of one pass of one ray, as `render --dump` writes it.
#[derive(Clone, Debug, Default)]
pub struct PassSamples {
    /// Sample depth t (points), or interval midpoints (Mip-NeRF).
    pub t: Vec<f32>,
    /// Footprint at each sample, s = t / f for perspective rays (what scale_raw /
    /// scale_pe are fed, before `scale_multiplier`).
    pub footprint: Vec<f32>,
    /// Mip-NeRF: frustum Gaussian means (n×3) and diagonal variances (n×3); empty otherwise.
    pub mean: Vec<[f32; 3]>,
    pub var: Vec<[f32; 3]>,
    pub density: Vec<f32>,
    pub weight: Vec<f32>,
}

/// Renders one ray deterministically and returns every coarse and fine sample with its
/// depth, footprint (or frustum Gaussian), density and compositing weight.
pub fn inspect_ray(
    nets: &Networks,
    method: &MethodConfig,
    sampling: &SamplingConfig,
    background: Option<f32>,
    ray: &RayBatch,
) -> (PassSamples, PassSamples) {
    let (cpass, fpass, cs, fs) = render_batch(nets, method, sampling, background, ray);
    let describe = |samples: &Samples, pass: &PassOutput, net: &dyn Field| {
        let (x, d, n) = features(ray, samples, method);
        let (raw_sigma, _) = net.forward(x, d, n);
        let t = samples.ray(0);
        let evals = samples.evals_per_ray();
        let mut out = PassSamples::default();
        for k in 0..evals {
            let tk = match samples.spacing {
                Spacing::Points => t[k],
                Spacing::Intervals => {
                    let (m, v) = encoding::frustum_gaussian(
                        ray.shape,
                        ray.origins[0],
                        ray.directions[0],
                        t[k],
                        t[k + 1],
                        ray.radius[0],
                    );
                    out.mean.push(m);
                    out.var.push(v);
                    0.5 * (t[k] + t[k + 1])
                }
            };
            out.t.push(tk);
            out.footprint.push(crate::data::camera::footprint_at(
                ray.footprint[0][0],
                ray.footprint[0][1],
                tk,
            ));
            out.density
                .push(activations::density(raw_sigma[k], method).0);
            out.weight.push(pass.weights[k]);
        }
        out
    };
    (
        describe(&cs, &cpass, nets.coarse.as_ref()),
        describe(&fs, &fpass, nets.fine()),
    )
}
