//! The checks every config value and every command-line override goes through.
//!
//! One function per kind of value (a count, a positive real, a finite real, a choice), each
//! taking where the value came from ([`Origin`]: a config file or a flag) and its name, so
//! every failure reads the same way and names the file or flag, the field, the value and
//! what is allowed. Bounds are generous but finite: a value far beyond them is a typo, and
//! would otherwise run for days or exhaust memory instead of failing.

use anyhow::{bail, Result};
use std::fmt::Display;

/// Where a value came from.
#[derive(Clone, Copy, Debug)]
pub enum Origin<'a> {
    /// A config file (its path or `embedded pipelines/...`).
    File(&'a str),
    /// A command-line flag of a stage binary.
    Flag,
}

impl Origin<'_> {
    /// The file, or "command line".
    pub fn source(&self) -> String {
        match self {
            Origin::File(source) => source.to_string(),
            Origin::Flag => "command line".to_string(),
        }
    }

    /// `"<file>: <field> = <value>"` or `"flag --<field> <value>"`.
    fn describe(&self, field: &str, value: impl Display) -> String {
        match self {
            Origin::File(source) => format!("{source}: {field} = {value}"),
            Origin::Flag => format!("flag --{field} {value}"),
        }
    }
}

/// An integer count in `[min, max]`.
pub fn count(origin: Origin, field: &str, value: usize, min: usize, max: usize) -> Result<usize> {
    if !(min..=max).contains(&value) {
        bail!(
            "{}: expected an integer in [{min}, {max}]",
            origin.describe(field, value)
        );
    }
    Ok(value)
}

/// A positive integer multiple of `step`, at most `max`.
pub fn multiple_of(
    origin: Origin,
    field: &str,
    value: usize,
    step: usize,
    max: usize,
) -> Result<usize> {
    if !(value > 0 && value.is_multiple_of(step) && value <= max) {
        bail!(
            "{}: expected a multiple of {step} in [{step}, {max}]",
            origin.describe(field, value)
        );
    }
    Ok(value)
}

/// A finite real in `[min, max]`.
pub fn real(origin: Origin, field: &str, value: f32, min: f32, max: f32) -> Result<f32> {
    if !(value.is_finite() && value >= min && value <= max) {
        bail!(
            "{}: expected a finite number in [{min}, {max}]",
            origin.describe(field, value)
        );
    }
    Ok(value)
}

/// A finite real in `(0, max]`.
pub fn positive(origin: Origin, field: &str, value: f32, max: f32) -> Result<f32> {
    if !(value.is_finite() && value > 0.0 && value <= max) {
        bail!(
            "{}: expected a finite number in (0, {max}]",
            origin.describe(field, value)
        );
    }
    Ok(value)
}

/// One of a list of allowed values.
pub fn one_of<T: PartialEq + Display + Copy>(
    origin: Origin,
    field: &str,
    value: T,
    allowed: &[T],
) -> Result<T> {
    if !allowed.contains(&value) {
        let list: Vec<String> = allowed.iter().map(|v| v.to_string()).collect();
        bail!(
            "{}: expected one of {}",
            origin.describe(field, value),
            list.join(", ")
        );
    }
    Ok(value)
}

/// Largest iteration count or period (iterations, val_every, …): 10⁸ iterations are weeks
/// of training at the fastest step this code runs.
pub const MAX_ITERATIONS: usize = 100_000_000;
/// Largest ray count of a batch, a chunk or a validation subset.
pub const MAX_RAYS: usize = 1 << 22;
/// Largest number of samples (or intervals) per ray and pass.
pub const MAX_SAMPLES: usize = 1024;
/// Largest learning rate (or learning-rate multiplier) accepted.
pub const MAX_LEARNING_RATE: f32 = 1.0;
