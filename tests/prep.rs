//! End-to-end tests of the prep stage on tiny generated datasets: the output satisfies the
//! manifest contract, the `.npy` files are plain numpy files, the tables hold what they
//! claim, and the binary works. `lego_scale_benchmark` (ignored) measures a lego-sized run.

use msnerf::config::{load_scene, Background};
use msnerf::data::manifest::{RayTable, SplitManifest};
use msnerf::data::pyramid::Mode;
use msnerf::stages::prep::{run, PrepOptions};
use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::fixture::{write_split, FixtureSpec};
use common::{temp_dir, TempDir};

fn tiny_dataset(tag: &str, size: u32, images: usize, splits: &[&str]) -> (TempDir, PathBuf) {
    let tmp = temp_dir(tag);
    let data = tmp.join("data");
    for (k, s) in splits.iter().enumerate() {
        let spec = FixtureSpec {
            width: size,
            height: size,
            images,
            seed: k as u64,
            ..Default::default()
        };
        write_split(&data, s, &spec).unwrap();
    }
    (tmp, data)
}

fn options(data: &Path, out: &Path, mode: Mode, splits: &[&str]) -> PrepOptions {
    let scene = load_scene("checkers").unwrap();
    let mut o = PrepOptions::new(data, out, &scene);
    o.mode = mode;
    o.splits = splits.iter().map(|s| s.to_string()).collect();
    o
}

fn read1<T: ndarray_npy::ReadableElement>(path: &Path) -> Vec<T> {
    let a: ndarray::Array1<T> = ndarray_npy::read_npy(path).unwrap();
    a.into_raw_vec()
}

/// All files under `dir`, recursively, relative.
fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(dir).unwrap().to_path_buf());
            }
        }
    }
    out.sort();
    out
}

/// Full-resolution focal from camera_angle_x, computed here (not with the crate's camera code).
fn focal0(width: u32) -> f64 {
    let fov = FixtureSpec::default().camera_angle_x as f64;
    0.5 * width as f64 / (0.5 * fov).tan()
}

#[test]
fn tiny_split_satisfies_the_manifest_contract() {
    let (_tmp, data) = tiny_dataset("contract", 16, 2, &["train", "val"]);
    let out = data.parent().unwrap().join("out");
    let summary = run(&options(&data, &out, Mode::Exact, &["train", "val"])).unwrap();
    assert_eq!(summary.splits.len(), 2);
    let per_image = 16 * 16 + 8 * 8 + 4 * 4 + 2 * 2;
    for split in ["train", "val"] {
        let dir = out.join(split);
        let m = SplitManifest::load(&dir).unwrap();
        let t = RayTable::load(&dir, &m).unwrap();
        assert_eq!(m.num_rays, 2 * per_image);
        assert_eq!(t.len(), 2 * per_image);
        assert_eq!(m.split, split);
        assert_eq!(m.mode, "exact");
        assert_eq!(m.scene, "checkers");
        assert_eq!(m.background, Background::White);
        assert_eq!((m.near, m.far), (2.0, 6.0));
        // Blender scenes: world rays, cones, no viewdirs table; 14 tables (alpha among them).
        assert_eq!(m.arrays.len(), 14);
        assert!(m.arrays.contains_key("alpha"));
        assert!(!m.arrays.contains_key("viewdirs") && m.ndc.is_none());
        assert_eq!(m.ray_shape, msnerf::data::camera::RayShape::Cone);
        // The footprint is s = t/f: (s0, s1) = (0, 1/f) at the ray's level.
        for e in &m.images {
            let f = focal0(16) / (1 << e.level) as f64;
            for [s0, s1] in &t.footprint[e.ray_offset..e.ray_offset + e.ray_count] {
                assert_eq!(*s0, 0.0);
                assert!(
                    (*s1 as f64 - 1.0 / f).abs() < 1e-6 / f,
                    "level {}: s1 = {s1}, 1/f = {}",
                    e.level,
                    1.0 / f
                );
            }
        }
        assert_eq!(
            m.levels
                .iter()
                .map(|l| (l.level, l.factor, l.lossmult))
                .collect::<Vec<_>>(),
            vec![(0, 1, 1.0), (1, 2, 4.0), (2, 4, 16.0), (3, 8, 64.0)]
        );
        // Image-major, then level: 2 images × 4 levels, sizes 16, 8, 4, 2.
        let blocks: Vec<(usize, u32, u32, usize)> = m
            .images
            .iter()
            .map(|e| (e.image, e.level, e.width, e.ray_count))
            .collect();
        assert_eq!(
            blocks,
            vec![
                (0, 0, 16, 256),
                (0, 1, 8, 64),
                (0, 2, 4, 16),
                (0, 3, 2, 4),
                (1, 0, 16, 256),
                (1, 1, 8, 64),
                (1, 2, 4, 16),
                (1, 3, 2, 4)
            ]
        );
        for e in &m.images {
            let img = image::open(dir.join(&e.image_file)).unwrap();
            assert_eq!(
                (img.width(), img.height()),
                (e.width, e.height),
                "{}",
                e.image_file
            );
            assert!(e.image_file.starts_with(&format!("images/d{}/", e.level)));
            assert!((e.focal as f64 - focal0(16) / (1 << e.level) as f64).abs() < 1e-4);
        }
        assert!(m.source.ends_with("data"), "{}", m.source);
        assert_eq!(m.config["options"]["mode"], "exact");
        assert_eq!(m.config["options"]["levels"], 4);
        // No temporary file left anywhere.
        assert!(files_under(&dir)
            .iter()
            .all(|f| !f.to_string_lossy().ends_with(".tmp")));
    }
}

#[test]
fn npy_headers_are_plain_numpy_v1() {
    let (_tmp, data) = tiny_dataset("headers", 16, 2, &["train"]);
    let out = data.parent().unwrap().join("out");
    run(&options(&data, &out, Mode::Exact, &["train"])).unwrap();
    let n = 2 * (256 + 64 + 16 + 4);
    let expect = [
        ("origins", "<f4", format!("({n}, 3)"), 12),
        ("directions", "<f4", format!("({n}, 3)"), 12),
        ("rgb", "<f4", format!("({n}, 3)"), 12),
        ("footprint", "<f4", format!("({n}, 2)"), 8),
        ("focal", "<f4", format!("({n},)"), 4),
        ("radius", "<f4", format!("({n},)"), 4),
        ("near", "<f4", format!("({n},)"), 4),
        ("far", "<f4", format!("({n},)"), 4),
        ("lossmult", "<f4", format!("({n},)"), 4),
        ("level", "|u1", format!("({n},)"), 1),
        ("image", "<u4", format!("({n},)"), 4),
        ("pixel_x", "<u2", format!("({n},)"), 2),
        ("pixel_y", "<u2", format!("({n},)"), 2),
    ];
    for (name, descr, shape, bytes_per_row) in expect {
        let raw = std::fs::read(out.join("train").join(format!("{name}.npy"))).unwrap();
        assert_eq!(
            &raw[..8],
            b"\x93NUMPY\x01\x00",
            "{name}: magic + version 1.0"
        );
        let hlen = u16::from_le_bytes([raw[8], raw[9]]) as usize;
        assert_eq!((10 + hlen) % 64, 0, "{name}: header padded to 64 bytes");
        let header = std::str::from_utf8(&raw[10..10 + hlen]).unwrap();
        assert!(header.ends_with('\n'));
        assert_eq!(
            header.trim_end(),
            format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}"),
            "{name}"
        );
        assert_eq!(
            raw.len(),
            10 + hlen + n * bytes_per_row,
            "{name}: data size"
        );
    }
}

#[test]
fn tables_hold_what_the_manifest_says() {
    let (_tmp, data) = tiny_dataset("tables", 16, 2, &["train"]);
    let out = data.parent().unwrap().join("out");
    run(&options(&data, &out, Mode::Exact, &["train"])).unwrap();
    let dir = out.join("train");
    let m = SplitManifest::load(&dir).unwrap();
    let t = RayTable::load(&dir, &m).unwrap();
    let image: Vec<u32> = read1(&dir.join("image.npy"));
    let px: Vec<u16> = read1(&dir.join("pixel_x.npy"));
    let py: Vec<u16> = read1(&dir.join("pixel_y.npy"));
    let f0 = focal0(16);
    for e in &m.images {
        let png = image::open(dir.join(&e.image_file)).unwrap().into_rgb8();
        let r = e.c2w; // row-major camera-to-world
        for k in 0..e.ray_count {
            let i = e.ray_offset + k;
            let (x, y) = (k % e.width as usize, k / e.width as usize);
            assert_eq!(
                (
                    image[i] as usize,
                    t.level[i] as u32,
                    px[i] as usize,
                    py[i] as usize
                ),
                (e.image, e.level, x, y)
            );
            let f = f0 / (1u32 << e.level) as f64;
            assert!((t.focal[i] as f64 - f).abs() < 1e-4 * f);
            // radius = 1/(√3 f), Mip-NeRF's base radius.
            let want = 1.0 / (3f64.sqrt() * f);
            assert!(
                (t.radius[i] as f64 - want).abs() < 1e-6 * want,
                "radius {} vs {want}",
                t.radius[i]
            );
            assert_eq!(t.lossmult[i], 4f32.powi(e.level as i32));
            assert_eq!((t.near[i], t.far[i]), (2.0, 6.0));
            // Origin = c2w translation; camera-space direction = Rᵀ d =
            // ((x+.5−W/2)/f, −(y+.5−H/2)/f, −1).
            assert_eq!(t.origins[i], [r[0][3], r[1][3], r[2][3]]);
            let d = t.directions[i].map(|v| v as f64);
            let cam: Vec<f64> = (0..3)
                .map(|c| (0..3).map(|row| r[row][c] as f64 * d[row]).sum())
                .collect();
            let half = e.width as f64 / 2.0;
            let want = [
                (x as f64 + 0.5 - half) / f,
                -(y as f64 + 0.5 - half) / f,
                -1.0,
            ];
            for c in 0..3 {
                assert!(
                    (cam[c] - want[c]).abs() < 1e-5,
                    "camera dir {cam:?} vs {want:?}"
                );
            }
            // The target is the saved level image / 255.
            let p = png.get_pixel(x as u32, y as u32);
            assert_eq!(t.rgb[i], [p[0], p[1], p[2]].map(|v| v as f32 / 255.0));
        }
    }
}

#[test]
fn mipnerf_mode_targets_are_the_composited_rgba_levels() {
    let (_tmp, data) = tiny_dataset("mipnerf", 16, 2, &["train"]);
    let out = data.parent().unwrap().join("out");
    run(&options(&data, &out, Mode::Mipnerf, &["train"])).unwrap();
    let dir = out.join("train");
    let m = SplitManifest::load(&dir).unwrap();
    assert_eq!(m.mode, "mipnerf");
    let t = RayTable::load(&dir, &m).unwrap();
    for e in &m.images {
        assert_eq!(
            e.image_file,
            format!("images/d{}/r_{}.png", e.level, e.image)
        );
        let png = image::open(dir.join(&e.image_file)).unwrap();
        assert_eq!(png.color(), image::ColorType::Rgba8);
        let png = png.into_rgba8();
        for k in 0..e.ray_count {
            let p = png.get_pixel((k % e.width as usize) as u32, (k / e.width as usize) as u32);
            let [r, g, b, a] = p.0.map(|v| v as f32 / 255.0);
            let want = [r, g, b].map(|c| c * a + (1.0 - a));
            assert_eq!(t.rgb[e.ray_offset + k], want);
        }
    }
}

#[test]
fn output_is_deterministic() {
    let (_tmp, data) = tiny_dataset("determinism", 16, 3, &["train"]);
    let root = data.parent().unwrap();
    run(&options(&data, &root.join("a"), Mode::Exact, &["train"])).unwrap();
    run(&options(&data, &root.join("b"), Mode::Exact, &["train"])).unwrap();
    let fa = files_under(&root.join("a"));
    assert_eq!(fa, files_under(&root.join("b")));
    for f in fa
        .iter()
        .filter(|f| f.to_string_lossy() != "train/manifest.json")
    {
        assert_eq!(
            std::fs::read(root.join("a").join(f)).unwrap(),
            std::fs::read(root.join("b").join(f)).unwrap(),
            "{}",
            f.display()
        );
    }
}

#[test]
fn binary_prepares_and_summarises() {
    let (_tmp, data) = tiny_dataset("binary", 16, 2, &["train", "test"]);
    let out = data.parent().unwrap().join("out");
    let r = Command::new(env!("CARGO_BIN_EXE_prep"))
        .args([
            "--scene",
            "checkers",
            "--splits",
            "train,test",
            "--mode",
            "exact",
        ])
        .arg("--data")
        .arg(&data)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&r.stdout);
    assert!(
        r.status.success(),
        "stdout {stdout}\nstderr {}",
        String::from_utf8_lossy(&r.stderr)
    );
    for want in [
        "train: 2 images",
        "test: 2 images",
        "680 rays (d0 512, d1 128, d2 32, d3 8)",
        "peak RSS",
        "manifest.json",
        "origins",
    ] {
        assert!(stdout.contains(want), "missing '{want}' in:\n{stdout}");
    }
    SplitManifest::load(&out.join("test")).unwrap();
    // --help documents every flag.
    let h = Command::new(env!("CARGO_BIN_EXE_prep"))
        .arg("--help")
        .output()
        .unwrap();
    let help = String::from_utf8_lossy(&h.stdout);
    for flag in [
        "--data",
        "--out",
        "--scene",
        "--mode",
        "--splits",
        "--levels",
        "--compare-modes",
    ] {
        assert!(help.contains(flag), "--help lacks {flag}:\n{help}");
    }
}

#[test]
fn binary_compare_modes_prints_the_table_and_writes_nothing() {
    let (_tmp, data) = tiny_dataset("compare", 32, 2, &["train"]);
    let r = Command::new(env!("CARGO_BIN_EXE_prep"))
        .args([
            "--scene",
            "checkers",
            "--splits",
            "train",
            "--compare-modes",
        ])
        .arg("--data")
        .arg(&data)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&r.stdout);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(
        stdout.contains("exact vs mipnerf") && stdout.contains("silhouette"),
        "{stdout}"
    );
    // One row per level.
    assert_eq!(
        stdout
            .lines()
            .filter(|l| l.trim_start().starts_with(|c: char| c.is_ascii_digit()))
            .count(),
        4,
        "{stdout}"
    );
    assert!(!data.parent().unwrap().join("out").exists());
}

/// Lego-sized run: 100 train images at 800×800, ~85 M rays. Run with
/// `cargo test --release --test prep -- --ignored --nocapture`; the dataset is generated
/// once in $MSNERF_BENCH_DIR (default /tmp/msnerf-lego-bench) and the output removed after.
#[test]
#[ignore]
fn lego_scale_benchmark() {
    let root = PathBuf::from(
        std::env::var("MSNERF_BENCH_DIR").unwrap_or_else(|_| "/tmp/msnerf-lego-bench".into()),
    );
    let data = root.join("data");
    if !data.join("transforms_train.json").is_file() {
        let t = std::time::Instant::now();
        write_split(
            &data,
            "train",
            &FixtureSpec {
                width: 800,
                height: 800,
                images: 100,
                ..Default::default()
            },
        )
        .unwrap();
        println!(
            "generated 100 × 800×800 RGBA in {:.1} s",
            t.elapsed().as_secs_f64()
        );
    }
    let out = root.join("out");
    let t = std::time::Instant::now();
    let r = Command::new(env!("CARGO_BIN_EXE_prep"))
        .args(["--scene", "lego", "--splits", "train", "--no-progress"])
        .arg("--data")
        .arg(&data)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    println!("{}", String::from_utf8_lossy(&r.stdout));
    println!(
        "prep wall time {:.1} s (measured outside)",
        t.elapsed().as_secs_f64()
    );
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let m = SplitManifest::load(&out.join("train")).unwrap();
    assert_eq!(m.num_rays, 100 * (640_000 + 160_000 + 40_000 + 10_000));
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn without_a_scene_config_a_blender_folder_gets_the_blender_defaults() {
    let (tmp, data) = tiny_dataset("defaults", 16, 2, &["train", "val", "test"]);
    let out = tmp.join("prep");
    let o = Command::new(env!("CARGO_BIN_EXE_prep"))
        .args([
            "--data",
            data.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--no-progress",
        ])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{text}");
    assert!(
        text.contains("Blender defaults (background white, near 2, far 6)"),
        "{text}"
    );
    let m = SplitManifest::load(&out.join("test")).unwrap();
    assert_eq!((m.background, m.near, m.far), (Background::White, 2.0, 6.0));
    // Neither layout: a clear error naming the directory, nothing written.
    let empty = tmp.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_prep"))
        .args([
            "--data",
            empty.to_str().unwrap(),
            "--out",
            tmp.join("p2").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("neither a Blender dataset"),
        "{err}"
    );
    assert!(!tmp.join("p2").exists());
}

#[test]
fn a_scene_can_name_a_fixed_subset_of_test_views() {
    let (tmp, data) = tiny_dataset("test-views", 16, 4, &["train", "test"]);
    let full = tmp.join("full");
    run(&options(&data, &full, Mode::Exact, &["test"])).unwrap();
    let mut o = options(&data, &tmp.join("subset"), Mode::Exact, &["test"]);
    o.test_views = Some(vec![3, 1]);
    run(&o).unwrap();
    let (mf, ms) = (
        SplitManifest::load(&full.join("test")).unwrap(),
        SplitManifest::load(&tmp.join("subset/test")).unwrap(),
    );
    let names = |m: &SplitManifest| -> Vec<String> {
        m.images
            .iter()
            .filter(|e| e.level == 0)
            .map(|e| e.name.clone())
            .collect()
    };
    let all = names(&mf);
    assert_eq!(names(&ms), vec![all[3].clone(), all[1].clone()]);
    // The subset's rays are the full split's rays of those views, in that order.
    let (tf, ts) = (
        RayTable::load(&full.join("test"), &mf).unwrap(),
        RayTable::load(&tmp.join("subset/test"), &ms).unwrap(),
    );
    let block = |m: &SplitManifest, name: &str| -> Vec<usize> {
        m.images
            .iter()
            .filter(|e| e.name == name)
            .flat_map(|e| e.ray_offset..e.ray_offset + e.ray_count)
            .collect()
    };
    for name in [&all[3], &all[1]] {
        let (a, b) = (block(&mf, name), block(&ms, name));
        assert_eq!(a.len(), b.len());
        for (i, j) in a.into_iter().zip(b) {
            assert_eq!(
                (tf.origins[i], tf.directions[i], tf.rgb[i]),
                (ts.origins[j], ts.directions[j], ts.rgb[j])
            );
        }
    }
    // A view that does not exist is an error naming the file.
    let mut o = options(&data, &tmp.join("bad"), Mode::Exact, &["test"]);
    o.test_views = Some(vec![0, 4]);
    let err = format!("{:#}", run(&o).unwrap_err());
    assert!(
        err.contains("test_views: view 4 does not exist") && err.contains("transforms_test.json"),
        "{err}"
    );
}
