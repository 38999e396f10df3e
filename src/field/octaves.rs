//! The octave features of PE and IPE, sin(2^l·p) and cos(2^l·p) for l < L of 3-vectors p,
//! written straight into the encoders' rows ([`crate::field::encoding`]).
//!
//! Each point's sines and cosines of its three coordinates, once, in f64 (`sincos::sin_cos_f64`),
//! then every higher octave by the double-angle step in f64, (c + i·s)²: sin 2θ = 2·s·c,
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
//! lanes stepped together, so that their exps' chains overlap; by `sincos::damping_lanes`
//! every fourth band and by squarings between, within 7e-13 relative), then multiplied in
//! f64 before the one rounding to f32.
//!
//! A coordinate beyond [`crate::field::sincos::SIN_COS_VECTOR_LIMIT`] (or not finite) takes
//! [`safe_sin_cos`] of each 2^l·p formed in f32, as the single-argument path does. All
//! instruction sets give the same bits (the same IEEE operations per lane).

use crate::field::simd::{self, Isa};
use crate::field::sincos::{damping_lanes, flush_subnormal, needs_libm, safe_sin_cos, sin_cos_f64};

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
    fn sines(&self, l: usize) -> usize {
        self.first + l * self.step
    }

    /// Whether the 6·bands features form one run from `first`: PE's layout (a band's three
    /// sines, then its three cosines) or IPE's (every band's sines, then the cosines).
    fn is_one_run(&self, bands: usize) -> bool {
        (self.step == 6 && self.cos_offset == 3) || (self.step == 3 && self.cos_offset == 3 * bands)
    }
}

/// Points per block: their dampings (16 bands × 3 coordinates each) fit a few KiB.
const BLOCK: usize = 16;
const _: () = assert!(
    BLOCK <= 32,
    "a block's points beyond the vector path fit a u32"
);
/// A band's dampings of a block, one spare lane at the end: a point's three are read as
/// four (the fourth multiplies a lane that is never kept).
const DAMP_ROW: usize = 3 * BLOCK + 1;
/// A damping below 2^-128 leaves nothing of a band: the double-angle values stay within
/// 2^15·1.2e-15 of the unit circle, so the damped product is below 2^-127 and rounds
/// to a subnormal f32 or zero, which the flush makes +0. Bands whose dampings are all
/// below it (IPE's top bands at coarse footprints) are written as +0 without their steps.
const NEGLIGIBLE_DAMPING: f64 = f64::from_bits((1023 - 128) << 52);
/// Bands at most.
pub(crate) const MAX_OCTAVES: usize = 16;
/// Points whose octaves are stepped together.
const GROUP: usize = 4;
/// IPE's damping is evaluated by `exp` every this many bands, and as the fourth power of
/// the band below in between: a fourth power multiplies the relative error by 4 (plus two
/// roundings), so from the exp's 1e-14 three steps stay within 7e-13 relative — far below
/// f32's resolution — at a quarter of the exps (which were a third of IPE's time).
const EXACT_DAMPING_EVERY: usize = 4;

/// Row i of `out` (at `out[i·stride]`) receives the `bands` octaves of `points[i]`, placed
/// by `layout`, damped by `vars[i]` when given (IPE). Nothing else of a row is written.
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
        assert!(
            out.len() >= last * stride + width,
            "octave rows: output too short"
        );
    }
    let isa = simd::detected();
    SCRATCH.with(|scratch| {
        let sc = &mut **scratch.borrow_mut();
        match isa {
            // SAFETY: `detected` returns a level this CPU runs.
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => unsafe { rows_avx512(points, vars, bands, out, stride, layout, sc) },
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => unsafe { rows_avx2(points, vars, bands, out, stride, layout, sc) },
            _ => rows_impl::<ByPoints<Portable>>(points, vars, bands, out, stride, layout, sc),
        }
    })
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512vl,fma")]
unsafe fn rows_avx512(
    points: &[[f32; 3]],
    vars: Option<&[[f32; 3]]>,
    bands: usize,
    out: &mut [f32],
    stride: usize,
    layout: OctaveLayout,
    sc: &mut Scratch,
) {
    rows_impl::<ByPoints<x86::Avx512>>(points, vars, bands, out, stride, layout, sc)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn rows_avx2(
    points: &[[f32; 3]],
    vars: Option<&[[f32; 3]]>,
    bands: usize,
    out: &mut [f32],
    stride: usize,
    layout: OctaveLayout,
    sc: &mut Scratch,
) {
    rows_impl::<x86::Avx2>(points, vars, bands, out, stride, layout, sc)
}

/// The bands of a block's points from their base pairs and dampings in the scratch (point
/// i's row at `rows + i·stride`), as if each coordinate went through [`coordinate_bands`].
trait BlockBands {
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
struct ByPoints<P>(std::marker::PhantomData<P>);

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
            let parts: [_; GROUP] = simd::lanes(|q| pair(g[q]));
            let rows = simd::lanes(|q| rows.add(g[q] * stride));
            let (s, c, j) = (
                simd::lanes(|q| parts[q].0),
                simd::lanes(|q| parts[q].1),
                simd::lanes(|q| parts[q].2),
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
trait PointBands {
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

/// Coordinate by coordinate, the operations of the vector form.
struct Portable;

impl PointBands for Portable {
    #[inline(always)]
    unsafe fn bands<const G: usize>(
        s: [[f64; 3]; G],
        c: [[f64; 3]; G],
        damped: bool,
        damp: &[[f64; DAMP_ROW]; MAX_OCTAVES],
        j: [usize; G],
        bands: usize,
        row: [*mut f32; G],
        layout: OctaveLayout,
    ) {
        for g in 0..G {
            for k in 0..3 {
                let row_k = row[g].add(k);
                let damp_k = |l: usize| damp[l][j[g] + k];
                coordinate_bands(s[g][k], c[g][k], None, damped, damp_k, bands, row_k, layout);
            }
        }
    }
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
unsafe fn coordinate_bands(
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
struct Features([[f32; 8]; 6 * MAX_OCTAVES]);

/// A block's base pairs and dampings (flattened by [`BlockBands::lane`]) and a group's
/// features, kept per thread: zeroing these 10 KiB on every call (one per ray's block of
/// samples) cost as much as PE's octaves of the block.
struct Scratch {
    sd: [f64; 3 * BLOCK],
    cd: [f64; 3 * BLOCK],
    damp: [[f64; DAMP_ROW]; MAX_OCTAVES],
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    features: Features,
}

thread_local! {
    static SCRATCH: std::cell::RefCell<Box<Scratch>> = std::cell::RefCell::new(Box::new(Scratch {
        sd: [0.0; 3 * BLOCK],
        cd: [0.0; 3 * BLOCK],
        damp: [[0.0; DAMP_ROW]; MAX_OCTAVES],
        features: Features([[0.0; 8]; 6 * MAX_OCTAVES]),
    }));
}

#[inline(always)]
fn rows_impl<P: BlockBands>(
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
        // SAFETY: `octave_rows` checked every row's extent, rows of distinct points are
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
            let scaled: [f32; 3 * BLOCK] = simd::lanes(|i| scale * flat[i]);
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
        // SAFETY: `octave_rows` checked that the row holds every position of the layout.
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

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{BlockBands, OctaveLayout, PointBands, Scratch};
    use super::{BLOCK, DAMP_ROW, EXACT_DAMPING_EVERY, MAX_OCTAVES, NEGLIGIBLE_DAMPING};
    use crate::field::simd;
    use std::arch::x86_64::*;

    /// AVX2: one coordinate of eight points in two 256-bit vectors of f64, each lane
    /// stepped and rounded as [`super::coordinate_bands`] does. A group's features are
    /// written to the scratch feature-major, in the order of a row's positions, and go to
    /// the rows eight at a time by [`transpose`], one store a row (the portable form's
    /// scalar stores and its one coordinate at a time were 3–4× slower). Every point of
    /// the block goes this way; those beyond the vector path are overwritten after.
    pub(super) struct Avx2;

    /// Eight f64 lanes as two AVX vectors.
    #[derive(Clone, Copy)]
    struct F64x8(__m256d, __m256d);

    impl F64x8 {
        #[inline(always)]
        unsafe fn load(p: *const f64) -> Self {
            F64x8(_mm256_loadu_pd(p), _mm256_loadu_pd(p.add(4)))
        }
        #[inline(always)]
        unsafe fn mul(self, b: Self) -> Self {
            F64x8(_mm256_mul_pd(self.0, b.0), _mm256_mul_pd(self.1, b.1))
        }
        #[inline(always)]
        unsafe fn add(self, b: Self) -> Self {
            F64x8(_mm256_add_pd(self.0, b.0), _mm256_add_pd(self.1, b.1))
        }
        #[inline(always)]
        unsafe fn sub(self, b: Self) -> Self {
            F64x8(_mm256_sub_pd(self.0, b.0), _mm256_sub_pd(self.1, b.1))
        }
        /// Rounded to f32, to nearest even as `as f32`.
        #[inline(always)]
        unsafe fn to_f32(self) -> __m256 {
            let lo = _mm256_castps128_ps256(_mm256_cvtpd_ps(self.0));
            _mm256_insertf128_ps::<1>(lo, _mm256_cvtpd_ps(self.1))
        }
    }

    impl BlockBands for Avx2 {
        const COORDINATE_MAJOR: bool = true;
        const CHAINS_DAMPINGS: bool = true;

        #[inline(always)]
        unsafe fn block(
            sc: &mut Scratch,
            damped: bool,
            n: usize,
            _vector_path: &[usize],
            bands: usize,
            rows: *mut f32,
            stride: usize,
            layout: OctaveLayout,
        ) {
            let Scratch {
                sd,
                cd,
                damp,
                features,
            } = sc;
            let feat = &mut features.0;
            let width = 6 * bands;
            let two = F64x8(_mm256_set1_pd(2.0), _mm256_set1_pd(2.0));
            let exponent = _mm256_set1_epi32(0x7f80_0000);
            // flush_subnormal: a zero exponent field (zeros and subnormals) becomes +0;
            // normal, infinite and NaN lanes are kept, as there.
            let flush = |r: __m256| {
                let field = _mm256_and_si256(_mm256_castps_si256(r), exponent);
                let zero = _mm256_cmpeq_epi32(field, _mm256_setzero_si256());
                _mm256_andnot_ps(_mm256_castsi256_ps(zero), r)
            };
            let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
            let tiny = _mm256_set1_pd(NEGLIGIBLE_DAMPING);
            for g0 in (0..n).step_by(8) {
                let lane = |k: usize| Self::lane(g0, k);
                let load = |a: &[f64], k: usize| F64x8::load(a.as_ptr().add(lane(k)));
                // Feature f's row of the group, unchecked: a one-run layout's positions
                // are below 6·bands ≤ the buffer's rows (`octave_rows` checked the layout).
                let feat_rows = feat.as_mut_ptr();
                let row_of = |f: usize| {
                    debug_assert!(f < 6 * bands);
                    (*feat_rows.add(f)).as_mut_ptr()
                };
                // Coordinate by coordinate: one chain's sines, cosines and dampings stay in
                // registers (all three coordinates' at once, 18 vectors, were spilled to the
                // stack every band).
                for k in 0..3 {
                    let mut s = load(&sd[..], k);
                    let mut c = load(&cd[..], k);
                    // The coordinate's damping of the current band: the table's at the
                    // exact bands, the fourth power of the band below's between (as in
                    // `block_dampings`). Once all eight are below NEGLIGIBLE_DAMPING, the
                    // coordinate's bands are +0 in all eight points from there on: the
                    // dampings only fall (within 1e-12 relative), so every later product
                    // would flush to +0 as well. The dampings of points past n are 1, never
                    // below. (Band 0 is an exact band: its load replaces this placeholder.)
                    let mut d = two;
                    let mut live = bands;
                    for l in 0..bands {
                        let at = l * layout.step + k;
                        if damped {
                            d = if l % EXACT_DAMPING_EVERY == 0 {
                                load(&damp[l], k)
                            } else {
                                let p2 = d.mul(d);
                                p2.mul(p2)
                            };
                            let lo = _mm256_cmp_pd::<_CMP_LT_OQ>(d.0, tiny);
                            let hi = _mm256_cmp_pd::<_CMP_LT_OQ>(d.1, tiny);
                            if _mm256_movemask_pd(_mm256_and_pd(lo, hi)) == 0b1111 {
                                live = l;
                                break;
                            }
                        }
                        let (rs, rc) = if damped {
                            (flush(s.mul(d).to_f32()), flush(c.mul(d).to_f32()))
                        } else {
                            (s.to_f32(), c.to_f32())
                        };
                        _mm256_store_ps(row_of(at), rs);
                        _mm256_store_ps(row_of(at + layout.cos_offset), rc);
                        // Sines (s + s)·c (2·s exactly, off the multipliers), cosines
                        // (c − s)(c + s).
                        let (a, b) = (s, c);
                        s = a.add(a).mul(b);
                        c = b.sub(a).mul(b.add(a));
                    }
                    let zero = _mm256_setzero_ps();
                    for l in live..bands {
                        let at = l * layout.step + k;
                        _mm256_store_ps(row_of(at), zero);
                        _mm256_store_ps(row_of(at + layout.cos_offset), zero);
                    }
                }
                // Eight features of the group at a time, transposed to eight of each row;
                // the features past the width (of the last eight) are stale, not stored.
                let points = (n - g0).min(8);
                let row: [*mut f32; 8] =
                    simd::lanes(|g| rows.add((g0 + g) * stride + layout.first));
                // Unchecked as `row_of`: f0 + q < 6·bands rounded up to eight, ≤ the rows.
                let eight = |f0: usize| {
                    transpose(simd::lanes(|q| {
                        _mm256_load_ps((*feat_rows.add(f0 + q)).as_ptr())
                    }))
                };
                let whole = if points == 8 { width / 8 * 8 } else { 0 };
                for f0 in (0..whole).step_by(8) {
                    let t = eight(f0);
                    for g in 0..8 {
                        _mm256_storeu_ps(row[g].add(f0), t[g]);
                    }
                }
                for f0 in (whole..width).step_by(8) {
                    let t = eight(f0);
                    let kept = (width - f0).min(8) as i32;
                    let mask = _mm256_cmpgt_epi32(_mm256_set1_epi32(kept), lanes);
                    for g in 0..points {
                        _mm256_maskstore_ps(row[g].add(f0), mask, t[g]);
                    }
                }
            }
        }
    }

    /// The 8×8 transpose of f32 lanes: out[g] lane f = v[f] lane g.
    #[inline(always)]
    unsafe fn transpose(v: [__m256; 8]) -> [__m256; 8] {
        let lo = |a, b| _mm256_unpacklo_ps(a, b);
        let hi = |a, b| _mm256_unpackhi_ps(a, b);
        // t[2m], t[2m + 1]: rows 2m and 2m + 1 interleaved, lanes 0, 1, 4, 5 and 2, 3, 6, 7.
        let t = [
            lo(v[0], v[1]),
            hi(v[0], v[1]),
            lo(v[2], v[3]),
            hi(v[2], v[3]),
            lo(v[4], v[5]),
            hi(v[4], v[5]),
            lo(v[6], v[7]),
            hi(v[6], v[7]),
        ];
        // u[q] (q < 4): lane q and lane q + 4 of rows 0–3; u[4 + q] the same of rows 4–7.
        let u = [
            _mm256_shuffle_ps::<0x44>(t[0], t[2]),
            _mm256_shuffle_ps::<0xEE>(t[0], t[2]),
            _mm256_shuffle_ps::<0x44>(t[1], t[3]),
            _mm256_shuffle_ps::<0xEE>(t[1], t[3]),
            _mm256_shuffle_ps::<0x44>(t[4], t[6]),
            _mm256_shuffle_ps::<0xEE>(t[4], t[6]),
            _mm256_shuffle_ps::<0x44>(t[5], t[7]),
            _mm256_shuffle_ps::<0xEE>(t[5], t[7]),
        ];
        [
            _mm256_permute2f128_ps::<0x20>(u[0], u[4]),
            _mm256_permute2f128_ps::<0x20>(u[1], u[5]),
            _mm256_permute2f128_ps::<0x20>(u[2], u[6]),
            _mm256_permute2f128_ps::<0x20>(u[3], u[7]),
            _mm256_permute2f128_ps::<0x31>(u[0], u[4]),
            _mm256_permute2f128_ps::<0x31>(u[1], u[5]),
            _mm256_permute2f128_ps::<0x31>(u[2], u[6]),
            _mm256_permute2f128_ps::<0x31>(u[3], u[7]),
        ]
    }

    // A group loads eight lanes of a block's arrays from its first point.
    const _: () = assert!(
        BLOCK.is_multiple_of(8),
        "groups of eight points tile a block"
    );

    /// Two points' octave to a pair of 512-bit vectors, their sines [s₀ s₁ s₂ – s₀' s₁' s₂'
    /// –] and their cosines alike: a sine's partner in the step is the same lane of the
    /// other vector, so the step needs no permutation, and each operation steps both points
    /// (one point's [s₀ s₁ s₂ –] in a 256-bit vector, one thread: IPE into an L1 block 54 →
    /// 45 ns a point, PE in calls of 16 points 25 → 22; an 8-lane vector [s₀ s₁ s₂ c₀ c₁ c₂ –
    /// –] with a partner permutation was slower still). A lone last point is paired with
    /// itself and stored once. AVX-512 VL's masks store each point's three lanes, the upper
    /// point's by a mask of lanes 4–6 at its row shifted back by four.
    pub(super) struct Avx512;

    impl PointBands for Avx512 {
        #[inline(always)]
        unsafe fn bands<const G: usize>(
            s: [[f64; 3]; G],
            c: [[f64; 3]; G],
            damped: bool,
            damp: &[[f64; DAMP_ROW]; MAX_OCTAVES],
            j: [usize; G],
            bands: usize,
            row: [*mut f32; G],
            layout: OctaveLayout,
        ) {
            // Vector q holds points 2q and upper(q) (the same point when G is odd and q the
            // last pair).
            let pairs = G.div_ceil(2);
            let upper = |q: usize| (2 * q + 1).min(G - 1);
            let two_points = |v: [[f64; 3]; G], q: usize| {
                let (a, b) = (v[2 * q], v[upper(q)]);
                _mm512_setr_pd(a[0], a[1], a[2], 0.0, b[0], b[1], b[2], 0.0)
            };
            // Arrays of G (≥ the pairs used), so that no const expression is needed.
            let mut sv: [__m512d; G] = simd::lanes(|q| {
                if q < pairs {
                    two_points(s, q)
                } else {
                    _mm512_setzero_pd()
                }
            });
            let mut cv: [__m512d; G] = simd::lanes(|q| {
                if q < pairs {
                    two_points(c, q)
                } else {
                    _mm512_setzero_pd()
                }
            });
            let two = _mm512_set1_pd(2.0);
            let exponent = _mm256_set1_epi32(0x7f80_0000);
            // flush_subnormal: a zero exponent field (zeros and subnormals) becomes +0;
            // normal, infinite and NaN lanes are kept, as there.
            let flush = |r: __m256| {
                let normal = _mm256_test_epi32_mask(_mm256_castps_si256(r), exponent);
                _mm256_maskz_mov_ps(normal, r)
            };
            // Below the top band a point's three lanes go out as four: the fourth lands on
            // a position of the run that a later store of this loop writes (the next
            // band's, or this band's cosine), so only the top band needs the masks.
            let store = |q: usize, at: usize, v: __m256, top: bool| {
                if top {
                    _mm256_mask_storeu_ps(row[2 * q].add(at), 0b0000_0111, v);
                } else {
                    _mm_storeu_ps(row[2 * q].add(at), _mm256_castps256_ps128(v));
                }
                if 2 * q + 1 < G {
                    if top {
                        let shifted = row[2 * q + 1].add(at).wrapping_sub(4);
                        _mm256_mask_storeu_ps(shifted, 0b0111_0000, v);
                    } else {
                        _mm_storeu_ps(row[2 * q + 1].add(at), _mm256_extractf128_ps::<1>(v));
                    }
                }
            };
            for l in 0..bands {
                let top = l + 1 == bands;
                for q in 0..pairs {
                    let (rs, rc) = if damped {
                        let lo = _mm256_loadu_pd(damp[l].as_ptr().add(j[2 * q]));
                        let hi = _mm256_loadu_pd(damp[l].as_ptr().add(j[upper(q)]));
                        let d = _mm512_insertf64x4::<1>(_mm512_castpd256_pd512(lo), hi);
                        let rs = _mm512_cvtpd_ps(_mm512_mul_pd(sv[q], d));
                        let rc = _mm512_cvtpd_ps(_mm512_mul_pd(cv[q], d));
                        (flush(rs), flush(rc))
                    } else {
                        (_mm512_cvtpd_ps(sv[q]), _mm512_cvtpd_ps(cv[q]))
                    };
                    let at = layout.sines(l);
                    store(q, at, rs, top);
                    store(q, at + layout.cos_offset, rc, top);
                    // Sines (2·s)·c, cosines (c − s)(c + s).
                    let (a, b) = (sv[q], cv[q]);
                    sv[q] = _mm512_mul_pd(_mm512_mul_pd(two, a), b);
                    cv[q] = _mm512_mul_pd(_mm512_sub_pd(b, a), _mm512_add_pd(b, a));
                }
            }
        }
    }
}
