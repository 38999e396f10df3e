//! Tests of `msnerf::ray::volume` in f64 (the functions are generic over Float): compositing
//! against closed forms (a constant-density slab, an opaque sample, the expected depth of a
//! slab, NeRF's δ_last = 1e10), and the analytic backward pass against central finite
//! differences of the forward pass on random and saturated rays. Fixed seeds throughout.

// Test code: reference values are printed to full precision, parallel arrays share one
// index, and table-driven cases are tuples.
#![allow(
    clippy::excessive_precision,
    clippy::needless_range_loop,
    clippy::type_complexity
)]

use msnerf::ray::volume::{
    composite, composite_backward, composite_keeping, deltas_and_mids, Composite, Spacing,
    LAST_DELTA,
};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

/// Composites in f64 and returns the result and the weights.
fn comp(
    sigma: &[f64],
    rgb: &[[f64; 3]],
    delta: &[f64],
    mid: &[f64],
    bg: Option<f64>,
) -> (Composite<f64>, Vec<f64>) {
    let mut w = vec![0.0; sigma.len()];
    let c = composite(sigma, rgb, delta, mid, bg, &mut w);
    (c, w)
}

fn linspace(a: f64, b: f64, n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| a + (b - a) * i as f64 / (n - 1) as f64)
        .collect()
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-300)
}

// ------------------------------------------------------------------ closed forms

#[test]
fn constant_density_slab_matches_the_closed_form() {
    // σ over a world length L, colour c: acc = 1 − e^{−σL}, C = c·acc + bg·e^{−σL}, for
    // any subdivision and any direction length (δ = Δt·‖d‖). Tolerance rel 1e-12 (f64
    // sums).
    let c = [0.2, 0.5, 0.9];
    for &(sigma, len) in &[(1.7f64, 2.3f64), (0.01, 4.0), (25.0, 1.0), (3.0, 0.001)] {
        for &n in &[1usize, 7, 64, 1000] {
            for &dir_norm in &[1.0f64, 1.5, 0.2] {
                // Fenceposts over t so that the world length is L.
                let t = linspace(2.0, 2.0 + len / dir_norm, n + 1);
                let (mut delta, mut mid) = (vec![0.0; n], vec![0.0; n]);
                deltas_and_mids(&t, Spacing::Intervals, dir_norm, &mut delta, &mut mid);
                let s = vec![sigma; n];
                let rgb = vec![c; n];
                let trans = (-sigma * len).exp();
                for bg in [None, Some(1.0), Some(0.3)] {
                    let (out, w) = comp(&s, &rgb, &delta, &mid, bg);
                    assert!(
                        rel(out.acc, 1.0 - trans) <= 1e-12,
                        "σ={sigma} L={len} n={n}: acc {} vs {}",
                        out.acc,
                        1.0 - trans
                    );
                    assert!(rel(w.iter().sum::<f64>(), 1.0 - trans) <= 1e-12);
                    for k in 0..3 {
                        let expect = c[k] * (1.0 - trans) + bg.unwrap_or(0.0) * trans;
                        assert!(
                            rel(out.rgb[k], expect) <= 1e-12,
                            "σ={sigma} L={len} n={n} bg={bg:?}: rgb {} vs {expect}",
                            out.rgb[k]
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn nerf_points_with_an_empty_last_sample_are_the_slab() {
    // Points spacing: δ_i = t_{i+1} − t_i and the last sample owns δ = 1e10; with σ = 0 there
    // it contributes nothing and the other points form a slab over [t_0, t_{n−1}].
    let (sigma, n) = (0.8, 65);
    let t = linspace(2.0, 6.0, n);
    let (mut delta, mut mid) = (vec![0.0; n], vec![0.0; n]);
    deltas_and_mids(&t, Spacing::Points, 1.0, &mut delta, &mut mid);
    assert_eq!(delta[n - 1], LAST_DELTA as f64);
    assert_eq!(mid, t, "points are their own representative depth");
    let mut s = vec![sigma; n];
    s[n - 1] = 0.0;
    let (out, _) = comp(&s, &vec![[0.4, 0.6, 0.1]; n], &delta, &mid, Some(1.0));
    let trans = (-sigma * 4.0f64).exp();
    assert!(rel(out.acc, 1.0 - trans) <= 1e-12);
    assert!(rel(out.rgb[0], 0.4 * (1.0 - trans) + trans) <= 1e-12);
}

#[test]
fn nerf_last_delta_makes_any_density_on_the_last_sample_opaque() {
    // NeRF's δ_last = 1e10 (×‖d‖): the last sample absorbs everything that reaches it unless
    // its density is exactly 0, so the background never shows (docs/methods.md, "Volume
    // rendering").
    let n = 16;
    let t = linspace(2.0, 6.0, n);
    for &dir_norm in &[1.0f64, 2.0, 1e-3] {
        let (mut delta, mut mid) = (vec![0.0; n], vec![0.0; n]);
        deltas_and_mids(&t, Spacing::Points, dir_norm, &mut delta, &mut mid);
        assert_eq!(delta[n - 1], 1e10 * dir_norm);
        let mut s = vec![0.05; n];
        let rgb: Vec<[f64; 3]> = (0..n).map(|i| [i as f64 / n as f64, 0.5, 0.0]).collect();
        // Transmittance reaching the last sample.
        let t_last = (-(0..n - 1).map(|i| s[i] * delta[i]).sum::<f64>()).exp();
        for &last in &[1e-4f64, 1e-3, 1.0] {
            s[n - 1] = last;
            let (out, w) = comp(&s, &rgb, &delta, &mid, Some(1.0));
            // 1 − e^{−1e10·σ·‖d‖} = 1 to f64 precision once σ‖d‖ ≥ 1e-8
            // (here ≥ 1e-7).
            assert!(
                rel(w[n - 1], t_last) <= 1e-12,
                "last weight {} vs T {t_last}",
                w[n - 1]
            );
            assert!((out.acc - 1.0).abs() <= 1e-12);
            let no_bg = comp(&s, &rgb, &delta, &mid, None).0;
            assert!(
                (out.rgb[0] - no_bg.rgb[0]).abs() <= 1e-12,
                "background must not show through"
            );
        }
        s[n - 1] = 0.0;
        let (out, _) = comp(&s, &rgb, &delta, &mid, Some(1.0));
        assert!(
            rel(out.acc, 1.0 - t_last) <= 1e-12,
            "σ_last = 0: the background shows"
        );
    }
}

#[test]
fn single_opaque_sample_takes_all_the_weight() {
    let n = 10;
    let t = linspace(2.0, 6.0, n + 1);
    let (mut delta, mut mid) = (vec![0.0; n], vec![0.0; n]);
    deltas_and_mids(&t, Spacing::Intervals, 1.0, &mut delta, &mut mid);
    let rgb: Vec<[f64; 3]> = (0..n)
        .map(|i| [0.1 * i as f64, 1.0 - 0.1 * i as f64, 0.5])
        .collect();
    for &opaque in &[1e4f64, 1e30, f64::INFINITY] {
        for k in [0usize, 4, 9] {
            let mut s = vec![0.0; n];
            s[k] = opaque;
            let (out, w) = comp(&s, &rgb, &delta, &mid, Some(1.0));
            for (i, &wi) in w.iter().enumerate() {
                assert_eq!(
                    wi,
                    if i == k { 1.0 } else { 0.0 },
                    "σ={opaque}, opaque sample {k}: w[{i}] = {wi}"
                );
            }
            assert_eq!(out.acc, 1.0);
            assert_eq!(
                out.rgb, rgb[k],
                "the pixel is the opaque sample's colour, no background"
            );
            assert_eq!(out.depth, mid[k]);
            // With density in front, the opaque sample keeps exactly what reaches it.
            if k > 0 {
                let mut s2 = s.clone();
                s2[0] = 0.3;
                let (_, w2) = comp(&s2, &rgb, &delta, &mid, None);
                let reach = (-0.3 * delta[0]).exp();
                assert!(rel(w2[k], reach) <= 1e-14 && rel(w2[0], 1.0 - reach) <= 1e-14);
            }
        }
    }
}

#[test]
fn expected_depth_of_a_slab() {
    // Empty space on [2, 3), density σ on [3, 3 + L]:
    // E[t | hit] = 3 + 1/σ − L e^{−σL}/(1 − e^{−σL}) for the continuous ray. Midpoint
    // compositing on 3000 intervals of 1e-3 differs from it by ≈ σδ²/12 (≤ 1e-6 here);
    // tolerance 2e-6.
    let (a, len) = (3.0f64, 2.0f64);
    let n = 3000;
    let t = linspace(2.0, a + len, n + 1);
    let (mut delta, mut mid) = (vec![0.0; n], vec![0.0; n]);
    deltas_and_mids(&t, Spacing::Intervals, 1.0, &mut delta, &mut mid);
    for &sigma in &[0.5f64, 2.0, 10.0] {
        let s: Vec<f64> = mid
            .iter()
            .map(|&m| if m >= a { sigma } else { 0.0 })
            .collect();
        let (out, _) = comp(&s, &vec![[0.5; 3]; n], &delta, &mid, None);
        let e = (-sigma * len).exp();
        let expect = a + 1.0 / sigma - len * e / (1.0 - e);
        assert!(
            (out.depth - expect).abs() <= 2e-6,
            "σ={sigma}: depth {} vs {expect}",
            out.depth
        );
    }
    // Nothing hit: depth is the far end (finite), not NeRF's 0/0.
    let (out, _) = comp(&vec![0.0; n], &vec![[0.5; 3]; n], &delta, &mid, None);
    assert_eq!(out.acc, 0.0);
    assert_eq!(out.depth, mid[n - 1]);
}

#[test]
fn weights_equal_transmittance_drops() {
    // w_i = T_i − T_{i+1} with T_i = exp(−Σ_{k<i} σ_k δ_k): checked against the products
    // form Π e^{−σ_k δ_k} in f64 on random rays (rel 1e-12 where T_i > 1e-200).
    let mut rng = Pcg64::seed_from_u64(21);
    for _ in 0..200 {
        let n = rng.gen_range(1..40);
        let s: Vec<f64> = (0..n)
            .map(|_| 10f64.powf(rng.gen_range(-3.0..2.0)))
            .collect();
        let delta: Vec<f64> = (0..n).map(|_| rng.gen_range(0.0..0.2)).collect();
        let mid: Vec<f64> = (0..n).map(|i| i as f64).collect();
        let (out, w) = comp(&s, &vec![[1.0; 3]; n], &delta, &mid, None);
        let mut trans = 1.0f64;
        for i in 0..n {
            let next = trans * (-s[i] * delta[i]).exp();
            if trans > 1e-200 {
                assert!(
                    (w[i] - (trans - next)).abs() <= 1e-12 * trans,
                    "w[{i}] = {} vs {}",
                    w[i],
                    trans - next
                );
            }
            trans = next;
        }
        assert!((out.acc - (1.0 - trans)).abs() <= 1e-12);
        assert!(
            (out.rgb[0] - out.acc).abs() <= 1e-12,
            "white samples: colour = acc"
        );
    }
}

// ------------------------------------------------------------------ backward vs finite differences

/// L = g · C(σ, c), the linearisation of any loss at the pixel.
fn loss(
    sigma: &[f64],
    rgb: &[[f64; 3]],
    delta: &[f64],
    mid: &[f64],
    bg: Option<f64>,
    g: [f64; 3],
) -> f64 {
    let (c, _) = comp(sigma, rgb, delta, mid, bg);
    g[0] * c.rgb[0] + g[1] * c.rgb[1] + g[2] * c.rgb[2]
}

/// A random ray; `saturated` pushes the total optical depth to 20..200.
fn random_ray(
    rng: &mut Pcg64,
    saturated: bool,
) -> (Vec<f64>, Vec<[f64; 3]>, Vec<f64>, Vec<f64>, Spacing) {
    let n = rng.gen_range(1..25);
    let spacing = if rng.gen_bool(0.5) {
        Spacing::Intervals
    } else {
        Spacing::Points
    };
    let mut t: Vec<f64> = (0..n + 1).map(|_| rng.gen_range(2.0..6.0)).collect();
    t.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let t = if spacing == Spacing::Points {
        t[..n].to_vec()
    } else {
        t
    };
    let dir_norm = rng.gen_range(0.5..2.0);
    let (mut delta, mut mid) = (vec![0.0; n], vec![0.0; n]);
    deltas_and_mids(&t, spacing, dir_norm, &mut delta, &mut mid);
    let (lo, hi) = if saturated { (0.0, 3.0) } else { (-3.0, 1.0) };
    let sigma: Vec<f64> = (0..n).map(|_| 10f64.powf(rng.gen_range(lo..hi))).collect();
    let rgb: Vec<[f64; 3]> = (0..n).map(|_| [rng.gen(), rng.gen(), rng.gen()]).collect();
    (sigma, rgb, delta, mid, spacing)
}

#[test]
fn composite_backward_matches_central_differences() {
    // Central differences in f64, fourth-order 5-point stencil, step h = 1e-3·max(σ, 0.01)
    // (2h < σ, so the stencil never crosses the kink at σ = 0; colours: 2-point, h = 1e-6,
    // C is linear in them). Truncation is ≲ (hδ)⁴/30 relative ≲ 3e-6 (hδ ≤ 0.1 even at
    // optical depth 100) and rounding ≲ n·1e-16/h ≲ 2e-10 absolute, so: |analytic − FD| ≤
    // 1e-4·|FD| + 1e-8·(1 + δ) for every gradient, and the relative test proper (≤ 1e-4) for
    // every gradient above 1e-5, which is most of them.
    let mut rng = Pcg64::seed_from_u64(22);
    let (mut checked_rel, mut worst_rel) = (0usize, 0f64);
    for case in 0..400 {
        let saturated = case % 3 == 0;
        let (sigma, rgb, delta, mid, _) = random_ray(&mut rng, saturated);
        let n = sigma.len();
        let bg = match case % 4 {
            0 => None,
            1 => Some(1.0),
            2 => Some(0.0),
            _ => Some(rng.gen()),
        };
        let g = [
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-1.0..1.0),
        ];
        let (mut gs, mut gc) = (vec![0.0; n], vec![[0.0; 3]; n]);
        composite_backward(&sigma, &rgb, &delta, bg, g, &mut gs, &mut gc);
        for j in 0..n {
            let h = 1e-3 * sigma[j].max(1e-2);
            let at = |k: f64| {
                let mut s = sigma.clone();
                s[j] += k * h;
                loss(&s, &rgb, &delta, &mid, bg, g)
            };
            let fd = (-at(2.0) + 8.0 * at(1.0) - 8.0 * at(-1.0) + at(-2.0)) / (12.0 * h);
            // Absolute floor scaled to the gradient's natural size δ·|g|.
            let floor = 1e-8 * (1.0 + delta[j]);
            assert!(
                (gs[j] - fd).abs() <= 1e-4 * fd.abs() + floor,
                "case {case} (saturated {saturated}) dL/dσ[{j}]: {} vs FD {fd}",
                gs[j]
            );
            if fd.abs() > 1e-5 {
                checked_rel += 1;
                worst_rel = worst_rel.max((gs[j] - fd).abs() / fd.abs());
            }
            for c in 0..3 {
                let (mut cp, mut cm) = (rgb.clone(), rgb.clone());
                cp[j][c] += 1e-6;
                cm[j][c] -= 1e-6;
                let fd = (loss(&sigma, &cp, &delta, &mid, bg, g)
                    - loss(&sigma, &cm, &delta, &mid, bg, g))
                    / 2e-6;
                assert!(
                    (gc[j][c] - fd).abs() <= 1e-4 * fd.abs() + 1e-9,
                    "case {case} dL/dc[{j}][{c}]: {} vs FD {fd}",
                    gc[j][c]
                );
            }
        }
    }
    assert!(
        checked_rel > 1000,
        "only {checked_rel} gradients were large enough for the relative test"
    );
    assert!(worst_rel <= 1e-4, "worst relative error {worst_rel}");
}

#[test]
fn kept_transmittances_are_the_closed_form_and_weights_their_differences() {
    // T_i = exp(−Σ_{k<i} σ_k δ_k) for i ≤ n (T_0 = 1), summed here independently; the
    // weights are composite's, bit for bit, and w_i = T_i − T_{i+1} (rel 1e-12 where the
    // difference is not a cancellation: w_i ≥ 1e-6·T_i).
    let mut rng = Pcg64::seed_from_u64(31);
    for case in 0..200 {
        let (sigma, rgb, delta, mid, _) = random_ray(&mut rng, case % 3 == 0);
        let n = sigma.len();
        let bg = (case % 2 == 0).then_some(0.5);
        let (plain, w_plain) = comp(&sigma, &rgb, &delta, &mid, bg);
        let (mut w, mut t) = (vec![0.0; n], vec![f64::NAN; n + 1]);
        let kept = composite_keeping(&sigma, &rgb, &delta, &mid, bg, &mut w, &mut t);
        assert_eq!(kept, plain, "case {case}: the same pixel");
        assert_eq!(w, w_plain, "case {case}: the same weights");
        let mut depth = 0f64;
        for i in 0..=n {
            let exact = (-depth).exp();
            assert!(
                rel(t[i], exact) <= 1e-12,
                "case {case} T[{i}] {} vs {exact}",
                t[i]
            );
            if i < n {
                depth += sigma[i] * delta[i];
                if w[i] >= 1e-6 * t[i] {
                    let diff = t[i] - (-depth).exp();
                    assert!(
                        rel(w[i], diff) <= 1e-9,
                        "case {case} w[{i}] {} vs {diff}",
                        w[i]
                    );
                }
            }
        }
    }
}

#[test]
fn backward_is_zero_where_nothing_can_change() {
    // Behind an opaque sample nothing matters: dL/dσ and dL/dc vanish exactly; the opaque
    // sample's own density gradient is 0 (already e^{−∞}); the colour gradient is g.
    let n = 6;
    let delta = vec![0.5; n];
    let rgb = vec![[0.3, 0.6, 0.9]; n];
    let mut sigma = vec![0.2; n];
    sigma[2] = f64::INFINITY;
    let g = [1.0, -2.0, 0.5];
    let (mut gs, mut gc) = (vec![0.0; n], vec![[0.0; 3]; n]);
    composite_backward(&sigma, &rgb, &delta, Some(1.0), g, &mut gs, &mut gc);
    for j in 3..n {
        assert_eq!(gs[j], 0.0);
        assert_eq!(gc[j], [0.0; 3]);
    }
    assert_eq!(gs[2], 0.0);
    assert!(gs.iter().all(|v| v.is_finite()));
    let t2 = (-0.2f64 * 0.5 * 2.0).exp();
    for c in 0..3 {
        assert!(rel(gc[2][c], g[c] * t2) <= 1e-14);
    }
}
