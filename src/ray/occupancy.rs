//! An occupancy grid for empty-space skipping and early ray termination, after the density
//! grid of instant-NGP (Müller et al. 2022, appendix E) and nerfacc's `OccGridEstimator`
//! (Li et al. 2023). It never sees a network: every density comes from a caller's closure.
//!
//! Design notes:
//! - A `resolution`³ grid over the box [lo, hi]; cell id = x + res·(y + res·z), x fastest.
//!   Each cell keeps an EMA density value and one occupancy bit.
//! - A fresh grid holds +∞ in every cell, read as "never measured": every cell is
//!   occupied, so early training samples everywhere. The first measurement of a cell
//!   replaces the +∞ outright (+∞·decay would stay +∞ forever).
//! - An update (every `update_every` steps; [`OccupancyGrid::wants_update`]) measures all
//!   cells during the first `warmup_steps` steps, afterwards a uniformly drawn quarter of
//!   the cells plus every occupied cell, each at one jittered point inside the cell. A
//!   measured cell becomes max(value·decay, σ); then every cell is re-thresholded.
//! - Convention: values are σ per world unit, exactly what the closure returns, and a cell
//!   is occupied iff value > min(mean of all values, `threshold`), `threshold` in the same
//!   units. nerfacc instead compares σ·step with occ_thre; since the mean scales with the
//!   values, that is the same test with `threshold` = occ_thre / step
//!   ([`OccupancyConfig::with_step_threshold`]). Storing plain σ keeps the grid independent
//!   of any renderer's step size.
//! - Non-finite or negative densities from the closure count as 0 (an empty cell), so a
//!   NaN from a diverging network can neither poison the mean nor occupy a cell.
//! - Ray queries walk the cells with a 3-D DDA (Amanatides & Woo 1987) in grid
//!   coordinates; a ray crosses at most 3·res cells, and the loop is capped there, so no
//!   input can make it spin. Bad rays (non-finite, zero direction, near ≥ far, missing the
//!   box) give `None` or an empty list.
//! - All randomness comes from a PCG stream seeded from (seed, step), like
//!   [`ray_rng`](crate::ray::sampling::ray_rng).

use anyhow::{bail, ensure, Result};
use rand::Rng;

use crate::config::OccupancyTable;
use crate::data::manifest::RayTable;
use crate::ray::batch::RayBatch;
use crate::ray::sampling::ray_rng;

/// The largest resolution accepted: cell ids are u32, and 1024³ cells already take 4 GiB.
pub const MAX_RESOLUTION: usize = 1024;

/// The most sample intervals [`OccupancyGrid::march`] considers along one ray: beyond
/// 2²⁴ the step index is no longer exact in f32.
pub const MAX_MARCH_STEPS: usize = 1 << 24;

/// Stream tag mixed into the seed so the grid's draws never coincide with a ray stream.
const RNG_TAG: u64 = 0x0CC0_9A1D_5EED_0001;

const MAGIC: &[u8; 8] = b"MSNOCC01";

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OccupancyConfig {
    /// Cells per axis.
    pub resolution: usize,
    /// Steps between updates.
    pub update_every: usize,
    /// Steps during which an update measures every cell.
    pub warmup_steps: usize,
    /// EMA decay of a measured cell, in (0, 1).
    pub decay: f32,
    /// Upper bound of the occupancy threshold, in σ per world unit (module doc).
    pub threshold: f32,
}

impl Default for OccupancyConfig {
    fn default() -> Self {
        OccupancyConfig {
            resolution: 128,
            update_every: 16,
            warmup_steps: 256,
            decay: 0.95,
            threshold: 0.01,
        }
    }
}

impl OccupancyConfig {
    /// nerfacc's convention: a cell is occupied when σ·`step` > `occ_thre` (capped by the
    /// mean). Same test as σ > occ_thre / step, which is what this sets.
    pub fn with_step_threshold(self, occ_thre: f32, step: f32) -> Self {
        OccupancyConfig {
            threshold: occ_thre / step,
            ..self
        }
    }

    pub fn validate(&self) -> Result<()> {
        ensure!(
            (1..=MAX_RESOLUTION).contains(&self.resolution),
            "occupancy.resolution = {}: expected 1..={MAX_RESOLUTION}",
            self.resolution
        );
        ensure!(
            self.update_every >= 1,
            "occupancy.update_every = 0: expected at least 1"
        );
        ensure!(
            self.decay > 0.0 && self.decay < 1.0,
            "occupancy.decay = {}: expected a number in (0, 1)",
            self.decay
        );
        ensure!(
            self.threshold.is_finite() && self.threshold >= 0.0,
            "occupancy.threshold = {}: expected a finite number ≥ 0",
            self.threshold
        );
        Ok(())
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct OccupancyGrid {
    cfg: OccupancyConfig,
    lo: [f32; 3],
    hi: [f32; 3],
    /// res / (hi − lo): world → grid coordinates.
    inv_size: [f32; 3],
    values: Vec<f32>,
    /// One bit per cell, cell id `i` at bit i % 64 of word i / 64; unused bits are 0.
    bits: Vec<u64>,
    /// The threshold of the last re-thresholding (+∞ mean → `cfg.threshold`).
    thre: f32,
}

fn check_box(lo: [f32; 3], hi: [f32; 3]) -> Result<()> {
    for k in 0..3 {
        let axis = ["x", "y", "z"][k];
        ensure!(
            lo[k].is_finite() && hi[k].is_finite(),
            "occupancy box: lo.{axis} = {}, hi.{axis} = {}: expected finite bounds",
            lo[k],
            hi[k]
        );
        ensure!(
            lo[k] < hi[k],
            "occupancy box: lo.{axis} = {} ≥ hi.{axis} = {}: expected lo < hi",
            lo[k],
            hi[k]
        );
        // A box so thin that res / (hi − lo) overflows cannot be walked.
        ensure!(
            (1.0 / (hi[k] - lo[k])).is_finite(),
            "occupancy box: hi.{axis} − lo.{axis} = {} is too small",
            hi[k] - lo[k]
        );
    }
    Ok(())
}

impl OccupancyGrid {
    /// A grid with every cell unmeasured (+∞) and so occupied.
    pub fn new(cfg: OccupancyConfig, lo: [f32; 3], hi: [f32; 3]) -> Result<Self> {
        cfg.validate()?;
        check_box(lo, hi)?;
        let n = cfg.resolution.pow(3);
        let mut g = OccupancyGrid {
            cfg,
            lo,
            hi,
            inv_size: inv_size(cfg.resolution, lo, hi),
            values: vec![f32::INFINITY; n],
            bits: vec![0; n.div_ceil(64)],
            thre: cfg.threshold,
        };
        g.rethreshold();
        Ok(g)
    }

    pub fn config(&self) -> &OccupancyConfig {
        &self.cfg
    }
    pub fn lo(&self) -> [f32; 3] {
        self.lo
    }
    pub fn hi(&self) -> [f32; 3] {
        self.hi
    }
    pub fn num_cells(&self) -> usize {
        self.values.len()
    }
    /// The EMA values, by cell id (+∞: never measured).
    pub fn values(&self) -> &[f32] {
        &self.values
    }
    /// The threshold the occupancy bits were last computed with.
    pub fn threshold(&self) -> f32 {
        self.thre
    }

    pub fn cell_size(&self) -> [f32; 3] {
        let r = self.cfg.resolution as f32;
        [0, 1, 2].map(|k| (self.hi[k] - self.lo[k]) / r)
    }

    /// Whether cell `id` is occupied; false for an id outside the grid.
    pub fn is_cell_occupied(&self, id: usize) -> bool {
        id < self.values.len() && (self.bits[id / 64] >> (id % 64)) & 1 == 1
    }

    pub fn occupied_fraction(&self) -> f32 {
        let ones: u64 = self.bits.iter().map(|w| w.count_ones() as u64).sum();
        (ones as f64 / self.values.len() as f64) as f32
    }

    /// The cell holding `p`, if `p` is finite and inside [lo, hi] (faces included; a point
    /// on a face between two cells belongs to the upper one, on `hi` to the last).
    pub fn cell_of(&self, p: [f32; 3]) -> Option<u32> {
        let res = self.cfg.resolution;
        let mut id = 0usize;
        for k in (0..3).rev() {
            // Also false for NaN.
            if !(p[k] >= self.lo[k] && p[k] <= self.hi[k]) {
                return None;
            }
            let c = (((p[k] - self.lo[k]) * self.inv_size[k]) as usize).min(res - 1);
            id = id * res + c;
        }
        Some(id as u32)
    }

    /// Outside the box (or non-finite) is not occupied.
    pub fn is_occupied_at(&self, p: [f32; 3]) -> bool {
        self.cell_of(p)
            .is_some_and(|c| self.is_cell_occupied(c as usize))
    }

    /// Steps at which training should call [`update`](Self::update).
    pub fn wants_update(&self, step: usize) -> bool {
        step.is_multiple_of(self.cfg.update_every)
    }

    /// The cells one update at `step` measures, in increasing id, and one point for each,
    /// uniform inside its (closed) cell: all cells during warm-up; afterwards ⌊n/4⌋ distinct cells
    /// drawn uniformly plus every occupied cell.
    pub fn update_points(&self, step: usize, seed: u64) -> (Vec<u32>, Vec<[f32; 3]>) {
        let n = self.values.len();
        let mut rng = ray_rng(seed ^ RNG_TAG, step);
        let cells: Vec<u32> = if step < self.cfg.warmup_steps {
            (0..n as u32).collect()
        } else {
            let mut chosen = self.bits.clone();
            for i in rand::seq::index::sample(&mut rng, n, n / 4).into_iter() {
                chosen[i / 64] |= 1 << (i % 64);
            }
            (0..n as u32)
                .filter(|&i| (chosen[i as usize / 64] >> (i % 64)) & 1 == 1)
                .collect()
        };
        let res = self.cfg.resolution;
        let size = self.cell_size();
        let points = cells
            .iter()
            .map(|&id| {
                let id = id as usize;
                let c = [id % res, id / res % res, id / (res * res)];
                [0, 1, 2].map(|k| {
                    let u: f32 = rng.gen();
                    // Rounding may reach the upper face (the cell's closure), never past it.
                    let upper = self.lo[k] + (c[k] + 1) as f32 * size[k];
                    (self.lo[k] + (c[k] as f32 + u) * size[k]).min(upper)
                })
            })
            .collect();
        (cells, points)
    }

    /// Folds one measurement per cell into the EMA (value ← max(value·decay, σ); an
    /// unmeasured +∞ cell takes σ), then re-thresholds every cell. Pairs beyond the shorter
    /// slice and ids outside the grid are ignored; a repeated id is folded in each time.
    pub fn apply_update(&mut self, cells: &[u32], densities: &[f32]) {
        let decay = self.cfg.decay;
        for (&id, &s) in cells.iter().zip(densities) {
            let Some(v) = self.values.get_mut(id as usize) else {
                continue;
            };
            // Non-finite or negative densities count as empty (module doc).
            let s = if s.is_finite() && s > 0.0 { s } else { 0.0 };
            *v = if v.is_finite() {
                (*v * decay).max(s)
            } else {
                s
            };
        }
        self.rethreshold();
    }

    /// One full update at `step`: [`update_points`](Self::update_points), the densities
    /// from `density` (σ per world unit, one per point), [`apply_update`](Self::apply_update).
    /// Runs whether or not [`wants_update`](Self::wants_update) holds.
    pub fn update(
        &mut self,
        step: usize,
        seed: u64,
        mut density: impl FnMut(&[[f32; 3]]) -> Vec<f32>,
    ) {
        let (cells, points) = self.update_points(step, seed);
        let sigma = density(&points);
        self.apply_update(&cells, &sigma);
    }

    fn rethreshold(&mut self) {
        // f64: an f32 sum over millions of cells would drift.
        let mean = self.values.iter().map(|&v| v as f64).sum::<f64>() / self.values.len() as f64;
        self.thre = if mean < self.cfg.threshold as f64 {
            mean as f32
        } else {
            self.cfg.threshold
        };
        let thre = self.thre;
        self.bits.fill(0);
        for (i, &v) in self.values.iter().enumerate() {
            if v > thre {
                self.bits[i / 64] |= 1 << (i % 64);
            }
        }
    }

    /// Calls `f(t0, t1)` for each maximal run of occupied cells along o + t·d within
    /// [near, far], in ray order (runs of positive length only).
    fn for_each_occupied_run(
        &self,
        o: [f32; 3],
        d: [f32; 3],
        near: f32,
        far: f32,
        mut f: impl FnMut(f32, f32),
    ) {
        let finite = o.iter().chain(&d).all(|x| x.is_finite());
        if !finite || !near.is_finite() || !far.is_finite() || !(near < far) {
            return;
        }
        let res = self.cfg.resolution as i64;
        let res_f = self.cfg.resolution as f32;
        // Grid coordinates: cell faces at the integers 0..=res.
        let og = [0, 1, 2].map(|k| (o[k] - self.lo[k]) * self.inv_size[k]);
        let dg = [0, 1, 2].map(|k| d[k] * self.inv_size[k]);
        if dg.iter().all(|&x| x == 0.0) {
            return;
        }
        // Clip [near, far] to the box (slabs).
        let (mut t0, mut t1) = (near, far);
        for k in 0..3 {
            if dg[k] == 0.0 {
                if !(og[k] >= 0.0 && og[k] <= res_f) {
                    return;
                }
            } else {
                let a = (0.0 - og[k]) / dg[k];
                let b = (res_f - og[k]) / dg[k];
                t0 = t0.max(a.min(b));
                t1 = t1.min(a.max(b));
            }
        }
        if !(t0 < t1) {
            return;
        }
        let mut cell = [0i64; 3];
        let mut step = [0i64; 3];
        let mut next = [f32::INFINITY; 3];
        // The time at which the ray leaves cell c along axis k.
        let exit = |k: usize, c: i64| -> f32 {
            if dg[k] > 0.0 {
                ((c + 1) as f32 - og[k]) / dg[k]
            } else if dg[k] < 0.0 {
                (c as f32 - og[k]) / dg[k]
            } else {
                f32::INFINITY
            }
        };
        for k in 0..3 {
            let p = og[k] + t0 * dg[k];
            cell[k] = (p.floor() as i64).clamp(0, res - 1);
            step[k] = if dg[k] > 0.0 {
                1
            } else if dg[k] < 0.0 {
                -1
            } else {
                0
            };
            next[k] = exit(k, cell[k]);
        }
        let r = res as usize;
        let mut run: Option<(f32, f32)> = None;
        let mut t_in = t0;
        // A line meets at most 3·res − 2 cells; the cap only guards against rounding.
        for _ in 0..3 * r + 3 {
            let t_out = next[0].min(next[1]).min(next[2]).min(t1).max(t_in);
            let id = cell[0] as usize + r * (cell[1] as usize + r * cell[2] as usize);
            if t_out > t_in && self.is_cell_occupied(id) {
                run = match run {
                    Some((a, b)) if b >= t_in => Some((a, t_out)),
                    Some((a, b)) => {
                        f(a, b);
                        Some((t_in, t_out))
                    }
                    None => Some((t_in, t_out)),
                };
            }
            if t_out >= t1 {
                break;
            }
            let k = if next[0] <= next[1] && next[0] <= next[2] {
                0
            } else if next[1] <= next[2] {
                1
            } else {
                2
            };
            cell[k] += step[k];
            if cell[k] < 0 || cell[k] >= res {
                break;
            }
            next[k] = exit(k, cell[k]);
            t_in = t_out;
        }
        if let Some((a, b)) = run {
            f(a, b);
        }
    }

    /// The part of [near, far] along o + t·d from where the ray enters its first occupied
    /// cell to where it leaves its last one; `None` if it meets none (or the ray is bad:
    /// non-finite, zero direction, near ≥ far).
    pub fn occupied_span(
        &self,
        o: [f32; 3],
        d: [f32; 3],
        near: f32,
        far: f32,
    ) -> Option<(f32, f32)> {
        let mut span: Option<(f32, f32)> = None;
        self.for_each_occupied_run(o, d, near, far, |a, b| {
            span = Some(span.map_or((a, b), |(s, _)| (s, b)));
        });
        span
    }

    /// Ray marching with empty-space skipping. The candidate intervals are [t_k, t_{k+1}]
    /// with fenceposts t_k = s + k·dt, s = near + u·dt (f32, in that order), k ≥ 0,
    /// t_{k+1} ≤ far, u the jitter (0 without; clamped to [0, 1), NaN → 0). Kept: those
    /// of positive length whose midpoint (t_k + t_{k+1})/2 lies in an occupied cell
    /// ([`is_occupied_at`](Self::is_occupied_at)), in ray order; neighbours share their
    /// endpoint exactly. Only candidates near the occupied runs the DDA finds are looked
    /// at, so empty space costs one DDA step per cell, not one per dt. At most
    /// [`MAX_MARCH_STEPS`] candidates; a bad ray or dt (≤ 0, non-finite) gives nothing.
    pub fn march(
        &self,
        o: [f32; 3],
        d: [f32; 3],
        near: f32,
        far: f32,
        dt: f32,
        jitter: Option<f32>,
    ) -> Vec<(f32, f32)> {
        let mut out = Vec::new();
        if !(dt > 0.0 && dt.is_finite()) {
            return out;
        }
        let u = match jitter {
            Some(u) if u > 0.0 => u.min(1.0 - f32::EPSILON / 2.0),
            _ => 0.0,
        };
        let start = near + u * dt;
        if !start.is_finite() {
            return out;
        }
        // Runs come from grid-space arithmetic, the kept test from world-space points:
        // widen each run a little so that rounding cannot lose a candidate.
        let speed = [0, 1, 2]
            .map(|k| (d[k] * self.inv_size[k]).abs())
            .into_iter()
            .fold(0.0f32, f32::max);
        let slack = 1e-3 / speed;
        let k_max = MAX_MARCH_STEPS as i64 - 1;
        let mut k_next = 0i64;
        self.for_each_occupied_run(o, d, near, far, |a, b| {
            let slack = slack + 1e-6 * (a.abs() + b.abs());
            // `as` saturates (NaN → 0); the ±1 must not overflow either.
            let lo = (((a - slack - start) / dt - 0.5).floor() as i64).saturating_sub(1);
            let hi = (((b + slack - start) / dt - 0.5).ceil() as i64).saturating_add(1);
            for k in lo.max(k_next)..=hi.min(k_max) {
                let t0 = start + k as f32 * dt;
                let t1 = start + (k + 1) as f32 * dt;
                if !(t1 <= far) {
                    break;
                }
                let tm = 0.5 * (t0 + t1);
                if t0 < t1 && self.is_occupied_at([0, 1, 2].map(|i| o[i] + tm * d[i])) {
                    out.push((t0, t1));
                }
            }
            k_next = k_next.max(hi.saturating_add(1));
        });
        out
    }

    /// The grid as bytes: magic, config, box, threshold, values, bits, then an FNV-1a
    /// checksum of all that (little-endian throughout).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut b =
            Vec::with_capacity(header_len() + 4 * self.values.len() + 8 * self.bits.len() + 8);
        b.extend_from_slice(MAGIC);
        for x in [
            self.cfg.resolution,
            self.cfg.update_every,
            self.cfg.warmup_steps,
        ] {
            b.extend_from_slice(&(x as u64).to_le_bytes());
        }
        let floats = [self.cfg.decay, self.cfg.threshold];
        for x in floats
            .iter()
            .chain(&self.lo)
            .chain(&self.hi)
            .chain([&self.thre])
        {
            b.extend_from_slice(&x.to_bits().to_le_bytes());
        }
        for v in &self.values {
            b.extend_from_slice(&v.to_bits().to_le_bytes());
        }
        for w in &self.bits {
            b.extend_from_slice(&w.to_le_bytes());
        }
        let h = fnv1a(&b);
        b.extend_from_slice(&h.to_le_bytes());
        b
    }

    /// The inverse of [`to_bytes`](Self::to_bytes); any truncation, corruption or
    /// inconsistency is an error.
    pub fn from_bytes(b: &[u8]) -> Result<Self> {
        let what = "occupancy grid bytes";
        ensure!(
            b.len() >= header_len() + 8,
            "{what}: {} bytes, shorter than the {}-byte header",
            b.len(),
            header_len() + 8
        );
        ensure!(
            &b[..8] == MAGIC,
            "{what}: not an occupancy grid (bad magic or version)"
        );
        let (body, sum) = b.split_at(b.len() - 8);
        let u64_at = |i: usize| u64::from_le_bytes(b[i..i + 8].try_into().unwrap());
        let f32_at = |i: usize| f32::from_bits(u32::from_le_bytes(b[i..i + 4].try_into().unwrap()));
        let res = u64_at(8);
        ensure!(
            (1..=MAX_RESOLUTION as u64).contains(&res),
            "{what}: resolution {res} out of range 1..={MAX_RESOLUTION}"
        );
        let n = (res as usize).pow(3);
        let words = n.div_ceil(64);
        let want = header_len() + 4 * n + 8 * words + 8;
        ensure!(
            b.len() == want,
            "{what}: {} bytes, expected {want} for resolution {res} (truncated or padded)",
            b.len()
        );
        ensure!(
            u64::from_le_bytes(sum.try_into().unwrap()) == fnv1a(body),
            "{what}: checksum mismatch (corrupted)"
        );
        let to_usize = |x: u64, field: &str| -> Result<usize> {
            usize::try_from(x).map_err(|_| anyhow::anyhow!("{what}: {field} = {x} too large"))
        };
        let cfg = OccupancyConfig {
            resolution: res as usize,
            update_every: to_usize(u64_at(16), "update_every")?,
            warmup_steps: to_usize(u64_at(24), "warmup_steps")?,
            decay: f32_at(32),
            threshold: f32_at(36),
        };
        cfg.validate()?;
        let lo = [f32_at(40), f32_at(44), f32_at(48)];
        let hi = [f32_at(52), f32_at(56), f32_at(60)];
        check_box(lo, hi)?;
        let thre = f32_at(64);
        ensure!(
            thre.is_finite() && thre >= 0.0,
            "{what}: threshold {thre}, expected a finite number ≥ 0"
        );
        let v0 = header_len();
        let values: Vec<f32> = (0..n).map(|i| f32_at(v0 + 4 * i)).collect();
        if let Some(i) = values.iter().position(|v| !(*v >= 0.0)) {
            bail!("{what}: cell {i} holds {}, expected a value ≥ 0", values[i]);
        }
        let w0 = v0 + 4 * n;
        let bits: Vec<u64> = (0..words).map(|i| u64_at(w0 + 8 * i)).collect();
        if !n.is_multiple_of(64) {
            ensure!(
                bits[words - 1] >> (n % 64) == 0,
                "{what}: bits set past the last cell"
            );
        }
        let g = OccupancyGrid {
            cfg,
            lo,
            hi,
            inv_size: inv_size(cfg.resolution, lo, hi),
            values,
            bits,
            thre,
        };
        // The bits and threshold are stored for a bitwise round trip, yet follow from the
        // values: a mismatch means the bytes were not written by `to_bytes`.
        let mut check = g.clone();
        check.rethreshold();
        ensure!(
            check.thre.to_bits() == thre.to_bits() && check.bits == g.bits,
            "{what}: occupancy bits or threshold disagree with the values"
        );
        Ok(g)
    }
}

fn inv_size(res: usize, lo: [f32; 3], hi: [f32; 3]) -> [f32; 3] {
    [0, 1, 2].map(|k| res as f32 / (hi[k] - lo[k]))
}

/// Magic, three u64 and nine f32.
const fn header_len() -> usize {
    8 + 3 * 8 + 9 * 4
}

fn fnv1a(b: &[u8]) -> u64 {
    b.iter().fold(0xcbf2_9ce4_8422_2325, |h, &x| {
        (h ^ x as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// Early ray termination: how many leading samples (σ_i over lengths δ_i, in ray order) to
/// keep so that the transmittance in front of every kept one, exp(−Σ_{j<i} σ_j·δ_j), is at
/// least `eps`. Compares the optical depth with −ln eps instead of multiplying
/// exponentials. A non-finite or negative σ_i or δ_i counts as 0 (a product that
/// overflows is opaque); eps ≤ 0 (or NaN) keeps all, eps > 1 keeps none. Uses the shorter
/// slice's length.
pub fn keep_until_transmittance(sigma: &[f32], delta: &[f32], eps: f32) -> usize {
    let n = sigma.len().min(delta.len());
    if eps > 1.0 {
        return 0;
    }
    if !(eps > 0.0) {
        return n;
    }
    let max_depth = -eps.ln();
    let mut depth = 0.0f32;
    for i in 0..n {
        if depth > max_depth {
            return i;
        }
        let clean = |x: f32| if x.is_finite() && x > 0.0 { x } else { 0.0 };
        depth += clean(sigma[i]) * clean(delta[i]);
    }
    n
}

impl From<&OccupancyTable> for OccupancyConfig {
    fn from(t: &OccupancyTable) -> Self {
        OccupancyConfig {
            resolution: t.resolution,
            update_every: t.update_every,
            warmup_steps: t.warmup_steps,
            decay: t.decay,
            threshold: t.threshold,
        }
    }
}

impl OccupancyGrid {
    /// Narrows each ray's [near, far] to the stretch between the first and the last occupied
    /// cell it crosses ([`OccupancyGrid::occupied_span`]), so that a fixed number of samples
    /// a ray lands where the scene is. A ray that meets no occupied cell keeps its bounds:
    /// collapsing them would put NeRF's last, unbounded interval on one point.
    pub fn tighten(&self, rays: &mut RayBatch) {
        for r in 0..rays.len() {
            let (near, far) = (rays.near[r], rays.far[r]);
            if let Some((a, b)) = self.occupied_span(rays.origins[r], rays.directions[r], near, far)
            {
                if b > a {
                    rays.near[r] = a;
                    rays.far[r] = b;
                }
            }
        }
    }
}

/// The box of every sample a ray table can place: the bounds of each ray's segment from
/// `near` to `far` (a segment lies in the box of its two ends), padded by `pad` of its size
/// on each side. `None` for a table without a finite ray.
pub fn rays_box(table: &RayTable, pad: f32) -> Option<([f32; 3], [f32; 3])> {
    let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for i in 0..table.len() {
        let (o, d) = (table.origins[i], table.directions[i]);
        for t in [table.near[i], table.far[i]] {
            let p = [0, 1, 2].map(|c| o[c] + t * d[c]);
            if p.iter().all(|v| v.is_finite()) {
                for c in 0..3 {
                    lo[c] = lo[c].min(p[c]);
                    hi[c] = hi[c].max(p[c]);
                }
            }
        }
    }
    if !(0..3).all(|c| hi[c] > lo[c]) {
        return None;
    }
    let size = [0, 1, 2].map(|c| hi[c] - lo[c]);
    Some((
        [0, 1, 2].map(|c| lo[c] - pad * size[c]),
        [0, 1, 2].map(|c| hi[c] + pad * size[c]),
    ))
}
