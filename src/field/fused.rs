//! The NeRF MLP as one fully fused computation over host copies of its weights
//! ([`crate::field::mlp`] owns the parameters and puts this on dfdx's tape).
//!
//! The rows (samples) are processed in blocks of [`FUSED_ROWS`], and each block runs
//! through *every* layer while its activations sit in the core's L1/L2 cache — forward,
//! and in training the backward in reverse — instead of one layer over all rows at a time
//! (tiny-cuda-nn's fully fused MLP, on a CPU core). Every layer is one call of the
//! register-tiled kernel ([`crate::cpu::gemm`]) whose epilogue applies bias and ReLU
//! (forward) or the ReLU mask and the bias-gradient column sums (backward), so no
//! activation is touched by a separate pass. In training the layer outputs are kept for
//! the backward (written once, read once); rendering keeps only a block's.
//!
//! Determinism: the rows are split into one contiguous part per thread of the current
//! rayon pool (one inside a training or rendering shard), fixed by the row and thread
//! counts; outputs do not depend on the split (rows are independent), the parts' weight
//! gradients are summed in part order.

use crate::cpu::{self, Epilogue, Isa, Term};
use crate::field::encoding::DIR_FEATURES;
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
/// grouped layout ([`cpu::to_groups`]); `sigma_w` and `rgb_w`, read by the heads too,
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
    fn block<'s>(&'s self, r0: usize, m: usize, scratch: &'s mut [f32]) -> &'s [f32] {
        if self.repeat == 1 {
            return &self.rows[r0 * DIR_FEATURES..(r0 + m) * DIR_FEATURES];
        }
        for (k, row) in scratch[..m * DIR_FEATURES]
            .chunks_exact_mut(DIR_FEATURES)
            .enumerate()
        {
            let at = (r0 + k) / self.repeat * DIR_FEATURES;
            row.copy_from_slice(&self.rows[at..at + DIR_FEATURES]);
        }
        &scratch[..m * DIR_FEATURES]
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

    /// Every buffer cut into the rows of `ranges` (consecutive from row 0, as
    /// [`part_ranges`] gives them): what each part of the forward writes.
    fn parts(&mut self, p: &Packed, ranges: &[Range<usize>]) -> Vec<PartOut<'_>> {
        let (w, h) = (p.w, p.h);
        let mut trunk: Vec<_> = self
            .h
            .iter_mut()
            .map(|b| split_rows(b, w, ranges).into_iter())
            .collect();
        let mut feat = split_rows(&mut self.feat, w, ranges).into_iter();
        let mut v = split_rows(&mut self.v, h, ranges).into_iter();
        let mut sigma = split_rows(&mut self.sigma, 1, ranges).into_iter();
        let mut rgb = split_rows(&mut self.rgb, 3, ranges).into_iter();
        fn next<'a>(it: &mut std::vec::IntoIter<&'a mut [f32]>) -> &'a mut [f32] {
            it.next().expect("one slice per range")
        }
        ranges
            .iter()
            .map(|_| PartOut {
                h: trunk.iter_mut().map(next).collect(),
                feat: next(&mut feat),
                v: next(&mut v),
                sigma: next(&mut sigma),
                rgb: next(&mut rgb),
            })
            .collect()
    }
}

/// Floats [`Activations`] keeps per row of a network of `depth` trunk layers of width `w`
/// and a view layer of width `h`: every trunk output, the feature and view layers', the
/// raw density and colour.
pub(crate) fn kept_floats_per_row(depth: usize, w: usize, h: usize) -> usize {
    depth * w + w + h + 4
}

/// `buf` (rows of `width`) cut at the rows of `ranges`, consecutive from row 0: one slice
/// per range.
fn split_rows<'a>(
    mut buf: &'a mut [f32],
    width: usize,
    ranges: &[Range<usize>],
) -> Vec<&'a mut [f32]> {
    let mut out = Vec::with_capacity(ranges.len());
    for r in ranges {
        let (part, rest) = std::mem::take(&mut buf).split_at_mut(r.len() * width);
        out.push(part);
        buf = rest;
    }
    out
}

/// What one part of [`forward_all`] writes: its rows of every kept layer output.
struct PartOut<'a> {
    h: Vec<&'a mut [f32]>,
    feat: &'a mut [f32],
    v: &'a mut [f32],
    sigma: &'a mut [f32],
    rgb: &'a mut [f32],
}

/// Where a block's layer outputs go: trunk layer l's m rows from row `h_row` of
/// `h[l % h.len()]` (every layer its own buffer, or two block-sized ones used in turn, as
/// layer l reads only l − 1), the others' from the start of their slices.
struct BlockOut<'s, 'a> {
    h: &'s mut [&'a mut [f32]],
    h_row: usize,
    feat: &'s mut [f32],
    v: &'s mut [f32],
    sigma: &'s mut [f32],
    rgb: &'s mut [f32],
}

/// `bufs[read]` to read and `bufs[write]` to write (two different buffers).
fn read_write<'s>(
    bufs: &'s mut [&mut [f32]],
    read: usize,
    write: usize,
) -> (&'s [f32], &'s mut [f32]) {
    assert_ne!(read, write, "a layer reads the buffer it writes");
    if read < write {
        let (lo, hi) = bufs.split_at_mut(write);
        (&*lo[read], &mut *hi[0])
    } else {
        let (lo, hi) = bufs.split_at_mut(read);
        (&*hi[0], &mut *lo[write])
    }
}

/// Runs `f` on each part (its row range and what it alone writes), one per thread of the
/// current rayon pool (one inside a training or rendering shard), in parallel; the ranges
/// are [`part_ranges`]', fixed by n and the thread count, so results do not depend on
/// scheduling.
fn for_parts<T: Send>(parts: Vec<(Range<usize>, T)>, f: impl Fn(Range<usize>, T) + Sync) {
    if parts.len() == 1 {
        let (range, part) = parts.into_iter().next().expect("one part");
        f(range, part);
    } else {
        rayon::scope(|s| {
            for (range, part) in parts {
                let f = &f;
                s.spawn(move |_| f(range, part));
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

fn bias_relu(bias: &[f32], relu: bool) -> Epilogue<'_> {
    Epilogue {
        bias: Some(bias),
        relu,
        ..Epilogue::STORE
    }
}

/// `A·B` with A = `k` columns of rows `a_rs` apart, B row-major with rows `b_rs` apart.
fn rows_term<'a>(a: &'a [f32], a_rs: usize, b: &'a [f32], b_rs: usize, k: usize) -> Term<'a> {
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
fn weights_term<'a>(a: &'a [f32], a_rs: usize, w: &'a [f32], k: usize) -> Term<'a> {
    Term {
        b_grouped: true,
        ..rows_term(a, a_rs, w, 0, k)
    }
}

/// The forward of all n rows, every layer output kept for the backward.
pub(crate) fn forward_all(p: &Packed, x: &[f32], d: &ViewDirs, n: usize) -> Activations {
    let mut acts = Activations::new(p, n);
    let ranges = part_ranges(n);
    let parts = ranges.iter().cloned().zip(acts.parts(p, &ranges)).collect();
    let (inp, w, h) = (p.inp, p.w, p.h);
    for_parts(parts, |range, mut part| {
        let mut dirs = Pooled::new(FUSED_ROWS * DIR_FEATURES);
        let mut r0 = range.start;
        while r0 < range.end {
            let m = FUSED_ROWS.min(range.end - r0);
            let d = d.block(r0, m, &mut dirs);
            let row = r0 - range.start;
            let out = BlockOut {
                h: &mut part.h,
                h_row: row,
                feat: &mut part.feat[row * w..(row + m) * w],
                v: &mut part.v[row * h..(row + m) * h],
                sigma: &mut part.sigma[row..row + m],
                rgb: &mut part.rgb[3 * row..3 * (row + m)],
            };
            forward_block(p, m, &x[r0 * inp..(r0 + m) * inp], d, out);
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
    let ranges = part_ranges(n);
    let outs = split_rows(&mut sigma, 1, &ranges)
        .into_iter()
        .zip(split_rows(&mut rgb, 3, &ranges));
    let parts = ranges.iter().cloned().zip(outs).collect();
    for_parts(parts, |range, (sigma, rgb)| {
        // Two trunk buffers used in turn (layer l reads l − 1), and the feature layer's.
        let mut scratch: Vec<Pooled> = (0..3).map(|_| Pooled::new(FUSED_ROWS * p.w)).collect();
        let mut v = Pooled::new(FUSED_ROWS * p.h);
        let mut dirs = Pooled::new(FUSED_ROWS * DIR_FEATURES);
        let mut block_x = Pooled::new(match x {
            Inputs::Rows(_) => 0,
            Inputs::Blocks(_) => FUSED_ROWS * p.inp,
        });
        let [t0, t1, feat] = &mut scratch[..] else {
            unreachable!("three scratch buffers")
        };
        let mut trunk: [&mut [f32]; 2] = [&mut t0[..], &mut t1[..]];
        let mut r0 = range.start;
        while r0 < range.end {
            let m = FUSED_ROWS.min(range.end - r0);
            let row = r0 - range.start;
            let d = d.block(r0, m, &mut dirs);
            let xb: &[f32] = match &x {
                Inputs::Blocks(fill) => {
                    fill(r0..r0 + m, &mut block_x[..m * p.inp]);
                    &block_x[..m * p.inp]
                }
                Inputs::Rows(x) => &x[r0 * p.inp..(r0 + m) * p.inp],
            };
            let out = BlockOut {
                h: &mut trunk,
                h_row: 0,
                feat: &mut feat[..],
                v: &mut v[..],
                sigma: &mut sigma[row..row + m],
                rgb: &mut rgb[3 * row..3 * (row + m)],
            };
            forward_block(p, m, xb, d, out);
            r0 += m;
        }
    });
    (sigma, rgb)
}

/// One block of m rows through every layer: `x` its m rows of position features (of
/// `inp`), `d` its m rows of direction features (27).
fn forward_block(p: &Packed, m: usize, x: &[f32], d: &[f32], mut out: BlockOut) {
    forward_trunk(p, m, x, &mut out);
    forward_heads(p, m, d, &mut out);
}

/// The ReLU layers of a block (the position features `x`, fed again into layer `skip`).
fn forward_trunk(p: &Packed, m: usize, x: &[f32], out: &mut BlockOut) {
    let (inp, w, isa) = (p.inp, p.w, p.isa);
    let rows = out.h_row * w..(out.h_row + m) * w;
    let buffers = out.h.len();
    let first = [weights_term(x, inp, &p.first_t, inp)];
    let at = &mut out.h[0][rows.clone()];
    cpu::gemm(isa, m, w, &first, at, w, bias_relu(&p.first_b, true));
    for l in 1..p.depth() {
        let (below, at) = read_write(out.h, (l - 1) % buffers, l % buffers);
        let (below, at) = (&below[rows.clone()], &mut at[rows.clone()]);
        let main = weights_term(below, w, &p.trunk_t[l - 1], w);
        let epi = bias_relu(&p.trunk_b[l - 1], true);
        if l == p.skip {
            let skip = weights_term(x, inp, &p.skip_t, inp);
            cpu::gemm(isa, m, w, &[main, skip], at, w, epi);
        } else {
            cpu::gemm(isa, m, w, &[main], at, w, epi);
        }
    }
}

/// The heads of a block: density from the last trunk output, the linear feature layer,
/// the view layer (features and the direction features `d`) and the colour head.
fn forward_heads(p: &Packed, m: usize, d: &[f32], out: &mut BlockOut) {
    let (w, h, isa) = (p.w, p.h, p.isa);
    let last = &out.h[(p.depth() - 1) % out.h.len()][out.h_row * w..(out.h_row + m) * w];
    let (sigma_w, sigma_b) = (&p.sigma_w, &p.sigma_b);
    cpu::head(isa, m, w, 1, last, w, sigma_w, sigma_b, out.sigma, 1);
    let feat_terms = [weights_term(last, w, &p.feat_t, w)];
    cpu::gemm(
        isa,
        m,
        w,
        &feat_terms,
        out.feat,
        w,
        bias_relu(&p.feat_b, false),
    );
    let view_terms = [
        weights_term(out.feat, w, &p.view_t, w),
        weights_term(d, DIR_FEATURES, &p.dir_t, DIR_FEATURES),
    ];
    cpu::gemm(isa, m, h, &view_terms, out.v, h, bias_relu(&p.view_b, true));
    let (rgb_w, rgb_b) = (&p.rgb_w, &p.rgb_b);
    cpu::head(isa, m, h, 3, out.v, h, rgb_w, rgb_b, out.rgb, 3);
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
    fn trunk_bias(&mut self, l: usize) -> &mut [f32] {
        if l == 0 {
            &mut self.first_b
        } else {
            &mut self.trunk_b[l - 1]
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
    let acts = &*acts;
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
                acts,
                r0,
                m,
                x,
                d: d.block(r0, m, &mut dirs),
                gs,
                gc,
            };
            blk.backward(&mut scratch, g);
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
const ADD_INTO: Epilogue<'static> = Epilogue {
    add_c: true,
    ..Epilogue::STORE
};

/// `product`, then 0 where `mask` (the layer's output) is not positive, with its column
/// sums (the bias gradient) added to `sums`.
fn masked_sums<'a>(mask: &'a [f32], mask_rs: usize, sums: &'a mut [f32]) -> Epilogue<'a> {
    Epilogue {
        mask: Some(mask),
        mask_rs,
        col_sums: Some(sums),
        ..Epilogue::STORE
    }
}

/// One block of the backward: rows r0..r0+m of the network's inputs (`x`, all n rows;
/// `d`, the block's), of the upstream gradients (`gs`, `gc`, all n rows) and of the layer
/// outputs the forward kept.
struct BackBlock<'a> {
    p: &'a Packed,
    acts: &'a Activations,
    r0: usize,
    m: usize,
    x: &'a [f32],
    d: &'a [f32],
    gs: &'a [f32],
    gc: &'a [f32],
}

impl BackBlock<'_> {
    /// This block's rows of a kept layer output of width `width`.
    fn rows<'b>(&self, buf: &'b [f32], width: usize) -> &'b [f32] {
        &buf[self.r0 * width..(self.r0 + self.m) * width]
    }

    /// Trunk layer l's output rows of this block.
    fn h(&self, l: usize) -> &[f32] {
        self.rows(&self.acts.h[l], self.p.w)
    }

    /// `Aᵀ·B` over this block's rows, the weight-gradient products: A is m rows of
    /// `a_cols`, B is m rows of `b_rs`.
    fn cols<'b>(&self, a: &'b [f32], a_cols: usize, b: &'b [f32], b_rs: usize) -> Term<'b> {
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
    fn backward(&self, s: &mut BackScratch, g: &mut PartGrads) {
        self.colour_head_and_view(s, g);
        self.feature_and_density(s, g);
        self.trunk(s, g);
    }

    /// RGB head (linear): dW (3×H) += gcᵀ·v, db += Σ gc; gv = gc·W_rgb masked by v > 0
    /// (with the view bias gradient). View layer: dWᵀ (W×H) += featᵀ·gv, dW_dirᵀ (27×H) +=
    /// dᵀ·gv; gf = gv·W_view (with the feature bias gradient).
    fn colour_head_and_view(&self, s: &mut BackScratch, g: &mut PartGrads) {
        let (p, m, isa) = (self.p, self.m, self.p.isa);
        let (w, h) = (p.w, p.h);
        let gc = self.rows(self.gc, 3);
        let v = self.rows(&self.acts.v, h);
        let feat = self.rows(&self.acts.feat, w);
        let d = self.d;
        let rgb_grad = [self.cols(gc, 3, v, h)];
        cpu::gemm(isa, 3, h, &rgb_grad, &mut g.rgb_w, h, ADD_INTO);
        add_rows(&mut g.rgb_b, gc);
        let to_view = [rows_term(gc, 3, &p.rgb_w, h, 3)];
        let epi = masked_sums(v, h, &mut g.view_b);
        cpu::gemm(isa, m, h, &to_view, &mut s.gv, h, epi);
        let gv = &s.gv[..];
        let view_grad = [self.cols(feat, w, gv, h)];
        cpu::gemm(isa, w, h, &view_grad, &mut g.view_t, h, ADD_INTO);
        let dir_grad = [self.cols(d, DIR_FEATURES, gv, h)];
        cpu::gemm(isa, DIR_FEATURES, h, &dir_grad, &mut g.dir_t, h, ADD_INTO);
        let to_feat = [weights_term(gv, h, &p.view_w, h)];
        let epi = Epilogue {
            col_sums: Some(&mut g.feat_b),
            ..Epilogue::STORE
        };
        cpu::gemm(isa, m, w, &to_feat, &mut s.gf, w, epi);
    }

    /// Feature layer (linear) and density head: dWᵀ += lastᵀ·gf, dW_σ += gsᵀ·last; then
    /// the last trunk output's gradient gf·W_feat + gs·w_σ, masked by its ReLU, into
    /// `s.cur`.
    fn feature_and_density(&self, s: &mut BackScratch, g: &mut PartGrads) {
        let (p, m, isa) = (self.p, self.m, self.p.isa);
        let w = p.w;
        let gs = self.rows(self.gs, 1);
        let last = self.h(p.depth() - 1);
        let gf = &s.gf[..];
        let feat_grad = [self.cols(last, w, gf, w)];
        cpu::gemm(isa, w, w, &feat_grad, &mut g.feat_t, w, ADD_INTO);
        let sigma_grad = [self.cols(gs, 1, last, w)];
        cpu::gemm(isa, 1, w, &sigma_grad, &mut g.sigma_w, w, ADD_INTO);
        g.sigma_b += gs.iter().fold(0.0, |a, v| a + v);
        let to_last = [
            weights_term(gf, w, &p.feat_w, w),
            rows_term(gs, 1, &p.sigma_w, w, 1),
        ];
        let epi = masked_sums(last, w, g.trunk_bias(p.depth() - 1));
        cpu::gemm(isa, m, w, &to_last, &mut s.cur, w, epi);
    }

    /// The trunk in reverse from the last layer's output gradient in `s.cur`: each layer's
    /// weight gradient (and the skip input's), then the gradient of the layer below,
    /// masked by its ReLU; last the first layer's weight gradient.
    fn trunk(&self, s: &mut BackScratch, g: &mut PartGrads) {
        let (p, m, isa) = (self.p, self.m, self.p.isa);
        let (inp, w) = (p.inp, p.w);
        let x = self.rows(self.x, inp);
        for l in (1..p.depth()).rev() {
            let (cur, below) = (&s.cur[..], self.h(l - 1));
            let weight_grad = [self.cols(below, w, cur, w)];
            cpu::gemm(isa, w, w, &weight_grad, &mut g.trunk_t[l - 1], w, ADD_INTO);
            if l == p.skip {
                let skip_grad = [self.cols(x, inp, cur, w)];
                cpu::gemm(isa, inp, w, &skip_grad, &mut g.skip_t, w, ADD_INTO);
            }
            let to_below = [weights_term(cur, w, &p.trunk_w[l - 1], w)];
            let epi = masked_sums(below, w, g.trunk_bias(l - 1));
            cpu::gemm(isa, m, w, &to_below, &mut s.next, w, epi);
            std::mem::swap(&mut s.cur, &mut s.next);
        }
        let first_grad = [self.cols(x, inp, &s.cur, w)];
        cpu::gemm(isa, inp, w, &first_grad, &mut g.first_t, w, ADD_INTO);
    }
}
