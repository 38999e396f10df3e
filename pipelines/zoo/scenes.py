"""The zoo's scenes, as plain-Python tables (one function per scene), and the builder that
turns a table into a Mitsuba 3 scene dict.

Every table is JSON-serialisable: its hash decides whether a rendered scene is stale.
Units are world units; the camera sphere has radius 4, so one full-resolution pixel at
the origin (depth 4) is 4 / f world units:
    256 px: f = 355.6, pixel = 0.0112     400 px: f = 555.6, pixel = 0.0072
    800 px: f = 1111.1, pixel = 0.0036
All colours are linear reflectances. Every object must lie strictly inside the radius-2
ball around the origin (so camera depth stays in (2, 6)); geometry_check enforces it.

Shapes (Mitsuba built-ins):
    sphere  center, radius
    box     center, half (3 half-sizes), rot_z (degrees): Mitsuba's cube, UV [0,1]^2 per face
    rod     p0, p1, radius: Mitsuba's (open) cylinder, for thin rods
    column  base (bottom centre), radius, height (along +z): cylinder with two disk caps
Materials:
    diffuse  rgb | checker {c0, c1, scale [su, sv]} | tiles {n, seed, lo, hi}
             (checker: Mitsuba's checkerboard texture, one period per 1/s in u and v;
             scale [s, 0] gives stripes along u. tiles: an n x n bitmap of random colours
             drawn from numpy's PCG64 with that seed, nearest filtering, one bitmap per face)
    plastic  rgb (or checker), alpha: roughplastic (GGX)
    conductor material (Mitsuba's table: Au, Cu, Al, ...), alpha: roughconductor (GGX)
"""

import math

import numpy as np

from zoo_common import LEGO_ANGLE_X

# Shared lighting: a constant environment (no black regions: shadows still see the sky)
# plus a directional "sun" for shading and a little shadowing.
SKY = 0.55
SUN = {"to_light": [0.45, -0.35, 0.82], "irradiance": 2.2}


def zoo_rods():
    """Thin structures: a wire cage and a fan of rods about one pixel wide at full
    resolution (1/8 px at 1/8), on a small block; coverage about 10 %."""
    r_thin = 0.0056      # diameter 0.0112 = 1.0 px at depth 4 (256 px)
    r_thinner = 0.0035   # 0.6 px
    r_post = 0.02        # 3.6 px at full resolution, 0.45 px at 1/8
    shapes = [{"shape": "box", "center": [0, 0, -0.55], "half": [0.4, 0.4, 0.07],
               "rot_z": 15, "mat": "block"}]
    # The cage: the 12 edges of the box [-0.75, 0.75]^2 x [-0.48, 0.95].
    lo, hi = [-0.75, -0.75, -0.48], [0.75, 0.75, 0.95]
    corners = [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    for a in range(8):
        for b in range(a + 1, 8):
            if sum(corners[a][k] != corners[b][k] for k in range(3)) == 1:
                shapes.append({"shape": "rod", "p0": corners[a], "p1": corners[b],
                               "radius": r_thin, "mat": "wire"})
    # The fan: rods from the block's top to a tilted ring, alternating copper and white.
    for k in range(10):
        phi = 2 * math.pi * k / 10
        tip = [0.55 * math.cos(phi), 0.55 * math.sin(phi), 0.55 + 0.25 * math.sin(2 * phi)]
        shapes.append({"shape": "rod", "p0": [0, 0, -0.48], "p1": tip,
                       "radius": r_thin if k % 2 == 0 else r_thinner,
                       "mat": "copper" if k % 2 == 0 else "wire"})
    # Two thicker posts, for a gradation of widths.
    shapes.append({"shape": "rod", "p0": [0.2, -0.2, -0.48], "p1": [0.2, -0.2, 0.3],
                   "radius": r_post, "mat": "post"})
    shapes.append({"shape": "rod", "p0": [-0.2, 0.2, -0.48], "p1": [-0.2, 0.2, 0.1],
                   "radius": r_post, "mat": "post"})
    return {
        "description": "thin structures: rods of 0.6-1 px width at full resolution "
                       "(1/8-1/13 px at 1/8), 3.6 px posts, small coverage",
        "width": 256, "angle_x": LEGO_ANGLE_X, "spp": 100, "seed": 11,
        "sky": SKY, "sun": SUN,
        "materials": {
            "block": {"type": "diffuse", "rgb": [0.55, 0.45, 0.35]},
            "wire": {"type": "diffuse", "rgb": [0.80, 0.80, 0.78]},
            "copper": {"type": "conductor", "material": "Cu", "alpha": 0.3},
            "post": {"type": "diffuse", "rgb": [0.15, 0.30, 0.65]},
        },
        "shapes": shapes,
    }


def zoo_checker():
    """Fine textures: checkerboards and stripes with periods of 3-4 px at full
    resolution (below 1 px at 1/4 and 1/8: they alias), random tiles of 3.5 px."""
    return {
        "description": "fine textures: checker 4 px, stripes 3 px, random tiles 3.5 px at "
                       "full resolution (sub-pixel at 1/4 and 1/8), high contrast",
        "width": 256, "angle_x": LEGO_ANGLE_X, "spp": 144, "seed": 12,
        "sky": SKY, "sun": SUN,
        "materials": {
            # 1.9 units across the top, 48 cells: 0.040 = 3.5 px per cell.
            "tiles": {"type": "diffuse", "tiles": {"n": 48, "seed": 3, "lo": 0.1, "hi": 0.8}},
            # Face 0.76 wide, 17 periods: 0.045 = 4 px per period (2 px per square).
            "checker": {"type": "diffuse",
                        "checker": {"c0": [0.85, 0.85, 0.82], "c1": [0.06, 0.06, 0.08],
                                    "scale": [17, 17]}},
            # 84 stripes round a sphere of radius 0.45: 0.034 = 3 px at the equator,
            # converging to nothing at the poles.
            "meridians": {"type": "diffuse",
                          "checker": {"c0": [0.75, 0.55, 0.15], "c1": [0.10, 0.15, 0.45],
                                      "scale": [84, 0]}},
            # Horizontal bands on a 0.8-high column: 16 periods, 0.05 = 4.4 px.
            "bands": {"type": "diffuse",
                      "checker": {"c0": [0.80, 0.20, 0.15], "c1": [0.85, 0.85, 0.80],
                                  "scale": [0, 16]}},
        },
        "shapes": [
            {"shape": "box", "center": [0, 0, -0.6], "half": [0.95, 0.95, 0.08],
             "rot_z": 0, "mat": "tiles"},
            {"shape": "box", "center": [-0.32, 0.25, -0.14], "half": [0.38, 0.38, 0.38],
             "rot_z": 30, "mat": "checker"},
            {"shape": "sphere", "center": [0.42, -0.32, -0.07], "radius": 0.45,
             "mat": "meridians"},
            {"shape": "column", "base": [0.45, 0.55, -0.52], "radius": 0.14, "height": 0.8,
             "mat": "bands"},
        ],
    }


def zoo_gloss():
    """Glossy materials: rough gold, copper and aluminium spheres, rough plastic sphere
    and block, with a sun and a point light for highlights."""
    return {
        "description": "glossy: rough conductors (Au a=0.12, Cu a=0.25, Al a=0.4) and rough "
                       "plastic (a=0.1, 0.2); view-dependent highlights and inter-reflections",
        "width": 256, "angle_x": LEGO_ANGLE_X, "spp": 400, "seed": 13,
        "sky": 0.5, "sun": SUN,
        "point": {"position": [-1.8, 1.2, 2.6], "intensity": 6.0},
        "materials": {
            "floor": {"type": "diffuse",
                      "checker": {"c0": [0.55, 0.55, 0.55], "c1": [0.40, 0.40, 0.42],
                                  "scale": [3, 3]}},
            "gold": {"type": "conductor", "material": "Au", "alpha": 0.12},
            "copper": {"type": "conductor", "material": "Cu", "alpha": 0.25},
            "alu": {"type": "conductor", "material": "Al", "alpha": 0.4},
            "blue": {"type": "plastic", "rgb": [0.10, 0.25, 0.60], "alpha": 0.1},
            "red": {"type": "plastic", "rgb": [0.60, 0.10, 0.08], "alpha": 0.2},
        },
        "shapes": [
            {"shape": "box", "center": [0, 0, -0.55], "half": [0.9, 0.9, 0.06],
             "rot_z": 0, "mat": "floor"},
            {"shape": "sphere", "center": [-0.45, -0.42, -0.19], "radius": 0.3, "mat": "gold"},
            {"shape": "sphere", "center": [0.42, -0.42, -0.19], "radius": 0.3, "mat": "copper"},
            {"shape": "sphere", "center": [-0.05, 0.48, -0.19], "radius": 0.3, "mat": "alu"},
            {"shape": "sphere", "center": [0.0, 0.0, 0.45], "radius": 0.36, "mat": "blue"},
            {"shape": "box", "center": [0.58, 0.45, -0.29], "half": [0.2, 0.2, 0.2],
             "rot_z": 20, "mat": "red"},
        ],
    }


def zoo_offcentre():
    """An off-centre object: a small group about 0.75 from the origin (the point every
    camera looks at), so it wanders across the image and is small (coverage ~5 %)."""
    c = [0.58, -0.45, 0.12]

    def at(dx, dy, dz):
        return [c[0] + dx, c[1] + dy, c[2] + dz]

    return {
        "description": "off-centre object: a group 0.75 from the look-at point, small "
                       "coverage; 4-px bands, a 1-px rod, rough plastic",
        "width": 400, "angle_x": LEGO_ANGLE_X, "spp": 64, "seed": 14,
        "sky": SKY, "sun": SUN,
        "materials": {
            # 0.7-high column, 24 periods: 0.029 = 4 px at depth 4 (400 px).
            "bands": {"type": "diffuse",
                      "checker": {"c0": [0.85, 0.75, 0.30], "c1": [0.20, 0.35, 0.20],
                                  "scale": [0, 24]}},
            "green": {"type": "plastic", "rgb": [0.15, 0.55, 0.25], "alpha": 0.15},
            "rod": {"type": "diffuse", "rgb": [0.8, 0.8, 0.8]},
            "base": {"type": "diffuse", "rgb": [0.45, 0.40, 0.38]},
        },
        "shapes": [
            {"shape": "box", "center": at(0, 0, -0.42), "half": [0.36, 0.36, 0.05],
             "rot_z": 10, "mat": "base"},
            {"shape": "column", "base": at(-0.05, 0.05, -0.37), "radius": 0.2, "height": 0.7,
             "mat": "bands"},
            {"shape": "sphere", "center": at(0.2, -0.18, -0.22), "radius": 0.15, "mat": "green"},
            {"shape": "rod", "p0": at(-0.25, -0.22, -0.37), "p1": at(-0.25, -0.22, 0.5),
             "radius": 0.0036, "mat": "rod"},
        ],
    }


def zoo_big():
    """Lego's camera at 800x800 and a large coverage (~55 %): a big rough-plastic
    checkered sphere on a striped slab, tiled and metal blocks, a gold ball, thin rods."""
    rods = []
    for k in range(6):
        phi = 2 * math.pi * (k + 0.25) / 6
        x, y = 0.95 * math.cos(phi), 0.95 * math.sin(phi)
        rods.append({"shape": "rod", "p0": [x, y, -0.54], "p1": [x, y, 0.75 + 0.1 * (k % 3)],
                     "radius": 0.0018, "mat": "rod"})
    return {
        "description": "lego's camera at 800 px, large coverage: 4-px stripes, 2.6-px tiles, "
                       "1-px rods, rough plastic and conductors",
        "width": 800, "angle_x": LEGO_ANGLE_X, "spp": 100, "seed": 15,
        "sky": SKY, "sun": SUN,
        "materials": {
            # 2.3 across, 160 periods: 0.0144 = 4 px at depth 4 (800 px).
            "stripes": {"type": "diffuse",
                        "checker": {"c0": [0.70, 0.68, 0.62], "c1": [0.30, 0.32, 0.40],
                                    "scale": [160, 0]}},
            "ball": {"type": "plastic", "alpha": 0.2,
                     "checker": {"c0": [0.75, 0.35, 0.10], "c1": [0.90, 0.85, 0.70],
                                 "scale": [48, 24]}},
            # 0.6 across, 64 cells: 0.0094 = 2.6 px per cell.
            "tiles": {"type": "diffuse", "tiles": {"n": 64, "seed": 5, "lo": 0.1, "hi": 0.85}},
            "alu": {"type": "conductor", "material": "Al", "alpha": 0.3},
            "gold": {"type": "conductor", "material": "Au", "alpha": 0.15},
            "rod": {"type": "diffuse", "rgb": [0.85, 0.85, 0.85]},
        },
        "shapes": [
            {"shape": "box", "center": [0, 0, -0.62], "half": [1.15, 1.15, 0.08],
             "rot_z": 0, "mat": "stripes"},
            {"shape": "sphere", "center": [0.0, 0.0, 0.25], "radius": 0.82, "mat": "ball"},
            {"shape": "box", "center": [0.72, -0.62, -0.24], "half": [0.3, 0.3, 0.3],
             "rot_z": 25, "mat": "tiles"},
            {"shape": "box", "center": [-0.68, 0.66, -0.29], "half": [0.25, 0.25, 0.25],
             "rot_z": -15, "mat": "alu"},
            {"shape": "sphere", "center": [-0.72, -0.6, -0.34], "radius": 0.2, "mat": "gold"},
        ] + rods,
    }


SCENES = {f.__name__: f for f in [zoo_rods, zoo_checker, zoo_gloss, zoo_offcentre, zoo_big]}


# ---------------------------------------------------------------------------------------
# Geometry: the farthest point of each shape from the origin (exact for convex shapes: the
# maximum of |p| over a convex set is reached at an extreme point).

def _box_corners(s):
    c, h, t = np.array(s["center"]), np.array(s["half"]), math.radians(s.get("rot_z", 0))
    rz = np.array([[math.cos(t), -math.sin(t), 0], [math.sin(t), math.cos(t), 0], [0, 0, 1]])
    return np.array([c + rz @ (h * np.array([a, b, d]))
                     for a in (-1, 1) for b in (-1, 1) for d in (-1, 1)])


def _cylinder_rims(p0, p1, r, n=720):
    p0, p1 = np.array(p0, float), np.array(p1, float)
    axis = (p1 - p0) / np.linalg.norm(p1 - p0)
    u = np.cross(axis, [1.0, 0, 0] if abs(axis[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    ang = np.linspace(0, 2 * math.pi, n, endpoint=False)
    ring = r * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v)
    return np.concatenate([p0 + ring, p1 + ring])


def max_extent(spec):
    """The largest distance from the origin of any point of the scene's shapes."""
    far = 0.0
    for s in spec["shapes"]:
        if s["shape"] == "sphere":
            d = np.linalg.norm(s["center"]) + s["radius"]
        elif s["shape"] == "box":
            d = np.linalg.norm(_box_corners(s), axis=1).max()
        elif s["shape"] == "rod":
            d = np.linalg.norm(_cylinder_rims(s["p0"], s["p1"], s["radius"]), axis=1).max()
        elif s["shape"] == "column":
            b = np.array(s["base"], float)
            d = np.linalg.norm(_cylinder_rims(b, b + [0, 0, s["height"]], s["radius"]),
                               axis=1).max()
        else:
            raise ValueError(f"unknown shape {s['shape']}")
        far = max(far, float(d))
    return far


# ---------------------------------------------------------------------------------------
# Builder: table -> Mitsuba scene dict

def _rgb(v):
    return {"type": "rgb", "value": list(map(float, v))}


def _tiles_bitmap(mi, t):
    rng = np.random.default_rng(t["seed"])
    img = rng.uniform(t["lo"], t["hi"], size=(t["n"], t["n"], 3)).astype(np.float32)
    return {"type": "bitmap", "bitmap": mi.Bitmap(img), "raw": True,
            "filter_type": "nearest", "wrap_mode": "repeat"}


def _checker(mi, c):
    return {"type": "checkerboard", "color0": _rgb(c["c0"]), "color1": _rgb(c["c1"]),
            "to_uv": mi.ScalarTransform3f().scale([float(c["scale"][0]),
                                                   float(c["scale"][1])])}


def _albedo(mi, m):
    if "rgb" in m:
        return _rgb(m["rgb"])
    if "checker" in m:
        return _checker(mi, m["checker"])
    if "tiles" in m:
        return _tiles_bitmap(mi, m["tiles"])
    raise ValueError(f"material {m} has no albedo")


def _bsdf(mi, m):
    if m["type"] == "diffuse":
        b = {"type": "diffuse", "reflectance": _albedo(mi, m)}
    elif m["type"] == "plastic":
        b = {"type": "roughplastic", "distribution": "ggx", "alpha": m["alpha"],
             "diffuse_reflectance": _albedo(mi, m)}
    elif m["type"] == "conductor":
        b = {"type": "roughconductor", "distribution": "ggx", "alpha": m["alpha"],
             "material": m["material"]}
    else:
        raise ValueError(f"unknown material type {m['type']}")
    return {"type": "twosided", "bsdf": b}


def build_scene_dict(mi, spec, sensor, max_depth=4):
    T = mi.ScalarTransform4f
    d = {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": max_depth, "hide_emitters": True},
        "sensor": sensor,
        "sky": {"type": "constant", "radiance": _rgb([spec["sky"]] * 3)},
    }
    if spec.get("sun"):
        to_light = np.array(spec["sun"]["to_light"], float)
        to_light /= np.linalg.norm(to_light)
        d["sun"] = {"type": "directional", "direction": (-to_light).tolist(),
                    "irradiance": _rgb([spec["sun"]["irradiance"]] * 3)}
    if spec.get("point"):
        d["point"] = {"type": "point", "position": spec["point"]["position"],
                      "intensity": _rgb([spec["point"]["intensity"]] * 3)}
    mats = {k: _bsdf(mi, m) for k, m in spec["materials"].items()}
    for i, s in enumerate(spec["shapes"]):
        bsdf = mats[s["mat"]]
        key = f"shape_{i:03d}"
        if s["shape"] == "sphere":
            d[key] = {"type": "sphere", "center": s["center"], "radius": s["radius"],
                      "bsdf": bsdf}
        elif s["shape"] == "box":
            d[key] = {"type": "cube", "bsdf": bsdf,
                      "to_world": T().translate(s["center"]).rotate([0, 0, 1], s.get("rot_z", 0))
                      .scale(s["half"])}
        elif s["shape"] == "rod":
            d[key] = {"type": "cylinder", "p0": s["p0"], "p1": s["p1"],
                      "radius": s["radius"], "bsdf": bsdf}
        elif s["shape"] == "column":
            b, r, h = s["base"], s["radius"], s["height"]
            top = [b[0], b[1], b[2] + h]
            d[key] = {"type": "cylinder", "p0": b, "p1": top, "radius": r, "bsdf": bsdf}
            d[key + "_top"] = {"type": "disk", "bsdf": bsdf,
                               "to_world": T().translate(top).scale([r, r, 1])}
            d[key + "_bottom"] = {"type": "disk", "bsdf": bsdf,
                                  "to_world": T().translate(b).rotate([1, 0, 0], 180)
                                  .scale([r, r, 1])}
        else:
            raise ValueError(f"unknown shape {s['shape']}")
    return d
