//! Along one ray: sample placement (stratified, inverse-CDF) and volume compositing with
//! its backward pass, and the batch of rays a pass reads ([`batch`]). Generic over f32 and
//! f64 where tests need references. Knows nothing of networks or methods.

pub mod batch;
pub mod sampling;
pub mod volume;
