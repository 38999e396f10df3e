//! Tests of `msnerf::linalg`, the matrix products through gemm's f32 kernels (the bench's
//! ceilings, LPIPS' convolutions): against f64 on shapes that fill no SIMD tile.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

fn random(n: usize, rng: &mut Pcg64) -> Vec<f32> {
    (0..n).map(|_| rng.gen_range(-1.0f32..1.0)).collect()
}

fn assert_close(name: &str, got: &[f32], want: &[f64], rel: f64) {
    assert_eq!(got.len(), want.len(), "{name}: length");
    let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-30);
    for (k, (&g, &w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g as f64 - w).abs() <= rel * scale,
            "{name}[{k}]: {g} vs reference {w} (scale {scale})"
        );
    }
}

#[test]
fn product_matches_f64_on_odd_shapes() {
    // The benchmark's ceiling kernel: c = a·b, row-major, shapes that fill no SIMD tile.
    let mut rng = Pcg64::seed_from_u64(9);
    let (m, k, n) = (37, 19, 23);
    let (a, b) = (random(m * k, &mut rng), random(k * n, &mut rng));
    let mut c = vec![f32::NAN; m * n];
    msnerf::linalg::product(&a, &b, &mut c, m, k, n);
    let want: Vec<f64> = (0..m * n)
        .map(|e| {
            (0..k)
                .map(|j| a[(e / n) * k + j] as f64 * b[j * n + e % n] as f64)
                .sum()
        })
        .collect();
    assert_close("c", &c, &want, 1e-6);
}
