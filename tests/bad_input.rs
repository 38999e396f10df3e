//! Bad input downstream of prep: each case exits non-zero with one message naming the
//! file (or the name) and what is wrong, without a panic and without partial output.
//! (Dataset-level bad inputs are covered in tests/blender.rs.)

// Test code: reference values are printed to full precision, parallel arrays share one
// index, and table-driven cases are tuples.
#![allow(
    clippy::excessive_precision,
    clippy::needless_range_loop,
    clippy::type_complexity
)]

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::{ok, s, temp_dir};

/// Runs a stage expected to fail; returns its stderr after checking exit code and panics.
fn fails(bin: &str, args: &[&str], must_mention: &[&str]) -> String {
    let out = Command::new(bin).args(args).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "{bin} {args:?} should fail");
    assert!(!err.contains("panicked"), "{bin} panicked: {err}");
    for m in must_mention {
        assert!(err.contains(m), "error should mention {m:?}: {err}");
    }
    err
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            copy_dir(&p, &to.join(e.file_name()));
        } else {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}

/// A tiny prepared dataset and a trained tiny checkpoint, shared by the cases below.
fn fixture(dir: &Path) -> (PathBuf, PathBuf) {
    let (data, prep, run) = (dir.join("data"), dir.join("prep"), dir.join("run"));
    ok(
        env!("CARGO_BIN_EXE_synth"),
        &[
            "--scene",
            "checkers",
            "--out",
            s(&data),
            "--width",
            "16",
            "--height",
            "16",
            "--n-train",
            "4",
            "--n-val",
            "1",
            "--n-test",
            "1",
            "--spp",
            "1",
        ],
    );
    ok(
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
    ok(
        env!("CARGO_BIN_EXE_train"),
        &[
            "--prep",
            s(&prep),
            "--out",
            s(&run),
            "--method",
            "nerf",
            "--preset",
            "tiny",
            "--iterations",
            "5",
            "--no-progress",
        ],
    );
    (prep, run.join("checkpoint.npz"))
}

#[test]
fn bad_arrays_manifests_checkpoints_and_names_are_clear_errors() {
    let dir = temp_dir("bad-input");
    let (prep, ckpt) = fixture(&dir);
    let train = env!("CARGO_BIN_EXE_train");
    let render = env!("CARGO_BIN_EXE_render");

    // A table of the wrong dtype, the wrong shape, and a truncated one.
    let cases: [(&str, Box<dyn Fn(&Path)>, &str); 3] = [
        (
            "dtype",
            Box::new(|p: &Path| {
                let a = ndarray::Array2::<f64>::zeros((4, 3));
                ndarray_npy::write_npy(p, &a).unwrap();
            }),
            "origins",
        ),
        (
            "shape",
            Box::new(|p: &Path| {
                let a = ndarray::Array2::<f32>::zeros((4, 2));
                ndarray_npy::write_npy(p, &a).unwrap();
            }),
            "origins",
        ),
        (
            "truncated",
            Box::new(|p: &Path| {
                let bytes = std::fs::read(p).unwrap();
                std::fs::write(p, &bytes[..bytes.len() / 2]).unwrap();
            }),
            "truncated",
        ),
    ];
    for (name, corrupt, mention) in cases.iter() {
        let bad = dir.join(format!("prep-{name}"));
        copy_dir(&prep, &bad);
        corrupt(&bad.join("train").join("origins.npy"));
        let out = dir.join(format!("out-{name}"));
        fails(
            train,
            &[
                "--prep",
                s(&bad),
                "--out",
                s(&out),
                "--method",
                "nerf",
                "--preset",
                "tiny",
                "--no-progress",
            ],
            &["origins.npy", mention],
        );
        assert!(!out.join("checkpoint.npz").exists(), "{name}: no output");
    }

    // A manifest that disagrees with its arrays.
    let bad = dir.join("prep-manifest");
    copy_dir(&prep, &bad);
    let mpath = bad.join("test").join("manifest.json");
    let text =
        std::fs::read_to_string(&mpath)
            .unwrap()
            .replacen("\"num_rays\": ", "\"num_rays\": 1", 1);
    std::fs::write(&mpath, text).unwrap();
    fails(
        render,
        &[
            "--checkpoint",
            s(&ckpt),
            "--split",
            s(&bad.join("test")),
            "--out",
            s(&dir.join("r1")),
            "--no-progress",
        ],
        &["manifest.json"],
    );

    // A truncated checkpoint.
    let trunc = dir.join("truncated.npz");
    let bytes = std::fs::read(&ckpt).unwrap();
    std::fs::write(&trunc, &bytes[..bytes.len() / 3]).unwrap();
    fails(
        render,
        &[
            "--checkpoint",
            s(&trunc),
            "--split",
            s(&prep.join("test")),
            "--out",
            s(&dir.join("r2")),
            "--no-progress",
        ],
        &["truncated.npz"],
    );
    assert!(!dir.join("r2").join("render_summary.json").exists());

    // A checkpoint of another method (resumed as scale_pe) and another preset.
    let run = ckpt.parent().unwrap();
    fails(
        train,
        &[
            "--prep",
            s(&prep),
            "--out",
            s(run),
            "--method",
            "scale_pe",
            "--preset",
            "tiny",
            "--resume",
            "--no-progress",
        ],
        &["'nerf'", "'scale_pe'", "checkpoint.npz"],
    );
    fails(
        train,
        &[
            "--prep",
            s(&prep),
            "--out",
            s(run),
            "--method",
            "nerf",
            "--preset",
            "cpu",
            "--resume",
            "--no-progress",
        ],
        &["'tiny'", "'cpu'"],
    );

    // Unknown names list the valid ones.
    fails(
        train,
        &[
            "--prep",
            s(&prep),
            "--out",
            s(&dir.join("x")),
            "--method",
            "nerff",
            "--no-progress",
        ],
        &["nerff", "scale_pe", "mipnerf"],
    );
    fails(
        train,
        &[
            "--prep",
            s(&prep),
            "--out",
            s(&dir.join("x")),
            "--preset",
            "huge",
            "--no-progress",
        ],
        &["huge", "tiny", "paper"],
    );
    fails(
        env!("CARGO_BIN_EXE_synth"),
        &["--scene", "lgeo", "--out", s(&dir.join("x"))],
        &["lgeo", "checkers", "lego"],
    );
}
