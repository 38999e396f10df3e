//! The voxel-grid backbone, the second field behind the seam: its interpolation against the
//! closed form (trilinear interpolation reproduces every affine function), its gradients
//! against central finite differences of its forward, zero outside its cube, and a run of
//! the train binary on the embedded scene that learns the scene (validation PSNR above the
//! background-only PSNR at every scale), then renders through the same stages.

mod common;
use common::temp_dir;

use msnerf::config::{load_preset, Backbone, VoxelShape};
use msnerf::data::manifest::RayTable;
use msnerf::field::voxel::VoxelGrid;
use msnerf::field::{Field, SampleGeometry};
use msnerf::method::Method;
use msnerf::ray::batch::RayBatch;
use msnerf::ray::sampling::Samples;
use msnerf::stages::bench::synthetic_rays;

const SHAPE: VoxelShape = VoxelShape {
    resolution: 9,
    bound: 1.5,
};

/// Rays towards the origin from radius 4 with their coarse samples, for `method` (`nerf`
/// places points, `mipnerf` interval fenceposts).
fn geometry(method: &str, rays: usize, seed: u64) -> (RayBatch, Samples) {
    let m = Method::load(method, &load_preset("cpu").unwrap()).unwrap();
    let table: RayTable = synthetic_rays(rays, seed);
    let batch = RayBatch::slice(&table, 0..rays);
    let samples = m.coarse_samples(&batch, Some(seed));
    (batch, samples)
}

/// Each evaluation's position in f64: the point, or the interval's centre.
fn positions(batch: &RayBatch, samples: &Samples) -> Vec<[f64; 3]> {
    let evals = samples.evals_per_ray();
    let mut out = Vec::new();
    for r in 0..batch.len() {
        let t = samples.ray(r);
        for k in 0..evals {
            let tk = if evals == samples.per_ray {
                t[k] as f64
            } else {
                0.5 * (t[k] as f64 + t[k + 1] as f64)
            };
            let (o, d) = (batch.origins[r], batch.directions[r]);
            out.push([0, 1, 2].map(|c| o[c] as f64 + tk * d[c] as f64));
        }
    }
    out
}

/// The affine function channel `ch` is set to: a_ch · p + b_ch.
fn affine(ch: usize, p: [f64; 3]) -> f64 {
    let a = [
        [0.7, -0.2, 0.4],
        [-0.5, 0.3, 0.9],
        [0.1, 0.8, -0.6],
        [0.25, -0.75, 0.5],
    ];
    let b = [0.3, -0.1, 0.2, 0.05];
    (0..3).map(|c| a[ch][c] * p[c]).sum::<f64>() + b[ch]
}

fn vertex_position(v: usize) -> [f64; 3] {
    let n = SHAPE.resolution;
    let (x, y, z) = (v % n, (v / n) % n, v / (n * n));
    let h = 2.0 * SHAPE.bound as f64 / (n - 1) as f64;
    [x, y, z].map(|i| -(SHAPE.bound as f64) + h * i as f64)
}

#[test]
fn interpolation_reproduces_affine_functions_and_is_zero_outside() {
    let mut grid = VoxelGrid::new(&SHAPE, 3);
    let values: Vec<f32> = {
        let p = grid.params_mut();
        assert_eq!(p.len(), 1);
        let n = p[0].1.len() / 4;
        (0..n)
            .flat_map(|v| (0..4).map(move |ch| affine(ch, vertex_position(v)) as f32))
            .collect()
    };
    grid.params_mut()[0].1.write(&values);
    let (mut inside, mut outside) = (0, 0);
    for method in ["nerf", "mipnerf"] {
        let (batch, samples) = geometry(method, 40, 7);
        let (sigma, rgb) = grid.forward(SampleGeometry::new(&batch, &samples));
        for (i, p) in positions(&batch, &samples).iter().enumerate() {
            let got = [sigma[i], rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]];
            let within = p.iter().all(|v| v.abs() < SHAPE.bound as f64 - 1e-4);
            let beyond = p.iter().any(|v| v.abs() > SHAPE.bound as f64 + 1e-4);
            for (ch, &g) in got.iter().enumerate() {
                if within {
                    let want = affine(ch, *p);
                    assert!(
                        (g as f64 - want).abs() < 2e-5,
                        "{method}: channel {ch} at {p:?}: {g} vs {want}"
                    );
                } else if beyond {
                    assert_eq!(g, 0.0, "{method}: channel {ch} outside the cube at {p:?}");
                }
            }
            inside += usize::from(within);
            outside += usize::from(beyond);
        }
    }
    // Both cases were exercised (rays from radius 4 cross the cube's faces).
    assert!(
        inside > 500 && outside > 300,
        "{inside} inside, {outside} outside"
    );
}

#[test]
fn gradients_match_central_finite_differences() {
    for method in ["nerf", "mipnerf"] {
        let (batch, samples) = geometry(method, 12, 5);
        let at = SampleGeometry::new(&batch, &samples);
        let mut grid = VoxelGrid::new(&SHAPE, 11);
        let n = at.len();
        // L = Σ a_i σ_i + Σ b_ij c_ij with fixed coefficients: the upstream gradient is (a, b).
        let a: Vec<f32> = (0..n).map(|i| ((i * 7 % 13) as f32 - 6.0) / 6.0).collect();
        let b: Vec<f32> = (0..3 * n)
            .map(|i| ((i * 5 % 11) as f32 - 5.0) / 5.0)
            .collect();
        let loss = |g: &VoxelGrid| -> f64 {
            let (s, c) = g.forward(at);
            let ls: f64 = s.iter().zip(&a).map(|(&x, &y)| x as f64 * y as f64).sum();
            ls + c
                .iter()
                .zip(&b)
                .map(|(&x, &y)| x as f64 * y as f64)
                .sum::<f64>()
        };
        let len = grid.num_params();
        let mut acc = vec![vec![0f32; len]];
        grid.forward_backward(at, &mut |_, _| (a.clone(), b.clone()), &mut acc);
        let analytic = &acc[0];
        let base = grid.params_mut()[0].1.read();
        let touched: Vec<usize> = (0..len).filter(|&i| analytic[i] != 0.0).collect();
        assert!(
            touched.len() > 100,
            "{method}: {} parameters touched",
            touched.len()
        );
        // Every touched parameter and a spread of the others.
        let checked = touched.iter().copied().chain((0..len).step_by(97));
        let eps = 1e-2f32;
        let mut worst = 0f64;
        for i in checked {
            let mut at_value = |v: f32| {
                let mut p = base.clone();
                p[i] = v;
                grid.params_mut()[0].1.write(&p);
                loss(&grid)
            };
            let fd = (at_value(base[i] + eps) - at_value(base[i] - eps)) / (2.0 * eps as f64);
            let err = (fd - analytic[i] as f64).abs() / (1.0 + fd.abs());
            worst = worst.max(err);
            assert!(
                err < 1e-3,
                "{method}: parameter {i}: FD {fd} vs analytic {}",
                analytic[i]
            );
        }
        grid.params_mut()[0].1.write(&base);
        assert!(worst.is_finite());
    }
}

#[test]
fn a_voxel_preset_resolves_builds_and_refuses_the_mlp_fields() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/presets/voxel.toml"
    );
    let preset = load_preset(path).unwrap();
    let origin = msnerf::config::check::Origin::File(path);
    assert_eq!(
        preset.model.backbone(origin, "").unwrap(),
        Backbone::Voxel(VoxelShape {
            resolution: 48,
            bound: 1.5
        })
    );
    let m = Method::load("nerf", &preset).unwrap();
    let nets = m.build_networks(&preset.model, 0).unwrap();
    assert_eq!(nets.num_params(), 2 * 48 * 48 * 48 * 4);
    // A field of the other backbone, or a missing one, is an error naming it.
    let dir = temp_dir("voxel-preset");
    let text = std::fs::read_to_string(path).unwrap();
    common::assert_preset_edits_refused(
        &dir,
        vec![
            (
                text.replace("bound = 1.5", "bound = 1.5\nwidth = 64"),
                "model.width",
            ),
            (text.replace("bound = 1.5", ""), "model.bound"),
            (
                text.replace("resolution = 48", "resolution = 1"),
                "model.resolution",
            ),
            (
                text.replace("kind = \"voxel\"", "kind = \"mlp\""),
                "model.resolution",
            ),
            (text.replace("kind = \"voxel\"", "kind = \"hash\""), "kind"),
        ],
    );
}

#[test]
fn the_voxel_backbone_trains_on_the_embedded_scene_and_renders() {
    // 8 dB above the background-only PSNR at every scale, then a render from the
    // checkpoint, which rebuilds the grid (the backbone is recorded).
    common::assert_backbone_trains_and_renders("voxel", "nerf", 8.0);
}
