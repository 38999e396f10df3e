//! End-to-end tests of the `score` stage on a tiny fake split built on the fly: renders
//! perturbed by a known constant give the closed-form PSNR; missing or wrong renders fail
//! with a message naming the file; the single-pair mode prints the right PSNR.

use msnerf::data::manifest::{ArrayInfo, ImageEntry, LevelInfo, SplitManifest, MANIFEST_VERSION};
use msnerf::io::image::{srgb_to_linear, write_exr, write_png_rgba8, ExrChannel};
use msnerf::io::npy::write_npy;
use msnerf::io::write_json;
use msnerf::stages::score::{self, ImageScore, LevelScore, MetricPair, Scores};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

/// A fresh, empty scratch directory for one test, removed when dropped.
struct Scratch(PathBuf);

impl std::ops::Deref for Scratch {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn scratch(name: &str) -> Scratch {
    let dir = std::env::temp_dir().join(format!("msnerf-score-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    Scratch(dir)
}

const NAMES: [&str; 2] = ["r_0", "r_1"];
/// Level sizes: the last is below the 11-px SSIM window on purpose.
const SIZES: [(u32, u32); 3] = [(32, 24), (16, 12), (8, 6)];

/// Ground truth (sRGB) of image `i`: a smooth pattern in [0.2, 0.8), exactly dyadic.
fn gt_pixel(i: usize, x: u32, y: u32, c: usize) -> f32 {
    0.2 + ((x * 3 + y * 5 + c as u32 * 7 + i as u32 * 11) % 64) as f32 / 128.0
}

/// The offset added to image `i` at level `j` in the fake renders (dyadic).
fn delta(i: usize, j: usize) -> f32 {
    1.0 / (1u32 << (5 + i + j)) as f32
}

fn closed_form_psnr(i: usize, j: usize) -> f64 {
    -20.0 * (delta(i, j) as f64).log10()
}

/// Writes a manifest and every array `SplitManifest::load` / `RayTable::load` expect.
fn write_split(dir: &Path) {
    let mut images = Vec::new();
    let mut rgb = Vec::new();
    let mut level = Vec::new();
    let mut offset = 0;
    for (i, name) in NAMES.iter().enumerate() {
        for (j, &(w, h)) in SIZES.iter().enumerate() {
            for y in 0..h {
                for x in 0..w {
                    rgb.extend((0..3).map(|c| gt_pixel(i, x, y, c)));
                    level.push(j as u8);
                }
            }
            let count = (w * h) as usize;
            images.push(ImageEntry {
                image: i,
                name: name.to_string(),
                level: j as u32,
                width: w,
                height: h,
                focal: 40.0 / (1 << j) as f32,
                c2w: [
                    [1.0, 0.0, 0.0, 0.0],
                    [0.0, 1.0, 0.0, 0.0],
                    [0.0, 0.0, 1.0, 4.0],
                    [0.0, 0.0, 0.0, 1.0],
                ],
                ray_offset: offset,
                ray_count: count,
                image_file: format!("images/{name}_d{j}.png"),
            });
            offset += count;
        }
    }
    let n = offset;
    let mut arrays = BTreeMap::new();
    let mut add = |name: &str, shape: Vec<usize>, dtype: &str| {
        arrays.insert(
            name.to_string(),
            ArrayInfo {
                file: format!("{name}.npy"),
                shape,
                dtype: dtype.to_string(),
                units: String::new(),
                meaning: String::new(),
            },
        );
    };
    let v3 = |v: f32| ndarray::Array2::<f32>::from_elem((n, 3), v);
    let v1 = |v: f32| ndarray::Array1::<f32>::from_elem(n, v);
    for name in ["origins", "directions"] {
        write_npy(&dir.join(format!("{name}.npy")), &v3(0.5)).unwrap();
        add(name, vec![n, 3], "float32");
    }
    write_npy(
        &dir.join("footprint.npy"),
        &ndarray::Array2::<f32>::from_elem((n, 2), 0.01),
    )
    .unwrap();
    add("footprint", vec![n, 2], "float32");
    for (name, value) in [
        ("focal", 1.0),
        ("radius", 1.0),
        ("near", 1.0),
        ("far", 2.0),
        ("lossmult", 1.0),
    ] {
        write_npy(&dir.join(format!("{name}.npy")), &v1(value)).unwrap();
        add(name, vec![n], "float32");
    }
    write_npy(&dir.join("level.npy"), &ndarray::Array1::from_vec(level)).unwrap();
    add("level", vec![n], "uint8");
    write_npy(
        &dir.join("rgb.npy"),
        &ndarray::Array2::from_shape_vec((n, 3), rgb).unwrap(),
    )
    .unwrap();
    add("rgb", vec![n, 3], "float32");
    let m = SplitManifest {
        format_version: MANIFEST_VERSION,
        split: "test".to_string(),
        source: "fake".to_string(),
        scene: "fake".to_string(),
        mode: "exact".to_string(),
        background: msnerf::config::Background::White,
        near: 2.0,
        far: 6.0,
        ray_shape: Default::default(),
        ndc: None,
        num_rays: n,
        levels: (0..SIZES.len() as u32)
            .map(|l| LevelInfo {
                level: l,
                factor: 1 << l,
                lossmult: (4u32.pow(l)) as f32,
            })
            .collect(),
        images,
        arrays,
        config: serde_json::json!({}),
    };
    write_json(&SplitManifest::path(dir), &m).unwrap();
    // The split must be readable by the real loaders.
    let m = SplitManifest::load(dir).unwrap();
    msnerf::data::manifest::RayTable::load(dir, &m).unwrap();
}

/// Writes an EXR (linear, with A and Z) of the given sRGB pixels.
fn write_linear_exr(path: &Path, w: u32, h: u32, srgb: impl Fn(u32, u32, usize) -> f32) {
    let chan = |c: usize| -> Vec<f32> {
        (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .map(|(x, y)| srgb_to_linear(srgb(x, y, c)))
            .collect()
    };
    let n = (w * h) as usize;
    let channels = vec![
        ExrChannel {
            name: "R",
            values: chan(0),
        },
        ExrChannel {
            name: "G",
            values: chan(1),
        },
        ExrChannel {
            name: "B",
            values: chan(2),
        },
        ExrChannel {
            name: "A",
            values: vec![1.0; n],
        },
        ExrChannel {
            name: "Z",
            values: vec![3.0; n],
        },
    ];
    write_exr(path, w as usize, h as usize, channels).unwrap();
}

/// Fake renders: ground truth + delta(i, j) on every channel, stored linear.
fn write_renders(dir: &Path) {
    std::fs::create_dir_all(dir).unwrap();
    for (i, name) in NAMES.iter().enumerate() {
        for (j, &(w, h)) in SIZES.iter().enumerate() {
            let d = delta(i, j);
            write_linear_exr(&dir.join(format!("{name}_d{j}.exr")), w, h, |x, y, c| {
                gt_pixel(i, x, y, c) + d
            });
        }
    }
}

/// A fake split and its renders in a scratch directory: (guard, split, render, out).
fn fixture(name: &str) -> (Scratch, PathBuf, PathBuf, PathBuf) {
    let root = scratch(name);
    let (split, render, out) = (
        root.join("prep/test"),
        root.join("render"),
        root.join("scores"),
    );
    write_split(&split);
    write_renders(&render);
    (root, split, render, out)
}

/// The sRGB → linear → sRGB round trip in f32 costs ~1e-7 per value, ~1e-4 dB at these δ.
const PSNR_TOL: f64 = 2e-3;

#[test]
fn split_scores_match_closed_form() {
    let (_root, split, render, _) = fixture("closed-form");
    let s = score::score_split(&split, &render, Some("fake-method"), None).unwrap();
    assert_eq!(s.images.len(), NAMES.len() * SIZES.len());
    for im in &s.images {
        let want = closed_form_psnr(im.image, im.level as usize);
        assert!(
            (im.psnr - want).abs() < PSNR_TOL,
            "{} level {}: PSNR {} vs {want}",
            im.name,
            im.level,
            im.psnr
        );
        match im.ssim {
            Some(v) => assert!(
                v > 0.9 && v <= 1.0,
                "{} level {}: SSIM {v}",
                im.name,
                im.level
            ),
            None => assert!(im.width < 11 || im.height < 11),
        }
    }
    assert_eq!(s.levels.len(), SIZES.len());
    for (j, l) in s.levels.iter().enumerate() {
        let want = (0..NAMES.len())
            .map(|i| closed_form_psnr(i, j))
            .sum::<f64>()
            / NAMES.len() as f64;
        assert!(
            (l.psnr - want).abs() < PSNR_TOL,
            "level {j}: mean PSNR {} vs {want}",
            l.psnr
        );
        assert_eq!(l.num_images, NAMES.len());
        assert_eq!(l.factor, 1 << j);
    }
    assert_eq!(s.levels[0].label, "Full");
    assert_eq!(s.levels[2].label, "1/4");
    assert!(s.levels[2].ssim.is_none(), "8×6 is below the SSIM window");
    let want_avg = s.levels.iter().map(|l| l.psnr).sum::<f64>() / s.levels.len() as f64;
    assert!(
        (s.avg.psnr - want_avg).abs() < 1e-12,
        "Avg is the mean of the level means"
    );
    assert!(
        s.avg.ssim.is_none(),
        "Avg SSIM is undefined when a level's is"
    );
    assert_eq!(s.method.as_deref(), Some("fake-method"));
    assert_eq!((s.scene.as_str(), s.split.as_str()), ("fake", "test"));
    assert_eq!(s.images[0].render_file, "r_0_d0.exr");
}

/// With a network, each image's LPIPS is the network's distance of that render and its
/// ground truth; levels below the network's smallest input (VGG-16: 16 px) are undefined,
/// and so is Avg; without one every value is null and the table says n/a.
#[test]
fn split_lpips_is_the_networks_distance_and_na_without_weights() {
    use msnerf::metrics::lpips::{Backbone, LpipsNet};
    let (_root, split, render, _) = fixture("lpips");
    let net = LpipsNet::from_seed(Backbone::Vgg, 1);
    let s = score::score_split(&split, &render, None, Some(&net)).unwrap();
    for im in &s.images {
        if (im.width.min(im.height) as usize) < net.min_side() {
            assert_eq!(im.lpips, None, "{} level {}", im.name, im.level);
            continue;
        }
        let (w, h, pred) = score::read_exr_srgb(&render.join(&im.render_file)).unwrap();
        let gt: Vec<[f32; 3]> = (0..h as u32)
            .flat_map(|y| (0..w as u32).map(move |x| (x, y)))
            .map(|(x, y)| [0, 1, 2].map(|c| gt_pixel(im.image, x, y, c)))
            .collect();
        let want = net.distance(&pred, &gt, w, h).unwrap();
        assert!(want > 0.0);
        assert_eq!(im.lpips, Some(want), "{} level {}", im.name, im.level);
    }
    let level0: Vec<f64> = s
        .images
        .iter()
        .filter(|i| i.level == 0)
        .map(|i| i.lpips.unwrap())
        .collect();
    let mean = level0.iter().sum::<f64>() / level0.len() as f64;
    assert!((s.levels[0].lpips.unwrap() - mean).abs() <= 1e-15);
    assert_eq!(
        (s.levels[1].lpips, s.levels[2].lpips, s.avg.lpips),
        (None, None, None)
    );
    let info = s.lpips.as_ref().unwrap();
    assert_eq!((info.backbone.as_str(), info.random_seed), ("vgg", Some(1)));
    let t = score::markdown_table(&[("m".to_string(), &s)]);
    assert!(t.contains("LPIPS-VGG-16↓ (random weights) Full"), "{t}");
    assert!(
        t.contains(&format!(
            "| {:.4} | — | — | — |",
            s.levels[0].lpips.unwrap()
        )),
        "{t}"
    );

    let none = score::score_split(&split, &render, None, None).unwrap();
    assert!(none.lpips.is_none() && none.avg.lpips.is_none());
    assert!(none.images.iter().all(|i| i.lpips.is_none()));
    assert!(
        score::markdown_table(&[("m".to_string(), &none)]).contains("| n/a | n/a | n/a | n/a |")
    );
    // The rest is unchanged by LPIPS.
    assert_eq!(
        (none.levels[0].psnr, none.avg.ssim),
        (s.levels[0].psnr, s.avg.ssim)
    );
}

#[test]
fn binary_writes_scores_json_and_md() {
    let (_root, split, render, out) = fixture("binary");
    let o = Command::new(env!("CARGO_BIN_EXE_score"))
        .args([
            "--prep".as_ref(),
            split.as_os_str(),
            "--render".as_ref(),
            render.as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
        ])
        .args(["--method", "nerf"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "stdout {stdout}\nstderr {}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        stdout.contains(
            "| Method | PSNR Full | 1/2 | 1/4 | Avg | SSIM Full | 1/2 | 1/4 | Avg \
             | LPIPS↓ Full | 1/2 | 1/4 | Avg |"
        ),
        "{stdout}"
    );
    assert!(stdout.contains("| nerf |"), "{stdout}");
    assert!(stdout.contains("| n/a | n/a | n/a | n/a |"), "{stdout}");
    assert!(stdout.contains("LPIPS n/a: no --lpips-weights"), "{stdout}");
    assert!(
        stdout.contains("scores.json") && stdout.contains("scores.md"),
        "{stdout}"
    );

    let s = score::load_scores(&out.join("scores.json")).unwrap();
    // The file holds what the library computes for the same arguments (to the last ulp or
    // so: serde_json's default float parser is not correctly rounded).
    let lib = score::score_split(&split, &render, Some("nerf"), None).unwrap();
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * a.abs().max(1.0);
    let close_opt = |a: Option<f64>, b: Option<f64>| match (a, b) {
        (Some(a), Some(b)) => close(a, b),
        (a, b) => a == b,
    };
    assert_eq!(
        (&s.method, &s.scene, &s.split, &s.prep, &s.render),
        (&lib.method, &lib.scene, &lib.split, &lib.prep, &lib.render)
    );
    assert_eq!(s.images.len(), lib.images.len());
    for (a, b) in s.images.iter().zip(&lib.images) {
        assert_eq!(
            (&a.name, a.image, a.level, a.width, a.height, &a.render_file),
            (&b.name, b.image, b.level, b.width, b.height, &b.render_file)
        );
        assert!(
            close(a.psnr, b.psnr) && close_opt(a.ssim, b.ssim),
            "{a:?} vs {b:?}"
        );
    }
    for (a, b) in s.levels.iter().zip(&lib.levels) {
        assert_eq!(
            (a.level, a.factor, &a.label, a.num_images),
            (b.level, b.factor, &b.label, b.num_images)
        );
        assert!(
            close(a.psnr, b.psnr) && close_opt(a.ssim, b.ssim),
            "{a:?} vs {b:?}"
        );
    }
    assert!(close(s.avg.psnr, lib.avg.psnr) && close_opt(s.avg.ssim, lib.avg.ssim));
    let md = std::fs::read_to_string(out.join("scores.md")).unwrap();
    assert!(
        md.contains(&score::markdown_table(&[("nerf".to_string(), &s)])),
        "{md}"
    );
    // The JSON carries the documented keys.
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("scores.json")).unwrap()).unwrap();
    for key in [
        "format_version",
        "method",
        "scene",
        "split",
        "prep",
        "render",
        "levels",
        "avg",
        "images",
    ] {
        assert!(v.get(key).is_some(), "scores.json lacks {key}");
    }
    assert!(v["levels"][2]["ssim"].is_null());
    // No temporary files left behind.
    let left: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left.len(), 2, "{left:?}");
}

fn run_score(args: &[&std::ffi::OsStr]) -> (bool, i32, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_score"))
        .args(args)
        .output()
        .unwrap();
    (
        o.status.success(),
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn missing_render_fails_naming_the_file() {
    let (_root, split, render, out) = fixture("missing");
    let gone = render.join("r_1_d1.exr");
    std::fs::remove_file(&gone).unwrap();
    let (ok, code, _, err) = run_score(&[
        "--prep".as_ref(),
        split.as_os_str(),
        "--render".as_ref(),
        render.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    assert!(!ok && code == 1, "exit {code}: {err}");
    assert!(err.starts_with("error: "), "{err}");
    assert!(err.contains(&gone.display().to_string()), "{err}");
    assert!(err.contains("run `render`"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(!out.join("scores.json").exists(), "no scores on failure");
}

#[test]
fn wrong_size_render_fails_naming_the_file() {
    let (_root, split, render, _) = fixture("wrong-size");
    let bad = render.join("r_0_d1.exr");
    write_linear_exr(&bad, 15, 12, |_, _, _| 0.5);
    let e = format!(
        "{:#}",
        score::score_split(&split, &render, None, None).unwrap_err()
    );
    assert!(
        e.contains(&bad.display().to_string()) && e.contains("15×12") && e.contains("16×12"),
        "{e}"
    );
}

#[test]
fn missing_split_and_render_dir_say_which_stage_to_run() {
    let root = scratch("no-split");
    let e = format!(
        "{:#}",
        score::score_split(&root.join("nope"), &root, None, None).unwrap_err()
    );
    assert!(e.contains("manifest.json") && e.contains("prep"), "{e}");
    let (_root2, split, _, _) = fixture("no-render-dir");
    let e = format!(
        "{:#}",
        score::score_split(&split, &root.join("no-render"), None, None).unwrap_err()
    );
    assert!(e.contains("no-render") && e.contains("run `render`"), "{e}");
}

#[test]
fn pair_mode_prints_the_right_psnr() {
    let root = scratch("pair");
    let (w, h) = (20u32, 16u32);
    // Ground truth: RGBA PNG, some pixels half or fully transparent (composited over white).
    let mut rgba = Vec::new();
    let mut composite = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let a: u8 = match (x + y) % 5 {
                0 => 0,
                1 => 128,
                _ => 255,
            };
            let rgb = [
                (x * 9 + 30) as u8,
                (y * 11 + 20) as u8,
                ((x + y) * 4 + 40) as u8,
            ];
            rgba.extend_from_slice(&[rgb[0], rgb[1], rgb[2], a]);
            let af = a as f32 / 255.0;
            composite.push(rgb.map(|v| v as f32 / 255.0 * af + (1.0 - af)));
        }
    }
    let gt = root.join("gt.png");
    write_png_rgba8(&gt, w, h, &rgba).unwrap();
    // Prediction: the composite − δ (stays in [0, 1]), stored linear.
    let d = 1.0 / 64.0;
    let pred = root.join("pred.exr");
    write_linear_exr(&pred, w, h, |x, y, c| {
        composite[(y * w + x) as usize][c] - d
    });
    let (ok, _, out, err) = run_score(&[
        "--pred".as_ref(),
        pred.as_os_str(),
        "--gt".as_ref(),
        gt.as_os_str(),
    ]);
    assert!(ok, "{err}");
    let psnr: f64 = out
        .lines()
        .find_map(|l| l.strip_prefix("PSNR "))
        .and_then(|l| l.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no PSNR line in {out}"));
    let want = -20.0 * (d as f64).log10();
    assert!(
        (psnr - want).abs() < PSNR_TOL,
        "PSNR {psnr} vs closed form {want}\n{out}"
    );
    assert!(out.lines().any(|l| l.starts_with("SSIM 0.9")), "{out}");

    // Over black the transparent pixels differ: a much lower PSNR.
    let (ok, _, out_black, _) = run_score(&[
        "--pred".as_ref(),
        pred.as_os_str(),
        "--gt".as_ref(),
        gt.as_os_str(),
        "--bg".as_ref(),
        "black".as_ref(),
    ]);
    assert!(ok && out_black != out, "{out_black}");

    // Library result agrees with the printed one.
    let s = score::score_pair(&pred, &gt, 1.0, None).unwrap();
    assert!((s.psnr - psnr).abs() < 1e-5);

    // Size mismatch: a clear error naming both files, exit 1.
    let small = root.join("small.exr");
    write_linear_exr(&small, 10, 8, |_, _, _| 0.5);
    let (ok, code, _, err) = run_score(&[
        "--pred".as_ref(),
        small.as_os_str(),
        "--gt".as_ref(),
        gt.as_os_str(),
    ]);
    assert!(
        !ok && code == 1
            && err.contains("small.exr")
            && err.contains("gt.png")
            && err.contains("sizes must match"),
        "{err}"
    );
    // A missing file: named.
    let (ok, code, _, err) = run_score(&[
        "--pred".as_ref(),
        root.join("nope.exr").as_os_str(),
        "--gt".as_ref(),
        gt.as_os_str(),
    ]);
    assert!(
        !ok && code == 1 && err.contains("nope.exr") && !err.contains("panicked"),
        "{err}"
    );
}

#[test]
fn scores_json_round_trips_infinite_psnr() {
    let s = Scores {
        format_version: score::SCORES_VERSION,
        method: None,
        scene: "s".into(),
        split: "test".into(),
        prep: "p".into(),
        render: "r".into(),
        levels: vec![LevelScore {
            level: 0,
            factor: 1,
            label: "Full".into(),
            num_images: 1,
            psnr: f64::INFINITY,
            ssim: Some(1.0),
            lpips: None,
            background_off_fraction: Some(0.25),
        }],
        avg: MetricPair {
            psnr: f64::INFINITY,
            ssim: Some(1.0),
            lpips: None,
        },
        lpips: None,
        images: vec![ImageScore {
            image: 0,
            name: "r_0".into(),
            level: 0,
            width: 11,
            height: 11,
            render_file: "r_0_d0.exr".into(),
            psnr: f64::INFINITY,
            ssim: Some(1.0),
            lpips: Some(0.0),
            background_pixels: Some(8),
            background_off: Some(2),
        }],
        background_threshold: Some(0.1),
    };
    let dir = scratch("inf");
    let (json, md) = score::write_scores(&dir, &s).unwrap();
    assert!(std::fs::read_to_string(&json)
        .unwrap()
        .contains("\"psnr\": \"inf\""));
    assert_eq!(score::load_scores(&json).unwrap(), s);
    assert!(std::fs::read_to_string(md)
        .unwrap()
        .contains("| r | inf | inf | 1.0000 | 1.0000 |"));
}

#[test]
fn markdown_table_has_the_study_layout() {
    let level = |l: u32, psnr: f64, ssim: f64| LevelScore {
        level: l,
        factor: 1 << l,
        label: score::level_label(1 << l),
        num_images: 1,
        psnr,
        ssim: Some(ssim),
        lpips: (l < 3).then_some(0.25 + l as f64 / 8.0),
        background_off_fraction: None,
    };
    let mk = |levels: Vec<LevelScore>, lpips: Option<score::LpipsInfo>| {
        let n = levels.len() as f64;
        Scores {
            format_version: 1,
            method: None,
            scene: "s".into(),
            split: "test".into(),
            prep: "p".into(),
            render: "r".into(),
            avg: MetricPair {
                psnr: levels.iter().map(|l| l.psnr).sum::<f64>() / n,
                ssim: Some(levels.iter().map(|l| l.ssim.unwrap()).sum::<f64>() / n),
                lpips: levels
                    .iter()
                    .map(|l| l.lpips)
                    .sum::<Option<f64>>()
                    .map(|s| s / n),
            },
            levels,
            lpips,
            images: vec![],
            background_threshold: None,
        }
    };
    let alex = score::LpipsInfo {
        backbone: "alex".into(),
        weights: "data/lpips/alex.npz".into(),
        random_seed: None,
    };
    let a = mk(
        (0..4)
            .map(|l| level(l, 30.0 + l as f64, 0.9 + l as f64 / 100.0))
            .collect(),
        Some(alex.clone()),
    );
    let b = mk(vec![level(0, 31.1964, 0.94981)], None);
    let t = score::markdown_table(&[("NeRF".to_string(), &a), ("mip|nerf".to_string(), &b)]);
    let lines: Vec<&str> = t.lines().collect();
    assert_eq!(
        lines[0],
        "| Method | PSNR Full | 1/2 | 1/4 | 1/8 | Avg | SSIM Full | 1/2 | 1/4 | 1/8 | Avg \
         | LPIPS-AlexNet↓ Full | 1/2 | 1/4 | 1/8 | Avg |"
    );
    assert_eq!(lines[1], format!("|---|{}", "---:|".repeat(15)));
    assert_eq!(
        lines[2],
        "| NeRF | 30.000 | 31.000 | 32.000 | 33.000 | 31.500 | 0.9000 | 0.9100 | 0.9200 | 0.9300 \
         | 0.9150 | 0.2500 | 0.3750 | 0.5000 | — | — |"
    );
    assert_eq!(
        lines[3],
        "| mip\\|nerf | 31.196 | — | — | — | 31.196 | 0.9498 | — | — | — | 0.9498 \
         | n/a | n/a | n/a | n/a | n/a |"
    );
    assert_eq!(lines.len(), 4);
    // Random weights and a second backbone are named in the header.
    let random = score::LpipsInfo {
        random_seed: Some(1),
        ..alex.clone()
    };
    let c = mk(vec![level(0, 30.0, 0.9)], Some(random));
    let t = score::markdown_table(&[("x".to_string(), &c)]);
    assert!(
        t.starts_with(
            "| Method | PSNR Full | Avg | SSIM Full | Avg | \
             LPIPS-AlexNet↓ (random weights) Full | Avg |"
        ),
        "{t}"
    );
    let vgg = score::LpipsInfo {
        backbone: "vgg".into(),
        ..alex
    };
    let d = mk(vec![level(0, 30.0, 0.9)], Some(vgg));
    let t = score::markdown_table(&[("x".to_string(), &d)]);
    assert!(t.contains("| LPIPS-VGG-16↓ Full | Avg |"), "{t}");
    let t = score::markdown_table(&[("x".to_string(), &a), ("y".to_string(), &d)]);
    assert!(t.contains("| LPIPS↓ Full |"), "mixed backbones: {t}");
}
