"""Shared pieces of the zoo: Mitsuba set-up, the camera rig, the OpenGL -> Mitsuba camera
conversion, rendering one view to straight-alpha sRGB RGBA, PNG and JSON writing.

Conventions (nerf_synthetic; docs/conventions.md, "Blender layout" and
"Cameras and rays"):
  * transform_matrix is camera-to-world with OpenGL camera axes: +x right, +y up, the
    camera looks down -z. World up is +z (Blender's).
  * pixel (i, j) (column i, row j, row 0 at the top) has its centre at (i + 0.5, j + 0.5);
    focal = 0.5 W / tan(0.5 camera_angle_x), cx = W/2, cy = H/2.
  * Mitsuba's perspective camera looks down its local +z, with local +y up and local +x
    towards the image's *left* (its look_at builds the columns [left, up, forward]). So
    Mitsuba's to_world = c2w . diag(-1, 1, -1, 1): flip the x and z columns. The flip is a
    rotation by pi about the camera's y axis (determinant +1), so to_world stays rigid.
    check_conventions.py proves this numerically on rendered images.
"""

import glob
import json
import math
import os
import struct
import zlib

import numpy as np

# ---------------------------------------------------------------------------------------
# Mitsuba set-up

_LLVM_CANDIDATES = [
    "/usr/lib/x86_64-linux-gnu/libLLVM-{v}.so",
    "/usr/lib/llvm-{v}/lib/libLLVM-{v}.so",
    "/usr/lib/llvm-{v}/lib/libLLVM.so",
]


def find_libllvm():
    """A libLLVM new enough for Dr.Jit 1.5 (LLVM 14/15 fail to select `fminimum` on x86;
    19 works). DRJIT_LIBLLVM_PATH wins when set."""
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env:
        return env
    for v in range(30, 16, -1):
        for pat in _LLVM_CANDIDATES:
            p = pat.format(v=v)
            if os.path.exists(p):
                return p
    return None


def setup_mitsuba(variant):
    """Imports Mitsuba with `variant` ('llvm_ad_rgb' or 'scalar_rgb') and returns the module.
    For llvm the LLVM library path must be set before drjit is imported."""
    if variant.startswith("llvm"):
        lib = find_libllvm()
        if lib is None:
            raise RuntimeError(
                "no libLLVM >= 17 found for Mitsuba's llvm variant: install one "
                "(Debian: apt-get install libllvm19) or use --variant scalar_rgb")
        os.environ["DRJIT_LIBLLVM_PATH"] = lib
    import mitsuba as mi
    mi.set_variant(variant)
    return mi


# ---------------------------------------------------------------------------------------
# The camera rig (lego's): a sphere of radius 4 around the origin, looking at the origin,
# world up +z. Train and val: azimuth uniform, elevation uniform by area (sin uniform) in
# [ELEV_MIN, ELEV_MAX], seeded. Test: TEST_VIEWS views evenly spaced at 30 deg elevation.

LEGO_ANGLE_X = 0.6911112070083618
RADIUS = 4.0
ELEV_MIN_DEG, ELEV_MAX_DEG = 5.0, 85.0
TEST_ELEV_DEG = 30.0
SPLITS = {"train": 100, "val": 10, "test": 20}
SPLIT_IDS = {"train": 0, "val": 1, "test": 2}


def focal_px(width, angle_x):
    return 0.5 * width / math.tan(0.5 * angle_x)


def look_at_c2w(eye, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)):
    """OpenGL camera-to-world: columns right, up, back (= -view direction), eye."""
    eye = np.asarray(eye, dtype=np.float64)
    back = eye - np.asarray(target, dtype=np.float64)
    back /= np.linalg.norm(back)
    right = np.cross(np.asarray(up, dtype=np.float64), back)
    right /= np.linalg.norm(right)
    true_up = np.cross(back, right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, true_up, back, eye
    return m


def orbit_eye(azimuth, elevation, radius=RADIUS):
    return radius * np.array([math.cos(elevation) * math.cos(azimuth),
                              math.cos(elevation) * math.sin(azimuth),
                              math.sin(elevation)])


def rig(split, n, seed):
    """The c2w matrices (4x4 float64) of one split."""
    if split == "test":
        el = math.radians(TEST_ELEV_DEG)
        return [look_at_c2w(orbit_eye(2.0 * math.pi * k / n, el)) for k in range(n)]
    rng = np.random.default_rng([seed, SPLIT_IDS[split]])
    lo, hi = math.sin(math.radians(ELEV_MIN_DEG)), math.sin(math.radians(ELEV_MAX_DEG))
    out = []
    for _ in range(n):
        az = 2.0 * math.pi * rng.random()
        el = math.asin(lo + (hi - lo) * rng.random())
        out.append(look_at_c2w(orbit_eye(az, el)))
    return out


def mitsuba_to_world(c2w):
    """OpenGL c2w -> Mitsuba sensor to_world (flip the camera's x and z axes)."""
    return np.asarray(c2w, dtype=np.float64) @ np.diag([-1.0, 1.0, -1.0, 1.0])


def sensor_dict(mi, width, height, angle_x, c2w, spp, sampler="stratified"):
    """The perspective sensor of a nerf_synthetic camera: horizontal FOV angle_x, box
    pixel filter (each pixel is the average over its square), RGBA film."""
    return {
        "type": "perspective",
        "fov": math.degrees(angle_x),
        "fov_axis": "x",
        "near_clip": 0.01,
        "far_clip": 100.0,
        "to_world": mi.ScalarTransform4f(mitsuba_to_world(c2w).tolist()),
        "film": {"type": "hdrfilm", "width": width, "height": height,
                 "rfilter": {"type": "box"}, "pixel_format": "rgba"},
        "sampler": {"type": sampler, "sample_count": spp},
    }


def set_camera(mi, params, c2w):
    params["sensor.to_world"] = mi.AffineTransform4f(mitsuba_to_world(c2w).tolist()) \
        if hasattr(mi, "AffineTransform4f") else mi.Transform4f(mitsuba_to_world(c2w).tolist())
    params.update()


def render_linear(mi, scene, seed):
    """One render: float32 (H, W, 4), linear RGB premultiplied by alpha (Mitsuba's film
    averages the radiance of every sample, 0 for the samples that miss) and alpha."""
    img = mi.render(scene, seed=int(seed) & 0xFFFFFFFF)
    return np.array(img, dtype=np.float32)


def srgb_encode(x):
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def to_straight_srgb(lin):
    """(H, W, 4) premultiplied linear -> float straight sRGB RGBA in [0, 1]."""
    a = np.clip(lin[..., 3], 0.0, 1.0)
    rgb = np.zeros_like(lin[..., :3])
    m = a > 0
    rgb[m] = lin[..., :3][m] / a[m, None]
    return np.concatenate([srgb_encode(rgb), a[..., None]], axis=-1)


def quantize(rgba):
    """Float straight RGBA -> uint8, rounded; colour 0 where the 8-bit alpha is 0."""
    q = np.round(np.clip(rgba, 0.0, 1.0) * 255.0).astype(np.uint8)
    q[q[..., 3] == 0] = 0
    return q


def over_white(rgba):
    """Straight sRGB RGBA (float or uint8/255) composited over white, as the loader does."""
    a = rgba[..., 3:4]
    return rgba[..., :3] * a + (1.0 - a)


def psnr(a, b):
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return float("inf") if mse == 0 else -10.0 * math.log10(mse)


def noise_floor_db(psnr_ab):
    """Two renders a = x + n1, b = x + n2 with independent noise of equal variance s^2:
    MSE(a, b) = 2 s^2, so each render's PSNR against the noise-free x is
    PSNR(a, b) + 10 log10(2) (about 3.01 dB above)."""
    return psnr_ab + 10.0 * math.log10(2.0)


# ---------------------------------------------------------------------------------------
# Files

def write_png_rgba(path, rgba):
    """8-bit RGBA PNG, deterministic bytes (filter 0, zlib level 9). Written to a temporary
    name and renamed, so a present file is always complete."""
    h, w, c = rgba.shape
    assert c == 4 and rgba.dtype == np.uint8
    raw = b"".join(b"\x00" + rgba[j].tobytes() for j in range(h))

    def chunk(tag, data):
        return (struct.pack(">I", len(data)) + tag + data
                + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF))

    png = (b"\x89PNG\r\n\x1a\n"
           + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 6, 0, 0, 0))
           + chunk(b"IDAT", zlib.compress(raw, 9))
           + chunk(b"IEND", b""))
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(png)
    os.replace(tmp, path)


def read_png_rgba(path):
    """Reads back a PNG written by write_png_rgba (filter 0 only) as uint8 (H, W, 4)."""
    with open(path, "rb") as f:
        data = f.read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, w, h = 8, b"", 0, 0
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos:pos + 4])
        tag, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        if tag == b"IHDR":
            w, h, depth, ctype = struct.unpack(">IIBB", body[:10])
            assert depth == 8 and ctype == 6, "expected 8-bit RGBA"
        elif tag == b"IDAT":
            idat += body
        pos += 12 + n
    raw = np.frombuffer(zlib.decompress(idat), dtype=np.uint8).reshape(h, 1 + 4 * w)
    assert np.all(raw[:, 0] == 0), "only filter type 0 is supported"
    return raw[:, 1:].reshape(h, w, 4).copy()


def write_json(path, obj):
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2)
        f.write("\n")
    os.replace(tmp, path)


def transforms(angle_x, split, c2ws):
    return {
        "camera_angle_x": angle_x,
        "frames": [{"file_path": f"./{split}/r_{k}", "rotation": 0.0,
                    "transform_matrix": [[float(v) for v in row] for row in c2w]}
                   for k, c2w in enumerate(c2ws)],
    }


def project_opengl(c2w, p, width, height, angle_x):
    """nerf_synthetic projection of world point p through transform_matrix c2w: continuous
    pixel coordinates (u, v) (pixel centres at +0.5) and camera depth."""
    f = focal_px(width, angle_x)
    w2c = np.linalg.inv(np.asarray(c2w, dtype=np.float64))
    x, y, z = (w2c @ np.append(np.asarray(p, dtype=np.float64), 1.0))[:3]
    return 0.5 * width + f * x / (-z), 0.5 * height - f * y / (-z), -z


def pixel_rays_opengl(c2w, width, height, angle_x, step=1):
    """World rays through the pixel centres (every `step`-th pixel) by the nerf_synthetic
    convention: origins (N, 3), unit directions (N, 3), and the unit forward axis."""
    f = focal_px(width, angle_x)
    i, j = np.meshgrid(np.arange(0, width, step) + 0.5, np.arange(0, height, step) + 0.5)
    d_cam = np.stack([(i - 0.5 * width) / f, -(j - 0.5 * height) / f, -np.ones_like(i)], -1)
    c2w = np.asarray(c2w, dtype=np.float64)
    d = d_cam.reshape(-1, 3) @ c2w[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(c2w[:3, 3], d.shape)
    return o, d, -c2w[:3, 2]
