//! `train_log.csv`, the one writer and the one parser of it (training, resume, the
//! trade-off study and tests all go through [`TrainLog`]).
//!
//! Columns: `iteration, loss, train_psnr, lr, elapsed_s, val_psnr_d0 … val_psnr_d{L−1},
//! note`. Validation columns are empty on rows without a validation; the loss and train
//! PSNR are `NaN` on the iteration-0 row (the untrained network's validation).

use anyhow::{bail, Context, Result};
use std::path::Path;

/// One row of the log.
#[derive(Clone, Debug, PartialEq)]
pub struct LogRow {
    pub iteration: usize,
    pub loss: f64,
    pub train_psnr: f64,
    pub lr: f32,
    /// Training wall-clock seconds so far (summed over resumed runs).
    pub elapsed: f64,
    /// Validation PSNR per pyramid level, on validation rows.
    pub val_psnr: Option<Vec<f64>>,
    pub note: String,
}

/// A training log of a run with `levels` pyramid levels.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TrainLog {
    pub levels: usize,
    pub rows: Vec<LogRow>,
}

impl TrainLog {
    pub fn new(levels: usize) -> Self {
        Self {
            levels,
            rows: Vec::new(),
        }
    }

    /// Reads a log; the number of levels comes from its header. Rows that do not parse
    /// (a line cut short by a crash) are skipped.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read training log {}", path.display()))?;
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
        if header.first() != Some(&"iteration") {
            bail!(
                "{}: not a training log (no 'iteration' header)",
                path.display()
            );
        }
        let levels = header
            .iter()
            .filter(|h| h.starts_with("val_psnr_d"))
            .count();
        let mut rows = Vec::new();
        for line in lines {
            let f: Vec<&str> = line.split(',').collect();
            if f.len() < 6 + levels {
                continue;
            }
            let Ok(iteration) = f[0].parse::<usize>() else {
                continue;
            };
            let val: Vec<f64> = f[5..5 + levels]
                .iter()
                .filter_map(|v| v.parse().ok())
                .collect();
            rows.push(LogRow {
                iteration,
                loss: f[1].parse().unwrap_or(f64::NAN),
                train_psnr: f[2].parse().unwrap_or(f64::NAN),
                lr: f[3].parse().unwrap_or(0.0),
                elapsed: f[4].parse().unwrap_or(0.0),
                val_psnr: if val.len() == levels && levels > 0 {
                    Some(val)
                } else {
                    None
                },
                note: f[5 + levels..].join(","),
            });
        }
        Ok(Self { levels, rows })
    }

    /// Drops the rows after `iteration` (a resumed run continues from its checkpoint).
    pub fn truncate_after(&mut self, iteration: usize) {
        self.rows.retain(|r| r.iteration <= iteration);
    }

    /// The rows with a validation, in order.
    pub fn validations(&self) -> impl Iterator<Item = (&LogRow, &[f64])> {
        self.rows
            .iter()
            .filter_map(|r| r.val_psnr.as_deref().map(|v| (r, v)))
    }

    /// Writes the log atomically.
    pub fn write(&self, path: &Path) -> Result<()> {
        let mut s = "iteration,loss,train_psnr,lr,elapsed_s".to_string();
        for j in 0..self.levels {
            s.push_str(&format!(",val_psnr_d{j}"));
        }
        s.push_str(",note\n");
        for r in &self.rows {
            s.push_str(&format!(
                "{},{:.6e},{:.4},{:.6e},{:.3}",
                r.iteration, r.loss, r.train_psnr, r.lr, r.elapsed
            ));
            for j in 0..self.levels {
                match &r.val_psnr {
                    Some(v) => s.push_str(&format!(",{:.4}", v[j])),
                    None => s.push(','),
                }
            }
            s.push_str(&format!(",{}\n", r.note));
        }
        super::write_bytes_atomic(path, s.as_bytes())
    }
}
