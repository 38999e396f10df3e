//! Tests of `msnerf::data::blender`, loading Blender-format splits: geometry of the baked rays
//! against an independent projection, the pixel formats read_png normalises, and every kind of bad
//! input — each must be one error naming the file and the field or frame; through the binary also a
//! non-zero exit, no panic and no partial output.

// Test code: reference values are printed to full precision, parallel arrays share one
// index, and table-driven cases are tuples.
#![allow(
    clippy::excessive_precision,
    clippy::needless_range_loop,
    clippy::type_complexity
)]

use msnerf::config::load_scene;
use msnerf::data::manifest::{RayTable, SplitManifest};
use msnerf::data::DatasetSplit;
use msnerf::stages::prep::{run, PrepOptions};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::fixture::{write_split, FixtureSpec};
use common::{temp_dir, TempDir};

/// A valid 16×16, 3-image train split in `<tmp>/<tag>/data`.
fn good_split(tag: &str) -> (TempDir, PathBuf) {
    let tmp = temp_dir(tag);
    let data = tmp.join("data");
    write_split(
        &data,
        "train",
        &FixtureSpec {
            width: 16,
            height: 16,
            images: 3,
            ..Default::default()
        },
    )
    .unwrap();
    (tmp, data)
}

fn transforms(data: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(data.join("transforms_train.json")).unwrap())
        .unwrap()
}

fn set_transforms(data: &Path, v: &Value) {
    std::fs::write(
        data.join("transforms_train.json"),
        serde_json::to_string_pretty(v).unwrap(),
    )
    .unwrap();
}

fn open_err(data: &Path) -> String {
    format!(
        "{:#}",
        DatasetSplit::open_blender(data, "train", 4).unwrap_err()
    )
}

fn prep_opts(data: &Path, out: &Path) -> PrepOptions {
    let mut o = PrepOptions::new(data, out, &load_scene("checkers").unwrap());
    o.splits = vec!["train".into()];
    o
}

/// Runs the prep binary on a broken dataset and checks how it fails; returns stderr.
fn binary_fails(data: &Path) -> String {
    let out = data.parent().unwrap().join("out");
    let r = Command::new(env!("CARGO_BIN_EXE_prep"))
        .args(["--scene", "checkers", "--splits", "train", "--no-progress"])
        .arg("--data")
        .arg(data)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&r.stderr).to_string();
    assert_eq!(r.status.code(), Some(1), "stderr: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(
        stderr.trim_end().lines().count(),
        1,
        "one message: {stderr}"
    );
    assert!(stderr.starts_with("prep: error: "), "{stderr}");
    // No partial output: no manifest, no temporary file, no level image.
    let mut stack = vec![out.clone()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                panic!("partial output left: {}", p.display());
            }
        }
    }
    stderr
}

// ---------------------------------------------------------------- geometry

/// Projects a world point with the pose from the JSON (row-major c2w): (u, v) in
/// full-resolution pixels and camera depth. Written here, independent of the crate.
fn project(c2w: &[[f64; 4]; 4], f: f64, w: f64, h: f64, p: [f64; 3]) -> (f64, f64, f64) {
    let d: Vec<f64> = (0..3).map(|r| p[r] - c2w[r][3]).collect();
    // Camera coordinates = Rᵀ (p − t).
    let pc: Vec<f64> = (0..3)
        .map(|c| (0..3).map(|r| c2w[r][c] * d[r]).sum())
        .collect();
    let depth = -pc[2];
    (
        w / 2.0 + f * pc[0] / depth,
        h / 2.0 - f * pc[1] / depth,
        depth,
    )
}

fn dist_to_ray(p: [f64; 3], o: [f32; 3], d: [f32; 3]) -> f64 {
    let v: Vec<f64> = (0..3).map(|k| p[k] - o[k] as f64).collect();
    let d: Vec<f64> = d.iter().map(|x| *x as f64).collect();
    let dd: f64 = d.iter().map(|x| x * x).sum();
    let t: f64 = (0..3).map(|k| v[k] * d[k]).sum::<f64>() / dd;
    (0..3)
        .map(|k| (v[k] - t * d[k]).powi(2))
        .sum::<f64>()
        .sqrt()
}

#[test]
fn a_known_point_lies_on_the_ray_of_the_pixel_it_projects_to() {
    let tmp = temp_dir("project");
    let data = tmp.join("data");
    write_split(
        &data,
        "train",
        &FixtureSpec {
            width: 64,
            height: 64,
            images: 3,
            ..Default::default()
        },
    )
    .unwrap();
    let out = data.parent().unwrap().join("out");
    run(&prep_opts(&data, &out)).unwrap();
    let dir = out.join("train");
    let m = SplitManifest::load(&dir).unwrap();
    let t = RayTable::load(&dir, &m).unwrap();
    let js = transforms(&data);
    let fov = js["camera_angle_x"].as_f64().unwrap();
    let f0 = 32.0 / (0.5 * fov).tan();
    let points = [
        [0.0, 0.0, 0.0],
        [0.3, -0.2, 0.1],
        [-0.4, 0.25, -0.3],
        [0.1, 0.5, 0.2],
    ];
    let mut checked = 0;
    for e in &m.images {
        let mut c2w = [[0f64; 4]; 4];
        for r in 0..4 {
            for c in 0..4 {
                c2w[r][c] = js["frames"][e.image]["transform_matrix"][r][c]
                    .as_f64()
                    .unwrap();
            }
        }
        let k = (1u32 << e.level) as f64;
        let (fj, wj) = (f0 / k, e.width as f64);
        for p in points {
            let (u, v, z) = project(&c2w, fj, wj, wj, p);
            assert!(
                z > 0.0 && u >= 0.0 && v >= 0.0 && u < wj && v < wj,
                "fixture cameras see the origin region"
            );
            let (px, py) = (u.floor() as usize, v.floor() as usize);
            let i = e.ray_offset + py * e.width as usize + px;
            let dist = dist_to_ray(p, t.origins[i], t.directions[i]);
            // The ray goes through the pixel centre: at most half a pixel diagonal away.
            let bound = z * std::f64::consts::FRAC_1_SQRT_2 / fj * 1.001;
            assert!(
                dist <= bound,
                "level {} point {p:?}: {dist} > {bound}",
                e.level
            );
            // A point built on that pixel centre's ray is on it (distance < 1e-4 relative).
            let cam = [
                (px as f64 + 0.5 - wj / 2.0) / fj * z,
                -(py as f64 + 0.5 - wj / 2.0) / fj * z,
                -z,
            ];
            let q: Vec<f64> = (0..3)
                .map(|r| c2w[r][3] + (0..3).map(|c| c2w[r][c] * cam[c]).sum::<f64>())
                .collect();
            let q = [q[0], q[1], q[2]];
            let (qu, qv, _) = project(&c2w, fj, wj, wj, q);
            assert_eq!((qu.floor() as usize, qv.floor() as usize), (px, py));
            assert!(dist_to_ray(q, t.origins[i], t.directions[i]) < 1e-4 * z);
            // ... and t along the unnormalised direction is the camera depth.
            let d = t.directions[i];
            let along: f64 = (0..3)
                .map(|k| (q[k] - t.origins[i][k] as f64) * d[k] as f64)
                .sum::<f64>()
                / d.iter().map(|x| (*x as f64).powi(2)).sum::<f64>();
            assert!((along - z).abs() < 1e-4 * z);
            checked += 1;
        }
    }
    assert_eq!(checked, 3 * 4 * points.len());
}

// ---------------------------------------------------------------- pixel formats

#[test]
fn gray_rgb_and_16_bit_pngs_are_read_and_give_the_right_targets() {
    let (_tmp, data) = good_split("formats");
    let train = data.join("train");
    // r_0: 8-bit gray (alpha 1); r_1: RGB without alpha; r_2: 16-bit RGBA, opaque.
    image::GrayImage::from_fn(16, 16, |x, y| image::Luma([(x * 16 + y) as u8]))
        .save(train.join("r_0.png"))
        .unwrap();
    image::RgbImage::from_fn(16, 16, |x, y| image::Rgb([x as u8 * 10, y as u8 * 10, 77]))
        .save(train.join("r_1.png"))
        .unwrap();
    let v16 = |x: u32, y: u32| ((x * 4096 + y * 37) % 65536) as u16;
    image::ImageBuffer::<image::Rgba<u16>, Vec<u16>>::from_fn(16, 16, |x, y| {
        image::Rgba([v16(x, y), 1000, 65535, 65535])
    })
    .save(train.join("r_2.png"))
    .unwrap();
    let out = data.parent().unwrap().join("out");
    run(&prep_opts(&data, &out)).unwrap();
    let dir = out.join("train");
    let m = SplitManifest::load(&dir).unwrap();
    let t = RayTable::load(&dir, &m).unwrap();
    let at = |image: usize, x: usize, y: usize| {
        let e = m
            .images
            .iter()
            .find(|e| e.image == image && e.level == 0)
            .unwrap();
        t.rgb[e.ray_offset + y * 16 + x]
    };
    let g = (3 * 16 + 5) as f32 / 255.0;
    assert_eq!(at(0, 3, 5), [g, g, g]);
    assert_eq!(at(1, 3, 5), [30.0 / 255.0, 50.0 / 255.0, 77.0 / 255.0]);
    // Opaque 16-bit: the sRGB value rounded to 8 bits.
    let r = (v16(3, 5) as f64 / 65535.0 * 255.0).round() as f32 / 255.0;
    assert_eq!(
        at(2, 3, 5),
        [r, (1000.0f64 / 65535.0 * 255.0).round() as f32 / 255.0, 1.0]
    );
}

// ---------------------------------------------------------------- bad inputs

#[test]
fn missing_transforms_file() {
    let (_tmp, data) = good_split("no-transforms");
    std::fs::remove_file(data.join("transforms_train.json")).unwrap();
    let e = open_err(&data);
    assert!(
        e.contains("transforms_train.json") && e.contains("no such file"),
        "{e}"
    );
    let e = binary_fails(&data);
    assert!(e.contains("transforms_train.json"), "{e}");
}

#[test]
fn malformed_json() {
    let (_tmp, data) = good_split("malformed");
    std::fs::write(
        data.join("transforms_train.json"),
        "{\"camera_angle_x\": 0.69, \"frames\": [",
    )
    .unwrap();
    let e = open_err(&data);
    assert!(
        e.contains("transforms_train.json") && e.contains("malformed JSON"),
        "{e}"
    );
}

#[test]
fn missing_fields() {
    let cases: [(&str, fn(&mut Value)); 5] = [
        ("camera_angle_x", |v| {
            v.as_object_mut().unwrap().remove("camera_angle_x");
        }),
        ("frames", |v| {
            v.as_object_mut().unwrap().remove("frames");
        }),
        ("frames[1]: field file_path", |v| {
            v["frames"][1].as_object_mut().unwrap().remove("file_path");
        }),
        (
            "frames[2] (file_path './train/r_2'): field transform_matrix",
            |v| {
                v["frames"][2]
                    .as_object_mut()
                    .unwrap()
                    .remove("transform_matrix");
            },
        ),
        (
            "frames[0] (file_path './train/r_0'): field transform_matrix",
            |v| {
                v["frames"][0]["transform_matrix"] = json!([[1, 0, 0], [0, 1, 0]]);
            },
        ),
    ];
    for (want, edit) in cases {
        let (_tmp, data) = good_split("fields");
        let mut v = transforms(&data);
        edit(&mut v);
        set_transforms(&data, &v);
        let e = open_err(&data);
        assert!(
            e.contains("transforms_train.json") && e.contains(want),
            "want '{want}' in: {e}"
        );
    }
}

#[test]
fn camera_angle_x_out_of_range() {
    for bad in [
        json!(0.0),
        json!(-0.5),
        json!(3.2),
        json!(std::f64::consts::PI),
        json!("wide"),
    ] {
        let (_tmp, data) = good_split("fov");
        let mut v = transforms(&data);
        v["camera_angle_x"] = bad.clone();
        set_transforms(&data, &v);
        let e = open_err(&data);
        assert!(
            e.contains("transforms_train.json") && e.contains("camera_angle_x"),
            "{bad}: {e}"
        );
    }
}

#[test]
fn missing_image() {
    let (_tmp, data) = good_split("no-image");
    std::fs::remove_file(data.join("train/r_1.png")).unwrap();
    let e = open_err(&data);
    assert!(
        e.contains("r_1.png") && e.contains("frames[1]") && e.contains("not found"),
        "{e}"
    );
    let e = binary_fails(&data);
    assert!(e.contains("r_1.png"), "{e}");
}

#[test]
fn truncated_png_is_caught_and_leaves_no_partial_output() {
    // Image 2 keeps its header (so the split opens) but loses its pixel data: prep has
    // already written images 0 and 1 when it finds out, and must remove them again.
    let (_tmp, data) = good_split("truncated");
    let p = data.join("train/r_2.png");
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    let e = binary_fails(&data);
    assert!(
        e.contains("r_2.png") && e.contains("truncated or corrupt"),
        "{e}"
    );
    // A corrupt header is refused up front.
    std::fs::write(&p, b"\x89PNG\r\n\x1a\nnot really").unwrap();
    let e = open_err(&data);
    assert!(e.contains("r_2.png") && e.contains("frames[2]"), "{e}");
}

#[test]
fn images_of_different_sizes() {
    let (_tmp, data) = good_split("sizes");
    image::RgbaImage::new(32, 32)
        .save(data.join("train/r_1.png"))
        .unwrap();
    let e = open_err(&data);
    assert!(
        e.contains("r_1.png") && e.contains("same size") && e.contains("frames[1]"),
        "{e}"
    );
}

#[test]
fn size_not_divisible_by_8() {
    let tmp = temp_dir("divisible");
    let data = tmp.join("data");
    write_split(
        &data,
        "train",
        &FixtureSpec {
            width: 20,
            height: 16,
            images: 2,
            ..Default::default()
        },
    )
    .unwrap();
    let e = open_err(&data);
    assert!(
        e.contains("r_0.png") && e.contains("not divisible by 8") && e.contains("4 pyramid levels"),
        "{e}"
    );
    let e = binary_fails(&data);
    assert!(e.contains("not divisible by 8"), "{e}");
    // With 3 levels (divisible by 4) it is fine.
    assert!(DatasetSplit::open_blender(&data, "train", 3).is_ok());
}

#[test]
fn nonfinite_transform_matrix() {
    for token in ["NaN", "Infinity", "-Infinity"] {
        let (_tmp, data) = good_split("nonfinite");
        // Python's json.dump writes these bare tokens.
        let text = std::fs::read_to_string(data.join("transforms_train.json")).unwrap();
        let v = transforms(&data);
        let entry = v["frames"][1]["transform_matrix"][0][3].to_string();
        let text = text.replacen(&entry, token, 1);
        assert!(text.contains(token));
        std::fs::write(data.join("transforms_train.json"), text).unwrap();
        let e = open_err(&data);
        assert!(
            e.contains("transforms_train.json")
                && e.contains("frames[1]")
                && e.contains("transform_matrix[0][3]")
                && e.contains("finite"),
            "{e}"
        );
        if token == "NaN" {
            let e = binary_fails(&data);
            assert!(
                e.contains("frames[1]") && e.contains("transform_matrix"),
                "{e}"
            );
        }
    }
}

#[test]
fn nan_and_infinity_inside_strings_are_kept() {
    // The loader turns Python's bare NaN/Infinity tokens into null before parsing; inside a
    // string they are text, also after an escaped quote. A file_path that spells them must
    // still name its image.
    let (_tmp, data) = good_split("nan_in_string");
    let name = r#"q"NaN" -Infinity"#;
    std::fs::rename(
        data.join("train/r_1.png"),
        data.join(format!("train/{name}.png")),
    )
    .unwrap();
    let mut v = transforms(&data);
    v["frames"][1]["file_path"] = json!(format!("./train/{name}"));
    set_transforms(&data, &v);
    let text = std::fs::read_to_string(data.join("transforms_train.json")).unwrap();
    assert!(text.contains(r#"q\"NaN\" -Infinity"#), "{text}");
    let split = DatasetSplit::open_blender(&data, "train", 4);
    assert!(split.is_ok(), "{:#}", split.err().unwrap());
}

#[test]
fn non_rigid_transform_matrix() {
    let cases: [(&str, fn(&mut Value)); 3] = [
        ("orthonormal", |m| {
            for r in 0..3 {
                for c in 0..3 {
                    m[r][c] = json!(m[r][c].as_f64().unwrap() * 1.01);
                }
            }
        }),
        ("last row", |m| m[3][2] = json!(0.5)),
        ("reflection", |m| {
            for r in 0..3 {
                m[r][0] = json!(-m[r][0].as_f64().unwrap());
            }
        }),
    ];
    for (want, edit) in cases {
        let (_tmp, data) = good_split("rigid");
        let mut v = transforms(&data);
        edit(&mut v["frames"][2]["transform_matrix"]);
        set_transforms(&data, &v);
        let e = open_err(&data);
        assert!(
            e.contains("transforms_train.json")
                && e.contains("frames[2]")
                && e.contains("transform_matrix")
                && e.contains(want),
            "want '{want}': {e}"
        );
    }
    // A matrix off by less than the tolerance is accepted.
    let (_tmp, data) = good_split("rigid-ok");
    let mut v = transforms(&data);
    let m = &mut v["frames"][0]["transform_matrix"];
    m[0][0] = json!(m[0][0].as_f64().unwrap() + 1e-4);
    set_transforms(&data, &v);
    assert!(DatasetSplit::open_blender(&data, "train", 4).is_ok());
}

#[test]
fn duplicate_image_names_are_refused() {
    let (_tmp, data) = good_split("dupes");
    let mut v = transforms(&data);
    v["frames"][2]["file_path"] = json!("./train/r_0");
    set_transforms(&data, &v);
    let e = open_err(&data);
    assert!(
        e.contains("frames[0]") && e.contains("frames[2]") && e.contains("r_0"),
        "{e}"
    );
}

#[test]
fn a_good_split_opens_with_its_intrinsics() {
    let (_tmp, data) = good_split("good");
    let s = DatasetSplit::open_blender(&data, "train", 4).unwrap();
    assert_eq!((s.len(), s.width, s.height), (3, 16, 16));
    let want = 8.0 / (0.5 * FixtureSpec::default().camera_angle_x as f64).tan();
    assert!((s.focal as f64 - want).abs() < 1e-4);
    assert_eq!(s.frames[1].name, "r_1");
    assert_eq!(s.frames[1].image_path, data.join("./train/r_1.png"));
    // The decoded image has the split's size; nothing is decoded until asked for.
    assert_eq!(s.load_image(2).unwrap().pixels.len(), 256);
}
