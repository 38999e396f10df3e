//! Tests of the fully fused MLP (`msnerf::field::mlp`, `msnerf::field::fused`): its raw
//! outputs and every parameter gradient against dfdx's own autodiff of the same network
//! written with dfdx operations (matmul, broadcast bias, relu, and real concatenations for
//! the skip and view layers, i.e. nerf-pytorch's layer list), on row counts that cross the
//! fused blocks and end in a partial one; the render path against the training forward bit
//! for bit; the same bits on every instruction set; and fixed results for a fixed thread
//! count.

use dfdx::prelude::*;
use msnerf::cpu;
use msnerf::field::fused::FUSED_ROWS;
use msnerf::field::mlp::{build_mlp, Mlp, ViewDirs, DIR_FEATURES};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

type Mat = Tensor<(usize, usize), f32, Cpu>;
type Vector = Tensor<(usize,), f32, Cpu>;

struct Inputs {
    x: Vec<f32>,
    d: Vec<f32>,
    n: usize,
    gs: Vec<f32>,
    gc: Vec<f32>,
}

fn inputs(inp: usize, n: usize, seed: u64) -> Inputs {
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut r = |k: usize, s: f32| -> Vec<f32> { (0..k).map(|_| rng.gen_range(-s..s)).collect() };
    Inputs {
        x: r(n * inp, 1.5),
        d: r(n * DIR_FEATURES, 1.0),
        n,
        gs: r(n, 1.0),
        gc: r(3 * n, 1.0),
    }
}

/// Raw density, raw colour and one gradient buffer per parameter (params_mut order).
type Outputs = (Vec<f32>, Vec<f32>, Vec<Vec<f32>>);

/// The fused network's outputs and gradients.
fn fused(net: &mut Mlp, c: &Inputs) -> Outputs {
    fused_with(net, c, ViewDirs::per_sample(c.d.clone()))
}

/// The fused network's outputs and gradients with the direction rows `d`.
fn fused_with(net: &mut Mlp, c: &Inputs, d: ViewDirs) -> Outputs {
    let lens: Vec<usize> = net.params_mut().iter().map(|(_, p)| p.len()).collect();
    let mut acc: Vec<Vec<f32>> = lens.iter().map(|&k| vec![0.0; k]).collect();
    let mut seen = (Vec::new(), Vec::new());
    let (gs, gc) = (c.gs.clone(), c.gc.clone());
    net.forward_backward(
        c.x.clone(),
        d,
        c.n,
        &mut |s: &[f32], col: &[f32]| {
            seen = (s.to_vec(), col.to_vec());
            (gs.clone(), gc.clone())
        },
        &mut acc,
    );
    (seen.0, seen.1, acc)
}

/// The network's parameters as dfdx tensors, by layer name; the skip and view layers as one
/// Linear over the concatenation ([h, x] and [feature, d]), as nerf-pytorch writes them.
struct Reference {
    weights: Vec<(String, Mat)>,
    biases: Vec<(String, Vector)>,
}

/// The shape of the network under test.
#[derive(Clone, Copy)]
struct Shape {
    inp: usize,
    w: usize,
    h: usize,
    depth: usize,
    skip: usize,
}

/// `rows` rows of `a` (row stride `a_cols`) followed, row by row, by those of `b`.
fn concat_rows(a: &[f32], a_cols: usize, b: &[f32], b_cols: usize, rows: usize) -> Vec<f32> {
    (0..rows)
        .flat_map(|o| {
            a[o * a_cols..(o + 1) * a_cols]
                .iter()
                .chain(&b[o * b_cols..(o + 1) * b_cols])
                .copied()
                .collect::<Vec<_>>()
        })
        .collect()
}

/// Columns `cols` of every row of a row-major matrix with rows of `stride`.
fn columns(m: &[f32], stride: usize, rows: usize, cols: std::ops::Range<usize>) -> Vec<f32> {
    (0..rows)
        .flat_map(|o| m[o * stride + cols.start..o * stride + cols.end].to_vec())
        .collect()
}

impl Reference {
    fn new(dev: &Cpu, get: &dyn Fn(&str) -> Vec<f32>, sh: Shape) -> Self {
        let Shape {
            inp,
            w,
            h,
            depth,
            skip,
        } = sh;
        let mat = |v: Vec<f32>, r: usize, k: usize| -> Mat { dev.tensor_from_vec(v, (r, k)) };
        let vecr = |v: Vec<f32>, k: usize| -> Vector { dev.tensor_from_vec(v, (k,)) };
        let mut weights: Vec<(String, Mat)> = Vec::new();
        let mut biases: Vec<(String, Vector)> = Vec::new();
        weights.push(("layer0".into(), mat(get("layer0.weight"), w, inp)));
        biases.push(("layer0".into(), vecr(get("layer0.bias"), w)));
        for l in 1..depth {
            let wl = get(&format!("layer{l}.weight"));
            let (full, fan) = if l == skip {
                (
                    concat_rows(&wl, w, &get("skip_input.weight"), inp, w),
                    w + inp,
                )
            } else {
                (wl, w)
            };
            weights.push((format!("layer{l}"), mat(full, w, fan)));
            biases.push((format!("layer{l}"), vecr(get(&format!("layer{l}.bias")), w)));
        }
        for (name, o, i) in [("sigma", 1, w), ("feature", w, w), ("rgb", 3, h)] {
            weights.push((name.into(), mat(get(&format!("{name}.weight")), o, i)));
            biases.push((name.into(), vecr(get(&format!("{name}.bias")), o)));
        }
        let view = concat_rows(
            &get("view.weight"),
            w,
            &get("view_dir.weight"),
            DIR_FEATURES,
            h,
        );
        weights.push(("view".into(), mat(view, h, w + DIR_FEATURES)));
        biases.push(("view".into(), vecr(get("view.bias"), h)));
        Self { weights, biases }
    }

    fn weight(&self, name: &str) -> Mat {
        self.weights
            .iter()
            .find(|(n, _)| n == name)
            .unwrap()
            .1
            .clone()
    }

    fn bias(&self, name: &str) -> Vector {
        self.biases
            .iter()
            .find(|(n, _)| n == name)
            .unwrap()
            .1
            .clone()
    }

    /// Raw σ and rgb of the inputs, and dfdx's gradients of Σ σ·gs + Σ rgb·gc.
    fn run(&self, dev: &Cpu, c: &Inputs, sh: Shape) -> (Vec<f32>, Vec<f32>, Gradients<f32, Cpu>) {
        let n = c.n;
        let x: Mat = dev.tensor_from_vec(c.x.clone(), (n, sh.inp));
        let d: Mat = dev.tensor_from_vec(c.d.clone(), (n, DIR_FEATURES));
        let linear = |input: Tensor<(usize, usize), f32, Cpu, OwnedTape<f32, Cpu>>, name: &str| {
            let wt = self.weight(name).leaky_traced().permute::<_, Axes2<1, 0>>();
            let z = input.matmul(wt);
            let shape = *z.shape();
            z + self
                .bias(name)
                .leaky_traced()
                .broadcast_like::<_, Axis<0>>(&shape)
        };
        let mut hcur = linear(x.clone().leaky_traced(), "layer0").relu();
        for l in 1..sh.depth {
            let input = if l == sh.skip {
                (hcur, x.clone().leaky_traced()).concat_along(Axis::<1>)
            } else {
                hcur
            };
            hcur = linear(input, &format!("layer{l}")).relu();
        }
        let sigma = linear(hcur.with_empty_tape(), "sigma");
        let feat = linear(hcur, "feature");
        let v = linear((feat, d.leaky_traced()).concat_along(Axis::<1>), "view").relu();
        let rgb = linear(v, "rgb");
        let (sv, cv) = (sigma.as_vec(), rgb.as_vec());
        let gs: Mat = dev.tensor_from_vec(c.gs.clone(), (n, 1));
        let gc: Mat = dev.tensor_from_vec(c.gc.clone(), (n, 3));
        let loss = (sigma * gs).sum::<Rank0, _>() + (rgb * gc).sum::<Rank0, _>();
        (sv, cv, loss.backward())
    }

    /// Parameter `pname`'s gradient in params_mut layout, split out of the concatenated
    /// layers' gradients where it is one half of one.
    fn gradient(&self, grads: &Gradients<f32, Cpu>, pname: &str, sh: Shape) -> Vec<f32> {
        let Shape {
            inp, w, h, skip, ..
        } = sh;
        let (layer, kind) = pname.rsplit_once('.').unwrap();
        let skip_layer = format!("layer{skip}");
        let of = |name: &str| grads.get(&self.weight(name)).as_vec();
        match (layer, kind) {
            ("skip_input", _) => columns(&of(&skip_layer), w + inp, w, w..w + inp),
            ("view_dir", _) => columns(&of("view"), w + DIR_FEATURES, h, w..w + DIR_FEATURES),
            (l, "weight") if l == skip_layer => columns(&of(l), w + inp, w, 0..w),
            ("view", "weight") => columns(&of("view"), w + DIR_FEATURES, h, 0..w),
            (l, "weight") => of(l),
            (l, _) => grads.get(&self.bias(l)).as_vec(),
        }
    }
}

/// The same network in dfdx operations; returns (σ, rgb, gradients in params_mut order).
fn reference(
    net: &mut Mlp,
    c: &Inputs,
    depth: usize,
    skip: usize,
) -> (Vec<f32>, Vec<f32>, Vec<Vec<f32>>) {
    let dev = Cpu::default();
    let named: Vec<(String, Vec<f32>)> = net
        .params_mut()
        .into_iter()
        .map(|(n, p)| (n, p.read()))
        .collect();
    let get = |name: &str| -> Vec<f32> {
        named
            .iter()
            .find(|(n, _)| n == name)
            .unwrap_or_else(|| panic!("{name}"))
            .1
            .clone()
    };
    let sh = Shape {
        inp: net.in_features(),
        w: net.width(),
        h: net.width() / 2,
        depth,
        skip,
    };
    let model = Reference::new(&dev, &get, sh);
    let (sv, cv, grads) = model.run(&dev, c, sh);
    // Back to params_mut order.
    let out = named
        .iter()
        .map(|(pname, _)| model.gradient(&grads, pname, sh))
        .collect();
    (sv, cv, out)
}

fn close(name: &str, got: &[f32], want: &[f32], rel: f32) {
    assert_eq!(got.len(), want.len(), "{name}: length");
    let scale = want.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-20);
    for (k, (a, b)) in got.iter().zip(want).enumerate() {
        assert!(
            (a - b).abs() <= rel * scale,
            "{name}[{k}]: fused {a} vs dfdx {b} (scale {scale})"
        );
    }
}

#[test]
fn outputs_and_every_gradient_match_dfdx_autodiff_of_the_same_network() {
    let n = 2 * FUSED_ROWS + 37;
    for &(inp, w, depth, skip) in &[
        (63usize, 32usize, 4usize, 2usize),
        (96, 64, 4, 2),
        (71, 32, 8, 5),
        (64, 128, 3, 1),
    ] {
        let mut net = build_mlp(inp, w, depth, skip, 11).unwrap();
        let case = inputs(inp, n, 12);
        let (s, c, g) = fused(&mut net, &case);
        let (rs, rc, rg) = reference(&mut net, &case, depth, skip);
        let what = format!("IN={inp} W={w} depth {depth} skip {skip}");
        close(&format!("{what}: σ"), &s, &rs, 1e-5);
        close(&format!("{what}: rgb"), &c, &rc, 1e-5);
        let names: Vec<String> = net.params_mut().into_iter().map(|(n, _)| n).collect();
        for (k, name) in names.iter().enumerate() {
            assert!(
                g[k].iter().any(|v| *v != 0.0),
                "{what}: {name} received no gradient"
            );
            close(&format!("{what}: d{name}"), &g[k], &rg[k], 2e-5);
        }
    }
}

#[test]
fn the_render_forward_equals_the_training_forward_bit_for_bit() {
    for &(inp, w) in &[(63usize, 64usize), (96, 32)] {
        let mut net = build_mlp(inp, w, 4, 2, 3).unwrap();
        for n in [1, FUSED_ROWS - 1, FUSED_ROWS, 3 * FUSED_ROWS + 5] {
            let case = inputs(inp, n, 4);
            let (s, c, _) = fused(&mut net, &case);
            let (rs, rc) = net.forward(case.x.clone(), ViewDirs::per_sample(case.d.clone()), n);
            assert!(s == rs && c == rc, "IN={inp} W={w} n={n}");
            // The same rows handed over a block at a time, as rendering encodes them.
            let fill = |rows: std::ops::Range<usize>, out: &mut [f32]| {
                assert!(
                    rows.len() <= FUSED_ROWS && rows.end <= n,
                    "rows {rows:?} of {n}"
                );
                out.copy_from_slice(&case.x[rows.start * inp..rows.end * inp]);
            };
            let d = ViewDirs::per_sample(case.d.clone());
            let (bs, bc) = net.forward_blocks(&fill, d, n);
            assert!(s == bs && c == bc, "IN={inp} W={w} n={n}: block by block");
        }
    }
}

#[test]
fn per_ray_direction_rows_equal_their_per_sample_expansion_bit_for_bit() {
    // One direction row per ray of `repeat` samples, expanded block by block inside the
    // fused passes, against the same rows written out for every sample. Ray lengths that
    // do not divide the block, so that rays straddle blocks and parts.
    let mut net = build_mlp(63, 64, 4, 2, 9).unwrap();
    for (repeat, rays) in [(7usize, 31usize), (FUSED_ROWS + 5, 3), (1, 40)] {
        let n = repeat * rays;
        let case = inputs(63, n, 10);
        let per_ray: Vec<f32> = case.d[..rays * DIR_FEATURES].to_vec();
        let expanded: Vec<f32> = (0..n)
            .flat_map(|r| per_ray[r / repeat * DIR_FEATURES..][..DIR_FEATURES].to_vec())
            .collect();
        let mut with = |d: ViewDirs| {
            let c = Inputs {
                x: case.x.clone(),
                d: Vec::new(),
                n,
                gs: case.gs.clone(),
                gc: case.gc.clone(),
            };
            fused_with(&mut net, &c, d)
        };
        let want = with(ViewDirs::per_sample(expanded.clone()));
        let got = with(ViewDirs::per_ray(per_ray.clone(), repeat));
        assert!(got == want, "repeat {repeat}: training pass differs");
        let rendered = net.forward(case.x.clone(), ViewDirs::per_ray(per_ray, repeat), n);
        assert!(
            rendered.0 == want.0 && rendered.1 == want.1,
            "repeat {repeat}: render pass differs"
        );
    }
}

#[test]
fn every_instruction_set_gives_the_same_network_bits() {
    let mut net = build_mlp(71, 64, 4, 2, 5).unwrap();
    let case = inputs(71, 3 * FUSED_ROWS + 11, 6);
    let levels = cpu::available();
    let reference = cpu::with_isa(levels[0], || fused(&mut net, &case));
    for &isa in &levels[1..] {
        let got = cpu::with_isa(isa, || fused(&mut net, &case));
        assert!(got == reference, "{isa:?} differs from {:?}", levels[0]);
    }
}

#[test]
fn results_are_fixed_for_a_fixed_thread_count() {
    // Inside a pool of 3 threads the rows are split into 3 fixed parts: two runs give the
    // same bits, the outputs equal the single-threaded ones exactly (rows are independent)
    // and the gradients differ from them only by the parts' summation order.
    let mut net = build_mlp(63, 64, 4, 2, 7).unwrap();
    let case = inputs(63, 5 * FUSED_ROWS + 17, 8);
    let single = fused(&mut net, &case);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(3)
        .build()
        .unwrap();
    let a = pool.install(|| fused(&mut net, &case));
    let b = pool.install(|| fused(&mut net, &case));
    assert!(a == b, "two runs on 3 threads differ");
    assert!(
        a.0 == single.0 && a.1 == single.1,
        "the outputs depend on the thread count"
    );
    for (k, (ga, gs)) in a.2.iter().zip(&single.2).enumerate() {
        close(&format!("parameter {k}"), ga, gs, 1e-5);
    }
    let (x, d) = (case.x.clone(), case.d.clone());
    let render = pool.install(move || net.forward(x, ViewDirs::per_sample(d), case.n));
    assert!(render.0 == single.0 && render.1 == single.1);
}
