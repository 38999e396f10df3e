//! Every sample of one ray, for `render --dump`: depths (or frustum Gaussians), the
//! footprint, density and compositing weight of each coarse and fine sample.

use crate::data::camera::footprint_at;
use crate::field::encoding;
use crate::field::networks::Networks;
use crate::field::{Field, SampleGeometry};
use crate::method::Method;
use crate::ray::batch::RayBatch;
use crate::ray::sampling::Samples;
use crate::ray::volume::Spacing;
use crate::render::pass::{render_batch, PassOutput};

/// Every sample of one pass of one ray, as `render --dump` writes it.
#[derive(Clone, Debug, Default)]
pub struct PassSamples {
    /// Sample depth t (points), or interval midpoints (Mip-NeRF).
    pub t: Vec<f32>,
    /// Footprint at each sample, s = t / f for perspective rays (what scale_raw /
    /// scale_pe are fed, before `scale_multiplier`).
    pub footprint: Vec<f32>,
    /// Mip-NeRF: frustum Gaussian means (n×3) and diagonal variances (n×3); empty otherwise.
    pub mean: Vec<[f32; 3]>,
    pub var: Vec<[f32; 3]>,
    pub density: Vec<f32>,
    pub weight: Vec<f32>,
}

/// Renders one ray deterministically and returns every coarse and fine sample with its
/// depth, footprint (or frustum Gaussian), density and compositing weight.
pub fn inspect_ray(
    nets: &Networks,
    method: &Method,
    background: Option<f32>,
    ray: &RayBatch,
) -> (PassSamples, PassSamples) {
    let (cpass, fpass, cs, fs) = render_batch(nets, method, background, ray);
    let describe = |samples: &Samples, pass: &PassOutput, net: &dyn Field| {
        let (raw_sigma, _) = net.forward(SampleGeometry::new(ray, samples));
        let t = samples.ray(0);
        let evals = samples.evals_per_ray();
        let mut out = PassSamples::default();
        for k in 0..evals {
            let tk = match samples.spacing {
                Spacing::Points => t[k],
                Spacing::Intervals => {
                    let (m, v) = encoding::frustum_gaussian(
                        ray.shape,
                        ray.origins[0],
                        ray.directions[0],
                        t[k],
                        t[k + 1],
                        ray.radius[0],
                    );
                    out.mean.push(m);
                    out.var.push(v);
                    0.5 * (t[k] + t[k + 1])
                }
            };
            out.t.push(tk);
            out.footprint
                .push(footprint_at(ray.footprint[0][0], ray.footprint[0][1], tk));
            out.density.push(method.density(raw_sigma[k]).0);
            out.weight.push(pass.weights[k]);
        }
        out
    };
    (
        describe(&cs, &cpass, nets.coarse.as_ref()),
        describe(&fs, &fpass, nets.fine()),
    )
}
