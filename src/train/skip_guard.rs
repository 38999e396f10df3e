//! Guard `skipped_steps`: a run that keeps skipping steps has a cause that will not go
//! away, and must fail rather than finish looking like a success.
//!
//! A step whose loss or gradient is not finite is skipped: the weights and Adam's moments
//! are left as they were ([`crate::train::trainer::StepStats::applied`]). One bad batch is
//! then harmless. But a NaN in the training colours makes every batch that draws it
//! non-finite (with 256 rays a batch, a few NaN pixels of a small split spoil half the
//! batches), and a learning rate too high diverges for good; such a run used to end with
//! exit 0 and half its steps silently thrown away.
//!
//! Healthy runs skip nothing: the 114 of 120 runs of `tiny` variants that completed (5
//! methods × both embedded scenes × seeds 0, 1, 2) skipped 0 steps (docs/robustness.md,
//! "Every preset trains every method"). So the budget is small: a run
//! fails when more than [`MAX_SKIPPED_PERCENT`] % of its planned iterations have been
//! skipped, or [`MAX_SKIPS_IN_A_ROW`] in a row (a diverged network: no step after it is
//! finite either), whichever comes first.

use std::fmt;

/// Skipped steps in a row that stop a run.
pub const MAX_SKIPS_IN_A_ROW: usize = 10;
/// Percentage of the planned iterations that may be skipped; one more stops the run.
pub const MAX_SKIPPED_PERCENT: usize = 1;

/// Why the guard stopped a run.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SkipFailure {
    /// `count` steps in a row were skipped, up to `iteration`.
    InARow { iteration: usize, count: usize },
    /// `skipped` of the run's steps were skipped, more than the `allowed` of `planned`.
    TooMany {
        iteration: usize,
        skipped: usize,
        allowed: usize,
        planned: usize,
    },
}

impl fmt::Display for SkipFailure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SkipFailure::InARow { iteration, count } => write!(
                f,
                "training failed: {count} steps in a row up to iteration {iteration} had a \
                 non-finite loss or gradient (the network diverged)"
            )?,
            SkipFailure::TooMany {
                iteration,
                skipped,
                allowed,
                planned,
            } => write!(
                f,
                "training failed: {skipped} steps up to iteration {iteration} had a \
                 non-finite loss or gradient and were skipped, more than the {allowed} \
                 ({MAX_SKIPPED_PERCENT} % of {planned} iterations) a run may skip"
            )?,
        }
        write!(
            f,
            ". Causes, most likely first: values in the training data that overflow (the \
             ray tables are checked for non-finite values on load: look at the dataset and \
             rerun `prep`); \
             a learning rate too high for this network (--lr-scale 0.5, or a warm-up: \
             [train.safeguards] lr_warmup_steps in the preset)"
        )
    }
}

/// Counts one run's skipped steps (those of earlier, resumed processes included).
#[derive(Clone, Debug)]
pub struct SkipGuard {
    planned: usize,
    skipped: usize,
    in_a_row: usize,
}

impl SkipGuard {
    /// A run of `planned` iterations that has skipped `already_skipped` steps so far.
    pub fn new(planned: usize, already_skipped: usize) -> Self {
        Self {
            planned,
            skipped: already_skipped,
            in_a_row: 0,
        }
    }

    /// Steps a run of `planned` iterations may skip: 1 % of them, rounded down.
    pub fn allowed(planned: usize) -> usize {
        planned * MAX_SKIPPED_PERCENT / 100
    }

    pub fn skipped(&self) -> usize {
        self.skipped
    }

    /// Judges step `iteration` (1-based), `applied` or skipped; returns the failure once
    /// the run is one.
    pub fn observe(&mut self, iteration: usize, applied: bool) -> Option<SkipFailure> {
        if applied {
            self.in_a_row = 0;
            return None;
        }
        self.skipped += 1;
        self.in_a_row += 1;
        let allowed = Self::allowed(self.planned);
        if self.in_a_row >= MAX_SKIPS_IN_A_ROW {
            Some(SkipFailure::InARow {
                iteration,
                count: self.in_a_row,
            })
        } else if self.skipped > allowed {
            Some(SkipFailure::TooMany {
                iteration,
                skipped: self.skipped,
                allowed,
                planned: self.planned,
            })
        } else {
            None
        }
    }
}
