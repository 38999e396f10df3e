//! Tests of `msnerf::field::mlp`: network input widths per method, parameter counts against
//! NeRF's layer list (595,844 per MLP for the paper architecture), and the parameter
//! gradients of `Mlp::forward_backward` (host-injected upstream gradient) against central
//! finite differences of `Mlp::forward`; the initialisations (PyTorch's default, the same
//! bits as before it was a choice; Glorot-uniform's bound, variance and zero biases). Run
//! from the repository root (cargo does), so that `pipelines/` resolves. Fixed seeds
//! throughout.

use msnerf::config::{load_preset, Init, METHOD_NAMES};
use msnerf::field::mlp::{build_mlp, build_mlp_with, Mlp, ViewDirs, DIR_FEATURES};
use msnerf::method::Method;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

/// NeRF's parameter count from nerf-pytorch's layer list (docs/methods.md, "Networks"): Linear(in,
/// W), then D − 1 Linear(W, W) of which the one after the skip takes W + in, the density head
/// Linear(W, 1), the feature layer Linear(W, W), the view layer Linear(W + 27, H) and the RGB head
/// Linear(H, 3). `skip` is the index of the layer that takes the concatenation (nerf-pytorch's
/// skips = [4] concatenates after layer 4, so layer 5 takes it).
fn nerf_reference_count(inp: usize, w: usize, depth: usize, skip: usize, h: usize) -> usize {
    let lin = |i: usize, o: usize| i * o + o;
    let mut total = lin(inp, w);
    for layer in 1..depth {
        total += lin(if layer == skip { w + inp } else { w }, w);
    }
    total + lin(w, 1) + lin(w, w) + lin(w + DIR_FEATURES, h) + lin(h, 3)
}

fn param_lens(net: &mut Mlp) -> Vec<usize> {
    net.params_mut().iter().map(|(_, p)| p.len()).collect()
}

#[test]
fn position_features_per_method_and_network_input_widths() {
    let expect = [
        ("nerf", 63usize),
        ("scale_raw", 64),
        ("scale_pe", 71),
        ("scale_log", 71),
        ("mipnerf", 96),
    ];
    assert_eq!(METHOD_NAMES.len(), expect.len());
    for (name, width) in expect {
        let m = Method::load(name, &load_preset("cpu").unwrap()).unwrap();
        assert_eq!(m.position_features(), width, "{name}: position features");
        assert_eq!(
            3 + 6 * msnerf::method::DIRECTION_BANDS,
            DIR_FEATURES,
            "{name}: view features"
        );
        // Every preset's architecture builds for every method, with that input width.
        for preset in ["tiny", "cpu", "paper"] {
            let p = load_preset(preset).unwrap();
            let [w, depth, skip, view] = [
                p.model.width,
                p.model.depth,
                p.model.skip,
                p.model.view_width,
            ]
            .map(|v| v.expect("an MLP preset"));
            let mut net = build_mlp(width, w, depth, skip, 0).unwrap();
            assert_eq!(net.in_features(), width, "{name}/{preset}: in_features");
            assert_eq!((net.width(), net.depth()), (w, depth));
            let counted = nerf_reference_count(width, w, depth, skip, view);
            assert_eq!(
                net.num_params(),
                counted,
                "{name}/{preset}: num_params vs NeRF's layer list"
            );
            assert_eq!(
                param_lens(&mut net).iter().sum::<usize>(),
                counted,
                "{name}/{preset}: Σ params_mut lengths"
            );
        }
    }
    // Any position-feature width builds; a hidden width that is not a multiple of 32 (the
    // view layer's W/2 must be a multiple of the kernel's 16 columns), zero inputs or zero
    // layers are errors, not panics.
    assert_eq!(build_mlp(65, 32, 4, 2, 0).unwrap().in_features(), 65);
    assert!(build_mlp(63, 48, 4, 2, 0).is_err());
    assert!(build_mlp(63, 0, 4, 2, 0).is_err());
    assert!(build_mlp(63, 2048, 4, 2, 0).is_err());
    assert!(build_mlp(0, 32, 4, 2, 0).is_err());
    assert!(build_mlp(63, 32, 0, 0, 0).is_err());
}

#[test]
fn paper_architecture_has_nerfs_parameter_count() {
    // 8×256, skip into layer 5, 63 inputs: 595,844 per MLP, 1,191,688 for coarse + fine
    // (docs/methods.md, "Networks"). The skip layer is split here into Linear(256, 256) +
    // UnbiasedLinear(63, 256): 256·256 + 256 + 63·256 = 319·256 + 256, exactly nerf-pytorch's
    // Linear(319, 256), and the view layer likewise (256·128 + 128 + 27·128 = Linear(283, 128)). So
    // the split layout changes no count.
    let mut net = build_mlp(63, 256, 8, 5, 0).unwrap();
    assert_eq!(nerf_reference_count(63, 256, 8, 5, 128), 595_844);
    assert_eq!(net.num_params(), 595_844);
    assert_eq!(param_lens(&mut net).iter().sum::<usize>(), 595_844);
    assert_eq!(2 * net.num_params(), 1_191_688);
    // Mip-NeRF's single MLP on 96 IPE features: 612,740 (ibid.).
    let mip = build_mlp(96, 256, 8, 5, 0).unwrap();
    assert_eq!(mip.num_params(), 612_740);
    // Names are unique and ordered as documented.
    let names: Vec<String> = net.params_mut().into_iter().map(|(n, _)| n).collect();
    assert_eq!(names[0], "layer0.weight");
    assert!(
        names.contains(&"skip_input.weight".to_string())
            && names.contains(&"view_dir.weight".to_string())
    );
    let mut sorted = names.clone();
    sorted.sort();
    sorted.dedup();
    assert_eq!(sorted.len(), names.len(), "duplicate parameter names");
}

#[test]
fn initialisation_is_seeded_and_within_pytorch_bounds() {
    let read_all = |net: &mut Mlp| -> Vec<Vec<f32>> {
        net.params_mut().iter().map(|(_, p)| p.read()).collect()
    };
    let mut a = build_mlp(63, 32, 4, 2, 42).unwrap();
    let mut b = build_mlp(63, 32, 4, 2, 42).unwrap();
    let mut c = build_mlp(63, 32, 4, 2, 43).unwrap();
    let (pa, pb, pc) = (read_all(&mut a), read_all(&mut b), read_all(&mut c));
    assert_eq!(pa, pb, "same seed, same weights");
    assert_ne!(pa, pc, "different seed, different weights");
    // PyTorch's default Linear init: U(±1/√fan_in); the skip layer's fan-in is W + IN.
    let names: Vec<String> = a.params_mut().into_iter().map(|(n, _)| n).collect();
    for (name, values) in names.iter().zip(&pa) {
        let fan_in = match name.as_str() {
            "layer0.weight" | "layer0.bias" => 63,
            "layer2.weight" | "layer2.bias" | "skip_input.weight" => 32 + 63,
            _ => continue,
        };
        let bound = 1.0 / (fan_in as f32).sqrt();
        assert!(
            values.iter().all(|v| v.abs() <= bound),
            "{name} exceeds ±1/√{fan_in}"
        );
        assert!(
            values.iter().any(|v| v.abs() > 0.5 * bound),
            "{name} looks unscaled"
        );
    }
}

/// The fans of each parameter's layer in NeRF's layer list (the split skip and view
/// layers count as the whole concatenated layer: Linear(W + IN, W), Linear(W + 27, H)).
fn layer_fans(name: &str, inp: usize, w: usize, skip: usize) -> (usize, usize) {
    let h = w / 2;
    let layer = name.split('.').next().unwrap();
    match layer {
        "layer0" => (inp, w),
        "skip_input" => (w + inp, w),
        "sigma" => (w, 1),
        "feature" => (w, w),
        "view" | "view_dir" => (w + DIR_FEATURES, h),
        "rgb" => (h, 3),
        _ => {
            let k: usize = layer.trim_start_matches("layer").parse().unwrap();
            (if k == skip { w + inp } else { w }, w)
        }
    }
}

#[test]
fn glorot_init_draws_weights_within_its_bound_with_its_variance_and_zero_biases() {
    // Mip-NeRF's network at the paper size (96 IPE features, 8×256, skip into layer 5),
    // Glorot-uniform as google/mipnerf: weights U(±√(6/(fan_in + fan_out))), biases 0.
    let (inp, w, skip) = (96, 256, 5);
    let mut net = build_mlp_with(inp, w, 8, skip, Init::Glorot, 3).unwrap();
    let mut again = build_mlp_with(inp, w, 8, skip, Init::Glorot, 3).unwrap();
    let mut large = 0;
    for ((name, p), (_, q)) in net.params_mut().into_iter().zip(again.params_mut()) {
        let v = p.read();
        assert_eq!(v, q.read(), "{name}: same seed, same weights");
        if name.ends_with(".bias") {
            assert!(
                v.iter().all(|&b| b == 0.0),
                "{name}: Glorot biases are zero"
            );
            continue;
        }
        let (fan_in, fan_out) = layer_fans(&name, inp, w, skip);
        let bound = (6.0 / (fan_in + fan_out) as f64).sqrt();
        // One ulp of slack for the f32 rounding of the bound itself.
        let max = v.iter().fold(0f64, |m, &x| m.max(x.abs() as f64));
        assert!(
            max <= bound * (1.0 + 1e-6),
            "{name}: |w| up to {max}, beyond √(6/({fan_in} + {fan_out})) = {bound}"
        );
        if v.len() >= 16_384 {
            // U(±b) has variance b²/3; the sample variance of n ≥ 16k draws is within
            // ±0.7 % of it at 1σ (var(x²)/E(x²)² = 4/5): 3 % is 4σ.
            let n = v.len() as f64;
            let mean = v.iter().map(|&x| x as f64).sum::<f64>() / n;
            let var = v.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / (n - 1.0);
            let want = bound * bound / 3.0;
            assert!(
                (var / want - 1.0).abs() < 0.03,
                "{name}: sample variance {var:.3e}, U(±{bound:.4}) has {want:.3e}"
            );
            assert!(
                max > 0.99 * bound,
                "{name}: draws stop at {max}, bound {bound}"
            );
            large += 1;
        }
    }
    // layer0..7, skip_input, feature and the view layer's W-wide half are large enough for
    // the variance (view_dir is 128×27, the heads smaller).
    assert_eq!(large, 11);
}

/// The weights PyTorch's default init drew before the initialisation became a choice
/// (the seed formula of `Layer::new` then): one Pcg64 stream, layers in NeRF's order,
/// weights then bias, each U(±1/√fan_in) in f32.
fn pytorch_init_as_before(
    inp: usize,
    w: usize,
    depth: usize,
    skip: usize,
    seed: u64,
) -> Vec<Vec<f32>> {
    let h = w / 2;
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut out = Vec::new();
    let mut layer = |outs: usize, ins: usize, fan_in: usize, bias: bool| {
        let b = 1.0 / (fan_in as f32).sqrt();
        out.push((0..outs * ins).map(|_| rng.gen_range(-b..b)).collect());
        if bias {
            out.push((0..outs).map(|_| rng.gen_range(-b..b)).collect());
        }
    };
    layer(w, inp, inp, true);
    for k in 1..depth {
        layer(w, w, if k == skip { w + inp } else { w }, true);
    }
    layer(w, inp, w + inp, false);
    layer(1, w, w, true);
    layer(w, w, w, true);
    layer(h, w, w + DIR_FEATURES, true);
    layer(h, DIR_FEATURES, w + DIR_FEATURES, false);
    layer(3, h, h, true);
    out
}

#[test]
fn pytorch_init_is_the_default_and_draws_the_same_bits_as_before() {
    let bits = |net: &mut Mlp| -> Vec<Vec<u32>> {
        net.params_mut()
            .iter()
            .map(|(_, p)| p.read().iter().map(|v| v.to_bits()).collect())
            .collect()
    };
    let as_bits = |v: Vec<Vec<f32>>| -> Vec<Vec<u32>> {
        v.iter()
            .map(|l| l.iter().map(|x| x.to_bits()).collect())
            .collect()
    };
    for (inp, w, depth, skip, seed) in [(63, 32, 4, 2, 42), (96, 64, 4, 2, 3), (71, 256, 8, 5, 7)] {
        let want = as_bits(pytorch_init_as_before(inp, w, depth, skip, seed));
        let mut default = build_mlp(inp, w, depth, skip, seed).unwrap();
        let mut named = build_mlp_with(inp, w, depth, skip, Init::PyTorch, seed).unwrap();
        assert_eq!(bits(&mut default), want, "IN={inp} W={w}: default init");
        assert_eq!(bits(&mut named), want, "IN={inp} W={w}: init = pytorch");
    }
    // A preset without `model.init` means PyTorch's; the cpu preset's networks (through the
    // method, whose seed formula is 2·seed + 1 for the coarse network) are those weights.
    let cpu = load_preset("cpu").unwrap();
    assert_eq!(cpu.model.init, "pytorch");
    assert_eq!(cpu.model.init().unwrap(), Init::PyTorch);
    let m = Method::load("mipnerf", &cpu).unwrap();
    let mut nets = m.build_networks(&cpu.model, 0).unwrap();
    let want = as_bits(pytorch_init_as_before(96, 64, 4, 2, 1));
    let coarse: Vec<Vec<f32>> = nets
        .coarse
        .params_mut()
        .iter()
        .map(|(_, p)| p.read())
        .collect();
    assert_eq!(as_bits(coarse), want, "mipnerf / cpu: PyTorch's init");
}

// ------------------------------------------------------------------ gradients

struct Case {
    x: Vec<f32>,
    d: Vec<f32>,
    n: usize,
    gs: Vec<f32>,
    gc: Vec<f32>,
}

impl Case {
    fn new(inp: usize, n: usize, seed: u64) -> Self {
        let mut rng = Pcg64::seed_from_u64(seed);
        let mut r =
            |k: usize| -> Vec<f32> { (0..k).map(|_| rng.gen_range(-1.0f32..1.0)).collect() };
        Case {
            x: r(n * inp),
            d: r(n * DIR_FEATURES),
            n,
            gs: r(n),
            gc: r(3 * n),
        }
    }
    /// The linear upstream loss L = Σ g_σ·σ_raw + Σ g_c·c_raw, in f64.
    fn loss(&self, net: &Mlp) -> f64 {
        let (s, c) = net.forward(self.x.clone(), ViewDirs::per_sample(self.d.clone()), self.n);
        let a: f64 = s
            .iter()
            .zip(&self.gs)
            .map(|(&v, &g)| v as f64 * g as f64)
            .sum();
        let b: f64 = c
            .iter()
            .zip(&self.gc)
            .map(|(&v, &g)| v as f64 * g as f64)
            .sum();
        a + b
    }
    fn analytic(&self, net: &mut Mlp, acc: &mut [Vec<f32>]) -> (Vec<f32>, Vec<f32>) {
        let mut seen = (Vec::new(), Vec::new());
        let (gs, gc) = (self.gs.clone(), self.gc.clone());
        net.forward_backward(
            self.x.clone(),
            ViewDirs::per_sample(self.d.clone()),
            self.n,
            &mut |s: &[f32], c: &[f32]| {
                seen = (s.to_vec(), c.to_vec());
                (gs.clone(), gc.clone())
            },
            acc,
        );
        seen
    }
}

fn set_param(net: &mut Mlp, k: usize, i: usize, value: f32) {
    let mut ps = net.params_mut();
    let p = &mut ps[k].1;
    let mut v = p.read();
    v[i] = value;
    p.write(&v);
}

#[test]
fn forward_backward_parameter_gradients_match_finite_differences() {
    // Tiny nets (width 32, depth 4, skip into layer 2) for the narrowest and widest inputs,
    // 6 samples, a random linear upstream; 6 random entries of every parameter tensor.
    //
    // The raw outputs are piecewise linear in any one parameter (ReLU net, linear heads), so
    // between ReLU kinks differences are exact up to the f32 rounding of the forward (L is
    // good to ~4e-8, measured; allowance 1e-6/ε on a difference quotient). A step is used
    // only where it is kink-free, i.e. the forward and backward one-sided quotients agree
    // (|fwd − bwd| ≤ 2e-6/ε + 1e-3·|fwd|); steps ε = 1e-2, 1e-3, 1e-4 are tried in turn.
    // There the central difference must match: |analytic − FD| ≤ 1e-2·|analytic| + 1e-6/ε.
    // At most 5% of the entries may have a kink within 1e-4 (then they are not checked).
    for &inp in &[63usize, 96] {
        let mut net = build_mlp(inp, 32, 4, 2, 5).unwrap();
        let case = Case::new(inp, 6, 6);
        let lens = param_lens(&mut net);
        let mut acc: Vec<Vec<f32>> = lens.iter().map(|&k| vec![0.0; k]).collect();
        let (s_seen, c_seen) = case.analytic(&mut net, &mut acc);
        // The upstream sees the forward's raw outputs.
        let (s0, c0) = net.forward(case.x.clone(), ViewDirs::per_sample(case.d.clone()), case.n);
        for (a, b) in s_seen.iter().chain(&c_seen).zip(s0.iter().chain(&c0)) {
            assert!(
                (a - b).abs() <= 1e-6 * (1.0 + b.abs()),
                "upstream saw {a}, forward gives {b}"
            );
        }
        let l0 = case.loss(&net);
        let names: Vec<String> = net.params_mut().into_iter().map(|(n, _)| n).collect();
        let mut rng = Pcg64::seed_from_u64(7);
        let (mut checks, mut kinked) = (0usize, 0usize);
        for k in 0..lens.len() {
            // Every parameter tensor receives gradient (the skip input and the view input too).
            assert!(
                acc[k].iter().any(|g| g.abs() > 1e-6),
                "{}: no gradient reached it",
                names[k]
            );
            for _ in 0..6 {
                let i = rng.gen_range(0..lens[k]);
                let orig = net.params_mut()[k].1.read()[i];
                let an = acc[k][i] as f64;
                checks += 1;
                let mut verified = false;
                for eps in [1e-2f32, 1e-3, 1e-4] {
                    set_param(&mut net, k, i, orig + eps);
                    let lp = case.loss(&net);
                    set_param(&mut net, k, i, orig - eps);
                    let lm = case.loss(&net);
                    set_param(&mut net, k, i, orig);
                    // The actual f32 steps, not the nominal ones.
                    let (hp, hm) = (
                        (orig + eps) as f64 - orig as f64,
                        orig as f64 - (orig - eps) as f64,
                    );
                    let (fwd, bwd) = ((lp - l0) / hp, (l0 - lm) / hm);
                    let noise = 1e-6 / eps as f64;
                    if (fwd - bwd).abs() > 2.0 * noise + 1e-3 * fwd.abs() {
                        continue; // a ReLU kink within ±ε
                    }
                    let fd = (lp - lm) / (hp + hm);
                    assert!(
                        (an - fd).abs() <= 1e-2 * an.abs() + noise,
                        "IN={inp} {}[{i}]: analytic {an} vs FD {fd} (ε = {eps})",
                        names[k]
                    );
                    verified = true;
                    break;
                }
                kinked += usize::from(!verified);
            }
        }
        assert!(
            kinked * 20 <= checks,
            "{kinked} of {checks} entries sit on a kink"
        );
        // The parameters were restored exactly.
        let (s1, c1) = net.forward(case.x.clone(), ViewDirs::per_sample(case.d.clone()), case.n);
        assert_eq!((s1, c1), (s0, c0));
    }
}

#[test]
fn forward_backward_adds_to_the_gradient_buffers() {
    let mut net = build_mlp(71, 32, 4, 2, 8).unwrap();
    let case = Case::new(71, 4, 9);
    let lens = param_lens(&mut net);
    let mut once: Vec<Vec<f32>> = lens.iter().map(|&k| vec![0.0; k]).collect();
    case.analytic(&mut net, &mut once);
    let mut twice: Vec<Vec<f32>> = lens.iter().map(|&k| vec![1.0; k]).collect();
    case.analytic(&mut net, &mut twice);
    case.analytic(&mut net, &mut twice);
    for (a, b) in once.iter().flatten().zip(twice.iter().flatten()) {
        assert!(
            (b - (1.0 + 2.0 * a)).abs() <= 1e-5 * (1.0 + a.abs()),
            "accumulated {b}, expected 1 + 2·{a}"
        );
    }
    // A zero upstream gives zero gradient.
    let zero = Case {
        gs: vec![0.0; 4],
        gc: vec![0.0; 12],
        ..Case::new(71, 4, 9)
    };
    let mut acc: Vec<Vec<f32>> = lens.iter().map(|&k| vec![0.0; k]).collect();
    zero.analytic(&mut net, &mut acc);
    assert!(acc.iter().flatten().all(|&g| g == 0.0));
}
