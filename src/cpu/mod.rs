//! The CPU kernels: the hand-written vector code of the crate, below `field/`, behind a
//! safe, slice-based front (this file).
//!
//! - [`gemm`] and [`head`]: the register-tiled products and the narrow heads of the fully
//!   fused MLP (`crate::field::fused`), with [`to_groups`], the weights' layout;
//! - [`sin_cos_slice`]: sine and cosine of many arguments (the batched encoders);
//! - [`octave_rows`]: the octave features of PE and IPE, written into the encoders' rows;
//! - the instruction set they run on ([`Isa`], [`best`], [`available`], [`detected`],
//!   [`with_isa`]).
//!
//! Inside: `isa` detects the instruction set; `lanes` is the one lane trait (a vector of
//! f32 lanes and its operations) the products' tiles are written over; `gemm`, `sincos`
//! and `octaves` hold each kernel family once, generic where the instruction sets share
//! the code; `scalar`, `avx2` and `avx512` hold one instruction set each: its lanes, the
//! kernels only it has, and its entry points, the only functions compiled with its
//! `#[target_feature]`s (everything they call is `#[inline(always)]` into them).
//!
//! Dispatch: every front function checks its arguments (lengths, strides, shapes) with
//! asserts, then names its kernel to `dispatch!`, which asserts that the instruction set
//! runs on this CPU and calls that set's entry point of the same name: one scheme for every
//! family. Nothing above this module needs `unsafe` to run a kernel.
//!
//! Every instruction set computes each output with the same IEEE operations in the same
//! order: the choice changes the speed, never the bits (the tests compare them).

#![deny(clippy::undocumented_unsafe_blocks, clippy::missing_safety_doc)]

mod isa;

pub use isa::{available, best, detected, with_isa, Isa};

/// `dispatch!(isa, kernel(args…))`: asserts that `isa` runs on this CPU, then calls
/// `kernel` of that instruction set's file (`avx512::kernel`, `avx2::kernel` or
/// `scalar::kernel`, each an `unsafe fn` of the same signature). The caller has checked the
/// kernel's other preconditions (its `# Safety`).
macro_rules! dispatch {
    ($isa:expr, $kernel:ident($($arg:expr),* $(,)?)) => {{
        let isa: Isa = $isa;
        assert!(isa <= best(), "{isa:?} does not run on this CPU");
        match isa {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => {
                // SAFETY: AVX-512 runs on this CPU (asserted above); the caller checked the
                // rest of the kernel's contract.
                unsafe { avx512::$kernel($($arg),*) }
            }
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => {
                // SAFETY: AVX2 and FMA run on this CPU (asserted above); the caller checked
                // the rest of the kernel's contract.
                unsafe { avx2::$kernel($($arg),*) }
            }
            _ => {
                // SAFETY: portable code; the caller checked the kernel's contract.
                unsafe { scalar::$kernel($($arg),*) }
            }
        }
    }};
}

mod gemm;
mod lanes;
mod octaves;
mod sincos;

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;
mod scalar;

use gemm::{RawEpilogue, RawTerm, MAX_TERMS};

pub use gemm::{to_groups, COLUMN_MULTIPLE, GROUP};
pub(crate) use octaves::{OctaveLayout, MAX_OCTAVES};
pub use sincos::{
    damping_f64_of, flush_subnormal, safe_sin_cos, sin_cos_f64_of, SIN_COS_VECTOR_LIMIT,
};

// ------------------------------------------------------------------ products

/// One product term `A (m×k) · B (k×n)` of [`gemm`]: `A[i][kk]` at `a[i·a_rs + kk·a_ks]`,
/// `B[kk][j]` at `b[kk·b_rs + j]`, or, with `b_grouped`, B in the layout of [`to_groups`]
/// (`b_rs` unused). Strides are in elements.
#[derive(Clone, Copy, Debug)]
pub struct Term<'a> {
    pub a: &'a [f32],
    pub a_rs: usize,
    pub a_ks: usize,
    pub b: &'a [f32],
    pub b_rs: usize,
    pub b_grouped: bool,
    pub k: usize,
}

/// What [`gemm`] does to each output element `acc` after the products, in this order:
/// `acc = C + acc` (add_c), `+ bias[j]`, `max(·, 0)` (relu; NaN → 0), `0 unless
/// mask[i·mask_rs + j] > 0`; then it is stored to C and added to `col_sums[j]` (rows in
/// order). `None` switches a step off.
#[derive(Debug)]
pub struct Epilogue<'a> {
    pub add_c: bool,
    pub bias: Option<&'a [f32]>,
    pub relu: bool,
    pub mask: Option<&'a [f32]>,
    pub mask_rs: usize,
    pub col_sums: Option<&'a mut [f32]>,
}

impl Epilogue<'_> {
    /// Store the products as they are.
    pub const STORE: Epilogue<'static> = Epilogue {
        add_c: false,
        bias: None,
        relu: false,
        mask: None,
        mask_rs: 0,
        col_sums: None,
    };
}

/// Elements from the first to the last of `rows` rows `rs` apart of `cols` elements `cs`
/// apart (0 when there are none); panics where that overflows.
fn span(rows: usize, rs: usize, cols: usize, cs: usize) -> usize {
    if rows == 0 || cols == 0 {
        return 0;
    }
    (rows - 1)
        .checked_mul(rs)
        .and_then(|r| r.checked_add((cols - 1).checked_mul(cs)?))
        .and_then(|s| s.checked_add(1))
        .expect("cpu: strides overflow")
}

/// `C (m×n) = epilogue(Σ_terms A·B)` with `C[i][j]` at `c[i·c_rs + j]`, on `isa` (one of
/// [`available`]). Each output is one chain of fused multiply-adds over the terms' k in
/// order, from 0, then the epilogue's steps in their order: the same bits on every
/// instruction set.
///
/// Panics unless `n` is a multiple of [`COLUMN_MULTIPLE`], there are 1 to 4 terms of k ≥ 1
/// each, and every slice holds the elements its strides reach for these sizes (the
/// epilogue's: `bias[j]`, `mask[i·mask_rs + j]`, `col_sums[j]` for i < m, j < n).
#[allow(clippy::too_many_arguments)]
pub fn gemm(
    isa: Isa,
    m: usize,
    n: usize,
    terms: &[Term],
    c: &mut [f32],
    c_rs: usize,
    epi: Epilogue,
) {
    assert!(
        n.is_multiple_of(COLUMN_MULTIPLE),
        "cpu::gemm: {n} columns, not a multiple of {COLUMN_MULTIPLE}"
    );
    assert!(
        (1..=MAX_TERMS).contains(&terms.len()),
        "cpu::gemm: {} terms, 1 to {MAX_TERMS}",
        terms.len()
    );
    assert!(c.len() >= span(m, c_rs, n, 1), "cpu::gemm: C too short");
    if m == 0 || n == 0 {
        return;
    }
    let raw = |t: &Term| {
        assert!(t.k >= 1, "cpu::gemm: a term of k = 0");
        assert!(
            t.a.len() >= span(m, t.a_rs, t.k, t.a_ks),
            "cpu::gemm: A too short"
        );
        let b_reach = if t.b_grouped {
            t.k.checked_mul(n).expect("cpu: sizes overflow")
        } else {
            span(t.k, t.b_rs, n, 1)
        };
        assert!(t.b.len() >= b_reach, "cpu::gemm: B too short");
        RawTerm {
            a: t.a.as_ptr(),
            a_rs: t.a_rs,
            a_ks: t.a_ks,
            b: t.b.as_ptr(),
            b_rs: t.b_rs,
            b_grouped: t.b_grouped,
            k: t.k,
        }
    };
    let mut raws = [raw(&terms[0]); MAX_TERMS];
    for (r, t) in raws.iter_mut().zip(terms).skip(1) {
        *r = raw(t);
    }
    let bias = epi.bias.map_or(std::ptr::null(), |b| {
        assert!(b.len() >= n, "cpu::gemm: bias too short");
        b.as_ptr()
    });
    let mask = epi.mask.map_or(std::ptr::null(), |y| {
        assert!(
            y.len() >= span(m, epi.mask_rs, n, 1),
            "cpu::gemm: mask too short"
        );
        y.as_ptr()
    });
    let col_sums = epi.col_sums.map_or(std::ptr::null_mut(), |s| {
        assert!(s.len() >= n, "cpu::gemm: column sums too short");
        s.as_mut_ptr()
    });
    let raw_epi = RawEpilogue {
        add_c: epi.add_c,
        bias,
        relu: epi.relu,
        mask,
        mask_rs: epi.mask_rs,
        col_sums,
    };
    // The operands are shared borrows and C and the column sums unique ones: C overlaps
    // no operand.
    let terms = &raws[..terms.len()];
    dispatch!(isa, gemm(m, n, terms, c.as_mut_ptr(), c_rs, &raw_epi))
}

/// `out[r·out_rs + o] = bias[o] + Σ_kk x[r·x_rs + kk]·w[o·k + kk]` for r < rows, o < outs:
/// outputs too few for a vector (the density and colour heads), on `isa`. Per row and
/// output, 16 partial sums over kk ≡ l (mod 16) then a fixed pairwise tree, the same bits
/// on every instruction set.
///
/// Panics unless `k` is a positive multiple of 16 and the slices hold what the strides
/// reach.
#[allow(clippy::too_many_arguments)]
pub fn head(
    isa: Isa,
    rows: usize,
    k: usize,
    outs: usize,
    x: &[f32],
    x_rs: usize,
    w: &[f32],
    bias: &[f32],
    out: &mut [f32],
    out_rs: usize,
) {
    assert!(
        k > 0 && k.is_multiple_of(16),
        "cpu::head: k = {k} is not a multiple of 16"
    );
    assert!(x.len() >= span(rows, x_rs, k, 1), "cpu::head: x too short");
    assert!(
        w.len() >= outs.checked_mul(k).expect("cpu: sizes overflow"),
        "cpu::head: w too short"
    );
    assert!(bias.len() >= outs, "cpu::head: bias too short");
    assert!(
        out.len() >= span(rows, out_rs, outs, 1),
        "cpu::head: out too short"
    );
    if rows == 0 || outs == 0 {
        return;
    }
    let (x, w, b) = (x.as_ptr(), w.as_ptr(), bias.as_ptr());
    dispatch!(
        isa,
        head(rows, k, outs, x, x_rs, w, b, out.as_mut_ptr(), out_rs)
    )
}

// ------------------------------------------------------------------ sine and cosine

/// `s[i], c[i] = sin(x[i]), cos(x[i])` for every element, vectorised.
///
/// Error bound: in f64, x − kπ/2 with k = round(2x/π) is formed by two fused multiply-adds
/// against a two-term split of π/2 (error ≤ 1.2e-16 for |x| ≤ [`SIN_COS_VECTOR_LIMIT`]),
/// and sine and cosine of the remainder r (|r| ≤ π/4 + 2e-7) are Taylor polynomials to r¹⁷
/// and r¹⁸ (truncation ≤ r¹⁹/19! < 9e-20 and r²⁰/20! < 4e-21), evaluated by Horner's
/// rule (≤ 6e-16). So the f64 value is within 8e-16 of the exact sine (cosine) of the f32
/// input, and the f32 result is within half an ulp + 8e-16 of it: the correctly rounded
/// value except where the exact value lies within 8e-16 of a rounding boundary. Beyond the
/// limit, and for non-finite input, the element goes through [`safe_sin_cos`] (libm's
/// exact reduction; (0, 0) for NaN and ±inf). All instruction sets give the same bits.
pub fn sin_cos_slice(x: &[f32], s: &mut [f32], c: &mut [f32]) {
    sin_cos_slice_with(detected(), x, s, c)
}

/// [`sin_cos_slice`] on a chosen instruction set (tests compare them).
pub fn sin_cos_slice_with(isa: Isa, x: &[f32], s: &mut [f32], c: &mut [f32]) {
    assert!(
        s.len() == x.len() && c.len() == x.len(),
        "sin_cos_slice: lengths"
    );
    dispatch!(isa, sin_cos(x, s, c))
}

// ------------------------------------------------------------------ octaves

/// Row i of `out` (at `out[i·stride]`) receives the `bands` octaves of `points[i]`, placed
/// by `layout`, damped by `vars[i]` when given (IPE), on this thread's instruction set
/// ([`detected`]). Nothing else of a row is written.
pub(crate) fn octave_rows(
    points: &[[f32; 3]],
    vars: Option<&[[f32; 3]]>,
    bands: usize,
    out: &mut [f32],
    stride: usize,
    layout: OctaveLayout,
) {
    assert!(
        bands <= MAX_OCTAVES,
        "{bands} octaves: at most {MAX_OCTAVES}"
    );
    assert!(
        vars.is_none_or(|v| v.len() == points.len()),
        "one variance per point"
    );
    assert!(
        layout.is_one_run(bands),
        "octave layout {layout:?}: the features must form one run"
    );
    if let (Some(last), Some(top)) = (points.len().checked_sub(1), bands.checked_sub(1)) {
        let width = layout.sines(top) + layout.cos_offset + 3;
        let reach = last.checked_mul(stride).and_then(|r| r.checked_add(width));
        assert!(
            reach.is_some_and(|reach| out.len() >= reach),
            "octave rows: output too short"
        );
    }
    let isa = detected();
    octaves::with_scratch(|sc| {
        dispatch!(
            isa,
            octave_rows(points, vars, bands, out, stride, layout, sc)
        )
    })
}
