//! Zip-NeRF's parts of the grid methods (`field::zip`) against independent truth: the error
//! function against its Taylor series in f64, the level weight ω = erf(1/√(8σ²n²)) against
//! the same closed form and its limits, and the six hexagonal multisamples of an interval
//! against the conical frustum's Gaussian computed by Mip-NeRF's moments (`RayLift`, held
//! to Mip-NeRF's closed forms in tests/encoding.rs): the same mean, the same variance along
//! the ray, the same total variance across it, for cones and cylinders. The method files
//! of the grid methods are checked for the combinations they refuse.
//!
//! A cone's multisample distances taken from the interval's midpoint spread (instead of the
//! frustum's), or a pattern angle dropped, fail the moments test.

mod common;
use common::erf_series;

use rand::{Rng, SeedableRng};

use msnerf::config::{load_preset, MethodConfig, GRID_METHOD_NAMES};
use msnerf::data::camera::RayShape;
use msnerf::field::encoding::RayLift;
use msnerf::field::zip::{erf, hex_multisamples, level_weight, MULTISAMPLES};
use msnerf::method::{Method, PositionEncoding, ZipParts};

#[test]
fn erf_and_the_level_weight_match_their_closed_forms() {
    let mut worst = 0f64;
    for i in 0..=7000 {
        let x = -3.5 + i as f64 * 1e-3;
        let err = (erf(x as f32) as f64 - erf_series(x)).abs();
        worst = worst.max(err);
        assert!(
            err < 5e-7,
            "erf({x}): {} vs {}",
            erf(x as f32),
            erf_series(x)
        );
    }
    eprintln!("erf: worst absolute error {worst:.1e} on [-3.5, 3.5]");
    for x in [4.0f32, 6.0, 30.0, f32::MAX] {
        assert!(
            (erf(x) - 1.0).abs() < 1e-6 && (erf(-x) + 1.0).abs() < 1e-6,
            "erf({x})"
        );
    }
    for (sigma, res) in [
        (0.001f32, 16usize),
        (0.01, 64),
        (0.02, 512),
        (0.1, 4),
        (0.003, 2048),
    ] {
        let want = erf_series(1.0 / (8.0 * (sigma as f64 * res as f64).powi(2)).sqrt());
        let got = level_weight(sigma, res) as f64;
        assert!(
            (got - want).abs() < 1e-6,
            "ω({sigma}, {res}) = {got}, want {want}"
        );
    }
    // A point keeps every level; the weight falls with the level's resolution.
    assert_eq!(level_weight(0.0, 1024), 1.0);
    let w: Vec<f32> = [16, 64, 256, 1024]
        .iter()
        .map(|&n| level_weight(0.004, n))
        .collect();
    assert!(w.windows(2).all(|p| p[1] < p[0]), "{w:?}");
    // Far above the cells: ω ≈ 2/√π · 1/√(8σ²n²) (the series' first term).
    let (sigma, n) = (0.5f32, 1024usize);
    let first = 2.0 / std::f64::consts::PI.sqrt() / (8.0 * (0.5 * 1024.0f64).powi(2)).sqrt();
    assert!((level_weight(sigma, n) as f64 / first - 1.0).abs() < 1e-4);
}

/// Mean and covariance of the six multisamples, in f64.
fn moments(pts: &[[f32; 3]; MULTISAMPLES]) -> ([f64; 3], [[f64; 3]; 3]) {
    let mut mean = [0f64; 3];
    for p in pts {
        for c in 0..3 {
            mean[c] += p[c] as f64 / MULTISAMPLES as f64;
        }
    }
    let mut cov = [[0f64; 3]; 3];
    for p in pts {
        for a in 0..3 {
            for b in 0..3 {
                cov[a][b] +=
                    (p[a] as f64 - mean[a]) * (p[b] as f64 - mean[b]) / MULTISAMPLES as f64;
            }
        }
    }
    (mean, cov)
}

#[test]
fn the_hexagonal_multisamples_have_the_frustums_mean_and_variances() {
    let mut r = rand_pcg::Pcg64::seed_from_u64(3);
    for shape in [RayShape::Cone, RayShape::Cylinder] {
        let mut worst = [0f64; 3];
        for case in 0..300 {
            let o: [f32; 3] = [0, 1, 2].map(|_| r.gen_range(-2.0..2.0));
            let d: [f32; 3] = [0, 1, 2].map(|_| r.gen_range(-1.0..1.0));
            let radius = r.gen_range(0.001..0.05);
            let t0 = r.gen_range(0.5..5.0f32);
            let t1 = t0 + r.gen_range(0.01..1.5f32);
            let (pts, offsets) = hex_multisamples(o, d, shape, radius, t0, t1, case);
            let (mean, cov) = moments(&pts);
            let (g_mean, g_var) = RayLift::new(o, d).segment(shape, t0, t1, radius);
            let dn2: f64 = d.iter().map(|&v| (v as f64).powi(2)).sum();
            let u: Vec<f64> = d.iter().map(|&v| v as f64 / dn2.sqrt()).collect();
            // The Gaussian's variance along the ray, from Mip-NeRF's closed forms in f64 (the
            // lift's diagonal covariance does not keep it); its total variance is the trace
            // of that diagonal, σ_t²‖d‖² + 2σ_r², the same as the full covariance's.
            let trace = |v: &[f64; 3]| v.iter().sum::<f64>();
            let g_along = frustum_t_var(shape, t0 as f64, t1 as f64) * dn2;
            let along: f64 = (0..3)
                .flat_map(|a| (0..3).map(move |b| (a, b)))
                .map(|(a, b)| cov[a][b] * u[a] * u[b])
                .sum();
            let total = trace(&[cov[0][0], cov[1][1], cov[2][2]]);
            let g_total = trace(&g_var.map(f64::from));
            let scale = t1 as f64 * dn2.sqrt();
            let errs = [
                (0..3)
                    .map(|c| (mean[c] - g_mean[c] as f64).abs())
                    .fold(0f64, f64::max)
                    / scale,
                (along - g_along).abs() / g_total,
                (total - g_total).abs() / g_total,
            ];
            for k in 0..3 {
                worst[k] = worst[k].max(errs[k]);
            }
            assert!(
                errs[0] < 2e-6,
                "{shape:?} case {case}: mean {mean:?} vs {g_mean:?}"
            );
            assert!(
                errs[1] < 2e-4,
                "{shape:?} case {case}: along {along} vs {g_along}"
            );
            assert!(
                errs[2] < 2e-4,
                "{shape:?} case {case}: total variance {total} vs {g_total}"
            );
            // Each multisample sits at offset ρ_j from the ray, ρ_j = r·t_j/√2 (cone).
            for (p, &rho) in pts.iter().zip(&offsets) {
                let rel: Vec<f64> = (0..3).map(|c| p[c] as f64 - o[c] as f64).collect();
                let t = (0..3).map(|c| rel[c] * d[c] as f64).sum::<f64>() / dn2;
                let perp2: f64 = (0..3).map(|c| (rel[c] - t * d[c] as f64).powi(2)).sum();
                let want = match shape {
                    RayShape::Cone => radius as f64 * t / 2f64.sqrt(),
                    RayShape::Cylinder => radius as f64 / 2f64.sqrt(),
                };
                assert!((perp2.sqrt() - want).abs() < 1e-4 * (1.0 + want) + 1e-6);
                assert!((rho as f64 - want).abs() < 1e-5 * (1.0 + want));
            }
        }
        eprintln!("{shape:?}: worst relative errors (mean, along, total) {worst:?}");
    }
}

/// The variance of t along a cone's frustum [t0, t1] (Mip-NeRF's closed form,
/// h²/3 − (4/15)·h⁴(12s² − h²)/(3s² + h²)² with s the midpoint and h the half-width), or
/// along a cylinder's (uniform: h²/3).
fn frustum_t_var(shape: RayShape, t0: f64, t1: f64) -> f64 {
    let (s, h) = (0.5 * (t0 + t1), 0.5 * (t1 - t0));
    match shape {
        RayShape::Cone => {
            h * h / 3.0
                - (4.0 / 15.0) * h.powi(4) * (12.0 * s * s - h * h) / (3.0 * s * s + h * h).powi(2)
        }
        RayShape::Cylinder => h * h / 3.0,
    }
}

#[test]
fn the_along_ray_variance_is_the_frustums() {
    // The variance of the multisamples' distances along a cone, against Mip-NeRF's closed
    // form σ_t² = h²/3 − (4/15)·h⁴(12s² − h²)/(3s² + h²)², in f64.
    for (t0, t1) in [(2.0f32, 2.6f32), (1.0, 3.0), (4.0, 4.05), (0.5, 5.0)] {
        let (pts, _) = hex_multisamples([0.0; 3], [0.0, 0.0, -1.0], RayShape::Cone, 0.0, t0, t1, 0);
        let ts: Vec<f64> = pts.iter().map(|p| -(p[2] as f64)).collect();
        let m = ts.iter().sum::<f64>() / 6.0;
        let var = ts.iter().map(|t| (t - m).powi(2)).sum::<f64>() / 6.0;
        let (s, h) = (0.5 * (t0 + t1) as f64, 0.5 * (t1 - t0) as f64);
        let want_mean = s + 2.0 * s * h * h / (3.0 * s * s + h * h);
        let want = frustum_t_var(RayShape::Cone, t0 as f64, t1 as f64);
        assert!(
            (m - want_mean).abs() < 1e-5 * s,
            "[{t0}, {t1}]: mean {m} vs {want_mean}"
        );
        assert!(
            (var - want).abs() < 1e-4 * want + 1e-9,
            "[{t0}, {t1}]: var {var} vs {want}"
        );
    }
}

/// The `zip` method file with `edit` applied, resolved for the `grid` preset.
fn resolve_edited(edit: impl Fn(&str) -> String) -> anyhow::Result<Method> {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/pipelines/methods/zip.toml"
    ))
    .unwrap();
    let cfg: MethodConfig = toml::from_str(&edit(&text))?;
    Method::resolve(
        &cfg,
        msnerf::config::check::Origin::File("zip-edited.toml"),
        &load_preset("grid").unwrap(),
    )
}

#[test]
fn the_grid_methods_resolve_and_refuse_what_does_not_apply() {
    let grid = load_preset("grid").unwrap();
    let zip = Method::load("zip", &grid).unwrap();
    let all = ZipParts {
        downweight: true,
        multisample: true,
        scale_feature: true,
    };
    assert_eq!(zip.position, PositionEncoding::Hash { zip: all });
    for &name in GRID_METHOD_NAMES {
        let m = Method::load(name, &grid).unwrap();
        let want = if name == "zip" {
            all
        } else {
            ZipParts::default()
        };
        assert_eq!(m.position, PositionEncoding::Hash { zip: want }, "{name}");
        assert!(m.build_networks(&grid.model, 0).is_ok(), "{name}");
    }
    assert_eq!(
        Method::load("grid_scale_pe", &grid)
            .unwrap()
            .scale_features(),
        8
    );
    // Each part alone resolves, except the scale feature without the downweighting.
    for (field, ok) in [
        ("zip_downweight", true),
        ("zip_multisample", true),
        ("zip_scale_feature", false),
    ] {
        let only = |t: &str| {
            t.lines()
                .filter(|l| !l.starts_with("zip_") || l.starts_with(field))
                .map(|l| format!("{l}\n"))
                .collect::<String>()
        };
        let r = resolve_edited(only);
        assert_eq!(r.is_ok(), ok, "{field} alone: {:?}", r.err());
        if !ok {
            let e = format!("{:#}", r.unwrap_err());
            assert!(
                e.contains("zip_downweight") && e.contains("zip-edited.toml"),
                "{e}"
            );
        }
    }
    for (edit, mention) in [
        (
            |t: &str| {
                t.replace(
                    "sampler = \"intervals\"",
                    "sampler = \"points\"\nmerge_coarse_samples = true",
                )
                .replace("resample_blur = true\n", "")
            },
            "sampler = \"intervals\"",
        ),
        (
            |t: &str| {
                t.replace(
                    "position_encoding = \"hash\"",
                    "position_encoding = \"hash\"\nposition_bands = 10",
                )
            },
            "position_bands",
        ),
        (
            |t: &str| {
                t.replace(
                    "position_encoding = \"hash\"",
                    "position_encoding = \"pe\"\nposition_bands = 10",
                )
            },
            "zip_",
        ),
    ] as [(fn(&str) -> String, &str); 3]
    {
        let e = format!("{:#}", resolve_edited(edit).unwrap_err());
        assert!(
            e.contains(mention) && e.contains("zip-edited.toml"),
            "want '{mention}': {e}"
        );
    }
    // A grid method on an MLP preset, and an MLP method on the grid preset, are refused
    // when the fields are built, naming the method and what it needs.
    let cpu = load_preset("cpu").unwrap();
    let e = format!(
        "{:#}",
        Method::load("zip", &cpu)
            .unwrap()
            .build_networks(&cpu.model, 0)
            .err()
            .unwrap()
    );
    assert!(
        e.contains("method 'zip'") && e.contains("kind = \"hashgrid\""),
        "{e}"
    );
    let e = format!(
        "{:#}",
        Method::load("scale_pe", &grid)
            .unwrap()
            .build_networks(&grid.model, 0)
            .err()
            .unwrap()
    );
    assert!(
        e.contains("method 'scale_pe'") && e.contains("grid_scale_pe"),
        "{e}"
    );
}
