//! The hash-grid backbone (Müller et al. 2022): its level resolutions and spatial hash
//! against u64/f64 references of the paper's formulas; its encoding against an f64
//! reference that recomputes the corners, the table indices and the trilinear weights (and
//! is zero outside the cube); the degree-4 real spherical harmonics against their
//! definition from associated Legendre functions, and their orthonormality by quadrature
//! on a Fibonacci sphere; the gradients of every parameter against central finite
//! differences of an f64 reference of the whole field (itself held to the field's forward
//! at the same rows; in f64 a step of 1e−6 is free of the f32 forward's rounding and of
//! ReLU kinks, which spoil differences of the f32 forward at any step); the same bits
//! from the same pass twice and on 1 and 3 threads; the preset fields checked per kind;
//! and a run of the train binary on the embedded scene that beats the background-only
//! PSNR at every scale by 8 dB (measured 11.1 to 14.6 dB with the `grid` method), then
//! renders. With the grid methods' inputs (Zip-NeRF's multisamples, level weights and
//! scale feature; the footprint features), the forward and every gradient against an f64
//! reference that recomputes them; a `zip` run killed and resumed, bit for bit.
//!
//! Swapped hash primes fail the hash, encoding and gradient tests; a corner dropped from
//! the table's backward, or a ReLU mask left out, fails the gradient test; the level
//! weight left out of the table's backward fails the Zip-NeRF gradient test.

mod common;
use common::{s, temp_dir};

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};

use msnerf::config::{load_preset, Backbone, HashgridShape};
use msnerf::data::manifest::RayTable;
use msnerf::field::hashgrid::{level_layout, level_resolutions, sh_basis, spatial_hash, HashGrid};
use msnerf::field::zip::hex_multisamples;
use msnerf::field::{Encoding, Field, SampleGeometry};
use msnerf::method::{Method, PositionEncoding, ScaleInput, ZipParts};
use msnerf::ray::batch::RayBatch;
use msnerf::ray::sampling::Samples;
use msnerf::stages::bench::synthetic_rays;

/// A small grid with dense and hashed levels: resolutions 4 … 64 in 6 levels, 2^10 entries.
const SHAPE: HashgridShape = HashgridShape {
    levels: 6,
    features: 2,
    log2_table: 10,
    min_res: 4,
    max_res: 64,
    bound: 1.5,
};

fn rng(seed: u64) -> rand_pcg::Pcg64 {
    rand_pcg::Pcg64::seed_from_u64(seed)
}

/// Rays towards the origin from radius 4 with their coarse samples, for `method`.
fn geometry(method: &str, rays: usize, seed: u64) -> (RayBatch, Samples) {
    let m = Method::load(method, &load_preset("cpu").unwrap()).unwrap();
    let table: RayTable = synthetic_rays(rays, seed);
    let batch = RayBatch::slice(&table, 0..rays);
    let samples = m.coarse_samples(&batch, Some(seed));
    (batch, samples)
}

/// The reference resolutions: ⌊N_min·b^l⌋ with b = (N_max/N_min)^(1/(L−1)) (a relative
/// 1e−9 so that b^(L−1) rounding below N_max/N_min does not floor to N_max − 1).
fn reference_resolutions(sh: &HashgridShape) -> Vec<u64> {
    let b = if sh.levels > 1 {
        (sh.max_res as f64 / sh.min_res as f64).powf(1.0 / (sh.levels - 1) as f64)
    } else {
        1.0
    };
    (0..sh.levels)
        .map(|l| (sh.min_res as f64 * b.powi(l as i32) * (1.0 + 1e-9)).floor() as u64)
        .collect()
}

/// The reference hash, in u64: (x·1 ⊕ y·2654435761 ⊕ z·805459861) mod 2^32 mod T.
fn reference_hash(v: [u64; 3], log2_table: u32) -> u64 {
    let m = 1u64 << 32;
    let h = ((v[0] % m) ^ ((v[1] * 2_654_435_761) % m) ^ ((v[2] * 805_459_861) % m)) % m;
    h % (1u64 << log2_table)
}

#[test]
fn level_resolutions_and_the_hash_follow_the_paper() {
    let default = HashgridShape::with_bound(1.5);
    for sh in [SHAPE, default, HashgridShape { levels: 1, ..SHAPE }] {
        let want = reference_resolutions(&sh);
        let got: Vec<u64> = level_resolutions(&sh).iter().map(|&r| r as u64).collect();
        assert_eq!(got, want, "{sh:?}");
        assert_eq!(got[0], sh.min_res as u64);
        if sh.levels > 1 {
            assert_eq!(*got.last().unwrap(), sh.max_res as u64);
        }
        // Dense where the level's vertices fit the table, else the full table.
        let t = 1u64 << sh.log2_table;
        let mut offset = 0u64;
        for (level, &n) in level_layout(&sh).iter().zip(&want) {
            let v = (n + 1).pow(3);
            assert_eq!(level.dense, v <= t, "{sh:?} level {n}");
            assert_eq!(level.entries as u64, v.min(t));
            assert_eq!(level.offset as u64, offset);
            offset += v.min(t) * sh.features as u64;
        }
    }
    // The default grid: 16 levels from 16 to 1024, of which the first six (up to 64³ cells,
    // 65³ ≤ 2^19 vertices) are dense.
    let l = level_layout(&default);
    assert_eq!(l.iter().filter(|l| l.dense).count(), 6, "{l:?}");
    assert!(l[5].dense && l[5].res == 64 && !l[6].dense);
    let mut r = rng(1);
    for _ in 0..10_000 {
        let v: [u32; 3] = [r.gen(), r.gen(), r.gen()].map(|x: u32| x >> r.gen_range(0..32));
        for log2 in [10, 14, 19, 22] {
            let want = reference_hash(v.map(u64::from), log2);
            assert_eq!(spatial_hash(v, log2) as u64, want, "{v:?} into 2^{log2}");
        }
    }
}

/// The f64 reference encoding of `p` on a grid of `shape` with table `table`.
fn reference_encoding(sh: &HashgridShape, table: &[f64], p: [f64; 3]) -> Vec<f64> {
    let f = sh.features;
    let mut out = vec![0f64; sh.levels * f];
    let b = sh.bound as f64;
    let u = p.map(|v| (v + b) / (2.0 * b));
    if u.iter().any(|u| !(0.0..=1.0).contains(u)) {
        return out;
    }
    let t = 1u64 << sh.log2_table;
    let mut offset = 0u64;
    for (l, n) in reference_resolutions(sh).into_iter().enumerate() {
        let dense = (n + 1).pow(3) <= t;
        for dx in 0..2u64 {
            for dy in 0..2u64 {
                for dz in 0..2u64 {
                    let mut w = 1.0;
                    let mut v = [0u64; 3];
                    for (c, d) in [dx, dy, dz].into_iter().enumerate() {
                        let g = u[c] * n as f64;
                        let i = (g.floor() as u64).min(n - 1);
                        let frac = g - i as f64;
                        v[c] = i + d;
                        w *= if d == 1 { frac } else { 1.0 - frac };
                    }
                    let entry = if dense {
                        v[0] + (n + 1) * (v[1] + (n + 1) * v[2])
                    } else {
                        reference_hash(v, sh.log2_table)
                    };
                    for j in 0..f {
                        let at = (offset + entry * f as u64) as usize + j;
                        out[l * f + j] += w * table[at];
                    }
                }
            }
        }
        offset += (n + 1).pow(3).min(t) * f as u64;
    }
    out
}

/// Writes U(−a, a) into every parameter of `grid` (so that the table's entries matter).
fn randomise(grid: &mut HashGrid, a: f32, seed: u64) {
    let mut r = rng(seed);
    for (_, p) in grid.params_mut() {
        let v: Vec<f32> = (0..p.len()).map(|_| r.gen_range(-a..a)).collect();
        p.write(&v);
    }
}

#[test]
fn the_encoding_matches_an_f64_reference_and_is_zero_outside() {
    for sh in [
        SHAPE,
        HashgridShape {
            features: 4,
            log2_table: 12,
            ..SHAPE
        },
    ] {
        let mut grid = HashGrid::new(&sh, 3);
        randomise(&mut grid, 1.0, 4);
        let table = grid.params_mut()[0].1.read();
        let mut r = rng(5);
        let mut worst = 0f64;
        for k in 0..4000 {
            // Inside, outside, and on the cube's faces and corners.
            let p: [f32; 3] = match k % 4 {
                0 | 1 => [0; 3].map(|_| r.gen_range(-1.5f32..1.5)),
                2 => [0; 3].map(|_| r.gen_range(-3f32..3.0)),
                _ => [0; 3].map(|_| [-1.5f32, 1.5, r.gen_range(-1.5f32..1.5)][r.gen_range(0..3)]),
            };
            let got = grid.encode(p);
            let table64: Vec<f64> = table.iter().map(|&v| v as f64).collect();
            let want = reference_encoding(&sh, &table64, p.map(f64::from));
            let outside = p.iter().any(|v| v.abs() > 1.5);
            for (j, (&g, &w)) in got.iter().zip(&want).enumerate() {
                if outside {
                    assert_eq!(g, 0.0, "{p:?} outside: feature {j}");
                }
                let err = (g as f64 - w).abs();
                worst = worst.max(err);
                assert!(err < 1e-4, "{sh:?} at {p:?} feature {j}: {g} vs {w}");
            }
        }
        eprintln!("{sh:?}: worst encoding error {worst:.2e}");
    }
    // Non-finite positions encode to zero.
    let grid = HashGrid::new(&SHAPE, 0);
    for p in [[f32::NAN, 0.0, 0.0], [0.0, f32::INFINITY, 0.0]] {
        assert!(grid.encode(p).iter().all(|&v| v == 0.0));
    }
}

/// Real spherical harmonics from their definition, in f64: associated Legendre functions
/// with the Condon–Shortley phase, √2·K·cos(mφ)·P_l^m for m > 0, √2·K·sin(|m|φ)·P_l^|m|
/// for m < 0, index l² + l + m.
fn reference_sh(d: [f64; 3]) -> Vec<f64> {
    let (x, y, z) = (d[0], d[1], d[2]);
    let ct = z;
    let st = (x * x + y * y).sqrt();
    let phi = y.atan2(x);
    let fact = |n: u64| (1..=n).map(|k| k as f64).product::<f64>();
    let legendre = |l: i64, m: i64| -> f64 {
        // P_m^m, then the recurrence in l.
        let mut pmm = 1.0;
        for k in 1..=m {
            pmm *= -((2 * k - 1) as f64) * st;
        }
        if l == m {
            return pmm;
        }
        let mut p1 = ct * (2 * m + 1) as f64 * pmm;
        let mut p0 = pmm;
        for ll in (m + 2)..=l {
            let p2 = ((2 * ll - 1) as f64 * ct * p1 - (ll + m - 1) as f64 * p0) / (ll - m) as f64;
            p0 = p1;
            p1 = p2;
        }
        p1
    };
    let mut out = vec![0f64; 16];
    for l in 0..4i64 {
        for m in -l..=l {
            let am = m.abs();
            let k = ((2 * l + 1) as f64 / (4.0 * std::f64::consts::PI) * fact((l - am) as u64)
                / fact((l + am) as u64))
            .sqrt();
            let v = match m.cmp(&0) {
                std::cmp::Ordering::Equal => k * legendre(l, 0),
                std::cmp::Ordering::Greater => {
                    2f64.sqrt() * k * (m as f64 * phi).cos() * legendre(l, m)
                }
                std::cmp::Ordering::Less => {
                    2f64.sqrt() * k * (am as f64 * phi).sin() * legendre(l, am)
                }
            };
            out[(l * l + l + m) as usize] = v;
        }
    }
    out
}

/// `n` nearly uniform unit directions (a Fibonacci sphere).
fn fibonacci_sphere(n: usize) -> Vec<[f64; 3]> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - (2 * i + 1) as f64 / n as f64;
            let r = (1.0 - z * z).sqrt();
            let a = golden * i as f64;
            [r * a.cos(), r * a.sin(), z]
        })
        .collect()
}

#[test]
fn spherical_harmonics_match_their_definition_and_are_orthonormal() {
    let mut worst = 0f64;
    let mut r = rng(9);
    for _ in 0..2000 {
        let v: [f64; 3] = [0; 3].map(|_| r.gen_range(-1.0..1.0));
        let len = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        if len < 1e-3 {
            continue;
        }
        let d = v.map(|x| (x / len) as f32);
        let got = sh_basis(d);
        let want = reference_sh(d.map(f64::from));
        for (i, (&g, &w)) in got.iter().zip(&want).enumerate() {
            let err = (g as f64 - w).abs();
            worst = worst.max(err);
            assert!(err < 2e-6, "coefficient {i} at {d:?}: {g} vs {w}");
        }
    }
    eprintln!("worst SH error against the definition: {worst:.2e}");
    // ∫ Y_i Y_j dω ≈ (4π/n) Σ Y_i Y_j over a Fibonacci sphere (measured within 5e−6 of δ_ij).
    let n = 20_000;
    let pts = fibonacci_sphere(n);
    let ys: Vec<[f32; 16]> = pts.iter().map(|p| sh_basis(p.map(|v| v as f32))).collect();
    let mut worst = 0f64;
    for i in 0..16 {
        for j in 0..16 {
            let sum: f64 = ys.iter().map(|y| y[i] as f64 * y[j] as f64).sum();
            let integral = sum * 4.0 * std::f64::consts::PI / n as f64;
            let want = if i == j { 1.0 } else { 0.0 };
            worst = worst.max((integral - want).abs());
            assert!(
                (integral - want).abs() < 1e-4,
                "∫ Y_{i} Y_{j} = {integral} (want {want})"
            );
        }
    }
    eprintln!("worst orthonormality error over {n} points: {worst:.2e}");
}

fn coefficients(n: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let mut r = rng(seed);
    let a = (0..n).map(|_| r.gen_range(-1.0..1.0)).collect();
    let b = (0..3 * n).map(|_| r.gen_range(-1.0..1.0)).collect();
    (a, b)
}

/// The layers of the two MLPs as the issue specifies them: (fan-in, fan-out, ReLU after),
/// for a density input of `enc` features.
fn reference_layers(enc: usize) -> [(usize, usize, bool); 5] {
    [
        (enc, 64, true),
        (64, 16, false),
        (32, 64, true),
        (64, 64, true),
        (64, 3, false),
    ]
}

/// The field's forward in f64, from the spec: the reference encoding, the density MLP (its
/// output 0 the raw density), the colour MLP on [its 16 outputs, the reference SH of the
/// view direction]. `params` in the field's order: the table, then each layer's weights
/// (fan-in × fan-out, fan-out fastest) and biases.
fn reference_field(sh: &HashgridShape, params: &[Vec<f64>], p: [f64; 3], d: [f64; 3]) -> [f64; 4] {
    reference_field_on(params, &reference_encoding(sh, &params[0], p), d)
}

/// [`reference_field`] on a given density input `x` (the encoding and whatever follows it).
fn reference_field_on(params: &[Vec<f64>], x: &[f64], d: [f64; 3]) -> [f64; 4] {
    let layers = reference_layers(x.len());
    let dense = |k: usize, x: &[f64]| -> Vec<f64> {
        let (fan_in, fan_out, relu) = layers[k];
        let (w, b) = (&params[1 + 2 * k], &params[2 + 2 * k]);
        (0..fan_out)
            .map(|j| {
                let y = b[j] + (0..fan_in).map(|i| x[i] * w[i * fan_out + j]).sum::<f64>();
                if relu {
                    y.max(0.0)
                } else {
                    y
                }
            })
            .collect()
    };
    let h = dense(0, x);
    let geo = dense(1, &h);
    let mut x = geo.clone();
    x.extend(reference_sh(d));
    let c = dense(4, &dense(3, &dense(2, &x)));
    [geo[0], c[0], c[1], c[2]]
}

/// The parameter gradients of one pass whose loss has gradients `a` (raw density) and `b`
/// (raw colour), from zero.
fn gradients(grid: &mut HashGrid, at: SampleGeometry, a: &[f32], b: &[f32]) -> Vec<Vec<f32>> {
    let mut acc: Vec<Vec<f32>> = grid
        .params_mut()
        .iter()
        .map(|(_, p)| vec![0f32; p.len()])
        .collect();
    grid.forward_backward(at, &mut |_, _| (a.to_vec(), b.to_vec()), &mut acc);
    acc
}

/// An f64 reference of the field: (parameters, row) → raw density and colour.
type RowReference<'a> = dyn Fn(&[Vec<f64>], usize) -> [f64; 4] + 'a;

/// The table U(±0.5), of the order a trained grid has, so that its entries move the
/// outputs; biases U(±0.1); the weights the field's own (He-uniform).
fn trained_like(grid: &mut HashGrid, seed: u64) {
    let mut r = rng(seed);
    for (name, p) in grid.params_mut() {
        let a = match name.as_str() {
            "hashgrid.table" => 0.5,
            n if n.contains(".b") => 0.1,
            _ => continue,
        };
        let v: Vec<f32> = (0..p.len()).map(|_| r.gen_range(-a..a)).collect();
        p.write(&v);
    }
}

/// Holds `grid`'s forward at 16 rows of the pass `at` to `reference` (params in f64, row →
/// raw density and colour), then its parameter gradients of a loss on those rows to
/// central finite differences of the reference.
fn assert_gradients_match(
    label: &str,
    grid: &mut HashGrid,
    at: SampleGeometry,
    reference: &RowReference,
) {
    // 16 rows, spread over the rays, carry the loss (the reference evaluates only those).
    let (mut a, mut b) = coefficients(at.len(), 13);
    let stride = at.len() / 16;
    let kept: Vec<usize> = (0..at.len()).filter(|i| i % stride == 0).collect();
    for i in (0..at.len()).filter(|i| i % stride != 0) {
        a[i] = 0.0;
        b[3 * i..3 * i + 3].fill(0.0);
    }
    let mut params: Vec<Vec<f64>> = grid
        .params_mut()
        .iter()
        .map(|(_, p)| p.read().iter().map(|&v| v as f64).collect())
        .collect();
    let ref_loss = |params: &[Vec<f64>]| -> f64 {
        kept.iter()
            .map(|&i| {
                let o = reference(params, i);
                a[i] as f64 * o[0] + (0..3).map(|c| b[3 * i + c] as f64 * o[1 + c]).sum::<f64>()
            })
            .sum()
    };
    // The reference is the field's function: the same outputs at the kept rows.
    let (sigma, rgb) = grid.forward(at);
    for &i in &kept {
        let o = reference(&params, i);
        let got = [sigma[i], rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]];
        for c in 0..4 {
            assert!(
                (got[c] as f64 - o[c]).abs() < 1e-4 * (1.0 + o[c].abs()),
                "{label}: row {i} output {c}: field {} vs reference {}",
                got[c],
                o[c]
            );
        }
    }
    let acc = gradients(grid, at, &a, &b);
    let names: Vec<String> = grid.params_mut().into_iter().map(|(n, _)| n).collect();
    let mut r = rng(14);
    for (k, name) in names.iter().enumerate() {
        let analytic = &acc[k];
        let touched: Vec<usize> = (0..analytic.len())
            .filter(|&i| analytic[i] != 0.0)
            .collect();
        assert!(!touched.is_empty(), "{label}: {name}: no gradient");
        let scale = analytic.iter().fold(0f32, |m, g| m.max(g.abs())) as f64;
        // Up to 40 touched entries at random, and 10 the gradient says are untouched.
        let mut picks: Vec<usize> = touched
            .choose_multiple(&mut r, 40.min(touched.len()))
            .copied()
            .collect();
        picks.extend((0..10).map(|_| r.gen_range(0..analytic.len())));
        // Central differences of the f64 reference: a step of 1e−6 is far above its
        // rounding and far below any ReLU's distance from its kink (almost surely).
        let h = 1e-6;
        let mut worst = 0f64;
        for &i in &picks {
            let v = params[k][i];
            params[k][i] = v + h;
            let up = ref_loss(&params);
            params[k][i] = v - h;
            let down = ref_loss(&params);
            params[k][i] = v;
            let fd = (up - down) / (2.0 * h);
            let err = (fd - analytic[i] as f64).abs() / (fd.abs() + 1e-3 * scale);
            worst = worst.max(err);
            assert!(
                err < 1e-3,
                "{label}: {name}[{i}]: reference FD {fd} vs analytic {}",
                analytic[i]
            );
        }
        eprintln!(
            "{label}: {name}: {} checked, worst relative error {worst:.1e}",
            picks.len()
        );
    }
}

/// Row i of a pass as (ray, sample) and the sample's depth: the point's t, or the centre
/// of the interval for fenceposts.
fn row_depth(samples: &Samples, i: usize) -> (usize, usize, f32) {
    let evals = samples.evals_per_ray();
    let (r, k) = (i / evals, i % evals);
    let t = samples.ray(r);
    let tk = if evals == samples.per_ray {
        t[k]
    } else {
        0.5 * (t[k] + t[k + 1])
    };
    (r, k, tk)
}

#[test]
fn gradients_match_finite_differences_of_an_f64_reference() {
    for method in ["nerf", "mipnerf"] {
        let (batch, samples) = geometry(method, 4, 5);
        let at = SampleGeometry::new(&batch, &samples);
        let mut grid = HashGrid::new(&SHAPE, 11);
        trained_like(&mut grid, 12);
        // Each row's position as the field computes it (o + t·d in f32) and its view
        // direction.
        let reference = |params: &[Vec<f64>], i: usize| {
            let (r, _, tk) = row_depth(&samples, i);
            let (o, d) = (batch.origins[r], batch.directions[r]);
            let p = [0, 1, 2].map(|c| (o[c] + tk * d[c]) as f64);
            reference_field(&SHAPE, params, p, batch.viewdir(r).map(f64::from))
        };
        assert_gradients_match(method, &mut grid, at, &reference);
    }
}

/// The f64 reference of a grid method's density input at row `i`: per level, the mean over
/// the row's points (six multisamples, or the midpoint) of ω·(the level's reference
/// features), with ω = erf(1/√(8σ²n²)) in f64 (1 without downweighting), then
/// (2ω − 1)·rms[l] averaged the same way with the scale feature; then the footprint
/// features of the midpoint's s = s0 + s1·t. `rms` (the scale feature's level scales) is
/// held fixed: no gradient flows through it.
fn reference_grid_input(
    params: &[Vec<f64>],
    (batch, samples): (&RayBatch, &Samples),
    i: usize,
    zip: ZipParts,
    scale: ScaleInput,
    rms: &[f64],
) -> Vec<f64> {
    let (r, k, tk) = row_depth(samples, i);
    let (o, d) = (batch.origins[r], batch.directions[r]);
    let bound = SHAPE.bound as f64;
    let points: Vec<([f64; 3], f64)> = if zip.multisample {
        let t = samples.ray(r);
        let (pts, rho) = hex_multisamples(o, d, batch.shape, batch.radius[r], t[k], t[k + 1], k);
        pts.iter()
            .zip(rho)
            .map(|(p, rho)| (p.map(f64::from), 0.5 * rho as f64 / (2.0 * bound)))
            .collect()
    } else {
        let p = [0, 1, 2].map(|c| (o[c] + tk * d[c]) as f64);
        let rho = batch.radius[r] as f64 * tk as f64 / 2f64.sqrt();
        vec![(p, 0.5 * rho / (2.0 * bound))]
    };
    let (f, per) = (
        SHAPE.features,
        SHAPE.features + usize::from(zip.scale_feature),
    );
    let res = reference_resolutions(&SHAPE);
    let mut x = vec![0f64; SHAPE.levels * per];
    for (p, sigma) in &points {
        let enc = reference_encoding(&SHAPE, &params[0], *p);
        for (l, &n) in res.iter().enumerate() {
            let w = if zip.downweight {
                common::erf_series(1.0 / (8.0 * (sigma * n as f64).powi(2)).sqrt())
            } else {
                1.0
            };
            for j in 0..f {
                x[l * per + j] += w * enc[l * f + j] / points.len() as f64;
            }
            if zip.scale_feature {
                x[l * per + f] += (2.0 * w - 1.0) * rms[l] / points.len() as f64;
            }
        }
    }
    let [s0, s1] = batch.footprint[r];
    let s = s0 as f64 + s1 as f64 * tk as f64;
    match scale {
        ScaleInput::None => {}
        ScaleInput::Raw { multiplier } => x.push(s * multiplier as f64),
        // The study's encoding, band by band: [sin(2^l π s), cos(2^l π s)].
        ScaleInput::Pe { bands, multiplier } => {
            for l in 0..bands {
                let arg = 2f64.powi(l as i32) * std::f64::consts::PI * s * multiplier as f64;
                x.extend([arg.sin(), arg.cos()]);
            }
        }
        ScaleInput::Log { .. } => unreachable!("not in this test"),
    }
    x
}

#[test]
fn zip_and_the_footprint_input_match_an_f64_reference_and_its_finite_differences() {
    let all = ZipParts {
        downweight: true,
        multisample: true,
        scale_feature: true,
    };
    let only_weights = ZipParts {
        downweight: true,
        ..ZipParts::default()
    };
    let pe = ScaleInput::Pe {
        bands: 4,
        multiplier: 1.0,
    };
    let raw = ScaleInput::Raw { multiplier: 30.0 };
    for (label, zip, scale) in [
        ("grid + scale pe", ZipParts::default(), pe),
        ("downweight + scale raw", only_weights, raw),
        ("zip + scale pe", all, pe),
    ] {
        let (mut batch, samples) = geometry("mipnerf", 4, 5);
        // Wide cones (radius 0.05 at t = 1), so that ω spans 0.2 to 1 over the levels.
        batch.radius.iter_mut().for_each(|r| *r = 0.05);
        let at = SampleGeometry::new(&batch, &samples);
        let encoding = Encoding {
            position: PositionEncoding::Hash { zip },
            scale,
        };
        let mut grid = HashGrid::with_encoding(&SHAPE, encoding, 11);
        trained_like(&mut grid, 12);
        let table = grid.params_mut()[0].1.read();
        let mut offset = 0;
        let rms: Vec<f64> = reference_resolutions(&SHAPE)
            .iter()
            .map(|&n| {
                let len = (n + 1).pow(3).min(1 << SHAPE.log2_table) as usize * SHAPE.features;
                let e = &table[offset..offset + len];
                offset += len;
                (1e-8 + e.iter().map(|&v| (v as f64).powi(2)).sum::<f64>() / len as f64).sqrt()
            })
            .collect();
        let reference = |params: &[Vec<f64>], i: usize| {
            let x = reference_grid_input(params, (&batch, &samples), i, zip, scale, &rms);
            let (r, _, _) = row_depth(&samples, i);
            reference_field_on(params, &x, batch.viewdir(r).map(f64::from))
        };
        assert_gradients_match(label, &mut grid, at, &reference);
    }
}

#[test]
fn the_backward_gives_the_same_bits_twice_and_on_any_thread_count() {
    let (batch, samples) = geometry("nerf", 200, 3);
    let at = SampleGeometry::new(&batch, &samples);
    assert!(at.len() > 8 * msnerf::field::hashgrid::CHUNK);
    let mut grid = HashGrid::new(&SHAPE, 21);
    randomise(&mut grid, 0.3, 22);
    let (a, b) = coefficients(at.len(), 23);
    let pass = |grid: &mut HashGrid| gradients(grid, at, &a, &b);
    let first = pass(&mut grid);
    assert_eq!(first, pass(&mut grid), "twice in a row");
    for threads in [1, 3] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let again = pool.install(|| pass(&mut grid));
        assert_eq!(first, again, "on {threads} threads");
        let fwd = pool.install(|| grid.forward(at));
        assert_eq!(fwd, grid.forward(at), "forward on {threads} threads");
    }
    // The seed fixes the initial parameters.
    let mut x = HashGrid::new(&SHAPE, 5);
    let mut y = HashGrid::new(&SHAPE, 5);
    let read = |g: &mut HashGrid| -> Vec<Vec<f32>> {
        g.params_mut().iter().map(|(_, p)| p.read()).collect()
    };
    assert_eq!(read(&mut x), read(&mut y));
}

#[test]
fn a_hashgrid_preset_resolves_builds_and_refuses_other_kinds_fields() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/presets/hashgrid.toml"
    );
    let preset = load_preset(path).unwrap();
    let origin = msnerf::config::check::Origin::File(path);
    let shape = HashgridShape {
        levels: 8,
        features: 2,
        log2_table: 14,
        min_res: 16,
        max_res: 256,
        bound: 1.5,
    };
    assert_eq!(
        preset.model.backbone(origin, "").unwrap(),
        Backbone::Hashgrid(shape)
    );
    // The grid method shares one field between the passes; a method of PE features is
    // refused by the hash grid, naming the method and what to use.
    let m = Method::load("grid", &preset).unwrap();
    let nets = m.build_networks(&preset.model, 0).unwrap();
    assert_eq!(nets.num_params(), HashGrid::new(&shape, 0).num_params());
    let nerf = Method::load("nerf", &preset).unwrap();
    let err = format!("{:#}", nerf.build_networks(&preset.model, 0).err().unwrap());
    assert!(
        err.contains("method 'nerf'") && err.contains("position_encoding = \"hash\""),
        "{err}"
    );
    let dir = temp_dir("hashgrid-preset");
    let text = std::fs::read_to_string(path).unwrap();
    // Only `bound` is required: the others take the documented defaults.
    let minimal: String = text
        .lines()
        .filter(|l| {
            !["levels", "features", "log2_table", "min_res", "max_res"]
                .iter()
                .any(|k| l.starts_with(k))
        })
        .map(|l| format!("{}\n", l.replace("bound = 1.5", "bound = 2.0")))
        .collect();
    let file = dir.join("minimal.toml");
    std::fs::write(&file, minimal).unwrap();
    let p = load_preset(s(&file)).unwrap();
    assert_eq!(
        p.model
            .backbone(msnerf::config::check::Origin::File(s(&file)), "")
            .unwrap(),
        Backbone::Hashgrid(HashgridShape::with_bound(2.0))
    );
    common::assert_preset_edits_refused(
        &dir,
        vec![
            (
                text.replace("bound = 1.5", "bound = 1.5\nwidth = 64"),
                "model.width",
            ),
            (
                text.replace("bound = 1.5", "bound = 1.5\nresolution = 8"),
                "model.resolution",
            ),
            (text.replace("bound = 1.5 ", "#"), "model.bound"),
            (text.replace("bound = 1.5", "bound = -1.0"), "model.bound"),
            (text.replace("levels = 8", "levels = 0"), "model.levels"),
            (text.replace("levels = 8", "levels = 33"), "model.levels"),
            (
                text.replace("features = 2", "features = 3"),
                "model.features",
            ),
            (
                text.replace("log2_table = 14", "log2_table = 9"),
                "model.log2_table",
            ),
            (
                text.replace("log2_table = 14", "log2_table = 23"),
                "model.log2_table",
            ),
            (text.replace("min_res = 16", "min_res = 1"), "model.min_res"),
            (
                text.replace("max_res = 256", "max_res = 8"),
                "model.max_res",
            ),
            (
                text.replace(
                    "\nkind = \"hashgrid\"",
                    "\nkind = \"voxel\"\nresolution = 8",
                ),
                "model.levels",
            ),
            (
                text.replace("\nkind = \"hashgrid\"", "\nkind = \"mlp\""),
                "model.levels",
            ),
            (
                text.replace("\nkind = \"hashgrid\"", "\nkind = \"hash\""),
                "kind",
            ),
        ],
    );
}

#[test]
fn the_hashgrid_backbone_trains_on_the_embedded_scene_and_renders() {
    // The checkpoint rebuilds the hash grid (the backbone is recorded) and renders.
    common::assert_backbone_trains_and_renders("hashgrid", "grid", MARGIN_DB);
}

/// How far above the background-only PSNR every scale must end (dB): measured with the
/// `grid` method 13.1, 14.6, 14.5, 11.1 (val 23.8, 25.7, 26.2, 23.5 against 10.7, 11.2,
/// 11.7, 12.4), over 3 dB of headroom; the voxel grid's margin.
const MARGIN_DB: f64 = 8.0;

#[test]
fn a_zip_run_killed_and_resumed_is_bitwise_identical() {
    // The table, both MLPs and Adam's moments of Zip-NeRF's multisampled grid, with the
    // study's footprint input left out (zip has none): killed at 40 % and resumed, the same
    // bits as the uninterrupted run.
    let dir = temp_dir("hashgrid-resume");
    let prep = common::tiny_scene(&dir, 32, [16, 2, 1], 4);
    let preset = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/presets/hashgrid.toml"
    );
    let args = |out: &std::path::Path| -> Vec<String> {
        [
            "--prep",
            s(&prep),
            "--out",
            s(out),
            "--method",
            "zip",
            "--preset",
            preset,
            "--iterations",
            "80",
            "--checkpoint-every",
            "10",
            "--no-progress",
            "--allow-collapse",
        ]
        .iter()
        .map(|a| a.to_string())
        .collect()
    };
    common::assert_kill_and_resume_bitwise(&dir, args, 0.4);
}
