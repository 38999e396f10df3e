//! Validation during training: a fixed subset of validation rays per pyramid level,
//! rendered deterministically, scored as PSNR per level.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

use crate::data::manifest::RayTable;
use crate::field::networks::Networks;
use crate::method::Method;
use crate::metrics::mse_to_psnr;
use crate::ray::batch::RayBatch;
use crate::render::pass::render_batch;

/// A fixed validation subset: `per_level` rays of each level, chosen with a fixed seed.
pub struct ValidationSet {
    pub levels: usize,
    pub batch: RayBatch,
    pub target: Vec<[f32; 3]>,
    pub level: Vec<u8>,
}

impl ValidationSet {
    pub fn new(table: &RayTable, levels: usize, per_level: usize, seed: u64) -> Self {
        let mut rng = Pcg64::seed_from_u64(seed ^ 0x5A11_DA7E);
        let mut idx = Vec::new();
        for j in 0..levels {
            let of_level: Vec<usize> = (0..table.len())
                .filter(|&i| table.level[i] as usize == j)
                .collect();
            if of_level.is_empty() {
                continue;
            }
            for _ in 0..per_level {
                idx.push(of_level[rng.gen_range(0..of_level.len())]);
            }
        }
        Self {
            levels,
            batch: RayBatch::gather(table, &idx),
            target: idx.iter().map(|&i| table.rgb[i]).collect(),
            level: idx.iter().map(|&i| table.level[i]).collect(),
        }
    }

    /// PSNR per level of the fine pass.
    pub fn evaluate(
        &self,
        nets: &Networks,
        method: &Method,
        bg: Option<f32>,
        chunk: usize,
    ) -> Vec<f64> {
        let mut sse = vec![0f64; self.levels];
        let mut cnt = vec![0usize; self.levels];
        let n = self.batch.len();
        let mut start = 0;
        while start < n {
            let end = (start + chunk).min(n);
            let b = self.batch.rows(start..end);
            let (_, fine, _, _) = render_batch(nets, method, bg, &b);
            for (k, i) in (start..end).enumerate() {
                let j = self.level[i] as usize;
                for c in 0..3 {
                    let e = (fine.rgb[k][c] - self.target[i][c]) as f64;
                    sse[j] += e * e;
                }
                cnt[j] += 3;
            }
            start = end;
        }
        sse.iter()
            .zip(&cnt)
            .map(|(s, &c)| {
                if c == 0 {
                    f64::NAN
                } else {
                    mse_to_psnr(s / c as f64)
                }
            })
            .collect()
    }
}
