//! msnerf: anti-aliasing in neural radiance fields, as a pipeline of stages.
//!
//! `synth` → `prep` → `train` → `render` → `score`, exchanging `.npy` and EXR files.
//! One concept a module; the binaries in `bin/` only parse arguments and call these.

pub mod camera;
pub mod config;
pub mod image_io;
pub mod io;
pub mod manifest;

// Datasets and the multiscale pyramid (prep stage).
pub mod dataset;
pub mod prep;
pub mod pyramid;

// Procedural scenes (synth stage).
pub mod synth;

// Metrics (score stage).
pub mod lpips;
pub mod metrics;
pub mod score;

// The radiance field: encodings, sampling, compositing, network, optimiser.
pub mod activations;
pub mod bench;
pub mod checkpoint;
pub mod dense;
pub mod encoding;
pub mod model;
pub mod optim;
pub mod progress;
pub mod render;
pub mod renderer;
pub mod report;
pub mod sampling;
pub mod tradeoff;
pub mod train;
pub mod volume;
