//! Tests of the batched encoders' vector sine and cosine (`msnerf::cpu`:
//! `sin_cos_slice`) against f64 references over the whole argument
//! range the guards allow (and beyond, where libm takes over), of the bit-identity of every
//! instruction set the CPU runs, and of the row layout of the batched encoders
//! (`msnerf::field::encoding`).

mod common;

use common::{near_half_pi_multiples, ulp_f32};
use msnerf::cpu::{
    self, damping_f64_of, sin_cos_f64_of, sin_cos_slice, sin_cos_slice_with, SIN_COS_VECTOR_LIMIT,
};
use msnerf::field::encoding::{
    footprint_encoding, footprint_encoding_rows, integrated_positional_encoding,
    integrated_positional_encoding_rows, log_footprint_encoding, log_footprint_encoding_rows,
    positional_encoding, positional_encoding_rows, safe_sin_cos,
};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

/// Arguments over the whole f32 range: random bit patterns (every exponent, both signs,
/// subnormals, ±inf, NaN), uniform draws at every magnitude up to the vector limit and
/// past it, and the f32 values nearest multiples of π/2 (the reduction's worst cases).
fn arguments(seed: u64) -> Vec<f32> {
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut x: Vec<f32> = (0..20_000).map(|_| f32::from_bits(rng.gen())).collect();
    for e in -30..=34 {
        let hi = 2f32.powi(e);
        x.extend((0..400).map(|_| rng.gen_range(-hi..hi)));
    }
    x.extend(near_half_pi_multiples(3000));
    x.extend([
        0.0,
        -0.0,
        1e-45,
        f32::MIN_POSITIVE,
        SIN_COS_VECTOR_LIMIT,
        -SIN_COS_VECTOR_LIMIT,
        f32::from_bits(SIN_COS_VECTOR_LIMIT.to_bits() + 1),
        f32::MAX,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::NAN,
        3.3e8,
        std::f32::consts::FRAC_PI_4,
    ]);
    x
}

#[test]
fn vector_sin_cos_is_correctly_rounded_to_within_9e_16_over_the_whole_range() {
    // The stated bound: |result − exact| ≤ ulp/2 + 8e-16 (+ f64's own 1.1e-16) where the vector path runs
    // (|x| ≤ 2^30); libm (safe_sin_cos, ≤ 6e-8 as its own tests assert) beyond it; (0, 0)
    // for non-finite input. f64's sin/cos of the same f32 input is the reference.
    let x = arguments(1);
    let (mut s, mut c) = (vec![0f32; x.len()], vec![0f32; x.len()]);
    sin_cos_slice(&x, &mut s, &mut c);
    let (mut worst, mut differs_from_libm) = (0f64, 0usize);
    for i in 0..x.len() {
        let xi = x[i];
        if !xi.is_finite() {
            assert_eq!((s[i], c[i]), (0.0, 0.0), "non-finite {xi}");
            continue;
        }
        let (rs, rc) = ((xi as f64).sin(), (xi as f64).cos());
        if xi.abs() <= SIN_COS_VECTOR_LIMIT {
            for (got, want, what) in [(s[i], rs, "sin"), (c[i], rc, "cos")] {
                let err = (got as f64 - want).abs();
                let bound = 0.5 * ulp_f32(want) + 9e-16;
                assert!(
                    err <= bound,
                    "{what}({xi:e}) = {got:e}, exact {want:e}, error {err:e} > {bound:e}"
                );
                worst = worst.max(err / ulp_f32(want));
            }
        } else {
            assert_eq!(
                (s[i], c[i]),
                safe_sin_cos(xi),
                "beyond the limit: libm's values"
            );
        }
        // libm's f32 results are within an ulp; count where the rounding differs.
        let (ls, lc) = safe_sin_cos(xi);
        differs_from_libm += usize::from(ls != s[i]) + usize::from(lc != c[i]);
        assert!(
            (ls as f64 - s[i] as f64).abs() <= ulp_f32(rs)
                && (lc as f64 - c[i] as f64).abs() <= ulp_f32(rc)
        );
    }
    assert!(worst <= 0.5 + 1e-3, "worst error {worst} ulp");
    // Informative: how often the rounding differs from libm's (a rounding-level change).
    println!(
        "{differs_from_libm} of {} results round differently from libm's sinf/cosf",
        2 * x.len()
    );
}

#[test]
fn every_instruction_set_gives_the_same_bits() {
    let x = arguments(4);
    let run = |isa| {
        let (mut s, mut c) = (vec![0f32; x.len()], vec![0f32; x.len()]);
        sin_cos_slice_with(isa, &x, &mut s, &mut c);
        [s, c].map(|a| a.iter().map(|f| f.to_bits()).collect::<Vec<u32>>())
    };
    let levels = cpu::available();
    let reference = run(levels[0]);
    for &isa in &levels[1..] {
        assert!(
            run(isa) == reference,
            "{isa:?} differs from {:?}",
            levels[0]
        );
    }
    // Lengths that are not multiples of the lane count take the padded tail.
    for len in [1usize, 7, 9, 17] {
        let (mut s, mut c) = (vec![0f32; len], vec![0f32; len]);
        sin_cos_slice(&x[..len], &mut s, &mut c);
        assert_eq!(
            s.iter().map(|f| f.to_bits()).collect::<Vec<_>>(),
            reference[0][..len]
        );
    }
}

#[test]
fn batched_encoders_write_each_row_and_nothing_else() {
    // Rows at a stride wider than the features (as in the network input, where the
    // footprint follows the position features): every row equals the one-point encoder's
    // output, and the columns around it keep their sentinel.
    let mut rng = Pcg64::seed_from_u64(6);
    let n = 37; // two full blocks of 16 and a partial one
    let points: Vec<[f32; 3]> = (0..n)
        .map(|_| [0, 1, 2].map(|_| rng.gen_range(-4.0f32..4.0)))
        .collect();
    let vars: Vec<[f32; 3]> = (0..n)
        .map(|_| [0, 1, 2].map(|_| 10f32.powf(rng.gen_range(-8.0f32..0.0))))
        .collect();
    let s: Vec<f32> = (0..n).map(|_| rng.gen_range(0.0f32..0.05)).collect();
    let stride = 96 + 5;
    let sentinel = -7.25f32;
    let check = |out: &[f32], at: usize, width: usize, one: &dyn Fn(usize, &mut [f32])| {
        for r in 0..n {
            let row = &out[r * stride..(r + 1) * stride];
            let mut want = vec![0f32; width];
            one(r, &mut want);
            assert_eq!(&row[at..at + width], &want[..], "row {r}");
            assert!(
                row[..at]
                    .iter()
                    .chain(&row[at + width..])
                    .all(|&v| v == sentinel),
                "row {r} spilled"
            );
        }
    };
    let mut out = vec![sentinel; n * stride];
    positional_encoding_rows(&points, 10, &mut out[2..], stride);
    check(&out, 2, 63, &|r, w| positional_encoding(points[r], 10, w));
    let mut out = vec![sentinel; n * stride];
    footprint_encoding_rows(&s, 4, &mut out[63..], stride);
    check(&out, 63, 8, &|r, w| footprint_encoding(s[r], 4, w));
    let mut out = vec![sentinel; n * stride];
    let x: Vec<f32> = s.iter().map(|v| (v / 0.01).log2()).collect();
    log_footprint_encoding_rows(&x, 4, &mut out[63..], stride);
    check(&out, 63, 8, &|r, w| log_footprint_encoding(x[r], 4, w));
    let mut out = vec![sentinel; n * stride];
    integrated_positional_encoding_rows(&points, &vars, 16, &mut out[1..], stride);
    check(&out, 1, 96, &|r, w| {
        integrated_positional_encoding(points[r], vars[r], 16, w)
    });
    // No bands: PE is the identity alone, the other encodings write nothing.
    let mut out = vec![sentinel; n * stride];
    positional_encoding_rows(&points, 0, &mut out[2..], stride);
    check(&out, 2, 3, &|r, w| w.copy_from_slice(&points[r]));
    let mut out = vec![sentinel; n * stride];
    footprint_encoding_rows(&s, 0, &mut out, stride);
    integrated_positional_encoding_rows(&points, &vars, 0, &mut out, stride);
    assert!(
        out.iter().all(|&v| v == sentinel),
        "zero bands wrote features"
    );
}

#[test]
fn the_f64_values_before_rounding_are_within_the_stated_bounds() {
    // Below what f32 results can show: the f64 sine and cosine the vector path rounds are
    // within 8e-16 of exact, so 9e-16 of f64's (≤ 1.1e-16 from exact), over the vector
    // range, and the f64
    // damping within 1e-14 relative of exp(−v/2) (down to e^−200, where it is clamped).
    for (k, &x) in arguments(7).iter().enumerate() {
        // NaN and the libm range are skipped.
        if x.is_nan() || x.abs() > SIN_COS_VECTOR_LIMIT {
            continue;
        }
        let (s, c) = sin_cos_f64_of(x);
        let (rs, rc) = ((x as f64).sin(), (x as f64).cos());
        assert!(
            (s - rs).abs() <= 9e-16 && (c - rc).abs() <= 9e-16,
            "argument {k}: sin/cos({x:e}) = {s:e}, {c:e}; f64 {rs:e}, {rc:e}"
        );
    }
    let mut rng = Pcg64::seed_from_u64(8);
    let mut vs: Vec<f32> = (0..50_000).map(|_| rng.gen_range(0.0f32..400.0)).collect();
    vs.extend((0..50_000).map(|_| 10f32.powf(rng.gen_range(-40.0f32..2.6))));
    vs.extend([0.0, -0.0, -1e-12, 1e-45, 399.99, 400.0, 1e30, f32::INFINITY]);
    for v in vs {
        let d = damping_f64_of(v);
        let y = -0.5 * (v.max(0.0) as f64);
        if y >= -200.0 {
            let want = y.exp();
            assert!(
                (d - want).abs() <= 1e-14 * want,
                "damping({v:e}) = {d:e}, exp {want:e}"
            );
        } else {
            assert!(
                (d - (-200f64).exp()).abs() <= 1e-14 * (-200f64).exp(),
                "damping({v:e}) = {d:e}"
            );
        }
    }
    assert_eq!(damping_f64_of(f32::NAN), 0.0);
}
