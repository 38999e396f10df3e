//! The radiance-field MLP (NeRF's architecture): parameters as dfdx tensors, the whole
//! network as one fully fused operation on dfdx's tape ([`crate::field::fused`]).
//!
//! `IN` position features → `depth` ReLU layers of width `W`, with the position features
//! fed again into layer `skip` (NeRF: after the 5th of 8) → density head (W → 1) and a
//! linear feature layer (W → W) → concatenated with the 27 view-direction features →
//! ReLU layer of width `H` → RGB head (H → 3). Outputs are raw (pre-activation); the
//! activations live in [`crate::field::activations`].
//!
//! Concatenations are written as sums of two products, `[h, x]·Wᵀ = h·W_hᵀ + x·W_xᵀ`, in
//! one accumulation (no concatenated activations). Both halves are initialised as one
//! layer of fan-in `W + IN` (and fan-out `W`) would be, by PyTorch's default or by Glorot
//! ([`crate::config::Init`]).
//!
//! dfdx owns the parameters (tensors, their ids, the [`Gradients`] they receive) and the
//! tape: [`Mlp::forward_traced`] records the fused network as one backward operation, the
//! raw outputs are ordinary dfdx tensors ([`Act`]: with the read access to their elements
//! that dfdx 0.13 lacks), so any dfdx operation may consume the outputs; in training the
//! upstream gradient enters as the outputs' gradient, by one op on the same tape.
//!
//! Widths are run-time values: one compiled network for every width (the const-generic
//! network it replaced compiled 16 of them), any position-feature width, hidden widths
//! that are multiples of [`crate::config::WIDTH_MULTIPLE`].

use crate::config::{Init, MAX_WIDTH, WIDTH_MULTIPLE};
use crate::cpu::{self, COLUMN_MULTIPLE};
pub use crate::field::fused::ViewDirs;
use crate::field::fused::{self, FillRows, Inputs, PartGrads, Weights};
use crate::field::{Param, Upstream};
use anyhow::{bail, Result};
use dfdx::prelude::*;
use dfdx::tensor::Storage;
use rand::{Rng, SeedableRng};
use std::sync::{Arc, OnceLock};

pub use crate::field::encoding::DIR_FEATURES;

// The kernel's products have a multiple of COLUMN_MULTIPLE columns: W and the view
// layer's W/2.
const _: () = assert!((WIDTH_MULTIPLE / 2).is_multiple_of(COLUMN_MULTIPLE));

/// This thread's CPU device, with dfdx's tensor cache on (without it every intermediate
/// is a fresh zeroed buffer and page faults dominate the step:
/// docs/dfdx.md, "The tensor cache").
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

/// Returns this thread's cached buffers (dfdx's tensor cache and the fused network's
/// activation buffers) to the allocator. Both keep freed buffers for reuse by one of the
/// same size, which is what a training loop wants (fixed shapes) but lets memory grow when
/// shapes keep changing (rendering many image sizes, sweeping sample counts): call this
/// between such phases.
pub fn release_cached_buffers() {
    device().empty_cache();
    fused::release_pooled_buffers();
}

impl<S: Shape> Param for Tensor<S, f32, Cpu> {
    fn len(&self) -> usize {
        self.shape().num_elements()
    }
    fn read(&self) -> Vec<f32> {
        let mut v = vec![0.0; self.len()];
        self.copy_into(&mut v);
        v
    }
    fn write(&mut self, values: &[f32]) {
        self.copy_from(values);
    }
}

/// A parameter on dfdx's tape: its gradient is looked up in dfdx's [`Gradients`].
trait TapedParam: Param {
    /// Adds this parameter's gradient in `grads` (none: zeros) to `acc`, in place.
    fn add_grad_into(&self, grads: &mut Gradients<f32, Cpu>, acc: &mut [f32]);
}

impl<S: Shape> TapedParam for Tensor<S, f32, Cpu> {
    fn add_grad_into(&self, grads: &mut Gradients<f32, Cpu>, acc: &mut [f32]) {
        // Parameters are dense row-major tensors: the gradient buffer is in element order.
        let g = grads.get_or_alloc_mut(self).expect("cpu allocation");
        assert_eq!(g.len(), acc.len(), "gradient buffer of another size");
        acc.iter_mut().zip(g.iter()).for_each(|(a, v)| *a += v);
    }
}

/// The raw outputs of a traced pass (density n×1, colour n×3), carrying the tape.
pub type TracedOutputs = (Act<1, OwnedTape<f32, Cpu>>, Act<3, OwnedTape<f32, Cpu>>);

type Rows<const C: usize, T = NoneTape> = Tensor<(usize, Const<C>), f32, Cpu, T>;

/// An n×C dfdx tensor (the raw outputs, the upstream gradients) together with read access
/// to its elements.
///
/// dfdx 0.13 gives no public read access to a tensor's buffer except by copying it
/// (`Tensorlike::data` is crate-private), so the buffer's address is kept from the moment
/// the Vec is handed to dfdx (`tensor_from_vec` adopts it without copying or moving the
/// heap buffer). Nothing writes a tensor's buffer while it is shared, and the reader holds
/// the tensor, so the buffer is alive and unchanged while read.
pub struct Act<const C: usize, T = NoneTape> {
    tensor: Rows<C, T>,
    values: *const f32,
}

impl<const C: usize> Act<C> {
    /// Activations holding `values` (n rows of C), copied into a buffer from the device's
    /// tensor cache.
    pub fn from_host(dev: &Cpu, values: &[f32]) -> Self {
        assert_eq!(
            values.len() % C,
            0,
            "{} values are not rows of {C}",
            values.len()
        );
        let mut buffer = take_buffer(dev, values.len());
        buffer.copy_from_slice(values);
        let values = buffer.as_ptr();
        let rows = buffer.len() / C;
        let tensor = dev.tensor_from_vec(buffer, (rows, Const::<C>));
        Self { tensor, values }
    }

    /// The same activations carrying `tape` (the fused network records its backward on a
    /// tape of its own).
    pub fn put_tape<T>(self, tape: T) -> Act<C, T> {
        Act {
            tensor: self.tensor.put_tape(tape),
            values: self.values,
        }
    }
}

impl<const C: usize, T> Act<C, T> {
    pub fn rows(&self) -> usize {
        self.tensor.shape().0
    }

    /// The elements, row-major.
    pub fn values(&self) -> &[f32] {
        // SAFETY: `values` is the start of `tensor`'s buffer of rows × C floats (see the
        // type's comment); `self` holds the tensor, so the buffer lives while borrowed.
        unsafe { std::slice::from_raw_parts(self.values, self.rows() * C) }
    }

    /// The dfdx tensor (with its tape), for dfdx operations.
    pub fn into_tensor(self) -> Rows<C, T> {
        self.tensor
    }

    /// The tensor without its tape, sharing buffer and id: for looking up this
    /// activation's gradient in [`Gradients`].
    pub fn untaped(&self) -> Rows<C> {
        self.tensor.retaped::<NoneTape>()
    }
}

/// A buffer of `len` floats drawn from the device's tensor cache.
///
/// The buffer is handed to dfdx with `tensor_from_vec`, and when that tensor is freed its
/// buffer goes back into the cache; drawing these buffers from the same cache closes the
/// loop (otherwise every pass would allocate fresh, page-faulting buffers and the cache
/// would grow by one buffer per input per pass). The cache's zero-fill is one memset.
fn take_buffer(dev: &Cpu, len: usize) -> Vec<f32> {
    let mut cached: <Cpu as Storage<f32>>::Vec = dev.try_alloc_len(len).expect("cpu allocation");
    let buffer = std::mem::take(&mut *cached);
    // The emptied wrapper would file a zero-length buffer into the cache when dropped
    // (an entry nothing ever takes out again, one per call); forgetting it leaks nothing
    // but one reference count of the device's cache, which lives as long as the device.
    std::mem::forget(cached);
    buffer
}

type Matrix = Tensor<(usize, usize), f32, Cpu>;
type Vector = Tensor<(usize,), f32, Cpu>;

/// One layer's parameters: `weight` is out×in (dfdx's `Linear` layout).
#[derive(Clone)]
struct Layer {
    weight: Matrix,
    bias: Option<Vector>,
}

impl Layer {
    /// A layer of `outs`×`ins` weights, drawn for a layer of fan-in `fan.0` and fan-out
    /// `fan.1` (a split half gets the whole layer's fans):
    /// - PyTorch's default Linear init (as nerf-pytorch): U(±1/√fan_in), weight then bias;
    /// - Glorot-uniform (as google/mipnerf): weights U(±√(6/(fan_in + fan_out))), biases
    ///   zero (nothing drawn for them).
    fn new(
        outs: usize,
        ins: usize,
        fan: (usize, usize),
        init: Init,
        bias: bool,
        rng: &mut rand_pcg::Pcg64,
    ) -> Self {
        let dev = param_device();
        let (fan_in, fan_out) = fan;
        let bound = match init {
            Init::PyTorch => 1.0 / (fan_in as f32).sqrt(),
            Init::Glorot => (6.0 / (fan_in + fan_out) as f32).sqrt(),
        };
        let mut fill =
            |len: usize| -> Vec<f32> { (0..len).map(|_| rng.gen_range(-bound..bound)).collect() };
        let mut weight: Matrix = dev.zeros_like(&(outs, ins));
        weight.copy_from(&fill(outs * ins));
        let bias = bias.then(|| {
            let mut b: Vector = dev.zeros_like(&(outs,));
            if init == Init::PyTorch {
                b.copy_from(&fill(outs));
            }
            b
        });
        Self { weight, bias }
    }

    fn weight(&self) -> Vec<f32> {
        self.weight.read()
    }

    /// The weight transposed (in×out): the B operand of the forward product x·Wᵀ.
    fn weight_t(&self) -> Vec<f32> {
        let (o, i) = *self.weight.shape();
        let w = self.weight();
        let mut t = vec![0f32; o * i];
        for r in 0..o {
            for c in 0..i {
                t[c * o + r] = w[r * i + c];
            }
        }
        t
    }

    /// [`Self::weight_t`] in the kernel's grouped layout (in rows of out columns).
    fn weight_t_grouped(&self) -> Vec<f32> {
        let (o, i) = *self.weight.shape();
        cpu::to_groups(&self.weight_t(), i, o)
    }

    /// [`Self::weight`] in the kernel's grouped layout (out rows of in columns).
    fn weight_grouped(&self) -> Vec<f32> {
        let (o, i) = *self.weight.shape();
        cpu::to_groups(&self.weight(), o, i)
    }

    fn bias(&self) -> Vec<f32> {
        self.bias.as_ref().map_or_else(Vec::new, |b| b.read())
    }
}

/// NeRF MLP with `inp` position features, hidden width `width`, view width `view`.
#[derive(Clone)]
pub struct Mlp {
    inp: usize,
    width: usize,
    view: usize,
    skip: usize,
    first: Layer,
    /// Layers 1..depth−1.
    trunk: Vec<Layer>,
    /// The position-feature half of layer `skip`.
    skip_input: Layer,
    sigma: Layer,
    feature: Layer,
    view_feature: Layer,
    /// The direction half of the view layer.
    view_dir: Layer,
    rgb: Layer,
    /// The host copies of the current weights, made on first use.
    weights: OnceLock<Arc<Weights>>,
}

impl Mlp {
    /// Builds the network with seeded initialisation (same seed → same weights; with
    /// PyTorch's init drawn in the order the const-generic network drew them: a
    /// checkpoint's seed means the same).
    pub fn new(
        inp: usize,
        width: usize,
        view: usize,
        depth: usize,
        skip: usize,
        init: Init,
        seed: u64,
    ) -> Self {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
        let (w, h) = (width, view);
        let mut layer = |outs: usize, ins: usize, fan_in: usize, bias: bool| {
            Layer::new(outs, ins, (fan_in, outs), init, bias, &mut rng)
        };
        let first = layer(w, inp, inp, true);
        let trunk = (1..depth)
            .map(|k| layer(w, w, if k == skip { w + inp } else { w }, true))
            .collect();
        let skip_input = layer(w, inp, w + inp, false);
        let sigma = layer(1, w, w, true);
        let feature = layer(w, w, w, true);
        let view_feature = layer(h, w, w + DIR_FEATURES, true);
        let view_dir = layer(h, DIR_FEATURES, w + DIR_FEATURES, false);
        let rgb = layer(3, h, h, true);
        Self {
            inp,
            width,
            view,
            skip,
            first,
            trunk,
            skip_input,
            sigma,
            feature,
            view_feature,
            view_dir,
            rgb,
            weights: OnceLock::new(),
        }
    }

    /// The weights the kernels read and this thread's instruction set, for one pass. The
    /// host copies are made once per version of the weights (shared by the copies made for
    /// other threads; `params_mut` drops them).
    fn pack(&self) -> fused::Packed {
        fused::Packed {
            isa: cpu::detected(),
            weights: self
                .weights
                .get_or_init(|| Arc::new(self.host_weights()))
                .clone(),
        }
    }

    fn host_weights(&self) -> Weights {
        Weights {
            inp: self.inp,
            w: self.width,
            h: self.view,
            skip: self.skip,
            first_t: self.first.weight_t_grouped(),
            first_b: self.first.bias(),
            trunk_t: self.trunk.iter().map(Layer::weight_t_grouped).collect(),
            trunk_w: self.trunk.iter().map(Layer::weight_grouped).collect(),
            trunk_b: self.trunk.iter().map(Layer::bias).collect(),
            skip_t: self.skip_input.weight_t_grouped(),
            sigma_w: self.sigma.weight(),
            sigma_b: self.sigma.bias(),
            feat_t: self.feature.weight_t_grouped(),
            feat_w: self.feature.weight_grouped(),
            feat_b: self.feature.bias(),
            view_t: self.view_feature.weight_t_grouped(),
            view_w: self.view_feature.weight_grouped(),
            view_b: self.view_feature.bias(),
            dir_t: self.view_dir.weight_t_grouped(),
            rgb_w: self.rgb.weight(),
            rgb_b: self.rgb.bias(),
        }
    }

    /// The parameter tensors, for addressing [`Gradients`].
    fn param_tensors(&self) -> ParamTensors {
        let both = |l: &Layer| (l.weight.clone(), l.bias.clone().expect("a biased layer"));
        ParamTensors {
            first: both(&self.first),
            trunk: self.trunk.iter().map(both).collect(),
            skip: self.skip_input.weight.clone(),
            sigma: both(&self.sigma),
            feature: both(&self.feature),
            view: both(&self.view_feature),
            dir: self.view_dir.weight.clone(),
            rgb: both(&self.rgb),
        }
    }

    /// The fused forward of all n rows with a tape: the raw outputs as dfdx tensors, the
    /// whole network's backward recorded on `tape` as one operation (it writes every
    /// parameter's gradient into dfdx's [`Gradients`], reading the outputs' gradients).
    pub fn forward_traced(
        &self,
        x: Vec<f32>,
        d: ViewDirs,
        n: usize,
        mut tape: OwnedTape<f32, Cpu>,
    ) -> TracedOutputs {
        self.check_inputs(&x, &d, n);
        let p = self.pack();
        let mut acts = fused::forward_all(&p, &x, &d, n);
        let dev = device();
        let sigma = Act::<1>::from_host(&dev, &acts.sigma);
        let rgb = Act::<3>::from_host(&dev, &acts.rgb);
        let (sigma_id, rgb_id) = (sigma.untaped(), rgb.untaped());
        let params = self.param_tensors();
        tape.add_backward_op(move |grads| {
            let gs = take_grad(grads, &sigma_id)?;
            let gc = take_grad(grads, &rgb_id)?;
            let g = fused::backward_all(&p, &mut acts, &x, &d, &gs, &gc);
            fused::recycle(x);
            fused::recycle(d.rows);
            put_grad(grads, &sigma_id, gs)?;
            put_grad(grads, &rgb_id, gc)?;
            params.add_grads(&g, &p, grads)
        });
        (sigma.put_tape(tape), rgb.put_tape(OwnedTape::default()))
    }

    fn check_inputs(&self, x: &[f32], d: &ViewDirs, n: usize) {
        assert_eq!(x.len(), n * self.inp, "position features of another size");
        self.check_dirs(d, n);
    }

    fn check_dirs(&self, d: &ViewDirs, n: usize) {
        assert!(
            d.fits(n),
            "{} direction features repeated {}× do not serve {n} rows",
            d.rows.len(),
            d.repeat
        );
    }
}

/// The parameter tensors of a network (clones sharing their ids), in the layout of
/// [`PartGrads`].
struct ParamTensors {
    first: (Matrix, Vector),
    trunk: Vec<(Matrix, Vector)>,
    skip: Matrix,
    sigma: (Matrix, Vector),
    feature: (Matrix, Vector),
    view: (Matrix, Vector),
    dir: Matrix,
    rgb: (Matrix, Vector),
}

impl ParamTensors {
    /// Adds the fused backward's gradients into dfdx's buffers of the parameters (out×in;
    /// the hidden layers' gradients arrive transposed).
    fn add_grads(
        &self,
        g: &PartGrads,
        p: &Weights,
        grads: &mut Gradients<f32, Cpu>,
    ) -> Result<(), CpuError> {
        let (w, h) = (p.w, p.h);
        add_grad(grads, &self.first.0, &g.first_t, Some(w))?;
        add_grad(grads, &self.first.1, &g.first_b, None)?;
        for (k, (tw, tb)) in self.trunk.iter().enumerate() {
            add_grad(grads, tw, &g.trunk_t[k], Some(w))?;
            add_grad(grads, tb, &g.trunk_b[k], None)?;
        }
        add_grad(grads, &self.skip, &g.skip_t, Some(w))?;
        add_grad(grads, &self.sigma.0, &g.sigma_w, None)?;
        add_grad(grads, &self.sigma.1, &[g.sigma_b], None)?;
        add_grad(grads, &self.feature.0, &g.feat_t, Some(w))?;
        add_grad(grads, &self.feature.1, &g.feat_b, None)?;
        add_grad(grads, &self.view.0, &g.view_t, Some(h))?;
        add_grad(grads, &self.view.1, &g.view_b, None)?;
        add_grad(grads, &self.dir, &g.dir_t, Some(h))?;
        add_grad(grads, &self.rgb.0, &g.rgb_w, None)?;
        add_grad(grads, &self.rgb.1, &g.rgb_b, None)
    }
}

/// Adds `g` to `t`'s gradient buffer; with `Some(outs)`, `g` is the transpose (in×outs).
fn add_grad<S: Shape>(
    grads: &mut Gradients<f32, Cpu>,
    t: &Tensor<S, f32, Cpu>,
    g: &[f32],
    transposed: Option<usize>,
) -> Result<(), CpuError> {
    let buf = grads.get_or_alloc_mut(t)?;
    assert_eq!(buf.len(), g.len(), "gradient of another size");
    match transposed {
        None => buf.iter_mut().zip(g).for_each(|(a, v)| *a += v),
        Some(outs) => {
            let ins = g.len() / outs;
            for o in 0..outs {
                for i in 0..ins {
                    buf[o * ins + i] += g[i * outs + o];
                }
            }
        }
    }
    Ok(())
}

/// `t`'s gradient buffer, moved out of `grads` (allocated, zeroed, if it had none).
fn take_grad<S: Shape>(
    grads: &mut Gradients<f32, Cpu>,
    t: &Tensor<S, f32, Cpu>,
) -> Result<Vec<f32>, CpuError> {
    Ok(std::mem::take(&mut **grads.get_or_alloc_mut(t)?))
}

/// Puts a buffer taken by [`take_grad`] back.
fn put_grad<S: Shape>(
    grads: &mut Gradients<f32, Cpu>,
    t: &Tensor<S, f32, Cpu>,
    buffer: Vec<f32>,
) -> Result<(), CpuError> {
    **grads.get_or_alloc_mut(t)? = buffer;
    Ok(())
}

macro_rules! visit_layer {
    ($out:ident, $name:expr, $l:expr) => {
        $out.push((
            format!("{}.weight", $name),
            &mut $l.weight as &mut dyn TapedParam,
        ));
        if let Some(b) = $l.bias.as_mut() {
            $out.push((format!("{}.bias", $name), b as &mut dyn TapedParam));
        }
    };
}

/// The network on rows of position features: what [`crate::field::mlp_field::MlpField`]
/// runs, and what the tests check against finite differences.
impl Mlp {
    /// Position-feature width the network was built for.
    pub fn in_features(&self) -> usize {
        self.inp
    }
    /// A copy for another thread, sharing the host weights (made now if they were not).
    pub fn clone_shared(&self) -> Mlp {
        let _ = self.pack();
        self.clone()
    }
    pub fn width(&self) -> usize {
        self.width
    }
    pub fn depth(&self) -> usize {
        self.trunk.len() + 1
    }
    pub fn num_params(&self) -> usize {
        let (i, w, h) = (self.inp, self.width, self.view);
        let lin = |i: usize, o: usize| i * o + o;
        lin(i, w)
            + self.trunk.len() * lin(w, w)
            + i * w
            + lin(w, 1)
            + lin(w, w)
            + lin(w, h)
            + DIR_FEATURES * h
            + lin(h, 3)
    }

    /// Multiply-adds of one forward evaluation (the weights, biases excluded).
    pub fn macs_per_sample(&self) -> usize {
        let (i, w, h) = (self.inp, self.width, self.view);
        i * w + self.trunk.len() * w * w + i * w + w + w * w + w * h + DIR_FEATURES * h + h * 3
    }

    /// Floats a traced pass keeps per row for its backward (the layer outputs).
    pub fn kept_floats_per_row(&self) -> usize {
        fused::kept_floats_per_row(self.trunk.len() + 1, self.width, self.view)
    }

    /// Parameters in a fixed order with stable names (`layer0.weight`, …).
    pub fn params_mut(&mut self) -> Vec<(String, &mut dyn Param)> {
        let params = self.taped_params_mut();
        params
            .into_iter()
            .map(|(name, p)| (name, p as &mut dyn Param))
            .collect()
    }

    fn taped_params_mut(&mut self) -> Vec<(String, &mut dyn TapedParam)> {
        // The weights may change through these references: the host copies are stale.
        self.weights = OnceLock::new();
        let mut out: Vec<(String, &mut dyn TapedParam)> = Vec::new();
        visit_layer!(out, "layer0", self.first);
        for (k, l) in self.trunk.iter_mut().enumerate() {
            visit_layer!(out, format!("layer{}", k + 1), l);
        }
        visit_layer!(out, "skip_input", self.skip_input);
        visit_layer!(out, "sigma", self.sigma);
        visit_layer!(out, "feature", self.feature);
        visit_layer!(out, "view", self.view_feature);
        visit_layer!(out, "view_dir", self.view_dir);
        visit_layer!(out, "rgb", self.rgb);
        out
    }

    /// Forward without a tape: raw density (n) and raw colour (n×3) for n rows. `x` is
    /// n×in_features, row-major; `d` the view-direction rows ([`ViewDirs`]).
    pub fn forward(&self, x: Vec<f32>, d: ViewDirs, n: usize) -> (Vec<f32>, Vec<f32>) {
        self.check_inputs(&x, &d, n);
        let out = fused::forward_only(&self.pack(), Inputs::Rows(&x), &d, n);
        fused::recycle(x);
        fused::recycle(d.rows);
        out
    }

    /// [`Mlp::forward`] with the position features written by `fill` one block of rows at
    /// a time, just before the block runs (rows of in_features; the same outputs).
    pub fn forward_blocks(&self, fill: &FillRows, d: ViewDirs, n: usize) -> (Vec<f32>, Vec<f32>) {
        self.check_dirs(&d, n);
        let out = fused::forward_only(&self.pack(), Inputs::Blocks(fill), &d, n);
        fused::recycle(d.rows);
        out
    }

    /// Forward with a tape, then backward. `upstream` receives the raw outputs and returns
    /// dL/d(raw density) and dL/d(raw colour); the parameter gradients are *added* to
    /// `grad_acc` (one buffer per parameter, in `params_mut` order). Returns the seconds
    /// spent in the forward and in the backward pass (excluding `upstream`).
    pub fn forward_backward(
        &mut self,
        x: Vec<f32>,
        d: ViewDirs,
        n: usize,
        upstream: &mut Upstream,
        grad_acc: &mut [Vec<f32>],
    ) -> (f64, f64) {
        let t0 = std::time::Instant::now();
        let dev = device();
        let (s, c) = self.forward_traced(x, d, n, OwnedTape::default());
        let forward = t0.elapsed().as_secs_f64();
        let (mut gs, mut gc) = upstream(s.values(), c.values());
        let t1 = std::time::Instant::now();
        // Injects the host-computed upstream gradient g as the outputs' gradient, by one op
        // on the tape (run first by the backward of a zero loss) that the fused network's
        // op then reads: the gradient of the surrogate Σ raw·g, without dfdx's element-wise
        // passes over every output. dfdx formed it as 0 + 1·g, so `+ 0.0` (which makes −0
        // +0) keeps its bits.
        for v in gs.iter_mut().chain(gc.iter_mut()) {
            *v += 0.0;
        }
        let (sigma, mut tape) = s.into_tensor().split_tape();
        let rgb = c.untaped();
        tape.add_backward_op(move |grads| {
            put_grad(grads, &sigma, gs)?;
            put_grad(grads, &rgb, gc)
        });
        let loss: Tensor<Rank0, f32, Cpu, _> = dev.zeros().put_tape(tape);
        let mut grads = loss.backward();
        // The parameters are only read here: their host copies stay valid for the next
        // pass (a shard's micro-batches, Mip-NeRF's fine pass), which would otherwise pack
        // the weights again (~0.1 ms for the `cpu` network, ~3 ms for the paper's).
        let packed = std::mem::take(&mut self.weights);
        for ((_, p), acc) in self.taped_params_mut().into_iter().zip(grad_acc.iter_mut()) {
            p.add_grad_into(&mut grads, acc);
        }
        self.weights = packed;
        (forward, t1.elapsed().as_secs_f64())
    }
}

/// Builds an MLP for `in_features` position features and hidden width `width` (view
/// width `width / 2`), with PyTorch's default init: see [`build_mlp_with`].
pub fn build_mlp(
    in_features: usize,
    width: usize,
    depth: usize,
    skip: usize,
    seed: u64,
) -> Result<Mlp> {
    build_mlp_with(in_features, width, depth, skip, Init::PyTorch, seed)
}

/// Builds an MLP for `in_features` position features and hidden width `width` (view
/// width `width / 2`), initialised by `init`: any position-feature width, a hidden width
/// that is a multiple of [`WIDTH_MULTIPLE`] up to [`MAX_WIDTH`] (what the fused kernel's
/// products take).
pub fn build_mlp_with(
    in_features: usize,
    width: usize,
    depth: usize,
    skip: usize,
    init: Init,
    seed: u64,
) -> Result<Mlp> {
    if in_features == 0 {
        bail!("a network needs at least one position feature");
    }
    if width == 0 || !width.is_multiple_of(WIDTH_MULTIPLE) || width > MAX_WIDTH {
        bail!(
            "no network of width {width}: widths are multiples of {WIDTH_MULTIPLE} up to \
             {MAX_WIDTH}"
        );
    }
    if depth == 0 {
        bail!("a network needs at least one layer");
    }
    Ok(Mlp::new(
        in_features,
        width,
        width / 2,
        depth,
        skip,
        init,
        seed,
    ))
}
