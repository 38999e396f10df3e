//! Where a method puts its samples: stratified coarse samples, and fine samples by
//! inverse-CDF resampling of the coarse weights (docs/methods.md, "Sampling").

use rand_pcg::Pcg64;
use rayon::prelude::*;

use super::{Method, Sampler};
use crate::ray::batch::RayBatch;
use crate::ray::sampling::{self, ray_rng, variates, Samples};
use crate::ray::volume::Spacing;

impl Method {
    /// Coarse samples: stratified (jittered when `seed` is given, else evenly spaced).
    pub fn coarse_samples(&self, batch: &RayBatch, seed: Option<u64>) -> Samples {
        self.coarse_samples_from(batch, seed, 0)
    }

    /// [`Method::coarse_samples`] of a batch whose rays are rays `first_ray..` of a larger
    /// one: ray r draws the jitter that ray `first_ray + r` of the larger batch would, so
    /// that a batch run in parts draws what it draws whole.
    pub fn coarse_samples_from(
        &self,
        batch: &RayBatch,
        seed: Option<u64>,
        first_ray: usize,
    ) -> Samples {
        let spacing = self.spacing();
        let n_coarse = self.samples.n_coarse;
        let per_ray = match spacing {
            Spacing::Points => n_coarse,
            Spacing::Intervals => n_coarse + 1,
        };
        let mut t = vec![0f32; batch.len() * per_ray];
        t.par_chunks_mut(per_ray).enumerate().for_each(|(r, out)| {
            let (near, far) = (batch.near[r], batch.far[r]);
            match seed {
                Some(s) => {
                    let mut rng = ray_rng(s, first_ray + r);
                    sampling::stratified_points(near, far, per_ray, Some(&mut rng), out)
                }
                None => sampling::stratified_points::<Pcg64>(near, far, per_ray, None, out),
            }
        });
        Samples {
            per_ray,
            t,
            spacing,
        }
    }

    /// Fine samples by inverse-CDF resampling of the coarse weights (`weights`: coarse
    /// evaluations per ray, ray-major). Points: bins between coarse midpoints, interior
    /// weights, merged with the coarse points when the sampler says so. Intervals: the
    /// (blurred) weights over the coarse intervals, new fenceposts only.
    pub fn fine_samples(
        &self,
        batch: &RayBatch,
        coarse: &Samples,
        weights: &[f32],
        seed: Option<u64>,
    ) -> Samples {
        self.fine_samples_from(batch, coarse, weights, seed, 0)
    }

    /// [`Method::fine_samples`] of rays `first_ray..` of a larger batch (as
    /// [`Method::coarse_samples_from`]).
    pub fn fine_samples_from(
        &self,
        batch: &RayBatch,
        coarse: &Samples,
        weights: &[f32],
        seed: Option<u64>,
        first_ray: usize,
    ) -> Samples {
        let n_c = coarse.evals_per_ray();
        let n_fine = self.samples.n_fine;
        let per_ray = match self.sampler {
            Sampler::Points { merge: true, .. } => coarse.per_ray + n_fine,
            Sampler::Points { merge: false, .. } => n_fine,
            Sampler::Intervals { .. } => n_fine + 1,
        };
        let mut t = vec![0f32; batch.len() * per_ray];
        t.par_chunks_mut(per_ray).enumerate().for_each(|(r, out)| {
            let tc = coarse.ray(r);
            let w = &weights[r * n_c..(r + 1) * n_c];
            let mut rng = seed.map(|s| ray_rng(s ^ 0xF1E5_F1E5, first_ray + r));
            match self.sampler {
                Sampler::Points { merge, padding } => {
                    // Bins between the coarse midpoints; the end weights have no bin (NeRF).
                    let edges: Vec<f32> = tc.windows(2).map(|p| 0.5 * (p[0] + p[1])).collect();
                    let interior = &w[1..n_c - 1];
                    let mut new = vec![0f32; n_fine];
                    if n_c >= 3 {
                        sampling::sample_pdf(
                            &edges,
                            interior,
                            padding,
                            variates(&mut rng),
                            &mut new,
                        );
                    } else {
                        sampling::stratified_points::<Pcg64>(
                            tc[0],
                            tc[n_c - 1],
                            n_fine,
                            None,
                            &mut new,
                        );
                    }
                    if merge {
                        sampling::merge_sorted(tc, &new, out);
                    } else {
                        out.copy_from_slice(&new);
                    }
                }
                Sampler::Intervals { blur, padding } => {
                    let mut blurred = vec![0f32; n_c];
                    if blur {
                        sampling::blur_weights(w, &mut blurred);
                    } else {
                        blurred.copy_from_slice(w);
                    }
                    sampling::sample_pdf(tc, &blurred, padding, variates(&mut rng), out);
                }
            }
        });
        Samples {
            per_ray,
            t,
            spacing: coarse.spacing,
        }
    }
}
