//! Register-tiled matrix products for the fully fused MLP ([`crate::field::fused`]): each
//! output tile of MR rows × NV vectors is accumulated in registers over every product term,
//! then finished in one pass (bias, ReLU, a mask by another activation's sign, column sums)
//! and stored once, so the narrow layers of the `cpu` network cost their multiply-adds and
//! little else: no separate elementwise pass, no call overhead per layer beyond a few
//! tiles, and no packing but of B's panels where its rows lie far apart (the 256-wide
//! layers, on AVX2). AVX-512 (6×64 tiles), AVX2 (6×16) and portable paths ([`Isa`]).
//!
//! Each output is one chain of fused multiply-adds over k in order, starting from 0, then
//! the epilogue's additions in a fixed order: every instruction set gives the same bits.

use crate::field::simd::Isa;

/// One product term `A (m×k) · B (k×n)`: `A[i][kk]` at `a + i·a_rs + kk·a_ks`,
/// `B[kk][j]` at `b + kk·b_rs + j`, or, with `b_grouped`, in the layout of [`to_groups`]
/// (`b_rs` unused). Strides are in elements.
#[derive(Clone, Copy, Debug)]
pub struct Term {
    pub a: *const f32,
    pub a_rs: usize,
    pub a_ks: usize,
    pub b: *const f32,
    pub b_rs: usize,
    pub b_grouped: bool,
    pub k: usize,
}

/// Columns of a group of [`to_groups`]: every instruction set's panels are one group
/// (AVX2, portable) or a row of whole groups (AVX-512, a group a vector).
pub const GROUP: usize = COLUMN_MULTIPLE;

/// A row-major `k×n` matrix (`n` a multiple of [`GROUP`]) as groups of [`GROUP`] columns,
/// each a row-major `k×GROUP` block, group g at `g·GROUP·k`: the layout in which a panel's
/// rows of B lie in consecutive lines, as [`panel`] would otherwise copy them each call.
/// The fused network keeps its weights so (they change once a step).
pub fn to_groups(b: &[f32], k: usize, n: usize) -> Vec<f32> {
    assert!(
        n.is_multiple_of(GROUP) && b.len() == k * n,
        "kernel::to_groups: {} values for {k}×{n}",
        b.len()
    );
    let mut out = Vec::with_capacity(k * n);
    for g in 0..n / GROUP {
        for row in b.chunks_exact(n) {
            out.extend_from_slice(&row[g * GROUP..(g + 1) * GROUP]);
        }
    }
    out
}

/// A term as one panel's tiles read it: B row-major (`b` addressed as if from column 0,
/// as [`accumulate`] adds the panel's column), the vectors of a row `b_vs` apart.
#[derive(Clone, Copy, Debug)]
struct Op {
    a: *const f32,
    a_rs: usize,
    a_ks: usize,
    b: *const f32,
    b_rs: usize,
    b_vs: usize,
    k: usize,
}

impl Op {
    /// Term `t` for the panel at column `col0` (a multiple of [`GROUP`]) in vectors of `v`.
    fn of(t: &Term, col0: usize, v: usize) -> Op {
        debug_assert!(
            !t.b_grouped || col0.is_multiple_of(GROUP),
            "panel at {col0}"
        );
        let (b, b_rs, b_vs) = if t.b_grouped {
            // From col0's group on, rows GROUP apart; vectors narrower than a group stay in
            // the panel's one group, a group-wide one's next is the next group.
            let b_vs = if v < GROUP { v } else { GROUP * t.k };
            (t.b.wrapping_add(col0 * t.k).wrapping_sub(col0), GROUP, b_vs)
        } else {
            (t.b, t.b_rs, v)
        };
        Op {
            a: t.a,
            a_rs: t.a_rs,
            a_ks: t.a_ks,
            b,
            b_rs,
            b_vs,
            k: t.k,
        }
    }
}

/// What is done to each output element `acc` after the products, in this order:
/// `acc = C + acc` (add_c), `+ bias[j]`, `max(·, 0)` (relu; NaN → 0), `0 unless
/// mask[i][j] > 0`; then it is stored to C and added to `col_sums[j]` (rows in order).
/// Null pointers switch a step off.
#[derive(Clone, Copy, Debug)]
pub struct Epilogue {
    pub add_c: bool,
    pub bias: *const f32,
    pub relu: bool,
    pub mask: *const f32,
    pub mask_rs: usize,
    pub col_sums: *mut f32,
}

impl Epilogue {
    /// Store the products as they are.
    pub const STORE: Epilogue = Epilogue {
        add_c: false,
        bias: std::ptr::null(),
        relu: false,
        mask: std::ptr::null(),
        mask_rs: 0,
        col_sums: std::ptr::null_mut(),
    };

    /// This epilogue's steps as [`ADD_C`] | [`BIAS`] | [`RELU`] | [`MASK`] | [`SUMS`].
    fn steps(&self) -> u8 {
        let on = |b: bool, bit: u8| if b { bit } else { 0 };
        on(self.add_c, ADD_C)
            | on(!self.bias.is_null(), BIAS)
            | on(self.relu, RELU)
            | on(!self.mask.is_null(), MASK)
            | on(!self.col_sums.is_null(), SUMS)
    }
}

/// Columns of every product here are a multiple of this (all layer widths are).
pub const COLUMN_MULTIPLE: usize = 16;

/// `C (m×n) = epilogue(Σ_terms A·B)` with `C[i][j]` at `c + i·c_rs + j`.
///
/// # Safety
/// Every pointer must address the elements its strides reach for these sizes (and the
/// epilogue's: `bias[j]`, `mask[i·mask_rs + j]`, `col_sums[j]` for j < n), `c` must not
/// alias an operand, `n` must be a multiple of [`COLUMN_MULTIPLE`], and `isa` must run
/// on this CPU (one of [`crate::field::simd::available`]).
pub unsafe fn gemm(
    isa: Isa,
    m: usize,
    n: usize,
    terms: &[Term],
    c: *mut f32,
    c_rs: usize,
    epi: &Epilogue,
) {
    assert!(
        n.is_multiple_of(COLUMN_MULTIPLE),
        "kernel::gemm: {n} columns, not a multiple of {COLUMN_MULTIPLE}"
    );
    match isa {
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => x86::gemm_avx512(m, n, terms, c, c_rs, epi),
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => x86::gemm_avx2(m, n, terms, c, c_rs, epi),
        _ => gemm_lanes::<Scalar8>(m, n, terms, c, c_rs, epi),
    }
}

/// `out[r][o] = bias[o] + Σ_k x[r][k]·w[o][k]` for outputs too few for a vector (the
/// density and colour heads): per row and output, 16 partial sums over k ≡ l (mod 16)
/// then a fixed pairwise tree, the same on every instruction set. `k` must be a
/// multiple of 16.
///
/// # Safety
/// `x` holds `rows` rows of `k` at stride `x_rs`, `w` is `outs`×`k`, `bias` has `outs`,
/// `out` holds `rows` rows of `outs` at stride `out_rs`; `isa` runs on this CPU.
#[allow(clippy::too_many_arguments)]
pub unsafe fn head(
    isa: Isa,
    rows: usize,
    k: usize,
    outs: usize,
    x: *const f32,
    x_rs: usize,
    w: *const f32,
    bias: *const f32,
    out: *mut f32,
    out_rs: usize,
) {
    assert!(
        k.is_multiple_of(16),
        "kernel::head: k = {k} is not a multiple of 16"
    );
    match isa {
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => x86::head_avx512(rows, k, outs, x, x_rs, w, bias, out, out_rs),
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => x86::head_avx2(rows, k, outs, x, x_rs, w, bias, out, out_rs),
        _ => head_impl(rows, k, outs, x, x_rs, w, bias, out, out_rs),
    }
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn head_impl(
    rows: usize,
    k: usize,
    outs: usize,
    x: *const f32,
    x_rs: usize,
    w: *const f32,
    bias: *const f32,
    out: *mut f32,
    out_rs: usize,
) {
    for r in 0..rows {
        let xr = std::slice::from_raw_parts(x.add(r * x_rs), k);
        for o in 0..outs {
            let wo = std::slice::from_raw_parts(w.add(o * k), k);
            let mut p = [0f32; 16];
            for (xc, wc) in xr.chunks_exact(16).zip(wo.chunks_exact(16)) {
                for l in 0..16 {
                    p[l] = xc[l].mul_add(wc[l], p[l]);
                }
            }
            let mut h = [0f32; 8];
            for l in 0..8 {
                h[l] = p[l] + p[l + 8];
            }
            let q = [h[0] + h[4], h[1] + h[5], h[2] + h[6], h[3] + h[7]];
            *out.add(r * out_rs + o) = ((q[0] + q[2]) + (q[1] + q[3])) + *bias.add(o);
        }
    }
}

/// A vector of f32 lanes and the operations the tiles need.
trait Lanes {
    const V: usize;
    /// Widest panel, in vectors, that leaves registers for the B row and a broadcast.
    const NV_MAX: usize;
    /// Whether [`panel`] copies B's panel rows together first (measured where set).
    const PACK_B: bool;
    type F: Copy;
    unsafe fn zero() -> Self::F;
    unsafe fn splat(x: f32) -> Self::F;
    unsafe fn load(p: *const f32) -> Self::F;
    unsafe fn store(p: *mut f32, v: Self::F);
    /// Asks for the cache line holding `p` ahead of its read (results unchanged).
    unsafe fn prefetch(p: *const f32);
    /// a·b + c, one rounding.
    unsafe fn fma(a: Self::F, b: Self::F, c: Self::F) -> Self::F;
    unsafe fn add(a: Self::F, b: Self::F) -> Self::F;
    /// a where a > 0, else +0 (NaN → 0).
    unsafe fn relu(a: Self::F) -> Self::F;
    /// g where y > 0, else +0.
    unsafe fn keep_where_positive(g: Self::F, y: Self::F) -> Self::F;
}

/// Portable lanes (8 wide, as AVX2) for CPUs without AVX2.
struct Scalar8;

impl Lanes for Scalar8 {
    const V: usize = 8;
    const NV_MAX: usize = 2;
    const PACK_B: bool = false;
    type F = [f32; 8];
    #[inline(always)]
    unsafe fn zero() -> Self::F {
        [0.0; 8]
    }
    #[inline(always)]
    unsafe fn splat(x: f32) -> Self::F {
        [x; 8]
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> Self::F {
        std::ptr::read_unaligned(p as *const [f32; 8])
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: Self::F) {
        std::ptr::write_unaligned(p as *mut [f32; 8], v)
    }
    #[inline(always)]
    unsafe fn prefetch(_: *const f32) {}
    #[inline(always)]
    unsafe fn fma(a: Self::F, b: Self::F, c: Self::F) -> Self::F {
        std::array::from_fn(|l| a[l].mul_add(b[l], c[l]))
    }
    #[inline(always)]
    unsafe fn add(a: Self::F, b: Self::F) -> Self::F {
        std::array::from_fn(|l| a[l] + b[l])
    }
    #[inline(always)]
    unsafe fn relu(a: Self::F) -> Self::F {
        a.map(|v| if v > 0.0 { v } else { 0.0 })
    }
    #[inline(always)]
    unsafe fn keep_where_positive(g: Self::F, y: Self::F) -> Self::F {
        std::array::from_fn(|l| if y[l] > 0.0 { g[l] } else { 0.0 })
    }
}

/// Epilogue steps as bits of a compile-time constant, so that a tile's finish is
/// straight-line code on its accumulator registers (with run-time switches LLVM spilled
/// the 24 accumulators to the stack and branched per vector: ~8 % of the kernel's time
/// on the `cpu` network). [`DYNAMIC`] reads the switches at run time (other combinations).
const ADD_C: u8 = 1;
const BIAS: u8 = 2;
const RELU: u8 = 4;
const MASK: u8 = 8;
const SUMS: u8 = 16;
const DYNAMIC: u8 = 255;

/// The product over all panels of `NV_MAX` vectors (a narrower last one), with the
/// epilogue compiled for the combinations the fused network uses.
#[inline(always)]
unsafe fn gemm_lanes<L: Lanes>(
    m: usize,
    n: usize,
    terms: &[Term],
    c: *mut f32,
    c_rs: usize,
    epi: &Epilogue,
) {
    const BIAS_RELU: u8 = BIAS | RELU;
    const MASK_SUMS: u8 = MASK | SUMS;
    match epi.steps() {
        0 => panels::<L, 0>(m, n, terms, c, c_rs, epi),
        ADD_C => panels::<L, ADD_C>(m, n, terms, c, c_rs, epi),
        BIAS => panels::<L, BIAS>(m, n, terms, c, c_rs, epi),
        BIAS_RELU => panels::<L, BIAS_RELU>(m, n, terms, c, c_rs, epi),
        MASK_SUMS => panels::<L, MASK_SUMS>(m, n, terms, c, c_rs, epi),
        SUMS => panels::<L, SUMS>(m, n, terms, c, c_rs, epi),
        _ => panels::<L, DYNAMIC>(m, n, terms, c, c_rs, epi),
    }
}

#[inline(always)]
unsafe fn panels<L: Lanes, const E: u8>(
    m: usize,
    n: usize,
    terms: &[Term],
    c: *mut f32,
    c_rs: usize,
    epi: &Epilogue,
) {
    let vectors = n / L::V;
    let mut j = 0;
    while j < vectors {
        let nv = L::NV_MAX.min(vectors - j);
        let col0 = j * L::V;
        // Rows per tile: as many as the registers hold (MR·NV accumulators + NV for a
        // row of B + 1 broadcast ≤ 32 zmm / 16 ymm).
        match (L::NV_MAX, nv) {
            (4, 4) => panel::<L, 4, 6, E>(m, col0, terms, c, c_rs, epi),
            (4, 3) => panel::<L, 3, 8, E>(m, col0, terms, c, c_rs, epi),
            (4, 2) => panel::<L, 2, 12, E>(m, col0, terms, c, c_rs, epi),
            (4, 1) => panel::<L, 1, 12, E>(m, col0, terms, c, c_rs, epi),
            (_, 2) => panel::<L, 2, 6, E>(m, col0, terms, c, c_rs, epi),
            _ => panel::<L, 1, 12, E>(m, col0, terms, c, c_rs, epi),
        }
        j += nv;
    }
}

/// Depth of the k chunks of a panel: a chunk of B (KC rows × 4 zmm = 32 KiB) stays in L1
/// while every row tile passes over it (the 256-wide layers' B panel is 64 KiB).
const KC: usize = 128;

/// Most product terms one call takes (the fused network passes one or two).
const MAX_TERMS: usize = 4;

thread_local! {
    /// This thread's copy of the B panel being swept ([`panel`]), reused between calls.
    static PANEL: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// This thread's panel buffer with room for `floats` from a 64-byte boundary. Valid until
/// the thread's next call: [`gemm`] is not re-entered on one thread.
#[inline(never)]
fn panel_buffer(floats: usize) -> *mut f32 {
    PANEL.with_borrow_mut(|buf| {
        // One spare line, so that the copy can start on a 64-byte boundary.
        if buf.len() < floats + 16 {
            buf.resize(floats + 16, 0.0);
        }
        let base = buf.as_mut_ptr();
        // SAFETY: the offset to the next 64-byte boundary is below 16 floats.
        unsafe { base.add(base.align_offset(64)) }
    })
}

/// One panel of columns, the products in chunks of at most [`KC`] along k: each tile's
/// chain of multiply-adds is stored after a chunk and resumed from C by the next, which
/// gives the same bits as one unbroken chain; the epilogue follows the last chunk.
///
/// With [`Lanes::PACK_B`] the panel's rows of B are first copied next to one another,
/// so that the row tiles read them from consecutive lines: rows of a 256-wide B lie
/// 1 KiB apart and fall into 4 of L1's 64 sets, and a chunk of 128 of them cannot stay
/// there (same values, same chains: the same bits).
// No closures here: they would not inherit the caller's target features.
#[inline(always)]
unsafe fn panel<L: Lanes, const NV: usize, const MR: usize, const E: u8>(
    m: usize,
    col0: usize,
    terms: &[Term],
    c: *mut f32,
    c_rs: usize,
    epi: &Epilogue,
) {
    assert!(
        terms.len() <= MAX_TERMS,
        "kernel::gemm: {} terms, at most {MAX_TERMS}",
        terms.len()
    );
    let mut ops = [Op::of(&terms[0], col0, L::V); MAX_TERMS];
    for (o, t) in ops.iter_mut().zip(terms) {
        *o = Op::of(t, col0, L::V);
    }
    let ops = &ops[..terms.len()];
    let total_k: usize = ops.iter().map(|t| t.k).sum();
    let width = NV * L::V;
    let pack = L::PACK_B && m >= PACK_MIN_ROWS && ops.iter().any(|t| t.b_rs >= PACK_MIN_STRIDE);
    // With `add_c` C holds what the products add to, so it cannot carry partial chains.
    if total_k <= KC || epi.add_c {
        if !pack {
            rows::<L, NV, MR, E>(m, col0, ops, false, c, c_rs, Some(epi));
            return;
        }
        let mut at = panel_buffer(total_k * width);
        let mut packed = [ops[0]; MAX_TERMS];
        for (p, t) in packed.iter_mut().zip(ops) {
            *p = pack_b::<L, NV>(t, col0, at);
            at = at.add(t.k * width);
        }
        let packed = &packed[..ops.len()];
        rows::<L, NV, MR, E>(m, col0, packed, false, c, c_rs, Some(epi));
        return;
    }
    let buffer = if pack {
        panel_buffer(KC * width)
    } else {
        std::ptr::null_mut()
    };
    for (ti, t) in ops.iter().enumerate() {
        let mut k0 = 0;
        while k0 < t.k {
            let mut chunk = Op {
                a: t.a.add(k0 * t.a_ks),
                b: t.b.wrapping_add(k0 * t.b_rs),
                k: KC.min(t.k - k0),
                ..*t
            };
            if pack {
                chunk = pack_b::<L, NV>(&chunk, col0, buffer);
            }
            let first = ti == 0 && k0 == 0;
            let last = ti + 1 == ops.len() && k0 + KC >= t.k;
            rows::<L, NV, MR, E>(m, col0, &[chunk], !first, c, c_rs, last.then_some(epi));
            k0 += KC;
        }
    }
}

/// Fewest rows for which [`panel`] copies B: the copy pays for itself once a few row
/// tiles read it.
const PACK_MIN_ROWS: usize = 24;

/// Narrowest row stride of B, in floats, that [`panel`] copies: rows 512 B or more apart
/// share at most 8 of L1's 64 sets. At 256 B (the `cpu` network's 64-wide layers) they
/// spread over 16, stay in L1, and the copy cost 2–5 % (one thread, AVX2, measured);
/// at 128 and 256 floats it gained up to 25 and 30 %.
const PACK_MIN_STRIDE: usize = 128;

/// Term `t`'s B rows of the panel at `col0` copied to `at`, `NV·V` apart; the term that
/// reads them there (its B addressed as if the panel began at column `col0`).
#[inline(always)]
unsafe fn pack_b<L: Lanes, const NV: usize>(t: &Op, col0: usize, at: *mut f32) -> Op {
    let width = NV * L::V;
    for kk in 0..t.k {
        let (from, to) = (t.b.wrapping_add(kk * t.b_rs + col0), at.add(kk * width));
        for j in 0..NV {
            L::store(to.add(j * L::V), L::load(from.add(j * t.b_vs)));
        }
    }
    Op {
        b: at.wrapping_sub(col0),
        b_rs: width,
        b_vs: L::V,
        ..*t
    }
}

/// Every row of a panel: full tiles of MR rows, then the rest as tiles of 8, 4, 2, 1.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn rows<L: Lanes, const NV: usize, const MR: usize, const E: u8>(
    m: usize,
    col0: usize,
    terms: &[Op],
    resume: bool,
    c: *mut f32,
    c_rs: usize,
    epi: Option<&Epilogue>,
) {
    let mut i = 0;
    while i + MR <= m {
        tile::<L, MR, NV, E>(i, col0, terms, resume, c, c_rs, epi);
        i += MR;
    }
    if MR > 8 && i + 8 <= m {
        tile::<L, 8, NV, E>(i, col0, terms, resume, c, c_rs, epi);
        i += 8;
    }
    if MR > 4 && i + 4 <= m {
        tile::<L, 4, NV, E>(i, col0, terms, resume, c, c_rs, epi);
        i += 4;
    }
    if MR > 2 && i + 2 <= m {
        tile::<L, 2, NV, E>(i, col0, terms, resume, c, c_rs, epi);
        i += 2;
    }
    if i < m {
        tile::<L, 1, NV, E>(i, col0, terms, resume, c, c_rs, epi);
    }
}

/// Rows row0..row0+MR × columns col0..col0+NV·V of C: the chains start from 0 (or, with
/// `resume`, from the partial chains stored in C), run over every term, and end in the
/// epilogue (or, without one, are stored as they are, to be resumed).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn tile<L: Lanes, const MR: usize, const NV: usize, const E: u8>(
    row0: usize,
    col0: usize,
    terms: &[Op],
    resume: bool,
    c: *mut f32,
    c_rs: usize,
    epi: Option<&Epilogue>,
) {
    let cp = c.add(row0 * c_rs + col0);
    // A product that adds into C (a weight gradient, summed over the blocks) ends by
    // reading its tile of C, which for the 256-wide layers (256 KiB a layer) has left the
    // core's caches since the last block: its lines are requested before the chains run.
    // Measured (paper network, steps alternated in one process): backward −13 %.
    if epi.is_some_and(|e| steps_of::<E>(e) & ADD_C != 0) {
        for i in 0..MR {
            let row = cp.add(i * c_rs);
            for j in (0..NV * L::V).step_by(LINE_FLOATS) {
                L::prefetch(row.add(j));
            }
            L::prefetch(row.add(NV * L::V - 1));
        }
    }
    let mut acc = [[L::zero(); NV]; MR];
    if resume {
        for (i, row) in acc.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = L::load(cp.add(i * c_rs + j * L::V));
            }
        }
    }
    for t in terms {
        acc = accumulate::<L, MR, NV>(acc, t, row0, col0);
    }
    match epi {
        Some(epi) => finish::<L, MR, NV, E>(acc, row0, col0, c, c_rs, epi),
        None => {
            for (i, row) in acc.iter().enumerate() {
                for (j, v) in row.iter().enumerate() {
                    L::store(cp.add(i * c_rs + j * L::V), *v);
                }
            }
        }
    }
}

/// The epilogue steps a tile compiled for `E` runs: `E` itself, a constant for every `E`
/// but [`DYNAMIC`] (so the untaken steps compile away), else `epi`'s own.
#[inline(always)]
fn steps_of<const E: u8>(epi: &Epilogue) -> u8 {
    if E == DYNAMIC {
        epi.steps()
    } else {
        E
    }
}

/// Floats in a 64-byte cache line.
const LINE_FLOATS: usize = 16;

/// Steps along k by which a product reading A down its columns asks for A's lines ahead.
const A_AHEAD: usize = 8;

/// Term `t`'s chains over k for one tile. A product that reads A down its columns (a
/// weight gradient, `Xᵀ·G` over a block's rows) takes one line of A a step, rows `a_ks`
/// apart; at 256 wide they fall into 4 of L1's 64 sets, do not stay there from one tile
/// to the next, and are asked for [`A_AHEAD`] steps early. The threshold is B's for its
/// panel copy ([`PACK_MIN_STRIDE`]), for the same reason. Measured (paper network, steps
/// alternated in one process, with C's prefetch on): backward −4 to −6 %.
#[inline(always)]
unsafe fn accumulate<L: Lanes, const MR: usize, const NV: usize>(
    acc: [[L::F; NV]; MR],
    t: &Op,
    row0: usize,
    col0: usize,
) -> [[L::F; NV]; MR] {
    if t.a_rs == 1 && t.a_ks >= PACK_MIN_STRIDE {
        chains::<L, MR, NV, true>(acc, t, row0, col0)
    } else {
        chains::<L, MR, NV, false>(acc, t, row0, col0)
    }
}

// Indexed loops on purpose: with constant indices after unrolling, the accumulators stay
// in registers (iterator forms here left them in a stack array, stored every step).
#[allow(clippy::needless_range_loop)]
#[inline(always)]
unsafe fn chains<L: Lanes, const MR: usize, const NV: usize, const PREFETCH_A: bool>(
    mut acc: [[L::F; NV]; MR],
    t: &Op,
    row0: usize,
    col0: usize,
) -> [[L::F; NV]; MR] {
    let mut a = t.a.add(row0 * t.a_rs);
    let mut b = t.b.wrapping_add(col0);
    let (a_rs, a_ks, b_rs, b_vs) = (t.a_rs, t.a_ks, t.b_rs, t.b_vs);
    for _ in 0..t.k {
        if PREFETCH_A {
            // Past A's last row for the last steps: a hint, never read (wrapping, no UB).
            L::prefetch(a.wrapping_add(A_AHEAD * a_ks));
        }
        let mut bv = [L::zero(); NV];
        for j in 0..NV {
            bv[j] = L::load(b.add(j * b_vs));
        }
        for i in 0..MR {
            let av = L::splat(*a.add(i * a_rs));
            for j in 0..NV {
                acc[i][j] = L::fma(av, bv[j], acc[i][j]);
            }
        }
        a = a.add(a_ks);
        b = b.add(b_rs);
    }
    acc
}

#[allow(clippy::needless_range_loop)]
#[inline(always)]
unsafe fn finish<L: Lanes, const MR: usize, const NV: usize, const E: u8>(
    mut acc: [[L::F; NV]; MR],
    row0: usize,
    col0: usize,
    c: *mut f32,
    c_rs: usize,
    epi: &Epilogue,
) {
    let steps = steps_of::<E>(epi);
    let on = |bit: u8| steps & bit != 0;
    let cp = c.add(row0 * c_rs + col0);
    for i in 0..MR {
        for j in 0..NV {
            let at = cp.add(i * c_rs + j * L::V);
            let mut v = acc[i][j];
            if on(ADD_C) {
                v = L::add(L::load(at), v);
            }
            if on(BIAS) {
                v = L::add(v, L::load(epi.bias.add(col0 + j * L::V)));
            }
            if on(RELU) {
                v = L::relu(v);
            }
            if on(MASK) {
                let y = L::load(epi.mask.add((row0 + i) * epi.mask_rs + col0 + j * L::V));
                v = L::keep_where_positive(v, y);
            }
            L::store(at, v);
            acc[i][j] = v;
        }
    }
    if on(SUMS) {
        for j in 0..NV {
            let sp = epi.col_sums.add(col0 + j * L::V);
            let mut s = L::load(sp);
            for i in 0..MR {
                s = L::add(s, acc[i][j]);
            }
            L::store(sp, s);
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{Epilogue, Lanes, Term};
    use crate::field::simd;
    use std::arch::x86_64::*;

    pub(super) struct Avx512;
    pub(super) struct Avx2;

    impl Lanes for Avx512 {
        const V: usize = 16;
        const NV_MAX: usize = 4;
        const PACK_B: bool = false;
        type F = __m512;
        #[inline(always)]
        unsafe fn zero() -> __m512 {
            _mm512_setzero_ps()
        }
        #[inline(always)]
        unsafe fn splat(x: f32) -> __m512 {
            _mm512_set1_ps(x)
        }
        #[inline(always)]
        unsafe fn load(p: *const f32) -> __m512 {
            _mm512_loadu_ps(p)
        }
        #[inline(always)]
        unsafe fn store(p: *mut f32, v: __m512) {
            _mm512_storeu_ps(p, v)
        }
        #[inline(always)]
        unsafe fn prefetch(p: *const f32) {
            _mm_prefetch::<_MM_HINT_T0>(p as *const i8)
        }
        #[inline(always)]
        unsafe fn fma(a: __m512, b: __m512, c: __m512) -> __m512 {
            _mm512_fmadd_ps(a, b, c)
        }
        #[inline(always)]
        unsafe fn add(a: __m512, b: __m512) -> __m512 {
            _mm512_add_ps(a, b)
        }
        #[inline(always)]
        unsafe fn relu(a: __m512) -> __m512 {
            // maxps returns its second operand unless the first is greater: NaN, -0 → +0.
            _mm512_max_ps(a, _mm512_setzero_ps())
        }
        #[inline(always)]
        unsafe fn keep_where_positive(g: __m512, y: __m512) -> __m512 {
            let keep = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(y, _mm512_setzero_ps());
            _mm512_maskz_mov_ps(keep, g)
        }
    }

    impl Lanes for Avx2 {
        const V: usize = 8;
        const NV_MAX: usize = 2;
        const PACK_B: bool = true;
        type F = __m256;
        #[inline(always)]
        unsafe fn zero() -> __m256 {
            _mm256_setzero_ps()
        }
        #[inline(always)]
        unsafe fn splat(x: f32) -> __m256 {
            _mm256_set1_ps(x)
        }
        #[inline(always)]
        unsafe fn load(p: *const f32) -> __m256 {
            _mm256_loadu_ps(p)
        }
        #[inline(always)]
        unsafe fn store(p: *mut f32, v: __m256) {
            _mm256_storeu_ps(p, v)
        }
        #[inline(always)]
        unsafe fn prefetch(p: *const f32) {
            _mm_prefetch::<_MM_HINT_T0>(p as *const i8)
        }
        #[inline(always)]
        unsafe fn fma(a: __m256, b: __m256, c: __m256) -> __m256 {
            _mm256_fmadd_ps(a, b, c)
        }
        #[inline(always)]
        unsafe fn add(a: __m256, b: __m256) -> __m256 {
            _mm256_add_ps(a, b)
        }
        #[inline(always)]
        unsafe fn relu(a: __m256) -> __m256 {
            _mm256_max_ps(a, _mm256_setzero_ps())
        }
        #[inline(always)]
        unsafe fn keep_where_positive(g: __m256, y: __m256) -> __m256 {
            _mm256_and_ps(g, _mm256_cmp_ps::<_CMP_GT_OQ>(y, _mm256_setzero_ps()))
        }
    }

    #[target_feature(enable = "avx512f,avx512dq,avx512vl,fma")]
    pub(super) unsafe fn gemm_avx512(
        m: usize,
        n: usize,
        terms: &[Term],
        c: *mut f32,
        c_rs: usize,
        epi: &Epilogue,
    ) {
        super::gemm_lanes::<Avx512>(m, n, terms, c, c_rs, epi)
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn gemm_avx2(
        m: usize,
        n: usize,
        terms: &[Term],
        c: *mut f32,
        c_rs: usize,
        epi: &Epilogue,
    ) {
        super::gemm_lanes::<Avx2>(m, n, terms, c, c_rs, epi)
    }

    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx512f,avx512dq,avx512vl,fma")]
    pub(super) unsafe fn head_avx512(
        rows: usize,
        k: usize,
        outs: usize,
        x: *const f32,
        x_rs: usize,
        w: *const f32,
        bias: *const f32,
        out: *mut f32,
        out_rs: usize,
    ) {
        let group = |r0, o| head16(r0, k, o, x, x_rs, w, bias, out, out_rs);
        row_groups::<16>(rows, k, outs, x, x_rs, w, bias, out, out_rs, group)
    }

    /// The head in groups of R rows, output by output, by `group(r0, o)`; the rows past the
    /// last whole group by the portable form.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    unsafe fn row_groups<const R: usize>(
        rows: usize,
        k: usize,
        outs: usize,
        x: *const f32,
        x_rs: usize,
        w: *const f32,
        bias: *const f32,
        out: *mut f32,
        out_rs: usize,
        group: impl Fn(usize, usize),
    ) {
        let full = rows / R * R;
        for r0 in (0..full).step_by(R) {
            for o in 0..outs {
                group(r0, o);
            }
        }
        let rest = rows - full;
        let (x, out) = (x.add(full * x_rs), out.add(full * out_rs));
        super::head_impl(rest, k, outs, x, x_rs, w, bias, out, out_rs)
    }

    /// Output `o` of rows r0..r0+16: each row's 16 partial sums in one register (the same
    /// chains as `head_impl`), then the pairwise tree of all 16 rows at once by shuffles,
    /// each stage adding the same pairs as the scalar tree (lanes l and l+8, l and l+4, then
    /// (0, 2) and (1, 3), then the two halves): the same bits, a fifth of the instructions.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    unsafe fn head16(
        r0: usize,
        k: usize,
        o: usize,
        x: *const f32,
        x_rs: usize,
        w: *const f32,
        bias: *const f32,
        out: *mut f32,
        out_rs: usize,
    ) {
        let wo = w.add(o * k);
        let mut p = [_mm512_setzero_ps(); 16];
        for c in (0..k).step_by(16) {
            let wc = _mm512_loadu_ps(wo.add(c));
            for (r, acc) in p.iter_mut().enumerate() {
                let xc = _mm512_loadu_ps(x.add((r0 + r) * x_rs + c));
                *acc = _mm512_fmadd_ps(xc, wc, *acc);
            }
        }
        // Stage 1, lanes l + (l + 8): rows 2t, 2t+1 → h[t] (lanes 0..8 row 2t, 8..16 2t+1).
        let h: [__m512; 8] = simd::lanes(|t| {
            let (a, b) = (p[2 * t], p[2 * t + 1]);
            let lo = _mm512_shuffle_f32x4::<0b01_00_01_00>(a, b);
            let hi = _mm512_shuffle_f32x4::<0b11_10_11_10>(a, b);
            _mm512_add_ps(lo, hi)
        });
        // Stage 2, l + (l + 4): 128-bit lane i of q[m] is row 4m + i.
        let q: [__m512; 4] = simd::lanes(|m| {
            let (a, b) = (h[2 * m], h[2 * m + 1]);
            let lo = _mm512_shuffle_f32x4::<0b10_00_10_00>(a, b);
            let hi = _mm512_shuffle_f32x4::<0b11_01_11_01>(a, b);
            _mm512_add_ps(lo, hi)
        });
        // Stage 3, (q0 + q2, q1 + q3): lane i of e[t] holds rows 8t + i, then 8t + 4 + i.
        let e: [__m512; 2] = simd::lanes(|t| {
            let (a, b) = (q[2 * t], q[2 * t + 1]);
            let lo = _mm512_shuffle_ps::<0b01_00_01_00>(a, b);
            let hi = _mm512_shuffle_ps::<0b11_10_11_10>(a, b);
            _mm512_add_ps(lo, hi)
        });
        // Stage 4, e0 + e1: element 4i + j is row 4j + i; then the bias.
        let lo = _mm512_shuffle_ps::<0b10_00_10_00>(e[0], e[1]);
        let hi = _mm512_shuffle_ps::<0b11_01_11_01>(e[0], e[1]);
        let f = _mm512_add_ps(lo, hi);
        let rows_in_order = _mm512_setr_epi32(0, 4, 8, 12, 1, 5, 9, 13, 2, 6, 10, 14, 3, 7, 11, 15);
        let f = _mm512_permutexvar_ps(rows_in_order, f);
        let f = _mm512_add_ps(f, _mm512_set1_ps(*bias.add(o)));
        let at = out.add(r0 * out_rs + o);
        if out_rs == 1 {
            _mm512_storeu_ps(at, f);
        } else {
            let mut v = [0f32; 16];
            _mm512_storeu_ps(v.as_mut_ptr(), f);
            for (r, &val) in v.iter().enumerate() {
                *at.add(r * out_rs) = val;
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn head_avx2(
        rows: usize,
        k: usize,
        outs: usize,
        x: *const f32,
        x_rs: usize,
        w: *const f32,
        bias: *const f32,
        out: *mut f32,
        out_rs: usize,
    ) {
        let group = |r0, o| head4(r0, k, o, x, x_rs, w, bias, out, out_rs);
        row_groups::<4>(rows, k, outs, x, x_rs, w, bias, out, out_rs, group)
    }

    /// Output `o` of rows r0..r0+4 with AVX2: each row's 16 partial sums in two registers
    /// (the same chains as `head_impl`), then the pairwise tree of the four rows at once
    /// by shuffles, each stage adding the same pairs as the scalar tree (lanes l and l+8,
    /// l and l+4, then (0, 2) and (1, 3), then the two): the same bits.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    unsafe fn head4(
        r0: usize,
        k: usize,
        o: usize,
        x: *const f32,
        x_rs: usize,
        w: *const f32,
        bias: *const f32,
        out: *mut f32,
        out_rs: usize,
    ) {
        let wo = w.add(o * k);
        let mut lo = [_mm256_setzero_ps(); 4];
        let mut hi = [_mm256_setzero_ps(); 4];
        for c in (0..k).step_by(16) {
            let (wl, wh) = (_mm256_loadu_ps(wo.add(c)), _mm256_loadu_ps(wo.add(c + 8)));
            for r in 0..4 {
                let xr = x.add((r0 + r) * x_rs + c);
                lo[r] = _mm256_fmadd_ps(_mm256_loadu_ps(xr), wl, lo[r]);
                hi[r] = _mm256_fmadd_ps(_mm256_loadu_ps(xr.add(8)), wh, hi[r]);
            }
        }
        // Lanes l + (l + 8): h[r] lane l of row r.
        let h: [__m256; 4] = simd::lanes(|r| _mm256_add_ps(lo[r], hi[r]));
        // l + (l + 4): q[t] holds rows 2t (lanes 0..4) and 2t + 1 (lanes 4..8).
        let q: [__m256; 2] = simd::lanes(|t| {
            let (a, b) = (h[2 * t], h[2 * t + 1]);
            let low = _mm256_permute2f128_ps::<0x20>(a, b);
            let high = _mm256_permute2f128_ps::<0x31>(a, b);
            _mm256_add_ps(low, high)
        });
        // (q0 + q2, q1 + q3): lanes [e0 e1] of rows 0, 2 in the lower half, 1, 3 upper.
        let e = _mm256_add_ps(
            _mm256_shuffle_ps::<0b01_00_01_00>(q[0], q[1]),
            _mm256_shuffle_ps::<0b11_10_11_10>(q[0], q[1]),
        );
        // e0 + e1: lanes 0, 1, 4, 5 hold rows 0, 2, 1, 3.
        let f = _mm256_add_ps(
            _mm256_shuffle_ps::<0b10_00_10_00>(e, e),
            _mm256_shuffle_ps::<0b11_01_11_01>(e, e),
        );
        let sums = _mm256_add_ps(f, _mm256_set1_ps(*bias.add(o)));
        let mut lanes = [0f32; 8];
        _mm256_storeu_ps(lanes.as_mut_ptr(), sums);
        for (r, lane) in [0, 4, 1, 5].into_iter().enumerate() {
            *out.add((r0 + r) * out_rs + o) = lanes[lane];
        }
    }
}
