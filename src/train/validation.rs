//! Validation during training: a fixed subset of validation rays per pyramid level,
//! rendered deterministically, scored as PSNR per level — and what a network that renders
//! nothing would score there (the background-only PSNR), to tell a collapsed run from one
//! that learns.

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
    /// The scene's background colour (None: black, no background is added).
    pub background: Option<f32>,
}

/// One validation of the networks.
#[derive(Clone, Debug, PartialEq)]
pub struct Validation {
    /// PSNR per level of the fine pass.
    pub psnr: Vec<f64>,
    /// The largest accumulated opacity over the validation rays.
    pub max_opacity: f64,
}

impl ValidationSet {
    pub fn new(
        table: &RayTable,
        levels: usize,
        per_level: usize,
        seed: u64,
        background: Option<f32>,
    ) -> Self {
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
            background,
        }
    }

    /// PSNR per level of a render with no density anywhere: every ray shows the background
    /// (black where the scene has none). A run whose validation stays there has collapsed.
    pub fn background_psnr(&self) -> Vec<f64> {
        let bg = self.background.unwrap_or(0.0);
        self.psnr_of(|_| [bg; 3])
    }

    /// PSNR per level of the colours `pixel(i)` of validation ray i.
    fn psnr_of(&self, pixel: impl Fn(usize) -> [f32; 3]) -> Vec<f64> {
        let mut sse = vec![0f64; self.levels];
        let mut cnt = vec![0usize; self.levels];
        for i in 0..self.target.len() {
            let (j, p) = (self.level[i] as usize, pixel(i));
            for c in 0..3 {
                let e = (p[c] - self.target[i][c]) as f64;
                sse[j] += e * e;
            }
            cnt[j] += 3;
        }
        let psnr = |(s, &c): (&f64, &usize)| {
            if c == 0 {
                f64::NAN
            } else {
                mse_to_psnr(s / c as f64)
            }
        };
        sse.iter().zip(&cnt).map(psnr).collect()
    }

    /// Renders the validation rays (fine pass, deterministic samples) in chunks of `chunk`.
    pub fn evaluate(&self, nets: &Networks, method: &Method, chunk: usize) -> Validation {
        let n = self.batch.len();
        let mut rgb = Vec::with_capacity(n);
        let mut max_opacity = 0f64;
        let mut start = 0;
        while start < n {
            let end = (start + chunk).min(n);
            let b = self.batch.rows(start..end);
            let (_, fine, _, _) = render_batch(nets, method, self.background, &b);
            rgb.extend(fine.rgb);
            max_opacity = fine.acc.iter().fold(max_opacity, |m, &a| m.max(a as f64));
            start = end;
        }
        Validation {
            psnr: self.psnr_of(|i| rgb[i]),
            max_opacity,
        }
    }
}
