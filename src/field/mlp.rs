//! The radiance-field MLP (NeRF's architecture), built on dfdx.
//!
//! `IN` position features → `depth` ReLU layers of width `W`, with the position features
//! fed again into layer `skip` (NeRF: after the 5th of 8) → density head (W → 1) and a
//! linear feature layer (W → W) → concatenated with the 27 view-direction features →
//! ReLU layer of width `H` → RGB head (H → 3). Outputs are raw (pre-activation); the
//! activations live in [`crate::field::activations`].
//!
//! Concatenations are written as sums of two products, `[h, x]·Wᵀ = h·W_hᵀ + x·W_xᵀ`,
//! which is the same layer without materialising the concatenated activations (dfdx's
//! concat is a single-threaded copy; widths are types, and `W + IN` is not expressible
//! on stable Rust). Both halves are initialised as one layer of fan-in `W + IN` would be.
//!
//! dfdx layer widths are types, so one `Mlp<IN, W, H>` is compiled per supported
//! (input width, hidden width) pair and used through the object-safe [`Field`] trait.

use crate::field::dense::{
    dense, dense2, Act,
    Activation::{Identity, Relu},
};
use anyhow::{bail, Result};
use dfdx::nn::modules::{Linear, UnbiasedLinear};
use dfdx::prelude::*;
use rand::{Rng, SeedableRng};

/// View-direction features: PE with 4 bands and identity.
pub const DIR_FEATURES: usize = 27;

/// This thread's CPU device, with dfdx's tensor cache on (without it every intermediate
/// is a fresh zeroed buffer and page faults dominate the step: NOTES-dfdx).
///
/// One device per thread, not per process: dfdx 0.13's cache checks for a free buffer
/// under a read lock and pops it under a separate write lock (`TensorCache::try_pop`),
/// so two threads allocating through one device can both see the last buffer and one
/// panics on `unwrap()` of an empty list. Networks are used from the thread that built
/// them.
pub fn device() -> Cpu {
    thread_local! {
        static DEV: Cpu = {
            let dev = Cpu::seed_from_u64(0);
            dev.enable_cache();
            dev
        };
    }
    DEV.with(|d| d.clone())
}

/// The device parameters live on: shared by every thread, with the cache off (so that
/// gradient buffers allocated for the weights from several threads at once are plain
/// allocations; parameters are small, so nothing is lost).
pub fn param_device() -> Cpu {
    static DEV: std::sync::OnceLock<Cpu> = std::sync::OnceLock::new();
    DEV.get_or_init(|| Cpu::seed_from_u64(0)).clone()
}

/// Returns this thread's cached tensor buffers to the allocator. dfdx's cache keeps every
/// freed buffer for reuse by a tensor of the same size, which is what a training loop
/// wants (fixed shapes) but lets memory grow without bound when shapes keep changing
/// (rendering many image sizes, sweeping sample counts): call this between such phases.
pub fn release_cached_buffers() {
    device().empty_cache();
}

/// Rows per forward pass when rendering: larger batches gain nothing in the matrix
/// products (the dense layers work in cache-sized row blocks anyway), but each activation
/// is rows × width × 4 bytes (an 8192-ray chunk of the paper preset split in two would
/// make 0.8 GB activations).
pub const FORWARD_BLOCK: usize = 8192;

/// A parameter tensor seen as a flat f32 buffer, whatever its shape.
pub trait Param {
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    fn read(&self) -> Vec<f32>;
    fn write(&mut self, values: &[f32]);
    /// Adds this parameter's gradient in `grads` (none: zeros) to `acc`, in place.
    fn add_grad_into(&self, grads: &mut Gradients<f32, Cpu>, acc: &mut [f32]);
}

impl<S: Shape> Param for Tensor<S, f32, Cpu> {
    fn len(&self) -> usize {
        self.shape().num_elements()
    }
    fn read(&self) -> Vec<f32> {
        self.as_vec()
    }
    fn write(&mut self, values: &[f32]) {
        self.copy_from(values);
    }
    fn add_grad_into(&self, grads: &mut Gradients<f32, Cpu>, acc: &mut [f32]) {
        // Parameters are dense row-major tensors: the gradient buffer is in element order.
        let g = grads.get_or_alloc_mut(self).expect("cpu allocation");
        assert_eq!(g.len(), acc.len(), "gradient buffer of another size");
        acc.iter_mut().zip(g.iter()).for_each(|(a, v)| *a += v);
    }
}

/// The upstream gradient of a pass: given the raw density (n) and raw colour (n×3), the
/// loss's gradients with respect to them.
pub type Upstream<'a> = dyn FnMut(&[f32], &[f32]) -> (Vec<f32>, Vec<f32>) + 'a;

/// The object-safe interface of an MLP of any compiled width.
pub trait Field: Send {
    /// Position-feature width the network was built for.
    fn in_features(&self) -> usize;
    /// A copy of the network (for a shard running on another thread).
    fn clone_box(&self) -> Box<dyn Field>;
    fn width(&self) -> usize;
    fn depth(&self) -> usize;
    fn num_params(&self) -> usize;
    /// Multiply-adds of one forward evaluation (the weights, biases excluded).
    fn macs_per_sample(&self) -> usize;
    /// Parameters in a fixed order with stable names (`layer0.weight`, …).
    fn params_mut(&mut self) -> Vec<(String, &mut dyn Param)>;
    /// Forward without a tape: raw density (n) and raw colour (n×3) for n samples.
    /// `x` is n×in_features, `d` is n×27, both row-major.
    fn forward(&self, x: Vec<f32>, d: Vec<f32>, n: usize) -> (Vec<f32>, Vec<f32>);
    /// Forward with a tape, then backward. `upstream` receives the raw outputs and returns
    /// dL/d(raw density) and dL/d(raw colour); the parameter gradients are *added* to
    /// `grad_acc` (one buffer per parameter, in `params_mut` order). Returns the seconds
    /// spent in the forward and in the backward pass (excluding `upstream`).
    fn forward_backward(
        &mut self,
        x: Vec<f32>,
        d: Vec<f32>,
        n: usize,
        upstream: &mut Upstream,
        grad_acc: &mut [Vec<f32>],
    ) -> (f64, f64);
}

/// NeRF MLP with `IN` position features, hidden width `W`, view width `H`.
#[derive(Clone)]
pub struct Mlp<const IN: usize, const W: usize, const H: usize> {
    first: Linear<IN, W, f32, Cpu>,
    /// Layers 1..depth−1.
    trunk: Vec<Linear<W, W, f32, Cpu>>,
    /// The position-feature half of layer `skip`.
    skip_input: UnbiasedLinear<IN, W, f32, Cpu>,
    skip: usize,
    sigma: Linear<W, 1, f32, Cpu>,
    feature: Linear<W, W, f32, Cpu>,
    view_feature: Linear<W, H, f32, Cpu>,
    /// The direction half of the view layer.
    view_dir: UnbiasedLinear<DIR_FEATURES, H, f32, Cpu>,
    rgb: Linear<H, 3, f32, Cpu>,
}

fn uniform_fill<S: Shape>(t: &mut Tensor<S, f32, Cpu>, bound: f32, rng: &mut rand_pcg::Pcg64) {
    let v: Vec<f32> = (0..t.shape().num_elements())
        .map(|_| rng.gen_range(-bound..bound))
        .collect();
    t.copy_from(&v);
}

fn linear<const I: usize, const O: usize>(
    dev: &Cpu,
    fan_in: usize,
    rng: &mut rand_pcg::Pcg64,
) -> Linear<I, O, f32, Cpu> {
    // PyTorch's default Linear init (as nerf-pytorch): U(±1/√fan_in) for weight and bias.
    let bound = 1.0 / (fan_in as f32).sqrt();
    let mut l = Linear {
        weight: dev.zeros(),
        bias: dev.zeros(),
    };
    uniform_fill(&mut l.weight, bound, rng);
    uniform_fill(&mut l.bias, bound, rng);
    l
}

fn unbiased<const I: usize, const O: usize>(
    dev: &Cpu,
    fan_in: usize,
    rng: &mut rand_pcg::Pcg64,
) -> UnbiasedLinear<I, O, f32, Cpu> {
    let bound = 1.0 / (fan_in as f32).sqrt();
    let mut l = UnbiasedLinear {
        weight: dev.zeros(),
    };
    uniform_fill(&mut l.weight, bound, rng);
    l
}

impl<const IN: usize, const W: usize, const H: usize> Mlp<IN, W, H> {
    /// Builds the network with seeded initialisation (same seed → same weights).
    pub fn new(depth: usize, skip: usize, seed: u64) -> Self {
        let dev = param_device();
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
        let first = linear::<IN, W>(&dev, IN, &mut rng);
        let trunk = (1..depth)
            .map(|k| linear::<W, W>(&dev, if k == skip { W + IN } else { W }, &mut rng))
            .collect();
        let skip_input = unbiased::<IN, W>(&dev, W + IN, &mut rng);
        let sigma = linear::<W, 1>(&dev, W, &mut rng);
        let feature = linear::<W, W>(&dev, W, &mut rng);
        let view_feature = linear::<W, H>(&dev, W + DIR_FEATURES, &mut rng);
        let view_dir = unbiased::<DIR_FEATURES, H>(&dev, W + DIR_FEATURES, &mut rng);
        let rgb = linear::<H, 3>(&dev, H, &mut rng);
        Self {
            first,
            trunk,
            skip_input,
            skip,
            sigma,
            feature,
            view_feature,
            view_dir,
            rgb,
        }
    }

    /// The forward pass for any tape type (none for rendering, owned for training), every
    /// layer one fused dense operation on dfdx's tape ([`crate::field::dense`]).
    fn run<T>(&self, x: Act<IN, T>, d: &Act<DIR_FEATURES>) -> (Act<1, T>, Act<3, T>)
    where
        T: Tape<f32, Cpu> + Merge<T> + 'static,
    {
        let x_for_skip = x.branch();
        // No gradient for the network's inputs.
        let mut h = dense(x, &self.first.weight, &self.first.bias, Relu, false);
        for (k, layer) in self.trunk.iter().enumerate() {
            h = if k + 1 == self.skip {
                dense2(
                    h,
                    &layer.weight,
                    &x_for_skip,
                    &self.skip_input.weight,
                    &layer.bias,
                    Relu,
                )
            } else {
                dense(h, &layer.weight, &layer.bias, Relu, true)
            };
        }
        let sigma = dense(
            h.branch(),
            &self.sigma.weight,
            &self.sigma.bias,
            Identity,
            true,
        );
        let feat = dense(h, &self.feature.weight, &self.feature.bias, Identity, true);
        let v = dense2(
            feat,
            &self.view_feature.weight,
            d,
            &self.view_dir.weight,
            &self.view_feature.bias,
            Relu,
        );
        let rgb = dense(v, &self.rgb.weight, &self.rgb.bias, Identity, true);
        (sigma, rgb)
    }
}

macro_rules! visit_linear {
    ($out:ident, $name:expr, $l:expr) => {
        $out.push((
            format!("{}.weight", $name),
            &mut $l.weight as &mut dyn Param,
        ));
        $out.push((format!("{}.bias", $name), &mut $l.bias as &mut dyn Param));
    };
}

impl<const IN: usize, const W: usize, const H: usize> Field for Mlp<IN, W, H> {
    fn in_features(&self) -> usize {
        IN
    }
    fn clone_box(&self) -> Box<dyn Field> {
        Box::new(self.clone())
    }
    fn width(&self) -> usize {
        W
    }
    fn depth(&self) -> usize {
        self.trunk.len() + 1
    }
    fn num_params(&self) -> usize {
        let lin = |i: usize, o: usize| i * o + o;
        lin(IN, W)
            + self.trunk.len() * lin(W, W)
            + IN * W
            + lin(W, 1)
            + lin(W, W)
            + lin(W, H)
            + DIR_FEATURES * H
            + lin(H, 3)
    }

    fn macs_per_sample(&self) -> usize {
        IN * W + self.trunk.len() * W * W + IN * W + W + W * W + W * H + DIR_FEATURES * H + H * 3
    }

    fn params_mut(&mut self) -> Vec<(String, &mut dyn Param)> {
        let mut out: Vec<(String, &mut dyn Param)> = Vec::new();
        visit_linear!(out, "layer0", self.first);
        for (k, l) in self.trunk.iter_mut().enumerate() {
            visit_linear!(out, format!("layer{}", k + 1), l);
        }
        out.push((
            "skip_input.weight".into(),
            &mut self.skip_input.weight as &mut dyn Param,
        ));
        visit_linear!(out, "sigma", self.sigma);
        visit_linear!(out, "feature", self.feature);
        visit_linear!(out, "view", self.view_feature);
        out.push((
            "view_dir.weight".into(),
            &mut self.view_dir.weight as &mut dyn Param,
        ));
        visit_linear!(out, "rgb", self.rgb);
        out
    }

    fn forward(&self, x: Vec<f32>, d: Vec<f32>, n: usize) -> (Vec<f32>, Vec<f32>) {
        let dev = device();
        let (mut sigma, mut rgb) = (vec![0f32; n], vec![0f32; 3 * n]);
        let mut start = 0;
        while start < n {
            let end = (start + FORWARD_BLOCK).min(n);
            let xb = Act::<IN>::from_host(&dev, &x[start * IN..end * IN]);
            let db =
                Act::<DIR_FEATURES>::from_host(&dev, &d[start * DIR_FEATURES..end * DIR_FEATURES]);
            let (s, c) = self.run(xb, &db);
            sigma[start..end].copy_from_slice(s.values());
            rgb[3 * start..3 * end].copy_from_slice(c.values());
            start = end;
        }
        (sigma, rgb)
    }

    fn forward_backward(
        &mut self,
        x: Vec<f32>,
        d: Vec<f32>,
        n: usize,
        upstream: &mut Upstream,
        grad_acc: &mut [Vec<f32>],
    ) -> (f64, f64) {
        let t0 = std::time::Instant::now();
        let dev = device();
        debug_assert_eq!((x.len(), d.len()), (n * IN, n * DIR_FEATURES));
        let x = Act::<IN>::from_host(&dev, &x).traced();
        let d = Act::<DIR_FEATURES>::from_host(&dev, &d);
        let (s, c) = self.run(x, &d);
        let (sv, cv) = (s.values().to_vec(), c.values().to_vec());
        let (s, c) = (s.into_tensor(), c.into_tensor());
        let forward = t0.elapsed().as_secs_f64();
        let (gs, gc) = upstream(&sv, &cv);
        let t1 = std::time::Instant::now();
        // Injects the host-computed upstream gradient: d/dθ Σ raw·g = Σ g·d raw/dθ.
        let gs = Act::<1>::from_host(&dev, &gs).into_tensor();
        let gc = Act::<3>::from_host(&dev, &gc).into_tensor();
        let surrogate = (s * gs).sum::<Rank0, _>() + (c * gc).sum::<Rank0, _>();
        let mut grads = surrogate.backward();
        let params = self.params_mut();
        for ((_, p), acc) in params.into_iter().zip(grad_acc.iter_mut()) {
            p.add_grad_into(&mut grads, acc);
        }
        (forward, t1.elapsed().as_secs_f64())
    }
}

/// Position-feature widths the binaries are compiled for: nerf, scale_raw, scale_pe, mipnerf.
pub const SUPPORTED_IN: &[usize] = &[63, 64, 71, 96];

macro_rules! dispatch {
    ($in_f:expr, $w:expr, $depth:expr, $skip:expr, $seed:expr; $( ($i:literal, $wd:literal, $h:literal) ),* ) => {
        match ($in_f, $w) {
            $( ($i, $wd) => Ok(Box::new(Mlp::<$i, $wd, $h>::new($depth, $skip, $seed)) as Box<dyn Field>), )*
            _ => bail!(
                "no network compiled for {} position features and width {}: supported position widths {:?}, widths {:?}",
                $in_f, $w, SUPPORTED_IN, crate::config::SUPPORTED_WIDTHS
            ),
        }
    };
}

/// Builds an MLP for `in_features` position features and hidden width `width`
/// (view width `width / 2`).
pub fn build_field(
    in_features: usize,
    width: usize,
    depth: usize,
    skip: usize,
    seed: u64,
) -> Result<Box<dyn Field>> {
    dispatch!(in_features, width, depth, skip, seed;
        (63, 32, 16), (63, 64, 32), (63, 128, 64), (63, 256, 128),
        (64, 32, 16), (64, 64, 32), (64, 128, 64), (64, 256, 128),
        (71, 32, 16), (71, 64, 32), (71, 128, 64), (71, 256, 128),
        (96, 32, 16), (96, 64, 32), (96, 128, 64), (96, 256, 128)
    )
}
