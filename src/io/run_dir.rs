//! The files of one training run, `work/<scene>/<method>/<run>/` (`<run>` is the preset,
//! with `-<mode>` for a non-default pyramid mode), named in one place. The Makefile
//! builds the same paths.

use std::path::{Path, PathBuf};

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunDir {
    dir: PathBuf,
}

impl RunDir {
    /// A run directory given as a path.
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into() }
    }

    /// `<scene_dir>/<method>/<run>`. A method given as `<method>@<preset>` (a grid method
    /// beside MLP methods in one comparison) reads the run of that preset instead: the
    /// run name's preset, the part before its first `-`, replaced (`grid@grid` with run
    /// `cpu-seed1` is `<scene_dir>/grid/grid-seed1`).
    pub fn of(scene_dir: &Path, method: &str, run: &str) -> Self {
        match method.split_once('@') {
            Some((name, preset)) => {
                let rest = run.find('-').map_or("", |i| &run[i..]);
                Self::new(scene_dir.join(name).join(format!("{preset}{rest}")))
            }
            None => Self::new(scene_dir.join(method).join(run)),
        }
    }

    pub fn path(&self) -> &Path {
        &self.dir
    }

    /// Weights, optimiser state and config (`train`).
    pub fn checkpoint(&self) -> PathBuf {
        self.dir.join("checkpoint.npz")
    }

    /// The CSV log of training (`train`).
    pub fn train_log(&self) -> PathBuf {
        self.dir.join("train_log.csv")
    }

    /// Written when training completed (`train`).
    pub fn train_summary(&self) -> PathBuf {
        self.dir.join("train_summary.json")
    }

    /// The renders of one split (`render`).
    pub fn render(&self, split: &str) -> PathBuf {
        self.dir.join("render").join(split)
    }

    /// `scores.json` and `scores.md` (`score`).
    pub fn scores_json(&self) -> PathBuf {
        self.dir.join("scores.json")
    }
    pub fn scores_md(&self) -> PathBuf {
        self.dir.join("scores.md")
    }
}

/// `render_summary.json` inside a render directory (`render`).
pub fn render_summary(render_dir: &Path) -> PathBuf {
    render_dir.join("render_summary.json")
}
