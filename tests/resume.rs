//! Nothing is lost on interruption, and an unstable run never writes NaN:
//! - a training run killed with SIGKILL at a random moment and resumed ends with weights
//!   and optimiser state bitwise identical to an uninterrupted run (same seed, threads);
//! - a deliberately unstable run (learning rate ×1000, large density bias) either skips
//!   its non-finite steps and says so, or stops with a clear message, and every
//!   checkpoint it leaves holds finite weights.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

mod common;
use common::{ok, s, temp_dir};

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
        "tiny",
        "--checkpoint-every",
        "20",
        "--no-progress",
    ]
}

#[test]
fn killed_and_resumed_run_is_bitwise_identical() {
    let dir = temp_dir("resume");
    let prep = prepared(&dir);
    // Kill at a random moment inside the run (not a fixed one: every moment must be safe).
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .subsec_nanos() as u64;
    let frac = 0.15 + 0.7 * (nanos % 1000) as f64 / 1000.0;
    let args = |out: &Path| {
        train_args(&prep, out)
            .iter()
            .map(|a| a.to_string())
            .collect()
    };
    common::assert_kill_and_resume_bitwise(&dir, args, frac);
}

#[test]
fn unstable_run_never_writes_nan() {
    let dir = temp_dir("unstable");
    let prep = prepared(&dir);
    let out_dir = dir.join("run");
    let mut args = train_args(&prep, &out_dir);
    args.extend([
        "--lr-scale",
        "1000",
        "--density-bias-offset",
        "50",
        "--iterations",
        "120",
        // What is tested here is the non-finite-step guard: such a run may also collapse,
        // which is allowed so that it goes on to meet its non-finite steps.
        "--allow-collapse",
    ]);
    let out = Command::new(env!("CARGO_BIN_EXE_train"))
        .args(&args)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    let log = std::fs::read_to_string(out_dir.join("train_log.csv")).unwrap_or_default();
    assert!(!stderr.contains("panicked"), "{stderr}");
    if out.status.success() {
        // Survived: any non-finite step must have been skipped and logged.
        let summary = std::fs::read_to_string(out_dir.join("train_summary.json")).unwrap();
        let v: serde_json::Value = serde_json::from_str(&summary).unwrap();
        let skipped = v["skipped_steps"].as_u64().unwrap();
        assert_eq!(
            skipped as usize,
            log.matches("skipped step").count(),
            "every skipped step is logged"
        );
    } else {
        assert!(
            stderr.contains("diverged") && log.contains("stopped"),
            "a clear stop: {stderr}"
        );
    }
    let ckpt = out_dir.join("checkpoint.npz");
    if ckpt.exists() {
        for (name, bits) in common::checkpoint_bits(&ckpt) {
            assert!(
                bits.iter().all(|b| f32::from_bits(*b).is_finite()),
                "{name} holds a non-finite value"
            );
        }
    }
}

#[test]
fn sigterm_writes_a_checkpoint_and_resume_finishes_identically() {
    let dir = temp_dir("sigterm");
    let prep = prepared(&dir);
    let (full, stopped) = (dir.join("full"), dir.join("stopped"));
    ok(env!("CARGO_BIN_EXE_train"), &train_args(&prep, &full));
    let mut child = Command::new(env!("CARGO_BIN_EXE_train"))
        .args(train_args(&prep, &stopped))
        .spawn()
        .unwrap();
    // Wait until training is under way (the log exists), then ask it to stop.
    let t0 = Instant::now();
    while !stopped.join("train_log.csv").exists() && t0.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(300));
    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let code = child.wait().unwrap().code();
    if code == Some(130) {
        // Stopped early: a checkpoint was written and the run is not marked complete.
        assert!(stopped.join("checkpoint.npz").exists());
        assert!(!stopped.join("train_summary.json").exists());
    } else {
        assert_eq!(code, Some(0), "finished before the signal arrived");
    }
    let mut resume = train_args(&prep, &stopped);
    resume.push("--resume");
    ok(env!("CARGO_BIN_EXE_train"), &resume);
    assert_eq!(
        common::checkpoint_bits(&full.join("checkpoint.npz")),
        common::checkpoint_bits(&stopped.join("checkpoint.npz"))
    );
}
