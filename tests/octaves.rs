//! Tests of the octave features of PE and IPE (`msnerf::cpu::octave_rows`, through the
//! batched encoders of `msnerf::field::encoding`): sin(2^l·p) and cos(2^l·p) by the
//! double-angle step against f64's sine and cosine of the same octave (within half an
//! f32 ulp + 2^l·1.2e-15, the stated bound), IPE's damped features against the f64
//! product, the guards beyond the vector path (libm's values, (0, 0) for non-finite
//! coordinates), and the same bits on every instruction set the CPU runs.

mod common;

use common::{near_half_pi_multiples, ulp_f32};
use msnerf::cpu::{self, damping_f64_of, SIN_COS_VECTOR_LIMIT};
use msnerf::field::encoding::{
    integrated_positional_encoding_rows, positional_encoding_rows, safe_sin_cos,
};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

/// The stated error bound of octave l beyond f32's rounding, plus f64 libm's own error.
fn octave_bound(l: usize) -> f64 {
    2f64.powi(l as i32) * 1.2e-15 + 2e-16
}

/// Coordinates at every magnitude up to the vector limit and past it, the f32 values
/// nearest multiples of π/2, and the edge cases.
fn coordinates(seed: u64) -> Vec<f32> {
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut x = Vec::new();
    for e in -20..=31 {
        let hi = 2f32.powi(e);
        x.extend((0..60).map(|_| rng.gen_range(-hi..hi)));
    }
    x.extend(near_half_pi_multiples(300));
    x.extend([
        0.0,
        -0.0,
        1e-45,
        SIN_COS_VECTOR_LIMIT,
        f32::from_bits(SIN_COS_VECTOR_LIMIT.to_bits() + 1),
        3.3e8,
        f32::MAX,
        f32::INFINITY,
        f32::NAN,
    ]);
    x
}

/// Points of three coordinates from `x` (padded with its start), so every coordinate
/// meets others of every kind in a point and in a block.
fn points_of(x: &[f32]) -> Vec<[f32; 3]> {
    (0..x.len().div_ceil(3))
        .map(|i| [0, 1, 2].map(|k| x[(3 * i + k) % x.len()]))
        .collect()
}

#[test]
fn pe_octaves_are_within_the_stated_bound_of_f64_over_the_whole_range() {
    let bands = 16;
    let points = points_of(&coordinates(1));
    let w = 3 + 6 * bands;
    let mut out = vec![0f32; points.len() * w];
    positional_encoding_rows(&points, bands, &mut out, w);
    let mut worst = 0f64;
    for (i, p) in points.iter().enumerate() {
        let row = &out[i * w..(i + 1) * w];
        let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&row[..3]), bits(p), "identity");
        for l in 0..bands {
            for (k, &x) in p.iter().enumerate() {
                let (s, c) = (row[3 + 6 * l + k], row[6 + 6 * l + k]);
                if !x.is_finite() {
                    assert_eq!((s, c), (0.0, 0.0), "non-finite {x}");
                } else if x.abs() > SIN_COS_VECTOR_LIMIT {
                    // Beyond the vector path: libm of 2^l·x formed in f32.
                    assert_eq!(
                        (s, c),
                        safe_sin_cos((1u32 << l) as f32 * x),
                        "libm at {x:e}"
                    );
                } else {
                    let arg = (x as f64) * 2f64.powi(l as i32); // exact
                    for (got, want, what) in [(s, arg.sin(), "sin"), (c, arg.cos(), "cos")] {
                        let err = (got as f64 - want).abs();
                        let bound = 0.5 * ulp_f32(want) + octave_bound(l);
                        assert!(
                            err <= bound,
                            "{what}(2^{l}·{x:e}) = {got:e}, f64 {want:e}, error {err:e} > {bound:e}"
                        );
                        worst = worst.max((err - 0.5 * ulp_f32(want)) / octave_bound(l));
                    }
                }
            }
        }
    }
    println!("worst error beyond half an ulp: {worst:.3} of the bound");
}

#[test]
fn ipe_octaves_match_the_damped_f64_product() {
    let degrees = 16;
    let mut rng = Pcg64::seed_from_u64(2);
    let mut means = points_of(&coordinates(3));
    means.truncate(2000);
    let vars: Vec<[f32; 3]> = (0..means.len())
        .map(|i| match i % 9 {
            0 => [0.0, -1e-12, f32::NAN],
            1 => [f32::INFINITY, 1e30, 1e-40],
            _ => [0, 1, 2].map(|_| 10f32.powf(rng.gen_range(-12.0f32..0.0))),
        })
        .collect();
    let w = 6 * degrees;
    let mut out = vec![0f32; means.len() * w];
    integrated_positional_encoding_rows(&means, &vars, degrees, &mut out, w);
    for (i, (m, v)) in means.iter().zip(&vars).enumerate() {
        let row = &out[i * w..(i + 1) * w];
        for l in 0..degrees {
            for k in 0..3 {
                let (s, c) = (row[3 * l + k], row[3 * degrees + 3 * l + k]);
                let x = m[k];
                // The exact damping (the path's squarings are within 7e-13 relative of it).
                let damp = damping_f64_of((1u32 << (2 * l)) as f32 * v[k]);
                let (ws, wc) = if x.abs() <= SIN_COS_VECTOR_LIMIT {
                    let arg = (x as f64) * 2f64.powi(l as i32);
                    (arg.sin(), arg.cos())
                } else {
                    let (ls, lc) = safe_sin_cos((1u32 << l) as f32 * x);
                    (ls as f64, lc as f64)
                };
                for (got, want) in [(s, ws * damp), (c, wc * damp)] {
                    assert!(
                        got.is_finite(),
                        "NaN or inf at mean {x:e}, variance {:e}",
                        v[k]
                    );
                    if want.abs() < f32::MIN_POSITIVE as f64 * (1.0 - 1e-9) {
                        assert_eq!(got, 0.0, "below the normal range: flushed");
                        continue;
                    }
                    let err = (got as f64 - want).abs();
                    let bound = 0.5 * ulp_f32(want) + octave_bound(l) * damp + 7e-13 * want.abs();
                    assert!(
                        err <= bound,
                        "band {l} of ({x:e}, {:e}): {got:e} against {want:e}, error {err:e}",
                        v[k]
                    );
                }
            }
        }
    }
}

#[test]
fn every_instruction_set_gives_the_same_octave_bits() {
    let points = points_of(&coordinates(4));
    let mut rng = Pcg64::seed_from_u64(5);
    let vars: Vec<[f32; 3]> = (0..points.len())
        .map(|_| [0, 1, 2].map(|_| 10f32.powf(rng.gen_range(-10.0f32..0.0))))
        .collect();
    let run = || {
        let (pw, iw) = (3 + 6 * 10, 6 * 16);
        let mut pe = vec![0f32; points.len() * pw];
        positional_encoding_rows(&points, 10, &mut pe, pw);
        let mut ipe = vec![0f32; points.len() * iw];
        integrated_positional_encoding_rows(&points, &vars, 16, &mut ipe, iw);
        let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
        (bits(&pe), bits(&ipe))
    };
    let levels = cpu::available();
    let reference = cpu::with_isa(levels[0], run);
    for &isa in &levels[1..] {
        assert!(
            cpu::with_isa(isa, run) == reference,
            "{isa:?} differs from {:?}",
            levels[0]
        );
    }
}

#[test]
fn every_band_count_and_call_length_gives_the_same_bits_and_leaves_the_rest_of_a_row() {
    // Calls of every length around the vector paths' groups (8 points) and blocks (16),
    // every band count (the last eight features of a row partial or whole), and rows
    // padded on both sides: each level's bits equal the scalar level's, and no octave
    // path writes outside its positions.
    let mut all = points_of(&coordinates(6));
    let mut rng = Pcg64::seed_from_u64(7);
    all.shuffle(&mut rng);
    all.truncate(41);
    // Coordinates beyond the vector path in a whole group and in a partial one.
    (all[3][1], all[20][0], all[38][2]) = (f32::INFINITY, 3e9, f32::NAN);
    let vars: Vec<[f32; 3]> = (0..all.len())
        .map(|_| [0, 1, 2].map(|_| 10f32.powf(rng.gen_range(-9.0f32..0.5))))
        .collect();
    const PAD: usize = 5;
    let sentinel = f32::from_bits(0x7fc0_1234);
    let run = |n: usize, bands: usize, ipe: bool| {
        // The PE writer also copies the point at the row's start: 3 more features.
        let width = 6 * bands + if ipe { 0 } else { 3 };
        let stride = width + 2 * PAD;
        let mut out = vec![sentinel; n * stride];
        let (points, rows) = (&all[..n], &mut out[PAD..]);
        if ipe {
            integrated_positional_encoding_rows(points, &vars[..n], bands, rows, stride);
        } else {
            positional_encoding_rows(points, bands, rows, stride);
        }
        for (i, row) in out.chunks(stride).enumerate() {
            let mut outside = row[..PAD].iter().chain(&row[PAD + width..]);
            assert!(
                outside.all(|v| v.to_bits() == sentinel.to_bits()),
                "{n} points, {bands} bands (IPE {ipe}): row {i} written outside its features"
            );
        }
        out.iter().map(|f| f.to_bits()).collect::<Vec<_>>()
    };
    let levels = cpu::available();
    for n in [1, 2, 7, 8, 9, 15, 16, 17, 24, 31, 33, 41] {
        for bands in 0..=16 {
            for ipe in [false, true] {
                let reference = cpu::with_isa(levels[0], || run(n, bands, ipe));
                for &isa in &levels[1..] {
                    assert!(
                        cpu::with_isa(isa, || run(n, bands, ipe)) == reference,
                        "{isa:?} differs from {:?}: {n} points, {bands} bands, IPE {ipe}",
                        levels[0]
                    );
                }
            }
        }
    }
}

#[test]
fn ipe_bands_damped_to_nothing_keep_the_bits_of_every_level() {
    // Runs of eight points sharing a variance, as a ray's samples do, so that a whole
    // group's top bands are damped below f32's normal range: the vector paths may write
    // those as +0 without stepping them, and must give the scalar level's bits. The
    // variances put some band's damping anywhere in 2^-150..2^-90, where a product with
    // |sin| near 1 is a small normal f32, a subnormal (flushed) or zero; some runs have
    // one point of tiny variance (its bands all live), a coordinate beyond the vector
    // path, or a NaN variance.
    let mut rng = Pcg64::seed_from_u64(8);
    let bands = 16;
    let (mut means, mut vars) = (Vec::new(), Vec::new());
    for run in 0..400 {
        let band = rng.gen_range(0..bands) as i32;
        let bits: f32 = rng.gen_range(90.0..150.0);
        // e^{−4^l·v/2} = 2^−bits at l = band.
        let v = 2.0 * std::f32::consts::LN_2 * bits / 4f32.powi(band);
        for i in 0..8 {
            let mut m = [0, 1, 2].map(|_| rng.gen_range(-100.0f32..100.0));
            let mut var = [0, 1, 2].map(|_| v * rng.gen_range(0.999..1.001));
            match (run % 7, i) {
                (1, 5) => var[1] = 1e-12,
                (2, 2) => m[0] = 3e9,
                (3, 7) => var[2] = f32::NAN,
                _ => {}
            }
            means.push(m);
            vars.push(var);
        }
    }
    let w = 6 * bands;
    let run = || {
        let mut out = vec![0f32; means.len() * w];
        integrated_positional_encoding_rows(&means, &vars, bands, &mut out, w);
        out
    };
    let levels = cpu::available();
    let reference = cpu::with_isa(levels[0], run);
    // The runs reach the interesting range: small normal features and flushed ones.
    let small = reference
        .iter()
        .filter(|f| f.abs() >= f32::MIN_POSITIVE && f.abs() < 2f32.powi(-100))
        .count();
    assert!(small > 100, "only {small} features below 2^-100");
    for &isa in &levels[1..] {
        let got = cpu::with_isa(isa, run);
        let first = (0..got.len()).find(|&j| got[j].to_bits() != reference[j].to_bits());
        if let Some(j) = first {
            panic!(
                "{isa:?} differs from {:?} at point {}, feature {}: {:e} against {:e}",
                levels[0],
                j / w,
                j % w,
                got[j],
                reference[j]
            );
        }
    }
}
