//! msnerf: anti-aliasing in neural radiance fields, as a pipeline of stages.
//!
//! `synth` → `prep` → `train` → `render` → `score`, exchanging `.npy` and EXR files.
//! The folders are the layers, each using only those listed before it:
//!
//! - [`config`], [`io`], [`linalg`]: the configs in `pipelines/`, every file format (npy,
//!   images, training logs, run directories), matrix products;
//! - [`cpu`]: the hand-written vector kernels (the fused MLP's products, sine and cosine,
//!   the octaves of PE and IPE) behind a safe slice-based front, and the instruction set
//!   they run on;
//! - [`data`]: cameras, datasets on disk, the multiscale pyramid, prepared ray tables;
//! - [`metrics`]: image metrics;
//! - [`ray`]: what happens along one ray (sample placement, volume compositing);
//! - [`field`]: the radiance field at a pass's samples: its backbones (the MLP, a voxel
//!   grid, a hash grid) behind one trait, their input encodings, activations;
//! - [`method`]: a method resolved from its config: inputs, sampler, activations, loss;
//! - [`render`]: the coarse → fine passes and the data-parallel drivers;
//! - [`train`]: the optimiser and the training step;
//! - [`synth`]: procedural scenes;
//! - [`stages`]: one module per binary; `bin/*.rs` only parse arguments and call these.

// Numeric code: `!(x > 0.0)` is how the guards catch NaN together with out-of-range
// values, and one index over several parallel arrays reads clearer than zipped iterators.
#![allow(clippy::neg_cmp_op_on_partial_ord, clippy::needless_range_loop)]

pub mod config;
pub mod io;
pub mod linalg;

pub mod cpu;

pub mod data;
pub mod metrics;

pub mod ray;

pub mod field;

pub mod method;
pub mod render;
pub mod train;

pub mod synth;

pub mod stages;
