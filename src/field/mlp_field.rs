//! NeRF's field: the sample geometry encoded by the method's [`Encoding`] (PE or IPE, the
//! footprint input, the view directions), then the fused MLP of [`crate::field::mlp`].

use std::ops::Range;
use std::time::Instant;

use anyhow::Result;

use crate::config::MlpShape;
use crate::field::mlp::{build_mlp_with, Mlp};
use crate::field::{Encoding, Field, FieldCost, Param, PassTimes, SampleGeometry, Upstream};

/// The MLP on its encoded inputs.
#[derive(Clone)]
pub struct MlpField {
    encoding: Encoding,
    mlp: Mlp,
}

impl MlpField {
    pub fn new(encoding: Encoding, shape: &MlpShape, seed: u64) -> Result<Self> {
        let mlp = build_mlp_with(
            encoding.position_features(),
            shape.width,
            shape.depth,
            shape.skip,
            shape.init,
            seed,
        )?;
        Ok(Self { encoding, mlp })
    }
}

impl Field for MlpField {
    fn clone_box(&self) -> Box<dyn Field> {
        Box::new(MlpField {
            encoding: self.encoding,
            mlp: self.mlp.clone_shared(),
        })
    }

    fn num_params(&self) -> usize {
        self.mlp.num_params()
    }

    fn params_mut(&mut self) -> Vec<(String, &mut dyn Param)> {
        self.mlp.params_mut()
    }

    /// Encodes each block of the fused network's rows just before it runs, so the features
    /// never leave the core's cache.
    fn forward(&self, at: SampleGeometry) -> (Vec<f32>, Vec<f32>) {
        let fill = |rows: Range<usize>, out: &mut [f32]| self.encoding.position_rows(at, rows, out);
        self.mlp
            .forward_blocks(&fill, self.encoding.view_features(at), at.len())
    }

    fn forward_backward(
        &mut self,
        at: SampleGeometry,
        upstream: &mut Upstream,
        grad_acc: &mut [Vec<f32>],
    ) -> PassTimes {
        let t = Instant::now();
        let (x, d, n) = self.encoding.features(at);
        let encoding = t.elapsed().as_secs_f64();
        let (forward, backward) = self.mlp.forward_backward(x, d, n, upstream, grad_acc);
        PassTimes {
            encoding,
            forward,
            backward,
        }
    }

    fn cost(&self) -> Option<FieldCost> {
        Some(FieldCost {
            macs_per_sample: self.mlp.macs_per_sample(),
            kept_floats_per_row: self.mlp.kept_floats_per_row(),
        })
    }
}
