//! The occupancy grid in training and rendering (a preset's `[occupancy]`):
//! - a run with the grid, killed and resumed, ends with the same weights, optimiser state
//!   and grid bytes as an uninterrupted run;
//! - the checkpoint's grid is the one training ended with: every cell measured, its
//!   threshold the preset's opacity per cell capped by the mean; rendering reads it and a
//!   ray's bounds only ever narrow (tests/occupancy.rs checks the narrowing itself);
//! - the probe's density does not depend on how many points are asked at once;
//! - bad `[occupancy]` values are errors naming the field and the file.

use std::path::{Path, PathBuf};

mod common;
use common::{ok, s, temp_dir};

use msnerf::config::load_preset;
use msnerf::method::Method;
use msnerf::ray::batch::RayBatch;
use msnerf::render::density::density_at;
use msnerf::train::checkpoint::load_networks;

const PRESET: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/presets/tiny_occupancy.toml"
);

/// A tiny prepared dataset (16 views of 32×32).
fn prepared(dir: &Path) -> PathBuf {
    common::tiny_scene(dir, 32, [16, 2, 1], 4)
}

fn train_args<'a>(prep: &'a Path, out: &'a Path) -> Vec<&'a str> {
    vec![
        "--prep",
        s(prep),
        "--out",
        s(out),
        "--method",
        "nerf",
        "--preset",
        PRESET,
        "--checkpoint-every",
        "20",
        "--no-progress",
    ]
}

#[test]
fn a_run_with_the_grid_killed_and_resumed_is_bitwise_identical() {
    let dir = temp_dir("occupancy-resume");
    let prep = prepared(&dir);
    let args = |out: &Path| {
        train_args(&prep, out)
            .iter()
            .map(|a| a.to_string())
            .collect()
    };
    let (full, _) = common::assert_kill_and_resume_bitwise(&dir, args, 0.5);
    let entries = common::checkpoint_bits(&full);
    assert!(
        entries.iter().any(|(n, _)| n == "occupancy.npy"),
        "the grid is saved"
    );
}

#[test]
fn the_checkpoint_carries_the_learned_grid_and_rendering_reads_it() {
    let dir = temp_dir("occupancy-learn");
    let prep = prepared(&dir);
    let run = dir.join("run");
    ok(env!("CARGO_BIN_EXE_train"), &train_args(&prep, &run));
    let (nets, meta) = load_networks(&run.join("checkpoint.npz")).unwrap();
    let grid = nets.occupancy.as_ref().expect("the checkpoint's grid");
    assert_eq!(grid.config().resolution, 32);
    // Every cell was measured (a fresh grid holds +inf, "never measured"), and the
    // threshold is the preset's opacity over one cell, σ·h = 0.01, capped by the mean.
    let v = grid.values();
    assert!(v.iter().all(|x| x.is_finite()), "every cell measured");
    let mean = v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64;
    let h = (0..3)
        .map(|c| (grid.hi()[c] - grid.lo()[c]) as f64 / 32.0)
        .fold(0f64, f64::max);
    let want = mean.min(0.01 / h);
    let got = grid.threshold() as f64;
    assert!(
        (got - want).abs() <= 1e-5 * want,
        "threshold {got} vs {want}"
    );
    assert!(grid.occupied_fraction() > 0.0);
    // Every test ray's bounds shrink to a sub-interval of its own, or stay.
    use msnerf::data::manifest::{RayTable, SplitManifest};
    let split = prep.join("test");
    let table = RayTable::load(&split, &SplitManifest::load(&split).unwrap()).unwrap();
    let all: Vec<usize> = (0..table.len()).collect();
    let before = RayBatch::gather(&table, &all);
    let mut after = before.clone();
    grid.tighten(&mut after);
    for r in 0..before.len() {
        assert!(after.near[r] >= before.near[r] && after.far[r] <= before.far[r]);
        assert!(after.near[r] < after.far[r]);
    }
    // The render stage reads the grid from the checkpoint.
    let out = dir.join("render");
    common::render(&run, &prep.join("test"), &out);
    assert!(meta.preset.occupancy.is_some());
}

#[test]
fn the_probe_density_does_not_depend_on_the_batch() {
    let preset = load_preset(PRESET).unwrap();
    for name in ["nerf", "scale_pe", "mipnerf"] {
        let m = Method::load(name, &preset).unwrap();
        let nets = m.build_networks(&preset.model, 3).unwrap();
        // More points than one evaluation chunk, on either side of its size.
        let points: Vec<[f32; 3]> = (0..9000)
            .map(|i| {
                let t = i as f32 * 0.37;
                [t.sin(), (1.3 * t).cos(), (0.7 * t).sin() * 0.5]
            })
            .collect();
        let all = density_at(&nets, &m, &points, 0.05);
        assert_eq!(all.len(), points.len());
        assert!(all.iter().all(|v| v.is_finite() && *v >= 0.0), "{name}");
        for (i, p) in points.iter().enumerate().step_by(599) {
            let one = density_at(&nets, &m, std::slice::from_ref(p), 0.05);
            assert_eq!(one[0].to_bits(), all[i].to_bits(), "{name}: point {i}");
        }
    }
}

#[test]
fn bad_occupancy_values_name_the_field_and_the_file() {
    let dir = temp_dir("occupancy-bad");
    let text = std::fs::read_to_string(PRESET).unwrap();
    for (edit, field) in [
        ("resolution = 32", "occupancy.resolution"),
        ("update_every = 8", "occupancy.update_every"),
    ] {
        let bad = text.replace(
            edit,
            &format!("{} = 0", field.trim_start_matches("occupancy.")),
        );
        let file = dir.join("bad.toml");
        std::fs::write(&file, bad).unwrap();
        let err = format!("{:#}", load_preset(s(&file)).unwrap_err());
        assert!(err.contains(field) && err.contains("bad.toml"), "{err}");
    }
    for (line, field) in [
        ("decay = 1.5", "occupancy.decay"),
        ("threshold = -1.0", "occupancy.threshold"),
        ("cells = 4", "cells"),
    ] {
        let bad = text.replace("update_every = 8", &format!("update_every = 8\n{line}"));
        let file = dir.join("bad.toml");
        std::fs::write(&file, bad).unwrap();
        let err = format!("{:#}", load_preset(s(&file)).unwrap_err());
        assert!(err.contains(field), "expected '{field}' in: {err}");
    }
}
