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
use msnerf::ray::volume::Spacing;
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
    // The render stage reads the grid from the checkpoint, and its summary reports what
    // the grid did to these rays: recomputed here from the grid alone, with nerf's evenly
    // spaced coarse points placed in f64.
    let out = dir.join("render");
    common::render(&run, &prep.join("test"), &out);
    assert!(meta.preset.occupancy.is_some());
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("render_summary.json")).unwrap())
            .unwrap();
    let n = meta.method.samples.n_coarse;
    let occupied = |b: &RayBatch| -> f64 {
        let mut count = 0usize;
        for r in 0..b.len() {
            let (near, far) = (b.near[r] as f64, b.far[r] as f64);
            for k in 0..n {
                let t = near + (far - near) * k as f64 / (n - 1) as f64;
                let p = [0, 1, 2]
                    .map(|c| (b.origins[r][c] as f64 + t * b.directions[r][c] as f64) as f32);
                count += usize::from(grid.is_occupied_at(p));
            }
        }
        count as f64 / b.len() as f64
    };
    let kept = (0..before.len())
        .map(|r| ((after.far[r] - after.near[r]) / (before.far[r] - before.near[r])) as f64)
        .sum::<f64>()
        / before.len() as f64;
    let (untightened, tightened) = (occupied(&before), occupied(&after));
    let reported = &summary["coarse_samples_occupied"];
    assert_eq!(reported["n_coarse"].as_u64(), Some(n as u64));
    for (name, got, want) in [
        ("kept_span", summary["kept_span"].as_f64().unwrap(), kept),
        (
            "untightened",
            reported["untightened"].as_f64().unwrap(),
            untightened,
        ),
        (
            "tightened",
            reported["tightened"].as_f64().unwrap(),
            tightened,
        ),
    ] {
        assert!(
            (got - want).abs() <= 2e-3 * (1.0 + want),
            "{name}: summary {got} vs {want} recomputed"
        );
    }
    assert!(
        tightened >= untightened && tightened <= n as f64,
        "narrowed rays keep their samples in occupied cells: {tightened} vs {untightened}"
    );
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
    let mut edits = Vec::new();
    for (edit, field) in [
        ("resolution = 32", "occupancy.resolution"),
        ("update_every = 8", "occupancy.update_every"),
    ] {
        let value = format!("{} = 0", field.trim_start_matches("occupancy."));
        edits.push((text.replace(edit, &value), field));
    }
    for (line, field) in [
        ("decay = 1.5", "occupancy.decay"),
        ("threshold = -1.0", "occupancy.threshold"),
        ("cells = 4", "cells"),
    ] {
        let bad = text.replace("update_every = 8", &format!("update_every = 8\n{line}"));
        edits.push((bad, field));
    }
    common::assert_preset_edits_refused(&dir, edits);
}

#[test]
fn the_render_summary_counts_coarse_samples_in_occupied_cells_before_and_after_narrowing() {
    use msnerf::data::manifest::RayTable;
    use msnerf::ray::occupancy::{OccupancyConfig, OccupancyGrid};
    use msnerf::stages::render::grid_effect;
    // An 8³ grid over [-1, 1]³ (cells of 0.25) whose occupied cells are the slab of
    // z-index 4, z ∈ [0, 0.25). Rays straight down from z = 2 over t ∈ [0.5, 3.5] meet it
    // for t ∈ (1.75, 2]; rays beside the box meet nothing and keep their bounds.
    let cfg = OccupancyConfig {
        resolution: 8,
        ..OccupancyConfig::default()
    };
    let mut grid = OccupancyGrid::new(cfg, [-1.0; 3], [1.0; 3]).unwrap();
    let ids: Vec<u32> = (0..512).collect();
    let values: Vec<f32> = (0..512)
        .map(|i| if i / 64 == 4 { 1.0 } else { 0.0 })
        .collect();
    grid.apply_update(&ids, &values);
    let mut table = RayTable::default();
    let (hits, misses) = (40, 10);
    for r in 0..hits + misses {
        let x = if r < hits {
            -0.9 + 1.8 * r as f32 / hits as f32
        } else {
            1.5
        };
        table.origins.push([x, 0.3, 2.0]);
        table.directions.push([0.0, 0.0, -1.0]);
        table.near.push(0.5);
        table.far.push(3.5);
        table.footprint.push([0.0, 0.01]);
        table.radius.push(0.005);
        table.level.push(0);
    }
    let in_slab = |t: f64| {
        let z = 2.0 - t;
        ((z + 1.0) / 0.25).floor() == 4.0
    };
    let preset = load_preset(PRESET).unwrap();
    for name in ["nerf", "mipnerf"] {
        let m = Method::load(name, &preset).unwrap();
        let n = m.samples.n_coarse;
        // The evaluation depths of the render's evenly spaced placement over [a, b].
        let depths = |a: f64, b: f64| -> Vec<f64> {
            match m.spacing() {
                Spacing::Points => (0..n)
                    .map(|k| a + (b - a) * k as f64 / (n - 1) as f64)
                    .collect(),
                Spacing::Intervals => (0..n)
                    .map(|k| a + (b - a) * (k as f64 + 0.5) / n as f64)
                    .collect(),
            }
        };
        let count = |a: f64, b: f64| depths(a, b).into_iter().filter(|&t| in_slab(t)).count();
        let e = grid_effect(&grid, &m, &table);
        let want_kept = hits as f64 * (0.25 / 3.0) + misses as f64;
        assert!(
            (e.kept_span - want_kept).abs() < 1e-3,
            "{name}: kept {}",
            e.kept_span
        );
        let want_before = (hits * count(0.5, 3.5)) as f64;
        assert_eq!(
            e.occupied_untightened, want_before,
            "{name}: before narrowing"
        );
        let want_after = (hits * count(1.75, 2.0)) as f64;
        // Nerf's first point sits on the slab's upper face, z = 0.25, whose cell the f32
        // span may put on either side: one sample a ray of slack for points.
        let slack = if m.spacing() == Spacing::Points {
            hits as f64
        } else {
            0.0
        };
        assert!(
            (e.occupied_tightened - want_after).abs() <= slack,
            "{name}: after narrowing {} vs {want_after}",
            e.occupied_tightened
        );
        assert!(
            e.occupied_tightened > 3.0 * e.occupied_untightened,
            "{name}: {e:?}"
        );
    }
}
