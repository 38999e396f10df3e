//! A fused dense layer as one operation on dfdx's tape: `y = act(x·Wᵀ [+ x₂·W₂ᵀ] + b)`.
//!
//! Why not `Linear::forward(x).relu()`: in dfdx 0.13 that is four passes over the
//! activations besides the matrix product (the product's zero-filled output, the bias
//! broadcast-add through a generic strided index, a copy for the ReLU, and in backward
//! the ReLU derivative recomputed from the input plus a strided bias reduction), and they
//! cost a quarter of the paper step (README, "Speed"). Here, block by block of
//! [`BLOCK_ROWS`] rows (sized to stay in L2), the product writes its output directly and
//! bias and ReLU follow in one pass; the backward masks the upstream gradient in place by
//! the output's sign, reduces the bias gradient in the same pass, and runs the products
//! for the weight and input gradients on the block while it is still in cache. The
//! products are the `gemm` crate's, the kernels dfdx itself calls, with the same
//! parallelism choice; gradients land in dfdx's [`Gradients`] under the tensors' ids, so
//! the result is an ordinary dfdx tensor that any dfdx op can consume.
//!
//! The optional second input is how concatenations are written (the skip layer and the
//! view layer): `[h, x]·Wᵀ = h·W_hᵀ + x·W_xᵀ`. Its input gradient is never formed: in the
//! NeRF MLP the second input is always a network input (position or direction features).

use dfdx::prelude::*;
use dfdx::tensor::Storage;
use std::cell::Cell;
use std::rc::Rc;

/// The nonlinearity applied after the bias.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    Identity,
    Relu,
}

type Rows<const C: usize, T = NoneTape> = Tensor<(usize, Const<C>), f32, Cpu, T>;
type Weight<const O: usize, const I: usize> = Tensor<Rank2<O, I>, f32, Cpu>;

/// An n×C dfdx tensor of activations together with read access to its elements.
///
/// dfdx 0.13 gives no public read access to a tensor's buffer except by copying it
/// (`Tensorlike::data` is crate-private), so the buffer's address is kept from the moment
/// the Vec is handed to dfdx (`tensor_from_vec` adopts it without copying or moving the
/// heap buffer). Nothing writes a tensor's buffer while it is shared, and every reader
/// here holds a clone of the tensor, so the buffer is alive and unchanged while read.
pub struct Act<const C: usize, T = NoneTape> {
    tensor: Rows<C, T>,
    values: *const f32,
    /// Whether anything has written this activation's gradient yet (shared by every
    /// copy): the first dense layer to write it overwrites the freshly zeroed buffer
    /// instead of adding to it, which saves reading it back from memory.
    grad_written: Rc<Cell<bool>>,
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
        Self::adopt(dev, buffer)
    }

    fn adopt(dev: &Cpu, buffer: Vec<f32>) -> Self {
        let values = buffer.as_ptr();
        let rows = buffer.len() / C;
        let tensor = dev.tensor_from_vec(buffer, (rows, Const::<C>));
        Self {
            tensor,
            values,
            grad_written: Rc::default(),
        }
    }

    /// The same activations carrying `tape` (for an operation that records its backward on
    /// a tape of its own, as the fused network does).
    pub fn put_tape<T>(self, tape: T) -> Act<C, T> {
        Act {
            tensor: self.tensor.put_tape(tape),
            values: self.values,
            grad_written: self.grad_written,
        }
    }

    /// The same activations recording backward operations on a fresh tape (leaky: the
    /// gradients of every tensor are kept, as `leaky_traced`).
    pub fn traced(self) -> Act<C, OwnedTape<f32, Cpu>> {
        Act {
            tensor: self.tensor.leaky_traced(),
            values: self.values,
            grad_written: self.grad_written,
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
        // A dfdx operation adds into the gradient: later writers must add too.
        self.grad_written.set(true);
        self.tensor
    }

    /// The tensor without its tape, sharing buffer and id: for looking up this
    /// activation's gradient in [`Gradients`].
    pub fn untaped(&self) -> Rows<C> {
        self.tensor.retaped::<NoneTape>()
    }

    /// A copy without a tape, sharing the buffer (and the id, so its gradient is the same
    /// entry of [`Gradients`]).
    fn detached(&self) -> Act<C> {
        Act {
            tensor: self.tensor.retaped::<NoneTape>(),
            values: self.values,
            grad_written: self.grad_written.clone(),
        }
    }

    fn split_tape(self) -> (Act<C>, T) {
        let (tensor, tape) = self.tensor.split_tape();
        (
            Act {
                tensor,
                values: self.values,
                grad_written: self.grad_written,
            },
            tape,
        )
    }
}

impl<const C: usize, T: Default> Act<C, T> {
    /// The same activations with an empty tape, for a second consumer (as dfdx's
    /// `with_empty_tape`): its backward operations travel on the other branch's tape.
    pub fn branch(&self) -> Self {
        Act {
            tensor: self.tensor.with_empty_tape(),
            values: self.values,
            grad_written: self.grad_written.clone(),
        }
    }
}

/// `act(x·Wᵀ + b)` for `x` of n×I, `w` of O×I (dfdx's `Linear` layout), `b` of O.
/// With `input_grad = false` the gradient of `x` is not computed (a network input).
pub fn dense<const I: usize, const O: usize, T: Tape<f32, Cpu>>(
    x: Act<I, T>,
    w: &Weight<O, I>,
    b: &Tensor<Rank1<O>, f32, Cpu>,
    act: Activation,
    input_grad: bool,
) -> Act<O, T> {
    dense_impl::<I, O, 1, T>(x, w, b, None, act, input_grad)
}

/// `act(x·Wᵀ + x₂·W₂ᵀ + b)`: a layer over the concatenation `[x, x₂]` without forming
/// it. `x₂` receives no gradient (its tape, if any, is not consulted).
pub fn dense2<const I: usize, const I2: usize, const O: usize, T: Tape<f32, Cpu>, T2>(
    x: Act<I, T>,
    w: &Weight<O, I>,
    x2: &Act<I2, T2>,
    w2: &Weight<O, I2>,
    b: &Tensor<Rank1<O>, f32, Cpu>,
    act: Activation,
) -> Act<O, T> {
    dense_impl::<I, O, I2, T>(x, w, b, Some((x2.detached(), w2)), act, true)
}

/// Rows per block of the fused passes: a block's input and output (1024 × 256 floats each,
/// 1 MiB) stay in the core's L2 cache between the matrix product and the elementwise pass
/// that follows it, so each activation crosses the memory bus once per pass instead of
/// three times (product, bias + ReLU, mask + bias reduction).
pub const BLOCK_ROWS: usize = 1024;

fn dense_impl<const I: usize, const O: usize, const I2: usize, T: Tape<f32, Cpu>>(
    x: Act<I, T>,
    w: &Weight<O, I>,
    b: &Tensor<Rank1<O>, f32, Cpu>,
    second: Option<(Act<I2>, &Weight<O, I2>)>,
    act: Activation,
    input_grad: bool,
) -> Act<O, T> {
    let n = x.rows();
    let (x, mut tape) = x.split_tape();
    let dev = x.tensor.device().clone();
    // Weights are read by copying (dfdx's only public read); they are small next to the
    // activations (one 256×256 layer is 1/128 of a 32k-row activation).
    let (wv, bv) = (host_copy(w), host_copy(b));
    let second = second.map(|(x2, w2)| {
        assert_eq!(
            x2.rows(),
            n,
            "dense2: both inputs need the same number of rows"
        );
        (x2, w2.clone(), host_copy(w2))
    });
    let mut y = take_buffer(&dev, n * O);
    for r in (0..n).step_by(BLOCK_ROWS) {
        let m = BLOCK_ROWS.min(n - r);
        let y_blk = &mut y[r * O..(r + m) * O];
        // SAFETY (every `matmul` here): each pointer addresses a live row-major buffer of
        // the given rows × columns (slices of the blocks), and no destination aliases an
        // operand.
        unsafe {
            matmul(
                m,
                O,
                I,
                y_blk.as_mut_ptr(),
                [O, 1],
                false,
                x.values()[r * I..].as_ptr(),
                [I, 1],
                wv.as_ptr(),
                [1, I],
            );
            if let Some((x2, _, w2v)) = &second {
                matmul(
                    m,
                    O,
                    I2,
                    y_blk.as_mut_ptr(),
                    [O, 1],
                    true,
                    x2.values()[r * I2..].as_ptr(),
                    [I2, 1],
                    w2v.as_ptr(),
                    [1, I2],
                );
            }
        }
        bias_activation(y_blk, &bv, act);
    }
    let y = Act::<O>::adopt(&dev, y);
    if T::OWNS_TAPE {
        let (y_held, w, b) = (y.detached(), w.clone(), b.clone());
        tape.add_backward_op(move |grads| {
            // Each gradient is taken out of dfdx's map for the duration (the map lends one
            // at a time) and put back at the end.
            let mut g = take_grad(grads, &y_held.tensor)?;
            let mut gb = take_grad(grads, &b)?;
            let mut gw = take_grad(grads, &w)?;
            let mut gw2 = match &second {
                Some((_, w2, _)) => take_grad(grads, w2)?,
                None => Vec::new(),
            };
            let mut gx = if input_grad {
                take_grad(grads, &x.tensor)?
            } else {
                Vec::new()
            };
            let add_to_gx = x.grad_written.replace(true);
            for r in (0..n).step_by(BLOCK_ROWS) {
                let m = BLOCK_ROWS.min(n - r);
                let g_blk = &mut g[r * O..(r + m) * O];
                activation_backward(g_blk, &y_held.values()[r * O..(r + m) * O], act);
                column_sums_into(g_blk, O, &mut gb);
                unsafe {
                    // dW (O×I) += g_blkᵀ (O×m) · x_blk (m×I)
                    matmul(
                        O,
                        I,
                        m,
                        gw.as_mut_ptr(),
                        [I, 1],
                        true,
                        g_blk.as_ptr(),
                        [1, O],
                        x.values()[r * I..].as_ptr(),
                        [I, 1],
                    );
                    if let Some((x2, _, _)) = &second {
                        matmul(
                            O,
                            I2,
                            m,
                            gw2.as_mut_ptr(),
                            [I2, 1],
                            true,
                            g_blk.as_ptr(),
                            [1, O],
                            x2.values()[r * I2..].as_ptr(),
                            [I2, 1],
                        );
                    }
                    if input_grad {
                        // dx_blk (m×I) += g_blk (m×O) · W (O×I)
                        matmul(
                            m,
                            I,
                            O,
                            gx[r * I..].as_mut_ptr(),
                            [I, 1],
                            add_to_gx,
                            g_blk.as_ptr(),
                            [O, 1],
                            wv.as_ptr(),
                            [I, 1],
                        );
                    }
                }
            }
            put_grad(grads, &y_held.tensor, g)?;
            put_grad(grads, &b, gb)?;
            put_grad(grads, &w, gw)?;
            if let Some((_, w2, _)) = &second {
                put_grad(grads, w2, gw2)?;
            }
            if input_grad {
                put_grad(grads, &x.tensor, gx)?;
            }
            Ok(())
        });
    }
    Act {
        tensor: y.tensor.put_tape(tape),
        values: y.values,
        grad_written: y.grad_written,
    }
}

/// `t`'s gradient buffer, moved out of `grads` (allocated, zeroed, if it had none).
pub(crate) fn take_grad<S: Shape>(
    grads: &mut Gradients<f32, Cpu>,
    t: &Tensor<S, f32, Cpu>,
) -> Result<Vec<f32>, CpuError> {
    Ok(std::mem::take(&mut **grads.get_or_alloc_mut(t)?))
}

/// Puts a buffer taken by [`take_grad`] back.
pub(crate) fn put_grad<S: Shape>(
    grads: &mut Gradients<f32, Cpu>,
    t: &Tensor<S, f32, Cpu>,
    buffer: Vec<f32>,
) -> Result<(), CpuError> {
    **grads.get_or_alloc_mut(t)? = buffer;
    Ok(())
}

/// A parameter's elements (a plain copy: `as_vec` walks them one strided index at a time).
fn host_copy<S: Shape>(t: &Tensor<S, f32, Cpu>) -> Vec<f32> {
    let mut v = vec![0.0; t.shape().num_elements()];
    t.copy_into(&mut v);
    v
}

/// A buffer of `len` floats drawn from the device's tensor cache.
///
/// The output is handed to dfdx with `tensor_from_vec`, and when that tensor is freed its
/// buffer goes back into the cache; drawing our outputs from the same cache closes the
/// loop (otherwise every step would allocate fresh, page-faulting buffers and the cache
/// would grow by one buffer per layer per step). The cache's zero-fill is one memset.
fn take_buffer(dev: &Cpu, len: usize) -> Vec<f32> {
    let mut cached: <Cpu as Storage<f32>>::Vec = dev.try_alloc_len(len).expect("cpu allocation");
    let buffer = std::mem::take(&mut *cached);
    // The emptied wrapper would file a zero-length buffer into the cache when dropped
    // (an entry nothing ever takes out again, one per call); forgetting it leaks nothing
    // but one reference count of the device's cache, which lives as long as the device.
    std::mem::forget(cached);
    buffer
}

/// `y[r, o] = act(y[r, o] + b[o])`, one pass.
fn bias_activation(y: &mut [f32], b: &[f32], act: Activation) {
    for row in y.chunks_exact_mut(b.len()) {
        match act {
            Activation::Identity => row.iter_mut().zip(b).for_each(|(v, &bo)| *v += bo),
            Activation::Relu => row
                .iter_mut()
                .zip(b)
                .for_each(|(v, &bo)| *v = (*v + bo).max(0.0)),
        }
    }
}

/// Upstream gradient → pre-activation gradient, in place. ReLU's derivative is read from
/// the output: y > 0 exactly where the pre-activation is > 0 (derivative 0 at 0, as dfdx).
fn activation_backward(g: &mut [f32], y: &[f32], act: Activation) {
    if act == Activation::Relu {
        // A select, not a conditional store: the loop then vectorises.
        g.iter_mut()
            .zip(y)
            .for_each(|(gv, &yv)| *gv = if yv > 0.0 { *gv } else { 0.0 });
    }
}

/// `acc[o] += Σ_r g[r, o]`, rows summed in order.
fn column_sums_into(g: &[f32], cols: usize, acc: &mut [f32]) {
    for row in g.chunks_exact(cols) {
        acc.iter_mut().zip(row).for_each(|(a, &v)| *a += v);
    }
}

/// `c (m×n) = a (m×k) · b (k×n)`, all row-major: the products of this module on plain
/// slices (the benchmark's ceiling is measured with it).
pub use crate::linalg::product;

/// [`crate::linalg::matmul`] with the thread count of the current rayon pool (one inside
/// a training shard).
#[allow(clippy::too_many_arguments)]
unsafe fn matmul(
    m: usize,
    n: usize,
    k: usize,
    dst: *mut f32,
    dst_strides: [usize; 2],
    accumulate: bool,
    lhs: *const f32,
    lhs_strides: [usize; 2],
    rhs: *const f32,
    rhs_strides: [usize; 2],
) {
    let threads = rayon::current_num_threads();
    // SAFETY: the caller's contract is linalg::matmul's.
    unsafe {
        crate::linalg::matmul(
            m,
            n,
            k,
            dst,
            dst_strides,
            accumulate,
            lhs,
            lhs_strides,
            rhs,
            rhs_strides,
            threads,
        )
    }
}
