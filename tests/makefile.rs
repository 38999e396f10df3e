//! The Makefile's dependencies: real data never depends on its scene config (a `.toml`
//! copied or edited after the data must not make `make` look for the data again), while a
//! synthetic scene's data is remade when its config changes. Checked with `make -n` in a
//! scratch copy of the Makefile with stub inputs, in the order a user creates them.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, SystemTime};

mod common;
use common::{s, temp_dir};

/// Creates `path` (and its parents) with `text` and modification time `base + secs`.
fn file(dir: &Path, path: &str, text: &str, base: SystemTime, secs: u64) {
    let p = dir.join(path);
    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
    std::fs::write(&p, text).unwrap();
    let f = std::fs::File::options().write(true).open(&p).unwrap();
    f.set_modified(base + Duration::from_secs(secs)).unwrap();
}

fn make_n(dir: &Path, args: &[&str]) -> String {
    let out = Command::new("make")
        .args(["-n", "-C", s(dir)])
        .args(args)
        .output()
        .expect("make runs (the CI installs it)");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "make -n {args:?} failed:\n{text}");
    text
}

/// A scratch tree: the Makefile, the configs it checks, and built binaries (stubs).
fn scratch(tag: &str, base: SystemTime) -> common::TempDir {
    let dir = temp_dir(tag);
    let makefile =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("Makefile")).unwrap();
    file(&dir, "Makefile", &makefile, base, 0);
    file(&dir, "Cargo.toml", "", base, 0);
    file(&dir, "pipelines/methods/scale_pe.toml", "", base, 0);
    file(&dir, "pipelines/presets/cpu.toml", "", base, 0);
    file(&dir, "target/release/.built", "", base, 10);
    dir
}

#[test]
fn real_data_does_not_depend_on_its_config_but_synthetic_data_does() {
    let base = SystemTime::now() - Duration::from_secs(3600);
    // A Blender scene: data first, then the config copied in (newer than the data).
    let dir = scratch("real", base);
    file(
        &dir,
        "data/nerf_synthetic/mine/transforms_train.json",
        "{}",
        base,
        20,
    );
    let toml = "name = \"mine\"\nkind = \"blender\"\ndata = \"data/nerf_synthetic/mine\"\n";
    file(&dir, "pipelines/scenes/mine.toml", toml, base, 30);
    let plan = make_n(&dir, &["prep", "scene=mine"]);
    assert!(
        !plan.contains("not found"),
        "make looks for the data again:\n{plan}"
    );
    assert!(
        plan.contains("prep --data data/nerf_synthetic/mine"),
        "no prep planned:\n{plan}"
    );

    // A synthetic scene whose config changed after its data: synth runs again.
    let dir = scratch("synthetic", base);
    file(&dir, "work/toy/data/transforms_train.json", "{}", base, 20);
    file(
        &dir,
        "pipelines/scenes/toy.toml",
        "name = \"toy\"\nkind = \"synthetic\"\n",
        base,
        30,
    );
    let plan = make_n(&dir, &["prep", "scene=toy"]);
    assert!(
        plan.contains("synth --scene toy"),
        "the edited scene is not re-rendered:\n{plan}"
    );
    // And with an untouched config, it is not.
    file(&dir, "work/toy/data/transforms_train.json", "{}", base, 40);
    let plan = make_n(&dir, &["prep", "scene=toy"]);
    assert!(
        !plan.contains("synth --scene toy"),
        "re-rendered without a change:\n{plan}"
    );
}
