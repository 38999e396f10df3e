//! The radiance field: input encodings, the fused dense layer, the NeRF MLP and its output
//! activations. Knows nothing of rays, methods or files.

pub mod activations;
pub mod dense;
pub mod encoding;
pub mod mlp;
pub mod networks;
