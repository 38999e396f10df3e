//! A dense voxel grid (`[model] kind = "voxel"`): four raw values per grid vertex (density
//! and colour, before the method's activations), trilinearly interpolated at each sample.
//!
//! The smallest backbone that is not the MLP, kept to prove the seam: it owns its encoding
//! (the interpolation of the sample's position: the point, or the centre of the interval)
//! and ignores the method's encodings, view direction and footprint. Outside the cube the
//! raw outputs are zero (zero padding), with zero gradient.

use std::time::Instant;

use rand::{Rng, SeedableRng};

use crate::config::VoxelShape;
use crate::field::FlatParam as Values;
use crate::field::{Field, FieldCost, Param, PassTimes, SampleGeometry, Upstream};

/// Raw values per vertex: density, then red, green, blue.
const CHANNELS: usize = 4;

/// The grid: `n`³ vertices spanning [−bound, bound]³, values vertex-major (x fastest),
/// [`CHANNELS`] per vertex.
#[derive(Clone)]
pub struct VoxelGrid {
    n: usize,
    bound: f32,
    values: Values,
}

/// The eight vertices around a point and their trilinear weights.
type Corners = [(usize, f32); 8];

impl VoxelGrid {
    /// A grid with seeded initial values: densities U(0, 0.1) (a ReLU of a negative raw
    /// density would pass no gradient), colours U(−0.1, 0.1).
    pub fn new(shape: &VoxelShape, seed: u64) -> Self {
        let n = shape.resolution;
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
        let mut values = vec![0f32; n * n * n * CHANNELS];
        for v in values.chunks_exact_mut(CHANNELS) {
            v[0] = rng.gen_range(0.0..0.1);
            for c in &mut v[1..] {
                *c = rng.gen_range(-0.1..0.1);
            }
        }
        Self {
            n,
            bound: shape.bound,
            values: Values(values),
        }
    }

    /// The vertices and weights of trilinear interpolation at `p`; `None` outside the cube
    /// (or for a non-finite point).
    fn corners(&self, p: [f32; 3]) -> Option<Corners> {
        let cells = (self.n - 1) as f32;
        let mut base = [0usize; 3];
        let mut frac = [0f32; 3];
        for c in 0..3 {
            // Grid coordinate in [0, n − 1].
            let g = (p[c] + self.bound) / (2.0 * self.bound) * cells;
            if !(g >= 0.0 && g <= cells) {
                return None;
            }
            let i = (g.floor() as usize).min(self.n - 2);
            base[c] = i;
            frac[c] = g - i as f32;
        }
        let mut out = [(0usize, 0f32); 8];
        for (k, o) in out.iter_mut().enumerate() {
            let bit = |c: usize| (k >> c) & 1;
            let w = (0..3)
                .map(|c| if bit(c) == 1 { frac[c] } else { 1.0 - frac[c] })
                .product();
            let (x, y, z) = (base[0] + bit(0), base[1] + bit(1), base[2] + bit(2));
            *o = ((z * self.n + y) * self.n + x, w);
        }
        Some(out)
    }

    /// The interpolation corners of every evaluation of a pass, in row order.
    fn pass_corners(&self, at: SampleGeometry) -> Vec<Option<Corners>> {
        let (rays, samples) = (at.rays, at.samples);
        let evals = samples.evals_per_ray();
        let mut out = Vec::with_capacity(at.len());
        for r in 0..rays.len() {
            let (o, d) = (rays.origins[r], rays.directions[r]);
            let t = samples.ray(r);
            for k in 0..evals {
                let tk = samples.spacing.eval_depth(t, k);
                out.push(self.corners([0, 1, 2].map(|c| o[c] + tk * d[c])));
            }
        }
        out
    }

    /// Raw density and colour of each evaluation from its corners.
    fn interpolate(&self, corners: &[Option<Corners>]) -> (Vec<f32>, Vec<f32>) {
        let (mut sigma, mut rgb) = (vec![0f32; corners.len()], vec![0f32; 3 * corners.len()]);
        let v = &self.values.0;
        for (i, cs) in corners.iter().enumerate() {
            for &(vertex, w) in cs.iter().flatten() {
                let at = vertex * CHANNELS;
                sigma[i] += w * v[at];
                for c in 0..3 {
                    rgb[3 * i + c] += w * v[at + 1 + c];
                }
            }
        }
        (sigma, rgb)
    }
}

impl Field for VoxelGrid {
    fn clone_box(&self) -> Box<dyn Field> {
        Box::new(self.clone())
    }

    fn num_params(&self) -> usize {
        self.values.len()
    }

    fn params_mut(&mut self) -> Vec<(String, &mut dyn Param)> {
        vec![("grid".to_string(), &mut self.values as &mut dyn Param)]
    }

    fn forward(&self, at: SampleGeometry) -> (Vec<f32>, Vec<f32>) {
        self.interpolate(&self.pass_corners(at))
    }

    fn forward_backward(
        &mut self,
        at: SampleGeometry,
        upstream: &mut Upstream,
        grad_acc: &mut [Vec<f32>],
    ) -> PassTimes {
        let t0 = Instant::now();
        let corners = self.pass_corners(at);
        let (sigma, rgb) = self.interpolate(&corners);
        let forward = t0.elapsed().as_secs_f64();
        let (gs, gc) = upstream(&sigma, &rgb);
        let t1 = Instant::now();
        // The interpolation is linear in the values: each sample's output gradient goes to
        // its eight vertices by the same weights, added in row order (deterministic).
        let g = &mut grad_acc[0];
        for (i, cs) in corners.iter().enumerate() {
            for &(vertex, w) in cs.iter().flatten() {
                let at = vertex * CHANNELS;
                g[at] += w * gs[i];
                for c in 0..3 {
                    g[at + 1 + c] += w * gc[3 * i + c];
                }
            }
        }
        PassTimes {
            encoding: 0.0,
            forward,
            backward: t1.elapsed().as_secs_f64(),
        }
    }

    fn cost(&self) -> Option<FieldCost> {
        Some(FieldCost {
            macs_per_sample: 8 * CHANNELS,
            kept_floats_per_row: 0,
        })
    }
}
