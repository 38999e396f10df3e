//! Adam with state we own (dfdx's `Adam` keeps its moments private, so it could not be
//! checkpointed, and exact resume needs them), and the learning-rate schedule.

use crate::field::Param;

/// Adam (Kingma & Ba) with PyTorch's bias correction. β = (0.9, 0.999), ε = 1e-8 as in
/// nerf-pytorch and Mip-NeRF (docs/methods.md, "Training").
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    /// Number of updates applied so far.
    pub step: u64,
    /// First and second moments, one buffer per parameter.
    pub m: Vec<Vec<f32>>,
    pub v: Vec<Vec<f32>>,
}

impl Adam {
    pub fn new(sizes: &[usize]) -> Self {
        Self {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            step: 0,
            m: sizes.iter().map(|&n| vec![0.0; n]).collect(),
            v: sizes.iter().map(|&n| vec![0.0; n]).collect(),
        }
    }

    /// Applies one update with learning rate `lr` to `params` given their gradients.
    pub fn update(&mut self, params: Vec<(String, &mut dyn Param)>, grads: &[Vec<f32>], lr: f32) {
        self.step += 1;
        let t = self.step as i32;
        let bc1 = 1.0 - self.beta1.powi(t);
        let bc2 = 1.0 - self.beta2.powi(t);
        let (b1, b2, eps) = (self.beta1, self.beta2, self.eps);
        for (k, (_, p)) in params.into_iter().enumerate() {
            let (m, v, g) = (&mut self.m[k], &mut self.v[k], &grads[k]);
            let mut step = |w: &mut [f32]| {
                assert!(
                    m.len() == w.len() && v.len() == w.len() && g.len() == w.len(),
                    "Adam: state of another size"
                );
                // Zipped (no index bounds checks), so the loop vectorises: division and
                // square root are correctly rounded in vector lanes too, so the bits are
                // the same.
                let state = m.iter_mut().zip(v.iter_mut()).zip(g);
                for (wi, ((mi, vi), &gi)) in w.iter_mut().zip(state) {
                    *mi = b1 * *mi + (1.0 - b1) * gi;
                    *vi = b2 * *vi + (1.0 - b2) * gi * gi;
                    let mh = *mi / bc1;
                    let vh = *vi / bc2;
                    *wi -= lr * mh / (vh.sqrt() + eps);
                }
            };
            match p.as_mut_slice() {
                Some(w) => step(w),
                None => {
                    let mut w = p.read();
                    step(&mut w);
                    p.write(&w);
                }
            }
        }
    }
}

/// Log-linear decay from `lr_init` at iteration 0 to `lr_final` at `total` (NeRF's
/// `5e-4·0.1^(step/decay_steps)` with the end point set by the preset).
pub fn learning_rate(iteration: usize, total: usize, lr_init: f32, lr_final: f32) -> f32 {
    let frac = (iteration as f64 / total.max(1) as f64).clamp(0.0, 1.0);
    ((lr_init as f64).ln() * (1.0 - frac) + (lr_final as f64).ln() * frac).exp() as f32
}

/// Mip-NeRF's warm-up multiplier of the learning rate at `iteration`:
/// `mult + (1 − mult)·sin(π/2 · min(iteration / steps, 1))`; exactly 1 without a warm-up
/// (`steps` = 0) and from `steps` on.
pub fn warmup_multiplier(iteration: usize, steps: usize, mult: f32) -> f32 {
    if iteration >= steps {
        return 1.0;
    }
    let frac = iteration as f64 / steps as f64;
    let m = mult as f64;
    (m + (1.0 - m) * (0.5 * std::f64::consts::PI * frac).sin()) as f32
}
