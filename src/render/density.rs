//! The density of a method's field at given points, for the occupancy grid
//! ([`crate::ray::occupancy`]): each point is evaluated as one sample of a cell-sized
//! probe, so that every method's inputs mean what they mean along a ray.
//!
//! The probe of a point p in a grid of cell size h is a ray through p along +z: for point
//! samples, the sample p itself; for intervals, the interval of length h centred on p, on a
//! cylinder of radius h/2 (its Mip-NeRF Gaussian is about the cell's). Its footprint is h,
//! the size of the region the grid asks about. The fine (or shared) field answers.

use crate::data::camera::RayShape;
use crate::field::networks::Networks;
use crate::field::SampleGeometry;
use crate::method::Method;
use crate::ray::batch::RayBatch;
use crate::ray::sampling::Samples;
use crate::ray::volume::Spacing;

/// Points per field evaluation (the field runs its rows on every thread).
const CHUNK: usize = 8192;

/// σ (the method's density activation applied) at each point, probed at cell size `cell`.
/// Each point's value depends on that point only, not on how the points are chunked.
pub fn density_at(nets: &Networks, method: &Method, points: &[[f32; 3]], cell: f32) -> Vec<f32> {
    let spacing = method.spacing();
    let chunks: Vec<Vec<f32>> = points
        .chunks(CHUNK)
        .map(|chunk| {
            let n = chunk.len();
            let rays = RayBatch {
                origins: chunk.to_vec(),
                directions: vec![[0.0, 0.0, 1.0]; n],
                viewdirs: vec![[0.0, 0.0, 1.0]; n],
                footprint: vec![[cell, 0.0]; n],
                radius: vec![0.5 * cell; n],
                near: vec![-0.5 * cell; n],
                far: vec![0.5 * cell; n],
                shape: RayShape::Cylinder,
            };
            let (per_ray, t) = match spacing {
                Spacing::Points => (1, vec![0.0; n]),
                Spacing::Intervals => (2, (0..n).flat_map(|_| [-0.5 * cell, 0.5 * cell]).collect()),
            };
            let samples = Samples {
                per_ray,
                t,
                spacing,
            };
            let (raw, _) = nets.fine().forward(SampleGeometry::new(&rays, &samples));
            raw.iter().map(|&r| method.density(r).0).collect()
        })
        .collect();
    chunks.concat()
}
