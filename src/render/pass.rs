//! One pass of a method's networks over a batch of rays: compositing the raw outputs into
//! pixels (and, when supervised, the loss and its gradient with respect to the raw
//! outputs), and the deterministic coarse → fine render of a batch.

use rayon::prelude::*;

use crate::field::networks::Networks;
use crate::field::{Field, SampleGeometry};
use crate::method::Method;
use crate::ray::batch::RayBatch;
use crate::ray::sampling::Samples;
use crate::ray::volume;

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

/// One ray's outputs inside a pass's buffers (gradient slices empty without supervision).
struct RayOut<'a> {
    rgb: &'a mut [f32; 3],
    depth: &'a mut f32,
    acc: &'a mut f32,
    weights: &'a mut [f32],
    grad_sigma: &'a mut [f32],
    grad_rgb: &'a mut [f32],
    loss: &'a mut f64,
}

/// Composites ray `r` of a pass from its raw outputs; with `sup`, also its loss and
/// dL/d(raw outputs) through the method's activations and compositing.
#[allow(clippy::too_many_arguments)]
fn composite_ray(
    r: usize,
    batch: &RayBatch,
    samples: &Samples,
    raw_sigma: &[f32],
    raw_rgb: &[f32],
    method: &Method,
    background: Option<f32>,
    sup: Option<&Supervision>,
    o: RayOut,
) {
    let evals = samples.evals_per_ray();
    let dir = batch.directions[r];
    let dir_norm = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]).sqrt();
    RAY_SCRATCH.with(|scratch| {
        let sc = &mut *scratch.borrow_mut();
        let sigma = zeroed(&mut sc.sigma, evals);
        let dsigma = zeroed(&mut sc.dsigma, evals);
        let col = zeroed(&mut sc.col, evals);
        let dcol = zeroed(&mut sc.dcol, evals);
        for k in 0..evals {
            let i = r * evals + k;
            (sigma[k], dsigma[k]) = method.density(raw_sigma[i]);
            for c in 0..3 {
                (col[k][c], dcol[k][c]) = method.colour(raw_rgb[3 * i + c]);
            }
        }
        let delta = zeroed(&mut sc.delta, evals);
        let mid = zeroed(&mut sc.mid, evals);
        volume::deltas_and_mids(samples.ray(r), samples.spacing, dir_norm, delta, mid);
        // Supervised, the transmittances are kept for the backward.
        let trans = zeroed(&mut sc.trans, if sup.is_some() { evals + 1 } else { 0 });
        let comp = if sup.is_some() {
            volume::composite_keeping(sigma, col, delta, mid, background, o.weights, trans)
        } else {
            volume::composite(sigma, col, delta, mid, background, o.weights)
        };
        *o.rgb = comp.rgb;
        *o.depth = comp.depth;
        *o.acc = comp.acc;
        let Some(sup) = sup else { return };
        let m = sup.lossmult[r];
        let norm = 3.0 * sup.lossmult_sum;
        let mut g = [0f32; 3];
        let mut l = 0f64;
        for c in 0..3 {
            let e = comp.rgb[c] - sup.target[r][c];
            l += (m * e * e) as f64;
            g[c] = sup.weight * 2.0 * m * e / norm;
        }
        *o.loss = l / norm as f64;
        let gsig = zeroed(&mut sc.gsig, evals);
        let gcol = zeroed(&mut sc.gcol, evals);
        let weights = &*o.weights;
        volume::composite_backward_from(
            sigma, col, delta, weights, trans, background, g, gsig, gcol,
        );
        for k in 0..evals {
            o.grad_sigma[k] = gsig[k] * dsigma[k];
            for c in 0..3 {
                o.grad_rgb[3 * k + c] = gcol[k][c] * dcol[k][c];
            }
        }
    })
}

/// One ray's working arrays, kept per thread: a pass composites thousands of rays, and
/// allocating its small vectors for each ray cost ~3 % of a render in malloc and free.
#[derive(Default)]
struct RayScratch {
    sigma: Vec<f32>,
    dsigma: Vec<f32>,
    col: Vec<[f32; 3]>,
    dcol: Vec<[f32; 3]>,
    delta: Vec<f32>,
    mid: Vec<f32>,
    trans: Vec<f32>,
    gsig: Vec<f32>,
    gcol: Vec<[f32; 3]>,
}

thread_local! {
    static RAY_SCRATCH: std::cell::RefCell<RayScratch> = std::cell::RefCell::default();
}

/// `v` as `len` zeros (its allocation reused).
fn zeroed<T: Copy + Default>(v: &mut Vec<T>, len: usize) -> &mut [T] {
    v.clear();
    v.resize(len, T::default());
    v
}

/// Composites every ray of a pass from raw network outputs; with `sup`, also the loss and
/// dL/d(raw outputs) through activations and compositing.
pub fn composite_pass(
    batch: &RayBatch,
    samples: &Samples,
    raw_sigma: &[f32],
    raw_rgb: &[f32],
    method: &Method,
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
    let ray = |r: usize, o: RayOut| {
        composite_ray(
            r, batch, samples, raw_sigma, raw_rgb, method, background, sup, o,
        )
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
            .for_each(|(r, ((((((rgb, depth), acc), weights), gs), gc), loss))| {
                let o = RayOut {
                    rgb,
                    depth,
                    acc,
                    weights,
                    grad_sigma: gs,
                    grad_rgb: gc,
                    loss,
                };
                ray(r, o)
            });
    } else {
        out.rgb
            .par_iter_mut()
            .zip(out.depth.par_iter_mut())
            .zip(out.acc.par_iter_mut())
            .zip(out.weights.par_chunks_mut(evals))
            .zip(ray_loss.par_iter_mut())
            .enumerate()
            .for_each(|(r, ((((rgb, depth), acc), weights), loss))| {
                let o = RayOut {
                    rgb,
                    depth,
                    acc,
                    weights,
                    grad_sigma: &mut [],
                    grad_rgb: &mut [],
                    loss,
                };
                ray(r, o)
            });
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
    method: &Method,
    background: Option<f32>,
    batch: &RayBatch,
) -> (PassOutput, PassOutput, Samples, Samples) {
    let tightened;
    let batch = match &nets.occupancy {
        Some(grid) => {
            let mut b = batch.clone();
            grid.tighten(&mut b);
            tightened = b;
            &tightened
        }
        None => batch,
    };
    let forward =
        |net: &dyn Field, samples: &Samples| net.forward(SampleGeometry::new(batch, samples));
    let coarse = method.coarse_samples(batch, None);
    let (s, c) = forward(nets.coarse.as_ref(), &coarse);
    let cpass = composite_pass(batch, &coarse, &s, &c, method, background, None).out;
    let fine = method.fine_samples(batch, &coarse, &cpass.weights, None);
    let (s, c) = forward(nets.fine(), &fine);
    let fpass = composite_pass(batch, &fine, &s, &c, method, background, None).out;
    (cpass, fpass, coarse, fine)
}
