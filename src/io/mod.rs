//! File formats and the files of a run: atomic writes and JSON here; `.npy` in [`npy`],
//! EXR and PNG in [`image`], the training log in [`train_log`], the paths of a run in
//! [`run_dir`], terminal progress in [`progress`].
//!
//! Every output goes to `<name>.tmp` in the same directory and is renamed into place
//! once complete, so an interrupted stage leaves the old file or the new one, never a
//! torn one. Every read error names the file and what was expected. This layer owns
//! formats only: it does not decide what is written, nor train or render anything.

pub mod image;
pub mod npy;
pub mod progress;
pub mod run_dir;
pub mod train_log;

use anyhow::{Context, Result};
use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Temporary sibling of `path` used while it is being written.
pub fn tmp_path(path: &Path) -> PathBuf {
    let mut name = path
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(".tmp");
    path.with_file_name(name)
}

/// Creates the parent directory of `path` if needed.
pub fn ensure_parent(path: &Path) -> Result<()> {
    if let Some(dir) = path.parent() {
        if !dir.as_os_str().is_empty() {
            fs::create_dir_all(dir)
                .with_context(|| format!("cannot create directory {}", dir.display()))?;
        }
    }
    Ok(())
}

/// Proves the output directory `dir` (given by `flag`, e.g. `--out`) writable, so that a
/// stage refuses a read-only or full destination before any work rather than after it:
/// a probe file is created and removed in `dir`, or, where `dir` does not exist yet, in
/// its nearest existing ancestor (then nothing is created: a stage whose input is bad
/// leaves no empty directory). Permission bits alone would not tell: root ignores them,
/// a read-only mount does not.
pub fn ensure_writable_dir(dir: &Path, flag: &str) -> Result<()> {
    // A relative path's last ancestor is "", which does not exist: that is ".".
    let existing = dir
        .ancestors()
        .find(|a| a.exists())
        .unwrap_or(Path::new("."));
    if !existing.is_dir() {
        anyhow::bail!(
            "{flag} {}: {} is not a directory; choose another {flag}",
            dir.display(),
            existing.display()
        );
    }
    let probe = existing.join(format!(".msnerf-write-probe-{}", std::process::id()));
    let written = File::create(&probe).and_then(|mut f| f.write_all(b"probe"));
    let _ = fs::remove_file(&probe);
    written.with_context(|| {
        format!(
            "{flag} {}: the directory is not writable; choose another {flag}",
            dir.display()
        )
    })
}

/// Writes a file atomically: `write` fills `<path>.tmp`, which is then renamed to `path`.
/// On error the temporary file is removed and `path` is left untouched.
pub fn write_atomic<F>(path: &Path, write: F) -> Result<()>
where
    F: FnOnce(&Path) -> Result<()>,
{
    ensure_parent(path)?;
    let tmp = tmp_path(path);
    match write(&tmp) {
        Ok(()) => fs::rename(&tmp, path)
            .with_context(|| format!("cannot rename {} to {}", tmp.display(), path.display())),
        Err(e) => {
            let _ = fs::remove_file(&tmp);
            let kept = if path.exists() {
                "the previous file is kept"
            } else {
                "nothing was written"
            };
            Err(e.context(format!("cannot write {} ({kept})", path.display())))
        }
    }
}

/// Writes bytes atomically.
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |tmp| {
        let mut f =
            File::create(tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
        f.write_all(bytes)
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        f.sync_all().ok();
        Ok(())
    })
}

/// Serialises `value` as pretty JSON, atomically.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    write_bytes_atomic(path, text.as_bytes())
}

/// Reads and parses a JSON file; errors name the file and the serde message (which names the
/// field).
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text =
        fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: malformed JSON", path.display()))
}
