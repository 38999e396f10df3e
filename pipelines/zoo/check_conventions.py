#!/usr/bin/env python3
"""Proves that the zoo's Mitsuba cameras follow the nerf_synthetic convention.

1. Projection. With the zoo's own camera code (zoo_common.sensor_dict, the same film, box
   filter and straight-alpha output as make_zoo.py), renders small spheres placed at known,
   off-centre 3-D points, one sphere a render, and compares the alpha-weighted centroid of
   each sphere's pixels (sum a_ij (i + 0.5) / sum a_ij, likewise for rows) with
     (a) the projection of the sphere's centre through the transform_matrix read back from
         the transforms JSON written for it: u = cx + f x_c / (-z_c),
         v = cy - f y_c / (-z_c), cx = W/2, cy = H/2, f = 0.5 W / tan(0.5 camera_angle_x);
     (b) the same centroid predicted exactly from that convention: the sphere's coverage of
         every pixel, by intersecting 16 x 16 rays a pixel (built with the OpenGL
         convention) with the sphere analytically. (a) differs from (b) by the small
         outward shift of a sphere's perspective silhouette; (b) is the sharp test.
   At three image sizes (64 x 64, 256 x 256 and a non-square 160 x 96 with another field
   of view), asserting |(a)| <= 0.25 px and |(b)| <= 0.1 px, that a sphere right of / above
   the optical axis lands right of / above the image centre, and that the two spheres near
   the left and right image edges are as far apart as the field of view says (FOV check).
2. Our loader. Renders a small dataset of spheres in the zoo's layout (data/zoo/_check),
   runs our `prep` on it, and checks, for every image, pyramid level and sphere, that the
   prep ray of the pixel holding the sphere's projected centre passes within the sphere's
   radius of its centre, that its direction is the convention's to 1e-5, and that its
   colour is the sphere's (not the white background).
Exits non-zero on any failure. Prints every error.
"""

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import zoo_common as zc  # noqa: E402

SUB = 16  # sub-samples a pixel side for the exact prediction
TOL_PROJ, TOL_EXACT = 0.25, 0.1


def ray_hits_sphere(o, d, c, r):
    """Unit directions d (N, 3) from o (3,): does the ray meet the sphere?"""
    oc = np.asarray(c) - np.asarray(o)
    b = d @ oc
    return (b > 0) & (np.dot(oc, oc) - b * b <= r * r)


def predicted_alpha(c2w, w, h, angle_x, c, r, box):
    """Coverage of each pixel in box = (i0, i1, j0, j1) by the sphere under the
    nerf_synthetic convention, from SUB x SUB rays a pixel."""
    f = zc.focal_px(w, angle_x)
    i0, i1, j0, j1 = box
    s = (np.arange(SUB) + 0.5) / SUB
    uu = (np.arange(i0, i1)[:, None] + s[None, :]).ravel()
    vv = (np.arange(j0, j1)[:, None] + s[None, :]).ravel()
    U, V = np.meshgrid(uu, vv)
    dc = np.stack([(U - 0.5 * w) / f, -(V - 0.5 * h) / f, -np.ones_like(U)], -1).reshape(-1, 3)
    d = dc @ np.asarray(c2w)[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hit = ray_hits_sphere(np.asarray(c2w)[:3, 3], d, c, r).reshape(len(vv), len(uu))
    hit = hit.reshape(j1 - j0, SUB, i1 - i0, SUB).mean(axis=(1, 3))
    a = np.zeros((h, w))
    a[j0:j1, i0:i1] = hit
    return a


def centroid(a):
    h, w = a.shape
    jj, ii = np.mgrid[0:h, 0:w] + 0.5
    return float((a * ii).sum() / a.sum()), float((a * jj).sum() / a.sum())


def check_projection(mi, tmp):
    print("== 1. projection: rendered sphere centroids vs the nerf_synthetic projection")
    cases = [  # (W, H, camera_angle_x, azimuth, elevation)
        (64, 64, zc.LEGO_ANGLE_X, 0.7, 0.35),
        (256, 256, zc.LEGO_ANGLE_X, 2.3, 1.05),
        (160, 96, 0.9, -1.2, 0.2),
    ]
    # Targets as fractions of (W, H), and the camera depth of each sphere. The last two sit
    # near the left and right edges at the centre row (the FOV check).
    targets = [(0.5, 0.5, 4.0), (0.71, 0.27, 3.4), (0.23, 0.81, 4.6), (0.83, 0.66, 3.9),
               (0.31, 0.19, 4.3), (0.08, 0.5, 4.1), (0.92, 0.5, 3.7)]
    worst_a = worst_b = 0.0
    ok = True
    for (w, h, ax, az, el) in cases:
        c2w0 = zc.look_at_c2w(zc.orbit_eye(az, el))
        path = os.path.join(tmp, f"transforms_{w}x{h}.json")
        zc.write_json(path, zc.transforms(ax, "check", [c2w0]))
        with open(path) as fh:
            tj = json.load(fh)
        c2w = np.array(tj["frames"][0]["transform_matrix"])
        angle = tj["camera_angle_x"]
        f = zc.focal_px(w, angle)
        r_px = max(3.0, 0.03 * w)
        meas = []
        print(f"-- {w}x{h}, camera_angle_x {angle:.4f}, f {f:.3f} px, sphere radius {r_px:.1f} px")
        print("   target(u,v)      measured(u,v)       err vs projection   err vs exact")
        for (fu, fv, z) in targets:
            u0, v0 = fu * w, fv * h
            p_cam = np.array([(u0 - 0.5 * w) * z / f, -(v0 - 0.5 * h) * z / f, -z, 1.0])
            centre = (c2w @ p_cam)[:3]
            r = r_px * z / f
            u, v, depth = zc.project_opengl(c2w, centre, w, h, angle)
            scene = mi.load_dict({
                "type": "scene", "integrator": {"type": "path", "hide_emitters": True},
                "sensor": zc.sensor_dict(mi, w, h, angle, c2w, 64),
                "sky": {"type": "constant"},
                "ball": {"type": "sphere", "center": centre.tolist(), "radius": float(r)}})
            a = zc.to_straight_srgb(zc.render_linear(mi, scene, 7))[..., 3]
            mu, mv = centroid(a)
            box = (max(0, int(u - r_px - 3)), min(w, int(u + r_px + 4)),
                   max(0, int(v - r_px - 3)), min(h, int(v + r_px + 4)))
            pu, pv = centroid(predicted_alpha(c2w, w, h, angle, centre, r, box))
            ea, eb = (mu - u, mv - v), (mu - pu, mv - pv)
            worst_a = max(worst_a, abs(ea[0]), abs(ea[1]))
            worst_b = max(worst_b, abs(eb[0]), abs(eb[1]))
            bad = max(map(abs, ea)) > TOL_PROJ or max(map(abs, eb)) > TOL_EXACT
            # Axis signs: camera-space x > 0 must land right of cx, y > 0 above cy.
            xc, yc = p_cam[0], p_cam[1]
            if abs(xc) > 1e-9 and np.sign(mu - 0.5 * w) != np.sign(xc):
                bad = True
                print("   x sign wrong")
            if abs(yc) > 1e-9 and np.sign(0.5 * h - mv) != np.sign(yc):
                bad = True
                print("   y sign wrong")
            ok &= not bad
            meas.append((mu, mv))
            print(f"   ({u:7.2f},{v:7.2f})  ({mu:8.3f},{mv:8.3f})  "
                  f"({ea[0]:+.3f},{ea[1]:+.3f})    ({eb[0]:+.3f},{eb[1]:+.3f})"
                  f"{'  FAIL' if bad else ''}")
        # FOV: the edge pair's measured separation against the projected one.
        (lu, lv), (ru, rv) = meas[-2], meas[-1]
        pred = (targets[-1][0] - targets[-2][0]) * w
        ratio = (ru - lu) / pred
        print(f"   FOV: edge spheres {ru - lu:.3f} px apart, projection says {pred:.3f} "
              f"(ratio {ratio:.5f}; a 1 % FOV error would move it by about 1 %)")
        if abs(ratio - 1) > 0.25 / pred:
            ok = False
            print("   FOV FAIL")
    print(f"worst |error| vs projection {worst_a:.3f} px (tolerance {TOL_PROJ}), "
          f"vs exact silhouette centroid {worst_b:.3f} px (tolerance {TOL_EXACT})")
    return ok, {"worst_vs_projection_px": worst_a, "worst_vs_exact_px": worst_b}


CHECK_SPHERES = [((0.6, -0.3, 0.2), 0.25, (0.6, 0.1, 0.05)),
                 ((-0.5, 0.55, -0.1), 0.25, (0.05, 0.5, 0.1)),
                 ((0.1, 0.2, 0.65), 0.25, (0.1, 0.1, 0.6)),
                 ((-0.3, -0.6, -0.4), 0.25, (0.5, 0.5, 0.05))]
CHECK_W = 128
CHECK_SPLITS = {"train": 4, "val": 2, "test": 2}


def write_check_dataset(mi, out):
    """A 128 x 128 nerf_synthetic dataset of four coloured spheres, written by the zoo's
    own rendering and writing code."""
    os.makedirs(out, exist_ok=True)
    scene_d = {"type": "scene", "integrator": {"type": "path", "hide_emitters": True,
                                               "max_depth": 2},
               "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}}}
    for n, (c, r, col) in enumerate(CHECK_SPHERES):
        scene_d[f"s{n}"] = {"type": "sphere", "center": list(c), "radius": r,
                            "bsdf": {"type": "diffuse",
                                     "reflectance": {"type": "rgb", "value": list(col)}}}
    c2w0 = zc.rig("train", 1, 99)[0]
    scene_d["sensor"] = zc.sensor_dict(mi, CHECK_W, CHECK_W, zc.LEGO_ANGLE_X, c2w0, 16)
    scene = mi.load_dict(scene_d)
    params = mi.traverse(scene)
    cams = {}
    for split, n in CHECK_SPLITS.items():
        cams[split] = zc.rig(split, n, 99) if split != "test" else zc.rig("test", 20, 99)[:n]
        os.makedirs(os.path.join(out, split), exist_ok=True)
        zc.write_json(os.path.join(out, f"transforms_{split}.json"),
                      zc.transforms(zc.LEGO_ANGLE_X, split, cams[split]))
        for k, c2w in enumerate(cams[split]):
            zc.set_camera(mi, params, c2w)
            lin = zc.render_linear(mi, scene, 1000 + k)
            zc.write_png_rgba(os.path.join(out, split, f"r_{k}.png"),
                              zc.quantize(zc.to_straight_srgb(lin)))
    return cams


def check_prep(mi, prep_bin, data_root, work_root):
    print("== 2. our prep on a zoo-format dataset: rays through the projected sphere centres")
    data = os.path.join(data_root, "_check")
    cams = write_check_dataset(mi, data)
    toml = os.path.join(work_root, "zoo_check.toml")
    os.makedirs(work_root, exist_ok=True)
    with open(toml, "w") as fh:
        fh.write('name = "zoo_check"\nkind = "blender"\n'
                 f'data = "{data}"\nbackground = "white"\nnear = 2.0\nfar = 6.0\n')
    out = os.path.join(work_root, "prep")
    cmd = [prep_bin, "--data", data, "--out", out, "--scene", toml, "--no-progress"]
    print("   " + " ".join(cmd))
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        print(r.stdout + r.stderr)
        return False, {}
    ok, worst_dist, worst_dir, n_checked = True, 0.0, 0.0, 0
    f0 = zc.focal_px(CHECK_W, zc.LEGO_ANGLE_X)
    for split in CHECK_SPLITS:
        d = os.path.join(out, split)
        A = {k: np.load(os.path.join(d, f"{k}.npy")) for k in
             ["origins", "directions", "pixel_x", "pixel_y", "level", "image", "rgb"]}
        for i, c2w in enumerate(cams[split]):
            for lvl in range(4):
                wl, fl = CHECK_W >> lvl, f0 / 2 ** lvl
                sel = np.nonzero((A["image"] == i) & (A["level"] == lvl))[0]
                assert sel.size == wl * wl, (split, i, lvl, sel.size)
                for (c, rad, col) in CHECK_SPHERES:
                    u, v, _ = zc.project_opengl(c2w, c, wl, wl, zc.LEGO_ANGLE_X)
                    px, py = int(math.floor(u)), int(math.floor(v))
                    if not (0 <= px < wl and 0 <= py < wl):
                        continue
                    hit = sel[(A["pixel_x"][sel] == px) & (A["pixel_y"][sel] == py)]
                    assert hit.size == 1
                    n = hit[0]
                    o, dv = A["origins"][n].astype(np.float64), A["directions"][n].astype(np.float64)
                    # The convention's direction for that pixel centre.
                    dc = np.array([(px + 0.5 - wl / 2) / fl, -(py + 0.5 - wl / 2) / fl, -1.0])
                    dexp = np.asarray(c2w)[:3, :3] @ dc
                    derr = float(np.abs(dv - dexp).max())
                    oc = np.asarray(c) - o
                    dist = float(np.linalg.norm(np.cross(oc, dv)) / np.linalg.norm(dv))
                    rgb = A["rgb"][n]
                    white = bool(np.all(rgb > 0.97))
                    worst_dist, worst_dir = max(worst_dist, dist / rad), max(worst_dir, derr)
                    n_checked += 1
                    bad = dist >= rad or derr > 1e-5 or white
                    ok &= not bad
                    if bad or (i == 0 and lvl in (0, 3)):
                        print(f"   {split} r_{i} level {lvl}: pixel ({px},{py}), ray passes "
                              f"{dist:.4f} from the centre (radius {rad}), |d - d_conv| "
                              f"{derr:.1e}, rgb {np.round(rgb, 3).tolist()}"
                              f"{'  FAIL' if bad else ''}")
    print(f"   {n_checked} (image, level, sphere) rays checked; worst distance / radius "
          f"{worst_dist:.3f}, worst direction error {worst_dir:.1e}")
    return ok, {"rays_checked": n_checked, "worst_distance_over_radius": worst_dist,
                "worst_direction_error": worst_dir}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--variant", default="auto")
    ap.add_argument("--prep", default="target/release/prep",
                    help="our prep binary ('' or missing: part 2 is skipped, with a note)")
    ap.add_argument("--data", default="data/zoo", help="part 2 writes DATA/_check")
    ap.add_argument("--work", default="work/zoo_check", help="part 2's prep output")
    ap.add_argument("--report", default="", help="write the numbers as JSON here")
    args = ap.parse_args()
    from make_zoo import pick_variant
    variant = pick_variant(args.variant)
    mi = zc.setup_mitsuba(variant)
    print(f"check_conventions: Mitsuba {__import__('mitsuba').__version__}, {variant}")
    with tempfile.TemporaryDirectory() as tmp:
        ok1, rep1 = check_projection(mi, tmp)
    rep = {"variant": variant, "projection": rep1, "projection_ok": ok1}
    ok2 = True
    if args.prep and os.path.exists(args.prep):
        ok2, rep2 = check_prep(mi, args.prep, args.data, args.work)
        rep.update({"prep": rep2, "prep_ok": ok2})
    else:
        print(f"== 2. SKIPPED: no prep binary at '{args.prep}' (build it with `make build`, "
              "or pass ZOO_PREP=path/to/prep)")
        rep["prep"] = "skipped"
    if args.report:
        zc.write_json(args.report, rep)
    if not (ok1 and ok2):
        print("check_conventions: FAILED")
        sys.exit(1)
    print("check_conventions: all checks passed")


if __name__ == "__main__":
    main()
