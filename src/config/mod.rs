//! Scene, method and preset configs (`pipelines/`).
//!
//! A config is named (`scale_pe`, `cpu`, `checkers`) or given as a path to a `.toml`.
//! Named configs are looked up in `./pipelines/<kind>/<name>.toml` first, so a user can
//! edit them, and fall back to the copies compiled into the binaries, so every stage runs
//! from any directory. Unknown names are an error that lists the valid ones.
//!
//! Every value is checked where it is loaded ([`check`]), and so is every command-line
//! override, so nothing downstream sees a count of 0, a NaN or an unsupported width.
//! This layer parses and checks; it does not interpret a method (that is [`crate::method`])
//! nor touch datasets.

pub mod check;
pub mod method;
pub mod model;
pub mod preset;
pub mod scene;

pub use method::*;
pub use model::*;
pub use preset::*;
pub use scene::*;

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

/// Config files compiled into the binaries, `(kind, name, text)`, so that every stage runs
/// from any directory.
macro_rules! embed {
    ($($kind:literal: [$($name:literal),* $(,)?]),* $(,)?) => {
        &[$($(
            ($kind, $name, include_str!(concat!("../../pipelines/", $kind, "/", $name, ".toml"))),
        )*)*]
    };
}

const EMBEDDED: &[(&str, &str, &str)] = embed! {
    "presets": ["tiny", "cpu", "cpu_own", "study", "paper", "grid", "grid_800"],
    "methods": [
        "nerf", "scale_raw", "scale_pe", "scale_log", "mipnerf",
        "grid", "grid_scale_pe", "grid_scale_log", "zip",
    ],
    "scenes": [
        "checkers", "checkers_400", "checkers_800", "alcove",
        "chair", "drums", "ficus", "hotdog", "lego", "materials", "mic", "ship",
        "fern", "flower", "fortress", "horns", "leaves", "orchids", "room", "trex",
    ],
};

/// Names of the embedded configs of one kind (`presets`, `methods`, `scenes`).
pub fn embedded_names(kind: &str) -> Vec<&'static str> {
    EMBEDDED
        .iter()
        .filter(|(k, _, _)| *k == kind)
        .map(|(_, n, _)| *n)
        .collect()
}

/// Names available for a kind: the embedded ones plus any `./pipelines/<kind>/*.toml`.
pub fn available_names(kind: &str) -> Vec<String> {
    let mut names: Vec<String> = embedded_names(kind).iter().map(|s| s.to_string()).collect();
    if let Ok(rd) = std::fs::read_dir(Path::new("pipelines").join(kind)) {
        for e in rd.flatten() {
            let p = e.path();
            if p.extension().is_some_and(|x| x == "toml") {
                if let Some(stem) = p.file_stem().and_then(|s| s.to_str()) {
                    if !names.iter().any(|n| n == stem) {
                        names.push(stem.to_string());
                    }
                }
            }
        }
    }
    names.sort();
    names
}

/// Resolves a config by name or path to (source description, TOML text).
pub fn load_text(kind: &str, name_or_path: &str) -> Result<(String, String)> {
    let as_path = Path::new(name_or_path);
    if name_or_path.ends_with(".toml") || name_or_path.contains('/') {
        let text = std::fs::read_to_string(as_path)
            .with_context(|| format!("cannot read config file {}", as_path.display()))?;
        return Ok((as_path.display().to_string(), text));
    }
    let local: PathBuf = Path::new("pipelines")
        .join(kind)
        .join(format!("{name_or_path}.toml"));
    if local.is_file() {
        let text = std::fs::read_to_string(&local)
            .with_context(|| format!("cannot read config file {}", local.display()))?;
        return Ok((local.display().to_string(), text));
    }
    if let Some((_, _, text)) = EMBEDDED
        .iter()
        .find(|(k, n, _)| *k == kind && *n == name_or_path)
    {
        return Ok((
            format!("embedded pipelines/{kind}/{name_or_path}.toml"),
            text.to_string(),
        ));
    }
    let singular = kind.trim_end_matches('s');
    bail!(
        "unknown {singular} '{name_or_path}': valid {kind} are {}",
        available_names(kind).join(", ")
    )
}

pub(crate) fn parse<T: serde::de::DeserializeOwned>(
    kind: &str,
    name_or_path: &str,
) -> Result<(String, T)> {
    let (source, text) = load_text(kind, name_or_path)?;
    let value: T = toml::from_str(&text).with_context(|| format!("{source}: invalid config"))?;
    Ok((source, value))
}
