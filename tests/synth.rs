//! Tests of the `synth` stage against independent truth: analytic ray intersections and
//! projections (computed here in f64, not with the renderer's code), analytic silhouette
//! areas, stratified-sampling bounds, and the shading formulas of the declared effects.

use glam::{DVec3, Mat4, Vec3};
use msnerf::data::camera::{focal_from_fov_x, look_at, Camera};
use msnerf::io::image::{read_png, srgb_to_linear};
use msnerf::synth::{
    render_dataset, view_key, Rgba8Image, Split, SynthOptions, SynthScene, Transforms,
};
use std::path::Path;

// ---------------------------------------------------------------- helpers

/// nerf_synthetic's horizontal field of view (radians), as f32.
const FOV_X: f32 = 0.691_111_2;

mod common;
use common::temp_dir;

/// A scene config file around a `[synth]` body (depth range wide enough for any test).
fn scene_text(synth: &str) -> String {
    format!(
        "name = \"test\"\nkind = \"synthetic\"\nbackground = \"white\"\nnear = 0.5\nfar = 30.0\n\n\
         [synth]\n{synth}\n"
    )
}

/// Writes the scene config into `dir` and loads it as `synth` would.
fn load(dir: &Path, synth: &str, opts: &SynthOptions) -> anyhow::Result<SynthScene> {
    let path = dir.join("scene.toml");
    std::fs::write(&path, scene_text(synth)).unwrap();
    SynthScene::load(path.to_str().unwrap(), opts)
}

/// The `[synth]` keys every test scene shares: size, views, camera; `rest` adds effects,
/// light, materials and primitives.
fn synth_body(width: u32, rest: &str) -> String {
    format!(
        r#"width = {width}
height = {width}
n_train = 6
n_val = 2
n_test = 3
seed = 7
spp = 16
{rest}

[synth.camera]
radius = 4.0
camera_angle_x = 0.6911112070083618
elevation_deg = [10.0, 80.0]
test_elevation_deg = 35.0
"#
    )
}

/// A light table and one uniform material per (name, sRGB colour).
fn unlit_materials(mats: &[(&str, [f32; 3])]) -> String {
    let mut s =
        String::from("effects = [\"ambient\"]\n\n[synth.light]\nambient = [1.0, 1.0, 1.0]\n");
    for (name, c) in mats {
        s += &format!(
            "\n[synth.materials.{name}]\ncolour = [{}, {}, {}]\n",
            c[0], c[1], c[2]
        );
    }
    s
}

fn sphere(centre: [f64; 3], radius: f64, material: &str) -> String {
    format!(
        "\n[[synth.primitives]]\nshape = \"sphere\"\ncentre = [{}, {}, {}]\nradius = {radius}\n\
         material = \"{material}\"\n",
        centre[0], centre[1], centre[2]
    )
}

fn cuboid(min: [f64; 3], max: [f64; 3], material: &str) -> String {
    format!(
        "\n[[synth.primitives]]\nshape = \"box\"\nmin = [{}, {}, {}]\nmax = [{}, {}, {}]\n\
         material = \"{material}\"\n",
        min[0], min[1], min[2], max[0], max[1], max[2]
    )
}

/// 8-bit code of an sRGB value in [0, 1].
fn code(c: f32) -> u8 {
    (c * 255.0).round() as u8
}

fn rgba(c: [f32; 3]) -> [u8; 4] {
    [code(c[0]), code(c[1]), code(c[2]), 255]
}

/// Linear → sRGB (IEC 61966-2-1), written out here so tests do not lean on the crate's.
fn encode(c: f64) -> f64 {
    if c <= 0.003_130_8 {
        12.92 * c
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

/// Analytic ray-sphere intersection in f64: the smallest t > 0.
fn hit_sphere(o: DVec3, d: DVec3, c: DVec3, r: f64) -> Option<f64> {
    let oc = o - c;
    let (a, b, cc) = (d.dot(d), oc.dot(d), oc.dot(oc) - r * r);
    let disc = b * b - a * cc;
    if disc < 0.0 {
        return None;
    }
    [(-b - disc.sqrt()) / a, (-b + disc.sqrt()) / a]
        .into_iter()
        .find(|t| *t > 0.0)
}

/// Analytic ray-box (slab) intersection in f64: the entry t > 0.
fn hit_box(o: DVec3, d: DVec3, lo: DVec3, hi: DVec3) -> Option<f64> {
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for k in 0..3 {
        let (a, b) = ((lo[k] - o[k]) / d[k], (hi[k] - o[k]) / d[k]);
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
    }
    (t0 <= t1 && t0 > 0.0).then_some(t0)
}

fn dv(v: Vec3) -> DVec3 {
    v.as_dvec3()
}

/// Reads a transforms file back into cameras, using only its JSON and the images' size.
fn cameras_from_json(out: &Path, split: &str) -> (serde_json::Value, Vec<Camera>) {
    let text = std::fs::read_to_string(out.join(format!("transforms_{split}.json"))).unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    let angle = json["camera_angle_x"].as_f64().unwrap() as f32;
    let cams = json["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| {
            let rows: Vec<Vec<f32>> =
                serde_json::from_value(f["transform_matrix"].clone()).unwrap();
            assert_eq!(rows.len(), 4);
            let mut m = [[0.0f32; 4]; 4];
            for (r, row) in rows.iter().enumerate() {
                assert_eq!(row.len(), 4);
                m[r].copy_from_slice(row);
            }
            // The JSON lists rows; glam's array constructor takes columns.
            let c2w = Mat4::from_cols_array_2d(&m).transpose();
            let png =
                read_png(&out.join(format!("{}.png", f["file_path"].as_str().unwrap()))).unwrap();
            Camera::new(
                c2w,
                png.width,
                png.height,
                focal_from_fov_x(angle, png.width),
            )
        })
        .collect();
    (json, cams)
}

fn png8(out: &Path, file_path: &str) -> Rgba8Image {
    let img = read_png(&out.join(format!("{file_path}.png"))).unwrap();
    assert_eq!(img.bit_depth, 8, "{file_path}: 8-bit PNG");
    assert!(img.had_alpha, "{file_path}: RGBA PNG");
    let data = img
        .pixels
        .iter()
        .flat_map(|p| p.map(|v| (v * 255.0).round() as u8))
        .collect();
    Rgba8Image {
        width: img.width,
        height: img.height,
        data,
    }
}

fn no_progress() -> impl Fn() + Sync {
    || {}
}

// ---------------------------------------------------------------- geometry and cameras

/// Known points on each primitive (the centre of a sphere's visible face, the centre of a
/// box's top face) projected with the cameras read back from the transforms files land
/// on pixels whose centre ray first hits that primitive at the point's depth, and whose
/// rendered colour is that primitive's (when the whole pixel sees it).
#[test]
fn known_points_project_to_pixels_that_see_them() {
    let tmp = temp_dir("project");
    let red = [0.8, 0.2, 0.2];
    let blue = [0.2, 0.4, 0.8];
    let green = [0.2, 0.8, 0.4];
    let (rc, rr) = ([0.5, 0.1, 0.1], 0.3);
    let (bc, br) = ([-0.4, 0.4, 0.3], 0.25);
    let (lo, hi) = ([-0.5, -0.6, -0.5], [0.1, -0.1, -0.3]);
    let body = synth_body(
        64,
        &(unlit_materials(&[("red", red), ("blue", blue), ("green", green)])
            + &sphere(rc, rr, "red")
            + &sphere(bc, br, "blue")
            + &cuboid(lo, hi, "green")),
    );
    let scene = load(&tmp.0, &body, &SynthOptions::default()).unwrap();
    let out = tmp.0.join("data");
    render_dataset(&scene, &out, &|_| {}).unwrap();

    // First hit among the three primitives, computed independently of the renderer.
    let first_hit = |o: DVec3, d: DVec3| -> Option<(f64, usize)> {
        [
            hit_sphere(o, d, rc.into(), rr),
            hit_sphere(o, d, bc.into(), br),
            hit_box(o, d, lo.into(), hi.into()),
        ]
        .into_iter()
        .enumerate()
        .filter_map(|(k, t)| t.map(|t| (t, k)))
        .min_by(|a, b| a.0.total_cmp(&b.0))
    };
    let colours = [red, blue, green];
    let (mut pairs, mut depth_checks, mut colour_checks) = (0, 0, 0);
    for split in ["train", "val", "test"] {
        let (json, cams) = cameras_from_json(&out, split);
        for (cam, frame) in cams.iter().zip(json["frames"].as_array().unwrap()) {
            let img = png8(&out, frame["file_path"].as_str().unwrap());
            let eye = dv(cam.origin());
            let known = [
                DVec3::from(rc) + rr * (eye - DVec3::from(rc)).normalize(),
                DVec3::from(bc) + br * (eye - DVec3::from(bc)).normalize(),
                DVec3::new(0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), hi[2]),
            ];
            let normals = [
                (eye - DVec3::from(rc)).normalize(),
                (eye - DVec3::from(bc)).normalize(),
                DVec3::Z,
            ];
            for (k, p) in known.iter().enumerate() {
                pairs += 1;
                let (u, v, depth) = cam.project(p.as_vec3()).expect("in front of the camera");
                let (i, j) = (u.floor() as u32, v.floor() as u32);
                assert!(
                    i < cam.width && j < cam.height,
                    "{split}: point {k} projects off the image"
                );
                let (o, d) = cam.pixel_ray(i, j);
                let (o, d) = (dv(o), dv(d));
                let Some((t, which)) = first_hit(o, d) else {
                    panic!("{split}: pixel ray of point {k} misses")
                };
                if which != k {
                    continue; // occluded from this view
                }
                // The pixel centre is at most 0.71 px from the projection: a depth change of
                // that lateral offset times tan(incidence), plus the sphere's curvature.
                let lateral = depth as f64 * 0.71 / cam.focal as f64;
                let cos = normals[k].dot(-d.normalize()).abs();
                let curvature = if k < 2 {
                    lateral * lateral / [rr, br][k]
                } else {
                    0.0
                };
                let tol = lateral * (1.0 - cos * cos).sqrt() / cos + curvature + 1e-3;
                assert!(
                    (t - depth as f64).abs() <= tol,
                    "{split}: point {k}: ray depth {t} vs projected {depth} (tol {tol})"
                );
                depth_checks += 1;
                let corners = [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)];
                let whole = corners.iter().all(|(a, b)| {
                    let (o, d) = cam.ray_at(i as f32 + a, j as f32 + b);
                    first_hit(dv(o), dv(d)).map(|h| h.1) == Some(k)
                });
                if whole {
                    assert_eq!(
                        img.pixel(i, j),
                        rgba(colours[k]),
                        "{split}: pixel ({i}, {j}) of point {k}"
                    );
                    colour_checks += 1;
                }
            }
        }
    }
    // The test must not pass vacuously: most points are visible and checked.
    assert!(
        depth_checks * 10 >= pairs * 7,
        "only {depth_checks}/{pairs} points visible"
    );
    assert!(
        colour_checks * 10 >= pairs * 6,
        "only {colour_checks}/{pairs} pixels checked"
    );
}

/// The transforms files hold exactly the documented keys, and read back into the cameras
/// the renderer used: same pose, focal from camera_angle_x, rigid, on the view sphere,
/// looking at the origin, upright; test views differ from train views; file paths have no
/// extension and name 8-bit RGBA PNGs of the right size whose transparent pixels are 0.
#[test]
fn transforms_round_trip_into_the_same_cameras() {
    let tmp = temp_dir("json");
    let body = synth_body(
        48,
        &(unlit_materials(&[("m", [0.5, 0.5, 0.5])]) + &sphere([0.0, 0.0, 0.0], 0.6, "m")),
    );
    let scene = load(&tmp.0, &body, &SynthOptions::default()).unwrap();
    let out = tmp.0.join("data");
    let summary = render_dataset(&scene, &out, &|_| {}).unwrap();
    assert_eq!(summary.transforms.len(), 3);
    let mut eyes = std::collections::HashMap::new();
    for split in Split::ALL {
        let name = split.name();
        let (json, cams) = cameras_from_json(&out, name);
        let keys: Vec<&String> = json.as_object().unwrap().keys().collect();
        assert_eq!(keys, ["camera_angle_x", "frames"]);
        let angle = json["camera_angle_x"].as_f64().unwrap();
        assert!((angle - 0.6911112070083618).abs() < 1e-6);
        let typed: Transforms = serde_json::from_value(json.clone()).unwrap();
        let expected = scene.cameras(split);
        assert_eq!(cams.len(), expected.len());
        assert_eq!(typed.frames.len(), expected.len());
        for (k, (cam, want)) in cams.iter().zip(&expected).enumerate() {
            let f = &json["frames"][k];
            assert_eq!(
                f.as_object().unwrap().len(),
                3,
                "frame keys: file_path, rotation, transform_matrix"
            );
            assert_eq!(f["file_path"], format!("./{name}/r_{k}"));
            assert_eq!(f["rotation"].as_f64(), Some(0.0));
            assert!(cam.c2w.abs_diff_eq(want.c2w, 1e-6), "{name} {k}: pose");
            assert!(
                (cam.focal - want.focal).abs() < 1e-4 * want.focal,
                "{name} {k}: focal"
            );
            assert!((cam.focal as f64 - 24.0 / (0.5 * angle).tan()).abs() < 1e-3);
            let r = cam.rotation().as_dmat3();
            assert!(
                (r.transpose() * r).abs_diff_eq(glam::DMat3::IDENTITY, 1e-5),
                "rotation orthonormal"
            );
            assert!((r.determinant() - 1.0).abs() < 1e-5, "proper rotation");
            let eye = dv(cam.origin());
            assert!((eye.length() - 4.0).abs() < 1e-4, "on the view sphere");
            let elevation = (eye.z / eye.length()).asin().to_degrees();
            match split {
                Split::Test => assert!((elevation - 35.0).abs() < 1e-3),
                _ => assert!(
                    (10.0 - 1e-3..=80.0 + 1e-3).contains(&elevation),
                    "elevation {elevation}"
                ),
            }
            let (u, v, z) = cam.project(Vec3::ZERO).unwrap();
            assert!(
                (u - 24.0).abs() < 1e-3 && (v - 24.0).abs() < 1e-3 && (z - 4.0).abs() < 1e-4,
                "looks at the origin"
            );
            assert!(
                cam.c2w.y_axis.z > 0.0,
                "upright: camera +y has a world +z component"
            );
            let img = png8(&out, f["file_path"].as_str().unwrap());
            assert_eq!((img.width, img.height), (48, 48));
            assert!(
                img.data.chunks(4).all(|p| p[3] > 0 || p == [0, 0, 0, 0]),
                "transparent pixels are 0"
            );
            assert!(
                img.data.chunks(4).any(|p| p[3] == 0),
                "background is transparent"
            );
            eyes.entry(name).or_insert_with(Vec::new).push(eye);
        }
    }
    for t in &eyes["test"] {
        for e in eyes["train"].iter().chain(&eyes["val"]) {
            assert!(
                (*t - *e).length() > 0.05,
                "test view coincides with a train/val view"
            );
        }
    }
}

// ---------------------------------------------------------------- area sampling

/// A sphere seen head-on covers a disc of radius f·tan(asin(R/d)) pixels (the exact
/// silhouette cone), so the summed alpha equals its area π f² tan²θ. Tolerance 0.5 % of
/// the area: the stratified estimate's noise over the ~100 boundary pixels is about
/// 0.05 % and 8-bit rounding adds less, while a half-pixel error in the radius is 6 %.
/// With another jitter key only pixels straddling the silhouette may change.
#[test]
fn sphere_coverage_is_the_analytic_disc_area() {
    let tmp = temp_dir("disc");
    let colour = [0.6, 0.3, 0.9];
    let (radius, dist, w) = (0.5f64, 4.0f64, 96u32);
    let body = synth_body(
        w,
        &(unlit_materials(&[("m", colour)]) + &sphere([0.0, 0.0, 0.0], radius, "m")),
    );
    let scene = load(&tmp.0, &body, &SynthOptions::default()).unwrap();
    let focal = focal_from_fov_x(FOV_X, w);
    let cam = Camera::new(
        look_at(Vec3::new(0.0, -dist as f32, 0.0), Vec3::ZERO, Vec3::Z),
        w,
        w,
        focal,
    );
    let a = scene.render_view(&cam, 1, &no_progress());
    let b = scene.render_view(&cam, 2, &no_progress());

    let rho = focal as f64 * (radius / dist).asin().tan();
    let area: f64 = a.data.chunks(4).map(|p| p[3] as f64 / 255.0).sum();
    let exact = std::f64::consts::PI * rho * rho;
    assert!(
        (area - exact).abs() < 0.005 * exact,
        "coverage {area} px² vs analytic {exact} px²"
    );

    let (c, eps) = (w as f64 / 2.0, 1e-3);
    let (mut inside, mut outside, mut changed) = (0, 0, 0);
    for j in 0..w {
        for i in 0..w {
            let (x0, y0, x1, y1) = (
                i as f64 - c,
                j as f64 - c,
                i as f64 + 1.0 - c,
                j as f64 + 1.0 - c,
            );
            // Farthest and nearest points of the pixel square from the disc's centre.
            let far = x0.abs().max(x1.abs()).hypot(y0.abs().max(y1.abs()));
            let near = 0.0f64.clamp(x0, x1).hypot(0.0f64.clamp(y0, y1));
            if far < rho - eps {
                inside += 1;
                assert_eq!(
                    a.pixel(i, j),
                    rgba(colour),
                    "pixel ({i}, {j}) inside the disc"
                );
                assert_eq!(b.pixel(i, j), rgba(colour));
            } else if near > rho + eps {
                outside += 1;
                assert_eq!(
                    a.pixel(i, j),
                    [0, 0, 0, 0],
                    "pixel ({i}, {j}) outside the disc"
                );
                assert_eq!(b.pixel(i, j), [0, 0, 0, 0]);
            } else if a.pixel(i, j) != b.pixel(i, j) {
                changed += 1;
            }
        }
    }
    assert!(
        inside > 500 && outside > 5000,
        "inside {inside}, outside {outside}"
    );
    assert!(
        changed > 10,
        "another jitter key changes edge pixels ({changed} changed)"
    );
}

/// A straight edge crossing a pixel column at u = 17.3: the pixels of column 17 hold the
/// covered fraction 0.7 (on average over the column), and with a 4×4 stratified grid each
/// lies in [8/16, 12/16] (two strata columns always covered, one never, one partly);
/// their RGB is the face's colour exactly (straight alpha), left of the column is empty
/// and right of it full.
#[test]
fn edge_pixels_hold_the_covered_fraction() {
    let tmp = temp_dir("edge");
    let w = 40u32;
    let colour = [0.3, 0.7, 0.5];
    let focal = focal_from_fov_x(FOV_X, w) as f64;
    // The front face y = -1 is at depth 3 from the camera at y = -4; its left edge at x_e
    // projects to u = 20 + f x_e / 3. The box's left side faces away from the camera.
    let x_e = (17.3 - 20.0) * 3.0 / focal;
    let body = synth_body(
        w,
        &(unlit_materials(&[("m", colour)]) + &cuboid([x_e, -1.0, -2.0], [3.0, 1.0, 2.0], "m")),
    )
    .replace("radius = 4.0", "radius = 12.0");
    let scene = load(&tmp.0, &body, &SynthOptions::default()).unwrap();
    let cam = Camera::new(
        look_at(Vec3::new(0.0, -4.0, 0.0), Vec3::ZERO, Vec3::Z),
        w,
        w,
        focal as f32,
    );
    let img = scene.render_view(&cam, 5, &no_progress());
    let mut sum = 0.0;
    for j in 0..w {
        for i in 0..w {
            let p = img.pixel(i, j);
            match i {
                0..=16 => assert_eq!(p, [0, 0, 0, 0], "({i}, {j}) left of the edge"),
                17 => {
                    let a = p[3] as f64 / 255.0;
                    assert!(
                        (0.5 - 1e-3..=0.75 + 1e-3).contains(&a),
                        "({i}, {j}): alpha {a}"
                    );
                    assert_eq!(
                        &p[..3],
                        &rgba(colour)[..3],
                        "straight-alpha colour at the edge"
                    );
                    sum += a;
                }
                _ => assert_eq!(p, rgba(colour), "({i}, {j}) right of the edge"),
            }
        }
    }
    let mean = sum / w as f64;
    assert!(
        (mean - 0.7).abs() < 0.04,
        "mean edge alpha {mean}, covered fraction 0.7"
    );
}

/// A checker much finer than a pixel averages to the mean of its two colours in linear
/// light (the pixel integrates radiance), not to the mean of their sRGB codes: black and
/// white cells give linear 0.5 (code 188), not code 128.
#[test]
fn supersampling_averages_linear_light() {
    let tmp = temp_dir("linear");
    let w = 32u32;
    let rest = "effects = [\"ambient\"]\n\n[synth.light]\nambient = [1.0, 1.0, 1.0]\n\n\
                [synth.materials.fine]\n\
                checker = { colours = [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], period = 0.0021 }\n"
        .to_string()
        + &cuboid([-3.0, -1.0, -3.0], [3.0, 1.0, 3.0], "fine");
    let body = synth_body(w, &rest)
        .replace("radius = 4.0", "radius = 12.0")
        .replace("spp = 16", "spp = 64");
    let scene = load(&tmp.0, &body, &SynthOptions::default()).unwrap();
    let focal = focal_from_fov_x(FOV_X, w);
    // A pixel at depth 3 spans 3/f ≈ 0.068 world units: about 30 cells across.
    let cam = Camera::new(
        look_at(Vec3::new(0.0, -4.0, 0.0), Vec3::ZERO, Vec3::Z),
        w,
        w,
        focal,
    );
    let img = scene.render_view(&cam, 9, &no_progress());
    let mut mean = 0.0;
    for p in img.data.chunks(4) {
        assert_eq!(p[3], 255);
        mean += srgb_to_linear(p[0] as f32 / 255.0) as f64;
    }
    mean /= (w * w) as f64;
    assert!(
        (mean - 0.5).abs() < 0.03,
        "mean linear value {mean}, expected 0.5"
    );
}

// ---------------------------------------------------------------- determinism

/// Same seed → byte-identical files, whatever rayon's thread count; another seed moves
/// the random train/val poses but not the test orbit.
#[test]
fn same_seed_gives_identical_bytes_with_any_thread_count() {
    let tmp = temp_dir("determinism");
    let rest = unlit_materials(&[("m", [0.5, 0.6, 0.7]), ("n", [0.9, 0.1, 0.4])])
        + &sphere([0.0, 0.0, 0.0], 0.5, "m")
        + &cuboid([-0.8, -0.8, -0.6], [0.8, 0.8, -0.5], "n");
    let body = synth_body(32, &rest);
    let scene = load(&tmp.0, &body, &SynthOptions::default()).unwrap();
    let render = |dir: &str, threads: usize, scene: &SynthScene| {
        let out = tmp.0.join(dir);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| render_dataset(scene, &out, &|_| {}))
            .unwrap();
        out
    };
    let a = render("a", 1, &scene);
    let b = render("b", 3, &scene);
    let files = |root: &Path| {
        let mut v = Vec::new();
        for split in ["", "train", "val", "test"] {
            for e in std::fs::read_dir(root.join(split)).unwrap() {
                let p = e.unwrap().path();
                if p.is_file() {
                    v.push(p.strip_prefix(root).unwrap().to_path_buf());
                }
            }
        }
        v.sort();
        v
    };
    let names = files(&a);
    assert_eq!(names, files(&b));
    assert_eq!(
        names.len(),
        4 + 6 + 2 + 3,
        "3 transforms, synth_info and 11 images"
    );
    for n in &names {
        assert_eq!(
            std::fs::read(a.join(n)).unwrap(),
            std::fs::read(b.join(n)).unwrap(),
            "{}",
            n.display()
        );
    }

    let other = load(
        &tmp.0,
        &body,
        &SynthOptions {
            seed: Some(8),
            ..Default::default()
        },
    )
    .unwrap();
    let c = render("c", 2, &other);
    let read = |d: &Path, s: &str| std::fs::read(d.join(format!("transforms_{s}.json"))).unwrap();
    assert_ne!(
        read(&a, "train"),
        read(&c, "train"),
        "the seed draws the train poses"
    );
    assert_ne!(read(&a, "val"), read(&c, "val"));
    assert_eq!(
        read(&a, "test"),
        read(&c, "test"),
        "the test orbit does not depend on the seed"
    );
    // Same test poses, other jitter: only pixels where jitter matters may change. A pixel
    // wholly inside one material or wholly background is "pure" in both renders; a
    // pixel straddling an edge cannot be pure-and-different in both, since an edge
    // crosses at most 7 of the 4×4 strata.
    let pure =
        |p: &[u8]| p == [0, 0, 0, 0] || p == rgba([0.5, 0.6, 0.7]) || p == rgba([0.9, 0.1, 0.4]);
    let (mut differ, mut total) = (0, 0);
    for k in 0..3 {
        let (x, y) = (
            png8(&a, &format!("./test/r_{k}")),
            png8(&c, &format!("./test/r_{k}")),
        );
        for (p, q) in x.data.chunks(4).zip(y.data.chunks(4)) {
            total += 1;
            if p != q {
                differ += 1;
                assert!(!(pure(p) && pure(q)), "pure pixels {p:?} and {q:?} differ");
            }
        }
    }
    assert!(
        differ > 0 && differ * 5 < total,
        "{differ} of {total} test pixels changed with the seed"
    );
    let d = view_key(7, Split::Train, 0);
    assert_ne!(d, view_key(8, Split::Train, 0));
    assert_ne!(d, view_key(7, Split::Val, 0));
    assert_ne!(d, view_key(7, Split::Train, 1));
}

// ---------------------------------------------------------------- effects

/// Light table for lambert (+ ambient), light along `dir`.
fn lit(effects: &str, dir: [f64; 3], extra_material: &str) -> String {
    format!(
        "effects = {effects}\n\n[synth.light]\ndirection = [{}, {}, {}]\n\
         colour = [0.7, 0.7, 0.7]\nambient = [0.3, 0.3, 0.3]\n\n\
         [synth.materials.m]\ncolour = [0.8, 0.5, 0.3]\n{extra_material}\n",
        dir[0], dir[1], dir[2]
    )
}

/// Without "lambert" a uniform sphere renders as exactly its base colour everywhere (no
/// shading is invented); with "lambert" + "ambient" the pixel whose normal faces the
/// light is albedo·(ambient + light) and a pixel turned away is albedo·ambient; no pixel
/// then exceeds the base colour (no highlight), and one appears only once "specular" is
/// declared.
#[test]
fn only_declared_effects_are_simulated() {
    let tmp = temp_dir("effects");
    let w = 96u32;
    let base = [0.8f32, 0.5, 0.3];
    let focal = focal_from_fov_x(FOV_X, w);
    let cam = Camera::new(
        look_at(Vec3::new(0.0, -4.0, 0.0), Vec3::ZERO, Vec3::Z),
        w,
        w,
        focal,
    );
    let prim = sphere([0.0, 0.0, 0.0], 0.8, "m");

    // Ambient only, intensity 1: the base colour, exactly, on every opaque pixel.
    let flat = load(
        &tmp.0,
        &synth_body(w, &(unlit_materials(&[("m", base)]) + &prim)),
        &SynthOptions::default(),
    )
    .unwrap();
    let img = flat.render_view(&cam, 3, &no_progress());
    let opaque: Vec<&[u8]> = img.data.chunks(4).filter(|p| p[3] == 255).collect();
    assert!(opaque.len() > 1000);
    assert!(
        opaque.iter().all(|p| *p == rgba(base)),
        "ambient-only pixels are the base colour"
    );

    // Lambert + ambient. One camera sits on the light's side and sees the point whose
    // normal is the light direction at its image centre; one on the far side sees the
    // point turned fully away.
    let l = DVec3::new(-1.0, -1.0, 0.5).normalize();
    let cam_lit = Camera::new(
        look_at((4.0 * l).as_vec3(), Vec3::ZERO, Vec3::Z),
        w,
        w,
        focal,
    );
    let cam_dark = Camera::new(
        look_at((-4.0 * l).as_vec3(), Vec3::ZERO, Vec3::Z),
        w,
        w,
        focal,
    );
    let diffuse = load(
        &tmp.0,
        &synth_body(
            w,
            &(lit("[\"lambert\", \"ambient\"]", l.to_array(), "") + &prim),
        ),
        &SynthOptions::default(),
    )
    .unwrap();
    let img = diffuse.render_view(&cam_lit, 3, &no_progress());
    let dark = diffuse.render_view(&cam_dark, 3, &no_progress());
    let albedo = base.map(|c| srgb_to_linear(c) as f64);
    let expect = |k: f64| albedo.map(|a| encode(a * k) * 255.0);
    let at = |img: &Rgba8Image, cam: &Camera, n: DVec3| {
        let (u, v, _) = cam.project((0.8 * n).as_vec3()).unwrap();
        img.pixel(u.floor() as u32, v.floor() as u32)
    };
    let close = |p: [u8; 4], e: [f64; 3], what: &str| {
        assert_eq!(p[3], 255, "{what}: opaque");
        for c in 0..3 {
            assert!(
                (p[c] as f64 - e[c]).abs() <= 1.5,
                "{what}: channel {c} = {} vs {:.2}",
                p[c],
                e[c]
            );
        }
    };
    close(at(&img, &cam_lit, l), expect(0.3 + 0.7), "facing the light");
    close(
        at(&dark, &cam_dark, -l),
        expect(0.3),
        "turned away from the light",
    );
    let max = |img: &Rgba8Image| {
        img.data
            .chunks(4)
            .filter(|p| p[3] == 255)
            .fold([0u8; 3], |m, p| {
                [m[0].max(p[0]), m[1].max(p[1]), m[2].max(p[2])]
            })
    };
    let m = max(&img);
    assert!(
        (0..3).all(|c| m[c] <= rgba(base)[c]),
        "no highlight without \"specular\": max {m:?}"
    );

    // Declaring "specular" adds a highlight (the blue channel rises above the base's).
    let shiny = load(
        &tmp.0,
        &synth_body(
            w,
            &(lit(
                "[\"lambert\", \"ambient\", \"specular\"]",
                l.to_array(),
                "specular = 0.6\nshininess = 20.0",
            ) + &prim),
        ),
        &SynthOptions::default(),
    )
    .unwrap();
    let m = max(&shiny.render_view(&cam_lit, 3, &no_progress()));
    assert!(
        m[2] > rgba(base)[2] + 40,
        "specular highlight expected: max {m:?}"
    );
}

/// With "shadows" the floor under a sphere lit from above gets only the ambient term;
/// without it the same point gets ambient + lambert (shadows are not simulated unless
/// declared).
#[test]
fn shadows_only_when_declared() {
    let tmp = temp_dir("shadows");
    let w = 64u32;
    let prims =
        sphere([0.0, 0.0, 0.3], 0.3, "m") + &cuboid([-1.0, -1.0, -0.3], [1.0, 1.0, -0.1], "m");
    let focal = focal_from_fov_x(FOV_X, w);
    // The light comes from above and −y, so the shadow falls towards +y; the camera looks
    // down from the +y side, where it sees the shadowed floor past the sphere.
    let lt = DVec3::new(0.0, -0.6, 1.0).normalize();
    let cam = Camera::new(
        look_at(Vec3::new(0.0, 2.5, 3.0), Vec3::ZERO, Vec3::Z),
        w,
        w,
        focal,
    );
    // The shadow of the sphere centre on the floor z = -0.1.
    let c = DVec3::new(0.0, 0.0, 0.3);
    let floor = c - lt * ((c.z + 0.1) / lt.z);
    let render = |effects: &str| {
        let s = load(
            &tmp.0,
            &synth_body(w, &(lit(effects, lt.to_array(), "") + &prims)),
            &SynthOptions::default(),
        )
        .unwrap();
        let img = s.render_view(&cam, 4, &no_progress());
        let (u, v, _) = cam.project(floor.as_vec3()).unwrap();
        img.pixel(u.floor() as u32, v.floor() as u32)
    };
    let albedo = [0.8f32, 0.5, 0.3].map(|c| srgb_to_linear(c) as f64);
    let expect = |k: f64| albedo.map(|a| encode(a * k) * 255.0);
    let cos = lt.z; // floor normal +z
    for (effects, k) in [
        ("[\"lambert\", \"ambient\"]", 0.3 + 0.7 * cos),
        ("[\"lambert\", \"ambient\", \"shadows\"]", 0.3),
    ] {
        let p = render(effects);
        let e = expect(k);
        assert_eq!(p[3], 255);
        for ch in 0..3 {
            assert!(
                (p[ch] as f64 - e[ch]).abs() <= 1.5,
                "{effects}: channel {ch} = {} vs {:.2}",
                p[ch],
                e[ch]
            );
        }
    }
}

// ---------------------------------------------------------------- config errors

/// Every bad config is an error (not a panic) naming the file and the field.
#[test]
fn config_errors_name_the_file_and_field() {
    let tmp = temp_dir("errors");
    let path = tmp.0.join("scene.toml").display().to_string();
    let good_rest = unlit_materials(&[("m", [0.5, 0.5, 0.5])]) + &sphere([0.0, 0.0, 0.0], 0.5, "m");
    let good = synth_body(32, &good_rest);
    assert!(load(&tmp.0, &good, &SynthOptions::default()).is_ok());
    let cases: Vec<(String, SynthOptions, &[&str])> = vec![
        (
            good.replace("radius = 4.0", "radius = 4.0\nradus = 1.0"),
            SynthOptions::default(),
            &["radus", "camera"],
        ),
        (
            good.replace("width = 32", "width = 36"),
            SynthOptions::default(),
            &["synth.width", "multiple of 8"],
        ),
        (
            good.clone(),
            SynthOptions {
                height: Some(100),
                ..Default::default()
            },
            &["--height 100"],
        ),
        (
            good.replace("spp = 16", "spp = 10"),
            SynthOptions::default(),
            &["synth.spp", "perfect square"],
        ),
        (
            good.replace("material = \"m\"", "material = \"nope\""),
            SynthOptions::default(),
            &["primitives[0].material", "nope"],
        ),
        (
            good.replace("radius = 0.5", "radius = \"big\""),
            SynthOptions::default(),
            &["primitives[0]", "radius"],
        ),
        (
            good.replace("radius = 0.5", "radius = -0.5"),
            SynthOptions::default(),
            &["primitives[0].radius"],
        ),
        (
            good.replace("shape = \"sphere\"", "shape = \"torus\""),
            SynthOptions::default(),
            &["primitives[0]", "torus"],
        ),
        (
            good.replace("[\"ambient\"]", "[\"ambient\", \"phong\"]"),
            SynthOptions::default(),
            &["effects", "phong"],
        ),
        (
            good.replace(
                "ambient = [1.0, 1.0, 1.0]",
                "ambient = [1.0, 1.0, 1.0]\ndirection = [0.0, 0.0, 1.0]",
            ),
            SynthOptions::default(),
            &["light.direction", "lambert"],
        ),
        (
            good.replace(
                "colour = [0.5, 0.5, 0.5]",
                "colour = [0.5, 0.5, 0.5]\nspecular = 0.5",
            ),
            SynthOptions::default(),
            &["materials.m", "specular"],
        ),
        (
            good.replace("colour = [0.5, 0.5, 0.5]", "colour = [0.5, 1.5, 0.5]"),
            SynthOptions::default(),
            &["materials.m.colour"],
        ),
        (
            good.replace("radius = 0.5", "radius = 3.9"),
            SynthOptions::default(),
            &["camera.radius", "near"],
        ),
        (
            good.replace(
                "elevation_deg = [10.0, 80.0]",
                "elevation_deg = [10.0, 95.0]",
            ),
            SynthOptions::default(),
            &["camera.elevation_deg"],
        ),
        (
            good.replace("n_test = 3\n", ""),
            SynthOptions::default(),
            &["n_test"],
        ),
        (
            synth_body(
                32,
                &(unlit_materials(&[])
                    + "\n[synth.materials.c]\n\
                       checker = { colours = [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], period = 0.2 }\n"
                    + &cuboid([-0.5, -0.5, -0.5], [0.5, 0.5, 0.35], "c")),
            ),
            SynthOptions::default(),
            &["primitives[0]", "cell boundary", "x = -0.5"],
        ),
    ];
    for (text, opts, needles) in cases {
        let err = match load(&tmp.0, &text, &opts) {
            Ok(_) => panic!("accepted a bad config (expected an error mentioning {needles:?})"),
            Err(e) => format!("{e:#}"),
        };
        let names_file = err.contains(&path) || needles.iter().any(|n| n.starts_with("--"));
        assert!(names_file, "error does not name the file: {err}");
        for n in needles {
            assert!(err.contains(n), "error does not mention {n:?}: {err}");
        }
    }
}

/// The forward-facing rig's config errors: one rig only, LLFF layout and NDC declared,
/// no orbit splits, a sweep smaller than the distance, sizes fit for images_<factor>/,
/// and a frame that the geometry fills.
#[test]
fn forward_facing_config_errors_name_the_file_and_field() {
    let tmp = temp_dir("ff-errors");
    let path = tmp.0.join("scene.toml");
    let header = "name = \"ff\"\nkind = \"synthetic\"\nformat = \"llff\"\nforward_facing = true\n\
                  factor = 2\nbackground = \"none\"\nnear = 0.5\nfar = 30.0\n";
    let rig = "\n[synth.forward_facing]\ncamera_angle_x = 1.0\ncentre = [0.0, -3.0, 0.0]\n\
               target = [0.0, 1.0, 0.0]\nspread = [0.4, 0.3]\ngrid = [3, 2]\n";
    let wall = unlit_materials(&[("m", [0.5, 0.5, 0.5])])
        + &cuboid([-20.0, 4.0, -20.0], [20.0, 4.5, 20.0], "m");
    let body = format!("width = 32\nheight = 16\nseed = 1\nspp = 1\n{wall}{rig}");
    let load_text = |header: &str, body: &str| {
        std::fs::write(&path, format!("{header}\n[synth]\n{body}")).unwrap();
        SynthScene::load(path.to_str().unwrap(), &SynthOptions::default())
    };
    let good = load_text(header, &body).unwrap();
    assert_eq!(good.n_views(), 6);
    assert_eq!(good.forward_cameras().unwrap().len(), 6);
    let cases: Vec<(String, String, &[&str])> = vec![
        (
            header.into(),
            body.replace("seed = 1", "seed = 1\nn_train = 4"),
            &["n_train", "forward-facing"],
        ),
        (
            header.into(),
            body.clone()
                + "\n[synth.camera]\nradius = 4.0\ncamera_angle_x = 0.7\n\
                   elevation_deg = [10.0, 80.0]\ntest_elevation_deg = 35.0\n",
            &["synth.camera", "not both"],
        ),
        (
            header.into(),
            body.replace(rig, ""),
            &["synth.camera", "missing"],
        ),
        (
            header.replace("forward_facing = true\n", ""),
            body.clone(),
            &["forward_facing", "NDC"],
        ),
        (
            header.into(),
            body.replace("spread = [0.4, 0.3]", "spread = [5.0, 0.3]"),
            &["forward_facing.spread"],
        ),
        (
            header.into(),
            body.replace("height = 16", "height = 24"),
            &["synth.height", "8 × factor"],
        ),
        (
            header.into(),
            body.replace("grid = [3, 2]", "grid = [1, 1]"),
            &["forward_facing.grid"],
        ),
        (
            header.into(),
            body.replace("target = [0.0, 1.0, 0.0]", "target = [0.0, -3.0, 5.0]"),
            &["forward_facing", "straight up"],
        ),
    ];
    for (h, b, needles) in cases {
        let err = match load_text(&h, &b) {
            Ok(_) => panic!("accepted a bad config (expected an error mentioning {needles:?})"),
            Err(e) => format!("{e:#}"),
        };
        assert!(
            err.contains(&path.display().to_string()),
            "error does not name the file: {err}"
        );
        for n in needles {
            assert!(err.contains(n), "error does not mention {n:?}: {err}");
        }
    }
    // A capture must be filled by geometry: a wall too small leaves pixels uncovered.
    let small_wall = unlit_materials(&[("m", [0.5, 0.5, 0.5])])
        + &cuboid([-0.5, 4.0, -0.5], [0.5, 4.5, 0.5], "m");
    let small = load_text(header, &body.replace(&wall, &small_wall)).unwrap();
    let err = format!(
        "{:#}",
        msnerf::synth::render_dataset(&small, &tmp.0.join("out"), &|_| {}).unwrap_err()
    );
    assert!(
        err.contains("see no geometry") && err.contains("view 0"),
        "{err}"
    );
    assert!(
        !tmp.0.join("out").join("poses_bounds.npy").exists(),
        "no capture left behind"
    );
}

// ---------------------------------------------------------------- the default scene

/// The shipped `checkers` scene keeps its design: view-independent shading; every texture
/// period between 2 and 16 full-resolution pixels at the view-sphere radius, i.e. above
/// the 2-px Nyquist period at full resolution (resolved there) and below it at 1/8
/// (where a point-sampling renderer aliases), with at least one coarse texture (≥ 8 px)
/// that a small network can learn sharply; rods of radius under a pixel; and an object
/// that fills a good part of every test frame without leaving it.
#[test]
fn checkers_scene_keeps_its_design() {
    let opts = SynthOptions {
        spp: Some(4),
        ..Default::default()
    };
    let scene = SynthScene::load("checkers", &opts).unwrap();
    assert!(!scene.effects.specular, "checkers is view-independent");
    assert_eq!(scene.width % 8, 0);
    let px = scene.camera.radius / scene.focal(); // world size of a pixel at the centre depth
    let mut textured = 0;
    let mut coarse = 0;
    for m in &scene.materials {
        if let Some(cell) = m.albedo.cell() {
            let period_px = 2.0 * cell / px;
            assert!(
                period_px > 2.0 && period_px < 16.0,
                "{}: period {period_px} px",
                m.name
            );
            textured += 1;
            coarse += (period_px >= 8.0) as usize;
        }
    }
    assert!(
        textured >= 2 && coarse >= 1,
        "{textured} textures, {coarse} coarse"
    );
    let rods = scene
        .primitives
        .iter()
        .filter(|p| matches!(p.shape, msnerf::synth::Shape::Cylinder { radius, .. } if radius < px))
        .count();
    assert!(rods >= 3, "{rods} rods of sub-pixel radius");
    for cam in scene
        .cameras(Split::Test)
        .iter()
        .chain(&scene.cameras(Split::Train)[..4])
    {
        let img = scene.render_view(cam, 0, &no_progress());
        let (w, h) = (img.width, img.height);
        let cover = img.data.chunks(4).filter(|p| p[3] > 0).count() as f64 / (w * h) as f64;
        assert!((0.2..=0.7).contains(&cover), "coverage {cover}");
        let border_empty = (0..w).all(|i| img.pixel(i, 0)[3] == 0 && img.pixel(i, h - 1)[3] == 0)
            && (0..h).all(|j| img.pixel(0, j)[3] == 0 && img.pixel(w - 1, j)[3] == 0);
        assert!(border_empty, "the object leaves the frame");
    }
}

/// Screen-space culling only skips primitives a pixel cannot see: views of the checkers
/// scene (including the sub-pixel rods) equal the brute-force render byte for byte.
#[test]
fn culling_changes_nothing() {
    let opts = SynthOptions {
        spp: Some(4),
        width: Some(64),
        height: Some(64),
        ..Default::default()
    };
    let scene = SynthScene::load("checkers", &opts).unwrap();
    let cams = scene.cameras(Split::Train);
    for (k, cam) in cams.iter().take(8).enumerate() {
        let a = scene.render_view(cam, k as u64, &no_progress());
        let b = scene.render_view_reference(cam, k as u64);
        assert!(a.data.chunks(4).any(|p| p[3] == 255));
        assert_eq!(a, b, "view {k}");
    }
}
