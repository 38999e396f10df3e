//! End to end through the stage binaries: synth → prep → train → render → score, on a
//! tiny version of the embedded scene with the `tiny` preset. Checks that every stage
//! writes what the next one reads, and that training learns: validation PSNR rises by at
//! least 5 dB over the first iterations.

use std::path::Path;

mod common;
use common::{ok as run, s, temp_dir};

/// Validation PSNR per scale of each validation row of a training log.
fn val_rows(log: &Path) -> Vec<(usize, Vec<f64>)> {
    let log = msnerf::io::train_log::TrainLog::read(log).unwrap();
    log.validations()
        .map(|(row, v)| (row.iteration, v.to_vec()))
        .collect()
}

#[test]
fn all_stages_run_and_training_learns() {
    let dir = temp_dir("pipeline");
    let (data, prep, run_dir) = (dir.join("data"), dir.join("prep"), dir.join("nerf"));
    run(
        env!("CARGO_BIN_EXE_synth"),
        &[
            "--scene",
            "checkers",
            "--out",
            s(&data),
            "--width",
            "32",
            "--height",
            "32",
            "--n-train",
            "16",
            "--n-val",
            "2",
            "--n-test",
            "2",
            "--spp",
            "4",
        ],
    );
    assert!(data.join("transforms_train.json").is_file());
    run(
        env!("CARGO_BIN_EXE_prep"),
        &[
            "--data",
            s(&data),
            "--out",
            s(&prep),
            "--scene",
            "checkers",
            "--no-progress",
        ],
    );
    for split in ["train", "val", "test"] {
        assert!(
            prep.join(split).join("manifest.json").is_file(),
            "{split} manifest"
        );
    }
    run(
        env!("CARGO_BIN_EXE_train"),
        &[
            "--prep",
            s(&prep),
            "--out",
            s(&run_dir),
            "--method",
            "nerf",
            "--preset",
            "tiny",
            "--no-progress",
        ],
    );
    let rows = val_rows(&run_dir.join("train_log.csv"));
    assert!(rows.len() >= 3, "validation rows: {rows:?}");
    let mean = |v: &Vec<f64>| v.iter().sum::<f64>() / v.len() as f64;
    let (first, last) = (&rows[0], rows.last().unwrap());
    assert_eq!(first.0, 0, "the first validation is the untrained network");
    assert!(
        mean(&last.1) >= mean(&first.1) + 5.0,
        "validation PSNR rose only from {:.2} to {:.2} dB",
        mean(&first.1),
        mean(&last.1)
    );
    assert!(
        run_dir.join("checkpoint.npz").is_file() && run_dir.join("train_summary.json").is_file()
    );

    let render_dir = run_dir.join("render");
    common::render(&run_dir, &prep.join("test"), &render_dir);
    for level in 0..4 {
        assert!(
            render_dir.join(format!("r_0_d{level}.exr")).is_file(),
            "level {level} EXR"
        );
        assert!(
            render_dir.join(format!("r_1_d{level}.png")).is_file(),
            "level {level} PNG"
        );
    }
    let out = run(
        env!("CARGO_BIN_EXE_score"),
        &[
            "--prep",
            s(&prep.join("test")),
            "--render",
            s(&render_dir),
            "--out",
            s(&run_dir),
            "--method",
            "nerf",
        ],
    );
    assert!(out.contains("| nerf |"), "score prints the table:\n{out}");
    let scores: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("scores.json")).unwrap())
            .unwrap();
    let psnr0 = scores["levels"][0]["psnr"].as_f64().unwrap();
    assert!(
        psnr0.is_finite() && psnr0 > 12.0,
        "full-resolution test PSNR {psnr0}"
    );
    // No temporary files left behind by any stage.
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            assert!(
                !p.to_string_lossy().ends_with(".tmp"),
                "left behind: {}",
                p.display()
            );
            if p.is_dir() {
                stack.push(p);
            }
        }
    }
}

/// The forward-facing path through every stage: synth writes an LLFF capture, prep maps
/// it to NDC, and each method (scale_pe on points, mipnerf on NDC cylinders) trains,
/// renders and scores it. Training must learn there too.
#[test]
fn forward_facing_scene_runs_every_stage_in_ndc() {
    let dir = temp_dir("pipeline-llff");
    let (data, prep) = (dir.join("data"), dir.join("prep"));
    run(
        env!("CARGO_BIN_EXE_synth"),
        &[
            "--scene",
            "alcove",
            "--out",
            s(&data),
            "--width",
            "128",
            "--height",
            "96",
            "--spp",
            "1",
        ],
    );
    assert!(data.join("poses_bounds.npy").is_file() && data.join("images_4").is_dir());
    run(
        env!("CARGO_BIN_EXE_prep"),
        &[
            "--data",
            s(&data),
            "--out",
            s(&prep),
            "--scene",
            "alcove",
            "--no-progress",
        ],
    );
    for method in ["scale_pe", "mipnerf"] {
        let run_dir = dir.join(method);
        run(
            env!("CARGO_BIN_EXE_train"),
            &[
                "--prep",
                s(&prep),
                "--out",
                s(&run_dir),
                "--method",
                method,
                "--preset",
                "tiny",
                "--no-progress",
            ],
        );
        let rows = val_rows(&run_dir.join("train_log.csv"));
        let mean = |v: &Vec<f64>| v.iter().sum::<f64>() / v.len() as f64;
        let (first, last) = (mean(&rows[0].1), mean(&rows.last().unwrap().1));
        assert!(
            last >= first + 3.0,
            "{method}: validation PSNR rose only from {first:.2} to {last:.2} dB"
        );
        let render_dir = run_dir.join("render");
        common::render(&run_dir, &prep.join("test"), &render_dir);
        // Test views are every 8th capture: 000, 008, 016.
        for name in ["000", "008", "016"] {
            assert!(
                render_dir.join(format!("{name}_d3.exr")).is_file(),
                "{method}: {name} level 3 EXR"
            );
        }
        run(
            env!("CARGO_BIN_EXE_score"),
            &[
                "--prep",
                s(&prep.join("test")),
                "--render",
                s(&render_dir),
                "--out",
                s(&run_dir),
                "--method",
                method,
            ],
        );
        let scores: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run_dir.join("scores.json")).unwrap())
                .unwrap();
        for level in 0..4 {
            let p = scores["levels"][level]["psnr"].as_f64().unwrap();
            assert!(
                p.is_finite() && p > 12.0,
                "{method}: level {level} test PSNR {p}"
            );
        }
    }
}
