//! Numerical hard cases (docs/methods.md, "Numerical guards") across the core modules: compositing
//! with extreme, infinite and NaN densities, zero-length and coincident samples; degenerate rays
//! through the renderer (near == far, zero direction components, direction lengths 1e-6 and 1e6);
//! hierarchical sampling with degenerate weights; PE/IPE at huge arguments and variances; footprint
//! limits; activations at ±100 and NaN; and rendering-loss gradients against central finite
//! differences in f64, saturated cases included.
//!
//! General properties are checked on many random cases drawn from fixed seeds (a failing
//! case reports its index and inputs; rerunning reproduces it); the named extreme values
//! are also checked one by one.

use msnerf::config::load_preset;
use msnerf::data::camera::{cone_radius, footprint};
use msnerf::field::activations::{sigmoid, softplus, softplus_and_sigmoid};
use msnerf::field::encoding::{
    conical_frustum_gaussian, footprint_encoding, frustum_moments, integrated_positional_encoding,
    positional_encoding, safe_cos, safe_sin,
};
use msnerf::field::mlp::build_mlp;
use msnerf::method::Method;
use msnerf::ray::batch::RayBatch;
use msnerf::ray::sampling::Samples;
use msnerf::ray::sampling::{sample_pdf, Variates};
use msnerf::ray::volume::{composite, composite_backward, deltas_and_mids, Spacing};
use msnerf::render::pass::{composite_pass, Supervision};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

/// Runs `property` on `cases` random cases, case k drawing from its own stream seeded by
/// (`seed`, k); panics with the case index and the property's message on the first failure.
fn for_random_cases(
    cases: u64,
    seed: u64,
    mut property: impl FnMut(&mut Pcg64) -> Result<(), String>,
) {
    for k in 0..cases {
        let mut rng = Pcg64::seed_from_u64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ k);
        if let Err(e) = property(&mut rng) {
            panic!("case {k} of seed {seed}: {e}");
        }
    }
}

/// One of `choices`, picked with probability proportional to its weight.
/// A draw with its weight.
type Choice<'a, T> = (u32, &'a dyn Fn(&mut Pcg64) -> T);

fn weighted<T>(rng: &mut Pcg64, choices: &[Choice<T>]) -> T {
    let total: u32 = choices.iter().map(|c| c.0).sum();
    let mut pick = rng.gen_range(0..total);
    for (w, f) in choices {
        if pick < *w {
            return f(rng);
        }
        pick -= w;
    }
    unreachable!("weights sum to {total}")
}

fn select<T: Copy>(rng: &mut Pcg64, values: &[T]) -> T {
    values[rng.gen_range(0..values.len())]
}

fn is_sorted(v: &[f32]) -> bool {
    v.windows(2).all(|p| p[0] <= p[1])
}

const EXTREME_DENSITIES: [f32; 6] = [0.0, 1e-30, 1e6, 1e30, f32::INFINITY, f32::NAN];

// ------------------------------------------------------------------ compositing

/// Checks every invariant of one composited ray (f32) and of its backward pass; returns
/// the weights. Colours and background in [0, 1] (or NaN colours, which count as 0).
fn check_composite(
    sigma: &[f32],
    rgb: &[[f32; 3]],
    delta: &[f32],
    mid: &[f32],
    bg: Option<f32>,
) -> Result<Vec<f32>, String> {
    let n = sigma.len();
    let mut w = vec![0f32; n];
    let out = composite(sigma, rgb, delta, mid, bg, &mut w);
    let sum: f32 = w.iter().sum();
    for (i, &wi) in w.iter().enumerate() {
        if !(wi.is_finite() && (0.0..=1.0).contains(&wi)) {
            return Err(format!("w[{i}] = {wi}"));
        }
    }
    // Σw ≤ 1 up to f32 rounding of the cumulative optical depth (tolerance 1e-5).
    if sum > 1.0 + 1e-5 {
        return Err(format!("Σw = {sum}"));
    }
    // Transmittance implied by the weights, 1 − Σ_{k<i} w_k: non-increasing, never below 0.
    let mut trans = 1.0f32;
    for &wi in &w {
        let next = trans - wi;
        if next > trans || next < -1e-5 {
            return Err(format!("transmittance {trans} → {next}"));
        }
        trans = next;
    }
    if !(out.acc.is_finite()
        && (0.0..=1.0).contains(&out.acc)
        && (out.acc - sum.min(1.0)).abs() <= 1e-6)
    {
        return Err(format!("acc = {} with Σw = {sum}", out.acc));
    }
    for c in 0..3 {
        if !(out.rgb[c].is_finite() && out.rgb[c] >= 0.0 && out.rgb[c] <= 1.0 + 1e-5) {
            return Err(format!("rgb[{c}] = {}", out.rgb[c]));
        }
    }
    if n > 0 && !(out.depth.is_finite() && out.depth >= mid[0] && out.depth <= mid[n - 1]) {
        return Err(format!(
            "depth {} outside [{}, {}]",
            out.depth,
            mid[0],
            mid[n - 1]
        ));
    }
    // The same ray in f64 (inputs converted exactly): weights agree to 1e-5 (f32 rounding of
    // the products σδ and of the cumulative optical depth).
    let to64 = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<f64>>();
    let rgb64: Vec<[f64; 3]> = rgb.iter().map(|c| c.map(|x| x as f64)).collect();
    let mut w64 = vec![0f64; n];
    composite(
        &to64(sigma),
        &rgb64,
        &to64(delta),
        &to64(mid),
        bg.map(|b| b as f64),
        &mut w64,
    );
    for i in 0..n {
        if (w[i] as f64 - w64[i]).abs() > 1e-5 {
            return Err(format!("w[{i}] = {} but {} in f64", w[i], w64[i]));
        }
    }
    let (mut gs, mut gc) = (vec![0f32; n], vec![[0f32; 3]; n]);
    composite_backward(sigma, rgb, delta, bg, [1.0, -0.5, 2.0], &mut gs, &mut gc);
    if !(gs.iter().all(|g| g.is_finite()) && gc.iter().flatten().all(|g| g.is_finite())) {
        return Err(format!("non-finite gradient: {gs:?}"));
    }
    Ok(w)
}

fn random_density(rng: &mut Pcg64) -> f32 {
    weighted(
        rng,
        &[
            (3, &|r| select(r, &EXTREME_DENSITIES)),
            (1, &|r| {
                select(
                    r,
                    &[
                        -1.0f32,
                        f32::NEG_INFINITY,
                        f32::MAX,
                        f32::MIN_POSITIVE,
                        1e-45,
                    ],
                )
            }),
            (3, &|r| 10f32.powf(r.gen_range(-6.0f32..4.0))),
            (1, &|r| r.gen_range(0.0f32..10.0)),
        ],
    )
}

fn random_gap(rng: &mut Pcg64) -> f32 {
    weighted(
        rng,
        &[
            (2, &|_| 0.0f32),
            (1, &|_| 1e-7f32),
            (4, &|r| r.gen_range(0.0f32..0.5)),
            (1, &|_| 50.0f32),
        ],
    )
}

fn random_colour(rng: &mut Pcg64) -> [f32; 3] {
    weighted(
        rng,
        &[
            (9, &|r| {
                [
                    r.gen_range(0.0f32..=1.0),
                    r.gen_range(0.0f32..=1.0),
                    r.gen_range(0.0f32..=1.0),
                ]
            }),
            (1, &|_| [f32::NAN, 0.5, f32::INFINITY]),
        ],
    )
}

/// A random ray: densities, colours, deltas and midpoints from random gaps (points or
/// intervals, direction norms from 0 to 1e6), and an optional background.
#[allow(clippy::type_complexity)]
fn random_ray(rng: &mut Pcg64) -> (Vec<f32>, Vec<[f32; 3]>, Vec<f32>, Vec<f32>, Option<f32>) {
    let n = rng.gen_range(1usize..40);
    let sigma: Vec<f32> = (0..n).map(|_| random_density(rng)).collect();
    let gaps: Vec<f32> = (0..n + 1).map(|_| random_gap(rng)).collect();
    let rgb: Vec<[f32; 3]> = (0..n).map(|_| random_colour(rng)).collect();
    let start = rng.gen_range(0.0f32..6.0);
    let dir_norm = select(rng, &[0.0f32, 1e-6, 1.0, 1.7, 1e6]);
    let points: bool = rng.gen();
    let bg = if rng.gen() {
        Some(rng.gen_range(0.0f32..=1.0))
    } else {
        None
    };
    let mut t = vec![start];
    for g in &gaps {
        let last = *t.last().unwrap();
        t.push(last + g);
    }
    let (spacing, t) = if points {
        (Spacing::Points, t[..n].to_vec())
    } else {
        (Spacing::Intervals, t[..n + 1].to_vec())
    };
    let (mut delta, mut mid) = (vec![0f32; n], vec![0f32; n]);
    deltas_and_mids(&t, spacing, dir_norm, &mut delta, &mut mid);
    (sigma, rgb, delta, mid, bg)
}

#[test]
fn compositing_stays_bounded_for_any_densities_and_spacings() {
    for_random_cases(2000, 101, |rng| {
        let (sigma, rgb, delta, mid, bg) = random_ray(rng);
        check_composite(&sigma, &rgb, &delta, &mid, bg)
            .map(|_| ())
            .map_err(|e| format!("{e}\nσ = {sigma:?}\nδ = {delta:?}"))
    });
}

#[test]
fn named_extreme_densities_composite_to_the_expected_pixels() {
    let n = 64;
    for points in [false, true] {
        let spacing = if points {
            Spacing::Points
        } else {
            Spacing::Intervals
        };
        let t: Vec<f32> = (0..n + usize::from(!points))
            .map(|i| 2.0 + 4.0 * i as f32 / n as f32)
            .collect();
        let (mut delta, mut mid) = (vec![0f32; n], vec![0f32; n]);
        deltas_and_mids(&t, spacing, 1.0, &mut delta, &mut mid);
        let rgb: Vec<[f32; 3]> = (0..n).map(|i| [0.2, 0.4, i as f32 / n as f32]).collect();
        for &s in &EXTREME_DENSITIES {
            let sigma = vec![s; n];
            let w = check_composite(&sigma, &rgb, &delta, &mid, Some(1.0))
                .unwrap_or_else(|e| panic!("σ = {s}, points {points}: {e}"));
            let acc: f32 = w.iter().sum();
            if s.is_nan() || s == 0.0 || (s == 1e-30 && !points) {
                // Empty space (NaN counts as empty): nothing is hit.
                assert!(acc <= 1e-20, "σ = {s}: acc {acc}");
            } else if s >= 1e6 {
                // Opaque at the first sample.
                assert_eq!(w[0], 1.0, "σ = {s}, points {points}");
            }
        }
        // 1e-30 on NeRF points: the last δ = 1e10 gives optical depth 1e-20, still empty.
        let sigma = vec![1e-30f32; n];
        let w = check_composite(&sigma, &rgb, &delta, &mid, None).unwrap();
        assert!(w.iter().sum::<f32>() < 1e-18);
    }
}

#[test]
fn zero_length_and_coincident_samples() {
    let rgb = vec![[0.3f32, 0.6, 0.9]; 5];
    // All fenceposts coincide (near == far): every δ is 0, so even σ = ∞ contributes nothing
    // (∞·0 is guarded), the pixel is the background and the depth the (single) sample depth.
    let t = [4.0f32; 6];
    let (mut delta, mut mid) = ([0f32; 5], [0f32; 5]);
    deltas_and_mids(&t, Spacing::Intervals, 1.0, &mut delta, &mut mid);
    assert_eq!(delta, [0.0; 5]);
    for &s in &EXTREME_DENSITIES {
        let w = check_composite(&[s; 5], &rgb, &delta, &mid, Some(1.0)).unwrap();
        assert_eq!(w, vec![0.0; 5]);
        let mut ww = [0f32; 5];
        let out = composite(&[s; 5], &rgb, &delta, &mid, Some(1.0), &mut ww);
        assert_eq!((out.rgb, out.acc, out.depth), ([1.0; 3], 0.0, 4.0));
    }
    // NeRF points all at one depth: only the last (δ = 1e10) can absorb.
    let (mut delta, mut mid) = ([0f32; 5], [0f32; 5]);
    deltas_and_mids(&[4.0f32; 5], Spacing::Points, 1.0, &mut delta, &mut mid);
    let w = check_composite(&[f32::INFINITY; 5], &rgb, &delta, &mid, Some(1.0)).unwrap();
    assert_eq!(w, vec![0.0, 0.0, 0.0, 0.0, 1.0]);
    // Coincident samples inside a ray, σ = ∞ on the zero-length ones: the next sample with
    // δ > 0 and σ = ∞ takes everything.
    let t = [2.0f32, 3.0, 3.0, 3.0, 5.0, 6.0];
    let (mut delta, mut mid) = ([0f32; 5], [0f32; 5]);
    deltas_and_mids(&t, Spacing::Intervals, 1.0, &mut delta, &mut mid);
    let sigma = [0.0, f32::INFINITY, f32::INFINITY, f32::INFINITY, 1.0];
    let w = check_composite(&sigma, &rgb, &delta, &mid, Some(0.0)).unwrap();
    assert_eq!(w, vec![0.0, 0.0, 0.0, 1.0, 0.0]);
}

// ----------------------------------------------------------- the renderer on degenerate rays

const METHODS: [&str; 4] = ["nerf", "scale_raw", "scale_pe", "mipnerf"];

/// A shipped method resolved for the `tiny` preset (16 + 16 samples).
fn method(name: &str) -> Method {
    let m = Method::load(name, &load_preset("tiny").unwrap()).unwrap();
    assert_eq!((m.samples.n_coarse, m.samples.n_fine), (16, 16));
    m
}

fn batch(dirs: &[[f32; 3]], near: f32, far: f32) -> RayBatch {
    let focal = 138.9f32; // 100 px at Blender's field of view
    RayBatch {
        origins: dirs
            .iter()
            .enumerate()
            .map(|(i, _)| [0.1 * i as f32, -0.2, 3.0])
            .collect(),
        directions: dirs.to_vec(),
        footprint: vec![[0.0, 1.0 / focal]; dirs.len()],
        radius: vec![cone_radius(focal); dirs.len()],
        near: vec![near; dirs.len()],
        far: vec![far; dirs.len()],
        ..Default::default()
    }
}

fn check_samples(b: &RayBatch, s: &Samples, what: &str) {
    for r in 0..b.len() {
        let t = s.ray(r);
        assert!(
            t.iter().all(|v| v.is_finite()),
            "{what}: non-finite t on ray {r}: {t:?}"
        );
        assert!(is_sorted(t), "{what}: unsorted t on ray {r}: {t:?}");
        assert!(
            t[0] >= b.near[r] && t[t.len() - 1] <= b.far[r],
            "{what}: t outside [near, far] on ray {r}: {t:?}"
        );
    }
}

/// Runs the coarse and fine passes of `method` on `b` through a tiny real network, with a
/// supervised (gradient-producing) compositing pass, and checks that everything is finite.
fn run_renderer(method: &Method, b: &RayBatch, seed: Option<u64>) {
    let net = build_mlp(method.position_features(), 32, 4, 2, 3).unwrap();
    let target = vec![[0.5f32, 0.25, 1.0]; b.len()];
    let lossmult = vec![1.0f32; b.len()];
    let sup = Supervision {
        target: &target,
        lossmult: &lossmult,
        lossmult_sum: b.len() as f32,
        weight: 1.0,
    };
    let name = &method.name;
    let coarse = method.coarse_samples(b, seed);
    check_samples(b, &coarse, &format!("{name} coarse"));
    let mut samples = coarse.clone();
    for pass in ["coarse", "fine"] {
        let (x, d, n) = method
            .encoding()
            .features(msnerf::field::SampleGeometry::new(b, &samples));
        assert_eq!(n, b.len() * samples.evals_per_ray());
        assert!(
            x.iter().all(|v| v.is_finite()),
            "{name} {pass}: non-finite position features"
        );
        assert!(
            d.rows.iter().all(|v| v.is_finite()),
            "{name} {pass}: non-finite direction features"
        );
        let (s, c) = net.forward(x, d, n);
        assert!(
            s.iter().chain(&c).all(|v| v.is_finite()),
            "{name} {pass}: non-finite network output"
        );
        for bg in [None, Some(1.0)] {
            let pg = composite_pass(b, &samples, &s, &c, method, bg, Some(&sup));
            let o = &pg.out;
            assert!(
                o.rgb
                    .iter()
                    .flatten()
                    .chain(&o.depth)
                    .chain(&o.acc)
                    .chain(&o.weights)
                    .all(|v| v.is_finite()),
                "{name} {pass}: non-finite pixel"
            );
            assert!(o.acc.iter().all(|a| (0.0..=1.0).contains(a)));
            assert!(pg.loss.is_finite(), "{name} {pass}: loss {}", pg.loss);
            assert!(
                pg.grad_sigma
                    .iter()
                    .chain(&pg.grad_rgb)
                    .all(|g| g.is_finite()),
                "{name} {pass}: non-finite gradient"
            );
        }
        if pass == "coarse" {
            let w = composite_pass(b, &samples, &s, &c, method, Some(1.0), None)
                .out
                .weights;
            samples = method.fine_samples(b, &coarse, &w, seed);
            check_samples(b, &samples, &format!("{name} fine"));
        }
    }
}

#[test]
fn renderer_is_finite_for_degenerate_directions() {
    let s3 = 1.0 / 3f32.sqrt();
    let dirs = [
        [0.0f32, 0.0, -1.0], // components exactly 0
        [1.0, 0.0, 0.0],
        [0.0, 1e-6, 0.0], // length 1e-6
        [1e-6 * s3, -1e-6 * s3, -1e-6 * s3],
        [0.0, 0.0, -1e6], // length 1e6
        [5e5, -5e5, 7.0710678e5],
        [0.0, 0.0, 0.0], // no direction at all
    ];
    let b = batch(&dirs, 2.0, 6.0);
    for name in METHODS {
        let m = method(name);
        run_renderer(&m, &b, None);
        run_renderer(&m, &b, Some(7));
    }
}

#[test]
fn renderer_is_finite_when_near_equals_far() {
    let b = batch(&[[0.0, 0.0, -1.0], [0.3, -0.2, -1.0]], 4.0, 4.0);
    for name in METHODS {
        let m = method(name);
        let coarse = m.coarse_samples(&b, Some(1));
        assert!(
            coarse.t.iter().all(|&t| t == 4.0),
            "{name}: every sample at near = far"
        );
        run_renderer(&m, &b, None);
        run_renderer(&m, &b, Some(2));
    }
}

// ------------------------------------------------------------------ hierarchical sampling

fn weight_patterns(m: usize) -> Vec<(&'static str, Vec<f32>)> {
    let one = |k: usize, v: f32, rest: f32| {
        (0..m)
            .map(|i| if i == k { v } else { rest })
            .collect::<Vec<f32>>()
    };
    vec![
        ("all zero", vec![0.0; m]),
        ("single first", one(0, 0.7, 0.0)),
        ("single middle", one(m / 2, 1e-3, 0.0)),
        ("single last", one(m - 1, 1.0, 0.0)),
        ("one bin, rest 1e-30", one(m / 3, 1.0, 1e-30)),
        ("all NaN", vec![f32::NAN; m]),
        (
            "NaN mixed",
            (0..m)
                .map(|i| if i % 3 == 0 { f32::NAN } else { 0.2 })
                .collect(),
        ),
        ("infinite", one(2, f32::INFINITY, 0.5)),
        (
            "negative",
            (0..m)
                .map(|i| if i % 2 == 0 { -1.0 } else { 0.1 })
                .collect(),
        ),
        ("f32::MAX", vec![f32::MAX; m]),
        ("tiny", vec![1e-38; m]),
    ]
}

#[test]
fn sample_pdf_with_degenerate_weights_is_sorted_finite_and_in_range() {
    let m = 15;
    let edge_sets: Vec<(&str, Vec<f32>)> = vec![
        (
            "linspace",
            (0..=m).map(|i| 2.0 + 4.0 * i as f32 / m as f32).collect(),
        ),
        (
            "zero-width bins",
            (0..=m).map(|i| 2.0 + 0.5 * (i / 2) as f32).collect(),
        ),
        ("all equal", vec![4.0; m + 1]),
    ];
    let mut rng = Pcg64::seed_from_u64(31);
    for (ename, edges) in &edge_sets {
        for (wname, w) in weight_patterns(m) {
            for padding in [0.0f32, 1e-5, 0.01] {
                for det in [true, false] {
                    let mut out = vec![0f32; 33];
                    if det {
                        sample_pdf::<Pcg64>(edges, &w, padding, Variates::Deterministic, &mut out);
                    } else {
                        sample_pdf(edges, &w, padding, Variates::Stratified(&mut rng), &mut out);
                    }
                    let what = format!("{ename} / {wname} / padding {padding} / det {det}");
                    assert!(out.iter().all(|v| v.is_finite()), "{what}: {out:?}");
                    assert!(is_sorted(&out), "{what}: unsorted {out:?}");
                    assert!(
                        out[0] >= edges[0] && out[32] <= edges[m],
                        "{what}: outside the edges {out:?}"
                    );
                }
            }
        }
    }
    // One-bin mass with padding 0 keeps every sample in that bin, even with 1e-30 elsewhere.
    let edges: Vec<f32> = (0..=m).map(|i| i as f32).collect();
    let mut out = vec![0f32; 64];
    sample_pdf(
        &edges,
        &weight_patterns(m)[4].1,
        0.0,
        Variates::Stratified(&mut rng),
        &mut out,
    );
    assert!(out.iter().all(|&s| (5.0..=6.0).contains(&s)), "{out:?}");
}

#[test]
fn sample_pdf_is_sorted_finite_and_in_range_for_any_input() {
    for_random_cases(1000, 102, |rng| {
        let m = rng.gen_range(1usize..40);
        let gaps: Vec<f32> = (0..m)
            .map(|_| {
                weighted(
                    rng,
                    &[
                        (1, &|_| 0.0f32),
                        (1, &|r| r.gen_range(0.0f32..1.0)),
                        (1, &|_| 1e-6f32),
                    ],
                )
            })
            .collect();
        let wseed: u64 = rng.gen();
        let padding = select(rng, &[0.0f32, 1e-5, 0.01]);
        let n = rng.gen_range(1usize..130);
        let det: bool = rng.gen();
        let start = rng.gen_range(-5.0f32..5.0);
        let mut edges = vec![start];
        for g in &gaps {
            let last = *edges.last().unwrap();
            edges.push(last + g);
        }
        let mut rng = Pcg64::seed_from_u64(wseed);
        let w: Vec<f32> = (0..m)
            .map(|_| match rng.gen_range(0..6) {
                0 => 0.0,
                1 => f32::NAN,
                2 => 10f32.powf(rng.gen_range(-40.0f32..38.0)),
                3 => -rng.gen::<f32>(),
                _ => rng.gen(),
            })
            .collect();
        let mut out = vec![0f32; n];
        if det {
            sample_pdf::<Pcg64>(&edges, &w, padding, Variates::Deterministic, &mut out);
        } else {
            sample_pdf(
                &edges,
                &w,
                padding,
                Variates::Stratified(&mut rng),
                &mut out,
            );
        }
        let what = format!("edges {edges:?}, weights {w:?}, padding {padding}, det {det}");
        if !out.iter().all(|v| v.is_finite()) {
            return Err(format!("non-finite {out:?} ({what})"));
        }
        if !is_sorted(&out) {
            return Err(format!("unsorted {out:?} ({what})"));
        }
        if !(out[0] >= edges[0] && out[n - 1] <= edges[m]) {
            return Err(format!(
                "{out:?} outside [{}, {}] ({what})",
                edges[0], edges[m]
            ));
        }
        Ok(())
    });
}

#[test]
fn fine_samples_with_degenerate_coarse_weights() {
    let b = batch(&[[0.0, 0.0, -1.0], [0.5, 0.1, -1.0]], 2.0, 6.0);
    for name in ["nerf", "mipnerf"] {
        let m = method(name);
        for seed in [None, Some(5)] {
            let coarse = m.coarse_samples(&b, seed);
            let evals = coarse.evals_per_ray();
            for (wname, w) in weight_patterns(evals) {
                let weights: Vec<f32> = (0..b.len()).flat_map(|_| w.clone()).collect();
                let fine = m.fine_samples(&b, &coarse, &weights, seed);
                // NeRF merges 16 coarse + 16 fine points; Mip-NeRF draws 17 new fenceposts.
                let expect = if name == "nerf" { 32 } else { 17 };
                assert_eq!(fine.per_ray, expect);
                check_samples(&b, &fine, &format!("{name} / {wname} / seed {seed:?}"));
            }
        }
    }
}

// ------------------------------------------------------------------ encodings at extremes

/// Mip-NeRF's safe_sin in f32: x mod 100π once |x| ≥ 100π (docs/methods.md, "Numerical guards"),
/// with 100π rounded to f32 as JAX does when it meets an f32 array; the remainder itself is exact
/// (fmod).
fn mipnerf_style_safe_sin(x: f32) -> f64 {
    let y = (100.0 * std::f64::consts::PI) as f32;
    let r = if x.abs() < y { x } else { x % y };
    (r as f64).sin()
}

#[test]
fn pe_at_huge_arguments_matches_f64_of_the_same_input() {
    // |x| up to 1e4 and frequencies up to 2^15: arguments up to 3.3e8 rad. 2^l·x is exact in
    // f32 and sin/cos are evaluated in f64, so the error against f64 of the same f32 input is
    // one rounding of the result: ≤ 6e-8 (asserted ≤ 1e-7). Against the decimal x before its
    // own f32 rounding no f32 code can do better than chance at 2^15·1e4: ulp(1e4)/2·2^15 ≈ 16
    // rad, so that comparison is meaningless and IPE relies on damping such degrees away.
    let mut rng = Pcg64::seed_from_u64(41);
    let mut xs: Vec<f32> = vec![
        1e4,
        -1e4,
        9999.999,
        0.0,
        -0.0,
        1e-30,
        std::f32::consts::PI,
        5000.5,
    ];
    xs.extend((0..2000).map(|_| rng.gen_range(-1e4f32..1e4)));
    let mut out = vec![0f32; 3 + 6 * 16];
    let (mut worst, mut mip_worst) = (0f64, 0f64);
    for chunk in xs.chunks(3) {
        let p = [
            chunk[0],
            *chunk.get(1).unwrap_or(&0.5),
            *chunk.get(2).unwrap_or(&-2.0),
        ];
        positional_encoding(p, 16, &mut out);
        assert_eq!(&out[..3], &p[..]);
        for l in 0..16 {
            for c in 0..3 {
                let y = 2f64.powi(l) * p[c] as f64;
                let (es, ec) = (
                    (out[3 + 6 * l as usize + c] as f64 - y.sin()).abs(),
                    (out[6 + 6 * l as usize + c] as f64 - y.cos()).abs(),
                );
                worst = worst.max(es).max(ec);
                mip_worst =
                    mip_worst.max((mipnerf_style_safe_sin((2f32.powi(l)) * p[c]) - y.sin()).abs());
            }
        }
    }
    assert!(worst <= 1e-7, "PE error vs f64 of the same input: {worst}");
    // Mip-NeRF's reduction by an f32-rounded 100π is off by O(1) at these arguments
    // (~1e6 periods × 1e-5 rounding of the modulus): documented, not ours.
    assert!(mip_worst > 0.5, "mipnerf-style safe_sin error {mip_worst}");
    // safe_sin/safe_cos for any finite f32, up to f32::MAX: f64 of the same input, ≤ 6e-8.
    for &x in &[
        1e10f32,
        -1e10,
        1e20,
        1e30,
        f32::MAX,
        -f32::MAX,
        16777217.0,
        2f32.powi(100),
    ] {
        assert!(
            (safe_sin(x) as f64 - (x as f64).sin()).abs() <= 6e-8,
            "sin({x})"
        );
        assert!(
            (safe_cos(x) as f64 - (x as f64).cos()).abs() <= 6e-8,
            "cos({x})"
        );
    }
    for x in [f32::INFINITY, f32::NEG_INFINITY, f32::NAN] {
        assert_eq!((safe_sin(x), safe_cos(x)), (0.0, 0.0));
    }
}

#[test]
fn safe_sin_and_cos_are_f64_accurate_for_any_finite_f32() {
    for_random_cases(3000, 103, |rng| {
        let x = f32::from_bits(rng.gen::<u32>());
        if x.is_finite() {
            if (safe_sin(x) as f64 - (x as f64).sin()).abs() > 6e-8 {
                return Err(format!("sin({x})"));
            }
            if (safe_cos(x) as f64 - (x as f64).cos()).abs() > 6e-8 {
                return Err(format!("cos({x})"));
            }
        } else if (safe_sin(x), safe_cos(x)) != (0.0, 0.0) {
            return Err(format!("sin/cos({x}) not (0, 0)"));
        }
        Ok(())
    });
}

#[test]
fn ipe_is_bounded_by_its_damping_for_any_variance() {
    for_random_cases(3000, 104, |rng| {
        let mean: [f32; 3] = std::array::from_fn(|_| rng.gen_range(-1e4f32..1e4));
        let mut var: [f32; 3] = std::array::from_fn(|_| 10f32.powf(rng.gen_range(-45.0f32..38.0)));
        match rng.gen_range(0usize..8) {
            0 => var[0] = 0.0,
            1 => var[1] = f32::INFINITY,
            2 => var[2] = f32::NAN,
            3 => var[0] = -1e-12,
            _ => {}
        }
        let mut out = vec![0f32; 96];
        integrated_positional_encoding(mean, var, 16, &mut out);
        for l in 0..16 {
            for c in 0..3 {
                // Documented semantics: negative (rounding residue) → 0; NaN → feature 0.
                let damp = if var[c].is_nan() {
                    0.0
                } else {
                    (-0.5 * 4f64.powi(l as i32) * (var[c] as f64).max(0.0)).exp()
                };
                let y = 2f64.powi(l as i32) * mean[c] as f64;
                for (a, e) in [
                    (out[3 * l + c], y.sin() * damp),
                    (out[48 + 3 * l + c], y.cos() * damp),
                ] {
                    // f64 closed form of the same f32 inputs, tolerance 5e-7 (as in
                    // tests/encoding.rs).
                    if !(a.is_finite() && (a as f64 - e).abs() <= 5e-7) {
                        return Err(format!("l={l} c={c} mean={mean:?} var={var:?}: {a} vs {e}"));
                    }
                }
            }
        }
        Ok(())
    });
}

#[test]
fn ipe_with_zero_huge_infinite_and_nan_variance() {
    let mean = [1e4f32, -3.7, 0.25];
    let (mut ipe, mut pe) = (vec![0f32; 96], vec![0f32; 99]);
    positional_encoding(mean, 16, &mut pe);
    // Zero, subnormal and slightly negative (rounding residue) variances: exactly PE.
    for v in [0.0f32, 1e-45, -1e-12, -0.0] {
        integrated_positional_encoding(mean, [v; 3], 16, &mut ipe);
        for l in 0..16 {
            for c in 0..3 {
                assert_eq!(ipe[3 * l + c], pe[3 + 6 * l + c], "var {v}");
                assert_eq!(ipe[48 + 3 * l + c], pe[6 + 6 * l + c], "var {v}");
            }
        }
    }
    // Huge, infinite and NaN variances average every feature away: exactly 0, never NaN.
    for v in [1e30f32, f32::MAX, f32::INFINITY, f32::NAN] {
        integrated_positional_encoding(mean, [v; 3], 16, &mut ipe);
        assert!(ipe.iter().all(|&f| f == 0.0), "var {v}: {ipe:?}");
    }
    // Non-finite means give 0 features too (no NaN into the network).
    integrated_positional_encoding([f32::NAN, f32::INFINITY, 1.0], [0.1; 3], 16, &mut ipe);
    assert!(ipe.iter().all(|f| f.is_finite()));
    // Blender-sized frustum at 800 px, an interval of 4/128 at t ≈ 6 on a ray of length 1.4:
    // degree 15 is damped to exactly 0 (e^{−hundreds}), so its meaningless f32 argument never
    // reaches the network; the low degrees are untouched.
    let (m, v) = conical_frustum_gaussian(
        [0.5, -3.0, 2.0],
        [0.8, 1.0, -0.4],
        5.9,
        5.93125,
        cone_radius(1111.1),
    );
    integrated_positional_encoding(m, v, 16, &mut ipe);
    let mut pe_m = vec![0f32; 99];
    positional_encoding(m, 16, &mut pe_m);
    for c in 0..3 {
        assert_eq!(ipe[3 * 15 + c], 0.0);
        assert_eq!(ipe[48 + 3 * 15 + c], 0.0);
        assert!(
            (ipe[c] - pe_m[3 + c]).abs() < 1e-4,
            "degree 0 is essentially PE"
        );
    }
}

/// Exact frustum moments (E[t], Var[t], E[t²]) by 3-point Gauss–Legendre in f64 (exact for
/// these polynomial integrands; as in tests/encoding.rs). f64 has room for t⁶ down to
/// t ≈ 1e-50, below every f32 t used here.
fn frustum_quadrature(t0: f64, t1: f64) -> (f64, f64, f64) {
    let nodes = [-(0.6f64).sqrt(), 0.0, (0.6f64).sqrt()];
    let weights = [5.0 / 9.0, 8.0 / 9.0, 5.0 / 9.0];
    let (mu, h) = (0.5 * (t0 + t1), 0.5 * (t1 - t0));
    let integrate = |f: &dyn Fn(f64) -> f64| -> f64 {
        nodes
            .iter()
            .zip(weights)
            .map(|(&u, w)| w * f(mu + h * u))
            .sum::<f64>()
            * h
    };
    let z = integrate(&|t| t * t);
    let mean = integrate(&|t| t * t * t) / z;
    let var = integrate(&|t| t * t * (t - mean) * (t - mean)) / z;
    (mean, var, integrate(&|t| t * t * t * t) / z)
}

#[test]
fn frustum_moments_across_scale_sweeps() {
    // multinerf's sweep (docs/methods.md, "Numerical guards"): t scaled by e^{−100…10} and
    // radii by e^{−100…10}.
    // Everything must be finite with t_mean in [t0, t1] and variances ≥ 0; and wherever the
    // exact value is comfortably representable in f32 (≥ 1e-30) it must match the f64
    // quadrature to 2e-5 relative — including very small and very large t, where the f32
    // intermediates of a naively evaluated stable formula (h⁴, (3μ² + h²)²) under/overflow.
    for (a, b) in [(2.0f64, 2.03125f64), (2.0, 6.0), (0.0, 1.0), (1.0, 1.001)] {
        for te in (-100..=10).step_by(5) {
            let k = (te as f64).exp();
            let (t0, t1) = ((a * k) as f32, (b * k) as f32);
            // The reference takes the f32 endpoints themselves: their rounding alone moves h
            // of a 0.1%-wide frustum by 6e-5.
            let (m, v, et2) = frustum_quadrature(t0 as f64, t1 as f64);
            for re in (-100..=10).step_by(10) {
                let r = (re as f32).exp();
                let (tm, tv, rv) = frustum_moments(t0, t1, r);
                let what = format!("[{a}, {b}]·e^{te}, radius e^{re}: ({tm}, {tv}, {rv})");
                assert!(
                    tm.is_finite() && tv.is_finite() && rv.is_finite() && tv >= 0.0 && rv >= 0.0,
                    "{what}"
                );
                assert!(tm >= t0 && tm <= t1, "{what}: mean outside [t0, t1]");
                let exact = [(tm, m), (tv, v), (rv, (r as f64).powi(2) * et2 / 4.0)];
                for (i, (got, want)) in exact.into_iter().enumerate() {
                    if (1e-30..=1e30).contains(&want) {
                        assert!(
                            ((got as f64 - want) / want).abs() <= 2e-5,
                            "{what}: moment {i} = {got}, exact {want}"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn footprint_limits() {
    // f → ∞ and z → 0 give s → 0; nothing gives NaN.
    for f in [f32::INFINITY, f32::MAX, 1e30] {
        let s = footprint(4.0, f);
        assert!(
            s.is_finite() && (0.0..=4.0 / 1e30).contains(&s),
            "f = {f}: s = {s}"
        );
    }
    assert_eq!(footprint(4.0, f32::INFINITY), 0.0);
    for z in [
        0.0f32,
        -0.0,
        1e-45,
        1e-30,
        -1.0,
        f32::NAN,
        f32::NEG_INFINITY,
    ] {
        let s = footprint(z, 1111.1);
        assert!(
            s.is_finite() && (0.0..=1e-30).contains(&s),
            "z = {z}: s = {s}"
        );
    }
    // f → 0 (or NaN) and z → ∞ saturate at f32::MAX rather than inf/NaN.
    for (z, f) in [
        (4.0f32, 0.0f32),
        (4.0, 1e-45),
        (f32::INFINITY, 1.0),
        (4.0, f32::NAN),
        (f32::MAX, 0.5),
    ] {
        let s = footprint(z, f);
        assert!(s.is_finite() && s >= 0.0, "z = {z}, f = {f}: s = {s}");
    }
    // Exact small-z behaviour: s = z/f for tiny but normal z.
    assert_eq!(footprint(1e-30, 2.0), 5e-31);
    // The footprint encoding of any of these is finite and in [−1, 1].
    let mut enc = [0f32; 8];
    for s in [0.0f32, 1e-30, f32::MAX, footprint(4.0, 0.0)] {
        footprint_encoding(s, 4, &mut enc);
        assert!(
            enc.iter().all(|v| v.is_finite() && v.abs() <= 1.0),
            "s = {s}: {enc:?}"
        );
    }
    for f in [f32::INFINITY, 0.0, 1e-45] {
        assert!(
            cone_radius(f).is_finite() && cone_radius(f) >= 0.0,
            "cone_radius({f})"
        );
    }
}

// ------------------------------------------------------------------ activations

#[test]
fn softplus_and_sigmoid_from_one_exponential_are_the_two_definitions_bit_for_bit() {
    // Every 2^-10 of [−120, 120], then each sign of zero, the smallest subnormals, the
    // f32 range's ends, infinities and NaN.
    let grid = (-122_880..=122_880).map(|i| i as f32 / 1024.0);
    let special = [
        0.0,
        -0.0,
        1e-45,
        -1e-45,
        f32::MIN_POSITIVE,
        f32::MAX,
        f32::MIN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::NAN,
    ];
    for x in grid.chain(special) {
        let (sp, s) = softplus_and_sigmoid(x);
        assert_eq!(
            (sp.to_bits(), s.to_bits()),
            (softplus(x).to_bits(), sigmoid(x).to_bits()),
            "x = {x:e}"
        );
    }
}

#[test]
fn activations_at_extremes_and_against_f64() {
    assert_eq!(sigmoid(100.0), 1.0);
    assert!(
        (0.0..1e-43).contains(&sigmoid(-100.0)),
        "sigmoid(−100) = {}",
        sigmoid(-100.0)
    );
    assert_eq!(
        (sigmoid(f32::INFINITY), sigmoid(f32::NEG_INFINITY)),
        (1.0, 0.0)
    );
    assert_eq!(sigmoid(f32::NAN), 0.5);
    assert_eq!(softplus(100.0), 100.0);
    assert!(
        softplus(-100.0) > 0.0 && softplus(-100.0) < 1e-43,
        "softplus(−100) = {}",
        softplus(-100.0)
    );
    assert_eq!(softplus(f32::NAN), 0.0);
    assert_eq!(softplus(f32::NEG_INFINITY), 0.0);
    assert_eq!(softplus(1e30), 1e30);
    // f64 references on [−80, 80]: relative error ≤ 1e-6 (values down to 1.8e-35 are normal
    // f32).
    for i in 0..=1600 {
        let x = -80.0 + 0.1 * i as f32;
        let xd = x as f64;
        let s = 1.0 / (1.0 + (-xd).exp());
        let sp = xd.max(0.0) + (-xd.abs()).exp().ln_1p();
        assert!(((sigmoid(x) as f64 - s) / s).abs() <= 1e-6, "sigmoid({x})");
        assert!(
            ((softplus(x) as f64 - sp) / sp).abs() <= 1e-6,
            "softplus({x})"
        );
    }
    // Density and colour activations with their derivatives: finite for ±100, ±∞ and NaN.
    let nerf = method("nerf");
    let mip = method("mipnerf");
    for raw in [
        100.0f32,
        -100.0,
        0.0,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::NAN,
        1e30,
        -1e30,
    ] {
        for m in [&nerf, &mip] {
            let (sigma, ds) = m.density(raw);
            assert!(
                sigma >= 0.0 && !sigma.is_nan() && ds.is_finite() && ds >= 0.0,
                "{}: density({raw}) = ({sigma}, {ds})",
                m.name
            );
            let (c, dc) = m.colour(raw);
            let p = m.colour_padding;
            assert!(
                c.is_finite()
                    && c >= -p - 1e-7
                    && c <= 1.0 + p + 1e-7
                    && dc.is_finite()
                    && dc >= 0.0,
                "{}: colour({raw}) = ({c}, {dc})",
                m.name
            );
        }
    }
    // Mip-NeRF: softplus(raw − 1), and at raw = 100 the density is 99 with derivative 1.
    assert_eq!(mip.density(100.0), (99.0, 1.0));
    let (c, _) = mip.colour(100.0);
    assert!((c - 1.001).abs() < 1e-6);
}

// ------------------------------------------------------ loss gradients vs finite differences

/// Squared-error loss of one ray in f64: Σ_c (C_c − C*_c)².
fn sq_loss(
    sigma: &[f64],
    rgb: &[[f64; 3]],
    delta: &[f64],
    mid: &[f64],
    bg: Option<f64>,
    target: [f64; 3],
) -> f64 {
    let mut w = vec![0.0; sigma.len()];
    let c = composite(sigma, rgb, delta, mid, bg, &mut w);
    (0..3).map(|k| (c.rgb[k] - target[k]).powi(2)).sum()
}

#[test]
fn rendering_loss_gradients_match_finite_differences_in_f64() {
    // dL/dσ and dL/dc of L = ‖C − C*‖² via composite_backward with dL/dC = 2(C − C*),
    // against 5-point central differences (h = 1e-3·max(σ, 0.01); colours h = 1e-6). Cases
    // range from thin to saturated (total optical depth up to ~700) and include σ = 1e6 and
    // σ = ∞ samples.
    // Tolerance as in tests/volume.rs: 1e-4 relative + 1e-8 absolute.
    let mut rng = Pcg64::seed_from_u64(51);
    let mut worst = 0f64;
    for case in 0..300 {
        let n = rng.gen_range(2..20);
        let mut t: Vec<f64> = (0..=n).map(|_| rng.gen_range(2.0..6.0)).collect();
        t.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let (mut delta, mut mid) = (vec![0.0; n], vec![0.0; n]);
        deltas_and_mids(
            &t,
            Spacing::Intervals,
            rng.gen_range(0.5..2.0),
            &mut delta,
            &mut mid,
        );
        let top = [0.0, 1.0, 2.0, 3.0][case % 4];
        let mut sigma: Vec<f64> = (0..n)
            .map(|_| 10f64.powf(rng.gen_range(-3.0..top)))
            .collect();
        if case % 7 == 0 {
            sigma[rng.gen_range(0..n)] = if case % 2 == 0 { 1e6 } else { f64::INFINITY };
        }
        let rgb: Vec<[f64; 3]> = (0..n).map(|_| [rng.gen(), rng.gen(), rng.gen()]).collect();
        let bg = if case % 3 == 0 { None } else { Some(1.0) };
        let target = [rng.gen(), rng.gen(), rng.gen()];
        let mut w = vec![0.0; n];
        let c = composite(&sigma, &rgb, &delta, &mid, bg, &mut w);
        let g = [0, 1, 2].map(|k| 2.0 * (c.rgb[k] - target[k]));
        let (mut gs, mut gc) = (vec![0.0; n], vec![[0.0; 3]; n]);
        composite_backward(&sigma, &rgb, &delta, bg, g, &mut gs, &mut gc);
        for j in 0..n {
            assert!(gs[j].is_finite() && gc[j].iter().all(|v| v.is_finite()));
            if sigma[j].is_finite() && sigma[j] < 1e5 {
                let h = 1e-3 * sigma[j].max(1e-2);
                let at = |k: f64| {
                    let mut s = sigma.clone();
                    s[j] += k * h;
                    sq_loss(&s, &rgb, &delta, &mid, bg, target)
                };
                let fd = (-at(2.0) + 8.0 * at(1.0) - 8.0 * at(-1.0) + at(-2.0)) / (12.0 * h);
                assert!(
                    (gs[j] - fd).abs() <= 1e-4 * fd.abs() + 1e-8 * (1.0 + delta[j]),
                    "case {case} dL/dσ[{j}] = {} vs FD {fd}",
                    gs[j]
                );
                if fd.abs() > 1e-5 {
                    worst = worst.max((gs[j] - fd).abs() / fd.abs());
                }
            } else {
                // Saturated beyond the reach of differences: an opaque sample's own density
                // gradient is exactly 0 in the limit.
                assert!(
                    gs[j].abs() <= 1e-12,
                    "case {case}: σ = {} has gradient {}",
                    sigma[j],
                    gs[j]
                );
            }
            for k in 0..3 {
                let (mut cp, mut cm) = (rgb.clone(), rgb.clone());
                cp[j][k] += 1e-6;
                cm[j][k] -= 1e-6;
                let fd = (sq_loss(&sigma, &cp, &delta, &mid, bg, target)
                    - sq_loss(&sigma, &cm, &delta, &mid, bg, target))
                    / 2e-6;
                assert!(
                    (gc[j][k] - fd).abs() <= 1e-4 * fd.abs() + 1e-8,
                    "case {case} dL/dc[{j}][{k}] = {} vs FD {fd}",
                    gc[j][k]
                );
            }
        }
    }
    assert!(worst <= 1e-4, "worst relative error {worst}");
}

/// The study's per-pass loss in f64 from raw network outputs, written independently of
/// `pass::composite_pass`: activations (relu/softplus with bias, padded sigmoid),
/// compositing, Σ_r m_r ‖C_r − C*_r‖² / (3 Σ m), times the level weight.
#[allow(clippy::too_many_arguments)]
fn pass_loss_f64(
    m: &Method,
    t: &[Vec<f32>],
    dir_norm: &[f64],
    raw_s: &[f64],
    raw_c: &[f64],
    bg: Option<f64>,
    target: &[[f32; 3]],
    weight: f64,
) -> f64 {
    let spacing = m.spacing();
    let evals = raw_s.len() / t.len();
    let mut total = 0.0;
    for r in 0..t.len() {
        let tr: Vec<f64> = t[r].iter().map(|&v| v as f64).collect();
        let (mut delta, mut mid) = (vec![0.0; evals], vec![0.0; evals]);
        deltas_and_mids(&tr, spacing, dir_norm[r], &mut delta, &mut mid);
        let sigma: Vec<f64> = (0..evals)
            .map(|k| {
                let x = raw_s[r * evals + k] + m.density.bias as f64;
                match m.density.activation {
                    msnerf::config::DensityActivation::Relu => x.max(0.0),
                    msnerf::config::DensityActivation::Softplus => {
                        x.max(0.0) + (-x.abs()).exp().ln_1p()
                    }
                }
            })
            .collect();
        let p = m.colour_padding as f64;
        let rgb: Vec<[f64; 3]> = (0..evals)
            .map(|k| {
                [0, 1, 2]
                    .map(|c| (1.0 + 2.0 * p) / (1.0 + (-raw_c[3 * (r * evals + k) + c]).exp()) - p)
            })
            .collect();
        let mut w = vec![0.0; evals];
        let out = composite(&sigma, &rgb, &delta, &mid, bg, &mut w);
        total += (0..3)
            .map(|c| (out.rgb[c] - target[r][c] as f64).powi(2))
            .sum::<f64>();
    }
    weight * total / (3.0 * t.len() as f64)
}

#[test]
fn composite_pass_gradients_match_finite_differences_of_an_f64_reference() {
    // The f32 training path (activations → compositing → loss → backward, as train.rs uses
    // it) against 5-point central differences of the f64 reference above, for NeRF (relu,
    // points, δ_last) and Mip-NeRF (softplus − 1, padding, intervals), from thin to saturated
    // raw densities. Tolerance for the f32 gradients: 2e-4 relative + 1e-6·max|∇| absolute
    // (f32 compositing of up to 17 samples, cancellation in T_{j+1}c_j − suffix included).
    let mut rng = Pcg64::seed_from_u64(52);
    for name in ["nerf", "mipnerf"] {
        let m = method(name);
        let b = batch(
            &[[0.0, 0.0, -1.0], [0.6, -0.3, -1.0], [-0.2, 0.9, -1.1]],
            2.0,
            6.0,
        );
        let coarse = m.coarse_samples(&b, Some(3));
        let evals = coarse.evals_per_ray();
        let t: Vec<Vec<f32>> = (0..b.len()).map(|r| coarse.ray(r).to_vec()).collect();
        let dir_norm: Vec<f64> = b
            .directions
            .iter()
            .map(|d| (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() as f64)
            .collect();
        for scale in [1.0f32, 10.0, 60.0] {
            let n = b.len() * evals;
            // Raw densities away from relu's kink at 0 (|raw| ≥ 0.05).
            let raw_s: Vec<f32> = (0..n)
                .map(|_| {
                    let v: f32 = rng.gen_range(0.05..1.0) * scale;
                    if rng.gen_bool(0.3) {
                        -v
                    } else {
                        v
                    }
                })
                .collect();
            let raw_c: Vec<f32> = (0..3 * n).map(|_| rng.gen_range(-4.0..4.0)).collect();
            let target: Vec<[f32; 3]> = (0..b.len())
                .map(|_| [rng.gen(), rng.gen(), rng.gen()])
                .collect();
            let lossmult = vec![1.0f32; b.len()];
            let weight = 0.7f32;
            let sup = Supervision {
                target: &target,
                lossmult: &lossmult,
                lossmult_sum: b.len() as f32,
                weight,
            };
            let bg = Some(1.0f32);
            let pg = composite_pass(&b, &coarse, &raw_s, &raw_c, &m, bg, Some(&sup));
            let (rs, rc): (Vec<f64>, Vec<f64>) = (
                raw_s.iter().map(|&v| v as f64).collect(),
                raw_c.iter().map(|&v| v as f64).collect(),
            );
            let l64 = pass_loss_f64(&m, &t, &dir_norm, &rs, &rc, Some(1.0), &target, 1.0);
            assert!(
                (pg.loss - l64).abs() <= 1e-5 * l64 + 1e-9,
                "{name} scale {scale}: loss {} vs f64 {l64}",
                pg.loss
            );
            let gmax = pg
                .grad_sigma
                .iter()
                .chain(&pg.grad_rgb)
                .fold(0f32, |a, &g| a.max(g.abs())) as f64;
            let fd = |is_sigma: bool, i: usize| -> f64 {
                let x0 = if is_sigma { rs[i] } else { rc[i] };
                let h = 1e-4 * x0.abs().max(1.0);
                let at = |k: f64| {
                    let (mut s, mut c) = (rs.clone(), rc.clone());
                    if is_sigma {
                        s[i] += k * h
                    } else {
                        c[i] += k * h
                    }
                    pass_loss_f64(&m, &t, &dir_norm, &s, &c, Some(1.0), &target, weight as f64)
                };
                (-at(2.0) + 8.0 * at(1.0) - 8.0 * at(-1.0) + at(-2.0)) / (12.0 * h)
            };
            for i in 0..n {
                let f = fd(true, i);
                let a = pg.grad_sigma[i] as f64;
                assert!(
                    (a - f).abs() <= 2e-4 * f.abs() + 1e-6 * gmax,
                    "{name} scale {scale}: dL/draw_σ[{i}] = {a} vs FD {f}"
                );
            }
            for i in 0..3 * n {
                let f = fd(false, i);
                let a = pg.grad_rgb[i] as f64;
                assert!(
                    (a - f).abs() <= 2e-4 * f.abs() + 1e-6 * gmax,
                    "{name} scale {scale}: dL/draw_c[{i}] = {a} vs FD {f}"
                );
            }
        }
    }
}

#[test]
fn empty_sample_lists_and_bin_free_edges_do_not_panic() {
    // No bins (a single edge): every sample is that edge.
    let mut out = [7f32; 5];
    sample_pdf::<Pcg64>(&[3.0], &[], 0.0, Variates::Deterministic, &mut out);
    assert_eq!(out, [3.0; 5]);
    let mut rng = Pcg64::seed_from_u64(61);
    sample_pdf(&[3.0], &[], 0.01, Variates::Stratified(&mut rng), &mut out);
    assert_eq!(out, [3.0; 5]);
    // No samples requested: nothing happens.
    sample_pdf::<Pcg64>(&[2.0, 6.0], &[1.0], 0.0, Variates::Deterministic, &mut []);
    msnerf::ray::sampling::stratified_points::<Pcg64>(2.0, 6.0, 0, None, &mut []);
    msnerf::ray::sampling::stratified_points(2.0, 6.0, 0, Some(&mut rng), &mut []);
    let mut one = [0f32; 1];
    msnerf::ray::sampling::stratified_fenceposts::<Pcg64>(2.0, 6.0, 0, None, &mut one);
    assert_eq!(one, [2.0]);
}

#[test]
fn safe_normalize_gives_unit_view_directions_at_any_length() {
    // The view-direction PE is fed d/‖d‖. For every length from 1e-30 to 1e30 (squares
    // under- and overflowing f32), the result must be the unit vector (‖·‖ = 1 ± 1e-6,
    // direction within 1e-6 of the f64 one); zero and non-finite directions give 0, not NaN.
    let base = [
        [0.3f32, -0.8, -1.1],
        [0.0, 0.0, -1.0],
        [1.0, 1e-3, 0.0],
        [-2.0, 3.0, 5.0],
    ];
    for b in base {
        let bn = (b.iter().map(|&v| (v as f64).powi(2)).sum::<f64>()).sqrt();
        for e in (-30..=30).step_by(3) {
            let k = 10f32.powi(e);
            let d = b.map(|v| v * k);
            let u = msnerf::field::encoding::safe_normalize(d);
            let n = (u.iter().map(|&v| (v as f64).powi(2)).sum::<f64>()).sqrt();
            assert!(
                (n - 1.0).abs() <= 1e-6,
                "|d| = {k:e}·{bn}: ‖u‖ = {n} ({u:?})"
            );
            for c in 0..3 {
                assert!(
                    (u[c] as f64 - b[c] as f64 / bn).abs() <= 1e-6,
                    "|d| = {k:e}: u = {u:?}"
                );
            }
        }
    }
    for d in [
        [0.0f32; 3],
        [f32::NAN, 0.0, 1.0],
        [f32::INFINITY, 0.0, 0.0],
        [1e-45, 0.0, 0.0],
    ] {
        let u = msnerf::field::encoding::safe_normalize(d);
        assert!(u.iter().all(|v| v.is_finite()), "{d:?} → {u:?}");
    }
}
