//! Along one ray: sample placement (stratified, inverse-CDF) and volume compositing with
//! its backward pass. Generic over f32 and f64 where tests need references.

pub mod batch;
pub mod sampling;
pub mod volume;
