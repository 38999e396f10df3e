//! The inputs of a field on positional encodings: the position features of every sample
//! (PE of the point, or IPE of the frustum's Gaussian, then the footprint input) and the
//! view-direction features. Which encodings, is the method's choice ([`Encoding`]).
//!
//! A ray's samples are encoded in blocks of [`BLOCK`], each block one call of the batched
//! encoders ([`encoding::positional_encoding_rows`] and its siblings), whose sines and
//! cosines run in vector lanes.

use std::ops::Range;

use rayon::prelude::*;

use serde::{Deserialize, Serialize};

use crate::data::camera::footprint_at;
use crate::field::encoding::{self, DIR_FEATURES};
use crate::field::fused::{self, ViewDirs};
use crate::field::SampleGeometry;
use crate::ray::batch::RayBatch;
use crate::ray::sampling::Samples;
use crate::ray::volume::Spacing;

/// View-direction bands of the encoding (27 direction features).
pub const DIRECTION_BANDS: usize = 4;

/// How a sample's position is encoded.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum PositionEncoding {
    /// NeRF: PE of the sample point, bands 0..bands−1, identity included (3 + 6·bands).
    Pe { bands: usize },
    /// Mip-NeRF: IPE of the frustum's Gaussian, degrees 0..degrees−1, no identity (6·degrees).
    Ipe { degrees: usize },
    /// The backbone's own encoding of the sample (a hash grid's levels), with Zip-NeRF's
    /// anti-aliasing parts where `zip` asks for them: no position features here; only the
    /// footprint input is the method's.
    Hash { zip: ZipParts },
}

/// Zip-NeRF's anti-aliasing of a grid (Barron et al. 2023, "Zip-NeRF"), each part
/// switchable so that its share can be measured. All need intervals: they read the
/// conical frustum of each interval.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ZipParts {
    /// Each level's features scaled by ω = erf(1/√(8 σ² n²)): the share of an isotropic
    /// Gaussian of std σ (grid units of the unit cube) inside a cell of a level of n cells.
    pub downweight: bool,
    /// Six points on a hexagonal pattern around the frustum (whose mean and covariance are
    /// the frustum's), their features averaged, instead of one point at the midpoint.
    pub multisample: bool,
    /// Per level, the feature (2ω − 1)·√(ε² + mean(table²)) appended after the level's
    /// features (needs `downweight`).
    pub scale_feature: bool,
}

impl ZipParts {
    pub fn any(&self) -> bool {
        self.downweight || self.multisample || self.scale_feature
    }
}

/// What of the pixel footprint s(t) (`footprint.npy`) the network is fed, after
/// multiplying it by `multiplier`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum ScaleInput {
    None,
    /// s as one raw number (the study's `scale_raw`).
    Raw {
        multiplier: f32,
    },
    /// [sin(2^l π s), cos(2^l π s)], l < bands (the study's `scale_pe`).
    Pe {
        bands: usize,
        multiplier: f32,
    },
    /// `scale_log`: x = log₂(s / s_ref) encoded by [`encoding::log_footprint_encoding`],
    /// with s_ref the footprint of a full-resolution pixel at the near bound, taken from
    /// the training rays (0 until `Method::with_footprint_reference`). Each pyramid level
    /// is exactly one unit of x, at any image size: the input means the same at 128 and at
    /// 800 px, where s itself differs by the ratio of the focal lengths.
    Log {
        bands: usize,
        reference: f32,
    },
}

/// The encodings of a field's inputs: the position's and the footprint's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Encoding {
    pub position: PositionEncoding,
    pub scale: ScaleInput,
}

/// Samples per call of the batched encoders.
const BLOCK: usize = 16;
/// Rays per call of the batched encoder of the view directions.
const VIEW_RAYS: usize = 64;

impl Encoding {
    /// Width of the position features (the footprint features included): 63 (nerf), 64
    /// (scale_raw), 71 (scale_pe), 96 (mipnerf) with the default bands.
    pub fn position_features(&self) -> usize {
        let pos = match self.position {
            PositionEncoding::Pe { bands } => 3 + 6 * bands,
            PositionEncoding::Ipe { degrees } => 6 * degrees,
            PositionEncoding::Hash { .. } => 0,
        };
        pos + self.scale_features()
    }

    /// Width of the footprint features, the last columns of the position features.
    pub fn scale_features(&self) -> usize {
        match self.scale {
            ScaleInput::None => 0,
            ScaleInput::Raw { .. } => 1,
            ScaleInput::Pe { bands, .. } | ScaleInput::Log { bands, .. } => 2 * bands,
        }
    }

    /// Network inputs for every evaluation of a pass: position features (rows of
    /// [`Encoding::position_features`]), view-direction features (one row of 27 per ray,
    /// shared by its samples), and the number of rows.
    pub fn features(&self, at: SampleGeometry) -> (Vec<f32>, ViewDirs, usize) {
        (self.position_rows_all(at), self.view_features(at), at.len())
    }

    /// The position features (rows of [`Encoding::position_features`]) of every evaluation
    /// of a pass: for a [`PositionEncoding::Hash`] field only its footprint features.
    pub fn position_rows_all(&self, at: SampleGeometry) -> Vec<f32> {
        let (batch, samples) = (at.rays, at.samples);
        let in_f = self.position_features();
        let evals = samples.evals_per_ray();
        // Every element is written below (rows of exactly the encoders' widths).
        let mut x = fused::pooled_vec(at.len() * in_f);
        if in_f > 0 {
            x.par_chunks_mut(evals * in_f)
                .enumerate()
                .for_each(|(r, xr)| self.ray_features(batch, samples, r, 0..evals, xr));
        }
        x
    }

    /// The position features of network rows `rows` of a pass (row `r·evals + k` is ray
    /// r's sample k, as in [`Encoding::features`]) into `out` (rows of
    /// [`Encoding::position_features`]); the same bits as those rows of `features`.
    /// Rendering encodes each block of the fused network's rows just before it runs, so the
    /// features never leave the core's cache.
    pub fn position_rows(&self, at: SampleGeometry, rows: Range<usize>, out: &mut [f32]) {
        let (batch, samples) = (at.rays, at.samples);
        let in_f = self.position_features();
        let evals = samples.evals_per_ray();
        assert_eq!(out.len(), rows.len() * in_f, "feature rows of another size");
        let mut i = rows.start;
        while i < rows.end {
            let (r, k) = (i / evals, i % evals);
            let k_end = evals.min(k + rows.end - i);
            let at = (i - rows.start) * in_f;
            let xr = &mut out[at..at + (k_end - k) * in_f];
            self.ray_features(batch, samples, r, k..k_end, xr);
            i += k_end - k;
        }
    }

    /// The view-direction features of a pass: one row of 27 per ray, shared by its samples
    /// (every element written). Rays go to the batched encoder [`VIEW_RAYS`] at a time: one
    /// call a ray filled one of a vector block's sixteen points and cost a Mip-NeRF `cpu`
    /// pass (16 samples a ray) about a tenth of its encoding time.
    pub fn view_features(&self, at: SampleGeometry) -> ViewDirs {
        let (batch, samples) = (at.rays, at.samples);
        let mut d = fused::pooled_vec(batch.len() * DIR_FEATURES);
        d.par_chunks_mut(VIEW_RAYS * DIR_FEATURES)
            .enumerate()
            .for_each(|(c, dc)| {
                let mut dirs = [[0f32; 3]; VIEW_RAYS];
                let dirs = &mut dirs[..dc.len() / DIR_FEATURES];
                for (i, v) in dirs.iter_mut().enumerate() {
                    *v = batch.viewdir(c * VIEW_RAYS + i);
                }
                encoding::positional_encoding_rows(dirs, DIRECTION_BANDS, dc, DIR_FEATURES);
            });
        ViewDirs::per_ray(d, samples.evals_per_ray())
    }

    /// The position and footprint features of samples `ks` of ray `r` into `xr` (its rows
    /// from sample `ks.start` on), block by block.
    fn ray_features(
        &self,
        batch: &RayBatch,
        samples: &Samples,
        r: usize,
        ks: Range<usize>,
        xr: &mut [f32],
    ) {
        let in_f = self.position_features();
        let pos_w = in_f - self.scale_features();
        let t = samples.ray(r);
        for k0 in ks.clone().step_by(BLOCK) {
            let m = BLOCK.min(ks.end - k0);
            let rows = &mut xr[(k0 - ks.start) * in_f..(k0 - ks.start + m) * in_f];
            let depth = self.encode_positions(batch, samples.spacing, r, &t[k0..], m, rows);
            self.encode_footprints(batch.footprint[r], &depth[..m], &mut rows[pos_w..]);
        }
    }

    /// The position features of `m` samples of ray `r` (`t` from the first sample on) into
    /// `rows` (rows of [`Encoding::position_features`]); returns each sample's depth for its
    /// footprint: the point's t, or the midpoint of the interval. PE of intervals encodes
    /// their midpoints; IPE needs intervals (the method's resolution refuses points).
    fn encode_positions(
        &self,
        batch: &RayBatch,
        spacing: Spacing,
        r: usize,
        t: &[f32],
        m: usize,
        rows: &mut [f32],
    ) -> [f32; BLOCK] {
        let stride = self.position_features();
        let (o, dir) = (batch.origins[r], batch.directions[r]);
        let mut depth = [0f32; BLOCK];
        match self.position {
            PositionEncoding::Hash { .. } => {
                for (k, dk) in depth.iter_mut().enumerate().take(m) {
                    *dk = spacing.eval_depth(t, k);
                }
            }
            PositionEncoding::Pe { bands } => {
                let mut p = [[0f32; 3]; BLOCK];
                for k in 0..m {
                    depth[k] = spacing.eval_depth(t, k);
                    p[k] = [0, 1, 2].map(|c| o[c] + depth[k] * dir[c]);
                }
                encoding::positional_encoding_rows(&p[..m], bands, rows, stride);
            }
            PositionEncoding::Ipe { degrees } => {
                assert_eq!(spacing, Spacing::Intervals, "IPE of points");
                // The whole block's segments at once (lanes past m are [0, 0], never read).
                let (mut t0, mut t1) = ([0f32; BLOCK], [0f32; BLOCK]);
                t0[..m].copy_from_slice(&t[..m]);
                t1[..m].copy_from_slice(&t[1..=m]);
                let lift = encoding::RayLift::new(o, dir);
                let (mean, var) = lift.segments(batch.shape, &t0, &t1, batch.radius[r]);
                for k in 0..m {
                    depth[k] = 0.5 * (t0[k] + t1[k]);
                }
                encoding::integrated_positional_encoding_rows(
                    &mean[..m],
                    &var[..m],
                    degrees,
                    rows,
                    stride,
                );
            }
        }
        depth
    }

    /// The footprint features of samples at `depth` along a ray of footprint (s0, s1) into
    /// `rows` (starting at a row's first footprint column, rows of
    /// [`Encoding::position_features`]). The footprint at a sample: s = t/f for perspective
    /// rays (t is camera depth, directions have z = −1), the NDC pixel size for NDC rays.
    fn encode_footprints(&self, [s0, s1]: [f32; 2], depth: &[f32], rows: &mut [f32]) {
        let stride = self.position_features();
        let mut s = [0f32; BLOCK];
        let s = &mut s[..depth.len()];
        match self.scale {
            ScaleInput::None => {}
            ScaleInput::Raw { multiplier } => {
                for (k, &z) in depth.iter().enumerate() {
                    rows[k * stride] = footprint_at(s0, s1, z) * multiplier;
                }
            }
            ScaleInput::Pe { bands, multiplier } => {
                for (sk, &z) in s.iter_mut().zip(depth) {
                    *sk = footprint_at(s0, s1, z) * multiplier;
                }
                encoding::footprint_encoding_rows(s, bands, rows, stride);
            }
            ScaleInput::Log { bands, reference } => {
                for (xk, &z) in s.iter_mut().zip(depth) {
                    *xk = encoding::safe_log_footprint(footprint_at(s0, s1, z), reference);
                }
                encoding::log_footprint_encoding_rows(s, bands, rows, stride);
            }
        }
    }
}
