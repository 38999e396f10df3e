//! Along one ray: sample placement (stratified, inverse-CDF) and volume compositing with
//! its backward pass, and the batch of rays a pass reads ([`batch`]). Generic over f32 and
//! f64 where tests need references. Knows nothing of networks or methods.
//! [`occupancy`]: an occupancy grid for empty-space skipping, fed densities by a closure.

pub mod batch;
pub mod occupancy;
pub mod sampling;
pub mod volume;
