#!/usr/bin/env python3
"""Reference SSIM / PSNR values for tests/metrics.rs, from scikit-image.

Builds deterministic test image pairs that tests/metrics.rs regenerates bit for bit
(integer formulas and a 64-bit LCG; every pixel value is exactly representable in float32,
so numpy and Rust agree exactly), then prints

    skimage.metrics.structural_similarity(a, b, gaussian_weights=True, sigma=1.5,
        use_sample_covariance=False, data_range=1, channel_axis=-1)
    skimage.metrics.peak_signal_noise_ratio(a, b, data_range=1)

as Rust tuples to paste into tests/metrics.rs. Those settings equal mipnerf's compute_ssim
(11-tap Gaussian, sigma 1.5, 'valid' map; docs/metrics.md, SSIM). The images are made in
float32 (as the Rust [f32; 3] images) and cast to float64 before calling skimage: skimage
keeps float32 input in float32, which would add ~1e-7 of its own rounding to the reference.

Usage: python3 -m venv /tmp/skenv && /tmp/skenv/bin/pip install numpy scikit-image
       /tmp/skenv/bin/python tests/reference/ssim_reference.py
"""
import numpy as np
import scipy
import skimage
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

MASK = (1 << 64) - 1


class Lcg:
    """Knuth's MMIX LCG: s <- s * 6364136223846793005 + 1442695040888963407 (mod 2^64)."""

    def __init__(self, seed):
        self.s = seed & MASK

    def next(self):
        self.s = (self.s * 6364136223846793005 + 1442695040888963407) & MASK
        return self.s


def noise24(w, h, seed):
    """Uniform noise in [0, 1): the top 24 bits of each LCG output / 2^24, channels in order."""
    r = Lcg(seed)
    v = [(r.next() >> 40) / float(1 << 24) for _ in range(w * h * 3)]
    return np.array(v, dtype=np.float32).reshape(h, w, 3)


def noise8(w, h, seed):
    """Uniform 8-bit noise: the top 8 bits of each LCG output / 256."""
    r = Lcg(seed)
    v = [(r.next() >> 56) / 256.0 for _ in range(w * h * 3)]
    return np.array(v, dtype=np.float32).reshape(h, w, 3)


def gradient(w, h):
    """(x + 2y + 16c) / 512: a smooth ramp, different per channel."""
    y, x, c = np.meshgrid(np.arange(h), np.arange(w), np.arange(3), indexing="ij")
    return ((x + 2 * y + 16 * c) / 512.0).astype(np.float32)


def checker(w, h, s):
    """Checkerboard of s-px squares, values 0.25 / 0.75, shifted by one square per channel."""
    y, x, c = np.meshgrid(np.arange(h), np.arange(w), np.arange(3), indexing="ij")
    return np.where((x // s + y // s + c) % 2 == 0, 0.25, 0.75).astype(np.float32)


def blur121(img):
    """Separable [1, 2, 1] / 4 blur, edges clamped (rows first, then columns), in float64."""
    a = img.astype(np.float64)
    p = np.concatenate([a[:, :1], a, a[:, -1:]], axis=1)
    a = (p[:, :-2] + 2 * p[:, 1:-1] + p[:, 2:]) / 4
    p = np.concatenate([a[:1], a, a[-1:]], axis=0)
    a = (p[:-2] + 2 * p[1:-1] + p[2:]) / 4
    return a.astype(np.float32)


def pairs():
    g = gradient(64, 48)
    yield "noise_vs_noise_32x32", noise24(32, 32, 1), noise24(32, 32, 2)
    yield "gradient_vs_noisy_64x48", g, (g + noise8(64, 48, 3) / 8.0).astype(np.float32)
    c = checker(100, 100, 8)
    yield "checker_vs_blurred_100x100", c, blur121(blur121(c))
    n = noise8(100, 100, 4)
    yield "noise_vs_blurred_100x100", n, blur121(n)
    yield "gradient_vs_checker_23x37", gradient(23, 37), checker(23, 37, 4)
    yield "noise_min_11x15", noise24(11, 15, 5), noise24(11, 15, 6)
    d = noise8(80, 64, 7) / np.float32(16)
    yield "dark_offset_80x64", d, (d + np.float32(1 / 64)).astype(np.float32)
    a = noise8(40, 40, 8)
    yield "anticorrelated_40x40", a, (np.float32(1) - a).astype(np.float32)


def main():
    print(f"// skimage {skimage.__version__}, numpy {np.__version__}, scipy {scipy.__version__}")
    print("// (name, skimage SSIM, skimage PSNR, sum of a, sum of b)")
    # The sums are exact (every value is a multiple of 2^-24 and they stay far below 2^29),
    # so the Rust test can check that it regenerated the very same pixels.
    for name, a, b in pairs():
        for im in (a, b):
            assert im.dtype == np.float32
        a64, b64 = a.astype(np.float64), b.astype(np.float64)
        s = structural_similarity(a64, b64, gaussian_weights=True, sigma=1.5,
                                  use_sample_covariance=False, data_range=1, channel_axis=-1)
        p = peak_signal_noise_ratio(a64, b64, data_range=1)
        print(f'("{name}", {float(s)!r}, {float(p)!r}, {float(a64.sum())!r}, {float(b64.sum())!r}),')


if __name__ == "__main__":
    main()
