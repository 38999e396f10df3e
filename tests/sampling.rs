//! Tests of `msnerf::ray::sampling`: stratified points and fenceposts, inverse-CDF resampling of
//! a piecewise-constant density (against its exact CDF in f64: quantiles, a chi-square
//! histogram test and Kolmogorov–Smirnov distances), the Mip-NeRF weight blur against a
//! brute-force reference, and merging of sorted lists. Fixed seeds throughout.

// Test code: reference values are printed to full precision, parallel arrays share one
// index, and table-driven cases are tuples.
#![allow(
    clippy::excessive_precision,
    clippy::needless_range_loop,
    clippy::type_complexity
)]

use msnerf::ray::sampling::{
    blur_weights, merge_sorted, sample_pdf, stratified_fenceposts, stratified_points, Variates,
};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

type Det<'a> = Variates<'a, Pcg64>;

fn is_sorted(v: &[f32]) -> bool {
    v.windows(2).all(|p| p[0] <= p[1])
}

// ------------------------------------------------------------------ a known target density

/// A non-uniform piecewise-constant density on [0, 1]: bin edges and weights.
const EDGES: [f32; 6] = [0.0, 0.1, 0.3, 0.35, 0.7, 1.0];
const WEIGHTS: [f32; 5] = [0.1, 0.4, 0.05, 0.3, 0.15];

/// The target's exact CDF in f64 at x.
fn cdf_ref(edges: &[f32], w: &[f32], x: f64) -> f64 {
    let total: f64 = w.iter().map(|&v| v as f64).sum();
    let mut acc = 0.0;
    for k in 0..w.len() {
        let (a, b) = (edges[k] as f64, edges[k + 1] as f64);
        if x >= b {
            acc += w[k] as f64;
        } else {
            if x > a {
                acc += w[k] as f64 * (x - a) / (b - a);
            }
            break;
        }
    }
    acc / total
}

/// The target's exact quantile function in f64 (all weights positive).
fn quantile_ref(edges: &[f32], w: &[f32], u: f64) -> f64 {
    let total: f64 = w.iter().map(|&v| v as f64).sum();
    let mut acc = 0.0;
    for k in 0..w.len() {
        let p = w[k] as f64 / total;
        if u < acc + p || k == w.len() - 1 {
            let (a, b) = (edges[k] as f64, edges[k + 1] as f64);
            return a + (u - acc) / p * (b - a);
        }
        acc += p;
    }
    unreachable!()
}

/// Kolmogorov–Smirnov distance between the empirical CDF of `samples` and `cdf`.
fn ks_distance(samples: &[f32], cdf: impl Fn(f64) -> f64) -> f64 {
    let mut s: Vec<f64> = samples.iter().map(|&v| v as f64).collect();
    s.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let n = s.len() as f64;
    s.iter()
        .enumerate()
        .map(|(i, &x)| {
            let f = cdf(x);
            (f - i as f64 / n).abs().max(((i + 1) as f64 / n - f).abs())
        })
        .fold(0.0, f64::max)
}

// ------------------------------------------------------------------ stratified samples

#[test]
fn stratified_points_without_jitter_are_linspace() {
    let mut t = vec![0f32; 64];
    stratified_points::<Pcg64>(2.0, 6.0, 64, None, &mut t);
    assert_eq!((t[0], t[63]), (2.0, 6.0), "endpoints are exact");
    for (i, &v) in t.iter().enumerate() {
        let expect = 2.0 + 4.0 * i as f64 / 63.0;
        assert!(
            (v as f64 - expect).abs() <= 1e-6,
            "t[{i}] = {v}, linspace {expect}"
        );
    }
    assert!(is_sorted(&t));
    // Mip-NeRF: 128 intervals are 129 fenceposts.
    let mut f = vec![0f32; 129];
    stratified_fenceposts::<Pcg64>(2.0, 6.0, 128, None, &mut f);
    assert_eq!((f[0], f[128]), (2.0, 6.0));
    assert!((f[64] - 4.0).abs() <= 1e-6);
    // One point: near.
    let mut one = [0f32; 1];
    stratified_points::<Pcg64>(2.0, 6.0, 1, None, &mut one);
    assert_eq!(one[0], 2.0);
}

#[test]
fn jittered_points_stay_inside_their_midpoint_bounds_and_are_uniform_there() {
    // 2000 rays of 64 points on [2, 6]: each point within [lower_i, upper_i] (midpoints to
    // its neighbours; the ends keep near and far), sorted, and its position inside the bounds
    // uniform: KS against U[0, 1] over all 128k positions must stay below the α = 0.001
    // critical value 1.95/√N = 5.4e-3.
    let (near, far, n) = (2.0f32, 6.0f32, 64usize);
    let base: Vec<f64> = (0..n)
        .map(|i| near as f64 + (far - near) as f64 * i as f64 / (n - 1) as f64)
        .collect();
    let mut rng = Pcg64::seed_from_u64(11);
    let mut positions = Vec::new();
    let mut t = vec![0f32; n];
    for _ in 0..2000 {
        stratified_points(near, far, n, Some(&mut rng), &mut t);
        assert!(is_sorted(&t));
        for i in 0..n {
            let lo = if i == 0 {
                base[0]
            } else {
                0.5 * (base[i - 1] + base[i])
            };
            let hi = if i == n - 1 {
                base[n - 1]
            } else {
                0.5 * (base[i] + base[i + 1])
            };
            let v = t[i] as f64;
            assert!(
                v >= lo - 1e-6 && v <= hi + 1e-6,
                "t[{i}] = {v} outside [{lo}, {hi}]"
            );
            assert!(t[i] >= near && t[i] <= far);
            positions.push(((v - lo) / (hi - lo)).clamp(0.0, 1.0) as f32);
        }
    }
    let d = ks_distance(&positions, |x| x.clamp(0.0, 1.0));
    assert!(
        d < 1.95 / (positions.len() as f64).sqrt(),
        "jitter is not uniform within its bounds: KS {d}"
    );

    // Fenceposts: the same rule on n + 1 points.
    let mut f = vec![0f32; 129];
    for _ in 0..100 {
        stratified_fenceposts(near, far, 128, Some(&mut rng), &mut f);
        assert!(is_sorted(&f) && f[0] >= near && f[128] <= far);
        for i in 1..128 {
            let c = near as f64 + 4.0 * i as f64 / 128.0;
            assert!(
                (f[i] as f64 - c).abs() <= 0.5 * 4.0 / 128.0 + 1e-6,
                "fencepost {i} moved beyond its midpoints"
            );
        }
    }
}

// ------------------------------------------------------------------ inverse-CDF sampling

#[test]
fn deterministic_variates_give_the_cdf_quantiles() {
    // u_k = (1 − ε32)·k/(n − 1); the samples must be the exact quantiles F⁻¹(u_k) of the
    // target (f64 reference; tolerance 1e-6, a few f32 roundings of values in [0, 1]).
    let n = 101;
    let mut out = vec![0f32; n];
    sample_pdf::<Pcg64>(&EDGES, &WEIGHTS, 0.0, Det::Deterministic, &mut out);
    let one_minus = 1.0 - f32::EPSILON as f64;
    for (k, &s) in out.iter().enumerate() {
        let u = one_minus * k as f64 / (n - 1) as f64;
        let q = quantile_ref(&EDGES, &WEIGHTS, u);
        assert!(
            (s as f64 - q).abs() <= 1e-6,
            "sample {k}: {s} vs quantile F⁻¹({u}) = {q}"
        );
    }
    assert_eq!(out[0], 0.0);
    assert!(out[n - 1] < 1.0 && out[n - 1] > 0.9999);
    // One deterministic sample: the median.
    let mut one = [0f32; 1];
    sample_pdf::<Pcg64>(&EDGES, &WEIGHTS, 0.0, Det::Deterministic, &mut one);
    assert!((one[0] as f64 - quantile_ref(&EDGES, &WEIGHTS, 0.5)).abs() <= 1e-6);
}

#[test]
fn iid_samples_reproduce_the_target_histogram() {
    // 100k calls with one stratified sample each are 100k iid draws from the target.
    // Chi-square over the 5 bins (4 d.o.f.): χ² < 18.47 (p = 0.001); max |frequency − p|
    // < 6e-3 (≥ 4 standard errors for every bin); KS against the exact CDF below the
    // α = 0.001 critical value 1.95/√N = 6.2e-3.
    let n = 100_000;
    let mut rng = Pcg64::seed_from_u64(12);
    let mut samples = Vec::with_capacity(n);
    let mut one = [0f32; 1];
    for _ in 0..n {
        sample_pdf(
            &EDGES,
            &WEIGHTS,
            0.0,
            Variates::Stratified(&mut rng),
            &mut one,
        );
        samples.push(one[0]);
    }
    let total: f32 = WEIGHTS.iter().sum();
    let mut counts = [0usize; 5];
    for &s in &samples {
        assert!((0.0..=1.0).contains(&s));
        let k = (0..5).find(|&k| s < EDGES[k + 1]).unwrap_or(4);
        counts[k] += 1;
    }
    let mut chi2 = 0.0;
    for k in 0..5 {
        let p = (WEIGHTS[k] / total) as f64;
        let freq = counts[k] as f64 / n as f64;
        assert!((freq - p).abs() < 6e-3, "bin {k}: frequency {freq} vs {p}");
        chi2 += (counts[k] as f64 - n as f64 * p).powi(2) / (n as f64 * p);
    }
    assert!(chi2 < 18.47, "chi-square {chi2} with 4 d.o.f.");
    let d = ks_distance(&samples, |x| cdf_ref(&EDGES, &WEIGHTS, x));
    assert!(d < 1.95 / (n as f64).sqrt(), "KS {d}");
}

#[test]
fn stratified_variates_fill_the_cdf_to_within_one_stratum() {
    // One call with n stratified variates puts exactly one u in each [k/n, (k+1)/n), so the
    // empirical CDF is within 1/n of the exact one everywhere: KS ≤ 1/n (+1e-6 for f32).
    let mut rng = Pcg64::seed_from_u64(13);
    for &n in &[10usize, 128, 1000] {
        let mut out = vec![0f32; n];
        sample_pdf(
            &EDGES,
            &WEIGHTS,
            0.0,
            Variates::Stratified(&mut rng),
            &mut out,
        );
        assert!(is_sorted(&out));
        let d = ks_distance(&out, |x| cdf_ref(&EDGES, &WEIGHTS, x));
        assert!(d <= 1.0 / n as f64 + 1e-6, "n = {n}: KS {d} > 1/n");
    }
}

#[test]
fn one_hot_bin_receives_every_sample() {
    let edges = [2.0f32, 2.5, 2.5, 3.1, 4.0, 5.2, 6.0]; // includes a zero-width bin
    let mut rng = Pcg64::seed_from_u64(14);
    for hot in [0usize, 1, 2, 3, 5] {
        let mut w = [0f32; 6];
        w[hot] = 0.37;
        for det in [true, false] {
            let mut out = vec![0f32; 64];
            if det {
                sample_pdf::<Pcg64>(&edges, &w, 0.0, Det::Deterministic, &mut out);
            } else {
                sample_pdf(&edges, &w, 0.0, Variates::Stratified(&mut rng), &mut out);
            }
            for &s in &out {
                assert!(
                    s >= edges[hot] && s <= edges[hot + 1],
                    "hot bin {hot} [{}, {}]: sample {s}",
                    edges[hot],
                    edges[hot + 1]
                );
            }
            assert!(is_sorted(&out));
        }
    }
    // With NeRF's 1e-5 padding per bin, at most a few samples in 10^4 leave the hot bin.
    let mut w = [0f32; 6];
    w[3] = 1.0;
    let mut out = vec![0f32; 10_000];
    sample_pdf(&edges, &w, 1e-5, Variates::Stratified(&mut rng), &mut out);
    let outside = out
        .iter()
        .filter(|&&s| s < edges[3] || s > edges[4])
        .count();
    assert!(
        outside <= 2,
        "{outside} samples left the hot bin (expected ≈ 10^4·5e-5 = 0.5)"
    );
}

#[test]
fn zero_weight_bins_receive_no_samples() {
    let edges = [0.0f32, 1.0, 2.0, 3.0];
    let w = [0.5f32, 0.0, 0.5];
    let mut rng = Pcg64::seed_from_u64(15);
    let mut out = vec![0f32; 1000];
    sample_pdf(&edges, &w, 0.0, Variates::Stratified(&mut rng), &mut out);
    assert!(
        out.iter().all(|&s| !(s > 1.0 && s < 2.0)),
        "a sample fell inside the empty bin"
    );
    let left = out.iter().filter(|&&s| s <= 1.0).count();
    assert!(
        (left as i64 - 500).abs() <= 1,
        "stratified: exactly half on each side, got {left}"
    );
}

#[test]
fn all_zero_weights_give_a_uniform_density() {
    // Mip-NeRF's guard (docs/methods.md, "Sampling"): a total below 1e-5 is topped up
    // uniformly, so zero weights over equal bins give a uniform density: deterministic
    // samples are linspace.
    let edges: Vec<f32> = (0..=16).map(|i| 2.0 + 0.25 * i as f32).collect();
    let n = 33;
    let mut out = vec![0f32; n];
    sample_pdf::<Pcg64>(&edges, &[0.0; 16], 0.0, Det::Deterministic, &mut out);
    for (k, &s) in out.iter().enumerate() {
        let expect = 2.0 + 4.0 * (1.0 - f32::EPSILON as f64) * k as f64 / (n - 1) as f64;
        assert!(
            (s as f64 - expect).abs() <= 1e-5,
            "sample {k}: {s} vs {expect}"
        );
    }
    // And the iid histogram is flat: 16 bins of 20k/16 each, χ² (15 d.o.f.) < 37.7 (p = 0.001).
    let mut rng = Pcg64::seed_from_u64(16);
    let mut counts = [0usize; 16];
    let mut one = [0f32; 1];
    for _ in 0..20_000 {
        sample_pdf(
            &edges,
            &[0.0; 16],
            0.0,
            Variates::Stratified(&mut rng),
            &mut one,
        );
        counts[(((one[0] - 2.0) / 0.25) as usize).min(15)] += 1;
    }
    let e = 20_000.0 / 16.0;
    let chi2: f64 = counts.iter().map(|&c| (c as f64 - e).powi(2) / e).sum();
    assert!(chi2 < 37.7, "chi-square {chi2}");
}

#[test]
fn padding_is_added_to_every_weight() {
    // weights [1, 0] with padding 1 is the density [2, 1] / 3: F(1) = 2/3 on edges [0, 1, 2].
    let mut out = vec![0f32; 301];
    sample_pdf::<Pcg64>(
        &[0.0, 1.0, 2.0],
        &[1.0, 0.0],
        1.0,
        Det::Deterministic,
        &mut out,
    );
    let below = out.iter().filter(|&&s| s < 1.0).count();
    assert!(
        (below as i64 - 201).abs() <= 1,
        "{below} of 301 below the middle edge, expected 2/3"
    );
}

// ------------------------------------------------------------------ blur and merge

/// Mip-NeRF's blur, spelled out: pad with edge values, pairwise max, pairwise mean (f64).
fn blur_ref(w: &[f32]) -> Vec<f32> {
    let mut pad = vec![w[0] as f64];
    pad.extend(w.iter().map(|&v| v as f64));
    pad.push(w[w.len() - 1] as f64);
    let maxes: Vec<f64> = pad.windows(2).map(|p| p[0].max(p[1])).collect();
    maxes
        .windows(2)
        .map(|p| (0.5 * (p[0] + p[1])) as f32)
        .collect()
}

#[test]
fn blur_weights_matches_brute_force() {
    let mut rng = Pcg64::seed_from_u64(17);
    for &n in &[1usize, 2, 3, 5, 17, 128] {
        for _ in 0..20 {
            let w: Vec<f32> = (0..n)
                .map(|_| {
                    if rng.gen_bool(0.2) {
                        0.0
                    } else {
                        rng.gen_range(0.0f32..1.0)
                    }
                })
                .collect();
            let mut out = vec![0f32; n];
            blur_weights(&w, &mut out);
            // (a + b)/2 rounds the same way in f32 and f64 → f32, so the match is exact.
            assert_eq!(out, blur_ref(&w), "n = {n}, w = {w:?}");
        }
    }
    // A spike spreads to its neighbours: [0, 0, 1, 0, 0] → [0, 0.5, 1, 0.5, 0].
    let mut out = [0f32; 5];
    blur_weights(&[0.0, 0.0, 1.0, 0.0, 0.0], &mut out);
    assert_eq!(out, [0.0, 0.5, 1.0, 0.5, 0.0]);
    // Guard: non-finite and negative weights count as 0 (the reference would propagate NaN).
    blur_weights(&[f32::NAN, 0.5, -1.0, f32::INFINITY, 0.25], &mut out);
    assert_eq!(out, blur_ref(&[0.0, 0.5, 0.0, 0.0, 0.25]).as_slice());
}

#[test]
fn merge_sorted_is_a_sorted_permutation() {
    let mut rng = Pcg64::seed_from_u64(18);
    for _ in 0..500 {
        let (na, nb) = (rng.gen_range(0..20), rng.gen_range(0..20));
        // Coarse values from a small set so that ties between and within lists occur.
        let mut a: Vec<f32> = (0..na).map(|_| rng.gen_range(0..8) as f32 * 0.5).collect();
        let mut b: Vec<f32> = (0..nb).map(|_| rng.gen_range(0..8) as f32 * 0.5).collect();
        a.sort_by(|x, y| x.partial_cmp(y).unwrap());
        b.sort_by(|x, y| x.partial_cmp(y).unwrap());
        let mut out = vec![0f32; na + nb];
        merge_sorted(&a, &b, &mut out);
        let mut expect = [a.clone(), b.clone()].concat();
        expect.sort_by(|x, y| x.partial_cmp(y).unwrap());
        assert_eq!(out, expect, "a = {a:?}, b = {b:?}");
    }
}
