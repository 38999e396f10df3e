//! Every numeric config field and every numeric flag, fed 0, −1, NaN, ∞ and a huge value:
//! each case must end within a timeout, without a panic, with a non-zero exit and a
//! message naming the file or flag and the field — or, where the value is legitimate
//! (a seed of 0, a density bias of −1), get past the config and fail on the next missing
//! input instead, which proves the value was accepted rather than silently ignored.

use std::io::Read;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::{s, temp_dir};

/// The five values every numeric field is fed, as TOML literals and as flag arguments.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Bad {
    Zero,
    MinusOne,
    Nan,
    Inf,
    Huge,
}
const BAD: [Bad; 5] = [Bad::Zero, Bad::MinusOne, Bad::Nan, Bad::Inf, Bad::Huge];

#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Int,
    Float,
}

fn toml_value(kind: Kind, v: Bad) -> toml::Value {
    use toml::Value::{Float, Integer};
    match (kind, v) {
        (Kind::Int, Bad::Zero) => Integer(0),
        (Kind::Int, Bad::MinusOne) => Integer(-1),
        (Kind::Int, Bad::Huge) => Integer(i64::MAX),
        (Kind::Float, Bad::Zero) => Float(0.0),
        (Kind::Float, Bad::MinusOne) => Float(-1.0),
        (Kind::Float, Bad::Huge) => Float(1e30),
        (_, Bad::Nan) => Float(f64::NAN),
        (_, Bad::Inf) => Float(f64::INFINITY),
    }
}

fn flag_value(kind: Kind, v: Bad) -> String {
    match (kind, v) {
        (_, Bad::Zero) => "0".into(),
        (_, Bad::MinusOne) => "-1".into(),
        (_, Bad::Nan) => "NaN".into(),
        (_, Bad::Inf) => "inf".into(),
        (Kind::Int, Bad::Huge) => u64::MAX.to_string(),
        (Kind::Float, Bad::Huge) => "1e30".into(),
    }
}

/// Runs a binary with a timeout; returns (exit success, stderr).
fn run(bin: &str, args: &[String]) -> (bool, String) {
    let mut child = Command::new(bin)
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("stage binary runs");
    let deadline = Instant::now() + Duration::from_secs(60);
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("{bin} {args:?} did not finish within 60 s (a hang)");
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    (status.success(), err)
}

/// One case: it must fail, without a panic, naming everything in `mentions`.
fn expect_failure(what: &str, bin: &str, args: &[String], mentions: &[&str]) {
    let (success, err) = run(bin, args);
    assert!(!success, "{what}: should fail, but succeeded");
    assert!(!err.contains("panicked"), "{what}: panicked:\n{err}");
    for m in mentions {
        assert!(
            err.contains(m),
            "{what}: the message should mention {m:?}:\n{err}"
        );
    }
}

/// Writes `base` (a TOML file of the repository) with `key` (dotted path) set to `value`.
fn with_value(base: &str, key: &str, value: toml::Value, out: &Path) {
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join(base)).unwrap();
    let mut doc: toml::Value = text.parse().unwrap();
    let mut table = &mut doc;
    let parts: Vec<&str> = key.split('.').collect();
    for p in &parts[..parts.len() - 1] {
        table = table
            .get_mut(*p)
            .unwrap_or_else(|| panic!("{base} has no table {p}"));
    }
    let last = parts[parts.len() - 1];
    assert!(table.get(last).is_some(), "{base} has no field {key}");
    table
        .as_table_mut()
        .unwrap()
        .insert(last.to_string(), value);
    std::fs::write(out, toml::to_string(&doc).unwrap()).unwrap();
}

/// (file, field, kind, values that are legitimate for it).
type Field = (&'static str, &'static str, Kind, &'static [Bad]);

const PRESET_FIELDS: &[Field] = &[
    ("pipelines/presets/cpu.toml", "model.width", Kind::Int, &[]),
    ("pipelines/presets/cpu.toml", "model.depth", Kind::Int, &[]),
    ("pipelines/presets/cpu.toml", "model.skip", Kind::Int, &[]),
    (
        "pipelines/presets/cpu.toml",
        "model.view_width",
        Kind::Int,
        &[],
    ),
    (
        "pipelines/presets/cpu.toml",
        "sampling.n_coarse",
        Kind::Int,
        &[],
    ),
    (
        "pipelines/presets/cpu.toml",
        "sampling.n_fine",
        Kind::Int,
        &[],
    ),
    (
        "pipelines/presets/cpu.toml",
        "train.iterations",
        Kind::Int,
        &[],
    ),
    (
        "pipelines/presets/cpu.toml",
        "train.batch_rays",
        Kind::Int,
        &[],
    ),
    (
        "pipelines/presets/cpu.toml",
        "train.lr_init",
        Kind::Float,
        &[],
    ),
    (
        "pipelines/presets/cpu.toml",
        "train.lr_final",
        Kind::Float,
        &[],
    ),
    (
        "pipelines/presets/cpu.toml",
        "train.val_every",
        Kind::Int,
        &[],
    ),
    (
        "pipelines/presets/cpu.toml",
        "train.val_rays_per_scale",
        Kind::Int,
        &[],
    ),
    (
        "pipelines/presets/cpu.toml",
        "train.checkpoint_every",
        Kind::Int,
        &[],
    ),
    (
        "pipelines/presets/cpu.toml",
        "train.log_every",
        Kind::Int,
        &[],
    ),
    (
        "pipelines/presets/cpu.toml",
        "train.seed",
        Kind::Int,
        &[Bad::Zero, Bad::Huge],
    ),
    (
        "pipelines/presets/cpu.toml",
        "render.chunk_rays",
        Kind::Int,
        &[],
    ),
    (
        "pipelines/presets/paper.toml",
        "methods.mipnerf.sampling.n_coarse",
        Kind::Int,
        &[],
    ),
    (
        "pipelines/presets/paper.toml",
        "methods.mipnerf.sampling.n_fine",
        Kind::Int,
        &[],
    ),
];

const METHOD_FIELDS: &[Field] = &[
    // 0 bands is PE without frequencies (the identity alone, 3 + 8 features): any input
    // width has a network.
    (
        "pipelines/methods/scale_pe.toml",
        "position_bands",
        Kind::Int,
        &[Bad::Zero],
    ),
    (
        "pipelines/methods/scale_pe.toml",
        "direction_bands",
        Kind::Int,
        &[],
    ),
    (
        "pipelines/methods/scale_pe.toml",
        "scale_bands",
        Kind::Int,
        &[],
    ),
    (
        "pipelines/methods/scale_pe.toml",
        "scale_multiplier",
        Kind::Float,
        &[],
    ),
    (
        "pipelines/methods/mipnerf.toml",
        "position_bands",
        Kind::Int,
        &[],
    ),
    (
        "pipelines/methods/scale_pe.toml",
        "coarse_loss_weight",
        Kind::Float,
        &[Bad::Zero],
    ),
    (
        "pipelines/methods/scale_pe.toml",
        "density_bias",
        Kind::Float,
        &[Bad::Zero, Bad::MinusOne],
    ),
    (
        "pipelines/methods/mipnerf.toml",
        "rgb_padding",
        Kind::Float,
        &[Bad::Zero],
    ),
    (
        "pipelines/methods/scale_pe.toml",
        "resample_padding",
        Kind::Float,
        &[Bad::Zero],
    ),
];

const SCENE_FIELDS: &[Field] = &[
    (
        "pipelines/scenes/lego.toml",
        "near",
        Kind::Float,
        &[Bad::Zero],
    ),
    ("pipelines/scenes/lego.toml", "far", Kind::Float, &[]),
    ("pipelines/scenes/fern.toml", "factor", Kind::Int, &[]),
];

fn last_key(key: &str) -> &str {
    key.rsplit('.').next().unwrap()
}

#[test]
fn every_numeric_config_field_is_checked_at_load() {
    let dir = temp_dir("fields");
    let missing = dir.join("no-such-prep");
    let out = dir.join("out");
    let mut cases = 0;
    for (base, key, kind, valid) in PRESET_FIELDS
        .iter()
        .chain(METHOD_FIELDS)
        .chain(SCENE_FIELDS)
    {
        for v in BAD {
            let file = dir.join(format!("case{cases}.toml"));
            with_value(base, key, toml_value(*kind, v), &file);
            let what = format!("{base}: {key} = {v:?}");
            let (bin, args, downstream) = if base.contains("/scenes/") {
                let args = ["--scene", s(&file), "--data", s(&missing), "--out", s(&out)];
                (
                    env!("CARGO_BIN_EXE_prep"),
                    args.map(String::from).to_vec(),
                    "no-such-prep",
                )
            } else {
                let (method, preset) = if base.contains("/presets/") {
                    ("scale_pe".to_string(), s(&file).to_string())
                } else {
                    (s(&file).to_string(), "cpu".to_string())
                };
                let args = ["--prep", s(&missing), "--out", s(&out)].map(String::from);
                let mut args = args.to_vec();
                args.extend(["--method".into(), method, "--preset".into(), preset]);
                (env!("CARGO_BIN_EXE_train"), args, "no manifest")
            };
            if valid.contains(&v) {
                expect_failure(&what, bin, &args, &[downstream]);
            } else {
                expect_failure(&what, bin, &args, &[s(&file), last_key(key)]);
            }
            cases += 1;
        }
    }
    assert_eq!(
        cases,
        5 * (PRESET_FIELDS.len() + METHOD_FIELDS.len() + SCENE_FIELDS.len())
    );
    eprintln!("{cases} config cases, each a clear error");
}

#[test]
fn the_weight_initialisation_is_one_of_its_names() {
    // `model.init`, shared or a method's own: a name not in the list is an error naming the
    // file, the field, the value and the allowed names; each allowed name is accepted (the
    // run gets past the config and fails on the missing prep instead).
    let dir = temp_dir("init");
    let missing = dir.join("no-such-prep");
    let out = dir.join("out");
    let base = "pipelines/presets/cpu_own.toml";
    // train's arguments for Mip-NeRF under a preset file.
    let args = |preset: &Path| -> Vec<String> {
        let a = [
            "--prep",
            s(&missing),
            "--out",
            s(&out),
            "--method",
            "mipnerf",
        ];
        let mut a: Vec<String> = a.map(String::from).to_vec();
        a.extend(["--preset".into(), s(preset).into()]);
        a
    };
    let bin = env!("CARGO_BIN_EXE_train");
    let mut cases = 0;
    for key in ["model.init", "methods.mipnerf.model.init"] {
        for value in ["xavier", "Glorot", "", "pytorch", "glorot"] {
            let file = dir.join(format!("case{cases}.toml"));
            with_value(base, key, toml::Value::String(value.into()), &file);
            let args = args(&file);
            let what = format!("{base}: {key} = {value:?}");
            if ["pytorch", "glorot"].contains(&value) {
                expect_failure(&what, bin, &args, &["no manifest"]);
            } else {
                let shown = format!("{key} = {value}:");
                let mentions = [s(&file), shown.as_str(), "one of pytorch, glorot"];
                expect_failure(&what, bin, &args, &mentions);
            }
            cases += 1;
        }
    }
    // A per-method model table takes the initialisation only: the network's size is the
    // shared budget.
    let file = dir.join("width.toml");
    let text = std::fs::read_to_string(base).unwrap();
    let text = text.replace(
        "[methods.mipnerf.model]\ninit = \"glorot\"",
        "[methods.mipnerf.model]\ninit = \"glorot\"\nwidth = 128",
    );
    assert!(text.contains("width = 128"));
    std::fs::write(&file, text).unwrap();
    let args = args(&file);
    expect_failure(
        "width in [methods.mipnerf.model]",
        bin,
        &args,
        &[s(&file), "width"],
    );
    eprintln!("{} init cases, each a clear error or accepted", cases + 1);
}

/// (binary, arguments before the flag, flag, kind, legitimate values, what a legitimate
/// value fails on next).
type Flag = (
    &'static str,
    &'static [&'static str],
    &'static str,
    Kind,
    &'static [Bad],
    &'static str,
);

fn flags() -> Vec<Flag> {
    let train: &[&str] = &[
        "--prep",
        "/nonexistent-prep",
        "--out",
        "/tmp/msnerf-bad-flag-out",
    ];
    let render: &[&str] = &[
        "--checkpoint",
        "/nonexistent.npz",
        "--split",
        "/nonexistent",
        "--out",
        "/tmp/msnerf-bad-flag-out",
    ];
    let tradeoff: &[&str] = &[
        "--scene-dir",
        "/nonexistent-scene",
        "--out",
        "/tmp/msnerf-bad-flag-out",
    ];
    let compare: &[&str] = &["--scene-dir", "/nonexistent-scene"];
    let bench: &[&str] = &[
        "--archs",
        "no-such-preset",
        "--out",
        "/tmp/msnerf-bad-flag-out/b.json",
    ];
    let prep: &[&str] = &[
        "--scene",
        "lego",
        "--data",
        "/nonexistent-data",
        "--out",
        "/tmp/msnerf-bad-flag-out",
    ];
    let synth: &[&str] = &["--scene", "checkers", "--out", "/tmp/msnerf-bad-flag-out"];
    vec![
        (
            env!("CARGO_BIN_EXE_train"),
            train,
            "--iterations",
            Kind::Int,
            &[],
            "",
        ),
        (
            env!("CARGO_BIN_EXE_train"),
            train,
            "--checkpoint-every",
            Kind::Int,
            &[],
            "",
        ),
        (
            env!("CARGO_BIN_EXE_train"),
            train,
            "--lr-scale",
            Kind::Float,
            &[],
            "",
        ),
        (
            env!("CARGO_BIN_EXE_train"),
            train,
            "--density-bias-offset",
            Kind::Float,
            &[Bad::Zero, Bad::MinusOne],
            "no manifest",
        ),
        (
            env!("CARGO_BIN_EXE_render"),
            render,
            "--chunk",
            Kind::Int,
            &[],
            "",
        ),
        (
            env!("CARGO_BIN_EXE_tradeoff"),
            tradeoff,
            "--samples",
            Kind::Int,
            &[],
            "",
        ),
        (
            env!("CARGO_BIN_EXE_compare"),
            compare,
            "--display",
            Kind::Int,
            &[],
            "",
        ),
        (
            env!("CARGO_BIN_EXE_compare"),
            compare,
            "--levels",
            Kind::Int,
            &[Bad::Zero],
            "no scores",
        ),
        (
            env!("CARGO_BIN_EXE_bench"),
            bench,
            "--samples",
            Kind::Int,
            &[],
            "",
        ),
        (
            env!("CARGO_BIN_EXE_bench"),
            bench,
            "--steps",
            Kind::Int,
            &[],
            "",
        ),
        (
            env!("CARGO_BIN_EXE_bench"),
            bench,
            "--shards",
            Kind::Int,
            &[],
            "",
        ),
        (
            env!("CARGO_BIN_EXE_prep"),
            prep,
            "--levels",
            Kind::Int,
            &[],
            "",
        ),
        (
            env!("CARGO_BIN_EXE_synth"),
            synth,
            "--width",
            Kind::Int,
            &[],
            "",
        ),
        (
            env!("CARGO_BIN_EXE_synth"),
            synth,
            "--height",
            Kind::Int,
            &[],
            "",
        ),
        (
            env!("CARGO_BIN_EXE_synth"),
            synth,
            "--n-train",
            Kind::Int,
            &[],
            "",
        ),
        (
            env!("CARGO_BIN_EXE_synth"),
            synth,
            "--n-val",
            Kind::Int,
            &[],
            "",
        ),
        (
            env!("CARGO_BIN_EXE_synth"),
            synth,
            "--n-test",
            Kind::Int,
            &[],
            "",
        ),
        (
            env!("CARGO_BIN_EXE_synth"),
            synth,
            "--spp",
            Kind::Int,
            &[],
            "",
        ),
    ]
}

#[test]
fn every_numeric_flag_is_checked() {
    let mut cases = 0;
    let list = flags();
    for (bin, before, flag, kind, valid, downstream) in &list {
        for v in BAD {
            let mut args: Vec<String> = before.iter().map(|a| a.to_string()).collect();
            args.push(format!("{flag}={}", flag_value(*kind, v)));
            let name = Path::new(bin)
                .file_name()
                .unwrap()
                .to_string_lossy()
                .to_string();
            let what = format!("{name} {flag} {v:?}");
            if valid.contains(&v) {
                expect_failure(&what, bin, &args, &[downstream]);
            } else {
                expect_failure(&what, bin, &args, &[flag.trim_start_matches('-')]);
            }
            cases += 1;
        }
    }
    assert_eq!(cases, 5 * list.len());
    eprintln!("{cases} flag cases, each a clear error");
}
