//! Tests of `msnerf::field::dense`, the fused dense layer on dfdx's tape: its forward values and
//! every gradient it writes (weights, bias, second-input weights, input) against f64
//! references of the closed forms (y = act(x·Wᵀ + x₂·W₂ᵀ + b); g = u ⊙ act'(z);
//! dW = gᵀx, db = Σ_rows g, dx = g·W), on row counts that cross the row blocks and end in
//! a partial one; ReLU's derivative at exactly 0; gradients of an activation read by two
//! layers adding up; and against dfdx's own `Linear` + `relu` autodiff on the same data.

use dfdx::nn::modules::Linear;
use dfdx::prelude::*;
use msnerf::field::dense::{dense, dense2, Act, Activation, BLOCK_ROWS};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

fn random(n: usize, rng: &mut Pcg64) -> Vec<f32> {
    (0..n).map(|_| rng.gen_range(-1.0f32..1.0)).collect()
}

fn weight<const O: usize, const I: usize>(dev: &Cpu, v: &[f32]) -> Tensor<Rank2<O, I>, f32, Cpu> {
    let mut t = dev.zeros();
    t.copy_from(v);
    t
}

fn bias<const O: usize>(dev: &Cpu, v: &[f32]) -> Tensor<Rank1<O>, f32, Cpu> {
    let mut t = dev.zeros();
    t.copy_from(v);
    t
}

/// f64 `x·Wᵀ` for x of n×i and w of o×i.
fn matmul_t(x: &[f32], w: &[f32], n: usize, i: usize, o: usize) -> Vec<f64> {
    let mut z = vec![0.0; n * o];
    for r in 0..n {
        for c in 0..o {
            z[r * o + c] = (0..i)
                .map(|k| x[r * i + k] as f64 * w[c * i + k] as f64)
                .sum();
        }
    }
    z
}

fn assert_close(name: &str, got: &[f32], want: &[f64], rel: f64) {
    assert_eq!(got.len(), want.len(), "{name}: length");
    let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-30);
    for (k, (&g, &w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g as f64 - w).abs() <= rel * scale,
            "{name}[{k}]: {g} vs reference {w} (scale {scale})"
        );
    }
}

/// The loss Σ u ⊙ y as a dfdx scalar, so that backward() runs the tape.
fn surrogate<const C: usize>(
    y: Act<C, OwnedTape<f32, Cpu>>,
    u: &[f32],
    dev: &Cpu,
) -> Tensor<Rank0, f32, Cpu, OwnedTape<f32, Cpu>> {
    let n = y.rows();
    let mut ut = dev.zeros_like(&(n, Const::<C>));
    ut.copy_from(u);
    (y.into_tensor() * ut).sum()
}

const I: usize = 5;
const I2: usize = 3;
const O: usize = 7;

#[test]
fn forward_and_gradients_match_the_closed_forms_in_f64() {
    let dev = Cpu::default();
    let mut rng = Pcg64::seed_from_u64(11);
    // Two full row blocks and a partial third.
    let n = 2 * BLOCK_ROWS + 37;
    let (xv, x2v) = (random(n * I, &mut rng), random(n * I2, &mut rng));
    let (wv, w2v, bv) = (
        random(O * I, &mut rng),
        random(O * I2, &mut rng),
        random(O, &mut rng),
    );
    let u = random(n * O, &mut rng);
    for act in [Activation::Relu, Activation::Identity] {
        for with_second in [false, true] {
            let (w, w2, b) = (
                weight::<O, I>(&dev, &wv),
                weight::<O, I2>(&dev, &w2v),
                bias::<O>(&dev, &bv),
            );
            let x = Act::<I>::from_host(&dev, &xv).traced();
            let x_id = x.untaped();
            let x2 = Act::<I2>::from_host(&dev, &x2v);
            let y = if with_second {
                dense2(x, &w, &x2, &w2, &b, act)
            } else {
                dense(x, &w, &b, act, true)
            };

            // Reference forward and backward in f64.
            let mut z = matmul_t(&xv, &wv, n, I, O);
            if with_second {
                z.iter_mut()
                    .zip(matmul_t(&x2v, &w2v, n, I2, O))
                    .for_each(|(a, b)| *a += b);
            }
            for r in 0..n {
                for c in 0..O {
                    z[r * O + c] += bv[c] as f64;
                }
            }
            let relu = act == Activation::Relu;
            let y_ref: Vec<f64> = z
                .iter()
                .map(|&v| if relu { v.max(0.0) } else { v })
                .collect();
            let g: Vec<f64> = z
                .iter()
                .zip(&u)
                .map(|(&v, &uu)| if relu && v <= 0.0 { 0.0 } else { uu as f64 })
                .collect();
            let mut dw = vec![0.0f64; O * I];
            let mut dw2 = vec![0.0f64; O * I2];
            let mut db = vec![0.0f64; O];
            let mut dx = vec![0.0f64; n * I];
            for r in 0..n {
                for c in 0..O {
                    let gv = g[r * O + c];
                    db[c] += gv;
                    for k in 0..I {
                        dw[c * I + k] += gv * xv[r * I + k] as f64;
                        dx[r * I + k] += gv * wv[c * I + k] as f64;
                    }
                    for k in 0..I2 {
                        dw2[c * I2 + k] += gv * x2v[r * I2 + k] as f64;
                    }
                }
            }

            let tag = format!("{act:?}, second input {with_second}");
            assert_close(&format!("y ({tag})"), y.values(), &y_ref, 1e-6);
            let grads = surrogate(y, &u, &dev).backward();
            assert_close(&format!("dW ({tag})"), &grads.get(&w).as_vec(), &dw, 1e-5);
            assert_close(&format!("db ({tag})"), &grads.get(&b).as_vec(), &db, 1e-5);
            assert_close(
                &format!("dx ({tag})"),
                &grads.get(&x_id).as_vec(),
                &dx,
                1e-5,
            );
            if with_second {
                assert_close(
                    &format!("dW2 ({tag})"),
                    &grads.get(&w2).as_vec(),
                    &dw2,
                    1e-5,
                );
            }
        }
    }
}

#[test]
fn relu_derivative_is_zero_at_exactly_zero_and_network_inputs_get_no_gradient() {
    // Zero weights and bias: every pre-activation is exactly 0, where ReLU's derivative is
    // taken as 0 (as dfdx's relu): nothing flows back.
    let dev = Cpu::default();
    let mut rng = Pcg64::seed_from_u64(3);
    let n = 50;
    let (w, b) = (dev.zeros::<Rank2<O, I>>(), dev.zeros::<Rank1<O>>());
    let x = Act::<I>::from_host(&dev, &random(n * I, &mut rng)).traced();
    let x_id = x.untaped();
    let y = dense(x, &w, &b, Activation::Relu, true);
    assert!(y.values().iter().all(|&v| v == 0.0));
    let mut grads = surrogate(y, &random(n * O, &mut rng), &dev).backward();
    assert!(grads.get(&w).as_vec().iter().all(|&v| v == 0.0));
    assert!(grads.get(&b).as_vec().iter().all(|&v| v == 0.0));
    assert!(grads.get(&x_id).as_vec().iter().all(|&v| v == 0.0));

    // With input_grad = false the input's gradient is never written (a network input).
    let wv = random(O * I, &mut rng);
    let w = weight::<O, I>(&dev, &wv);
    let x = Act::<I>::from_host(&dev, &random(n * I, &mut rng)).traced();
    let x_id = x.untaped();
    let y = dense(x, &w, &b, Activation::Identity, false);
    grads = surrogate(y, &random(n * O, &mut rng), &dev).backward();
    assert!(grads.get(&w).as_vec().iter().any(|&v| v != 0.0));
    grads.try_alloc_for(&x_id).unwrap();
    assert!(
        grads.get(&x_id).as_vec().iter().all(|&v| v == 0.0),
        "a network input received a gradient"
    );
}

#[test]
fn two_readers_of_one_activation_add_their_gradients_and_match_dfdx_autodiff() {
    // h = relu(x·W1ᵀ + b1) read by two heads, a = h·Waᵀ + ba and c = relu(h·Wcᵀ + bc);
    // L = Σ ua⊙a + Σ uc⊙c. The same network through dfdx's Linear, relu and with_empty_tape
    // is the reference for every parameter gradient and both outputs.
    const H: usize = 9;
    let dev = Cpu::default();
    let mut rng = Pcg64::seed_from_u64(5);
    let n = BLOCK_ROWS + 3;
    let xv = random(n * I, &mut rng);
    let (w1v, b1v) = (random(H * I, &mut rng), random(H, &mut rng));
    let (wav, bav) = (random(2 * H, &mut rng), random(2, &mut rng));
    let (wcv, bcv) = (random(O * H, &mut rng), random(O, &mut rng));
    let (ua, uc) = (random(n * 2, &mut rng), random(n * O, &mut rng));

    let (w1, b1) = (weight::<H, I>(&dev, &w1v), bias::<H>(&dev, &b1v));
    let (wa, ba) = (weight::<2, H>(&dev, &wav), bias::<2>(&dev, &bav));
    let (wc, bc) = (weight::<O, H>(&dev, &wcv), bias::<O>(&dev, &bcv));
    let x = Act::<I>::from_host(&dev, &xv).traced();
    let x_id = x.untaped();
    let h = dense(x, &w1, &b1, Activation::Relu, true);
    let a = dense(h.branch(), &wa, &ba, Activation::Identity, true);
    let c = dense(h, &wc, &bc, Activation::Relu, true);
    let (a_vals, c_vals) = (a.values().to_vec(), c.values().to_vec());
    let loss = surrogate(a, &ua, &dev) + surrogate(c, &uc, &dev);
    let grads = loss.backward();

    // dfdx's own modules on the same values.
    let l1 = Linear::<I, H, f32, Cpu> {
        weight: weight(&dev, &w1v),
        bias: bias(&dev, &b1v),
    };
    let la = Linear::<H, 2, f32, Cpu> {
        weight: weight(&dev, &wav),
        bias: bias(&dev, &bav),
    };
    let lc = Linear::<H, O, f32, Cpu> {
        weight: weight(&dev, &wcv),
        bias: bias(&dev, &bcv),
    };
    let mut xt = dev.zeros_like(&(n, Const::<I>));
    xt.copy_from(&xv);
    let x_ref_id = xt.clone();
    let hr = l1.forward(xt.leaky_traced()).relu();
    let ar = la.forward(hr.with_empty_tape());
    let cr = lc.forward(hr).relu();
    let (mut uat, mut uct) = (
        dev.zeros_like(&(n, Const::<2>)),
        dev.zeros_like(&(n, Const::<O>)),
    );
    uat.copy_from(&ua);
    uct.copy_from(&uc);
    let (ar_vals, cr_vals) = (ar.as_vec(), cr.as_vec());
    let ref_grads = ((ar * uat).sum() + (cr * uct).sum()).backward();

    let as64 = |v: Vec<f32>| v.into_iter().map(f64::from).collect::<Vec<_>>();
    assert_close("a", &a_vals, &as64(ar_vals), 1e-6);
    assert_close("c", &c_vals, &as64(cr_vals), 1e-6);
    for (name, ours, theirs) in [
        (
            "W1",
            grads.get(&w1).as_vec(),
            ref_grads.get(&l1.weight).as_vec(),
        ),
        (
            "b1",
            grads.get(&b1).as_vec(),
            ref_grads.get(&l1.bias).as_vec(),
        ),
        (
            "Wa",
            grads.get(&wa).as_vec(),
            ref_grads.get(&la.weight).as_vec(),
        ),
        (
            "ba",
            grads.get(&ba).as_vec(),
            ref_grads.get(&la.bias).as_vec(),
        ),
        (
            "Wc",
            grads.get(&wc).as_vec(),
            ref_grads.get(&lc.weight).as_vec(),
        ),
        (
            "bc",
            grads.get(&bc).as_vec(),
            ref_grads.get(&lc.bias).as_vec(),
        ),
        (
            "x",
            grads.get(&x_id).as_vec(),
            ref_grads.get(&x_ref_id).as_vec(),
        ),
    ] {
        let (ours, theirs): (Vec<f32>, Vec<f32>) = (ours, theirs);
        assert_close(name, &ours, &as64(theirs), 1e-5);
    }
}

#[test]
fn forward_without_a_tape_equals_the_traced_forward_bit_for_bit() {
    // Rendering (no tape) and training (tape) must see the same network.
    let dev = Cpu::default();
    let mut rng = Pcg64::seed_from_u64(8);
    let n = BLOCK_ROWS + 100;
    let (xv, x2v) = (random(n * I, &mut rng), random(n * I2, &mut rng));
    let (w, w2, b) = (
        weight::<O, I>(&dev, &random(O * I, &mut rng)),
        weight::<O, I2>(&dev, &random(O * I2, &mut rng)),
        bias::<O>(&dev, &random(O, &mut rng)),
    );
    let x2 = Act::<I2>::from_host(&dev, &x2v);
    let plain = dense2(
        Act::<I>::from_host(&dev, &xv),
        &w,
        &x2,
        &w2,
        &b,
        Activation::Relu,
    );
    let traced = dense2(
        Act::<I>::from_host(&dev, &xv).traced(),
        &w,
        &x2,
        &w2,
        &b,
        Activation::Relu,
    );
    assert_eq!(plain.values(), traced.values());
}

#[test]
fn product_matches_f64_on_odd_shapes() {
    // The benchmark's ceiling kernel: c = a·b, row-major, shapes that fill no SIMD tile.
    let mut rng = Pcg64::seed_from_u64(9);
    let (m, k, n) = (37, 19, 23);
    let (a, b) = (random(m * k, &mut rng), random(k * n, &mut rng));
    let mut c = vec![f32::NAN; m * n];
    msnerf::field::dense::product(&a, &b, &mut c, m, k, n);
    let want: Vec<f64> = (0..m * n)
        .map(|e| {
            (0..k)
                .map(|j| a[(e / n) * k + j] as f64 * b[j * n + e % n] as f64)
                .sum()
        })
        .collect();
    assert_close("c", &c, &want, 1e-6);
}
