//! Tests of `msnerf::train::optim`: Adam against a hand-computed f64 reference (PyTorch's bias
//! correction, ε outside the square root), convergence on an ill-conditioned quadratic,
//! and the log-linear learning-rate schedule (endpoints, geometric-mean midpoint, NeRF's
//! formula, clamping).

use dfdx::prelude::*;
use msnerf::field::mlp::device;
use msnerf::field::Param;
use msnerf::train::optim::{learning_rate, Adam};

/// Adam in f64, one parameter vector: returns the new (w, m, v). The hyper-parameters are
/// the exact values of the f32 constants (0.9f32 = 0.89999998, 0.999f32 = 0.99900001, so
/// 1 − β2 is 1.3e-5 off 1e-3 in relative terms; the bias correction uses the same β2, so
/// this is consistent Adam with a slightly different β2, and the reference must use it).
fn adam_ref(
    w: &[f64],
    m: &[f64],
    v: &[f64],
    g: &[f64],
    step: i32,
    lr: f64,
) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let (b1, b2, eps) = (0.9f32 as f64, 0.999f32 as f64, 1e-8f32 as f64);
    let (mut w2, mut m2, mut v2) = (w.to_vec(), m.to_vec(), v.to_vec());
    for i in 0..w.len() {
        m2[i] = b1 * m[i] + (1.0 - b1) * g[i];
        v2[i] = b2 * v[i] + (1.0 - b2) * g[i] * g[i];
        let mh = m2[i] / (1.0 - b1.powi(step));
        let vh = v2[i] / (1.0 - b2.powi(step));
        w2[i] = w[i] - lr * mh / (vh.sqrt() + eps);
    }
    (w2, m2, v2)
}

#[test]
fn adam_steps_match_a_hand_computed_f64_update() {
    let dev = device();
    let mut a: Tensor<Rank1<4>, f32, Cpu> = dev.tensor([0.5, -1.0, 2.0, 0.0]);
    let mut b: Tensor<Rank2<2, 2>, f32, Cpu> = dev.tensor([[1.0, 1.0], [-3.0, 0.25]]);
    let mut opt = Adam::new(&[4, 4]);
    assert_eq!(
        (opt.beta1, opt.beta2, opt.eps, opt.step),
        (0.9, 0.999, 1e-8, 0),
        "nerf-pytorch / Mip-NeRF defaults"
    );
    // Gradients per step: ordinary, zero, tiny (1e-10: ε dominates, update ≈ lr·0.0099;
    // with ε inside the square root it would be ≈ lr·1e-6), huge, and sign changes.
    let grads: [[Vec<f32>; 2]; 3] = [
        [vec![0.3, 0.0, 1e-10, -2.0], vec![1e3, -1e3, 0.01, 5.0]],
        [vec![-0.1, 0.0, 1e-10, -2.0], vec![1e3, 1e3, 0.02, -5.0]],
        [vec![0.2, 1.0, 3e-10, 0.5], vec![-1e3, 1e-3, 0.0, 5.0]],
    ];
    let lrs = [1e-3f32, 5e-4, 2e-3];
    let mut w_ref: Vec<Vec<f64>> = vec![
        a.read().iter().map(|&x| x as f64).collect(),
        b.read().iter().map(|&x| x as f64).collect(),
    ];
    let mut m_ref = vec![vec![0.0f64; 4]; 2];
    let mut v_ref = vec![vec![0.0f64; 4]; 2];
    for (s, (g, &lr)) in grads.iter().zip(&lrs).enumerate() {
        let before = [a.read(), b.read()];
        opt.update(
            vec![
                ("a".into(), &mut a as &mut dyn Param),
                ("b".into(), &mut b as &mut dyn Param),
            ],
            g,
            lr,
        );
        assert_eq!(opt.step, s as u64 + 1);
        let after = [a.read(), b.read()];
        for k in 0..2 {
            let g64: Vec<f64> = g[k].iter().map(|&x| x as f64).collect();
            let (w2, m2, v2) = adam_ref(
                &w_ref[k],
                &m_ref[k],
                &v_ref[k],
                &g64,
                s as i32 + 1,
                lr as f64,
            );
            for i in 0..4 {
                // Compare the update, not the weight: |Δ32 − Δ64| ≤ 1e-5·|Δ64|
                // (f32 moments) + 2.4e-7·|w| (two f32 roundings of the weight).
                let d32 = after[k][i] as f64 - before[k][i] as f64;
                let d64 = w2[i] - w_ref[k][i];
                let tol = 1e-5 * d64.abs() + 2.4e-7 * w2[i].abs().max(1e-30);
                assert!(
                    (d32 - d64).abs() <= tol,
                    "step {} param {k}[{i}]: update {d32} vs f64 {d64}",
                    s + 1
                );
                let rel = |x: f32, y: f64| (x as f64 - y).abs() <= 1e-5 * y.abs() + 1e-37;
                assert!(
                    rel(opt.m[k][i], m2[i]) && rel(opt.v[k][i], v2[i]),
                    "step {} moments of {k}[{i}]",
                    s + 1
                );
            }
            // Carry the f64 reference from the f32 weights so rounding does not accumulate.
            w_ref[k] = after[k].iter().map(|&x| x as f64).collect();
            m_ref[k] = m2;
            v_ref[k] = v2;
        }
        if s == 0 {
            // First step: m̂ = g and v̂ = g², so the update is lr·g/(|g| + ε): ±lr for
            // ordinary gradients, exactly 0 for a zero gradient, lr·1e-10/(1e-10 + 1e-8) for
            // the tiny one.
            assert_eq!(after[0][1], before[0][1]);
            let tiny = before[0][2] as f64 - after[0][2] as f64;
            assert!(
                (tiny - 1e-3 * 1e-10 / (1e-10 + 1e-8)).abs() <= 1e-8,
                "ε placement: update {tiny}"
            );
            assert!((after[1][0] as f64 - (1.0 - 1e-3)).abs() <= 1e-7);
        }
    }
}

#[test]
fn adam_converges_on_an_ill_conditioned_quadratic() {
    // f(w) = Σ a_i (w_i − b_i)², curvatures spanning 1e4; 3000 steps with the log-linear
    // schedule 0.1 → 1e-4. Adam is invariant to per-coordinate scale, so every coordinate
    // must end within 1e-3 of its minimum (the final step size is ~1e-4).
    let dev = device();
    let a = [1.0f32, 100.0, 0.01, 5.0];
    let target = [0.5f32, -1.0, 2.0, 0.0];
    let mut w: Tensor<Rank1<4>, f32, Cpu> = dev.tensor([0.0, 0.0, 0.0, 3.0]);
    let f = |w: &[f32]| -> f64 {
        (0..4)
            .map(|i| a[i] as f64 * ((w[i] - target[i]) as f64).powi(2))
            .sum()
    };
    let f0 = f(&w.read());
    let mut opt = Adam::new(&[4]);
    let total = 3000;
    for it in 0..total {
        let cur = w.read();
        let g: Vec<f32> = (0..4).map(|i| 2.0 * a[i] * (cur[i] - target[i])).collect();
        opt.update(
            vec![("w".into(), &mut w as &mut dyn Param)],
            &[g],
            learning_rate(it, total, 0.1, 1e-4),
        );
    }
    let end = w.read();
    for i in 0..4 {
        assert!(
            (end[i] - target[i]).abs() < 1e-3,
            "coordinate {i}: {} vs {}",
            end[i],
            target[i]
        );
    }
    assert!(f(&end) < 1e-6 * f0, "f fell from {f0} to {}", f(&end));
}

#[test]
fn learning_rate_endpoints_midpoint_and_clamping() {
    let rel = |a: f32, b: f64| ((a as f64 - b) / b).abs();
    let (init, fin, total) = (5e-4f32, 5e-5f32, 100_000usize);
    assert!(rel(learning_rate(0, total, init, fin), init as f64) <= 1e-7);
    assert!(rel(learning_rate(total, total, init, fin), fin as f64) <= 1e-7);
    // Log-linear: the midpoint is the geometric mean.
    let gm = ((init as f64) * (fin as f64)).sqrt();
    assert!(rel(learning_rate(total / 2, total, init, fin), gm) <= 1e-6);
    // Clamped after the end, strictly decreasing before it.
    assert_eq!(
        learning_rate(3 * total, total, init, fin),
        learning_rate(total, total, init, fin)
    );
    let mut prev = f32::INFINITY;
    for it in (0..=total).step_by(997) {
        let lr = learning_rate(it, total, init, fin);
        assert!(lr < prev, "not decreasing at {it}");
        prev = lr;
    }
    // NeRF's 5e-4·0.1^(step/500k) with lrate_decay = 500 (docs/methods.md, "Training"), and
    // Mip-NeRF's 5e-4 → 5e-6 over 1M steps, at a few steps.
    for &step in &[0usize, 1, 12_345, 250_000, 499_999, 500_000] {
        let nerf = 5e-4 * 0.1f64.powf(step as f64 / 500_000.0);
        assert!(
            rel(learning_rate(step, 500_000, 5e-4, 5e-5), nerf) <= 1e-6,
            "step {step}"
        );
        let mip = 5e-4 * (5e-6f64 / 5e-4).powf(step as f64 / 1e6);
        assert!(
            rel(learning_rate(step, 1_000_000, 5e-4, 5e-6), mip) <= 1e-6,
            "step {step}"
        );
    }
    // A zero-length schedule is finite: init at 0, final afterwards.
    assert_eq!(
        learning_rate(0, 0, init, fin),
        learning_rate(0, 1, init, fin)
    );
    assert!(rel(learning_rate(5, 0, init, fin), fin as f64) <= 1e-7);
}
