//! Register-tiled matrix products for the fully fused MLP (`crate::field::fused`): each
//! output tile of MR rows × NV vectors is accumulated in registers over every product term,
//! then finished in one pass (bias, ReLU, a mask by another activation's sign, column sums)
//! and stored once, so the narrow layers of the `cpu` network cost their multiply-adds and
//! little else: no separate elementwise pass, no call overhead per layer beyond a few
//! tiles, and no packing but of B's panels where its rows lie far apart (the 256-wide
//! layers, on AVX2). The tiles are written once, generic over the lane trait
//! ([`Lanes`]); each instruction set's file compiles them with its lanes in its entry point
//! (AVX-512: 6×64 tiles, AVX2: 6×16, portable). And the density and colour heads
//! ([`head_impl`], with the vector forms in the instruction sets' files).
//!
//! Each output is one chain of fused multiply-adds over k in order, starting from 0, then
//! the epilogue's additions in a fixed order: every instruction set gives the same bits.
//!
//! Everything here takes raw pointers; [`crate::cpu::gemm`] and [`crate::cpu::head`] are
//! the checked, slice-based front.

use super::lanes::Lanes;

/// One product term `A (m×k) · B (k×n)`: `A[i][kk]` at `a + i·a_rs + kk·a_ks`,
/// `B[kk][j]` at `b + kk·b_rs + j`, or, with `b_grouped`, in the layout of [`to_groups`]
/// (`b_rs` unused). Strides are in elements. Built by [`crate::cpu::gemm`] from a checked
/// [`crate::cpu::Term`].
#[derive(Clone, Copy, Debug)]
pub(super) struct RawTerm {
    pub(super) a: *const f32,
    pub(super) a_rs: usize,
    pub(super) a_ks: usize,
    pub(super) b: *const f32,
    pub(super) b_rs: usize,
    pub(super) b_grouped: bool,
    pub(super) k: usize,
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
    fn of(t: &RawTerm, col0: usize, v: usize) -> Op {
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
/// Null pointers switch a step off. Built by [`crate::cpu::gemm`] from a checked
/// [`crate::cpu::Epilogue`].
#[derive(Clone, Copy, Debug)]
pub(super) struct RawEpilogue {
    pub(super) add_c: bool,
    pub(super) bias: *const f32,
    pub(super) relu: bool,
    pub(super) mask: *const f32,
    pub(super) mask_rs: usize,
    pub(super) col_sums: *mut f32,
}

impl RawEpilogue {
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

/// `out[r][o] = bias[o] + Σ_k x[r][k]·w[o][k]` for outputs too few for a vector (the
/// density and colour heads): per row and output, 16 partial sums over k ≡ l (mod 16)
/// then a fixed pairwise tree, the same on every instruction set (their vector forms,
/// `head16` and `head4`, add the same pairs).
///
/// # Safety
/// `x` holds `rows` rows of `k` floats at stride `x_rs`, `w` is `outs`×`k` row-major,
/// `bias` has `outs` floats, `out` holds `rows` rows of `outs` at stride `out_rs` and overlaps
/// no input, and `k` is a multiple of 16 ([`crate::cpu::head`] checks all of it).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) unsafe fn head_impl(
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
///
/// # Safety
/// For these m and n: each term's A addresses `a + i·a_rs + kk·a_ks` and its B every
/// element of its layout (row-major `b + kk·b_rs + j`, or `k·n` floats grouped by
/// [`to_groups`]) for i < m, kk < k, j < n; C holds `c + i·c_rs + j`; the epilogue's non-null
/// pointers hold `bias[j]`, `mask[i·mask_rs + j]` and `col_sums[j]`; C and the column sums
/// overlap no operand; n is a multiple of [`COLUMN_MULTIPLE`], 1 to [`MAX_TERMS`] terms, each
/// with k ≥ 1; and `L`'s instruction set runs on this CPU. [`crate::cpu::gemm`] checks all
/// of it.
#[inline(always)]
pub(super) unsafe fn gemm_lanes<L: Lanes>(
    m: usize,
    n: usize,
    terms: &[RawTerm],
    c: *mut f32,
    c_rs: usize,
    epi: &RawEpilogue,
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

/// # Safety
/// As [`gemm_lanes`].
#[inline(always)]
unsafe fn panels<L: Lanes, const E: u8>(
    m: usize,
    n: usize,
    terms: &[RawTerm],
    c: *mut f32,
    c_rs: usize,
    epi: &RawEpilogue,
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
pub(super) const MAX_TERMS: usize = 4;

thread_local! {
    /// This thread's copy of the B panel being swept ([`panel`]), reused between calls.
    static PANEL: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// This thread's panel buffer with room for `floats` from a 64-byte boundary. Valid until
/// the thread's next call: [`gemm_lanes`] is not re-entered on one thread.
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
///
/// # Safety
/// As [`gemm_lanes`], for the columns `col0..col0 + NV·V` (within n; `col0` a multiple
/// of [`GROUP`]).
// No closures here: they would not inherit the caller's target features.
#[inline(always)]
unsafe fn panel<L: Lanes, const NV: usize, const MR: usize, const E: u8>(
    m: usize,
    col0: usize,
    terms: &[RawTerm],
    c: *mut f32,
    c_rs: usize,
    epi: &RawEpilogue,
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
///
/// # Safety
/// `t` reads its panel at `col0` within its operand as [`gemm_lanes`] requires, and `at`
/// holds `t.k·NV·V` writable floats (this thread's [`panel_buffer`]) that overlap nothing
/// `t` reads; `L`'s instruction set runs on this CPU.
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
///
/// # Safety
/// As [`panel`], for `terms` that read the panel (its own terms or their B copied by
/// [`pack_b`]); with `resume`, C's tiles hold the chains of an earlier chunk.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn rows<L: Lanes, const NV: usize, const MR: usize, const E: u8>(
    m: usize,
    col0: usize,
    terms: &[Op],
    resume: bool,
    c: *mut f32,
    c_rs: usize,
    epi: Option<&RawEpilogue>,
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
///
/// # Safety
/// As [`rows`], for rows `row0..row0 + MR` (within m).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn tile<L: Lanes, const MR: usize, const NV: usize, const E: u8>(
    row0: usize,
    col0: usize,
    terms: &[Op],
    resume: bool,
    c: *mut f32,
    c_rs: usize,
    epi: Option<&RawEpilogue>,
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
fn steps_of<const E: u8>(epi: &RawEpilogue) -> u8 {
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
///
/// # Safety
/// `t` addresses its rows `row0..row0 + MR` of A and the columns `col0..col0 + NV·V` of
/// its B (as [`gemm_lanes`] requires), and `L`'s instruction set runs on this CPU.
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

/// # Safety
/// As [`accumulate`].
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
        // Wrapping: after the last step these point one step past the term, which can lie
        // beyond A's or B's allocation (a column of A, a slice of B's rows), where `add`
        // would be undefined behaviour. They are never read there.
        a = a.wrapping_add(a_ks);
        b = b.wrapping_add(b_rs);
    }
    acc
}

/// # Safety
/// As [`tile`]: C and the epilogue's non-null pointers hold the tile's elements.
#[allow(clippy::needless_range_loop)]
#[inline(always)]
unsafe fn finish<L: Lanes, const MR: usize, const NV: usize, const E: u8>(
    mut acc: [[L::F; NV]; MR],
    row0: usize,
    col0: usize,
    c: *mut f32,
    c_rs: usize,
    epi: &RawEpilogue,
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

/// The head in groups of R rows, output by output, by `group(r0, o)`; the rows past the
/// last whole group by the portable form.
///
/// # Safety
/// As [`head_impl`] for these arguments, and `group(r0, o)` is sound for every whole group
/// of R rows from `r0` and every output `o` (an instruction set's group of its file,
/// called from that set's entry point).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) unsafe fn row_groups<const R: usize>(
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
    head_impl(rest, k, outs, x, x_rs, w, bias, out, out_rs)
}
