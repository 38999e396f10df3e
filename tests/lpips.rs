//! Tests of `msnerf::metrics::lpips` against the `lpips` package (0.1.4): reference values
//! computed by the package on the committed image pairs with seeded random weights, which
//! this code regenerates from the same formula (`pipelines/lpips/make_reference.py` made
//! both the pairs and `tests/reference/lpips_reference.json`); and the weights file's checks.

use msnerf::io::image::read_png;
use msnerf::metrics::lpips::{self, Backbone, LpipsNet, Parameter};
use ndarray::{Array1, ArrayD, IxDyn};
use ndarray_npy::NpzWriter;
use serde_json::Value;
use std::path::{Path, PathBuf};

mod common;

const TOLERANCE: f64 = 1e-5;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn reference() -> Value {
    let path = root().join("tests/reference/lpips_reference.json");
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

fn backbones() -> [(Backbone, &'static str); 2] {
    [(Backbone::Alex, "alex"), (Backbone::Vgg, "vgg")]
}

/// A fixture PNG as (width, height, RGB in [0, 1]), read as `score` reads images.
fn fixture(name: &str) -> (usize, usize, Vec<[f32; 3]>) {
    let img = read_png(&root().join("tests/fixtures/lpips").join(name)).unwrap();
    let px = img.pixels.iter().map(|p| [p[0], p[1], p[2]]).collect();
    (img.width as usize, img.height as usize, px)
}

fn pair(reference: &Value, name: &str) -> (usize, usize, Vec<[f32; 3]>, Vec<[f32; 3]>) {
    let f = &reference["fixtures"][name];
    let (w, h, a) = fixture(f["a"].as_str().unwrap());
    let (wb, hb, b) = fixture(f["b"].as_str().unwrap());
    assert_eq!((w, h), (wb, hb), "{name}");
    (w, h, a, b)
}

fn rel(got: f64, want: f64) -> f64 {
    (got - want).abs() / want.abs()
}

fn seed(reference: &Value) -> u64 {
    reference["seed"].as_u64().unwrap()
}

/// Deterministic noise image in [0, 1) (8-bit levels).
fn noise(w: usize, h: usize, mut s: u64) -> Vec<[f32; 3]> {
    let mut next = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 56) as f32 / 256.0
    };
    (0..w * h).map(|_| [next(), next(), next()]).collect()
}

// ------------------------------------------------ agreement with the package

/// The regenerated weights are the exported file's, bit for bit: same names, shapes and
/// checksums as the arrays the script wrote to its .npz and read back.
#[test]
fn seeded_weights_equal_the_exported_file() {
    let r = reference();
    for (b, key) in backbones() {
        let arrays = r["backbones"][key]["arrays"].as_object().unwrap();
        let params = lpips::seeded_parameters(b, seed(&r));
        let mut names: Vec<&str> = params.iter().map(|p| p.name.as_str()).collect();
        names.extend(["scaling.shift", "scaling.scale"]);
        let mut file_names: Vec<&str> = arrays.keys().map(String::as_str).collect();
        names.sort_unstable();
        file_names.sort_unstable();
        assert_eq!(names, file_names, "{key}: the exported file's arrays");
        for p in &params {
            let a = &arrays[&p.name];
            let shape: Vec<usize> = a["shape"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_u64().unwrap() as usize)
                .collect();
            assert_eq!(p.shape, shape, "{key} {}", p.name);
            let first: Vec<f32> = a["first"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap() as f32)
                .collect();
            assert_eq!(p.values[..3], first[..], "{key} {}: first values", p.name);
            assert_eq!(
                format!("{:016x}", lpips::bits_checksum(&p.values)),
                a["checksum"].as_str().unwrap(),
                "{key} {}: checksum of the bits",
                p.name
            );
        }
        let shift = &arrays["scaling.shift"]["checksum"];
        assert_eq!(
            format!("{:016x}", lpips::bits_checksum(&lpips::SHIFT)),
            shift.as_str().unwrap()
        );
    }
}

/// LPIPS and each of its five layer terms agree with the package's float64 values to 1e-5
/// relative on every pair it can take (all differences are printed before the check, so a
/// failure shows how far off every term is).
#[test]
fn agrees_with_the_lpips_package() {
    let r = reference();
    let mut failures = Vec::new();
    for (b, key) in backbones() {
        let net = LpipsNet::from_seed(b, seed(&r));
        let mut worst: (f64, String) = (0.0, String::new());
        let pairs = r["backbones"][key]["pairs"].as_object().unwrap();
        assert!(pairs.len() >= 5);
        for (name, want) in pairs {
            let (w, h, a, bimg) = pair(&r, name);
            if let Some(err) = want.get("error") {
                let got = net.distance(&a, &bimg, w, h);
                assert!(
                    got.is_err(),
                    "{key} {name}: the package fails ({err}), this gave {got:?}"
                );
                continue;
            }
            let layers = net.distance_layers(&a, &bimg, w, h).unwrap();
            let total = net.distance(&a, &bimg, w, h).unwrap();
            let want_total = want["lpips"].as_f64().unwrap();
            if want_total == 0.0 {
                assert_eq!(total, 0.0, "{key} {name}");
                continue;
            }
            let want_layers = want["layers"].as_array().unwrap();
            let mut terms: Vec<(String, f64, f64)> = layers
                .iter()
                .zip(want_layers)
                .enumerate()
                .map(|(l, (g, w))| (format!("layer {}", l + 1), *g, w.as_f64().unwrap()))
                .collect();
            terms.push(("total".into(), total, want_total));
            for (term, got, want) in terms {
                let e = rel(got, want);
                println!(
                    "{key} {name} {w}x{h} {term}: {got:.12e} vs {want:.12e}, relative {e:.2e}"
                );
                if e > TOLERANCE {
                    failures.push(format!("{key} {name} {term}: relative {e:.2e}"));
                }
                if e > worst.0 {
                    worst = (e, format!("{name} {term}"));
                }
            }
            let e32 = rel(want["lpips_float32"].as_f64().unwrap(), want_total);
            println!("{key} {name}: the package in float32 is {e32:.2e} from its float64");
        }
        println!(
            "{key}: largest relative difference {:.2e} ({})",
            worst.0, worst.1
        );
    }
    assert!(
        failures.is_empty(),
        "beyond {TOLERANCE:e} relative:\n{}",
        failures.join("\n")
    );
}

/// The smallest input matches the package's (found by trying sizes there), and below it the
/// distance is an error naming the sizes, never a panic.
#[test]
fn smallest_input_is_the_packages_and_below_it_is_an_error() {
    let r = reference();
    for (b, key) in backbones() {
        let min = r["backbones"][key]["min_side"].as_u64().unwrap() as usize;
        let net = LpipsNet::from_seed(b, 3);
        assert_eq!(net.min_side(), min, "{key}");
        let ok = noise(min, min, 1);
        assert!(net.distance(&ok, &noise(min, min, 2), min, min).unwrap() > 0.0);
        for (w, h) in [(min - 1, min), (min, min - 1), (1, 1), (0, 0)] {
            let e = net
                .distance(&noise(w, h, 1), &noise(w, h, 2), w, h)
                .unwrap_err()
                .to_string();
            assert!(
                e.contains(&format!("at least {min}×{min}")) && e.contains(&format!("{w}×{h}")),
                "{key} {w}×{h}: {e}"
            );
        }
    }
}

#[test]
fn identical_images_give_exactly_zero_and_the_distance_is_symmetric() {
    for (b, key) in backbones() {
        let net = LpipsNet::from_seed(b, 11);
        let (w, h) = (67, 45);
        let (x, y) = (noise(w, h, 5), noise(w, h, 6));
        assert_eq!(net.distance(&x, &x, w, h).unwrap(), 0.0, "{key}");
        let d = net.distance(&x, &y, w, h).unwrap();
        assert!(d > 0.0, "{key}");
        assert_eq!(
            d.to_bits(),
            net.distance(&y, &x, w, h).unwrap().to_bits(),
            "{key}"
        );
    }
}

#[test]
fn bad_images_are_errors() {
    let net = LpipsNet::from_seed(Backbone::Alex, 1);
    let x = noise(40, 40, 1);
    let e = net
        .distance(&x, &x[..1599], 40, 40)
        .unwrap_err()
        .to_string();
    assert!(e.contains("1599 pixels") && e.contains("40×40"), "{e}");
    let mut nan = x.clone();
    nan[7][1] = f32::NAN;
    let e = net.distance(&x, &nan, 40, 40).unwrap_err().to_string();
    assert!(e.contains("non-finite"), "{e}");
}

// ------------------------------------------------ the weights file

/// Writes a weights file as `pipelines/lpips/lpips_weights.py` does: `meta` (JSON bytes),
/// the ScalingLayer constants and one float32 array per parameter.
fn write_npz(path: &Path, meta: &str, params: &[Parameter]) {
    let f = std::fs::File::create(path).unwrap();
    let mut npz = NpzWriter::new(f);
    npz.add_array("meta.npy", &Array1::from(meta.as_bytes().to_vec()))
        .unwrap();
    npz.add_array("scaling.shift.npy", &Array1::from(lpips::SHIFT.to_vec()))
        .unwrap();
    npz.add_array("scaling.scale.npy", &Array1::from(lpips::SCALE.to_vec()))
        .unwrap();
    for p in params {
        let a = ArrayD::from_shape_vec(IxDyn(&p.shape), p.values.clone()).unwrap();
        npz.add_array(format!("{}.npy", p.name), &a).unwrap();
    }
    npz.finish().unwrap();
}

fn meta(backbone: &str, seed: u64) -> String {
    format!(
        "{{\"format\": \"msnerf-lpips\", \"version\": 1, \"backbone\": \"{backbone}\", \
         \"weights\": \"random\", \"seed\": {seed}, \"lpips\": \"0.1.4\"}}"
    )
}

/// A file holding the seeded weights gives the same distances as the formula, bit for bit.
#[test]
fn a_weights_file_loads_to_the_same_network() {
    let dir = common::temp_dir("load");
    let r = reference();
    let (w, h, a, b) = pair(&r, "p75x53");
    for (bb, key) in backbones() {
        let path = dir.join(format!("{key}.npz"));
        let mut params = lpips::seeded_parameters(bb, 9);
        params.reverse(); // the file's order does not matter
        write_npz(&path, &meta(key, 9), &params);
        let net = LpipsNet::load(&path).unwrap();
        assert_eq!(net.backbone(), bb);
        assert_eq!(net.random_seed(), Some(9));
        let want = LpipsNet::from_seed(bb, 9).distance(&a, &b, w, h).unwrap();
        assert_eq!(
            net.distance(&a, &b, w, h).unwrap().to_bits(),
            want.to_bits()
        );
        assert_eq!(LpipsNet::load_as(&path, bb).unwrap().backbone(), bb);
    }
}

fn load_err(path: &Path, expected: Option<Backbone>) -> String {
    match expected {
        Some(b) => LpipsNet::load_as(path, b),
        None => LpipsNet::load(path),
    }
    .err()
    .map(|e| format!("{e:#}"))
    .expect("loading must fail")
}

#[test]
fn wrong_weights_files_are_clear_errors() {
    let dir = common::temp_dir("wrong");
    let alex = lpips::seeded_parameters(Backbone::Alex, 1);
    let file = |name: &str| dir.join(name);

    // A missing array: named, with its expected shape.
    let path = file("missing.npz");
    let without: Vec<Parameter> = alex
        .iter()
        .filter(|p| p.name != "conv3.weight")
        .cloned()
        .collect();
    write_npz(&path, &meta("alex", 1), &without);
    let e = load_err(&path, None);
    assert!(
        e.contains("missing.npz") && e.contains("'conv3.weight'") && e.contains("[384, 192, 3, 3]"),
        "{e}"
    );

    // A wrong shape: the array, the shape found and the one expected.
    let path = file("shape.npz");
    let mut reshaped = alex.clone();
    let p = reshaped
        .iter_mut()
        .find(|p| p.name == "lin2.weight")
        .unwrap();
    p.shape = vec![192, 1, 1, 1];
    write_npz(&path, &meta("alex", 1), &reshaped);
    let e = load_err(&path, None);
    assert!(
        e.contains("shape.npz")
            && e.contains("'lin2.weight'")
            && e.contains("[192, 1, 1, 1]")
            && e.contains("[1, 192, 1, 1]"),
        "{e}"
    );

    // The other backbone's file, asked for as AlexNet.
    let path = file("vgg.npz");
    write_npz(
        &path,
        &meta("vgg", 1),
        &lpips::seeded_parameters(Backbone::Vgg, 1),
    );
    let e = load_err(&path, Some(Backbone::Alex));
    assert!(
        e.contains("vgg.npz") && e.contains("VGG-16") && e.contains("expected AlexNet"),
        "{e}"
    );
    // VGG arrays under an AlexNet meta: the first AlexNet array is missing.
    let path = file("mixed.npz");
    write_npz(
        &path,
        &meta("alex", 1),
        &lpips::seeded_parameters(Backbone::Vgg, 1),
    );
    let e = load_err(&path, None);
    assert!(
        e.contains("mixed.npz") && e.contains("'conv1.weight'") && e.contains("VGG-16 arrays"),
        "{e}"
    );
    // An array of neither network.
    let path = file("extra.npz");
    let mut extra = alex.clone();
    extra.push(Parameter {
        name: "conv6.weight".into(),
        shape: vec![2],
        values: vec![0.0; 2],
    });
    write_npz(&path, &meta("alex", 1), &extra);
    let e = load_err(&path, None);
    assert!(
        e.contains("extra.npz") && e.contains("'conv6.weight'"),
        "{e}"
    );

    // A float64 array.
    let path = file("f64.npz");
    {
        let f = std::fs::File::create(&path).unwrap();
        let mut npz = NpzWriter::new(f);
        npz.add_array("meta.npy", &Array1::from(meta("alex", 1).into_bytes()))
            .unwrap();
        npz.add_array("scaling.shift.npy", &Array1::from(lpips::SHIFT.to_vec()))
            .unwrap();
        npz.add_array("scaling.scale.npy", &Array1::from(lpips::SCALE.to_vec()))
            .unwrap();
        for p in &alex {
            let v: Vec<f64> = p.values.iter().map(|&v| v as f64).collect();
            let a = ArrayD::from_shape_vec(IxDyn(&p.shape), v).unwrap();
            npz.add_array(format!("{}.npy", p.name), &a).unwrap();
        }
        npz.finish().unwrap();
    }
    let e = load_err(&path, None);
    assert!(e.contains("f64.npz") && e.contains("float32"), "{e}");

    // Not an LPIPS file: no meta; a checkpoint-like meta; not a zip; no file.
    let path = file("nometa.npz");
    {
        let mut npz = NpzWriter::new(std::fs::File::create(&path).unwrap());
        npz.add_array("x.npy", &Array1::from(vec![1f32])).unwrap();
        npz.finish().unwrap();
    }
    let e = load_err(&path, None);
    assert!(e.contains("nometa.npz") && e.contains("'meta'"), "{e}");
    let path = file("format.npz");
    write_npz(
        &path,
        r#"{"format": "msnerf-checkpoint", "version": 1, "backbone": "alex"}"#,
        &alex,
    );
    let e = load_err(&path, None);
    assert!(
        e.contains("format.npz") && e.contains("msnerf-lpips"),
        "{e}"
    );
    let path = file("garbage.npz");
    std::fs::write(&path, b"not a zip file").unwrap();
    let e = load_err(&path, None);
    assert!(e.contains("garbage.npz") && e.contains(".npz"), "{e}");
    let e = load_err(&file("absent.npz"), None);
    assert!(
        e.contains("absent.npz") && e.contains("make lpips-weights"),
        "{e}"
    );

    // Wrong ScalingLayer constants (another lpips version).
    let path = file("scaling.npz");
    {
        let mut npz = NpzWriter::new(std::fs::File::create(&path).unwrap());
        npz.add_array("meta.npy", &Array1::from(meta("alex", 1).into_bytes()))
            .unwrap();
        npz.add_array("scaling.shift.npy", &Array1::from(vec![0f32; 3]))
            .unwrap();
        npz.add_array("scaling.scale.npy", &Array1::from(lpips::SCALE.to_vec()))
            .unwrap();
        for p in &alex {
            let a = ArrayD::from_shape_vec(IxDyn(&p.shape), p.values.clone()).unwrap();
            npz.add_array(format!("{}.npy", p.name), &a).unwrap();
        }
        npz.finish().unwrap();
    }
    let e = load_err(&path, None);
    assert!(
        e.contains("scaling.npz") && e.contains("'scaling.shift'"),
        "{e}"
    );
}

/// The files `lpips_weights.py --random-seed` wrote hold exactly the formula's weights.
/// Needs the Python exporter, so it is not part of `make test`:
///   python3 pipelines/lpips/lpips_weights.py --net alex --random-seed 1 --out DIR/alex.npz
///   (and vgg), then MSNERF_LPIPS_EXPORTED=DIR cargo test --release --test lpips -- --ignored
#[test]
#[ignore]
fn python_exported_random_files_equal_the_formula() {
    let dir = PathBuf::from(
        std::env::var("MSNERF_LPIPS_EXPORTED").expect("set MSNERF_LPIPS_EXPORTED to the folder"),
    );
    let r = reference();
    let (w, h, a, b) = pair(&r, "p208x176");
    for (bb, key) in backbones() {
        let net = LpipsNet::load_as(&dir.join(format!("{key}.npz")), bb).unwrap();
        let seed = net.random_seed().expect("a random-weights file");
        let want = LpipsNet::from_seed(bb, seed)
            .distance(&a, &b, w, h)
            .unwrap();
        assert_eq!(
            net.distance(&a, &b, w, h).unwrap().to_bits(),
            want.to_bits()
        );
    }
}

/// Not a test but the cost measurement of docs/lpips.md: the time of one distance between two
/// 800×800 images per backbone (seeded weights; the cost does not depend on them), on the
/// rayon pool of this process (RAYON_NUM_THREADS). Run by hand:
///   cargo test --release --test lpips -- --ignored --nocapture cost_of_800x800
#[test]
#[ignore]
fn cost_of_800x800() {
    let (w, h) = (800, 800);
    let (a, b) = (noise(w, h, 1), noise(w, h, 2));
    for (bb, key) in backbones() {
        let net = LpipsNet::from_seed(bb, 1);
        let mut times = Vec::new();
        for _ in 0..3 {
            let t = std::time::Instant::now();
            let d = net.distance(&a, &b, w, h).unwrap();
            times.push(t.elapsed().as_secs_f64());
            assert!(d.is_finite() && d > 0.0);
        }
        println!(
            "{key}: 800x800 pair in {:.3} s (best of 3; all {times:.3?}), {} threads",
            times.iter().cloned().fold(f64::INFINITY, f64::min),
            rayon::current_num_threads()
        );
    }
}

/// `score --pred --gt --lpips-weights` prints the package's LPIPS for a fixture pair (to
/// its 6 printed decimals); a missing weights file is an error naming the flag and file.
#[test]
fn score_pair_mode_prints_the_packages_lpips() {
    let dir = common::temp_dir("pair");
    let r = reference();
    let weights = dir.join("alex.npz");
    write_npz(
        &weights,
        &meta("alex", seed(&r)),
        &lpips::seeded_parameters(Backbone::Alex, seed(&r)),
    );
    let fx = root().join("tests/fixtures/lpips");
    let run = |pred: &str, gt: &str, weights: &Path| {
        std::process::Command::new(env!("CARGO_BIN_EXE_score"))
            .arg("--pred")
            .arg(fx.join(pred))
            .arg("--gt")
            .arg(fx.join(gt))
            .arg("--lpips-weights")
            .arg(weights)
            .output()
            .unwrap()
    };
    let o = run("p208x176_a.png", "p208x176_b.png", &weights);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{out}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let line = out.lines().find(|l| l.starts_with("LPIPS ")).unwrap();
    let got: f64 = line.split_whitespace().nth(1).unwrap().parse().unwrap();
    let want = r["backbones"]["alex"]["pairs"]["p208x176"]["lpips"]
        .as_f64()
        .unwrap();
    assert!((got - want).abs() <= 5e-7, "{line} vs the package's {want}");
    assert!(
        line.contains("AlexNet") && line.contains("RANDOM"),
        "{line}"
    );
    // Below AlexNet's smallest input: n/a, not a failure.
    let o = run("p20x16_a.png", "p20x16_b.png", &weights);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success() && out.contains("LPIPS n/a (images smaller than 31 px"),
        "{out}"
    );
    // A missing weights file.
    let o = run("p20x16_a.png", "p20x16_b.png", &dir.join("nope.npz"));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.code() == Some(1)
            && err.contains("--lpips-weights")
            && err.contains("nope.npz")
            && !err.contains("panicked"),
        "{err}"
    );
}
