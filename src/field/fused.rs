//! The NeRF MLP as one fully fused computation over host copies of its weights
//! ([`crate::field::mlp`] owns the parameters and puts this on dfdx's tape).
//!
//! The rows (samples) are processed in blocks of [`FUSED_ROWS`], and each block runs
//! through *every* layer while its activations sit in the core's L1/L2 cache — forward,
//! and in training the backward in reverse — instead of one layer over all rows at a time
//! (tiny-cuda-nn's fully fused MLP, on a CPU core). Every layer is one call of the
//! register-tiled kernel ([`crate::field::kernel`]) whose epilogue applies bias and ReLU
//! (forward) or the ReLU mask and the bias-gradient column sums (backward), so no
//! activation is touched by a separate pass. In training the layer outputs are kept for
//! the backward (written once, read once); rendering keeps only a block's.
//!
//! Determinism: the rows are split into one contiguous part per thread of the current
//! rayon pool (one inside a training or rendering shard), fixed by the row and thread
//! counts; outputs do not depend on the split (rows are independent), the parts' weight
//! gradients are summed in part order.

use crate::field::encoding::DIR_FEATURES;
use crate::field::kernel::{self, Epilogue, Term};
use crate::field::simd::Isa;
use std::cell::RefCell;
use std::ops::Range;
use std::sync::Arc;

/// Rows per block of the fully fused network: a block's activations of every layer stay in
/// the core's L1/L2 between the layers (measured on the `cpu` and `paper` networks; a
/// multiple of every tile height, so tiles do not straddle blocks).
pub const FUSED_ROWS: usize = 96;

/// The weights a pass reads and the instruction set it runs on.
pub(crate) struct Packed {
    pub isa: Isa,
    pub weights: Arc<Weights>,
}

impl std::ops::Deref for Packed {
    type Target = Weights;
    fn deref(&self) -> &Weights {
        &self.weights
    }
}

/// Host copies of the weights (`_t`: transposed, in×out, the forward products' B operand;
/// `_w`: out×in as stored, for the input-gradient products and the heads). Those only
/// the products read (all `_t`, and `trunk_w`, `feat_w`, `view_w`) are in the kernel's
/// grouped layout ([`kernel::to_groups`]); `sigma_w` and `rgb_w`, read by the heads too,
/// are row-major.
pub(crate) struct Weights {
    pub inp: usize,
    pub w: usize,
    pub h: usize,
    pub skip: usize,
    pub first_t: Vec<f32>,
    pub first_b: Vec<f32>,
    pub trunk_t: Vec<Vec<f32>>,
    pub trunk_w: Vec<Vec<f32>>,
    pub trunk_b: Vec<Vec<f32>>,
    pub skip_t: Vec<f32>,
    pub sigma_w: Vec<f32>,
    pub sigma_b: Vec<f32>,
    pub feat_t: Vec<f32>,
    pub feat_w: Vec<f32>,
    pub feat_b: Vec<f32>,
    pub view_t: Vec<f32>,
    pub view_w: Vec<f32>,
    pub view_b: Vec<f32>,
    pub dir_t: Vec<f32>,
    pub rgb_w: Vec<f32>,
    pub rgb_b: Vec<f32>,
}

impl Weights {
    fn depth(&self) -> usize {
        self.trunk_t.len() + 1
    }
}

/// The view-direction features of a pass: rows of [`DIR_FEATURES`], row `r / repeat` for
/// network row `r`. A ray's samples share its direction, so a pass keeps one row per ray
/// instead of one per sample (27 floats a sample less to write, and to read in the
/// forward and again in the backward); each block's rows are expanded in the core's cache.
#[derive(Clone, Debug)]
pub struct ViewDirs {
    pub rows: Vec<f32>,
    pub repeat: usize,
}

impl ViewDirs {
    /// One row for every network row.
    pub fn per_sample(rows: Vec<f32>) -> Self {
        Self { rows, repeat: 1 }
    }

    /// One row for each run of `repeat` consecutive network rows (a ray's samples).
    pub fn per_ray(rows: Vec<f32>, repeat: usize) -> Self {
        Self { rows, repeat }
    }

    /// Whether these rows serve exactly `n` network rows.
    pub fn fits(&self, n: usize) -> bool {
        self.repeat >= 1
            && n.is_multiple_of(self.repeat)
            && self.rows.len() == n / self.repeat * DIR_FEATURES
    }

    /// The features of network rows r0..r0+m as m contiguous rows: in place when every
    /// row has its own, else copied into `scratch` (at least m rows).
    fn block(&self, r0: usize, m: usize, scratch: &mut [f32]) -> *const f32 {
        if self.repeat == 1 {
            return self.rows[r0 * DIR_FEATURES..(r0 + m) * DIR_FEATURES].as_ptr();
        }
        for (k, row) in scratch[..m * DIR_FEATURES]
            .chunks_exact_mut(DIR_FEATURES)
            .enumerate()
        {
            let at = (r0 + k) / self.repeat * DIR_FEATURES;
            row.copy_from_slice(&self.rows[at..at + DIR_FEATURES]);
        }
        scratch.as_ptr()
    }
}

// ------------------------------------------------------------------ buffers

thread_local! {
    /// Freed activation buffers of this thread, for reuse by a buffer of the same length
    /// (a training step allocates the same ones every time; fresh ones would page-fault).
    static POOL: RefCell<Vec<Vec<f32>>> = const { RefCell::new(Vec::new()) };
}

/// Buffers the pool keeps at most (the oldest go first): a training shard's two passes use
/// ~30 (activations, gradient scratch, input features).
const POOL_LIMIT: usize = 48;

/// Returns this thread's pooled activation buffers to the allocator.
pub(crate) fn release_pooled_buffers() {
    POOL.with(|p| p.borrow_mut().clear());
}

/// A buffer of `len` floats from this thread's pool (contents arbitrary: every user
/// overwrites it), going back to the pool of the thread that drops it.
pub(crate) struct Pooled(Vec<f32>);

/// A vector of `len` floats from this thread's pool of buffers, contents arbitrary: for
/// the network's input features, which their builder overwrites entirely (zeroing 16 MB of
/// fresh features every step cost ~1 % of a training step and 4 % of a render in memset).
/// Give it back with [`recycle`].
pub fn pooled_vec(len: usize) -> Vec<f32> {
    let reused = POOL.with(|p| {
        let mut p = p.borrow_mut();
        let at = p.iter().position(|b| b.len() == len)?;
        Some(p.swap_remove(at))
    });
    reused.unwrap_or_else(|| vec![0.0; len])
}

/// Returns a vector to this thread's pool (see [`pooled_vec`]); an empty one is dropped.
pub fn recycle(buffer: Vec<f32>) {
    if buffer.is_empty() {
        return;
    }
    // A thread being torn down has no pool left: the buffer is simply freed.
    let _ = POOL.try_with(|p| {
        let mut p = p.borrow_mut();
        p.push(buffer);
        if p.len() > POOL_LIMIT {
            p.remove(0);
        }
    });
}

impl Pooled {
    fn new(len: usize) -> Self {
        Pooled(pooled_vec(len))
    }
}

impl Drop for Pooled {
    fn drop(&mut self) {
        recycle(std::mem::take(&mut self.0));
    }
}

impl std::ops::Deref for Pooled {
    type Target = Vec<f32>;
    fn deref(&self) -> &Vec<f32> {
        &self.0
    }
}

impl std::ops::DerefMut for Pooled {
    fn deref_mut(&mut self) -> &mut Vec<f32> {
        &mut self.0
    }
}

/// Every layer output of n rows, kept from the forward for the backward.
pub(crate) struct Activations {
    h: Vec<Pooled>,
    feat: Pooled,
    v: Pooled,
    pub sigma: Pooled,
    pub rgb: Pooled,
}

impl Activations {
    fn new(p: &Packed, n: usize) -> Self {
        Self {
            h: (0..p.depth()).map(|_| Pooled::new(n * p.w)).collect(),
            feat: Pooled::new(n * p.w),
            v: Pooled::new(n * p.h),
            sigma: Pooled::new(n),
            rgb: Pooled::new(3 * n),
        }
    }

    fn view(&mut self) -> ActPtrs {
        ActPtrs {
            h: self.h.iter_mut().map(|b| b.as_mut_ptr()).collect(),
            feat: self.feat.as_mut_ptr(),
            v: self.v.as_mut_ptr(),
            sigma: self.sigma.as_mut_ptr(),
            rgb: self.rgb.as_mut_ptr(),
            row_offset: 0,
        }
    }
}

/// Floats [`Activations`] keeps per row of a network of `depth` trunk layers of width `w`
/// and a view layer of width `h`: every trunk output, the feature and view layers', the
/// raw density and colour.
pub(crate) fn kept_floats_per_row(depth: usize, w: usize, h: usize) -> usize {
    depth * w + w + h + 4
}

/// Where a pass writes each layer's output: row r of layer l at `h[l] + (r − row_offset)·W`
/// (row_offset: the first row a block-sized scratch stands for; 0 for full buffers).
struct ActPtrs {
    h: Vec<*mut f32>,
    feat: *mut f32,
    v: *mut f32,
    sigma: *mut f32,
    rgb: *mut f32,
    row_offset: usize,
}

// SAFETY: the pointers address buffers that outlive the parallel parts using them, and the
// parts write disjoint rows (see `for_parts`).
unsafe impl Sync for ActPtrs {}

/// Runs `f` on contiguous row ranges, one per thread of the current rayon pool (one inside
/// a training or rendering shard), in parallel; the ranges are fixed by n and the thread
/// count, so results do not depend on scheduling.
fn for_parts(n: usize, f: impl Fn(Range<usize>) + Sync) {
    let ranges = part_ranges(n);
    if ranges.len() == 1 {
        f(0..n);
    } else {
        rayon::scope(|s| {
            for r in ranges {
                let f = &f;
                s.spawn(move |_| f(r));
            }
        });
    }
}

/// The row ranges of [`for_parts`]: whole blocks, as even as possible.
fn part_ranges(n: usize) -> Vec<Range<usize>> {
    let blocks = n.div_ceil(FUSED_ROWS);
    let parts = rayon::current_num_threads().clamp(1, blocks.max(1));
    (0..parts)
        .map(|k| {
            ((k * blocks / parts) * FUSED_ROWS).min(n)
                ..(((k + 1) * blocks / parts) * FUSED_ROWS).min(n)
        })
        .collect()
}

// ------------------------------------------------------------------ forward

fn bias_relu(bias: &[f32], relu: bool) -> Epilogue {
    Epilogue {
        bias: bias.as_ptr(),
        relu,
        ..Epilogue::STORE
    }
}

/// `A·B` with A = `k` columns of rows `a_rs` apart, B row-major with rows `b_rs` apart.
fn rows_term(a: *const f32, a_rs: usize, b: *const f32, b_rs: usize, k: usize) -> Term {
    Term {
        a,
        a_rs,
        a_ks: 1,
        b,
        b_rs,
        b_grouped: false,
        k,
    }
}

/// `A·W` with A as in [`rows_term`] and W one of [`Weights`]' grouped matrices (k rows).
fn weights_term(a: *const f32, a_rs: usize, w: &[f32], k: usize) -> Term {
    Term {
        b_grouped: true,
        ..rows_term(a, a_rs, w.as_ptr(), 0, k)
    }
}

/// The forward of all n rows, every layer output kept for the backward.
pub(crate) fn forward_all(p: &Packed, x: &[f32], d: &ViewDirs, n: usize) -> Activations {
    let mut acts = Activations::new(p, n);
    let ptrs = acts.view();
    for_parts(n, |range| {
        let mut dirs = Pooled::new(FUSED_ROWS * DIR_FEATURES);
        let mut r0 = range.start;
        while r0 < range.end {
            let m = FUSED_ROWS.min(range.end - r0);
            let d = d.block(r0, m, &mut dirs);
            // SAFETY: the parts cover disjoint rows of every buffer, each buffer holds n
            // rows of its width, x holds n rows, d the block's, and the weights match the
            // widths.
            unsafe { forward_block(p, r0, m, x[r0 * p.inp..].as_ptr(), d, &ptrs) };
            r0 += m;
        }
    });
    acts
}

/// Writes the position features of network rows `rows` into a block of rows of the
/// network's input width (see [`Inputs::Blocks`]).
pub type FillRows<'a> = dyn Fn(Range<usize>, &mut [f32]) + Sync + 'a;

/// The position features of a forward-only pass.
pub enum Inputs<'a> {
    /// All n rows, materialised.
    Rows(&'a [f32]),
    /// Encoded block by block just before the block runs (in the core's cache, never
    /// written out and read back).
    Blocks(&'a FillRows<'a>),
}

/// Forward only (rendering): each block's layer outputs live in a block-sized scratch, only
/// the raw outputs are written.
pub(crate) fn forward_only(p: &Packed, x: Inputs, d: &ViewDirs, n: usize) -> (Vec<f32>, Vec<f32>) {
    let (mut sigma, mut rgb) = (vec![0f32; n], vec![0f32; 3 * n]);
    let (sp, cp) = (SendPtr(sigma.as_mut_ptr()), SendPtr(rgb.as_mut_ptr()));
    for_parts(n, |range| {
        // Two trunk buffers used in turn (layer l reads l − 1), and the feature layer's.
        let mut scratch: Vec<Pooled> = (0..3).map(|_| Pooled::new(FUSED_ROWS * p.w)).collect();
        let mut v = Pooled::new(FUSED_ROWS * p.h);
        let mut dirs = Pooled::new(FUSED_ROWS * DIR_FEATURES);
        let mut block_x = Pooled::new(match x {
            Inputs::Rows(_) => 0,
            Inputs::Blocks(_) => FUSED_ROWS * p.inp,
        });
        let ptrs: Vec<*mut f32> = scratch.iter_mut().map(|b| b.as_mut_ptr()).collect();
        let mut r0 = range.start;
        while r0 < range.end {
            let m = FUSED_ROWS.min(range.end - r0);
            let out = ActPtrs {
                h: (0..p.depth()).map(|l| ptrs[l % 2]).collect(),
                feat: ptrs[2],
                v: v.as_mut_ptr(),
                // The outputs are full-size: offset them back so that row r lands at r.
                sigma: sp.get().wrapping_add(r0),
                rgb: cp.get().wrapping_add(3 * r0),
                row_offset: r0,
            };
            let d = d.block(r0, m, &mut dirs);
            let xb = match &x {
                Inputs::Blocks(fill) => {
                    fill(r0..r0 + m, &mut block_x[..m * p.inp]);
                    block_x.as_ptr()
                }
                Inputs::Rows(x) => x[r0 * p.inp..(r0 + m) * p.inp].as_ptr(),
            };
            // SAFETY: the scratch holds FUSED_ROWS ≥ m rows of each width; the outputs
            // hold n rows and this part writes only its own; xb holds the block's m rows,
            // d the block's.
            unsafe { forward_block(p, r0, m, xb, d, &out) };
            r0 += m;
        }
    });
    (sigma, rgb)
}

#[derive(Clone, Copy)]
struct SendPtr(*mut f32);

impl SendPtr {
    /// The pointer (a method, so that closures capture the whole wrapper, not the field).
    fn get(self) -> *mut f32 {
        self.0
    }
}
// SAFETY: used only to write disjoint rows from the parts of `for_parts`.
unsafe impl Sync for SendPtr {}
unsafe impl Send for SendPtr {}

/// One block: rows r0..r0+m through every layer.
///
/// # Safety
/// `x` holds the block's m rows (of `inp`), `d` its m rows of 27, and `out` has room for
/// rows r0..r0+m of every layer (see [`ActPtrs`]).
unsafe fn forward_block(
    p: &Packed,
    r0: usize,
    m: usize,
    x: *const f32,
    d: *const f32,
    out: &ActPtrs,
) {
    let last = forward_trunk(p, r0, m, x, out);
    forward_heads(p, r0, m, last, d, out);
}

/// The ReLU layers of a block (the position features `x` at its first row, fed again into
/// layer `skip`); returns the last one's output.
unsafe fn forward_trunk(
    p: &Packed,
    r0: usize,
    m: usize,
    x: *const f32,
    out: &ActPtrs,
) -> *const f32 {
    let (inp, w, isa) = (p.inp, p.w, p.isa);
    let at = |l: usize| out.h[l].add((r0 - out.row_offset) * w);
    let first = [weights_term(x, inp, &p.first_t, inp)];
    kernel::gemm(isa, m, w, &first, at(0), w, &bias_relu(&p.first_b, true));
    for l in 1..p.depth() {
        let main = weights_term(at(l - 1), w, &p.trunk_t[l - 1], w);
        let epi = bias_relu(&p.trunk_b[l - 1], true);
        if l == p.skip {
            let skip = weights_term(x, inp, &p.skip_t, inp);
            kernel::gemm(isa, m, w, &[main, skip], at(l), w, &epi);
        } else {
            kernel::gemm(isa, m, w, &[main], at(l), w, &epi);
        }
    }
    at(p.depth() - 1)
}

/// The heads of a block: density from the last trunk output, the linear feature layer,
/// the view layer (features and the direction features `d` at the block's first row) and
/// the colour head.
unsafe fn forward_heads(
    p: &Packed,
    r0: usize,
    m: usize,
    last: *const f32,
    d: *const f32,
    out: &ActPtrs,
) {
    let (w, h, isa) = (p.w, p.h, p.isa);
    let row = r0 - out.row_offset;
    let (sigma_w, sigma_b) = (p.sigma_w.as_ptr(), p.sigma_b.as_ptr());
    kernel::head(
        isa,
        m,
        w,
        1,
        last,
        w,
        sigma_w,
        sigma_b,
        out.sigma.add(row),
        1,
    );
    let feat = out.feat.add(row * w);
    let feat_terms = [weights_term(last, w, &p.feat_t, w)];
    kernel::gemm(
        isa,
        m,
        w,
        &feat_terms,
        feat,
        w,
        &bias_relu(&p.feat_b, false),
    );
    let v = out.v.add(row * h);
    let view_terms = [
        weights_term(feat, w, &p.view_t, w),
        weights_term(d, DIR_FEATURES, &p.dir_t, DIR_FEATURES),
    ];
    kernel::gemm(isa, m, h, &view_terms, v, h, &bias_relu(&p.view_b, true));
    let (rgb_w, rgb_b) = (p.rgb_w.as_ptr(), p.rgb_b.as_ptr());
    kernel::head(isa, m, h, 3, v, h, rgb_w, rgb_b, out.rgb.add(3 * row), 3);
}

// ------------------------------------------------------------------ backward

/// Parameter gradients of one part: hidden layers' weights transposed (in×out, the layout
/// the kernel accumulates xᵀ·g in), the heads' as stored (out×in).
pub(crate) struct PartGrads {
    pub first_t: Vec<f32>,
    pub first_b: Vec<f32>,
    pub trunk_t: Vec<Vec<f32>>,
    pub trunk_b: Vec<Vec<f32>>,
    pub skip_t: Vec<f32>,
    pub sigma_w: Vec<f32>,
    pub sigma_b: f32,
    pub feat_t: Vec<f32>,
    pub feat_b: Vec<f32>,
    pub view_t: Vec<f32>,
    pub view_b: Vec<f32>,
    pub dir_t: Vec<f32>,
    pub rgb_w: Vec<f32>,
    pub rgb_b: [f32; 3],
}

impl PartGrads {
    fn zeros(p: &Packed) -> Self {
        let (inp, w, h) = (p.inp, p.w, p.h);
        Self {
            first_t: vec![0.0; inp * w],
            first_b: vec![0.0; w],
            trunk_t: (1..p.depth()).map(|_| vec![0.0; w * w]).collect(),
            trunk_b: (1..p.depth()).map(|_| vec![0.0; w]).collect(),
            skip_t: vec![0.0; inp * w],
            sigma_w: vec![0.0; w],
            sigma_b: 0.0,
            feat_t: vec![0.0; w * w],
            feat_b: vec![0.0; w],
            view_t: vec![0.0; w * h],
            view_b: vec![0.0; h],
            dir_t: vec![0.0; DIR_FEATURES * h],
            rgb_w: vec![0.0; 3 * h],
            rgb_b: [0.0; 3],
        }
    }

    /// Adds `other` (a later part) element by element.
    fn add(&mut self, o: &PartGrads) {
        let add = |a: &mut [f32], b: &[f32]| a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
        add(&mut self.first_t, &o.first_t);
        add(&mut self.first_b, &o.first_b);
        for (a, b) in self.trunk_t.iter_mut().zip(&o.trunk_t) {
            add(a, b);
        }
        for (a, b) in self.trunk_b.iter_mut().zip(&o.trunk_b) {
            add(a, b);
        }
        add(&mut self.skip_t, &o.skip_t);
        add(&mut self.sigma_w, &o.sigma_w);
        self.sigma_b += o.sigma_b;
        add(&mut self.feat_t, &o.feat_t);
        add(&mut self.feat_b, &o.feat_b);
        add(&mut self.view_t, &o.view_t);
        add(&mut self.view_b, &o.view_b);
        add(&mut self.dir_t, &o.dir_t);
        add(&mut self.rgb_w, &o.rgb_w);
        add(&mut self.rgb_b, &o.rgb_b);
    }

    /// The bias gradient of trunk layer l.
    fn trunk_bias(&mut self, l: usize) -> *mut f32 {
        if l == 0 {
            self.first_b.as_mut_ptr()
        } else {
            self.trunk_b[l - 1].as_mut_ptr()
        }
    }
}

/// The backward of every row, given the upstream gradients of the raw density `gs` (n)
/// and colour `gc` (n×3): parts in parallel, each with its own gradients, summed in part
/// order.
pub(crate) fn backward_all(
    p: &Packed,
    acts: &mut Activations,
    x: &[f32],
    d: &ViewDirs,
    gs: &[f32],
    gc: &[f32],
) -> PartGrads {
    let n = gs.len();
    let ptrs = acts.view();
    let ranges = part_ranges(n);
    let mut parts: Vec<PartGrads> = ranges.iter().map(|_| PartGrads::zeros(p)).collect();
    let run = |range: Range<usize>, g: &mut PartGrads| {
        let mut scratch = BackScratch::new(p);
        let mut dirs = Pooled::new(FUSED_ROWS * DIR_FEATURES);
        let mut r0 = range.start;
        while r0 < range.end {
            let m = FUSED_ROWS.min(range.end - r0);
            let blk = BackBlock {
                p,
                acts: &ptrs,
                r0,
                m,
                x: x.as_ptr(),
                d: d.block(r0, m, &mut dirs),
                gs: gs.as_ptr(),
                gc: gc.as_ptr(),
            };
            // SAFETY: the activations hold n rows of each width (written by the forward);
            // x, gs, gc hold n rows, d the block's; the scratch holds FUSED_ROWS ≥ m rows.
            unsafe { blk.backward(&mut scratch, g) };
            r0 += blk.m;
        }
    };
    if ranges.len() == 1 {
        run(0..n, &mut parts[0]);
    } else {
        rayon::scope(|s| {
            for (range, g) in ranges.into_iter().zip(parts.iter_mut()) {
                let run = &run;
                s.spawn(move |_| run(range, g));
            }
        });
    }
    let mut total = parts.remove(0);
    for g in &parts {
        total.add(g);
    }
    total
}

/// A part's block-sized gradient buffers: the view layer's, the feature layer's, and two
/// trunk gradients used in turn.
struct BackScratch {
    gv: Pooled,
    gf: Pooled,
    cur: Pooled,
    next: Pooled,
}

impl BackScratch {
    fn new(p: &Packed) -> Self {
        let trunk = || Pooled::new(FUSED_ROWS * p.w);
        Self {
            gv: Pooled::new(FUSED_ROWS * p.h),
            gf: trunk(),
            cur: trunk(),
            next: trunk(),
        }
    }
}

/// Column sums into `acc` of rows of `acc.len()`, rows in order.
fn add_rows(acc: &mut [f32], rows: &[f32]) {
    for row in rows.chunks_exact(acc.len()) {
        acc.iter_mut().zip(row).for_each(|(a, v)| *a += v);
    }
}

/// `C += product`: the weight-gradient products accumulate over the blocks.
const ADD_INTO: Epilogue = Epilogue {
    add_c: true,
    ..Epilogue::STORE
};

/// `product`, then 0 where `mask` (the layer's output) is not positive, with its column
/// sums (the bias gradient) added to `sums`.
fn masked_sums(mask: *const f32, mask_rs: usize, sums: *mut f32) -> Epilogue {
    Epilogue {
        mask,
        mask_rs,
        col_sums: sums,
        ..Epilogue::STORE
    }
}

/// One block of the backward: rows r0..r0+m of the network's inputs (`x`; `d` at the
/// block's first row), of the upstream gradients (`gs`, `gc`) and of the layer outputs the
/// forward kept.
struct BackBlock<'a> {
    p: &'a Packed,
    acts: &'a ActPtrs,
    r0: usize,
    m: usize,
    x: *const f32,
    d: *const f32,
    gs: *const f32,
    gc: *const f32,
}

impl BackBlock<'_> {
    /// Trunk layer l's output rows of this block.
    unsafe fn h(&self, l: usize) -> *const f32 {
        self.acts.h[l].add(self.r0 * self.p.w)
    }

    /// `Aᵀ·B` over this block's rows, the weight-gradient products: A is m rows of
    /// `a_cols`, B is m rows of `b_rs`.
    fn cols(&self, a: *const f32, a_cols: usize, b: *const f32, b_rs: usize) -> Term {
        Term {
            a,
            a_rs: 1,
            a_ks: a_cols,
            b,
            b_rs,
            b_grouped: false,
            k: self.m,
        }
    }

    /// The whole backward of the block, layers in reverse, gradients added to `g`.
    ///
    /// # Safety
    /// As [`backward_all`] calls it: every pointer holds the block's rows.
    unsafe fn backward(&self, s: &mut BackScratch, g: &mut PartGrads) {
        self.colour_head_and_view(s, g);
        self.feature_and_density(s, g);
        self.trunk(s, g);
    }

    /// RGB head (linear): dW (3×H) += gcᵀ·v, db += Σ gc; gv = gc·W_rgb masked by v > 0
    /// (with the view bias gradient). View layer: dWᵀ (W×H) += featᵀ·gv, dW_dirᵀ (27×H) +=
    /// dᵀ·gv; gf = gv·W_view (with the feature bias gradient).
    unsafe fn colour_head_and_view(&self, s: &mut BackScratch, g: &mut PartGrads) {
        let (p, m, isa) = (self.p, self.m, self.p.isa);
        let (w, h) = (p.w, p.h);
        let gc = self.gc.add(3 * self.r0);
        let v = self.acts.v.add(self.r0 * h) as *const f32;
        let feat = self.acts.feat.add(self.r0 * w) as *const f32;
        let d = self.d;
        let rgb_grad = [self.cols(gc, 3, v, h)];
        kernel::gemm(isa, 3, h, &rgb_grad, g.rgb_w.as_mut_ptr(), h, &ADD_INTO);
        add_rows(&mut g.rgb_b, std::slice::from_raw_parts(gc, 3 * m));
        let gv = s.gv.as_mut_ptr();
        let to_view = [rows_term(gc, 3, p.rgb_w.as_ptr(), h, 3)];
        let epi = masked_sums(v, h, g.view_b.as_mut_ptr());
        kernel::gemm(isa, m, h, &to_view, gv, h, &epi);
        let view_grad = [self.cols(feat, w, gv, h)];
        kernel::gemm(isa, w, h, &view_grad, g.view_t.as_mut_ptr(), h, &ADD_INTO);
        let dir_grad = [self.cols(d, DIR_FEATURES, gv, h)];
        let dir_t = g.dir_t.as_mut_ptr();
        kernel::gemm(isa, DIR_FEATURES, h, &dir_grad, dir_t, h, &ADD_INTO);
        let to_feat = [weights_term(gv, h, &p.view_w, h)];
        let epi = Epilogue {
            col_sums: g.feat_b.as_mut_ptr(),
            ..Epilogue::STORE
        };
        kernel::gemm(isa, m, w, &to_feat, s.gf.as_mut_ptr(), w, &epi);
    }

    /// Feature layer (linear) and density head: dWᵀ += lastᵀ·gf, dW_σ += gsᵀ·last; then
    /// the last trunk output's gradient gf·W_feat + gs·w_σ, masked by its ReLU, into
    /// `s.cur`.
    unsafe fn feature_and_density(&self, s: &mut BackScratch, g: &mut PartGrads) {
        let (p, m, isa) = (self.p, self.m, self.p.isa);
        let w = p.w;
        let gs = self.gs.add(self.r0);
        let last = self.h(p.depth() - 1);
        let gf = s.gf.as_ptr();
        let feat_grad = [self.cols(last, w, gf, w)];
        kernel::gemm(isa, w, w, &feat_grad, g.feat_t.as_mut_ptr(), w, &ADD_INTO);
        let sigma_grad = [self.cols(gs, 1, last, w)];
        kernel::gemm(isa, 1, w, &sigma_grad, g.sigma_w.as_mut_ptr(), w, &ADD_INTO);
        g.sigma_b += std::slice::from_raw_parts(gs, m)
            .iter()
            .fold(0.0, |a, v| a + v);
        let to_last = [
            weights_term(gf, w, &p.feat_w, w),
            rows_term(gs, 1, p.sigma_w.as_ptr(), w, 1),
        ];
        let epi = masked_sums(last, w, g.trunk_bias(p.depth() - 1));
        kernel::gemm(isa, m, w, &to_last, s.cur.as_mut_ptr(), w, &epi);
    }

    /// The trunk in reverse from the last layer's output gradient in `s.cur`: each layer's
    /// weight gradient (and the skip input's), then the gradient of the layer below,
    /// masked by its ReLU; last the first layer's weight gradient.
    unsafe fn trunk(&self, s: &mut BackScratch, g: &mut PartGrads) {
        let (p, m, isa) = (self.p, self.m, self.p.isa);
        let (inp, w) = (p.inp, p.w);
        let x = self.x.add(self.r0 * inp);
        for l in (1..p.depth()).rev() {
            let (cur, below) = (s.cur.as_ptr(), self.h(l - 1));
            let weight_grad = [self.cols(below, w, cur, w)];
            let trunk_t = g.trunk_t[l - 1].as_mut_ptr();
            kernel::gemm(isa, w, w, &weight_grad, trunk_t, w, &ADD_INTO);
            if l == p.skip {
                let skip_grad = [self.cols(x, inp, cur, w)];
                kernel::gemm(isa, inp, w, &skip_grad, g.skip_t.as_mut_ptr(), w, &ADD_INTO);
            }
            let to_below = [weights_term(cur, w, &p.trunk_w[l - 1], w)];
            let epi = masked_sums(below, w, g.trunk_bias(l - 1));
            kernel::gemm(isa, m, w, &to_below, s.next.as_mut_ptr(), w, &epi);
            std::mem::swap(&mut s.cur, &mut s.next);
        }
        let first_grad = [self.cols(x, inp, s.cur.as_ptr(), w)];
        kernel::gemm(
            isa,
            inp,
            w,
            &first_grad,
            g.first_t.as_mut_ptr(),
            w,
            &ADD_INTO,
        );
    }
}
