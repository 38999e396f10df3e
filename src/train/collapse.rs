//! Guard `collapse`: a run whose networks render only the background has learnt nothing,
//! and must not finish looking like a success.
//!
//! The reference point is the background-only PSNR of the validation rays (what a render
//! with no density anywhere scores; [`ValidationSet::background_psnr`]). After the warm-up,
//! a validation is *collapsed* when its PSNR is within [`COLLAPSE_MARGIN_DB`] of that at
//! every scale, or when no validation ray accumulates more than [`COLLAPSE_OPACITY`] of
//! opacity. [`COLLAPSE_PATIENCE`] collapsed validations in a row make a collapse: a run
//! that renders the background twice has settled there (painting the background colour
//! everywhere, or with every ReLU density below zero, where no gradient reaches it).
//!
//! [`ValidationSet::background_psnr`]: crate::train::validation::ValidationSet::background_psnr

use crate::train::validation::Validation;

/// A validation within this many dB of the background-only PSNR at every scale renders
/// nothing but the background.
pub const COLLAPSE_MARGIN_DB: f64 = 0.1;
/// No validation ray more opaque than this: nothing is rendered.
pub const COLLAPSE_OPACITY: f64 = 1e-3;
/// Collapsed validations in a row (after the warm-up) that make a collapse.
pub const COLLAPSE_PATIENCE: usize = 2;

/// What the guard saw when it declared a collapse.
#[derive(Clone, Debug, PartialEq)]
pub struct Collapse {
    pub iteration: usize,
    pub psnr: Vec<f64>,
    pub background_psnr: Vec<f64>,
    pub max_opacity: f64,
}

/// Watches the validations of one run.
#[derive(Clone, Debug)]
pub struct CollapseGuard {
    background_psnr: Vec<f64>,
    /// Validations at or before this iteration are not judged (the warm-up).
    warmup: usize,
    streak: usize,
}

impl CollapseGuard {
    pub fn new(background_psnr: Vec<f64>, warmup: usize) -> Self {
        Self {
            background_psnr,
            warmup,
            streak: 0,
        }
    }

    pub fn background_psnr(&self) -> &[f64] {
        &self.background_psnr
    }

    /// Whether one validation renders only the background.
    pub fn is_collapsed(&self, v: &Validation) -> bool {
        let at_background = v
            .psnr
            .iter()
            .zip(&self.background_psnr)
            .all(|(p, b)| (p - b).abs() <= COLLAPSE_MARGIN_DB || (p.is_nan() && b.is_nan()));
        at_background || v.max_opacity <= COLLAPSE_OPACITY
    }

    /// Judges the validation of `iteration`; returns the collapse once it is one.
    pub fn observe(&mut self, iteration: usize, v: &Validation) -> Option<Collapse> {
        if iteration <= self.warmup {
            return None;
        }
        if !self.is_collapsed(v) {
            self.streak = 0;
            return None;
        }
        self.streak += 1;
        (self.streak >= COLLAPSE_PATIENCE).then(|| Collapse {
            iteration,
            psnr: v.psnr.clone(),
            background_psnr: self.background_psnr.clone(),
            max_opacity: v.max_opacity,
        })
    }
}

fn db(v: &[f64]) -> String {
    let parts: Vec<String> = v.iter().map(|p| format!("{p:.2}")).collect();
    format!("[{}] dB", parts.join(", "))
}

impl std::fmt::Display for Collapse {
    /// One message: what was seen, the likely cause and the remedies.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "training collapsed: at iteration {} the validation PSNR per scale {} is within \
             {COLLAPSE_MARGIN_DB} dB of the background-only PSNR {} (largest opacity on a \
             validation ray {:.1e}): the renders are indistinguishable from the background. \
             Likely cause: early in training, with most rays showing the background, the \
             networks learnt to paint the background colour everywhere (or pushed every \
             density to zero, where ReLU densities get no gradient again), typically with a \
             learning rate too high for the scene or an object covering little of the images. \
             Remedies: a lower train.lr_init, a learning-rate warm-up \
             (train.safeguards.lr_warmup_steps), a centre-crop warm-up \
             (train.safeguards.precrop_iters), or another seed; pass --allow-collapse to \
             train on regardless",
            self.iteration,
            db(&self.psnr),
            db(&self.background_psnr),
            self.max_opacity
        )
    }
}
