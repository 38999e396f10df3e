//! A multiresolution hash-grid backbone (`[model] kind = "hashgrid"`), after Müller et al.
//! 2022 ("Instant Neural Graphics Primitives with a Multiresolution Hash Encoding").
//!
//! The encoding: `L` grids over the cube [−bound, bound]³ (mapped to [0, 1]³), level l of
//! N_l = ⌊N_min·b^l⌋ cells along each axis with b = exp((ln N_max − ln N_min)/(L − 1)). Each
//! level keeps a table of F floats per entry: one entry per vertex where the level's
//! (N_l + 1)³ vertices fit in the table size T (dense, x fastest), otherwise T entries
//! indexed by the paper's spatial hash (x₀·1 ⊕ x₁·2654435761 ⊕ x₂·805459861) mod T in
//! wrapping u32 arithmetic. A position's features at a level are the trilinear
//! interpolation of its cell's eight corners. Outside the cube the encoding is zero, with
//! zero gradient. With Zip-NeRF's parts ([`ZipParts`], [`crate::field::zip`]) a row reads
//! six multisamples instead of one point, scales each one's level features by its weight
//! ω and appends a feature of ω per level, all averaged over the multisamples.
//!
//! The two MLPs (the paper's NeRF network, smaller than NeRF's): density [the levels'
//! features, the method's footprint features] → 64 (ReLU) → 16, whose output 0 is the raw
//! density; colour [those 16, the real spherical harmonics of the view direction up to
//! band 3 (16 coefficients)] → 64 (ReLU) → 64 (ReLU) → 3 raw colour. The method's
//! activations are applied outside, as for every backbone.
//!
//! Rows go in fixed chunks of [`CHUNK`] over rayon; each chunk's layers run through the
//! vector product kernels ([`crate::cpu::gemm`], [`crate::cpu::head`]). The backward sums
//! each chunk's weight gradients in chunk order and scatters the table's gradient level
//! by level in parallel, each level in row order, so the bits do not depend on the thread
//! count.

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rayon::prelude::*;

use crate::config::HashgridShape;
use crate::cpu::{self, Epilogue, Term};
use crate::field::inputs::{PositionEncoding, ScaleInput, ZipParts};
use crate::field::zip::{self, MULTISAMPLES};
use crate::field::FlatParam as Buf;
use crate::field::{Encoding, Field, FieldCost, Param, PassTimes, SampleGeometry, Upstream};
use crate::ray::volume::Spacing;

/// Rows per unit of parallel work (fixed: the chunks, not the threads, set the order of
/// the sums).
pub const CHUNK: usize = 128;
/// Hidden width of both MLPs.
const HIDDEN: usize = 64;
/// Outputs of the density MLP (output 0 is the raw density) and inputs of the colour MLP
/// taken from it.
const GEO: usize = 16;
/// Spherical-harmonic coefficients of the view direction (bands 0 to 3).
pub const SH: usize = 16;
/// Range of the table entries' initial values, U(−INIT_TABLE, INIT_TABLE) (the paper's).
const INIT_TABLE: f32 = 1e-4;
/// Initial bias of the raw-density output: positive, so that NeRF's ReLU passes gradient
/// at the start.
const INIT_DENSITY_BIAS: f32 = 0.1;

/// The paper's hash primes (the first is 1).
pub const PRIMES: [u32; 3] = [1, 2_654_435_761, 805_459_861];

/// The stable names of the parameters, in `params_mut` order.
pub const NAMES: [&str; 11] = [
    "hashgrid.table",
    "hashgrid.density.w0",
    "hashgrid.density.b0",
    "hashgrid.density.w1",
    "hashgrid.density.b1",
    "hashgrid.colour.w0",
    "hashgrid.colour.b0",
    "hashgrid.colour.w1",
    "hashgrid.colour.b1",
    "hashgrid.colour.w2",
    "hashgrid.colour.b2",
];

/// The layers (fan-in, fan-out, ReLU after) for `inputs` encoding features.
fn layers(inputs: usize) -> [(usize, usize, bool); 5] {
    [
        (inputs, HIDDEN, true),
        (HIDDEN, GEO, false),
        (GEO + SH, HIDDEN, true),
        (HIDDEN, HIDDEN, true),
        (HIDDEN, 3, false),
    ]
}

/// The spatial hash of a vertex's integer coordinates into a table of 2^`log2_table`.
#[inline]
pub fn spatial_hash(v: [u32; 3], log2_table: u32) -> u32 {
    let h =
        v[0].wrapping_mul(PRIMES[0]) ^ v[1].wrapping_mul(PRIMES[1]) ^ v[2].wrapping_mul(PRIMES[2]);
    h & ((1u32 << log2_table) - 1)
}

/// The cells along each axis of every level: N_l = ⌊N_min·b^l⌋ computed in f64, with a
/// relative guard of 1e−9 so that the finest level is N_max and not N_max − 1 by rounding.
pub fn level_resolutions(shape: &HashgridShape) -> Vec<usize> {
    let (lo, hi) = ((shape.min_res as f64).ln(), (shape.max_res as f64).ln());
    let growth = if shape.levels > 1 {
        (hi - lo) / (shape.levels - 1) as f64
    } else {
        0.0
    };
    (0..shape.levels)
        .map(|l| ((lo + growth * l as f64).exp() * (1.0 + 1e-9)).floor() as usize)
        .collect()
}

/// One level of the grid: its resolution, entries, where its entries start in the table
/// (floats), and whether it is indexed one-to-one.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Level {
    pub res: usize,
    pub entries: usize,
    pub offset: usize,
    pub dense: bool,
}

/// The levels of `shape`: a level whose (N + 1)³ vertices fit in 2^`log2_table` entries
/// keeps exactly that many, the others the full table.
pub fn level_layout(shape: &HashgridShape) -> Vec<Level> {
    let table = 1usize << shape.log2_table;
    let mut offset = 0;
    level_resolutions(shape)
        .into_iter()
        .map(|res| {
            let vertices = (res as u64 + 1).pow(3);
            let dense = vertices <= table as u64;
            let entries = if dense { vertices as usize } else { table };
            let level = Level {
                res,
                entries,
                offset,
                dense,
            };
            offset += entries * shape.features;
            level
        })
        .collect()
}

/// The real spherical harmonics of a unit direction, bands 0 to 3, index l² + l + m (the
/// Condon–Shortley phase, the convention of the paper's implementation).
pub fn sh_basis(d: [f32; 3]) -> [f32; SH] {
    let [x, y, z] = d;
    let (xx, yy, zz) = (x * x, y * y, z * z);
    [
        0.282_094_8,
        -0.488_602_52 * y,
        0.488_602_52 * z,
        -0.488_602_52 * x,
        1.092_548_4 * x * y,
        -1.092_548_4 * y * z,
        0.946_174_7 * zz - 0.315_391_57,
        -1.092_548_4 * x * z,
        0.546_274_2 * (xx - yy),
        0.590_043_6 * y * (yy - 3.0 * xx),
        2.890_611_4 * x * y * z,
        0.457_045_8 * y * (1.0 - 5.0 * zz),
        0.373_176_33 * z * (5.0 * zz - 3.0),
        0.457_045_8 * x * (1.0 - 5.0 * zz),
        1.445_305_7 * z * (xx - yy),
        0.590_043_6 * x * (3.0 * yy - xx),
    ]
}

/// The eight table offsets (floats) and trilinear weights of a position at one level.
type Corners = [(usize, f32); 8];

/// The hash grid and its two MLPs. Parameters in [`NAMES`] order: the table, then each
/// layer's weights (fan-in × fan-out, fan-out fastest) and biases.
#[derive(Clone)]
pub struct HashGrid {
    shape: HashgridShape,
    levels: Vec<Level>,
    params: Vec<Buf>,
    /// The method's inputs: Zip-NeRF's parts, and the footprint features appended to the
    /// density MLP's input after the levels' features.
    encoding: Encoding,
    zip: ZipParts,
}

/// Where one evaluation reads the grid: one point (or six multisamples) with the std of
/// each one's Gaussian in unit-cube units (0 without downweighting), and the unit view
/// direction.
#[derive(Clone, Copy)]
struct Row {
    points: [[f32; 3]; MULTISAMPLES],
    sigma: [f32; MULTISAMPLES],
    count: usize,
    dir: [f32; 3],
}

/// What one chunk's forward keeps for its backward: per row the encoding, the SH basis, and
/// every layer's output (after its ReLU).
struct Kept {
    enc: Vec<f32>,
    sh: Vec<f32>,
    acts: [Vec<f32>; 5],
}

impl HashGrid {
    /// A seeded hash grid of the point alone (no footprint input, no Zip-NeRF parts): see
    /// [`HashGrid::with_encoding`].
    pub fn new(shape: &HashgridShape, seed: u64) -> Self {
        let plain = Encoding {
            position: PositionEncoding::Hash {
                zip: ZipParts::default(),
            },
            scale: ScaleInput::None,
        };
        Self::with_encoding(shape, plain, seed)
    }

    /// A seeded hash grid for a method's `encoding` (its position encoding must be
    /// [`PositionEncoding::Hash`]; the method's resolution makes sure): table entries
    /// U(±1e−4) (the paper's), weights He-uniform U(±√(6/fan_in)), biases zero except the
    /// raw density's ([`INIT_DENSITY_BIAS`]).
    pub fn with_encoding(shape: &HashgridShape, encoding: Encoding, seed: u64) -> Self {
        let zip = match encoding.position {
            PositionEncoding::Hash { zip } => zip,
            other => panic!("a hash grid on {other:?} inputs"),
        };
        let per_level = shape.features + usize::from(zip.scale_feature);
        let width = shape.levels * per_level + encoding.scale_features();
        let levels = level_layout(shape);
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
        let entries: usize = levels.iter().map(|l| l.entries * shape.features).sum();
        let table: Vec<f32> = (0..entries)
            .map(|_| rng.gen_range(-INIT_TABLE..INIT_TABLE))
            .collect();
        let mut params = vec![Buf(table)];
        for (k, (fan_in, fan_out, _)) in layers(width).into_iter().enumerate() {
            let a = (6.0 / fan_in as f32).sqrt();
            params.push(Buf((0..fan_in * fan_out)
                .map(|_| rng.gen_range(-a..a))
                .collect()));
            let mut bias = vec![0f32; fan_out];
            if k == 1 {
                bias[0] = INIT_DENSITY_BIAS;
            }
            params.push(Buf(bias));
        }
        Self {
            shape: *shape,
            levels,
            params,
            encoding,
            zip,
        }
    }

    /// Features of one level in the density MLP's input: F, and ω's feature with
    /// `zip_scale_feature`.
    fn per_level(&self) -> usize {
        self.shape.features + usize::from(self.zip.scale_feature)
    }

    /// The density MLP's input per row: the levels' features (L·F, or L·(F + 1) with the
    /// scale feature), then the method's footprint features.
    pub fn encoding_width(&self) -> usize {
        self.levels.len() * self.per_level() + self.encoding.scale_features()
    }

    /// The levels (resolution, entries, offset, dense).
    pub fn levels(&self) -> &[Level] {
        &self.levels
    }

    /// `p` in the unit cube of the grid; `None` outside it (or for a non-finite position).
    fn unit(&self, p: [f32; 3]) -> Option<[f32; 3]> {
        let mut unit = [0f32; 3];
        for c in 0..3 {
            let u = (p[c] + self.shape.bound) / (2.0 * self.shape.bound);
            if !(0.0..=1.0).contains(&u) {
                return None;
            }
            unit[c] = u;
        }
        Some(unit)
    }

    /// The eight corners of the unit-cube position `unit` at `level`: their table offsets
    /// (floats, from the level's start) and trilinear weights.
    fn level_corners(&self, unit: [f32; 3], level: &Level) -> Corners {
        let (f, n) = (self.shape.features, level.res);
        let mut base = [0u32; 3];
        let mut frac = [0f32; 3];
        for c in 0..3 {
            let g = unit[c] * n as f32;
            let i = (g.floor() as usize).min(n - 1);
            base[c] = i as u32;
            frac[c] = g - i as f32;
        }
        let mut out = [(0usize, 0f32); 8];
        for (k, slot) in out.iter_mut().enumerate() {
            let bit = |c: usize| ((k >> c) & 1) as u32;
            let v = [base[0] + bit(0), base[1] + bit(1), base[2] + bit(2)];
            let w: f32 = (0..3)
                .map(|c| if bit(c) == 1 { frac[c] } else { 1.0 - frac[c] })
                .product();
            let entry = if level.dense {
                let s = n + 1;
                (v[2] as usize * s + v[1] as usize) * s + v[0] as usize
            } else {
                spatial_hash(v, self.shape.log2_table) as usize
            };
            *slot = (entry * f, w);
        }
        out
    }

    /// Corners of `p` at every level into `out` (L entries, offsets from the table's
    /// start); false outside the cube (or for a non-finite position).
    fn corners(&self, p: [f32; 3], out: &mut [Corners]) -> bool {
        let Some(unit) = self.unit(p) else {
            return false;
        };
        for (level, o) in self.levels.iter().zip(out.iter_mut()) {
            *o = self.level_corners(unit, level);
            for slot in o.iter_mut() {
                slot.0 += level.offset;
            }
        }
        true
    }

    /// The encoding of one position (L·F features, level-major, without the scale feature
    /// and the footprint): zero outside the cube.
    pub fn encode(&self, p: [f32; 3]) -> Vec<f32> {
        let f = self.shape.features;
        let mut out = vec![0f32; self.levels.len() * f];
        let mut cs = vec![[(0usize, 0f32); 8]; self.levels.len()];
        if self.corners(p, &mut cs) {
            let table = &self.params[0].0;
            for (l, corners) in cs.iter().enumerate() {
                for &(at, w) in corners {
                    for j in 0..f {
                        out[l * f + j] += w * table[at + j];
                    }
                }
            }
        }
        out
    }

    /// The levels' part of one row's density input into `out` (L·[`HashGrid::per_level`]):
    /// each multisample's features scaled by its level weight ω (1 without downweighting),
    /// then with the scale feature (2ω − 1)·`level_rms[l]`, averaged over the multisamples.
    fn encode_row(&self, row: &Row, level_rms: &[f32], cs: &mut [Corners], out: &mut [f32]) {
        out.fill(0.0);
        let (f, per) = (self.shape.features, self.per_level());
        let table = &self.params[0].0;
        let share = 1.0 / row.count as f32;
        for j in 0..row.count {
            let inside = self.corners(row.points[j], cs);
            for (l, (corners, level)) in cs.iter().zip(&self.levels).enumerate() {
                let w = self.level_weight(row.sigma[j], level.res);
                let o = &mut out[l * per..(l + 1) * per];
                if inside {
                    for &(at, c) in corners {
                        let wc = share * w * c;
                        for (v, &e) in o[..f].iter_mut().zip(&table[at..at + f]) {
                            *v += wc * e;
                        }
                    }
                }
                if self.zip.scale_feature {
                    o[f] += share * (2.0 * w - 1.0) * level_rms[l];
                }
            }
        }
    }

    /// ω of a multisample of std `sigma` at a level of `res` cells: 1 without downweighting.
    #[inline]
    fn level_weight(&self, sigma: f32, res: usize) -> f32 {
        if self.zip.downweight {
            zip::level_weight(sigma, res)
        } else {
            1.0
        }
    }

    /// Per level, √(ε² + mean of its table entries²) with ε the initial range: the scale of
    /// its features, by which the scale feature is multiplied (the paper's, so that the two
    /// grow together; no gradient flows through it). Empty without the scale feature.
    fn level_rms(&self) -> Vec<f32> {
        if !self.zip.scale_feature {
            return Vec::new();
        }
        let (f, table) = (self.shape.features, &self.params[0].0);
        self.levels
            .iter()
            .map(|l| {
                let e = &table[l.offset..l.offset + l.entries * f];
                let mean = e.iter().map(|&v| (v as f64).powi(2)).sum::<f64>() / e.len() as f64;
                ((INIT_TABLE as f64).powi(2) + mean).sqrt() as f32
            })
            .collect()
    }

    /// A pass's inputs: where each row reads the grid, its footprint features (rows of the
    /// method's [`Encoding::scale_features`]), and each level's scale ([`HashGrid::level_rms`]).
    fn inputs(&self, at: SampleGeometry) -> (Vec<Row>, Vec<f32>, Vec<f32>) {
        (
            self.rows(at),
            self.encoding.position_rows_all(at),
            self.level_rms(),
        )
    }

    /// Where each evaluation reads the grid, in row order: its point (o + t·d, the
    /// interval's midpoint for fenceposts) or Zip-NeRF's six multisamples, each with its
    /// Gaussian's std in unit-cube units when downweighting.
    fn rows(&self, at: SampleGeometry) -> Vec<Row> {
        let (rays, samples) = (at.rays, at.samples);
        let evals = samples.evals_per_ray();
        let to_unit = 1.0 / (2.0 * self.shape.bound);
        let mut out = Vec::with_capacity(at.len());
        for r in 0..rays.len() {
            let (o, d, dir) = (rays.origins[r], rays.directions[r], rays.viewdir(r));
            let t = samples.ray(r);
            for k in 0..evals {
                let mut row = Row {
                    points: [[0f32; 3]; MULTISAMPLES],
                    sigma: [0f32; MULTISAMPLES],
                    count: 1,
                    dir,
                };
                if self.zip.multisample {
                    debug_assert_eq!(samples.spacing, Spacing::Intervals);
                    let (pts, offsets) =
                        zip::hex_multisamples(o, d, rays.shape, rays.radius[r], t[k], t[k + 1], k);
                    row.points = pts;
                    row.count = MULTISAMPLES;
                    for (s, rho) in row.sigma.iter_mut().zip(offsets) {
                        *s = zip::SCALE_PER_OFFSET * rho * to_unit;
                    }
                } else {
                    let tk = samples.spacing.eval_depth(t, k);
                    row.points[0] = [0, 1, 2].map(|c| o[c] + tk * d[c]);
                    if self.zip.downweight {
                        // One point: the offset a multisample at the midpoint would have.
                        let rho = zip::offset(rays.shape, rays.radius[r], tk);
                        row.sigma[0] = zip::SCALE_PER_OFFSET * rho * to_unit;
                    }
                }
                out.push(row);
            }
        }
        out
    }

    /// What the MLPs' products need once a pass: the instruction set, and every layer's
    /// weights transposed (fan-out × fan-in, rows padded with zeros to [`padded`] fan-in),
    /// for the narrow output head and the input gradients.
    fn products(&self) -> Products {
        let transposed = layers(self.encoding_width())
            .iter()
            .enumerate()
            .map(|(k, &(fan_in, fan_out, _))| {
                let w = &self.params[1 + 2 * k].0;
                let stride = padded(fan_in);
                let mut t = vec![0f32; fan_out * stride];
                for i in 0..fan_in {
                    for o in 0..fan_out {
                        t[o * stride + i] = w[i * fan_out + o];
                    }
                }
                t
            })
            .collect();
        Products {
            isa: cpu::detected(),
            transposed,
        }
    }

    /// One layer over `rows` rows: y = x·W + b, ReLU'd when `relu`, through the vector
    /// kernels (the 3-wide colour output through the head kernel).
    fn layer(&self, pr: &Products, k: usize, x: &[f32], rows: usize, y: &mut Vec<f32>) {
        let (fan_in, fan_out, relu) = layers(self.encoding_width())[k];
        let (w, b) = (&self.params[1 + 2 * k].0, &self.params[2 + 2 * k].0);
        y.clear();
        y.resize(rows * fan_out, 0.0);
        if fan_out.is_multiple_of(cpu::COLUMN_MULTIPLE) {
            let term = Term {
                a: x,
                a_rs: fan_in,
                a_ks: 1,
                b: w,
                b_rs: fan_out,
                b_grouped: false,
                k: fan_in,
            };
            let epi = Epilogue {
                bias: Some(b),
                relu,
                ..Epilogue::STORE
            };
            cpu::gemm(pr.isa, rows, fan_out, &[term], y, fan_out, epi);
        } else {
            debug_assert!(!relu);
            let wt = &pr.transposed[k];
            cpu::head(pr.isa, rows, fan_in, fan_out, x, fan_in, wt, b, y, fan_out);
        }
    }

    /// The forward of one chunk of rows (`foot`: their footprint features), keeping what
    /// the backward needs.
    fn forward_chunk(&self, pr: &Products, rows: &[Row], foot: &[f32], level_rms: &[f32]) -> Kept {
        let (n, width) = (rows.len(), self.encoding_width());
        let grid_w = self.levels.len() * self.per_level();
        let foot_w = width - grid_w;
        let mut enc = vec![0f32; n * width];
        let mut sh = vec![0f32; n * SH];
        let mut cs = vec![[(0usize, 0f32); 8]; self.levels.len()];
        for (i, row) in rows.iter().enumerate() {
            let e = &mut enc[i * width..(i + 1) * width];
            self.encode_row(row, level_rms, &mut cs, &mut e[..grid_w]);
            e[grid_w..].copy_from_slice(&foot[i * foot_w..(i + 1) * foot_w]);
            sh[i * SH..(i + 1) * SH].copy_from_slice(&sh_basis(row.dir));
        }
        let mut acts: [Vec<f32>; 5] = Default::default();
        self.layer(pr, 0, &enc, n, &mut acts[0]);
        let (a0, rest) = acts.split_at_mut(1);
        self.layer(pr, 1, &a0[0], n, &mut rest[0]);
        let mut colour_in = Vec::with_capacity(n * (GEO + SH));
        for i in 0..n {
            colour_in.extend_from_slice(&rest[0][i * GEO..(i + 1) * GEO]);
            colour_in.extend_from_slice(&sh[i * SH..(i + 1) * SH]);
        }
        self.layer(pr, 2, &colour_in, n, &mut rest[1]);
        let (a2, rest) = rest.split_at_mut(2);
        self.layer(pr, 3, &a2[1], n, &mut rest[0]);
        let (a3, rest) = rest.split_at_mut(1);
        self.layer(pr, 4, &a3[0], n, &mut rest[0]);
        Kept { enc, sh, acts }
    }

    /// Raw density and colour of a chunk's forward.
    fn outputs(kept: &Kept, sigma: &mut [f32], rgb: &mut [f32]) {
        for (i, s) in sigma.iter_mut().enumerate() {
            *s = kept.acts[1][i * GEO];
        }
        rgb.copy_from_slice(&kept.acts[4]);
    }

    /// The backward of one layer over a chunk: `gy` (rows × fan-out, already through the
    /// ReLU's mask) adds xᵀ·gy to the weight gradient and the column sums of gy to the
    /// bias's; returns the gradient of the first `n_in` inputs (a multiple of 16; rows of
    /// `n_in`), masked where `mask` (the previous layer's ReLU'd output, rows of `n_in`) is
    /// not positive.
    #[allow(clippy::too_many_arguments)]
    fn layer_backward(
        &self,
        pr: &Products,
        k: usize,
        x: &[f32],
        gy: &[f32],
        (gw, gb): (&mut [f32], &mut [f32]),
        n_in: usize,
        mask: Option<&[f32]>,
    ) -> Vec<f32> {
        let (fan_in, fan_out, _) = layers(self.encoding_width())[k];
        let rows = gy.len() / fan_out;
        for gyr in gy.chunks_exact(fan_out) {
            for (b, &g) in gb.iter_mut().zip(gyr) {
                *b += g;
            }
        }
        if fan_out.is_multiple_of(cpu::COLUMN_MULTIPLE) {
            // dW (fan-in × fan-out) += xᵀ·gy.
            let term = Term {
                a: x,
                a_rs: 1,
                a_ks: fan_in,
                b: gy,
                b_rs: fan_out,
                b_grouped: false,
                k: rows,
            };
            let epi = Epilogue {
                add_c: true,
                ..Epilogue::STORE
            };
            cpu::gemm(pr.isa, fan_in, fan_out, &[term], gw, fan_out, epi);
        } else {
            // The 3-wide output: dW by plain sums in row order.
            for (xr, gyr) in x.chunks_exact(fan_in).zip(gy.chunks_exact(fan_out)) {
                for (&xi, gwr) in xr.iter().zip(gw.chunks_exact_mut(fan_out)) {
                    for (gwv, &g) in gwr.iter_mut().zip(gyr) {
                        *gwv += xi * g;
                    }
                }
            }
        }
        let mut gx = vec![0f32; rows * n_in];
        // gx (rows × n_in) = gy·Wᵀ, Wᵀ's first n_in columns.
        debug_assert!(n_in.is_multiple_of(cpu::COLUMN_MULTIPLE) && n_in <= padded(fan_in));
        let term = Term {
            a: gy,
            a_rs: fan_out,
            a_ks: 1,
            b: &pr.transposed[k],
            b_rs: padded(fan_in),
            b_grouped: false,
            k: fan_out,
        };
        let epi = Epilogue {
            mask,
            mask_rs: n_in,
            ..Epilogue::STORE
        };
        cpu::gemm(pr.isa, rows, n_in, &[term], &mut gx, n_in, epi);
        gx
    }

    /// The backward of one chunk: the MLP gradients (one buffer per MLP parameter, in
    /// [`NAMES`] order after the table) and the gradient of each row's levels' features
    /// (rows of [`padded`] L·[`HashGrid::per_level`]).
    fn backward_chunk(
        &self,
        pr: &Products,
        kept: &Kept,
        gs: &[f32],
        gc: &[f32],
    ) -> (Vec<Vec<f32>>, Vec<f32>) {
        let n = gs.len();
        let mut grads: Vec<Vec<f32>> = self.params[1..]
            .iter()
            .map(|p| vec![0f32; p.0.len()])
            .collect();
        let mut colour_in = Vec::with_capacity(n * (GEO + SH));
        for i in 0..n {
            colour_in.extend_from_slice(&kept.acts[1][i * GEO..(i + 1) * GEO]);
            colour_in.extend_from_slice(&kept.sh[i * SH..(i + 1) * SH]);
        }
        let grid_w = padded(self.levels.len() * self.per_level());
        let mut back = |k: usize, x: &[f32], gy: &[f32], n_in: usize, mask: Option<&[f32]>| {
            let (w, b) = grads.split_at_mut(2 * k + 1);
            self.layer_backward(pr, k, x, gy, (&mut w[2 * k], &mut b[0]), n_in, mask)
        };
        let g = back(4, &kept.acts[3], gc, HIDDEN, Some(&kept.acts[3]));
        let g = back(3, &kept.acts[2], &g, HIDDEN, Some(&kept.acts[2]));
        // Of the colour MLP's input only the density MLP's 16 outputs need a gradient.
        let mut g_geo = back(2, &colour_in, &g, GEO, None);
        // Output 0 is also the raw density.
        for (i, &g) in gs.iter().enumerate() {
            g_geo[i * GEO] += g;
        }
        let g = back(1, &kept.acts[0], &g_geo, HIDDEN, Some(&kept.acts[0]));
        // Of the density MLP's input only the levels' features need one.
        let g_enc = back(0, &kept.enc, &g, grid_w, None);
        (grads, g_enc)
    }
}

/// `n` rounded up to the kernels' column multiple (16).
fn padded(n: usize) -> usize {
    n.div_ceil(cpu::COLUMN_MULTIPLE) * cpu::COLUMN_MULTIPLE
}

/// The per-pass state of the MLPs' products ([`HashGrid::products`]).
struct Products {
    isa: cpu::Isa,
    transposed: Vec<Vec<f32>>,
}

impl Field for HashGrid {
    fn clone_box(&self) -> Box<dyn Field> {
        Box::new(self.clone())
    }

    fn num_params(&self) -> usize {
        self.params.iter().map(|p| p.0.len()).sum()
    }

    fn params_mut(&mut self) -> Vec<(String, &mut dyn Param)> {
        NAMES
            .iter()
            .zip(self.params.iter_mut())
            .map(|(n, p)| (n.to_string(), p as &mut dyn Param))
            .collect()
    }

    fn forward(&self, at: SampleGeometry) -> (Vec<f32>, Vec<f32>) {
        let (rows, foot, rms) = self.inputs(at);
        let pr = self.products();
        let fw = self.encoding.scale_features();
        let (mut sigma, mut rgb) = (vec![0f32; rows.len()], vec![0f32; 3 * rows.len()]);
        rows.par_chunks(CHUNK)
            .zip(
                sigma
                    .par_chunks_mut(CHUNK)
                    .zip(rgb.par_chunks_mut(3 * CHUNK)),
            )
            .enumerate()
            .for_each(|(i, (r, (s, c)))| {
                let foot = &foot[i * CHUNK * fw..(i * CHUNK + r.len()) * fw];
                Self::outputs(&self.forward_chunk(&pr, r, foot, &rms), s, c)
            });
        (sigma, rgb)
    }

    fn forward_backward(
        &mut self,
        at: SampleGeometry,
        upstream: &mut Upstream,
        grad_acc: &mut [Vec<f32>],
    ) -> PassTimes {
        let t0 = Instant::now();
        let (rows, foot, rms) = self.inputs(at);
        let pr = self.products();
        let fw = self.encoding.scale_features();
        let n = rows.len();
        let this = &*self;
        let kept: Vec<Kept> = rows
            .par_chunks(CHUNK)
            .enumerate()
            .map(|(i, r)| {
                let foot = &foot[i * CHUNK * fw..(i * CHUNK + r.len()) * fw];
                this.forward_chunk(&pr, r, foot, &rms)
            })
            .collect();
        let (mut sigma, mut rgb) = (vec![0f32; n], vec![0f32; 3 * n]);
        for (i, k) in kept.iter().enumerate() {
            let m = k.sh.len() / SH;
            Self::outputs(
                k,
                &mut sigma[i * CHUNK..i * CHUNK + m],
                &mut rgb[3 * i * CHUNK..3 * (i * CHUNK + m)],
            );
        }
        let forward = t0.elapsed().as_secs_f64();
        let (gs, gc) = upstream(&sigma, &rgb);
        let t1 = Instant::now();
        let parts: Vec<(Vec<Vec<f32>>, Vec<f32>)> = kept
            .par_iter()
            .zip(gs.par_chunks(CHUNK).zip(gc.par_chunks(3 * CHUNK)))
            .map(|(k, (s, c))| this.backward_chunk(&pr, k, s, c))
            .collect();
        // The weight gradients, chunk by chunk in chunk order.
        for (grads, _) in &parts {
            for (acc, g) in grad_acc[1..].iter_mut().zip(grads) {
                for (a, &v) in acc.iter_mut().zip(g) {
                    *a += v;
                }
            }
        }
        // The table: each row's encoding gradient to its corners by the same weights (each
        // multisample's share and ω included). The levels' entries are disjoint, so the
        // levels run in parallel, each row by row in row order: the same bits on any thread
        // count. The scale feature and the footprint features pass no gradient to the table.
        let (f, per, grid_w) = (
            this.shape.features,
            this.per_level(),
            padded(this.levels.len() * this.per_level()),
        );
        let mut level_grads: Vec<&mut [f32]> = Vec::with_capacity(this.levels.len());
        let mut rest: &mut [f32] = &mut grad_acc[0];
        for level in &this.levels {
            let (head, tail) = rest.split_at_mut(level.entries * f);
            level_grads.push(head);
            rest = tail;
        }
        level_grads
            .into_par_iter()
            .zip(this.levels.par_iter())
            .enumerate()
            .for_each(|(l, (table, level))| {
                for (chunk, (_, g_enc)) in rows.chunks(CHUNK).zip(&parts) {
                    for (row, g) in chunk.iter().zip(g_enc.chunks_exact(grid_w)) {
                        let gl = &g[l * per..l * per + f];
                        if gl.iter().all(|&v| v == 0.0) {
                            continue;
                        }
                        let share = 1.0 / row.count as f32;
                        for j in 0..row.count {
                            let Some(unit) = this.unit(row.points[j]) else {
                                continue;
                            };
                            let lw = share * this.level_weight(row.sigma[j], level.res);
                            for (at, w) in this.level_corners(unit, level) {
                                for (e, &v) in table[at..at + f].iter_mut().zip(gl) {
                                    *e += lw * w * v;
                                }
                            }
                        }
                    }
                }
            });
        PassTimes {
            encoding: 0.0,
            forward,
            backward: t1.elapsed().as_secs_f64(),
        }
    }

    fn cost(&self) -> Option<FieldCost> {
        let macs: usize = layers(self.encoding_width())
            .iter()
            .map(|(i, o, _)| i * o)
            .sum();
        let points = if self.zip.multisample {
            MULTISAMPLES
        } else {
            1
        };
        Some(FieldCost {
            macs_per_sample: macs + 8 * points * self.levels.len() * self.shape.features,
            kept_floats_per_row: self.encoding_width() + SH + 2 * HIDDEN + GEO + HIDDEN + 3,
        })
    }
}
