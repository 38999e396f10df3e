#!/usr/bin/env python3
"""Makes the LPIPS test fixtures and their reference values (tests/lpips.rs).

    python3 -m venv /tmp/venv-lpips && /tmp/venv-lpips/bin/pip install torch torchvision lpips
    /tmp/venv-lpips/bin/python pipelines/lpips/make_reference.py

Writes tests/fixtures/lpips/<pair>_{a,b}.png (small procedural RGB images, drawn with numpy
from a fixed seed) and tests/reference/lpips_reference.json. Nothing is downloaded: for
each backbone (alex, vgg) the network is `lpips.LPIPS(net=NET, pretrained=False,
pnet_rand=True)` with every parameter overwritten by the seeded formula of
lpips_weights.seeded_values (which `msnerf::lpips::seeded_parameters` reproduces bit for
bit). The weights then go through the exporter's own path: written to an .npz by
lpips_weights.write, read back, loaded into a fresh network, and that network computes the
references, so the values are those of the file the Rust loader would read. The JSON
records, per array of that file, its shape and an exact checksum of its bits, so the Rust
test checks its regenerated weights against the exported file without the file itself
(10 MB for alex, 59 MB for vgg).

Each pair is scored as `score` does: PNG bytes / 255 in float32 (the values in [0, 1] that
PSNR sees), then `model(a, b, normalize=True, retPerLayer=True)`, which maps them to
[-1, 1] with 2x - 1. The reference is computed with the network and inputs cast to float64
(the same weights, exactly), so it does not carry float32 summation noise of its own;
the package's default float32 result is recorded beside it for comparison. A pair smaller
than a network can take records the package's error instead of a value, and `min_side` is
the smallest square input the package takes (found by trying 1..39 px).
"""
import hashlib
import json
import os
import sys
import tempfile

import numpy as np
import torch
from PIL import Image

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import lpips_weights as lw  # noqa: E402

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
FIXTURES = os.path.join(ROOT, "tests", "fixtures", "lpips")
REFERENCE = os.path.join(ROOT, "tests", "reference", "lpips_reference.json")
SEED = 1
IMAGE_SEED = 2018

# (pair, width, height, why)
PAIRS = [
    ("p208x176", 208, 176, "divisible by 16; larger than AlexNet's 163-px receptive field at conv5"),
    ("p75x53", 75, 53, "not divisible by 16 (odd in both dimensions)"),
    ("p31x33", 31, 33, "AlexNet's smallest input: conv5 maps are 1x1, the image is far below "
     "its receptive field"),
    ("p20x16", 20, 16, "below AlexNet's 31 px (the package fails); VGG's relu5_3 is 1x1"),
]
# (pair, image file of both sides): identical images.
SAME = [("same75x53", "p75x53_a.png")]


def scene(w, h, rng, variant):
    """A small still life in [0, 1]: a colour gradient, a fine low-contrast checker, a disk
    with coarse stripes and a thin diagonal line. Variant 1 moves the disk and the stripes,
    blurs (3x3 box) and adds 8-bit noise: a different image of the same kind."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    x = (x + 0.5) / w
    y = (y + 0.5) / h
    img = np.stack([0.25 + 0.5 * x, 0.3 + 0.4 * y, 0.6 - 0.3 * x * y], axis=-1)
    period = 5.0 + 2.0 * variant
    checker = ((np.floor(x * w / period) + np.floor(y * h / period)) % 2)[..., None]
    low = y > 0.65
    img = np.where(low[..., None], img * (0.85 + 0.15 * checker), img)
    cx, cy, r = 0.45 + 0.04 * variant, 0.4 - 0.03 * variant, 0.28
    d = np.hypot((x - cx) * w, (y - cy) * h) / (r * min(w, h))
    stripes = 0.5 + 0.5 * np.sin(2 * np.pi * (x * w + y * h) / (9.0 + variant) + variant)
    disk = np.stack([0.9 * stripes, 0.3 + 0.2 * stripes, 0.2 + 0.6 * (1 - stripes)], axis=-1)
    img = np.where((d < 1)[..., None], disk, img)
    line = np.abs((x * w - 0.2 * w) - 0.6 * (y * h)) < 0.6
    img = np.where(line[..., None], np.array([0.05, 0.05, 0.1]), img)
    if variant:
        pad = np.pad(img, ((1, 1), (1, 1), (0, 0)), mode="edge")
        img = sum(pad[dy:dy + h, dx:dx + w] for dy in range(3) for dx in range(3)) / 9.0
        if w * h < 10_000:
            img = img + rng.integers(-6, 7, size=img.shape) / 255.0
    return np.clip(np.round(img * 255.0), 0, 255).astype(np.uint8)


def write_png(path, rgb8):
    Image.fromarray(rgb8, mode="RGB").save(path, optimize=True)


def read_png(path):
    """As msnerf's read_png: 8-bit values / 255 in float32."""
    rgb8 = np.asarray(Image.open(path).convert("RGB"))
    return rgb8.astype(np.float32) / np.float32(255.0)


def to_tensor(img, dtype):
    return torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)[None])).to(dtype)


def lpips_of(model, a, b, dtype):
    with torch.no_grad():
        model = model.to(dtype)
        val, layers = model(to_tensor(a, dtype), to_tensor(b, dtype), retPerLayer=True,
                            normalize=True)
    return float(val.reshape(-1)[0]), [float(v.reshape(-1)[0]) for v in layers]


def main():
    os.makedirs(FIXTURES, exist_ok=True)
    rng = np.random.default_rng(IMAGE_SEED)
    pairs = []
    for name, w, h, why in PAIRS:
        files = []
        for side, variant in (("a", 0), ("b", 1)):
            f = f"{name}_{side}.png"
            write_png(os.path.join(FIXTURES, f), scene(w, h, rng, variant))
            files.append(f)
        pairs.append((name, files[0], files[1], why))
    for name, f in SAME:
        pairs.append((name, f, f, "identical images: LPIPS is exactly 0"))

    import lpips
    import torchvision
    from importlib.metadata import version

    out = {
        "generator": "pipelines/lpips/make_reference.py",
        "lpips": version("lpips"),
        "torch": torch.__version__,
        "torchvision": torchvision.__version__,
        "numpy": np.__version__,
        "seed": SEED,
        "call": "lpips.LPIPS(net=NET, pretrained=False, pnet_rand=True), parameters from "
        "lpips_weights.seeded_arrays(NET, seed), exported and re-read; "
        "model(a, b, normalize=True, retPerLayer=True), a and b = PNG/255 in float32",
        "fixtures": {},
        "backbones": {},
    }
    for name, fa, fb, why in pairs:
        out["fixtures"][name] = {"a": fa, "b": fb, "why": why}
        for f in (fa, fb):
            with open(os.path.join(FIXTURES, f), "rb") as fh:
                out["fixtures"][name]["sha256_" + ("a" if f == fa else "b")] = hashlib.sha256(
                    fh.read()).hexdigest()

    for net in ("alex", "vgg"):
        with tempfile.TemporaryDirectory() as tmp:
            # The exporter's path: seeded network -> arrays -> .npz -> arrays -> fresh network.
            path = os.path.join(tmp, f"{net}.npz")
            lw.write(path, net, lw.model_arrays(lw.build(net, SEED), net), SEED)
            meta, arrays = lw.read(path)
            size = os.path.getsize(path)
        model = lpips.LPIPS(net=net, pretrained=False, pnet_rand=True, verbose=False).eval()
        lw.load_into(model, net, arrays)
        seeded = lw.seeded_arrays(net, SEED)
        for k, v in seeded.items():
            assert np.array_equal(v.view(np.uint32), arrays[k].view(np.uint32)), k
        entry = {
            "meta": meta,
            "npz_bytes": size,
            "arrays": {
                k: {"shape": list(v.shape), "checksum": lw.bits_checksum(v),
                    "first": [float(x) for x in v.reshape(-1)[:3]]}
                for k, v in arrays.items()
            },
            "pairs": {},
        }
        for name, fa, fb, _ in pairs:
            a = read_png(os.path.join(FIXTURES, fa))
            b = read_png(os.path.join(FIXTURES, fb))
            try:
                v64, layers = lpips_of(model, a, b, torch.float64)
                v32, _ = lpips_of(model, a, b, torch.float32)
                entry["pairs"][name] = {"lpips": v64, "layers": layers, "lpips_float32": v32}
            except RuntimeError as e:
                entry["pairs"][name] = {"error": str(e).splitlines()[0]}
            print(net, name, entry["pairs"][name])
        # The smallest square input the package takes (every smaller one fails).
        ok = []
        for n in range(1, 40):
            x = torch.zeros(1, 3, n, n)
            try:
                with torch.no_grad():
                    model.float()(x, x, normalize=True)
                ok.append(n)
            except RuntimeError:
                pass
        assert ok and ok == list(range(ok[0], 40)), ok
        entry["min_side"] = ok[0]
        print(net, "min side", ok[0])
        out["backbones"][net] = entry

    os.makedirs(os.path.dirname(REFERENCE), exist_ok=True)
    with open(REFERENCE + ".tmp", "w") as f:
        json.dump(out, f, indent=1)
        f.write("\n")
    os.replace(REFERENCE + ".tmp", REFERENCE)
    total = sum(os.path.getsize(os.path.join(FIXTURES, f)) for f in os.listdir(FIXTURES))
    print(f"wrote {REFERENCE} and {len(os.listdir(FIXTURES))} fixtures ({total} bytes)")


if __name__ == "__main__":
    main()
