//! Helpers shared by the integration tests: scratch directories, running stage binaries,
//! the f32 spacing and worst-case arguments of the sine and cosine tests, and synthetic
//! Blender-layout datasets ([`fixture`]).
#![allow(dead_code)]

pub mod fixture;

use std::path::{Path, PathBuf};
use std::process::Command;

/// A fresh, empty directory for one test, removed when dropped (also when the test fails).
pub struct TempDir(pub PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

impl std::ops::Deref for TempDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

/// `$TMPDIR/msnerf-test-<test file>-<tag>-<pid>`, empty.
pub fn temp_dir(tag: &str) -> TempDir {
    let d = std::env::temp_dir().join(format!(
        "msnerf-test-{}-{tag}-{}",
        env!("CARGO_CRATE_NAME"),
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    TempDir(d)
}

/// A path as a command-line argument.
pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Runs a stage binary that must succeed and not panic; returns stdout + stderr.
pub fn ok(bin: &str, args: &[&str]) -> String {
    let out = Command::new(bin)
        .args(args)
        .output()
        .expect("stage binary runs");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{bin} {args:?} failed:\n{text}");
    assert!(!text.contains("panicked"), "{bin} panicked:\n{text}");
    text
}

/// Runs a stage binary that must fail: checks the exit code, that it did not panic, and
/// that its stderr mentions each of `must_mention`; returns the stderr.
pub fn fails(bin: &str, args: &[&str], must_mention: &[&str]) -> String {
    let out = Command::new(bin)
        .args(args)
        .output()
        .expect("stage binary runs");
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "{bin} {args:?} should fail");
    assert!(!err.contains("panicked"), "{bin} panicked: {err}");
    for m in must_mention {
        assert!(err.contains(m), "error should mention {m:?}: {err}");
    }
    err
}

/// Copies a directory tree (a prepared dataset, a run) so that a test can corrupt the copy.
pub fn copy_dir(from: &Path, to: &Path) {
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

/// The train binary's arguments for `method` with the `tiny` preset on `prep` into `out`,
/// without a progress bar, `extra` flags appended.
pub fn tiny_train_args<'a>(
    prep: &'a Path,
    out: &'a Path,
    method: &'a str,
    extra: &[&'a str],
) -> Vec<&'a str> {
    let mut args = vec![
        "--prep",
        s(prep),
        "--out",
        s(out),
        "--method",
        method,
        "--preset",
        "tiny",
        "--no-progress",
    ];
    args.extend_from_slice(extra);
    args
}

/// Trains `method` with the `tiny` preset for `iterations` on `prep` into `out` (the train
/// binary, which must succeed); `extra` flags are appended. Returns its output.
pub fn train_tiny(
    prep: &Path,
    out: &Path,
    method: &str,
    iterations: usize,
    extra: &[&str],
) -> String {
    let iterations = iterations.to_string();
    let mut flags = vec!["--iterations", iterations.as_str()];
    flags.extend_from_slice(extra);
    ok(
        env!("CARGO_BIN_EXE_train"),
        &tiny_train_args(prep, out, method, &flags),
    )
}

/// Trains NeRF with the `tiny` preset on `prep` into `out`, `extra` flags appended: the
/// train binary must fail, mentioning each of `must_mention` ([`fails`]).
pub fn train_tiny_fails(prep: &Path, out: &Path, extra: &[&str], must_mention: &[&str]) -> String {
    let args = tiny_train_args(prep, out, "nerf", extra);
    fails(env!("CARGO_BIN_EXE_train"), &args, must_mention)
}

/// Renders `split` with the checkpoint of the run directory `run` into `out` (the render
/// binary, which must succeed); returns its output.
pub fn render(run: &Path, split: &Path, out: &Path) -> String {
    let ckpt = run.join("checkpoint.npz");
    let args = [
        "--checkpoint",
        s(&ckpt),
        "--split",
        s(split),
        "--out",
        s(out),
        "--no-progress",
    ];
    ok(env!("CARGO_BIN_EXE_render"), &args)
}

/// The embedded scene rendered small by `synth` and prepared by `prep`, in `dir/data` and
/// `dir/prep`: `size`² pixels, `views` = [train, val, test], `spp` samples a pixel.
/// Returns the prep directory.
pub fn tiny_scene(dir: &Path, size: u32, views: [u32; 3], spp: u32) -> PathBuf {
    let (data, prep) = (dir.join("data"), dir.join("prep"));
    let (size, [train, val, test], spp) = (
        size.to_string(),
        views.map(|v| v.to_string()),
        spp.to_string(),
    );
    let synth = [
        "--scene",
        "checkers",
        "--out",
        s(&data),
        "--width",
        &size,
        "--height",
        &size,
        "--n-train",
        &train,
        "--n-val",
        &val,
        "--n-test",
        &test,
        "--spp",
        &spp,
    ];
    ok(env!("CARGO_BIN_EXE_synth"), &synth);
    prep_embedded(&data, &prep);
    prep
}

/// `prep` of the embedded scene's dataset `data` into `prep` (which must succeed).
pub fn prep_embedded(data: &Path, prep: &Path) -> String {
    let args = [
        "--data",
        s(data),
        "--out",
        s(prep),
        "--scene",
        "checkers",
        "--no-progress",
    ];
    ok(env!("CARGO_BIN_EXE_prep"), &args)
}

/// Trains `method` on the embedded scene with the fixture preset
/// `tests/fixtures/presets/<preset>.toml` (a backbone's own budget), asserts that the run
/// did not collapse, skipped no step and ends every scale's validation PSNR more than
/// `margin_db` above the background-only PSNR, then renders the test split from the
/// checkpoint (which must rebuild the backbone it records).
pub fn assert_backbone_trains_and_renders(preset: &str, method: &str, margin_db: f64) {
    let dir = temp_dir(&format!("{preset}-train"));
    let (data, prep, run) = (dir.join("data"), dir.join("prep"), dir.join("run"));
    ok(
        env!("CARGO_BIN_EXE_synth"),
        &["--scene", "checkers", "--out", s(&data)],
    );
    prep_embedded(&data, &prep);
    let preset_file = format!(
        "{}/tests/fixtures/presets/{preset}.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    ok(
        env!("CARGO_BIN_EXE_train"),
        &[
            "--prep",
            s(&prep),
            "--out",
            s(&run),
            "--method",
            method,
            "--preset",
            &preset_file,
            "--no-progress",
        ],
    );
    let text = std::fs::read_to_string(run.join("train_summary.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["collapsed"], false);
    assert_eq!(v["skipped_steps"], 0);
    let val = v["val_psnr"].as_array().unwrap();
    let bg = v["background_psnr"].as_array().unwrap();
    for (l, (p, b)) in val.iter().zip(bg).enumerate() {
        let (p, b) = (p.as_f64().unwrap(), b.as_f64().unwrap());
        eprintln!("{preset}, level {l}: val PSNR {p:.2}, background only {b:.2}");
        assert!(
            p > b + margin_db,
            "{preset}, level {l}: PSNR {p:.2} vs background {b:.2}"
        );
    }
    let out = dir.join("render");
    render(&run, &prep.join("test"), &out);
    assert!(std::fs::read_dir(&out).unwrap().count() > 0);
}

/// The spacing of f32 values at magnitude |v| (subnormal spacing below the normal range).
pub fn ulp_f32(v: f64) -> f64 {
    let a = v.abs();
    if a < f32::MIN_POSITIVE as f64 {
        2f64.powi(-149)
    } else {
        2f64.powi(a.log2().floor() as i32 - 23)
    }
}

/// `count` triples of f32 arguments at multiples m·π/2 up to 6.8e8·π/2 (the range
/// reduction's worst cases): the nearest f32, the next one up, and the nearest's negative.
pub fn near_half_pi_multiples(count: u64) -> Vec<f32> {
    let mut x = Vec::new();
    for k in 0..count {
        let m = (k * k * 7919 + k) as f64 % 6.8e8;
        let near = (m * std::f64::consts::FRAC_PI_2) as f32;
        x.extend([near, f32::from_bits(near.to_bits() + 1), -near]);
    }
    x
}

/// Every entry of a checkpoint but its metadata (which holds wall-clock seconds), as bits:
/// the float32 weights and moments, and the occupancy grid's bytes.
pub fn checkpoint_bits(ckpt: &Path) -> Vec<(String, Vec<u32>)> {
    use ndarray::Array1;
    let mut npz = ndarray_npy::NpzReader::new(std::fs::File::open(ckpt).unwrap()).unwrap();
    let mut names = npz.names().unwrap();
    names.sort();
    let mut out = Vec::new();
    for n in names.into_iter().filter(|n| n != "meta.npy") {
        let bits = if n == "occupancy.npy" {
            let a: Array1<u8> = npz.by_name(&n).unwrap();
            a.iter().map(|&v| v as u32).collect()
        } else {
            let a: Array1<f32> = npz.by_name(&n).unwrap();
            a.iter().map(|v| v.to_bits()).collect()
        };
        out.push((n, bits));
    }
    out
}

fn as_strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// Trains with the train binary's arguments `args(out)` into `dir/full`, and again into
/// `dir/killed`, killed with SIGKILL (no handler runs) after `frac` of the first run's
/// time and resumed; both checkpoints must hold the same bits. Returns the checkpoints.
pub fn assert_kill_and_resume_bitwise(
    dir: &Path,
    args: impl Fn(&Path) -> Vec<String>,
    frac: f64,
) -> (PathBuf, PathBuf) {
    let (full, killed) = (dir.join("full"), dir.join("killed"));
    let bin = env!("CARGO_BIN_EXE_train");
    let t0 = std::time::Instant::now();
    ok(bin, &as_strs(&args(&full)));
    let run_time = t0.elapsed();
    let mut child = Command::new(bin).args(args(&killed)).spawn().unwrap();
    std::thread::sleep(std::time::Duration::from_secs_f64(
        run_time.as_secs_f64() * frac,
    ));
    child.kill().unwrap();
    child.wait().unwrap();
    println!("killed after {:.0}% of the run's time", frac * 100.0);
    assert!(!killed.join("train_summary.json").exists() || killed.join("checkpoint.npz").exists());
    let mut resume = args(&killed);
    resume.push("--resume".into());
    ok(bin, &as_strs(&resume));
    let (a, b) = (
        checkpoint_bits(&full.join("checkpoint.npz")),
        checkpoint_bits(&killed.join("checkpoint.npz")),
    );
    assert_eq!(a.len(), b.len());
    for ((na, va), (nb, vb)) in a.iter().zip(&b) {
        assert_eq!(na, nb);
        assert!(va == vb, "{na} differs after kill and resume");
    }
    (full.join("checkpoint.npz"), killed.join("checkpoint.npz"))
}

/// erf in f64: by its Taylor series 2/√π Σ (−1)ⁿ x^(2n+1) / (n! (2n + 1)) for |x| ≤ 3.5
/// (the largest term is below 2e4, so the cancellation costs under 1e−11), above by the
/// asymptotic series of erfc, e^(−x²)/(x√π)·(1 − 1/(2x²) + 3/(4x⁴) − 15/(8x⁶)), whose error
/// there is below 1e−10 of erfc (itself below 7.5e−7).
pub fn erf_series(x: f64) -> f64 {
    if x.abs() > 3.5 {
        let a = x.abs();
        let y = 1.0 / (2.0 * a * a);
        let erfc = (-a * a).exp() / (a * std::f64::consts::PI.sqrt())
            * (1.0 - y + 3.0 * y * y - 15.0 * y * y * y);
        return (1.0 - erfc).copysign(x);
    }
    let (mut term, mut sum) = (x, x);
    for n in 1..200 {
        term *= -x * x / n as f64;
        sum += term / (2 * n + 1) as f64;
    }
    sum * 2.0 / std::f64::consts::PI.sqrt()
}

/// Each edited preset text of `edits`, written to `dir/bad.toml`, is refused by
/// `load_preset` with an error that names the file and contains its `mention`.
pub fn assert_preset_edits_refused(dir: &Path, edits: Vec<(String, &str)>) {
    for (edit, mention) in edits {
        let file = dir.join("bad.toml");
        std::fs::write(&file, edit).unwrap();
        let err = format!("{:#}", msnerf::config::load_preset(s(&file)).unwrap_err());
        assert!(err.contains(mention), "expected '{mention}' in: {err}");
        assert!(err.contains("bad.toml"), "the file is named: {err}");
    }
}
