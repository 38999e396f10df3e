//! The Makefile under concurrency: two `make` invocations started together on a fresh
//! scene share one prep (made once, never read half-written) and give the same tables as
//! the same makes run one after the other; `make sweep` finishes every run it can and
//! reports the one that fails. On a toy scene (32 px, a few views) with a 40-iteration
//! preset, in a scratch copy of the repository's Makefile and configs with the built
//! binaries linked in, one thread per run.

use std::path::Path;
use std::process::{Child, Command, Output, Stdio};

mod common;
use common::{s, temp_dir, TempDir};

const BINS: [&str; 6] = ["synth", "prep", "train", "render", "score", "compare"];

fn bin_path(name: &str) -> &'static str {
    match name {
        "synth" => env!("CARGO_BIN_EXE_synth"),
        "prep" => env!("CARGO_BIN_EXE_prep"),
        "train" => env!("CARGO_BIN_EXE_train"),
        "render" => env!("CARGO_BIN_EXE_render"),
        "score" => env!("CARGO_BIN_EXE_score"),
        _ => env!("CARGO_BIN_EXE_compare"),
    }
}

/// A scratch tree: the Makefile and sweep scripts, the method configs, a toy scene (the
/// embedded scene at 32 px with 4 + 1 + 1 views, 1 sample a pixel) and the preset `race`
/// (tiny's network, 40 iterations), the binaries linked under target/release.
fn scratch(tag: &str) -> TempDir {
    let dir = temp_dir(tag);
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let copy = |rel: &str| {
        let to = dir.join(rel);
        std::fs::create_dir_all(to.parent().unwrap()).unwrap();
        std::fs::copy(repo.join(rel), &to).unwrap();
    };
    copy("Makefile");
    std::fs::write(dir.join("Cargo.toml"), "").unwrap();
    copy("pipelines/slurm/sweep_report.sh");
    for m in ["nerf", "scale_raw", "scale_pe", "scale_log", "mipnerf"] {
        copy(&format!("pipelines/methods/{m}.toml"));
    }
    // A method whose config is broken: `make` finds it, `train` refuses it.
    let nerf = std::fs::read_to_string(repo.join("pipelines/methods/nerf.toml")).unwrap();
    let broken = dir.join("pipelines/methods/broken.toml");
    std::fs::write(broken, format!("{nerf}\nno_such_field = 1\n")).unwrap();
    let scene = std::fs::read_to_string(repo.join("pipelines/scenes/checkers.toml")).unwrap();
    let mut toy = scene.replace("name = \"checkers\"", "name = \"toy\"");
    for (from, to) in [
        ("width = 128", "width = 32"),
        ("height = 128", "height = 32"),
        ("n_train = 48", "n_train = 4"),
        ("n_val = 4", "n_val = 1"),
        ("n_test = 6", "n_test = 1"),
        ("spp = 64", "spp = 1"),
    ] {
        assert!(toy.contains(from), "checkers.toml changed: no {from:?}");
        toy = toy.replacen(from, to, 1);
    }
    std::fs::create_dir_all(dir.join("pipelines/scenes")).unwrap();
    std::fs::write(dir.join("pipelines/scenes/toy.toml"), toy).unwrap();
    let tiny = std::fs::read_to_string(repo.join("pipelines/presets/tiny.toml")).unwrap();
    let race = tiny
        .replace("name = \"tiny\"", "name = \"race\"")
        .replace("iterations = 300", "iterations = 40")
        .replace("val_every = 50", "val_every = 20")
        .replace("checkpoint_every = 100", "checkpoint_every = 40");
    assert!(
        race.contains("iterations = 40"),
        "tiny.toml changed: {tiny}"
    );
    std::fs::create_dir_all(dir.join("pipelines/presets")).unwrap();
    std::fs::write(dir.join("pipelines/presets/race.toml"), race).unwrap();
    let bin = dir.join("target/release");
    std::fs::create_dir_all(&bin).unwrap();
    for b in BINS {
        std::os::unix::fs::symlink(bin_path(b), bin.join(b)).unwrap();
    }
    // Last, so that it is newer than every source the Makefile knows of.
    std::fs::write(bin.join(".built"), "").unwrap();
    dir
}

fn make(dir: &Path, args: &[&str]) -> Child {
    Command::new("make")
        .args(["--no-print-directory", "-C", s(dir)])
        .args(args)
        .env("RAYON_NUM_THREADS", "1")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("make runs (the CI installs it)")
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

fn wait_ok(child: Child, what: &str) -> String {
    let out = child.wait_with_output().unwrap();
    let t = text(&out);
    assert!(out.status.success(), "{what} failed:\n{t}");
    t
}

fn score_args(method: &str) -> Vec<String> {
    [
        "score",
        "scene=toy",
        &format!("method={method}"),
        "preset=race",
    ]
    .map(String::from)
    .to_vec()
}

fn scores(dir: &Path, method: &str) -> msnerf::stages::score::Scores {
    let p = dir.join(format!("work/toy/{method}/race/scores.json"));
    msnerf::stages::score::load_scores(&p).unwrap()
}

#[test]
fn two_makes_started_together_share_one_prep_and_match_a_sequential_pair() {
    let together = scratch("together");
    let (a, b) = (score_args("nerf"), score_args("mipnerf"));
    let a: Vec<&str> = a.iter().map(String::as_str).collect();
    let b: Vec<&str> = b.iter().map(String::as_str).collect();
    let (first, second) = (make(&together, &a), make(&together, &b));
    let log = format!(
        "{}\n----\n{}",
        wait_ok(first, "make score method=nerf"),
        wait_ok(second, "make score method=mipnerf (started with the other)")
    );
    let count = |needle: &str| log.lines().filter(|l| l.contains(needle)).count();
    assert_eq!(count("target/release/synth --scene toy"), 1, "{log}");
    assert_eq!(count("target/release/prep --data"), 1, "{log}");

    let apart = scratch("apart");
    wait_ok(make(&apart, &a), "make score method=nerf (alone)");
    wait_ok(make(&apart, &b), "make score method=mipnerf (after it)");
    for m in ["nerf", "mipnerf"] {
        let (x, y) = (scores(&together, m), scores(&apart, m));
        assert_eq!(x.levels, y.levels, "{m}: per-level scores differ");
        assert_eq!(x.images, y.images, "{m}: per-image scores differ");
    }
    // The prepared tables, byte for byte.
    for split in ["train", "val", "test"] {
        let d = Path::new("work/toy/prep").join(split);
        for e in std::fs::read_dir(apart.join(&d)).unwrap() {
            let name = e.unwrap().file_name();
            if name.to_string_lossy().ends_with(".npy") {
                let p = d.join(&name);
                assert!(
                    std::fs::read(together.join(&p)).unwrap()
                        == std::fs::read(apart.join(&p)).unwrap(),
                    "{} differs",
                    p.display()
                );
            }
        }
    }
}

#[test]
fn a_sweep_finishes_every_run_it_can_and_reports_the_failed_ones() {
    let dir = scratch("sweep");
    let out = make(
        &dir,
        &[
            "-j2",
            "sweep",
            "SCENES=toy",
            "METHODS=nerf broken",
            "SEEDS=0 2",
            "preset=race",
        ],
    )
    .wait_with_output()
    .unwrap();
    let t = text(&out);
    assert!(
        !out.status.success(),
        "a sweep with a failed run must fail:\n{t}"
    );
    for k in [0, 2] {
        let ok = format!("ok      work/toy/nerf/race-seed{k}/scores.json");
        assert!(t.contains(&ok), "{t}");
        let failed = format!(
            "FAILED  work/toy/broken/race-seed{k} (log: work/toy/broken/race-seed{k}/sweep.log)"
        );
        assert!(t.contains(&failed), "{t}");
        let log =
            std::fs::read_to_string(dir.join(format!("work/toy/broken/race-seed{k}/sweep.log")))
                .unwrap();
        assert!(log.contains("no_such_field"), "{log}");
        // Each run trained with its own seed.
        let summary: serde_json::Value = msnerf::io::read_json(
            &dir.join(format!("work/toy/nerf/race-seed{k}/train_summary.json")),
        )
        .unwrap();
        assert_eq!(summary["seed"], k, "{summary}");
    }
    assert!(t.contains("2 of 4 runs succeeded"), "{t}");
    // (Seed 1 is not used: the tiny network collapses to the background with it here.)
    // Different seeds, different networks: their renders differ.
    let render = |k: u32| {
        std::fs::read(dir.join(format!("work/toy/nerf/race-seed{k}/render/test/r_0_d0.exr")))
            .unwrap()
    };
    assert_ne!(render(0), render(2));
}
