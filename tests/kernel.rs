//! Tests of `msnerf::cpu::gemm` and `head`, the register-tiled products of the fully fused MLP:
//! every epilogue step against an independent scalar model of the documented operation
//! order (one fused multiply-add chain per output over the terms' k in order, then
//! `C + acc`, `+ bias`, ReLU, the mask, the column sums in row order) — bit for bit, on
//! every instruction set the CPU runs — and against f64 within the chains' rounding bound.
//! Shapes cross every tile height, the panel widths, the k chunking (k > 128), both
//! operand layouts (rows, and the transposed access of the weight gradients), and both
//! sides of the sizes from which the kernel copies B's panels first (24 rows, B rows of
//! 128 floats), each with B row-major and in the grouped layout the weights are kept in.

use msnerf::cpu::{self, gemm, head, to_groups, Epilogue, Isa, Term, COLUMN_MULTIPLE};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

/// One product term of a case: (A values, A row stride, A k stride, B values (k×n), k).
type TermData = (Vec<f32>, usize, usize, Vec<f32>, usize);

struct Case {
    m: usize,
    n: usize,
    terms: Vec<TermData>,
    c0: Vec<f32>,
    bias: Vec<f32>,
    mask: Vec<f32>,
    sums0: Vec<f32>,
}

fn random(len: usize, rng: &mut Pcg64) -> Vec<f32> {
    (0..len).map(|_| rng.gen_range(-1.0f32..1.0)).collect()
}

impl Case {
    fn new(m: usize, n: usize, ks: &[usize], transposed: bool, rng: &mut Pcg64) -> Self {
        let terms = ks
            .iter()
            .map(|&k| {
                // Rows (A[i][kk] at i·k + kk) or the weight-gradient access (A[i][kk] at
                // kk·m + i: the kernel reads a row-major k×m matrix down its columns).
                let (a_rs, a_ks) = if transposed { (1, m) } else { (k, 1) };
                (random(m * k, rng), a_rs, a_ks, random(k * n, rng), k)
            })
            .collect();
        let mut mask = random(m * n, rng);
        // Exact zeros and negative zeros in the mask: the derivative at 0 is 0.
        for v in mask.iter_mut().step_by(7) {
            *v = 0.0;
        }
        for v in mask.iter_mut().skip(3).step_by(11) {
            *v = -0.0;
        }
        Case {
            m,
            n,
            terms,
            c0: random(m * n, rng),
            bias: random(n, rng),
            mask,
            sums0: random(n, rng),
        }
    }

    fn epilogue<'a>(&'a self, flags: Flags, sums: &'a mut [f32]) -> Epilogue<'a> {
        Epilogue {
            add_c: flags.add_c,
            bias: flags.bias.then_some(&self.bias[..]),
            relu: flags.relu,
            mask: flags.mask.then_some(&self.mask[..]),
            mask_rs: self.n,
            col_sums: flags.sums.then_some(sums),
        }
    }

    /// The kernel's result (C and the column sums) on `isa`.
    fn run(&self, isa: Isa, flags: Flags) -> (Vec<f32>, Vec<f32>) {
        self.run_with(isa, flags, false)
    }

    /// [`Case::run`], with every B in the grouped layout when `grouped`.
    fn run_with(&self, isa: Isa, flags: Flags, grouped: bool) -> (Vec<f32>, Vec<f32>) {
        let mut c = self.c0.clone();
        let mut sums = self.sums0.clone();
        let epi = self.epilogue(flags, &mut sums);
        let groups: Vec<Vec<f32>> = self
            .terms
            .iter()
            .map(|(_, _, _, b, k)| to_groups(b, *k, self.n))
            .collect();
        let terms: Vec<Term> = self
            .terms
            .iter()
            .zip(&groups)
            .map(|((a, a_rs, a_ks, b, k), g)| Term {
                a,
                a_rs: *a_rs,
                a_ks: *a_ks,
                b: if grouped { g } else { b },
                b_rs: self.n,
                b_grouped: grouped,
                k: *k,
            })
            .collect();
        gemm(isa, self.m, self.n, &terms, &mut c, self.n, epi);
        (c, sums)
    }

    /// The documented operation order, one scalar at a time.
    fn model(&self, flags: Flags) -> (Vec<f32>, Vec<f32>) {
        let (m, n) = (self.m, self.n);
        let mut c = self.c0.clone();
        let mut sums = self.sums0.clone();
        for i in 0..m {
            for j in 0..n {
                let mut acc = 0f32;
                for (a, a_rs, a_ks, b, k) in &self.terms {
                    for kk in 0..*k {
                        acc = a[i * a_rs + kk * a_ks].mul_add(b[kk * n + j], acc);
                    }
                }
                if flags.add_c {
                    acc += self.c0[i * n + j];
                }
                if flags.bias {
                    acc += self.bias[j];
                }
                if flags.relu {
                    acc = if acc > 0.0 { acc } else { 0.0 };
                }
                if flags.mask
                    && self.mask[i * n + j].partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater)
                {
                    acc = 0.0;
                }
                c[i * n + j] = acc;
            }
        }
        if flags.sums {
            for i in 0..m {
                for j in 0..n {
                    sums[j] += c[i * n + j];
                }
            }
        }
        (c, sums)
    }

    /// The exact result in f64 and the rounding bound of the f32 chains per element.
    fn f64_bound(&self, flags: Flags) -> (Vec<f64>, Vec<f64>) {
        let (m, n) = (self.m, self.n);
        let k_total: usize = self.terms.iter().map(|t| t.4).sum();
        let u = 2f64.powi(-24);
        let mut exact = vec![0f64; m * n];
        let mut bound = vec![0f64; m * n];
        for i in 0..m {
            for j in 0..n {
                let (mut s, mut abs) = (0f64, 0f64);
                for (a, a_rs, a_ks, b, k) in &self.terms {
                    for kk in 0..*k {
                        let p = a[i * a_rs + kk * a_ks] as f64 * b[kk * n + j] as f64;
                        s += p;
                        abs += p.abs();
                    }
                }
                if flags.add_c {
                    s += self.c0[i * n + j] as f64;
                    abs += (self.c0[i * n + j] as f64).abs();
                }
                if flags.bias {
                    s += self.bias[j] as f64;
                    abs += (self.bias[j] as f64).abs();
                }
                // γ_{K+2}·Σ|terms|: K multiply-adds and two additions, each one rounding.
                exact[i * n + j] = s;
                bound[i * n + j] = (k_total + 2) as f64 * u * abs * 1.01;
            }
        }
        (exact, bound)
    }
}

#[derive(Clone, Copy, Debug, Default)]
struct Flags {
    add_c: bool,
    bias: bool,
    relu: bool,
    mask: bool,
    sums: bool,
}

fn all_flags() -> Vec<Flags> {
    (0..32u32)
        .map(|b| Flags {
            add_c: b & 1 != 0,
            bias: b & 2 != 0,
            relu: b & 4 != 0,
            mask: b & 8 != 0,
            sums: b & 16 != 0,
        })
        .collect()
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|f| f.to_bits()).collect()
}

#[test]
fn products_follow_the_documented_operation_order_bit_for_bit_on_every_instruction_set() {
    let mut rng = Pcg64::seed_from_u64(1);
    // Rows: every remainder of the tile heights (6, 8, 12) and the tile sizes below them;
    // columns: one to five panels of 64 (and narrower last panels); k: 1, the odd input
    // widths, a concatenation of two terms, and k beyond the 128-deep chunks.
    let shapes: &[(usize, usize, &[usize])] = &[
        (1, 16, &[1]),
        (5, 32, &[3]),
        (7, 48, &[27]),
        (13, 64, &[63]),
        (23, 80, &[64, 27]),
        (31, 128, &[129]),
        (37, 144, &[17, 5]),
        (96, 64, &[300]),
        (49, 256, &[256, 63]),
        (11, 16, &[200, 70]),
    ];
    for &(m, n, ks) in shapes {
        assert_eq!(n % COLUMN_MULTIPLE, 0);
        for transposed in [false, true] {
            let case = Case::new(m, n, ks, transposed, &mut rng);
            for flags in all_flags() {
                let want = case.model(flags);
                for isa in cpu::available() {
                    for grouped in [false, true] {
                        let got = case.run_with(isa, flags, grouped);
                        assert!(
                            bits(&got.0) == bits(&want.0) && bits(&got.1) == bits(&want.1),
                            "{isa:?} m={m} n={n} k={ks:?} transposed={transposed} \
                             grouped={grouped} {flags:?}: differs from the documented order"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn products_match_f64_within_the_chains_rounding_bound() {
    let mut rng = Pcg64::seed_from_u64(2);
    for &(m, n, ks) in &[
        (29usize, 64usize, &[64usize, 63][..]),
        (8, 256, &[256][..]),
        (50, 32, &[300][..]),
        // Rows enough, and B rows far enough apart, for B's panels to be copied first.
        (40, 256, &[256, 63][..]),
        (25, 128, &[129][..]),
    ] {
        let case = Case::new(m, n, ks, false, &mut rng);
        let flags = Flags {
            add_c: true,
            bias: true,
            ..Flags::default()
        };
        let (exact, bound) = case.f64_bound(flags);
        let (c, _) = case.run(cpu::best(), flags);
        for e in 0..m * n {
            assert!(
                (c[e] as f64 - exact[e]).abs() <= bound[e],
                "m={m} n={n} k={ks:?} element {e}: {} vs {} (bound {:e})",
                c[e],
                exact[e],
                bound[e]
            );
        }
    }
}

#[test]
fn a_chain_continues_across_terms_and_k_chunks() {
    // Splitting k into two terms (as the concatenation layers do) or into the kernel's
    // internal 128-deep chunks gives the same bits as one unbroken chain.
    let mut rng = Pcg64::seed_from_u64(3);
    let (m, n, k) = (19, 64, 333);
    let a = random(m * k, &mut rng);
    let b = random(k * n, &mut rng);
    let run = |split: usize| {
        let mut c = vec![0f32; m * n];
        let terms = [
            Term {
                a: &a,
                a_rs: k,
                a_ks: 1,
                b: &b,
                b_rs: n,
                b_grouped: false,
                k: split,
            },
            Term {
                a: &a[split..],
                a_rs: k,
                a_ks: 1,
                b: &b[split * n..],
                b_rs: n,
                b_grouped: false,
                k: k - split,
            },
        ];
        let used = if split == k { &terms[..1] } else { &terms[..] };
        gemm(cpu::best(), m, n, used, &mut c, n, Epilogue::STORE);
        bits(&c)
    };
    let whole = run(k);
    for split in [1, 100, 128, 129, 200, 332] {
        assert_eq!(run(split), whole, "split at {split}");
    }
}

/// The head's documented order: 16 partial chains over k ≡ l (mod 16), then
/// ((p_l + p_{l+8}) pairwise down to one) + bias.
fn head_model(x: &[f32], w: &[f32], b: f32) -> f32 {
    let mut p = [0f32; 16];
    for (kk, (&xv, &wv)) in x.iter().zip(w).enumerate() {
        p[kk % 16] = xv.mul_add(wv, p[kk % 16]);
    }
    let h: Vec<f32> = (0..8).map(|l| p[l] + p[l + 8]).collect();
    let q: Vec<f32> = (0..4).map(|l| h[l] + h[l + 4]).collect();
    ((q[0] + q[2]) + (q[1] + q[3])) + b
}

#[test]
fn heads_follow_their_documented_order_on_every_instruction_set() {
    let mut rng = Pcg64::seed_from_u64(4);
    for &(rows, k, outs) in &[
        (1usize, 16usize, 1usize),
        (37, 64, 1),
        (37, 32, 3),
        (5, 256, 3),
        (9, 128, 2),
        (48, 64, 1),
    ] {
        let x_rs = k + 5;
        let x = random(rows * x_rs, &mut rng);
        let w = random(outs * k, &mut rng);
        let b = random(outs, &mut rng);
        // Outputs packed (the density head) or in wider rows; 16-row blocks and the rest.
        let out_rs = if outs == 1 && rows % 16 == 0 {
            1
        } else {
            outs + 2
        };
        let mut want = vec![0f32; rows * out_rs];
        for r in 0..rows {
            for o in 0..outs {
                want[r * out_rs + o] =
                    head_model(&x[r * x_rs..r * x_rs + k], &w[o * k..(o + 1) * k], b[o]);
                let exact: f64 = (0..k)
                    .map(|kk| x[r * x_rs + kk] as f64 * w[o * k + kk] as f64)
                    .sum::<f64>()
                    + b[o] as f64;
                assert!(
                    (want[r * out_rs + o] as f64 - exact).abs()
                        <= (k as f64 + 5.0) * 6e-8 * (k as f64)
                );
            }
        }
        for isa in cpu::available() {
            let mut out = vec![0f32; rows * out_rs];
            head(isa, rows, k, outs, &x, x_rs, &w, &b, &mut out, out_rs);
            assert_eq!(
                bits(&out),
                bits(&want),
                "{isa:?} rows={rows} k={k} outs={outs}"
            );
        }
    }
}

#[test]
#[should_panic(expected = "not a multiple")]
fn columns_must_be_a_multiple_of_sixteen() {
    let (a, b, mut c) = (vec![0f32; 24], vec![0f32; 24], vec![0f32; 24]);
    let t = Term {
        a: &a,
        a_rs: 1,
        a_ks: 1,
        b: &b,
        b_rs: 24,
        b_grouped: false,
        k: 1,
    };
    gemm(cpu::best(), 1, 24, &[t], &mut c, 24, Epilogue::STORE);
}
