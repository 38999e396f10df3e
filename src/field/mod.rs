//! The radiance field: input encodings (and the vector sine and cosine they are evaluated
//! with), the fused dense layer, the NeRF MLP and its output activations. Knows nothing of
//! rays, methods or files.

pub mod activations;
pub mod dense;
pub mod encoding;
pub mod mlp;
pub mod networks;
pub mod simd;
pub mod sincos;
