//! The fields of a method: a coarse and a fine one (NeRF), or one shared by both passes
//! (Mip-NeRF). Which it is, and how they are built, is the method's decision
//! ([`crate::method::Method::build_networks`]).

use std::sync::Arc;

use crate::field::Field;
use crate::ray::occupancy::OccupancyGrid;

pub struct Networks {
    pub coarse: Box<dyn Field>,
    /// `None` when the method shares one MLP between the coarse and fine levels.
    pub fine: Option<Box<dyn Field>>,
    /// Where the fields' density is (a preset's `[occupancy]`): every pass narrows its
    /// rays' bounds to the occupied cells. Learned with the fields and saved with them.
    pub occupancy: Option<Arc<OccupancyGrid>>,
}

impl Networks {
    /// A copy for another thread: the weight buffers are shared (read-only during a pass).
    pub fn clone_networks(&self) -> Networks {
        Networks {
            coarse: self.coarse.clone_box(),
            fine: self.fine.as_ref().map(|f| f.clone_box()),
            occupancy: self.occupancy.clone(),
        }
    }

    /// The network of the fine pass (the shared one when there is only one).
    pub fn fine(&self) -> &dyn Field {
        self.fine.as_deref().unwrap_or(self.coarse.as_ref())
    }

    /// Index in [`Networks::mlps_mut`] of the fine pass's network.
    pub fn fine_index(&self) -> usize {
        usize::from(self.fine.is_some())
    }

    pub fn num_params(&self) -> usize {
        self.coarse.num_params() + self.fine.as_ref().map_or(0, |f| f.num_params())
    }

    /// Every distinct MLP, coarse (or shared) first: `mlp0`, `mlp1` in checkpoints.
    pub fn mlps_mut(&mut self) -> Vec<&mut Box<dyn Field>> {
        let mut v = vec![&mut self.coarse];
        if let Some(f) = self.fine.as_mut() {
            v.push(f);
        }
        v
    }

    /// Parameter names and sizes of every MLP, in [`Networks::mlps_mut`] order.
    pub fn param_layout(&mut self) -> Vec<Vec<(String, usize)>> {
        self.mlps_mut()
            .into_iter()
            .map(|m| {
                m.params_mut()
                    .into_iter()
                    .map(|(n, p)| (n, p.len()))
                    .collect()
            })
            .collect()
    }
}
