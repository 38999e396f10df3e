#!/usr/bin/env python3
"""Renders the zoo: independently rendered (Mitsuba 3) scenes in the nerf_synthetic layout.

    python pipelines/zoo/make_zoo.py [--scenes zoo_a,zoo_b] [--out data/zoo]
    python pipelines/zoo/make_zoo.py --survey          # geometry and coverage only, fast

For each scene <name> (tables in scenes.py) it writes data/zoo/<name>/:
    transforms_{train,val,test}.json, {train,val,test}/r_<k>.png (8-bit straight RGBA,
    sRGB, transparent background), render_log.json (per-view seconds and alpha), and,
    last, zoo_info.json. A scene whose zoo_info.json carries the same spec hash (scene
    table, rig, spp, variant, code version) is skipped; an interrupted scene resumes at the
    first missing view. Everything is seeded: poses from numpy's PCG64 with the scene's
    seed, each view's samples from Mitsuba's sampler with seed
    seed * 100000 + split_id * 1000 + view.
"""

import argparse
import fcntl
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import zoo_common as zc  # noqa: E402
from scenes import SCENES, build_scene_dict, max_extent  # noqa: E402

# Bump when a change of the code (not of a scene table) changes the rendered images.
RENDER_CODE_VERSION = 1
MAX_DEPTH = 4


def pick_variant(requested):
    """'auto': llvm_ad_rgb when it works here (probed in a subprocess: a bad libLLVM aborts
    the process), else scalar_rgb."""
    if requested != "auto":
        return requested
    if zc.find_libllvm() is None:
        print("zoo: no libLLVM >= 17 found: falling back to scalar_rgb (slow); "
              "install libllvm19 for the llvm variant", file=sys.stderr)
        return "scalar_rgb"
    probe = ("import sys; sys.path.insert(0, %r); import zoo_common as zc; "
             "mi = zc.setup_mitsuba('llvm_ad_rgb'); "
             "s = mi.load_dict({'type': 'scene', 'integrator': {'type': 'path'}, 'sensor': {'type': 'perspective', 'film': "
             "{'type': 'hdrfilm', 'width': 8, 'height': 8}}, 'e': {'type': 'constant'}, "
             "'s': {'type': 'sphere'}}); mi.render(s); print('ok')"
             % os.path.dirname(os.path.abspath(__file__)))
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    if r.returncode == 0 and "ok" in r.stdout:
        return "llvm_ad_rgb"
    print("zoo: the llvm variant failed here (%s): falling back to scalar_rgb"
          % (r.stderr.strip().splitlines() or ["?"])[-1], file=sys.stderr)
    return "scalar_rgb"


def view_seed(spec, split, k):
    return spec["seed"] * 100000 + zc.SPLIT_IDS[split] * 1000 + k


def spec_hash(spec, variant):
    blob = json.dumps({"spec": spec, "variant": variant, "splits": zc.SPLITS,
                       "rig": [zc.RADIUS, zc.ELEV_MIN_DEG, zc.ELEV_MAX_DEG, zc.TEST_ELEV_DEG],
                       "max_depth": MAX_DEPTH, "code": RENDER_CODE_VERSION},
                      sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def all_cameras(spec):
    return {split: zc.rig(split, n, spec["seed"]) for split, n in zc.SPLITS.items()}


def load(mi, spec, c2w0):
    w = spec["width"]
    sensor = zc.sensor_dict(mi, w, w, spec["angle_x"], c2w0, spec["spp"])
    scene = mi.load_dict(build_scene_dict(mi, spec, sensor, MAX_DEPTH))
    return scene, mi.traverse(scene)


def cast(mi, scene, o, d):
    """Intersects rays (o, d: (N, 3), d unit) with the scene: hit mask and hit distances."""
    if mi.variant().startswith("scalar"):
        hit, ts = np.zeros(len(o), bool), []
        for n in range(len(o)):
            si = scene.ray_intersect(mi.Ray3f(mi.Point3f(*o[n]), mi.Vector3f(*d[n])))
            if si.is_valid():
                hit[n] = True
                ts.append(si.t)
        return hit, np.array(ts)
    col = lambda a, k: mi.Float(np.ascontiguousarray(a[:, k], dtype=np.float32))  # noqa: E731
    ray = mi.Ray3f(mi.Point3f(col(o, 0), col(o, 1), col(o, 2)),
                   mi.Vector3f(col(d, 0), col(d, 1), col(d, 2)))
    si = scene.ray_intersect(ray)
    valid = np.array(si.is_valid())
    return valid, np.array(si.t)[valid]


def geometry_check(mi, scene, spec, cams, step):
    """Every object inside the radius-2 ball (so camera depth is in (2, 6) from radius 4),
    and, by casting the nerf_synthetic rays of every view (every `step`-th pixel) into the
    Mitsuba scene, the camera depths actually seen and the fraction of rays that hit."""
    ext = max_extent(spec)
    w = spec["width"]
    zmin, zmax, hits, total = np.inf, -np.inf, 0, 0
    cov = {}
    for split, c2ws in cams.items():
        fr = []
        for c2w in c2ws:
            o, d, fwd = zc.pixel_rays_opengl(c2w, w, w, spec["angle_x"], step)
            valid, t = cast(mi, scene, o, d)
            if t.size:
                z = t * (d[valid] @ fwd)
                zmin, zmax = min(zmin, float(z.min())), max(zmax, float(z.max()))
            hits += int(valid.sum())
            total += valid.size
            fr.append(float(valid.mean()))
        cov[split] = float(np.mean(fr))
    return {"max_extent": ext, "depth_min": zmin, "depth_max": zmax,
            "raycast_coverage": cov}


def noise_floor(mi, scene, params, spec, c2w, seed):
    """Renders one view with two sampler seeds; returns PSNR(a, b) and the noise floor
    PSNR(a, b) + 10 log10 2, on the float images composited over white (sRGB, as the loader
    sees them) and on their 8-bit versions."""
    zc.set_camera(mi, params, c2w)
    a = zc.to_straight_srgb(zc.render_linear(mi, scene, seed))
    b = zc.to_straight_srgb(zc.render_linear(mi, scene, seed + 0x40000000))
    p_float = zc.psnr(zc.over_white(a), zc.over_white(b))
    p_8bit = zc.psnr(zc.over_white(zc.quantize(a) / 255.0), zc.over_white(zc.quantize(b) / 255.0))
    # The same on the object's pixels only (alpha > 0 in either render): the transparent
    # background is noise-free and would flatter scenes of small coverage.
    m = (a[..., 3] > 0) | (b[..., 3] > 0)
    p_obj = zc.psnr(zc.over_white(a)[m], zc.over_white(b)[m])
    return {"view": "train/r_0", "seeds": [seed, seed + 0x40000000],
            "psnr_ab_db": p_float, "noise_floor_db": zc.noise_floor_db(p_float),
            "psnr_ab_8bit_db": p_8bit, "noise_floor_8bit_db": zc.noise_floor_db(p_8bit),
            "object_pixels": int(m.sum()), "noise_floor_object_db": zc.noise_floor_db(p_obj),
            "formula": "noise floor = PSNR(a, b) + 10 log10(2): a and b carry independent "
                       "noise of equal variance, so MSE(a, b) is twice each one's MSE"}


def log_view(log_path, rel, rec):
    """Adds one view's record to render_log.json under an exclusive lock (shards of one
    scene render in parallel processes and share the file)."""
    with open(log_path + ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        with open(log_path) as f:
            log = json.load(f)
        log["views"][rel] = rec
        zc.write_json(log_path, log)
        fcntl.flock(lock, fcntl.LOCK_UN)
    return log


def render_scene(mi, variant, name, spec, root, force=False, refresh_info=False, shard=(0, 1)):
    out = os.path.join(root, name)
    key = spec_hash(spec, variant)
    info_path = os.path.join(out, "zoo_info.json")
    if not force and not refresh_info and os.path.exists(info_path):
        with open(info_path) as f:
            if json.load(f).get("spec_hash") == key:
                print(f"{name}: complete ({info_path}), skipped")
                return
    log_path = os.path.join(out, "render_log.json")
    log = {}
    if os.path.exists(log_path):
        with open(log_path) as f:
            log = json.load(f)
    if force or log.get("spec_hash") != key:
        if shard[1] > 1:
            raise SystemExit(f"{name}: --shard needs a scene already begun with this spec "
                             "(start it without --shard)")
        if os.path.isdir(out):
            shutil.rmtree(out)   # stale (another spec): start over
        log = {"spec_hash": key, "views": {}}
    for split in zc.SPLITS:
        os.makedirs(os.path.join(out, split), exist_ok=True)
    if not os.path.exists(log_path):
        zc.write_json(log_path, log)
    if os.path.exists(info_path):
        os.remove(info_path)

    cams = all_cameras(spec)
    for split, c2ws in cams.items():
        zc.write_json(os.path.join(out, f"transforms_{split}.json"),
                      zc.transforms(spec["angle_x"], split, c2ws))

    scene, params = load(mi, spec, cams["train"][0])
    geo = geometry_check(mi, scene, spec, cams, step=max(1, spec["width"] // 128))
    print(f"{name}: extent {geo['max_extent']:.3f} (< 2), depth seen "
          f"[{geo['depth_min']:.3f}, {geo['depth_max']:.3f}], ray-cast coverage "
          f"{geo['raycast_coverage']['train']:.3f}", flush=True)
    if not (geo["max_extent"] < 2.0 and 2.0 < geo["depth_min"] and geo["depth_max"] < 6.0):
        raise SystemExit(f"{name}: geometry leaves the near/far range: {geo}")

    todo = [(s, k) for s, c2ws in cams.items() for k in range(len(c2ws))]
    n_total, t_start = len(todo), time.time()
    for idx, (split, k) in enumerate(todo):
        png = os.path.join(out, split, f"r_{k}.png")
        rel = f"{split}/r_{k}"
        if idx % shard[1] != shard[0] or (rel in log["views"] and os.path.exists(png)):
            continue
        zc.set_camera(mi, params, cams[split][k])
        t0, c0 = time.time(), time.process_time()
        lin = zc.render_linear(mi, scene, view_seed(spec, split, k))
        dt, dc = time.time() - t0, time.process_time() - c0
        zc.write_png_rgba(png, zc.quantize(zc.to_straight_srgb(lin)))
        log = log_view(log_path, rel, {"seconds": round(dt, 3), "cpu_seconds": round(dc, 3),
                                       "alpha_mean": float(lin[..., 3].mean()),
                                       "seed": view_seed(spec, split, k)})
        if idx % 10 == 0 or idx == n_total - 1:
            el = time.time() - t_start
            print(f"{name}: {idx + 1}/{n_total} {rel} {dt:.1f} s "
                  f"(elapsed {el / 60:.1f} min)", flush=True)

    with open(log_path) as f:
        log = json.load(f)
    missing = [f"{s}/r_{k}" for s, k in todo if f"{s}/r_{k}" not in log["views"]]
    if missing:
        print(f"{name}: shard {shard[0]}/{shard[1]} done; {len(missing)} views left to "
              "other shards (the last one to finish writes zoo_info.json)")
        return
    t0 = time.time()
    nf = noise_floor(mi, scene, params, spec, cams["train"][0], view_seed(spec, "train", 0))
    nf["seconds"] = round(time.time() - t0, 2)
    print(f"{name}: noise floor {nf['noise_floor_db']:.2f} dB "
          f"(PSNR(a, b) = {nf['psnr_ab_db']:.2f} dB; 8-bit {nf['noise_floor_8bit_db']:.2f} dB; "
          f"object pixels only {nf['noise_floor_object_db']:.2f} dB)")

    # Coverage from the written PNGs (8-bit alpha), train views.
    alphas = [zc.read_png_rgba(os.path.join(out, "train", f"r_{k}.png"))[..., 3].mean() / 255.0
              for k in range(zc.SPLITS["train"])]
    secs = sum(v["seconds"] for v in log["views"].values())
    timed = [v["cpu_seconds"] for v in log["views"].values() if "cpu_seconds" in v]
    cpu = sum(timed) * len(log["views"]) / len(timed) if timed else None
    import mitsuba
    info = {
        "name": name,
        "description": spec["description"],
        "renderer": "Mitsuba 3", "mitsuba_version": mitsuba.__version__,
        "drjit_version": __import__("drjit").__version__, "numpy_version": np.__version__,
        "variant": variant, "integrator": f"path, max_depth {MAX_DEPTH}, hide_emitters",
        "sampler": "stratified", "spp": spec["spp"], "pixel_filter": "box",
        "width": spec["width"], "height": spec["width"], "camera_angle_x": spec["angle_x"],
        "focal_px": zc.focal_px(spec["width"], spec["angle_x"]),
        "views": dict(zc.SPLITS),
        "rig": {"radius": zc.RADIUS, "elevation_deg_train_val": [zc.ELEV_MIN_DEG, zc.ELEV_MAX_DEG],
                "test_elevation_deg": zc.TEST_ELEV_DEG, "up": "+z"},
        "pose_seed": spec["seed"],
        "sample_seeds": "seed * 100000 + split_id * 1000 + view (split_id: train 0, val 1, test 2)",
        "render_seconds": round(secs, 1),
        "render_seconds_per_view": round(secs / max(1, len(log["views"])), 3),
        "render_note": "wall-clock seconds of the view renders on a shared 2-core machine, "
                       "under nice 19; cpu_seconds: process CPU time (all threads), "
                       "extrapolated from the views that recorded it",
        "render_cpu_seconds": round(cpu, 1) if cpu is not None else None,
        "render_cpu_views_timed": len(timed),
        "noise": nf,
        "coverage_mean_alpha_train": float(np.mean(alphas)),
        "coverage_range_train": [float(np.min(alphas)), float(np.max(alphas))],
        "geometry": geo,
        "spec_hash": key,
        "spec": spec,
    }
    zc.write_json(info_path, info)
    print(f"{name}: done: {secs / 60:.1f} min of rendering, coverage "
          f"{info['coverage_mean_alpha_train']:.3f}, {info_path}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenes", default="", help="comma-separated subset (default: all)")
    ap.add_argument("--out", default="data/zoo")
    ap.add_argument("--variant", default="auto", help="auto | llvm_ad_rgb | scalar_rgb")
    ap.add_argument("--force", action="store_true", help="re-render even if complete")
    ap.add_argument("--refresh-info", action="store_true",
                    help="recompute the noise floor and zoo_info.json of a rendered scene "
                         "(views already rendered with the same spec are kept)")
    ap.add_argument("--survey", action="store_true",
                    help="only the geometry check and ray-cast coverage of each scene")
    ap.add_argument("--shard", default="0/1", help="K/N: render only views with index "
                    "%% N == K (N processes of one scene in parallel; share render_log.json)")
    ap.add_argument("--spp", type=int, default=0, help="override spp (tests only)")
    ap.add_argument("--timing", default="", help="SPLIT/K: render one view, print seconds "
                    "and its noise floor, write nothing")
    args = ap.parse_args()
    names = [s for s in args.scenes.split(",") if s] or list(SCENES)
    unknown = [n for n in names if n not in SCENES]
    if unknown:
        raise SystemExit(f"unknown zoo scene(s) {unknown}: known are {list(SCENES)}")
    variant = pick_variant(args.variant)
    mi = zc.setup_mitsuba(variant)
    print(f"zoo: Mitsuba {__import__('mitsuba').__version__}, variant {variant}, "
          f"scenes {names}", flush=True)
    for name in names:
        spec = SCENES[name]()
        if args.spp:
            spec["spp"] = args.spp
        if args.survey or args.timing:
            cams = all_cameras(spec)
            scene, params = load(mi, spec, cams["train"][0])
            if args.survey:
                geo = geometry_check(mi, scene, spec, cams, step=max(1, spec["width"] // 64))
                print(name, json.dumps(geo))
            if args.timing:
                split, k = args.timing.split("/")
                c2w = cams[split][int(k)]
                zc.set_camera(mi, params, c2w)
                zc.render_linear(mi, scene, 1)  # compile
                t0 = time.time()
                nf = noise_floor(mi, scene, params, spec, c2w, view_seed(spec, split, int(k)))
                dt = (time.time() - t0) / 2
                print(f"{name} spp {spec['spp']}: {dt:.2f} s/view, 130 views "
                      f"{130 * dt / 60:.1f} min, noise floor {nf['noise_floor_db']:.2f} dB "
                      f"(8-bit {nf['noise_floor_8bit_db']:.2f}, object pixels "
                      f"{nf['noise_floor_object_db']:.2f})", flush=True)
            continue
        shard = tuple(int(x) for x in args.shard.split("/"))
        render_scene(mi, variant, name, spec, args.out, args.force, args.refresh_info, shard)


if __name__ == "__main__":
    main()
