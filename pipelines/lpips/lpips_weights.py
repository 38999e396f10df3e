#!/usr/bin/env python3
"""Exports the weights of an `lpips.LPIPS` network to the .npz file that `score` reads.

    python3 pipelines/lpips/lpips_weights.py --net alex --out data/lpips/alex.npz
    python3 pipelines/lpips/lpips_weights.py --net vgg  --out data/lpips/vgg.npz
    python3 pipelines/lpips/lpips_weights.py --net alex --random-seed 1 --out /tmp/alex_rand.npz

Without --random-seed this builds `lpips.LPIPS(net=NET)` exactly as its users do (version
0.1: the ImageNet backbone from torchvision, which downloads it on first use, and the
package's own linear layers, which ship inside the pip package) and writes its parameters.
With --random-seed SEED it needs no download: the network is built with
`pretrained=False, pnet_rand=True` and every parameter is overwritten with the counter-based
formula of `seeded_values` (the same formula as `msnerf::lpips::seeded_parameters` in Rust,
bit for bit), which is how the test references are made (make_reference.py).

The file (np.savez, uncompressed, float32) holds one array per parameter under the names of
`layout(net)`, in PyTorch's layout: conv weights (out, in, kh, kw), biases (out,), linear
weights (1, C, 1, 1); the ScalingLayer constants `scaling.shift` and `scaling.scale` (3,);
and `meta`: the UTF-8 bytes (uint8) of a JSON object {"format": "msnerf-lpips",
"version": 1, "backbone": "alex"|"vgg", "weights": "pretrained"|"random", "seed": SEED or
null, "lpips": version, "torch": version, "torchvision": version}. Every parameter of the
package's network must map to exactly one name with the expected shape, or nothing is
written: a package whose layout changed is an error here, not a wrong file later.

Requires: pip install torch torchvision lpips (any CPU build).
"""
import argparse
import json
import os
import sys

import numpy as np

FORMAT = "msnerf-lpips"
VERSION = 1

# ScalingLayer of lpips 0.1 (lpips/lpips.py): x' = (x - shift) / scale, in float32.
SHIFT = [-0.030, -0.088, -0.188]
SCALE = [0.458, 0.448, 0.450]

# (our name, package module, in channels, out channels, kernel); conv layers in order.
# AlexNet (torchvision's features, sliced by lpips.pretrained_networks.alexnet):
ALEX_CONVS = [
    ("conv1", "net.slice1.0", 3, 64, 11),
    ("conv2", "net.slice2.3", 64, 192, 5),
    ("conv3", "net.slice3.6", 192, 384, 3),
    ("conv4", "net.slice4.8", 384, 256, 3),
    ("conv5", "net.slice5.10", 256, 256, 3),
]
# VGG-16 (torchvision's cfg "D" features, sliced by lpips.pretrained_networks.vgg16):
VGG_CONVS = [
    ("conv1_1", "net.slice1.0", 3, 64, 3),
    ("conv1_2", "net.slice1.2", 64, 64, 3),
    ("conv2_1", "net.slice2.5", 64, 128, 3),
    ("conv2_2", "net.slice2.7", 128, 128, 3),
    ("conv3_1", "net.slice3.10", 128, 256, 3),
    ("conv3_2", "net.slice3.12", 256, 256, 3),
    ("conv3_3", "net.slice3.14", 256, 256, 3),
    ("conv4_1", "net.slice4.17", 256, 512, 3),
    ("conv4_2", "net.slice4.19", 512, 512, 3),
    ("conv4_3", "net.slice4.21", 512, 512, 3),
    ("conv5_1", "net.slice5.24", 512, 512, 3),
    ("conv5_2", "net.slice5.26", 512, 512, 3),
    ("conv5_3", "net.slice5.28", 512, 512, 3),
]
# Channels of the five tapped ReLU outputs (LPIPS.chns), one linear layer each.
TAP_CHANNELS = {"alex": [64, 192, 384, 256, 256], "vgg": [64, 128, 256, 512, 512]}


def layout(net):
    """[(name, package parameter, shape, fan_in, kind)] in file order; kind is "conv" for conv
    weights and biases (drawn in [-1, 1) times their bound) and "lin" for the non-negative
    linear weights. The position in this list is the tensor index of the seeded formula."""
    convs = {"alex": ALEX_CONVS, "vgg": VGG_CONVS}[net]
    out = []
    for name, module, cin, cout, k in convs:
        fan_in = cin * k * k
        out.append((f"{name}.weight", f"{module}.weight", (cout, cin, k, k), fan_in, "conv"))
        out.append((f"{name}.bias", f"{module}.bias", (cout,), fan_in, "bias"))
    for i, c in enumerate(TAP_CHANNELS[net]):
        out.append((f"lin{i + 1}.weight", f"lin{i}.model.1.weight", (1, c, 1, 1), c, "lin"))
    return out


# ------------------------------------------------------------------ the seeded formula


def splitmix64(x):
    """SplitMix64's output function of x + golden gamma, on uint64 arrays (wrapping)."""
    with np.errstate(over="ignore"):
        z = x + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


def seeded_values(seed, tensor, n, fan_in, kind):
    """The n float32 values of tensor number `tensor` for `seed`:

        h_i = splitmix64(splitmix64(splitmix64(seed) ^ tensor) ^ i),  u_i = h_i >> 40 (24 bits)
        conv weight: (u_i - 2^23) / 2^23 * sqrt(6 / fan_in)   (He-uniform: ReLU layers keep
                     their scale, so every tapped layer matters to the distance)
        bias:        (u_i - 2^23) / 2^23 * sqrt(1 / fan_in)   (PyTorch's default bias range)
        linear:      u_i / 2^24 * sqrt(1 / fan_in)            (non-negative, as lpips' are)

    Every step is exact in float32 except the final product, a single IEEE rounding, so Rust
    and numpy give the same bits. The bound sqrt(g / fan_in) is computed in float64 (one
    division, one square root, both correctly rounded) and rounded to float32."""
    base = splitmix64(splitmix64(np.array([seed], dtype=np.uint64)) ^ np.uint64(tensor))
    h = splitmix64(base ^ np.arange(n, dtype=np.uint64))
    u = (h >> np.uint64(40)).astype(np.float32)
    if kind == "lin":
        unit = u / np.float32(1 << 24)
    else:
        unit = (u - np.float32(1 << 23)) / np.float32(1 << 23)
    gain = 6.0 if kind == "conv" else 1.0
    bound = np.float32(np.sqrt(gain / fan_in))
    return (unit * bound).astype(np.float32)


def seeded_arrays(net, seed):
    """{name: float32 array} of every parameter of `net` for `seed`."""
    return {
        name: seeded_values(seed, t, int(np.prod(shape)), fan_in, kind).reshape(shape)
        for t, (name, _, shape, fan_in, kind) in enumerate(layout(net))
    }


def bits_checksum(a):
    """Sum over i of (float32 bits of a_i) * (2i + 1), mod 2^64, as 16 hex digits: equal
    exactly when the arrays are equal bit for bit (up to a 2^-64 chance), in any language."""
    bits = np.ascontiguousarray(a, dtype=np.float32).reshape(-1).view(np.uint32).astype(np.uint64)
    odd = np.arange(bits.size, dtype=np.uint64) * np.uint64(2) + np.uint64(1)
    with np.errstate(over="ignore"):
        return "%016x" % int(np.sum(bits * odd, dtype=np.uint64))


# ------------------------------------------------------------------ package <-> arrays


def check_model(model, net):
    """The package's parameters must be exactly the layout's, with its shapes."""
    params = dict(model.named_parameters())
    expected = {pkg: shape for _, pkg, shape, _, _ in layout(net)}
    missing = sorted(set(expected) - set(params))
    extra = sorted(set(params) - set(expected))
    if missing or extra:
        sys.exit(
            f"error: lpips.LPIPS(net='{net}') has an unexpected layout: "
            f"missing {missing}, unknown {extra} (a different lpips version?)"
        )
    for pkg, shape in expected.items():
        if tuple(params[pkg].shape) != shape:
            sys.exit(f"error: {pkg} has shape {tuple(params[pkg].shape)}, expected {shape}")
    for key, ref in (("scaling_layer.shift", SHIFT), ("scaling_layer.scale", SCALE)):
        got = model.state_dict()[key].reshape(-1).tolist()
        if not np.array_equal(np.float32(got), np.float32(ref)):
            sys.exit(f"error: {key} is {got}, expected {ref}")


def model_arrays(model, net):
    """{name: float32 array} of the model's parameters, under the file's names."""
    check_model(model, net)
    params = dict(model.named_parameters())
    return {
        name: params[pkg].detach().cpu().float().numpy().copy() for name, pkg, _, _, _ in layout(net)
    }


def load_into(model, net, arrays):
    """Overwrites every parameter of the model with `arrays` (file names)."""
    import torch

    check_model(model, net)
    params = dict(model.named_parameters())
    with torch.no_grad():
        for name, pkg, shape, _, _ in layout(net):
            a = arrays[name]
            if a.shape != shape:
                sys.exit(f"error: {name} has shape {a.shape}, expected {shape}")
            params[pkg].copy_(torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32)))


def build(net, seed=None):
    """lpips.LPIPS(net=net), or with seeded random weights (no download) if seed is given."""
    import warnings

    import lpips

    # lpips 0.1.4 calls torchvision with the deprecated `pretrained=` argument.
    warnings.filterwarnings("ignore", category=UserWarning, module="torchvision")
    if seed is None:
        try:
            model = lpips.LPIPS(net=net, verbose=False)
        except OSError as e:  # urllib's URLError included
            sys.exit(
                f"error: lpips.LPIPS(net='{net}') could not get torchvision's ImageNet weights "
                f"(downloaded on first use, then cached in ~/.cache/torch): {e}"
            )
    else:
        model = lpips.LPIPS(net=net, pretrained=False, pnet_rand=True, verbose=False)
        load_into(model, net, seeded_arrays(net, seed))
    return model.eval()


def write(path, net, arrays, seed=None):
    """Writes the .npz (to <path>.tmp, then renamed into place)."""
    import lpips  # noqa: F401  (for the versions)
    import torch
    import torchvision
    from importlib.metadata import version

    meta = {
        "format": FORMAT,
        "version": VERSION,
        "backbone": net,
        "weights": "pretrained" if seed is None else "random",
        "seed": seed,
        "lpips": version("lpips"),
        "torch": torch.__version__,
        "torchvision": torchvision.__version__,
    }
    entries = {"meta": np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)}
    entries["scaling.shift"] = np.array(SHIFT, dtype=np.float32)
    entries["scaling.scale"] = np.array(SCALE, dtype=np.float32)
    for name, _, shape, _, _ in layout(net):
        a = np.ascontiguousarray(arrays[name], dtype=np.float32)
        assert a.shape == shape, (name, a.shape, shape)
        entries[name] = a
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        np.savez(f, **entries)
    os.replace(tmp, path)


def read(path):
    """The arrays and meta of a file written by `write`."""
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(arrays.pop("meta").tobytes().decode())
    return meta, arrays


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--net", choices=["alex", "vgg"], required=True)
    p.add_argument("--out", required=True, help="the .npz to write")
    p.add_argument(
        "--random-seed",
        type=int,
        default=None,
        help="seeded random weights instead of the pretrained ones (no download; for tests)",
    )
    a = p.parse_args()
    if a.random_seed is not None and not 0 <= a.random_seed < 2**64:
        sys.exit("error: --random-seed must be in [0, 2^64)")
    model = build(a.net, a.random_seed)
    write(a.out, a.net, model_arrays(model, a.net), a.random_seed)
    n = sum(int(np.prod(s)) for _, _, s, _, _ in layout(a.net))
    kind = "pretrained" if a.random_seed is None else f"random (seed {a.random_seed})"
    print(f"wrote {a.out}: LPIPS {a.net}, {kind} weights, {n} parameters")


if __name__ == "__main__":
    main()
