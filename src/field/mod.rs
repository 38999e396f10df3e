//! The radiance field: what a ray's samples evaluate to (raw density and raw colour).
//!
//! A field is a *backbone* ([`Backbone`], the preset's `[model]` table) with the
//! encoding of its inputs: it receives the sample geometry of a pass ([`SampleGeometry`]:
//! the rays and the positions along them, from which it takes points, or the Gaussians of
//! conical frustums, and the pixel footprint) and owns what it makes of them. [`Field`] is
//! the one interface the renderer, the trainer, Adam and the checkpoint see; every backbone
//! is built in one place, [`build`].
//!
//! The backbones: NeRF's MLP on positional encodings ([`mlp_field`], over the fused network
//! of [`mlp`] and [`fused`]), a dense voxel grid ([`voxel`]), and a multiresolution hash
//! grid with two small MLPs ([`hashgrid`], instant-NGP's; Zip-NeRF's anti-aliasing of it
//! in [`zip`]). The modules below them:
//! the input encodings and their guards ([`encoding`], [`inputs`]), the output activations
//! ([`activations`]), and a method's coarse and fine fields ([`networks`]). The vector code
//! they run on (the products, the sine and cosine, the octaves, the instruction set) is
//! the layer below, [`crate::cpu`]. Knows nothing of methods or files; rays only as the
//! geometry of their samples.

pub mod activations;
pub mod encoding;
pub mod fused;
pub mod hashgrid;
pub mod inputs;
pub mod mlp;
pub mod mlp_field;
pub mod networks;
pub mod voxel;
pub mod zip;

use anyhow::Result;

use crate::config::Backbone;
use crate::ray::batch::RayBatch;
use crate::ray::sampling::Samples;

pub use inputs::Encoding;

/// Where a field is evaluated in one pass: a batch of rays and each ray's positions along
/// it (points, or the fenceposts of intervals). Network row `r·evals + k` is ray r's
/// sample k.
#[derive(Clone, Copy)]
pub struct SampleGeometry<'a> {
    pub rays: &'a RayBatch,
    pub samples: &'a Samples,
}

impl<'a> SampleGeometry<'a> {
    pub fn new(rays: &'a RayBatch, samples: &'a Samples) -> Self {
        Self { rays, samples }
    }

    /// Evaluations of the pass: rays × evaluations per ray.
    pub fn len(&self) -> usize {
        self.rays.len() * self.samples.evals_per_ray()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A parameter seen as a flat f32 buffer, whatever its shape: what Adam and the checkpoint
/// see of a field.
pub trait Param {
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    fn read(&self) -> Vec<f32>;
    fn write(&mut self, values: &[f32]);
    /// The values in place, where the parameter is one flat buffer: Adam updates it there
    /// instead of copying it out and back (two copies of a hash table a step).
    fn as_mut_slice(&mut self) -> Option<&mut [f32]> {
        None
    }
}

/// A parameter that is one flat f32 buffer (the grid backbones' tables and layers).
#[derive(Clone)]
pub struct FlatParam(pub Vec<f32>);

impl Param for FlatParam {
    fn len(&self) -> usize {
        self.0.len()
    }
    fn read(&self) -> Vec<f32> {
        self.0.clone()
    }
    fn write(&mut self, values: &[f32]) {
        self.0.copy_from_slice(values);
    }
    fn as_mut_slice(&mut self) -> Option<&mut [f32]> {
        Some(&mut self.0)
    }
}

/// The upstream gradient of a pass: given the raw density (n) and raw colour (n×3), the
/// loss's gradients with respect to them.
pub type Upstream<'a> = dyn FnMut(&[f32], &[f32]) -> (Vec<f32>, Vec<f32>) + 'a;

/// Where a traced pass spent its time (seconds), for the step's breakdown.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PassTimes {
    /// Turning the sample geometry into the backbone's inputs.
    pub encoding: f64,
    pub forward: f64,
    /// The backward pass (excluding the upstream closure).
    pub backward: f64,
}

/// What a backbone costs, for the bench and the micro-batch size; optional
/// ([`Field::cost`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FieldCost {
    /// Multiply-adds of one forward evaluation (weights only, biases excluded).
    pub macs_per_sample: usize,
    /// Floats a traced pass keeps per row for its backward.
    pub kept_floats_per_row: usize,
}

/// A radiance field: raw density and raw colour at the samples of a pass. The activations
/// are the method's.
pub trait Field: Send {
    /// A copy (for a shard running on another thread), sharing read-only state.
    fn clone_box(&self) -> Box<dyn Field>;
    fn num_params(&self) -> usize;
    /// Parameters in a fixed order with stable names (checkpoint entries).
    fn params_mut(&mut self) -> Vec<(String, &mut dyn Param)>;
    /// Forward without gradients: raw density (n) and raw colour (n×3).
    fn forward(&self, at: SampleGeometry) -> (Vec<f32>, Vec<f32>);
    /// Forward, then backward. `upstream` receives the raw outputs and returns dL/d(raw
    /// density) and dL/d(raw colour); the parameter gradients are *added* to `grad_acc`
    /// (one buffer per parameter, in `params_mut` order).
    fn forward_backward(
        &mut self,
        at: SampleGeometry,
        upstream: &mut Upstream,
        grad_acc: &mut [Vec<f32>],
    ) -> PassTimes;
    /// Multiply-adds and kept activations, when the backbone reports them.
    fn cost(&self) -> Option<FieldCost> {
        None
    }
}

/// Builds a field of `backbone` on `encoding`'s inputs, seeded (same seed → same
/// parameters).
/// `encoding` must suit the backbone ([`check_inputs`]).
pub fn build(backbone: &Backbone, encoding: Encoding, seed: u64) -> Result<Box<dyn Field>> {
    check_inputs(backbone, &encoding)?;
    Ok(match backbone {
        Backbone::Mlp(shape) => Box::new(mlp_field::MlpField::new(encoding, shape, seed)?),
        Backbone::Voxel(shape) => Box::new(voxel::VoxelGrid::new(shape, seed)),
        Backbone::Hashgrid(shape) => {
            Box::new(hashgrid::HashGrid::with_encoding(shape, encoding, seed))
        }
    })
}

/// Whether a backbone reads inputs of `encoding`: the hash grid encodes the sample itself
/// (the method's position encoding must be `"hash"`), the MLP needs features to read (PE or
/// IPE), the voxel grid reads the point alone (no footprint input).
pub fn check_inputs(backbone: &Backbone, encoding: &Encoding) -> Result<()> {
    let hash = matches!(encoding.position, inputs::PositionEncoding::Hash { .. });
    match backbone {
        Backbone::Hashgrid(_) if !hash => anyhow::bail!(
            "the hash-grid backbone ([model] kind = \"hashgrid\") encodes the samples itself, \
             but the method encodes them with {:?}: use a method with position_encoding = \
             \"hash\" (grid, grid_scale_pe, grid_scale_log, zip)",
            encoding.position
        ),
        Backbone::Mlp(_) | Backbone::Voxel(_) if hash => anyhow::bail!(
            "the method has position_encoding = \"hash\", which only the hash-grid backbone \
             reads: use a preset with [model] kind = \"hashgrid\" (e.g. grid)"
        ),
        Backbone::Voxel(_) if encoding.scale_features() > 0 => anyhow::bail!(
            "the voxel backbone reads no footprint input: use a method with scale_input = \"none\""
        ),
        _ => Ok(()),
    }
}
