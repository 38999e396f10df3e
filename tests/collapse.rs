//! Guard `collapse` and the safeguards against it: a run that renders only the background
//! is detected and stopped with a message that names the cause and the remedy (made on
//! purpose here), the background-only PSNR matches its closed form, and the safeguards
//! (learning-rate warm-up, centre crop, gradient clipping) do what their references do.

use msnerf::data::manifest::SplitManifest;
use msnerf::train::collapse::{CollapseGuard, COLLAPSE_MARGIN_DB, COLLAPSE_PATIENCE};
use msnerf::train::optim::warmup_multiplier;
use msnerf::train::trainer::clip_global_norm;
use msnerf::train::validation::Validation;

mod common;
use common::{ok, s, temp_dir};

fn validation(psnr: &[f64], max_opacity: f64) -> Validation {
    Validation {
        psnr: psnr.to_vec(),
        max_opacity,
    }
}

#[test]
fn the_guard_fires_after_its_patience_and_not_during_the_warm_up() {
    let bg = vec![13.3, 13.4, 14.3, 14.7];
    let at_bg = validation(&[13.3 + 0.5 * COLLAPSE_MARGIN_DB, 13.4, 14.25, 14.7], 0.5);
    let learning = validation(&[18.0, 19.0, 20.0, 21.0], 0.9);
    let mut g = CollapseGuard::new(bg.clone(), 500);
    // Warm-up: never judged, however collapsed.
    for it in [250, 500] {
        assert_eq!(g.observe(it, &at_bg), None);
    }
    // After it: COLLAPSE_PATIENCE collapsed validations in a row.
    assert_eq!(COLLAPSE_PATIENCE, 2);
    assert_eq!(g.observe(750, &at_bg), None);
    let c = g.observe(1000, &at_bg).expect("collapse");
    assert_eq!((c.iteration, c.background_psnr.clone()), (1000, bg.clone()));
    let msg = c.to_string();
    for part in [
        "training collapsed",
        "background-only PSNR",
        "lr_init",
        "--allow-collapse",
    ] {
        assert!(msg.contains(part), "{part:?} missing from: {msg}");
    }
    // One scale off the background is learning: the streak restarts.
    let mut g = CollapseGuard::new(bg.clone(), 0);
    assert_eq!(g.observe(250, &at_bg), None);
    let one_scale = validation(&[13.3, 13.4, 14.3 + 3.0 * COLLAPSE_MARGIN_DB, 14.7], 0.5);
    assert_eq!(g.observe(500, &one_scale), None);
    assert_eq!(g.observe(750, &at_bg), None);
    assert!(g.observe(1000, &learning).is_none());
    // No opacity anywhere is a collapse whatever the PSNR (a dark scene, a black target).
    let g = CollapseGuard::new(bg, 0);
    assert!(g.is_collapsed(&validation(&[30.0, 30.0, 30.0, 30.0], 1e-4)));
    assert!(!g.is_collapsed(&learning));
}

#[test]
fn warm_up_multiplier_is_mipnerfs_sine_ramp() {
    for &(steps, mult) in &[(2500usize, 0.01f32), (100, 0.1)] {
        for it in [0, 1, steps / 3, steps / 2, steps - 1, steps, 10 * steps] {
            let frac = (it as f64 / steps as f64).min(1.0);
            let want =
                mult as f64 + (1.0 - mult as f64) * (std::f64::consts::FRAC_PI_2 * frac).sin();
            let got = warmup_multiplier(it, steps, mult) as f64;
            assert!(
                (got - want).abs() <= 1e-6,
                "step {it}/{steps}: {got} vs {want}"
            );
        }
        assert_eq!(warmup_multiplier(0, steps, mult), mult);
    }
    // Off: exactly 1, so the schedule without a warm-up is bit for bit the old one.
    assert_eq!(warmup_multiplier(0, 0, 0.01), 1.0);
    assert_eq!(warmup_multiplier(7, 0, 0.01), 1.0);
}

#[test]
fn gradient_clipping_scales_to_the_global_norm() {
    let grads = vec![vec![vec![3.0f32, 0.0]], vec![vec![0.0, 4.0], vec![0.0]]];
    let mut g = grads.clone();
    clip_global_norm(&mut g, 10.0); // norm 5: below the bound, untouched
    assert_eq!(g, grads);
    clip_global_norm(&mut g, 0.0); // off
    assert_eq!(g, grads);
    clip_global_norm(&mut g, 1.0);
    let norm: f64 = g
        .iter()
        .flatten()
        .flatten()
        .map(|&v| (v as f64).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!((norm - 1.0).abs() < 1e-6, "clipped norm {norm}");
    assert!((g[0][0][0] - 0.6).abs() < 1e-6 && (g[1][0][1] - 0.8).abs() < 1e-6);
}

/// A tiny prepared scene: 16×16 views of the embedded scene.
fn prepared(dir: &std::path::Path) -> std::path::PathBuf {
    common::tiny_scene(dir, 16, [4, 1, 1], 1)
}

#[test]
fn centre_crop_rays_are_the_central_pixels_of_every_block() {
    let dir = temp_dir("crop");
    let prep = prepared(&dir);
    let split = prep.join("train");
    let m = SplitManifest::load(&split).unwrap();
    let rays = m.centre_rays(0.5);
    let mut expect = Vec::new();
    for e in &m.images {
        let (w, h) = (e.width as usize, e.height as usize);
        // nerf-pytorch: rows and columns [H/2 − dH, H/2 + dH), dH = ⌊H/2 · frac⌋.
        let (dw, dh) = (w / 4, h / 4);
        for i in 0..e.ray_count {
            let (x, y) = (i % w, i / w);
            let inside = if dw == 0 || dh == 0 {
                true
            } else {
                (w / 2 - dw..w / 2 + dw).contains(&x) && (h / 2 - dh..h / 2 + dh).contains(&y)
            };
            if inside {
                expect.push((e.ray_offset + i) as u32);
            }
        }
    }
    assert_eq!(rays, expect);
    // 16×16 at full resolution: the central 8×8.
    assert_eq!(
        rays.iter()
            .filter(|&&r| (r as usize) < m.images[0].ray_count)
            .count(),
        64
    );
}

#[test]
fn a_collapse_made_on_purpose_is_stopped_with_the_message() {
    let dir = temp_dir("collapse");
    let prep = prepared(&dir);
    let run = dir.join("run");
    // ReLU(raw − 100) is 0 for any raw output the network starts with, and its gradient
    // is 0: no density anywhere, ever — the render is the background.
    let args = [
        "--prep",
        s(&prep),
        "--out",
        s(&run),
        "--method",
        "nerf",
        "--preset",
        "tiny",
    ];
    let bias = ["--density-bias-offset=-100", "--no-progress"];
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_train"))
        .args([&args[..], &bias[..]].concat())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "a collapsed run must exit non-zero:\n{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    for part in [
        "training collapsed",
        "background-only PSNR",
        "--allow-collapse",
    ] {
        assert!(err.contains(part), "{part:?} missing from:\n{err}");
    }
    let log = msnerf::io::train_log::TrainLog::read(&run.join("train_log.csv")).unwrap();
    assert!(log.rows[0]
        .note
        .starts_with("untrained; background-only PSNR"));
    assert_eq!(log.rows.last().unwrap().note, "stopped: collapsed");
    assert!(
        !run.join("train_summary.json").exists(),
        "a collapsed run is not complete"
    );

    // Told to go on, it finishes, says so, and records it.
    let go_on = [
        "--density-bias-offset=-100",
        "--no-progress",
        "--allow-collapse",
    ];
    let text = ok(
        env!("CARGO_BIN_EXE_train"),
        &[&args[..], &go_on[..]].concat(),
    );
    assert!(text.contains("collapsed"), "{text}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("train_summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["collapsed"], true);
    // The background-only PSNR is what the collapsed run scored at every scale.
    let bg: Vec<f64> = summary["background_psnr"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let val: Vec<f64> = summary["val_psnr"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    for (v, b) in val.iter().zip(&bg) {
        assert!(
            (v - b).abs() < 1e-9,
            "collapsed validation {val:?} vs background-only {bg:?}"
        );
    }

    // Rendered and scored, the collapsed run is exactly the background-only reference row
    // of compare.md, computed without rendering.
    let (test, render) = (prep.join("test"), run.join("render"));
    common::render(&run, &test, &render);
    let rendered = msnerf::stages::score::score_split(&test, &render, None, None).unwrap();
    let reference = msnerf::stages::score::score_background(&test).unwrap();
    assert_eq!(rendered.levels.len(), reference.levels.len());
    for (a, b) in rendered.levels.iter().zip(&reference.levels) {
        assert!(
            (a.psnr - b.psnr).abs() < 1e-4,
            "level {}: {} vs {}",
            a.level,
            a.psnr,
            b.psnr
        );
    }
}
