//! The radiance field: input encodings (and the vector sine and cosine, and the octaves by
//! the double-angle step, they are evaluated with), the NeRF MLP (its parameters and dfdx's
//! tape in `mlp`, the fully fused computation in `fused`, its register-tiled products in
//! `kernel`), and the output activations. Knows nothing of rays, methods or files.

pub mod activations;
pub mod encoding;
pub mod fused;
pub mod kernel;
pub mod mlp;
pub mod networks;
pub mod octaves;
pub mod simd;
pub mod sincos;
