//! The octave features of PE and IPE, sin(2^l·p) and cos(2^l·p) for l < L of 3-vectors p,
//! written straight into the encoders' rows (`crate::field::encoding`).
//!
//! Each point's sines and cosines of its three coordinates, once, in f64
//! ([`super::sincos::sin_cos_f64`]), then every higher octave by the double-angle step in
//! f64, (c + i·s)²: sin 2θ = 2·s·c,
//! cos 2θ = (c − s)(c + s). A squaring doubles the relative error of the complex value
//! c + i·s and adds at most 3.3e-16 of rounding, so with the base pair within 8e-16, octave
//! l is within 2^l·1.2e-15 of the exact sine (cosine) of 2^l·p (4e-11 at l = 15, against
//! an f32 half-ulp of 3e-8 near 1), and its f32 value within half an ulp + 2^l·1.2e-15.
//! A point's three sines and three cosines of an octave sit in two vectors of f64 lanes, a
//! sine and its cosine at the same lane (with AVX-512, two points to a vector), stepped
//! beside other points' (independent chains), and the results go to the row as two stores
//! of four, whose fourth lane lands on a position written later (masked to three in the
//! top band only): no scatter through a band-major buffer (whose three-value reads stalled
//! on the vector stores before them). With AVX2 (no masked stores of three), a vector
//! holds one coordinate of four points, two vectors eight; a group of eight points'
//! features goes to a feature-major buffer in the order of a row's positions, then to the
//! rows eight features at a time by an in-register 8×8 transpose, one store a row.
//!
//! IPE's damping e^{−4^l·σ²/2} is evaluated for a whole block of points first (its 48
//! lanes stepped together, so that their exps' chains overlap; by [`super::sincos::damping_lanes`]
//! every fourth band and by squarings between, within 7e-13 relative), then multiplied in
//! f64 before the one rounding to f32.
//!
//! A coordinate beyond [`super::SIN_COS_VECTOR_LIMIT`] (or not finite) takes
//! [`super::safe_sin_cos`] of each 2^l·p formed in f32, as the single-argument path does. All
//! instruction sets give the same bits (the same IEEE operations per lane).
//!
//! The block walk, the dampings and the portable form's per-coordinate step are here,
//! generic over the two strategies ([`BlockBands`], [`PointBands`]); each instruction set's
//! file implements its strategy (AVX2: a whole block coordinate-major, transposed into the
//! rows; AVX-512: two points to a vector; portable: coordinate by coordinate) and compiles
//! [`rows_impl`] in its entry point. [`crate::cpu::octave_rows`] is the checked front.

use super::lanes::from_fn;
use super::sincos::{damping_lanes, flush_subnormal, needs_libm, safe_sin_cos, sin_cos_f64};

/// Where band l's three sines and three cosines go in a row: sines at `first + l·step`,
/// cosines `cos_offset` after them; the 6·bands features form one run from `first`
/// ([`OctaveLayout::is_one_run`]).
#[derive(Clone, Copy, Debug)]
pub(crate) struct OctaveLayout {
    pub first: usize,
    pub step: usize,
    pub cos_offset: usize,
}

impl OctaveLayout {
    pub(super) fn sines(&self, l: usize) -> usize {
        self.first + l * self.step
    }

    /// Whether the 6·bands features form one run from `first`: PE's layout (a band's three
    /// sines, then its three cosines) or IPE's (every band's sines, then the cosines).
    pub(super) fn is_one_run(&self, bands: usize) -> bool {
        (self.step == 6 && self.cos_offset == 3) || (self.step == 3 && self.cos_offset == 3 * bands)
    }
}

/// Points per block: their dampings (16 bands × 3 coordinates each) fit a few KiB.
pub(super) const BLOCK: usize = 16;
const _: () = assert!(
    BLOCK <= 32,
    "a block's points beyond the vector path fit a u32"
);
/// A band's dampings of a block, one spare lane at the end: a point's three are read as
/// four (the fourth multiplies a lane that is never kept).
pub(super) const DAMP_ROW: usize = 3 * BLOCK + 1;
/// A damping below 2^-128 leaves nothing of a band: the double-angle values stay within
/// 2^15·1.2e-15 of the unit circle, so the damped product is below 2^-127 and rounds
/// to a subnormal f32 or zero, which the flush makes +0. Bands whose dampings are all
/// below it (IPE's top bands at coarse footprints) are written as +0 without their steps.
pub(super) const NEGLIGIBLE_DAMPING: f64 = f64::from_bits((1023 - 128) << 52);
/// Bands at most.
pub(crate) const MAX_OCTAVES: usize = 16;
/// Points whose octaves are stepped together.
const GROUP: usize = 4;
/// IPE's damping is evaluated by `exp` every this many bands, and as the fourth power of
/// the band below in between: a fourth power multiplies the relative error by 4 (plus two
/// roundings), so from the exp's 1e-14 three steps stay within 7e-13 relative — far below
/// f32's resolution — at a quarter of the exps (which were a third of IPE's time).
pub(super) const EXACT_DAMPING_EVERY: usize = 4;

/// The bands of a block's points from their base pairs and dampings in the scratch (point
/// i's row at `rows + i·stride`), as if each coordinate went through [`coordinate_bands`].
pub(super) trait BlockBands {
    /// Whether the scratch's arrays hold a block coordinate by coordinate (`k·BLOCK + i`)
    /// rather than point by point (`3i + k`).
    const COORDINATE_MAJOR: bool;

    /// Whether the implementation takes the dampings between the exact bands as fourth
    /// powers itself, in registers as it steps the bands (the scratch then holds only the
    /// exact bands'): the table's band-by-band squarings were a chain of stores and loads.
    const CHAINS_DAMPINGS: bool = false;

    /// Where coordinate k of the block's point i sits in the scratch's flattened arrays.
    #[inline(always)]
    fn lane(i: usize, k: usize) -> usize {
        if Self::COORDINATE_MAJOR {
            k * BLOCK + i
        } else {
            3 * i + k
        }
    }

    /// The block's first `n` points; those not in `vector_path` (the block's indices of
    /// the points with every coordinate on the vector path) may be written with any value,
    /// as they are overwritten after.
    ///
    /// # Safety
    /// Each of the n rows holds every position `layout` places for these bands, the rows
    /// are disjoint, and the implementation's instruction set runs on this CPU.
    #[allow(clippy::too_many_arguments)]
    unsafe fn block(
        sc: &mut Scratch,
        damped: bool,
        n: usize,
        vector_path: &[usize],
        bands: usize,
        rows: *mut f32,
        stride: usize,
        layout: OctaveLayout,
    );
}

/// A block by [`PointBands`]: the points of the vector path in groups of GROUP, the rest
/// one by one.
pub(super) struct ByPoints<P>(std::marker::PhantomData<P>);

impl<P: PointBands> BlockBands for ByPoints<P> {
    const COORDINATE_MAJOR: bool = false;

    #[inline(always)]
    unsafe fn block(
        sc: &mut Scratch,
        damped: bool,
        _n: usize,
        vector_path: &[usize],
        bands: usize,
        rows: *mut f32,
        stride: usize,
        layout: OctaveLayout,
    ) {
        let Scratch { sd, cd, damp, .. } = sc;
        let pair = |i: usize| {
            let j = Self::lane(i, 0);
            (
                [sd[j], sd[j + 1], sd[j + 2]],
                [cd[j], cd[j + 1], cd[j + 2]],
                j,
            )
        };
        let mut chunks = vector_path.chunks_exact(GROUP);
        for g in &mut chunks {
            let parts: [_; GROUP] = from_fn(|q| pair(g[q]));
            let rows = from_fn(|q| rows.add(g[q] * stride));
            let (s, c, j) = (
                from_fn(|q| parts[q].0),
                from_fn(|q| parts[q].1),
                from_fn(|q| parts[q].2),
            );
            P::bands::<GROUP>(s, c, damped, damp, j, bands, rows, layout);
        }
        for &i in chunks.remainder() {
            let (s, c, j) = pair(i);
            let row = rows.add(i * stride);
            P::bands::<1>([s], [c], damped, damp, [j], bands, [row], layout);
        }
    }
}

/// The bands of G points at once (independent chains of double-angle steps, so that their
/// latencies overlap): point g has base pair `s[g][k]`, `c[g][k]` (sine, cosine of its
/// coordinate k), dampings at `damp[l][j[g] + k]` when `damped`, and its row at `row[g]`.
pub(super) trait PointBands {
    /// # Safety
    /// Each row holds every position `layout` places for these bands, the rows are
    /// disjoint, and the implementation's instruction set runs on this CPU.
    #[allow(clippy::too_many_arguments)]
    unsafe fn bands<const G: usize>(
        s: [[f64; 3]; G],
        c: [[f64; 3]; G],
        damped: bool,
        damp: &[[f64; DAMP_ROW]; MAX_OCTAVES],
        j: [usize; G],
        bands: usize,
        row: [*mut f32; G],
        layout: OctaveLayout,
    );
}

/// One coordinate's bands from its base pair (s, c) by the double-angle step, band l's
/// pair rounded (damped by `damp(l)` when `damped`) to `row + layout.sines(l)` and
/// `cos_offset` after it; with `libm` (a coordinate beyond the vector path) each band's
/// pair is libm's of 2^l·x formed in f32 instead.
///
/// # Safety
/// `row` holds every position `layout` places for these bands.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) unsafe fn coordinate_bands(
    mut s: f64,
    mut c: f64,
    libm: Option<f32>,
    damped: bool,
    damp: impl Fn(usize) -> f64,
    bands: usize,
    row: *mut f32,
    layout: OctaveLayout,
) {
    for l in 0..bands {
        let (sl, cl) = match libm {
            Some(x) => {
                let (sf, cf) = safe_sin_cos((1u32 << l) as f32 * x);
                (sf as f64, cf as f64)
            }
            None => (s, c),
        };
        let round = |y: f64| {
            if damped {
                flush_subnormal((y * damp(l)) as f32)
            } else {
                y as f32
            }
        };
        let at = row.add(layout.sines(l));
        *at = round(sl);
        *at.add(layout.cos_offset) = round(cl);
        (s, c) = double(s, c);
    }
}

/// The double-angle step (c + i·s)²: (2·s·c, (c − s)(c + s)).
#[inline(always)]
fn double(s: f64, c: f64) -> (f64, f64) {
    (2.0 * s * c, (c - s) * (c + s))
}

/// A group's features feature-major (`[f][g]`: feature f of the group's point g) before
/// their transpose into rows (AVX2), aligned to the 256-bit vectors that write and read it.
#[repr(C, align(32))]
pub(super) struct Features(pub(super) [[f32; 8]; 6 * MAX_OCTAVES]);

/// A block's base pairs and dampings (flattened by [`BlockBands::lane`]) and a group's
/// features, kept per thread: zeroing these 10 KiB on every call (one per ray's block of
/// samples) cost as much as PE's octaves of the block.
pub(super) struct Scratch {
    pub(super) sd: [f64; 3 * BLOCK],
    pub(super) cd: [f64; 3 * BLOCK],
    pub(super) damp: [[f64; DAMP_ROW]; MAX_OCTAVES],
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    pub(super) features: Features,
}

thread_local! {
    static SCRATCH: std::cell::RefCell<Box<Scratch>> = std::cell::RefCell::new(Box::new(Scratch {
        sd: [0.0; 3 * BLOCK],
        cd: [0.0; 3 * BLOCK],
        damp: [[0.0; DAMP_ROW]; MAX_OCTAVES],
        features: Features([[0.0; 8]; 6 * MAX_OCTAVES]),
    }));
}

/// Runs `f` on this thread's scratch (the front, [`crate::cpu::octave_rows`], borrows it
/// once per call).
pub(super) fn with_scratch<R>(f: impl FnOnce(&mut Scratch) -> R) -> R {
    SCRATCH.with(|scratch| f(&mut scratch.borrow_mut()))
}

#[inline(always)]
pub(super) fn rows_impl<P: BlockBands>(
    points: &[[f32; 3]],
    vars: Option<&[[f32; 3]]>,
    bands: usize,
    out: &mut [f32],
    stride: usize,
    layout: OctaveLayout,
    sc: &mut Scratch,
) {
    let damped = vars.is_some();
    for (b, block) in points.chunks(BLOCK).enumerate() {
        let first = b * BLOCK;
        base_pairs(&flatten::<P>(block), &mut sc.sd, &mut sc.cd);
        if let Some(vars) = vars {
            block_dampings(
                &flatten::<P>(&vars[first..first + block.len()]),
                bands,
                P::CHAINS_DAMPINGS,
                &mut sc.damp,
            );
        }
        // The points with every coordinate on the vector path, and (a bit each) the others.
        let (mut vector_path, mut count, mut beyond) = ([0usize; BLOCK], 0, 0u32);
        for (i, p) in block.iter().enumerate() {
            if p.iter().any(|&x| needs_libm(x) != 0) {
                beyond |= 1 << i;
            } else {
                vector_path[count] = i;
                count += 1;
            }
        }
        // SAFETY: `cpu::octave_rows` checked every row's extent, rows of distinct points are
        // disjoint (stride ≥ width), and P's instruction set runs here.
        unsafe {
            let rows = out.as_mut_ptr().add(first * stride);
            let vector_path = &vector_path[..count];
            P::block(
                sc,
                damped,
                block.len(),
                vector_path,
                bands,
                rows,
                stride,
                layout,
            );
        }
        // Then the points beyond the vector path, every position of theirs.
        for (i, p) in block.iter().enumerate() {
            if beyond & (1 << i) != 0 {
                let row = &mut out[(first + i) * stride..];
                let damp_k = |l: usize, k: usize| {
                    damping_of_band(&sc.damp, l, P::lane(i, k), P::CHAINS_DAMPINGS)
                };
                point_with_libm(p, damped, damp_k, bands, row, layout);
            }
        }
    }
}

/// Up to a block of 3-vectors as one array, placed by `P::lane` (zeros after the last).
#[inline(always)]
fn flatten<P: BlockBands>(block: &[[f32; 3]]) -> [f32; 3 * BLOCK] {
    let mut flat = [0f32; 3 * BLOCK];
    for (i, p) in block.iter().enumerate() {
        for (k, &x) in p.iter().enumerate() {
            flat[P::lane(i, k)] = x;
        }
    }
    flat
}

/// The f64 sine and cosine of each of a block's coordinates (all lanes busy).
#[inline(always)]
fn base_pairs(flat: &[f32; 3 * BLOCK], sd: &mut [f64; 3 * BLOCK], cd: &mut [f64; 3 * BLOCK]) {
    for j in 0..3 * BLOCK {
        (sd[j], cd[j]) = sin_cos_f64(flat[j] as f64);
    }
}

/// `damp[l][j]` = e^{−4^l·v_j/2} for the block's variances `flat`: every
/// [`EXACT_DAMPING_EVERY`]th band by [`damping`] (4^l·v formed in f32), the bands between
/// as the fourth power of the band below (see [`EXACT_DAMPING_EVERY`]), or with
/// `exact_only` only the exact bands.
#[inline(always)]
fn block_dampings(
    flat: &[f32; 3 * BLOCK],
    bands: usize,
    exact_only: bool,
    damp: &mut [[f64; DAMP_ROW]; MAX_OCTAVES],
) {
    for l in 0..bands {
        if l % EXACT_DAMPING_EVERY == 0 {
            let scale = (1u32 << (2 * l)) as f32;
            let scaled: [f32; 3 * BLOCK] = from_fn(|i| scale * flat[i]);
            let exact = damping_lanes(&scaled);
            damp[l][..3 * BLOCK].copy_from_slice(&exact);
        } else if !exact_only {
            // e^{−4^l·v/2} = (e^{−4^{l−1}·v/2})⁴: two squarings instead of an exp.
            let (below, this) = damp.split_at_mut(l);
            for (d, &p) in this[0].iter_mut().zip(&below[l - 1]) {
                *d = fourth_power(p);
            }
        }
    }
}

/// Band l's damping at lane j of a block's table, filled by [`block_dampings`] for every
/// band, or with `exact_only` for the exact ones: then the fourth power of the band below,
/// as there, from the exact band under it.
#[inline(always)]
fn damping_of_band(
    damp: &[[f64; DAMP_ROW]; MAX_OCTAVES],
    l: usize,
    j: usize,
    exact_only: bool,
) -> f64 {
    if !exact_only {
        return damp[l][j];
    }
    let mut d = damp[l - l % EXACT_DAMPING_EVERY][j];
    for _ in 0..l % EXACT_DAMPING_EVERY {
        d = fourth_power(d);
    }
    d
}

/// The next band's damping from this one's: (p²)², the two squarings every path takes in
/// this order (the AVX2 path in its registers), so that all give the same bits.
#[inline(always)]
fn fourth_power(p: f64) -> f64 {
    let p2 = p * p;
    p2 * p2
}

/// One point with a coordinate beyond the vector path: that coordinate's octaves from
/// libm, each 2^l·p formed in f32; the others as on the vector path (the same bits).
/// `damp(l, k)` is band l's damping of coordinate k.
#[inline(always)]
fn point_with_libm(
    p: &[f32; 3],
    damped: bool,
    damp: impl Fn(usize, usize) -> f64,
    bands: usize,
    row: &mut [f32],
    layout: OctaveLayout,
) {
    for (k, &x) in p.iter().enumerate() {
        let (s, c) = sin_cos_f64(x as f64);
        let libm = (needs_libm(x) != 0).then_some(x);
        let damp_k = |l: usize| damp(l, k);
        // SAFETY: `cpu::octave_rows` checked that the row holds every position of the layout.
        unsafe {
            coordinate_bands(
                s,
                c,
                libm,
                damped,
                damp_k,
                bands,
                row.as_mut_ptr().add(k),
                layout,
            )
        };
    }
}
