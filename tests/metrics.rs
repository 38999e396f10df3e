//! Tests of `msnerf::metrics`: agreement with scikit-image on committed reference values,
//! closed forms (PSNR of a constant offset, SSIM of constant images), and an independent
//! f64 brute-force SSIM with the full 2-D window.

use msnerf::metrics::{self, psnr, ssim, SSIM_C1};

type Image = Vec<[f32; 3]>;

// ------------------------------------------------ images (as tests/reference/ssim_reference.py)

/// Knuth's MMIX LCG, as `Lcg` in the Python script.
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        self.0
    }
}

fn from_fn(w: usize, h: usize, mut f: impl FnMut(usize, usize, usize) -> f32) -> Image {
    let mut img = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            img.push([f(x, y, 0), f(x, y, 1), f(x, y, 2)]);
        }
    }
    img
}

fn noise24(w: usize, h: usize, seed: u64) -> Image {
    let mut r = Lcg(seed);
    from_fn(w, h, |_, _, _| {
        (r.next() >> 40) as f32 / (1u32 << 24) as f32
    })
}

fn noise8(w: usize, h: usize, seed: u64) -> Image {
    let mut r = Lcg(seed);
    from_fn(w, h, |_, _, _| (r.next() >> 56) as f32 / 256.0)
}

fn gradient(w: usize, h: usize) -> Image {
    from_fn(w, h, |x, y, c| (x + 2 * y + 16 * c) as f32 / 512.0)
}

fn checker(w: usize, h: usize, s: usize) -> Image {
    from_fn(w, h, |x, y, c| {
        if (x / s + y / s + c).is_multiple_of(2) {
            0.25
        } else {
            0.75
        }
    })
}

/// Separable [1, 2, 1] / 4 blur with clamped edges, rows then columns, in f64.
fn blur121(img: &Image, w: usize, h: usize) -> Image {
    let get = |v: &Vec<[f64; 3]>, x: isize, y: isize| {
        let x = x.clamp(0, w as isize - 1) as usize;
        let y = y.clamp(0, h as isize - 1) as usize;
        v[y * w + x]
    };
    let a: Vec<[f64; 3]> = img.iter().map(|p| p.map(|v| v as f64)).collect();
    let mut rows = a.clone();
    for y in 0..h as isize {
        for x in 0..w as isize {
            let (l, m, r) = (get(&a, x - 1, y), get(&a, x, y), get(&a, x + 1, y));
            rows[y as usize * w + x as usize] = [0, 1, 2].map(|c| (l[c] + 2.0 * m[c] + r[c]) / 4.0);
        }
    }
    let mut out = rows.clone();
    for y in 0..h as isize {
        for x in 0..w as isize {
            let (u, m, d) = (get(&rows, x, y - 1), get(&rows, x, y), get(&rows, x, y + 1));
            out[y as usize * w + x as usize] = [0, 1, 2].map(|c| (u[c] + 2.0 * m[c] + d[c]) / 4.0);
        }
    }
    out.iter().map(|p| p.map(|v| v as f32)).collect()
}

fn map(img: &Image, f: impl Fn(f32) -> f32) -> Image {
    img.iter().map(|p| p.map(&f)).collect()
}

fn zip(a: &Image, b: &Image, f: impl Fn(f32, f32) -> f32) -> Image {
    a.iter()
        .zip(b)
        .map(|(p, q)| [0, 1, 2].map(|c| f(p[c], q[c])))
        .collect()
}

/// The pairs of the Python script, by name: (width, height, a, b).
fn pair(name: &str) -> (usize, usize, Image, Image) {
    match name {
        "noise_vs_noise_32x32" => (32, 32, noise24(32, 32, 1), noise24(32, 32, 2)),
        "gradient_vs_noisy_64x48" => {
            let g = gradient(64, 48);
            let b = zip(&g, &noise8(64, 48, 3), |g, n| g + n / 8.0);
            (64, 48, g, b)
        }
        "checker_vs_blurred_100x100" => {
            let c = checker(100, 100, 8);
            let b = blur121(&blur121(&c, 100, 100), 100, 100);
            (100, 100, c, b)
        }
        "noise_vs_blurred_100x100" => {
            let n = noise8(100, 100, 4);
            let b = blur121(&n, 100, 100);
            (100, 100, n, b)
        }
        "gradient_vs_checker_23x37" => (23, 37, gradient(23, 37), checker(23, 37, 4)),
        "noise_min_11x15" => (11, 15, noise24(11, 15, 5), noise24(11, 15, 6)),
        "dark_offset_80x64" => {
            let d = map(&noise8(80, 64, 7), |v| v / 16.0);
            let b = map(&d, |v| v + 1.0 / 64.0);
            (80, 64, d, b)
        }
        "anticorrelated_40x40" => {
            let a = noise8(40, 40, 8);
            let b = map(&a, |v| 1.0 - v);
            (40, 40, a, b)
        }
        other => panic!("unknown pair {other}"),
    }
}

/// Output of `tests/reference/ssim_reference.py` (in this directory's `reference/`):
/// skimage 0.26.0, numpy 2.4.6, scipy 1.17.1, with
/// `structural_similarity(a, b, gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
/// data_range=1, channel_axis=-1)` and `peak_signal_noise_ratio(a, b, data_range=1)` on the
/// float32 images cast to float64.
/// (name, skimage SSIM, skimage PSNR, sum of a, sum of b); the sums are exact.
const SKIMAGE: &[(&str, f64, f64, f64, f64)] = &[
    (
        "noise_vs_noise_32x32",
        0.027118750235480674,
        7.810259358066642,
        1553.650963962078,
        1543.6404188275337,
    ),
    (
        "gradient_vs_noisy_64x48",
        0.41754133300517643,
        22.849043638976386,
        1701.0,
        2274.158203125,
    ),
    (
        "checker_vs_blurred_100x100",
        0.7876038593075559,
        19.050350897911997,
        14996.0,
        14996.0,
    ),
    (
        "noise_vs_blurred_100x100",
        0.41157546901561476,
        12.775762777755858,
        14993.7734375,
        14993.7734375,
    ),
    (
        "gradient_vs_checker_23x37",
        0.006915996042607106,
        6.842941724685469,
        314.138671875,
        1275.75,
    ),
    (
        "noise_min_11x15",
        -0.10242098060151829,
        7.663652110360443,
        247.69971507787704,
        253.43241250514984,
    ),
    (
        "dark_offset_80x64",
        0.9242213400544399,
        36.12359947967774,
        478.749267578125,
        718.749267578125,
    ),
    (
        "anticorrelated_40x40",
        -0.9663865346947943,
        4.80254251829885,
        2341.2890625,
        2458.7109375,
    ),
];

fn sum(img: &Image) -> f64 {
    img.iter().flatten().map(|&v| v as f64).sum()
}

// ------------------------------------------------ an independent SSIM: full 2-D window, f64

/// SSIM straight from the definition: for every valid position, the 121-tap 2-D Gaussian
/// weights (outer product of the 1-D one, computed here) applied directly to the pixels.
fn ssim_brute_force(a: &Image, b: &Image, w: usize, h: usize) -> f64 {
    let g: Vec<f64> = (-5..=5)
        .map(|i: i32| (-(i * i) as f64 / (2.0 * 1.5 * 1.5)).exp())
        .collect();
    let gs: f64 = g.iter().sum();
    let (wv, hv) = (w - 10, h - 10);
    let mut total = 0.0;
    for c in 0..3 {
        for y in 0..hv {
            for x in 0..wv {
                let (mut m0, mut m1, mut m00, mut m11, mut m01) = (0.0, 0.0, 0.0, 0.0, 0.0);
                for j in 0..11 {
                    for i in 0..11 {
                        let wt = g[j] * g[i] / (gs * gs);
                        let p = a[(y + j) * w + x + i][c] as f64;
                        let q = b[(y + j) * w + x + i][c] as f64;
                        m0 += wt * p;
                        m1 += wt * q;
                        m00 += wt * p * p;
                        m11 += wt * q * q;
                        m01 += wt * p * q;
                    }
                }
                let s00 = (m00 - m0 * m0).max(0.0);
                let s11 = (m11 - m1 * m1).max(0.0);
                let lim = (s00 * s11).sqrt();
                let s01 = (m01 - m0 * m1).max(-lim).min(lim);
                let c1 = 0.01f64.powi(2);
                let c2 = 0.03f64.powi(2);
                total += (2.0 * m0 * m1 + c1) * (2.0 * s01 + c2)
                    / ((m0 * m0 + m1 * m1 + c1) * (s00 + s11 + c2));
            }
        }
    }
    total / (3 * wv * hv) as f64
}

// ------------------------------------------------ tests

#[test]
fn ssim_and_psnr_match_skimage() {
    let mut worst_ssim: f64 = 0.0;
    let mut worst_psnr: f64 = 0.0;
    for &(name, ref_ssim, ref_psnr, sum_a, sum_b) in SKIMAGE {
        let (w, h, a, b) = pair(name);
        // The images must be the script's, pixel for pixel.
        assert_eq!(
            (sum(&a), sum(&b)),
            (sum_a, sum_b),
            "{name}: regenerated images differ from the script's"
        );
        let s = ssim(&a, &b, w, h).unwrap();
        let p = psnr(&a, &b).unwrap();
        println!(
            "{name}: ssim {s:.12} (skimage {ref_ssim:.12}, Δ {:.1e}), psnr {p:.10} (Δ {:.1e})",
            s - ref_ssim,
            p - ref_psnr
        );
        assert!(
            (s - ref_ssim).abs() < 1e-4,
            "{name}: SSIM {s} vs skimage {ref_ssim}"
        );
        assert!(
            (p - ref_psnr).abs() < 1e-9,
            "{name}: PSNR {p} vs skimage {ref_psnr}"
        );
        worst_ssim = worst_ssim.max((s - ref_ssim).abs());
        worst_psnr = worst_psnr.max((p - ref_psnr).abs());
    }
    println!("max |Δ| vs skimage: SSIM {worst_ssim:.2e}, PSNR {worst_psnr:.2e}");
    // Both are f64 throughout on identical inputs: anything beyond rounding noise is a bug.
    assert!(worst_ssim < 1e-10, "SSIM agrees only to {worst_ssim:e}");
}

#[test]
fn ssim_separable_matches_brute_force_2d_window() {
    for &(name, ..) in SKIMAGE {
        let (w, h, a, b) = pair(name);
        let fast = ssim(&a, &b, w, h).unwrap();
        let slow = ssim_brute_force(&a, &b, w, h);
        assert!(
            (fast - slow).abs() < 1e-12,
            "{name}: separable {fast} vs 2-D {slow}"
        );
    }
}

#[test]
fn psnr_of_constant_offset_is_closed_form() {
    // Dyadic offsets on values in [1/4, 3/4): a + δ is exact in f32, so the MSE is δ² exactly.
    let a = map(&noise8(37, 29, 11), |v| 0.25 + v / 2.0);
    for delta in [1.0 / 8.0, 1.0 / 64.0, 1.0 / 1024.0, -1.0 / 32.0] {
        let b = map(&a, |v| v + delta as f32);
        let want = -20.0 * f64::abs(delta).log10();
        let got = psnr(&a, &b).unwrap();
        assert!(
            (got - want).abs() < 1e-9,
            "δ = {delta}: PSNR {got}, closed form {want}"
        );
        assert_eq!(psnr(&b, &a).unwrap(), got, "PSNR is symmetric");
    }
}

#[test]
fn identical_images_give_infinite_psnr_and_unit_ssim() {
    for &(name, ..) in SKIMAGE {
        let (w, h, a, _) = pair(name);
        assert_eq!(psnr(&a, &a).unwrap(), f64::INFINITY, "{name}");
        let s = ssim(&a, &a, w, h).unwrap();
        assert!((s - 1.0).abs() < 1e-12, "{name}: SSIM(a, a) = {s}");
    }
    assert_eq!(metrics::mse_to_psnr(0.0), f64::INFINITY);
    assert!(!metrics::mse_to_psnr(0.0).is_nan());
}

#[test]
fn ssim_of_constant_images_is_closed_form() {
    let (w, h) = (24, 17);
    let constant = |v: f32| vec![[v; 3]; w * h];
    for (c0, c1) in [
        (0.3f32, 0.3f32),
        (0.3, 0.7),
        (0.0, 1.0),
        (0.05, 0.9),
        (1.0, 1.0),
        (0.0, 0.0),
    ] {
        let got = ssim(&constant(c0), &constant(c1), w, h).unwrap();
        let (c0, c1) = (c0 as f64, c1 as f64);
        // σ = 0: the structure term is C2 / C2 = 1 and only the luminance term remains.
        let want = (2.0 * c0 * c1 + SSIM_C1) / (c0 * c0 + c1 * c1 + SSIM_C1);
        assert!(
            (got - want).abs() < 1e-12,
            "({c0}, {c1}): SSIM {got}, closed form {want}"
        );
        if c0 == c1 {
            assert!((got - 1.0).abs() < 1e-12);
        }
    }
    // Per-channel constants: the mean over channels of the per-channel closed forms.
    let a = vec![[0.2f32, 0.5, 0.9]; w * h];
    let b = vec![[0.4f32, 0.5, 0.1]; w * h];
    let want: f64 = (0..3)
        .map(|c| {
            let (x, y) = (a[0][c] as f64, b[0][c] as f64);
            (2.0 * x * y + SSIM_C1) / (x * x + y * y + SSIM_C1)
        })
        .sum::<f64>()
        / 3.0;
    let got = ssim(&a, &b, w, h).unwrap();
    assert!(
        (got - want).abs() < 1e-12,
        "per-channel constants: {got} vs {want}"
    );
}

#[test]
fn ssim_is_symmetric_and_at_most_one() {
    let cases = [
        (30, 20, noise24(30, 20, 21), noise24(30, 20, 22)),
        (64, 48, gradient(64, 48), checker(64, 48, 3)),
        (
            40,
            40,
            noise8(40, 40, 8),
            map(&noise8(40, 40, 8), |v| 1.0 - v),
        ),
        (
            50,
            30,
            noise8(50, 30, 9),
            blur121(&noise8(50, 30, 9), 50, 30),
        ),
    ];
    for (i, (w, h, a, b)) in cases.iter().enumerate() {
        let ab = ssim(a, b, *w, *h).unwrap();
        let ba = ssim(b, a, *w, *h).unwrap();
        assert!((ab - ba).abs() < 1e-12, "case {i}: {ab} vs {ba}");
        assert!(
            (-1.0..=1.0).contains(&ab),
            "case {i}: SSIM {ab} outside [-1, 1]"
        );
    }
}

#[test]
fn ssim_rejects_bad_sizes_without_panicking() {
    let small = vec![[0.5f32; 3]; 10 * 20];
    let e = ssim(&small, &small, 10, 20).unwrap_err().to_string();
    assert!(e.contains("at least 11"), "{e}");
    assert!(ssim(&small, &small, 20, 10).is_err());
    let a = vec![[0.5f32; 3]; 12 * 12];
    let b = vec![[0.5f32; 3]; 12 * 13];
    assert!(ssim(&a, &b, 12, 12).is_err(), "different pixel counts");
    assert!(
        ssim(&a, &a, 12, 13).is_err(),
        "pixel count ≠ width × height"
    );
    assert!(psnr(&a, &b).is_err());
    assert!(psnr(&[], &[]).is_err());
    // The smallest accepted size: one map value per channel.
    assert!(ssim(&a[..121], &a[..121], 11, 11).is_ok());
}

#[test]
fn nan_pixels_give_nan_not_a_panic() {
    let mut a = noise24(16, 16, 31);
    let b = noise24(16, 16, 32);
    a[40][1] = f32::NAN;
    assert!(psnr(&a, &b).unwrap().is_nan());
    assert!(ssim(&a, &b, 16, 16).unwrap().is_nan());
}

#[test]
fn ssim_kernel_is_normalised_and_symmetric() {
    let k = metrics::ssim_kernel();
    assert!((k.iter().sum::<f64>() - 1.0).abs() < 1e-15);
    for i in 0..11 {
        assert_eq!(k[i], k[10 - i]);
    }
    assert!((k[5] / k[4] - (0.5f64 / 2.25).exp()).abs() < 1e-15);
}
