//! A method's network inputs: the position features of every sample (PE of the point, or
//! IPE of the frustum's Gaussian, then the footprint input) and the view-direction features.

use rayon::prelude::*;

use super::{Method, PositionEncoding, ScaleInput, DIRECTION_BANDS};
use crate::data::camera::footprint_at;
use crate::field::encoding;
use crate::field::mlp::DIR_FEATURES;
use crate::ray::batch::RayBatch;
use crate::ray::sampling::Samples;

impl Method {
    /// Network inputs for every evaluation of a pass: position features (rows of
    /// [`Method::position_features`]), view-direction features (rows of 27), and the
    /// number of rows.
    pub fn features(&self, batch: &RayBatch, samples: &Samples) -> (Vec<f32>, Vec<f32>, usize) {
        let in_f = self.position_features();
        let evals = samples.evals_per_ray();
        let n = batch.len() * evals;
        let mut x = vec![0f32; n * in_f];
        let mut d = vec![0f32; n * DIR_FEATURES];
        let pos_w = in_f - self.scale_features();
        x.par_chunks_mut(evals * in_f)
            .zip(d.par_chunks_mut(evals * DIR_FEATURES))
            .enumerate()
            .for_each(|(r, (xr, dr))| {
                let o = batch.origins[r];
                let dir = batch.directions[r];
                let t = samples.ray(r);
                let mut dir_enc = [0f32; DIR_FEATURES];
                encoding::positional_encoding(batch.viewdir(r), DIRECTION_BANDS, &mut dir_enc);
                for k in 0..evals {
                    let row = &mut xr[k * in_f..(k + 1) * in_f];
                    let depth = match self.position {
                        PositionEncoding::Pe { bands } => {
                            let p = [
                                o[0] + t[k] * dir[0],
                                o[1] + t[k] * dir[1],
                                o[2] + t[k] * dir[2],
                            ];
                            encoding::positional_encoding(p, bands, &mut row[..pos_w]);
                            t[k]
                        }
                        PositionEncoding::Ipe { degrees } => {
                            let (mean, var) = encoding::frustum_gaussian(
                                batch.shape,
                                o,
                                dir,
                                t[k],
                                t[k + 1],
                                batch.radius[r],
                            );
                            encoding::integrated_positional_encoding(
                                mean,
                                var,
                                degrees,
                                &mut row[..pos_w],
                            );
                            0.5 * (t[k] + t[k + 1])
                        }
                    };
                    // The footprint at the sample: s = t/f for perspective rays (t is
                    // camera depth, directions have z = −1), the NDC pixel size for NDC rays.
                    let [s0, s1] = batch.footprint[r];
                    match self.scale {
                        ScaleInput::None => {}
                        ScaleInput::Raw { multiplier } => {
                            row[pos_w] = footprint_at(s0, s1, depth) * multiplier
                        }
                        ScaleInput::Pe { bands, multiplier } => {
                            let s = footprint_at(s0, s1, depth) * multiplier;
                            encoding::footprint_encoding(s, bands, &mut row[pos_w..])
                        }
                        ScaleInput::Log { bands, reference } => {
                            let s = footprint_at(s0, s1, depth);
                            let x = encoding::safe_log_footprint(s, reference);
                            encoding::log_footprint_encoding(x, bands, &mut row[pos_w..])
                        }
                    }
                    dr[k * DIR_FEATURES..(k + 1) * DIR_FEATURES].copy_from_slice(&dir_enc);
                }
            });
        (x, d, n)
    }
}
