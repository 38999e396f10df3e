//! Sine and cosine of many f32 arguments at once, evaluated in f64 lanes, for the batched
//! encoders of `crate::field::encoding` (front: [`crate::cpu::sin_cos_slice`], compiled
//! for each instruction set in its file; the same bits on each): two-term Cody–Waite
//! reduction and Taylor polynomials, within half an ulp + 8e-16 of the exact value for
//! |x| ≤ 2^30 (libm's exact reduction beyond). Per element (thread CPU time, AVX-512):
//! 1.1 ns against libm's 6.9 ns. The f64 pairs and IPE's f64 damping e^{−v/2} are also
//! what the octaves of PE and IPE start from ([`super::octaves`]). The scalar guards every
//! encoder applies, [`safe_sin_cos`] and [`flush_subnormal`], live here too (`encoding`
//! re-exports them), as the lane code falls back on them.
//!
//! The lane code is plain Rust on arrays, always inlined into each instruction set's entry
//! point, where the compiler vectorises it with that set's registers: no intrinsics.

/// `safe_sin_cos`: sine and cosine that stay finite and accurate for any f32 argument.
///
/// Frequencies up to 2^15 times coordinates up to 1e4 give arguments near 3e8 rad, where
/// a naive range reduction (x mod 2π in f32) loses every digit. Two facts keep the error
/// bounded: the argument 2^l·x is exact in f32 (scaling by a power of two), and the
/// platform's `sinf`/`cosf` reduce the argument exactly (Payne–Hanek), so the result
/// is within about one f32 ulp of the f64 sine of the same f32 input. Non-finite input
/// (NaN, ±inf) gives (0, 0) instead of NaN.
#[inline]
pub fn safe_sin_cos(x: f32) -> (f32, f32) {
    if x.is_finite() {
        x.sin_cos()
    } else {
        (0.0, 0.0)
    }
}

/// Guard `flush_subnormal`: values below f32's normal range (|x| < 2^−126) become 0.
///
/// IPE's damping exp(−4^l σ²/2) of the high degrees lands in the subnormal range for a
/// band of variances before it underflows to 0, and every multiply-add with a subnormal
/// operand takes a microcode assist on x86: measured, the first layer's products on
/// Mip-NeRF's features ran ~5× slower than on NeRF's (the paper step 2.16 s vs 1.79 s).
/// The change is below 1.2e-38 in absolute value, far under any feature's resolution.
pub fn flush_subnormal(x: f32) -> f32 {
    if x.abs() < f32::MIN_POSITIVE {
        0.0
    } else {
        x
    }
}

/// |x| above which a lane is handed to libm ([`safe_sin_cos`]): up to here the two-term
/// reduction below is exact to 1.2e-16 (PE reaches 2^15·1e4 ≈ 3.3e8 at the guards' limit).
pub const SIN_COS_VECTOR_LIMIT: f32 = 1073741824.0; // 2^30

/// Lanes per step: one AVX-512 register of f64.
const LANES: usize = 8;

/// The lane loop, inlined into each instruction set's entry point (the compiler vectorises
/// the straight-line lane code with that set's registers).
#[inline(always)]
pub(super) fn sin_cos_blocks(x: &[f32], s: &mut [f32], c: &mut [f32]) {
    let full = x.len() / LANES * LANES;
    let lanes =
        |a: &[f32], i: usize| -> [f32; LANES] { a[i..i + LANES].try_into().expect("a full block") };
    for i in (0..full).step_by(LANES) {
        let (sl, cl) = sin_cos_lanes(&lanes(x, i));
        s[i..i + LANES].copy_from_slice(&sl);
        c[i..i + LANES].copy_from_slice(&cl);
    }
    let m = x.len() - full;
    if m > 0 {
        // The tail, padded with zeros (whose sine and cosine are computed and dropped).
        let pad = |a: &[f32]| {
            let mut l = [0f32; LANES];
            l[..m].copy_from_slice(&a[full..]);
            l
        };
        let (sl, cl) = sin_cos_lanes(&pad(x));
        s[full..].copy_from_slice(&sl[..m]);
        c[full..].copy_from_slice(&cl[..m]);
    }
}

/// IPE's damping e^{−max(v, 0)/2} in f64 of each of N lanes, 0 for a NaN v (tested before
/// the clamp: f32::max returns the non-NaN operand, so a NaN variance would otherwise
/// become 0 and pass the feature through undamped). Each lane takes the same operations
/// (the same bits for any N), every step across all lanes before the next: the lanes'
/// chains of dependent multiply-adds then overlap, where one vector's chain at a time
/// waited on their latency (a third of IPE).
#[inline(always)]
pub(crate) fn damping_lanes<const N: usize>(v: &[f32; N]) -> [f64; N] {
    // Plain loops, not `std::array::from_fn`: this runs inside the instruction sets' entry
    // points, and a `from_fn` the compiler chose not to inline there was compiled for the
    // baseline x86-64, its multiply-adds calls of libm's `fma` (IPE 2x slower).
    // The variances widened once, and the NaN test on the wide lanes: a test of the f32
    // lanes had its masks widened to select f64 lanes.
    let (mut wide, mut y) = ([0f64; N], [0f64; N]);
    for i in 0..N {
        wide[i] = v[i] as f64;
        y[i] = -0.5 * wide[i].max(0.0);
    }
    let mut e = exp_lanes::<N>(&y);
    // Both evaluated, then selected: branch-free, so that the lane loops vectorise.
    for i in 0..N {
        if wide[i].is_nan() {
            e[i] = 0.0;
        }
    }
    e
}

/// Whether `x` needs the scalar path: beyond [`SIN_COS_VECTOR_LIMIT`], ±inf or NaN (their
/// magnitude bits all compare above the limit's), as a lane-wise integer test.
#[inline(always)]
pub(crate) fn needs_libm(x: f32) -> u32 {
    ((x.to_bits() & 0x7fff_ffff) > SIN_COS_VECTOR_LIMIT.to_bits()) as u32
}

#[inline(always)]
fn sin_cos_lanes(x: &[f32; LANES]) -> ([f32; LANES], [f32; LANES]) {
    let (mut s, mut c) = ([0f32; LANES], [0f32; LANES]);
    let mut bad = 0;
    for i in 0..LANES {
        let (sd, cd) = sin_cos_f64(x[i] as f64);
        s[i] = sd as f32;
        c[i] = cd as f32;
        bad |= needs_libm(x[i]);
    }
    if bad != 0 {
        for i in 0..LANES {
            if needs_libm(x[i]) != 0 {
                (s[i], c[i]) = safe_sin_cos(x[i]);
            }
        }
    }
    (s, c)
}

/// The f64 sine and cosine [`crate::cpu::sin_cos_slice`] rounds to f32, for |x| ≤
/// [`SIN_COS_VECTOR_LIMIT`] (the same function its lanes run): tests check the error bound on
/// these values directly, below what f32 results can show.
pub fn sin_cos_f64_of(x: f32) -> (f64, f64) {
    sin_cos_f64(x as f64)
}

/// The f64 damping e^{−max(v, 0)/2} of IPE's features ([`super::octaves`]; 0 for
/// NaN v; e^{−200} below e^{−200}), for tests of its error bound.
pub fn damping_f64_of(v: f32) -> f64 {
    damping_lanes(&[v])[0]
}

/// sin and cos of an f64 that is an f32 of magnitude ≤ [`SIN_COS_VECTOR_LIMIT`] (error
/// bound at [`crate::cpu::sin_cos_slice`]); branch-free, so that the lane loops vectorise.
#[inline(always)]
pub(crate) fn sin_cos_f64(x: f64) -> (f64, f64) {
    const TWO_OVER_PI: f64 = std::f64::consts::FRAC_2_PI;
    // π/2 = PIO2_HI + PIO2_LO + O(6e-33): PIO2_HI is the f64 nearest π/2.
    const PIO2_HI: f64 = std::f64::consts::FRAC_PI_2;
    const PIO2_LO: f64 = 6.123_233_995_736_766e-17;
    // 1/n! with alternating signs: sine to r¹⁷, cosine to r¹⁸.
    const S: [f64; 8] = [
        -1.0 / 6.0,
        1.0 / 120.0,
        -1.0 / 5040.0,
        1.0 / 362_880.0,
        -1.0 / 39_916_800.0,
        1.0 / 6_227_020_800.0,
        -1.0 / 1_307_674_368_000.0,
        1.0 / 355_687_428_096_000.0,
    ];
    const C: [f64; 9] = [
        -1.0 / 2.0,
        1.0 / 24.0,
        -1.0 / 720.0,
        1.0 / 40_320.0,
        -1.0 / 3_628_800.0,
        1.0 / 479_001_600.0,
        -1.0 / 87_178_291_200.0,
        1.0 / 20_922_789_888_000.0,
        -1.0 / 6_402_373_705_728_000.0,
    ];
    // k = round(2x/π) by the 1.5·2^52 shift (exact for |2x/π| < 2^51, ties to even), which
    // also leaves k mod 2^52 in the low bits of `shifted` (no float-to-int conversion).
    let shifted = x.mul_add(TWO_OVER_PI, ROUNDING_SHIFT);
    let k = shifted - ROUNDING_SHIFT;
    // Fused multiply-adds: k·PIO2_HI is not rounded before the subtraction.
    let r = (-k).mul_add(PIO2_HI, x);
    let r = (-k).mul_add(PIO2_LO, r);
    let r2 = r * r;
    let mut ps = S[7];
    for &coef in S[..7].iter().rev() {
        ps = ps.mul_add(r2, coef);
    }
    let mut pc = C[8];
    for &coef in C[..8].iter().rev() {
        pc = pc.mul_add(r2, coef);
    }
    let sin_r = (r * r2).mul_add(ps, r);
    let cos_r = r2.mul_add(pc, 1.0);
    // x = r + q·π/2: quadrant q swaps sine and cosine (q odd) and sets the signs.
    let q = shifted.to_bits();
    let (a, b) = if q & 1 == 0 {
        (sin_r, cos_r)
    } else {
        (cos_r, sin_r)
    };
    let sin_x = f64::from_bits(a.to_bits() ^ ((q & 2) << 62));
    let cos_x = f64::from_bits(b.to_bits() ^ ((q.wrapping_add(1) & 2) << 62));
    (sin_x, cos_x)
}

/// e^y for each lane y ≤ 0 (y = −inf included), to 1e-14 relative; below −200 the result
/// is e^−200, which every caller rounds to 0 in f32 (it multiplies a sine, and 1.4e-87 <
/// 2^−150).
///
/// y = n·ln 2 + r with n = round(y/ln 2), r by two fused multiply-adds against a two-term
/// ln 2 (|r| ≤ 0.347); e^r by its Taylor polynomial to r¹¹ (truncation ≤ 1.42·r¹²/12! <
/// 9e-15); 2^n (n ≥ −289, a normal f64) from its exponent bits.
#[inline(always)]
fn exp_lanes<const N: usize>(y: &[f64; N]) -> [f64; N] {
    const LOG2_E: f64 = std::f64::consts::LOG2_E;
    const LN2_HI: f64 = std::f64::consts::LN_2;
    const LN2_LO: f64 = 2.319_046_813_846_299_6e-17;
    // Plain loops for the reason given at `damping_lanes`.
    let (mut shifted, mut r) = ([0f64; N], [0f64; N]);
    for i in 0..N {
        let y = y[i].max(-200.0);
        shifted[i] = y.mul_add(LOG2_E, ROUNDING_SHIFT);
        let n = shifted[i] - ROUNDING_SHIFT;
        r[i] = (-n).mul_add(LN2_LO, (-n).mul_add(LN2_HI, y));
    }
    let mut p = [1.0f64 / 39_916_800.0; N]; // 1/11!
    for d in (1..=10).rev() {
        for i in 0..N {
            p[i] = p[i].mul_add(r[i], INV_FACT[d]);
        }
    }
    let mut e = [0f64; N];
    for i in 0..N {
        let p = p[i].mul_add(r[i], 1.0);
        // n exactly, from the bits of the shifted value (same exponent as the shift).
        let n_int = shifted[i].to_bits().wrapping_sub(ROUNDING_SHIFT.to_bits());
        e[i] = p * f64::from_bits(n_int.wrapping_add(1023) << 52);
    }
    e
}

/// 1.5·2^52: adding it rounds an f64 below 2^51 in magnitude to an integer.
const ROUNDING_SHIFT: f64 = 6_755_399_441_055_744.0;

/// 1/d! for d = 0..=10.
const INV_FACT: [f64; 11] = [
    1.0,
    1.0,
    1.0 / 2.0,
    1.0 / 6.0,
    1.0 / 24.0,
    1.0 / 120.0,
    1.0 / 720.0,
    1.0 / 5040.0,
    1.0 / 40_320.0,
    1.0 / 362_880.0,
    1.0 / 3_628_800.0,
];
