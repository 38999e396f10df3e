//! A batch of rays gathered from a prepared ray table, in the struct-of-arrays layout the
//! passes read.

use crate::data::camera::safe_normalize;
use crate::data::camera::RayShape;
use crate::data::manifest::RayTable;

/// A batch of rays, gathered from a ray table (struct of arrays). See
/// [`crate::data::manifest::RayTable`] for what each column means.
#[derive(Clone, Debug, Default)]
pub struct RayBatch {
    pub origins: Vec<[f32; 3]>,
    pub directions: Vec<[f32; 3]>,
    /// Unit view directions for the direction encoding; empty = normalised `directions`
    /// (NDC scenes carry the world directions here, their `directions` being NDC).
    pub viewdirs: Vec<[f32; 3]>,
    /// Pixel footprint s(t) = s0 + s1·t as (s0, s1) ([`crate::data::camera::footprint_at`]).
    pub footprint: Vec<[f32; 2]>,
    pub radius: Vec<f32>,
    pub near: Vec<f32>,
    pub far: Vec<f32>,
    /// Cone (perspective rays) or cylinder (NDC rays), for Mip-NeRF's frustums.
    pub shape: RayShape,
}

/// `v[i]` for every index; empty stays empty (an absent optional column).
fn pick<T: Copy>(v: &[T], indices: impl Iterator<Item = usize>) -> Vec<T> {
    if v.is_empty() {
        Vec::new()
    } else {
        indices.map(|i| v[i]).collect()
    }
}

impl RayBatch {
    pub fn len(&self) -> usize {
        self.origins.len()
    }
    pub fn is_empty(&self) -> bool {
        self.origins.is_empty()
    }
    /// Gathers rows `indices` of a ray table.
    pub fn gather(table: &RayTable, indices: &[usize]) -> Self {
        let ix = || indices.iter().copied();
        Self {
            origins: pick(&table.origins, ix()),
            directions: pick(&table.directions, ix()),
            viewdirs: pick(&table.viewdirs, ix()),
            footprint: pick(&table.footprint, ix()),
            radius: pick(&table.radius, ix()),
            near: pick(&table.near, ix()),
            far: pick(&table.far, ix()),
            shape: table.shape,
        }
    }
    /// Rays `range` of this batch.
    pub fn rows(&self, range: std::ops::Range<usize>) -> Self {
        let ix = || range.clone();
        Self {
            origins: pick(&self.origins, ix()),
            directions: pick(&self.directions, ix()),
            viewdirs: pick(&self.viewdirs, ix()),
            footprint: pick(&self.footprint, ix()),
            radius: pick(&self.radius, ix()),
            near: pick(&self.near, ix()),
            far: pick(&self.far, ix()),
            shape: self.shape,
        }
    }
    /// Rows `range` of a ray table.
    pub fn slice(table: &RayTable, range: std::ops::Range<usize>) -> Self {
        Self::gather(table, &range.collect::<Vec<_>>())
    }
    /// The unit view direction of ray r.
    pub fn viewdir(&self, r: usize) -> [f32; 3] {
        match self.viewdirs.get(r) {
            Some(v) => *v,
            None => safe_normalize(self.directions[r]),
        }
    }
}
