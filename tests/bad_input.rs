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

mod common;
use common::{copy_dir, fails, s, temp_dir, tiny_scene, train_tiny, train_tiny_fails};

/// A tiny prepared dataset and a trained tiny checkpoint, shared by the cases below.
fn fixture(dir: &Path) -> (PathBuf, PathBuf) {
    let prep = tiny_scene(dir, 16, [4, 1, 1], 1);
    let run = dir.join("run");
    train_tiny(&prep, &run, "nerf", 5, &[]);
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

/// Rewrites the (N, k) float32 table `name` of `split` with `edit` applied.
fn edit_f32(split: &Path, name: &str, edit: impl Fn(&mut ndarray::Array2<f32>)) {
    let path = split.join(format!("{name}.npy"));
    let mut a = match ndarray_npy::read_npy::<_, ndarray::Array2<f32>>(&path) {
        Ok(a) => a,
        // (N,) tables: read as a column.
        Err(_) => {
            let v: ndarray::Array1<f32> = ndarray_npy::read_npy(&path).unwrap();
            v.insert_axis(ndarray::Axis(1))
        }
    };
    let one_column = a.ncols() == 1;
    edit(&mut a);
    if one_column {
        ndarray_npy::write_npy(&path, &a.column(0).to_owned()).unwrap();
    } else {
        ndarray_npy::write_npy(&path, &a).unwrap();
    }
}

#[test]
fn a_ray_table_with_bad_values_is_refused_naming_the_array_row_and_value() {
    let dir = temp_dir("bad-values");
    let (prep, _) = fixture(&dir);
    // (case, table, edit, what the message names). Each plants its bad value at a known
    // row, the first bad row (a second one later must not be the one reported).
    type Edit = Box<dyn Fn(&mut ndarray::Array2<f32>)>;
    let cases: Vec<(&str, &str, Edit, Vec<&str>)> = vec![
        (
            "nan-rgb",
            "rgb",
            Box::new(|a| {
                a[[37, 1]] = f32::NAN;
                a[[90, 0]] = f32::NAN;
            }),
            vec!["rgb.npy", "'rgb' row 37", "NaN", "[0, 1]"],
        ),
        (
            "rgb-above-one",
            "rgb",
            Box::new(|a| a[[5, 2]] = 1.5),
            vec!["'rgb' row 5", "1.5"],
        ),
        (
            "zero-direction",
            "directions",
            Box::new(|a| a.row_mut(12).fill(0.0)),
            vec!["directions.npy", "'directions' row 12", "non-zero"],
        ),
        (
            "inf-origin",
            "origins",
            Box::new(|a| a[[3, 0]] = f32::INFINITY),
            vec!["'origins' row 3", "inf"],
        ),
        (
            "near-at-far",
            "near",
            Box::new(|a| a[[10, 0]] = 100.0),
            vec!["near.npy", "'near, far' row 10", "near < far"],
        ),
        (
            "zero-radius",
            "radius",
            Box::new(|a| a[[2, 0]] = 0.0),
            vec!["radius.npy", "'radius' row 2", "> 0"],
        ),
        (
            "negative-footprint",
            "footprint",
            Box::new(|a| a[[8, 1]] = -1.0),
            vec!["footprint.npy", "row 8", "s0 + s1·t > 0"],
        ),
        (
            "zero-focal",
            "focal",
            Box::new(|a| a[[1, 0]] = 0.0),
            vec!["focal.npy", "'focal' row 1"],
        ),
        (
            "nan-lossmult",
            "lossmult",
            Box::new(|a| a[[4, 0]] = f32::NAN),
            vec!["lossmult.npy", "'lossmult' row 4"],
        ),
    ];
    for (case, table, edit, mention) in &cases {
        let bad = dir.join(format!("prep-{case}"));
        copy_dir(&prep, &bad);
        edit_f32(&bad.join("train"), table, edit);
        let out = dir.join(format!("out-{case}"));
        train_tiny_fails(&bad, &out, &[], mention);
        assert!(
            !out.join("checkpoint.npz").exists(),
            "{case}: no checkpoint"
        );
        assert!(!out.join("train_log.csv").exists(), "{case}: no log");
    }

    // A level index past the manifest's four levels (uint8 table), in the test split, as
    // `render` reads it.
    let bad = dir.join("prep-level");
    copy_dir(&prep, &bad);
    let path = bad.join("test").join("level.npy");
    let mut level: ndarray::Array1<u8> = ndarray_npy::read_npy(&path).unwrap();
    let first_d1 = level.iter().position(|&l| l == 1).unwrap();
    level[first_d1 + 3] = 7;
    ndarray_npy::write_npy(&path, &level).unwrap();
    let ckpt = dir.join("run").join("checkpoint.npz");
    let row = format!("'level' row {}", first_d1 + 3);
    let (out, split) = (dir.join("render-level"), bad.join("test"));
    let args = [
        "--checkpoint",
        s(&ckpt),
        "--split",
        s(&split),
        "--out",
        s(&out),
        "--no-progress",
    ];
    fails(
        env!("CARGO_BIN_EXE_render"),
        &args,
        &["level.npy", &row, "7"],
    );
    // The bad row is in image 0's second level: not even its first level is written.
    assert!(!out.exists(), "nothing rendered");
}

#[test]
fn a_manifest_whose_own_numbers_are_wrong_is_refused() {
    let dir = temp_dir("bad-manifest");
    let (prep, _) = fixture(&dir);
    let cases = [
        ("level", "\"level\": 1,", "\"level\": 9,", "level: 9"),
        ("bounds", "\"near\": 2.0", "\"near\": 9.0", "near = 9"),
    ];
    for (case, from, to, mention) in cases {
        let bad = dir.join(format!("prep-{case}"));
        copy_dir(&prep, &bad);
        let mpath = bad.join("val").join("manifest.json");
        let text = std::fs::read_to_string(&mpath).unwrap();
        assert!(text.contains(from), "{case}: the manifest holds {from}");
        std::fs::write(&mpath, text.replacen(from, to, 1)).unwrap();
        let out = dir.join(format!("out-{case}"));
        train_tiny_fails(&bad, &out, &[], &["manifest.json", mention]);
        assert!(
            !out.join("checkpoint.npz").exists(),
            "{case}: no checkpoint"
        );
    }
}

/// Rewrites one entry of a checkpoint `.npz` with `edit` applied; the others are copied.
fn edit_checkpoint(from: &Path, to: &Path, entry: &str, edit: impl Fn(&mut Vec<f32>)) {
    let mut r = ndarray_npy::NpzReader::new(std::fs::File::open(from).unwrap()).unwrap();
    let names = r.names().unwrap();
    let mut w = ndarray_npy::NpzWriter::new(std::fs::File::create(to).unwrap());
    let mut found = false;
    for name in names {
        if name == "meta.npy" {
            let a: ndarray::Array1<u8> = r.by_name(&name).unwrap();
            w.add_array(name, &a).unwrap();
            continue;
        }
        let a: ndarray::Array1<f32> = r.by_name(&name).unwrap();
        let mut v = a.into_raw_vec();
        if name == format!("{entry}.npy") {
            edit(&mut v);
            found = true;
        }
        w.add_array(name, &ndarray::Array1::from(v)).unwrap();
    }
    w.finish().unwrap();
    assert!(found, "the checkpoint has an entry {entry}");
}

#[test]
fn a_checkpoint_with_non_finite_or_missized_entries_is_refused() {
    let dir = temp_dir("bad-checkpoint");
    let (prep, ckpt) = fixture(&dir);
    let test_split = prep.join("test");
    let render = |ckpt: &Path, out: &Path, mention: &[&str]| {
        let args = [
            "--checkpoint",
            s(ckpt),
            "--split",
            s(&test_split),
            "--out",
            s(out),
            "--no-progress",
        ];
        fails(env!("CARGO_BIN_EXE_render"), &args, mention);
        let written = std::fs::read_dir(out).map_or(0, |d| d.count());
        assert_eq!(written, 0, "{}: nothing rendered", out.display());
    };
    let weight = "mlp0.layer0.weight";
    let nan = dir.join("nan.npz");
    edit_checkpoint(&ckpt, &nan, weight, |v| v[17] = f32::NAN);
    render(
        &nan,
        &dir.join("r-nan"),
        &["nan.npz", weight, "value 17", "NaN"],
    );
    let short = dir.join("short.npz");
    edit_checkpoint(&ckpt, &short, weight, |v| {
        v.pop();
    });
    render(
        &short,
        &dir.join("r-short"),
        &["short.npz", weight, "expected"],
    );

    // Adam's moments matter to a resumed run: a negative second moment is refused there.
    let run = dir.join("resume");
    std::fs::create_dir_all(&run).unwrap();
    let moment = format!("adam.mlp1.v.{}", weight.trim_start_matches("mlp0."));
    edit_checkpoint(&ckpt, &run.join("checkpoint.npz"), &moment, |v| v[3] = -1.0);
    let extra = ["--iterations", "10", "--resume"];
    train_tiny_fails(&prep, &run, &extra, &[&moment, "value 3", ">= 0"]);
    assert!(!run.join("train_summary.json").exists());
}
