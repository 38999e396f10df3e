//! Tests of LLFF forward-facing captures end to end: `synth` writes the small `alcove`
//! scene (128×96, 1 spp) in the LLFF layout, `msnerf::data::llff` reads it, `prep` turns
//! it into NDC ray tables. The truths are independent of the code under test:
//! - the pose processing of docs/conventions.md, "LLFF captures" (axis reorder, rescale, recentre
//!   on the average pose) redone here in plain f64 from the `.npy` read with `ndarray_npy`;
//! - the synth cameras (`forward_cameras`) and scene geometry (`trace`): a surface point
//!   seen through a pixel must project back to that pixel and lie on its NDC ray;
//! - the PNGs on disk, read with the `image` crate;
//! - hand-made captures (poses written here, images drawn here) for the bad-input and
//!   crop cases, each error naming the file and what is wrong.

use glam::Vec3;
use image::RgbImage;
use msnerf::config::{load_scene, DatasetFormat};
use msnerf::data::llff::{self, read_poses_bounds, LlffOptions};
use msnerf::data::manifest::{RayTable, SplitManifest};
use msnerf::data::pyramid::DEFAULT_LEVELS;
use msnerf::stages::prep::{run, PrepOptions};
use msnerf::synth::{render_dataset, SynthOptions, SynthScene};
use ndarray::{Array1, Array2};
use std::path::{Path, PathBuf};

mod common;
use common::{temp_dir, TempDir};

// ------------------------------------------------------------------ small f64 algebra

type V3 = [f64; 3];

fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}
fn normalize(a: V3) -> V3 {
    scale(a, 1.0 / norm(a))
}

/// A rigid camera-to-world: rotation columns [x, y, z] (OpenGL: right, up, back) and centre.
#[derive(Clone, Copy, Debug)]
struct Pose {
    axes: [V3; 3],
    centre: V3,
}

impl Pose {
    /// World → this pose's frame: Rᵀ(p − c).
    fn to_local(self, p: V3) -> V3 {
        let q = sub(p, self.centre);
        self.axes.map(|a| dot(a, q))
    }
    /// inv(self) · other (both rigid).
    fn relative(&self, other: &Pose) -> Pose {
        Pose {
            axes: other.axes.map(|a| self.axes.map(|b| dot(b, a))),
            centre: self.to_local(other.centre),
        }
    }
}

/// The poses of a capture processed as docs/conventions.md ("LLFF captures") prescribes,
/// from the raw table.
struct Expected {
    /// Rescaled (not recentred) OpenGL poses.
    rescaled: Vec<Pose>,
    /// Rescaled and recentred: what the loader's frames must hold.
    c2w: Vec<Pose>,
    average: Pose,
    sc: f64,
    bounds: Vec<[f64; 2]>,
}

/// §9's average pose: mean centre, z = normalize(Σ z), up = Σ y, x = normalize(up × z),
/// y = normalize(z × x).
fn average_pose(poses: &[Pose]) -> Pose {
    let n = poses.len() as f64;
    let centre = scale(
        poses.iter().fold([0.0; 3], |s, p| add(s, p.centre)),
        1.0 / n,
    );
    let z = normalize(poses.iter().fold([0.0; 3], |s, p| add(s, p.axes[2])));
    let up = poses.iter().fold([0.0; 3], |s, p| add(s, p.axes[1]));
    let x = normalize(cross(up, z));
    let y = normalize(cross(z, x));
    Pose {
        axes: [x, y, z],
        centre,
    }
}

/// Reads `poses_bounds.npy` with ndarray_npy and applies §9: reorder [c1, −c0, c2],
/// sc = 1/(0.75·min near), translations and bounds × sc, recentre by inv(average).
fn expected_poses(pb: &Path) -> Expected {
    let table: Array2<f64> = ndarray_npy::read_npy(pb).unwrap();
    assert_eq!(table.ncols(), 17);
    let col = |row: usize, c: usize| [table[[row, c]], table[[row, 5 + c]], table[[row, 10 + c]]];
    let min_near = (0..table.nrows())
        .map(|i| table[[i, 15]])
        .fold(f64::INFINITY, f64::min);
    let sc = 1.0 / (0.75 * min_near);
    let rescaled: Vec<Pose> = (0..table.nrows())
        .map(|i| Pose {
            axes: [col(i, 1), scale(col(i, 0), -1.0), col(i, 2)],
            centre: scale(col(i, 3), sc),
        })
        .collect();
    let average = average_pose(&rescaled);
    let c2w = rescaled.iter().map(|p| average.relative(p)).collect();
    let bounds = (0..table.nrows())
        .map(|i| [table[[i, 15]] * sc, table[[i, 16]] * sc])
        .collect();
    Expected {
        rescaled,
        c2w,
        average,
        sc,
        bounds,
    }
}

/// A camera-to-world (glam) as a Pose.
fn pose_of(m: &glam::DMat4) -> Pose {
    let c = |k: usize| m.col(k).truncate().to_array();
    Pose {
        axes: [c(0), c(1), c(2)],
        centre: c(3),
    }
}

fn max_pose_diff(a: &Pose, b: &Pose) -> f64 {
    let mut worst: f64 = 0.0;
    for k in 0..3 {
        for r in 0..3 {
            worst = worst.max((a.axes[k][r] - b.axes[k][r]).abs());
        }
        worst = worst.max((a.centre[k] - b.centre[k]).abs());
    }
    worst
}

// ------------------------------------------------------------------ the alcove capture

const W_FULL: u32 = 128;
const H_FULL: u32 = 96;
const FACTOR: u32 = 4;
const N_VIEWS: usize = 24; // alcove's 6×4 grid

/// Focal of images/ from alcove's camera_angle_x = π/3: 0.5·W / tan(π/6).
fn focal_full() -> f64 {
    0.5 * W_FULL as f64 / (std::f64::consts::PI / 6.0).tan()
}

fn small_alcove() -> SynthScene {
    let o = SynthOptions {
        width: Some(W_FULL),
        height: Some(H_FULL),
        spp: Some(1),
        ..Default::default()
    };
    SynthScene::load("alcove", &o).unwrap()
}

/// Renders the small alcove capture into a fresh directory: (tmp, capture dir, scene).
fn alcove_capture(tag: &str) -> (TempDir, PathBuf, SynthScene) {
    let tmp = temp_dir(tag);
    let data = tmp.join("alcove");
    let scene = small_alcove();
    render_dataset(&scene, &data, &|_| {}).unwrap();
    (tmp, data, scene)
}

fn prep_options(data: &Path, out: &Path) -> PrepOptions {
    PrepOptions::new(data, out, &load_scene("alcove").unwrap())
}

/// The pixels of a PNG on disk, read with the `image` crate, as [0, 1].
fn png_rgb(path: &Path) -> (u32, u32, Vec<[f64; 3]>) {
    let img = image::open(path).unwrap().to_rgb8();
    let px = img
        .pixels()
        .map(|p| p.0.map(|v| v as f64 / 255.0))
        .collect();
    (img.width(), img.height(), px)
}

// ------------------------------------------------------------------ poses

#[test]
fn synth_writes_the_llff_rows_of_its_cameras() {
    let (_tmp, data, scene) = alcove_capture("rows");
    let cams = scene.forward_cameras().unwrap();
    assert_eq!(cams.len(), N_VIEWS);
    let pb = data.join("poses_bounds.npy");
    let table: Array2<f64> = ndarray_npy::read_npy(&pb).unwrap();
    assert_eq!(table.dim(), (N_VIEWS, 17));
    let read = read_poses_bounds(&pb).unwrap();
    assert_eq!(read.len(), N_VIEWS);
    for (i, cam) in cams.iter().enumerate() {
        let row = table.row(i);
        let m = cam.c2w.as_dmat4();
        let (x, y, z, t) = (
            m.x_axis.truncate(),
            m.y_axis.truncate(),
            m.z_axis.truncate(),
            m.w_axis.truncate(),
        );
        // LLFF stores [down, right, back] = [−y, x, z], then t, then (H, W, focal).
        for r in 0..3 {
            let want = [
                -y[r],
                x[r],
                z[r],
                t[r],
                [H_FULL as f64, W_FULL as f64, focal_full()][r],
            ];
            for c in 0..5 {
                let tol = if c == 4 { 1e-4 } else { 1e-6 };
                assert!(
                    (row[5 * r + c] - want[c]).abs() <= tol,
                    "view {i}: entry [{r}][{c}] = {}, want {}",
                    row[5 * r + c],
                    want[c]
                );
            }
        }
        // read_poses_bounds returns the table as stored.
        assert_eq!(read[i].to_row().to_vec(), row.to_vec(), "view {i}");
        // Bounds: the nearest and farthest surface depth through the pixel centres, measured
        // here as the camera-space depth of each hit point.
        let pose = Pose {
            axes: [x, y, z].map(|v| v.to_array()),
            centre: t.to_array(),
        };
        let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
        for j in 0..H_FULL {
            for k in 0..W_FULL {
                let (o, d) = cam.pixel_ray(k, j);
                let hit = scene.trace(o, d).expect("the capture fills the frame");
                let depth = -pose.to_local(hit.point.as_dvec3().to_array())[2];
                lo = lo.min(depth);
                hi = hi.max(depth);
            }
        }
        let (near, far) = (row[15], row[16]);
        assert!(
            (near - lo).abs() < 1e-4 * lo && (far - hi).abs() < 1e-4 * hi,
            "view {i}: bounds ({near}, {far}), measured ({lo}, {hi})"
        );
    }
}

#[test]
fn loader_poses_are_the_reference_processing_of_the_table() {
    let (_tmp, data, _scene) = alcove_capture("poses");
    let exp = expected_poses(&data.join("poses_bounds.npy"));
    let splits = llff::open(&data, &LlffOptions::default(), DEFAULT_LEVELS).unwrap();
    let mut seen = [false; N_VIEWS];
    for split in &splits {
        for f in &split.frames {
            let d = max_pose_diff(&pose_of(&f.c2w.as_dmat4()), &exp.c2w[f.index]);
            assert!(
                d < 1e-5,
                "{} frame {} ({}): c2w differs from the reference processing by {d:e}",
                split.split,
                f.index,
                f.name
            );
            seen[f.index] = true;
        }
    }
    assert!(seen.iter().all(|&s| s), "every view is in some split");

    // process_poses, in f64, against the same reference.
    let p = llff::process_poses(
        &read_poses_bounds(&data.join("poses_bounds.npy")).unwrap(),
        0.75,
    );
    assert!(
        (p.scale - exp.sc).abs() < 1e-12 * exp.sc,
        "scale {} vs {}",
        p.scale,
        exp.sc
    );
    for i in 0..N_VIEWS {
        let d = max_pose_diff(&pose_of(&p.c2w[i]), &exp.c2w[i]);
        assert!(d < 1e-6, "process_poses view {i}: {d:e}");
        assert!(
            (p.bounds[i][0] - exp.bounds[i][0]).abs() < 1e-12
                && (p.bounds[i][1] - exp.bounds[i][1]).abs() < 1e-12
        );
    }
    let avg = pose_of(&p.average);
    assert!(
        max_pose_diff(&avg, &exp.average) < 1e-6,
        "average pose {avg:?} vs {:?}",
        exp.average
    );
}

#[test]
fn reference_processing_gives_rigid_recentred_poses_with_near_bound_four_thirds() {
    // Properties of the test's own expectation (so the comparison above means something).
    let (_tmp, data, _scene) = alcove_capture("props");
    let exp = expected_poses(&data.join("poses_bounds.npy"));
    for (i, p) in exp.c2w.iter().enumerate() {
        for a in 0..3 {
            for b in 0..3 {
                let want = if a == b { 1.0 } else { 0.0 };
                assert!(
                    (dot(p.axes[a], p.axes[b]) - want).abs() < 1e-6,
                    "view {i}: axes {a}·{b}"
                );
            }
        }
        assert!(
            (dot(cross(p.axes[0], p.axes[1]), p.axes[2]) - 1.0).abs() < 1e-6,
            "view {i}: det"
        );
        // Forward-facing: every camera still looks roughly down −z.
        assert!(p.axes[2][2] > 0.95, "view {i}: z axis {:?}", p.axes[2]);
    }
    let avg = average_pose(&exp.c2w);
    assert!(
        norm(avg.centre) < 1e-9,
        "recentred mean centre {:?}",
        avg.centre
    );
    for (k, e) in [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
        .into_iter()
        .enumerate()
    {
        assert!(
            norm(sub(avg.axes[k], e)) < 1e-9,
            "recentred average axis {k} = {:?}",
            avg.axes[k]
        );
    }
    let nearest = exp
        .bounds
        .iter()
        .map(|b| b[0])
        .fold(f64::INFINITY, f64::min);
    assert!(
        (nearest - 1.0 / 0.75).abs() < 1e-12,
        "nearest rescaled bound {nearest}"
    );
    // Rescaling is a similarity: distances between camera centres scale by sc.
    let d_raw = norm(sub(exp.rescaled[0].centre, exp.rescaled[23].centre)) / exp.sc;
    let d_new = norm(sub(exp.c2w[0].centre, exp.c2w[23].centre));
    assert!((d_new - exp.sc * d_raw).abs() < 1e-9);
}

#[test]
fn loader_intrinsics_are_the_factor_4_images_and_ndc_of_the_reference_camera() {
    let (_tmp, data, _scene) = alcove_capture("intrinsics");
    let s = &llff::open(&data, &LlffOptions::default(), DEFAULT_LEVELS).unwrap()[0];
    let f = focal_full() / FACTOR as f64;
    assert_eq!(
        (s.width, s.height, s.shrink),
        (W_FULL / FACTOR, H_FULL / FACTOR, 1)
    );
    assert!(
        (s.focal as f64 - f).abs() < 1e-4,
        "focal {} vs {f}",
        s.focal
    );
    assert_eq!((s.cx, s.cy), (16.0, 12.0));
    assert_eq!(s.bounds, Some((0.0, 1.0)));
    assert!(s
        .frames
        .iter()
        .all(|fr| fr.image_path.parent().unwrap().ends_with("images_4")));
    let ndc = s.ndc.expect("forward-facing: NDC");
    // 2f/W = 1/tan(fov_x/2) = √3 for a 60° horizontal field of view; 2f/H = √3·W/H.
    let sx = 1.0 / (std::f64::consts::PI / 6.0).tan();
    assert!(
        (ndc.scale_x - sx).abs() < 1e-5
            && (ndc.scale_y - sx * 4.0 / 3.0).abs() < 1e-5
            && ndc.near == 1.0,
        "{ndc:?}"
    );
}

// ------------------------------------------------------------------ split

#[test]
fn every_eighth_view_is_test_and_val_is_test() {
    let (_tmp, data, _scene) = alcove_capture("split");
    let splits = llff::open(&data, &LlffOptions::default(), DEFAULT_LEVELS).unwrap();
    let names: Vec<&str> = splits.iter().map(|s| s.split.as_str()).collect();
    assert_eq!(names, ["train", "val", "test"]);
    let idx = |k: usize| splits[k].frames.iter().map(|f| f.index).collect::<Vec<_>>();
    let frame_names = |k: usize| {
        splits[k]
            .frames
            .iter()
            .map(|f| f.name.clone())
            .collect::<Vec<_>>()
    };
    assert_eq!(idx(2), [0, 8, 16]);
    assert_eq!(frame_names(2), ["000", "008", "016"]);
    assert_eq!(idx(1), idx(2));
    assert_eq!(frame_names(1), frame_names(2));
    let train: Vec<usize> = (0..N_VIEWS).filter(|i| i % 8 != 0).collect();
    assert_eq!(idx(0), train);
    assert_eq!(
        frame_names(0),
        train.iter().map(|i| format!("{i:03}")).collect::<Vec<_>>()
    );
    // Another hold-out.
    let s5 = llff::open(
        &data,
        &LlffOptions {
            hold: 5,
            ..Default::default()
        },
        DEFAULT_LEVELS,
    )
    .unwrap();
    assert_eq!(
        s5[2].frames.iter().map(|f| f.index).collect::<Vec<_>>(),
        [0, 5, 10, 15, 20]
    );
    assert_eq!(s5[0].len(), N_VIEWS - 5);
}

#[test]
fn images_are_matched_to_poses_in_file_name_order() {
    // Files created in reverse name order: the loader must still sort them by name.
    let tmp = temp_dir("order");
    let names = ["d", "c", "b", "a"];
    handmade_capture(&tmp, 4, 64, 48, &names);
    let s = llff::open(
        &tmp,
        &LlffOptions {
            factor: 1,
            ..Default::default()
        },
        DEFAULT_LEVELS,
    )
    .unwrap();
    assert_eq!(
        s[0].frames
            .iter()
            .map(|f| f.name.as_str())
            .collect::<Vec<_>>(),
        ["b", "c", "d"]
    );
    assert_eq!(
        s[2].frames
            .iter()
            .map(|f| f.name.as_str())
            .collect::<Vec<_>>(),
        ["a"]
    );
    // Pose k (translation x = 0.1·k, before recentring) goes with the k-th name.
    let xs: Vec<f64> = s[0].frames.iter().map(|f| f.c2w.w_axis.x as f64).collect();
    for w in xs.windows(2) {
        assert!(w[1] > w[0], "poses follow the file-name order: {xs:?}");
    }
}

// ------------------------------------------------------------------ a known point

#[test]
fn a_surface_point_projects_to_its_pixel_and_lies_on_its_ndc_ray() {
    let (tmp, data, scene) = alcove_capture("point");
    let cams = scene.forward_cameras().unwrap();
    let exp = expected_poses(&data.join("poses_bounds.npy"));
    let train = &llff::open(&data, &LlffOptions::default(), DEFAULT_LEVELS).unwrap()[0];
    let out = tmp.join("prepped");
    run(&prep_options(&data, &out)).unwrap();
    let dir = out.join("train");
    let m = SplitManifest::load(&dir).unwrap();
    let t = RayTable::load(&dir, &m).unwrap();
    let f = focal_full() / FACTOR as f64;
    let (w, h) = ((W_FULL / FACTOR) as f64, (H_FULL / FACTOR) as f64);
    let (sx, sy) = (2.0 * f / w, 2.0 * f / h);

    // The manifest records each image's recentred pose and per-level focal.
    for e in &m.images {
        let want = &exp.c2w[train.frames[e.image].index];
        for r in 0..3 {
            for c in 0..4 {
                let w = if c < 3 {
                    want.axes[c][r]
                } else {
                    want.centre[r]
                };
                assert!(
                    (e.c2w[r][c] as f64 - w).abs() < 1e-5,
                    "{} c2w[{r}][{c}] = {} vs {w}",
                    e.name,
                    e.c2w[r][c]
                );
            }
        }
        assert!(
            (e.focal as f64 - f / 2f64.powi(e.level as i32)).abs() < 1e-4,
            "{} level {}: focal {}",
            e.name,
            e.level,
            e.focal
        );
    }

    let mut checked = 0;
    for view in [1usize, 9, 23] {
        let k = train.frames.iter().position(|fr| fr.index == view).unwrap();
        let cam = train.camera(k);
        let entry = m
            .images
            .iter()
            .find(|e| e.image == k && e.level == 0)
            .unwrap();
        assert_eq!((entry.width, entry.height), (32, 24));
        for (x, y) in [(11u32, 7u32), (3, 20), (28, 2), (16, 12)] {
            // The synth camera's ray through the same point of the image (4× the pixel
            // coordinates at full resolution) hits the scene at P.
            let (u, v) = (x as f32 + 0.5, y as f32 + 0.5);
            let (o, d) = cams[view].ray_at(FACTOR as f32 * u, FACTOR as f32 * v);
            let hit = scene.trace(o, d).expect("the capture fills the frame");
            // P in the loader's world: scale by sc, then into the average pose's frame.
            let p = exp
                .average
                .to_local(scale(hit.point.as_dvec3().to_array(), exp.sc));
            let (pu, pv, depth) = cam
                .project(Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32))
                .expect("in front");
            assert!(
                (pu - u).abs() < 1e-3 && (pv - v).abs() < 1e-3,
                "view {view} pixel ({x}, {y}): P = {p:?} projects to ({pu}, {pv}), want ({u}, {v})"
            );
            assert!(
                depth > 1.0,
                "the point lies beyond the near plane (depth {depth})"
            );

            // Its ray in the tables: NDC, passing through the NDC image of P.
            let i = entry.ray_offset + (y * entry.width + x) as usize;
            let on = t.origins[i].map(|c| c as f64);
            let dn = t.directions[i].map(|c| c as f64);
            let q = [-sx * p[0] / p[2], -sy * p[1] / p[2], 1.0 + 2.0 / p[2]];
            let s = dot(sub(q, on), dn) / dot(dn, dn);
            let dist = norm(sub(q, add(on, scale(dn, s))));
            assert!(
                dist < 1e-4,
                "view {view} pixel ({x}, {y}): NDC image {q:?} is {dist:e} \
                 off the ray ({on:?}, {dn:?})"
            );
            assert!((0.0..=1.0).contains(&s), "NDC parameter {s}");
            // viewdirs: the world unit direction from the camera centre to P.
            let want = normalize(sub(p, exp.c2w[view].centre));
            let got = t.viewdirs[i].map(|c| c as f64);
            assert!(norm(sub(got, want)) < 1e-4, "viewdir {got:?} vs {want:?}");
            checked += 1;
        }
    }
    assert_eq!(checked, 12);
}

// ------------------------------------------------------------------ prep on the capture

#[test]
fn prep_writes_ndc_cylinder_tables_with_the_capture_pixels() {
    let (tmp, data, _scene) = alcove_capture("prep");
    let opts = prep_options(&data, &tmp.join("out"));
    assert_eq!(opts.format, DatasetFormat::Llff);
    run(&opts).unwrap();
    let dir = tmp.join("out").join("train");
    let m = SplitManifest::load(&dir).unwrap();
    let t = RayTable::load(&dir, &m).unwrap();
    let ndc = m.ndc.expect("manifest records the NDC projection");
    assert!(
        (ndc.scale_x - 3f64.sqrt()).abs() < 1e-5 && ndc.near == 1.0,
        "{ndc:?}"
    );
    assert_eq!(m.ray_shape, msnerf::data::camera::RayShape::Cylinder);
    assert_eq!((m.near, m.far), (0.0, 1.0));
    assert_eq!(m.images.len(), 21 * 4);
    assert!(t.near.iter().all(|&v| v == 0.0) && t.far.iter().all(|&v| v == 1.0));
    assert_eq!(t.viewdirs.len(), t.len());

    for e in &m.images {
        let rays = e.ray_offset..e.ray_offset + e.ray_count;
        // radius = s0 · 2/√12 (the cylinder of a pixel of width s0).
        for i in rays.clone() {
            let s0 = t.footprint[i][0] as f64;
            assert!(
                (t.radius[i] as f64 - s0 * 2.0 / 12f64.sqrt()).abs() < 1e-6 * s0,
                "ray {i}"
            );
        }
        let mean_s0 =
            rays.clone().map(|i| t.footprint[i][0] as f64).sum::<f64>() / e.ray_count as f64;
        // One pixel of a level of size w×h is 2/w of NDC x and 2/h of NDC y; the cameras are
        // near the reference one, so s0 is within a few percent of the mean of the two.
        let want = 0.5 * (2.0 / e.width as f64 + 2.0 / e.height as f64);
        assert!(
            (mean_s0 / want - 1.0).abs() < 0.05,
            "image {} level {}: mean s0 {mean_s0}, ~{want}",
            e.image,
            e.level
        );
        if e.level > 0 {
            let prev = m
                .images
                .iter()
                .find(|p| p.image == e.image && p.level == e.level - 1)
                .unwrap();
            let prev_s0 = (prev.ray_offset..prev.ray_offset + prev.ray_count)
                .map(|i| t.footprint[i][0] as f64)
                .sum::<f64>()
                / prev.ray_count as f64;
            let r = mean_s0 / prev_s0;
            assert!(
                (r - 2.0).abs() < 0.02,
                "image {} level {}: s0 ratio {r}",
                e.image,
                e.level
            );
        }
    }

    // Level-0 rgb = images_4/NNN.png / 255, pixel for pixel.
    for e in m.images.iter().filter(|e| e.level == 0).take(3) {
        let (w, h, px) = png_rgb(&data.join("images_4").join(format!("{}.png", e.name)));
        assert_eq!((w, h), (e.width, e.height));
        for (k, want) in px.iter().enumerate() {
            let got = t.rgb[e.ray_offset + k];
            for c in 0..3 {
                assert!(
                    (got[c] as f64 - want[c]).abs() < 1e-6,
                    "{} pixel {k}: {got:?} vs {want:?}",
                    e.name
                );
            }
        }
    }

    // Without images_4/ prep shrinks images/ itself (linear-light area average, as synth
    // did): the same targets within one 8-bit step.
    std::fs::remove_dir_all(data.join("images_4")).unwrap();
    let shrunk = llff::open(&data, &LlffOptions::default(), DEFAULT_LEVELS).unwrap();
    assert_eq!(
        (shrunk[0].shrink, shrunk[0].width, shrunk[0].height),
        (4, 32, 24)
    );
    run(&prep_options(&data, &tmp.join("out2"))).unwrap();
    let dir2 = tmp.join("out2").join("train");
    let m2 = SplitManifest::load(&dir2).unwrap();
    let t2 = RayTable::load(&dir2, &m2).unwrap();
    assert_eq!(t2.len(), t.len());
    let mut worst: f64 = 0.0;
    for e in m.images.iter().filter(|e| e.level == 0) {
        for i in e.ray_offset..e.ray_offset + e.ray_count {
            for c in 0..3 {
                worst = worst.max((t.rgb[i][c] as f64 - t2.rgb[i][c] as f64).abs());
            }
            assert_eq!(t.origins[i], t2.origins[i], "same rays either way");
        }
    }
    assert!(
        worst <= 1.0 / 255.0 + 1e-6,
        "level-0 rgb differs by {worst} (> 1/255)"
    );
}

// ------------------------------------------------------------------ hand-made captures

/// Writes a valid capture by hand: `images/<name>.png` (w×h, a gradient per image) and
/// `poses_bounds.npy` for n reference-orientation cameras, row k at x = 0.1·k (row k
/// belongs to the k-th image in file-name order), hwf = (h, w, 0.8·w), bounds (2, 10).
fn handmade_capture(dir: &Path, n: usize, w: u32, h: u32, names: &[&str]) {
    let img_dir = dir.join("images");
    std::fs::create_dir_all(&img_dir).unwrap();
    for (k, name) in names.iter().enumerate().take(n) {
        let img = RgbImage::from_fn(w, h, |x, y| {
            image::Rgb([(x * 255 / w) as u8, (y * 255 / h) as u8, (k * 40) as u8])
        });
        img.save(img_dir.join(format!("{name}.png"))).unwrap();
    }
    let mut rows = Vec::new();
    for k in 0..n {
        // OpenGL identity rotation in LLFF's [down, right, back] columns: [−y, x, z].
        let (tx, hh, ww, f) = (0.1 * k as f64, h as f64, w as f64, 0.8 * w as f64);
        rows.extend([
            0.0, 1.0, 0.0, tx, hh, -1.0, 0.0, 0.0, 0.0, ww, 0.0, 0.0, 1.0, 0.0, f, 2.0, 10.0,
        ]);
    }
    ndarray_npy::write_npy(
        dir.join("poses_bounds.npy"),
        &Array2::from_shape_vec((n, 17), rows).unwrap(),
    )
    .unwrap();
}

const NAMES: [&str; 4] = ["000", "001", "002", "003"];

fn open_err(dir: &Path, factor: u32) -> String {
    let e = llff::open(
        dir,
        &LlffOptions {
            factor,
            ..Default::default()
        },
        DEFAULT_LEVELS,
    )
    .expect_err("a bad capture must be refused");
    format!("{e:#}")
}

fn rewrite_table(dir: &Path, edit: impl FnOnce(&mut Array2<f64>)) {
    let pb = dir.join("poses_bounds.npy");
    let mut t: Array2<f64> = ndarray_npy::read_npy(&pb).unwrap();
    edit(&mut t);
    ndarray_npy::write_npy(&pb, &t).unwrap();
}

#[test]
fn a_handmade_capture_opens() {
    let tmp = temp_dir("good");
    handmade_capture(&tmp, 4, 64, 48, &NAMES);
    let s = llff::open(
        &tmp,
        &LlffOptions {
            factor: 1,
            ..Default::default()
        },
        DEFAULT_LEVELS,
    )
    .unwrap();
    assert_eq!(
        (s[0].width, s[0].height, s[0].focal, s[0].len(), s[2].len()),
        (64, 48, 51.2, 3, 1)
    );
}

#[test]
fn poses_bounds_with_16_columns() {
    let tmp = temp_dir("cols16");
    handmade_capture(&tmp, 4, 64, 48, &NAMES);
    ndarray_npy::write_npy(tmp.join("poses_bounds.npy"), &Array2::<f64>::zeros((4, 16))).unwrap();
    let e = open_err(&tmp, 1);
    assert!(
        e.contains("poses_bounds.npy") && e.contains("[4, 16]") && e.contains("[N, 17]"),
        "{e}"
    );
}

#[test]
fn poses_bounds_one_dimensional() {
    let tmp = temp_dir("oned");
    handmade_capture(&tmp, 4, 64, 48, &NAMES);
    ndarray_npy::write_npy(tmp.join("poses_bounds.npy"), &Array1::<f64>::zeros(68)).unwrap();
    let e = open_err(&tmp, 1);
    assert!(
        e.contains("poses_bounds.npy") && e.contains("[68]") && e.contains("[N, 17]"),
        "{e}"
    );
}

#[test]
fn image_count_not_matching_poses() {
    let tmp = temp_dir("count");
    handmade_capture(&tmp, 4, 64, 48, &NAMES);
    std::fs::remove_file(tmp.join("images").join("002.png")).unwrap();
    let e = open_err(&tmp, 1);
    assert!(
        e.contains("images")
            && e.contains("3 images")
            && e.contains("4 poses")
            && e.contains("poses_bounds.npy"),
        "{e}"
    );
}

#[test]
fn missing_image_folders() {
    let tmp = temp_dir("noimages");
    handmade_capture(&tmp, 4, 64, 48, &NAMES);
    std::fs::remove_dir_all(tmp.join("images")).unwrap();
    let e = open_err(&tmp, 4);
    assert!(
        e.contains("images_4/") && e.contains("images/") && e.contains("found"),
        "{e}"
    );
    let e = open_err(&tmp, 1);
    assert!(e.contains("images/") && e.contains("not found"), "{e}");
}

#[test]
fn missing_poses_bounds() {
    let tmp = temp_dir("nopb");
    handmade_capture(&tmp, 4, 64, 48, &NAMES);
    std::fs::remove_file(tmp.join("poses_bounds.npy")).unwrap();
    let e = open_err(&tmp, 1);
    assert!(
        e.contains("poses_bounds.npy") && e.contains("no such file"),
        "{e}"
    );
    // prep reports the same, before writing anything.
    let out = tmp.join("out");
    let mut o = prep_options(&tmp, &out);
    o.llff.factor = 1;
    let e = format!("{:#}", run(&o).expect_err("refused"));
    assert!(
        e.contains("poses_bounds.npy") && e.contains("no such file"),
        "{e}"
    );
    assert!(!out.exists(), "nothing written");
}

#[test]
fn nan_in_the_poses() {
    let tmp = temp_dir("nan");
    handmade_capture(&tmp, 4, 64, 48, &NAMES);
    rewrite_table(&tmp, |t| t[[1, 3]] = f64::NAN);
    let e = open_err(&tmp, 1);
    assert!(
        e.contains("poses_bounds.npy") && e.contains("row 1, column 3") && e.contains("finite"),
        "{e}"
    );
}

#[test]
fn bounds_near_not_below_far() {
    let tmp = temp_dir("bounds");
    handmade_capture(&tmp, 4, 64, 48, &NAMES);
    for (near, far) in [(5.0, 5.0), (6.0, 3.0), (0.0, 3.0), (-1.0, 3.0)] {
        rewrite_table(&tmp, |t| {
            t[[2, 15]] = near;
            t[[2, 16]] = far;
        });
        let e = open_err(&tmp, 1);
        assert!(
            e.contains("poses_bounds.npy")
                && e.contains("row 2")
                && e.contains("bounds")
                && e.contains("near < far"),
            "({near}, {far}): {e}"
        );
    }
}

#[test]
fn non_rigid_rotation() {
    let tmp = temp_dir("rigid");
    handmade_capture(&tmp, 4, 64, 48, &NAMES);
    // A scaled rotation (all three columns × 1.1).
    rewrite_table(&tmp, |t| {
        for c in [0, 1, 2, 5, 6, 7, 10, 11, 12] {
            t[[0, c]] *= 1.1;
        }
    });
    let e = open_err(&tmp, 1);
    assert!(
        e.contains("poses_bounds.npy")
            && e.contains("row 0")
            && e.contains("rigid")
            && e.contains("orthonormal"),
        "{e}"
    );
    // A reflection: one column negated.
    handmade_capture(&tmp, 4, 64, 48, &NAMES);
    rewrite_table(&tmp, |t| {
        for c in [2, 7, 12] {
            t[[3, c]] = -t[[3, c]];
        }
    });
    let e = open_err(&tmp, 1);
    assert!(
        e.contains("poses_bounds.npy") && e.contains("row 3") && e.contains("determinant"),
        "{e}"
    );
}

#[test]
fn sizes_are_cropped_at_right_and_bottom_keeping_the_principal_point() {
    let tmp = temp_dir("crop");
    handmade_capture(&tmp, 4, 100, 60, &NAMES);
    let s = &llff::open(
        &tmp,
        &LlffOptions {
            factor: 1,
            ..Default::default()
        },
        DEFAULT_LEVELS,
    )
    .unwrap()[0];
    assert_eq!(
        (s.width, s.height),
        (96, 56),
        "cropped to multiples of 8 for 4 levels"
    );
    assert_eq!(
        (s.cx, s.cy),
        (50.0, 30.0),
        "principal point of the uncropped image"
    );
    assert_eq!(s.focal, 80.0);
    let img = s.load_image(0).unwrap();
    assert_eq!((img.width, img.height), (96, 56));
    // The kept pixels are the top-left 96×56 of the file.
    let (w, _, px) = png_rgb(&s.frames[0].image_path);
    for (x, y) in [(0u32, 0u32), (95, 0), (0, 55), (95, 55), (47, 31)] {
        let got = img.pixels[(y * 96 + x) as usize];
        let want = px[(y * w + x) as usize];
        for c in 0..3 {
            assert!(
                (got[c] as f64 - want[c]).abs() < 1e-6,
                "pixel ({x}, {y}): {got:?} vs {want:?}"
            );
        }
    }
    // The camera still maps the image centre of the original frame to its optical axis.
    let cam = s.camera(0);
    let (_, d) = cam.ray_at(50.0, 30.0);
    let axis = cam.c2w.z_axis.truncate();
    assert!(
        (d.normalize() + axis).length() < 1e-6,
        "ray through (cx, cy) {d:?} is the optical axis {axis:?}"
    );
}

#[test]
fn float32_poses_bounds_are_read_like_float64() {
    let tmp = temp_dir("f32");
    handmade_capture(&tmp, 4, 64, 48, &NAMES);
    let pb = tmp.join("poses_bounds.npy");
    let want = read_poses_bounds(&pb).unwrap();
    let t: Array2<f64> = ndarray_npy::read_npy(&pb).unwrap();
    ndarray_npy::write_npy(&pb, &t.mapv(|v| v as f32)).unwrap();
    let got = read_poses_bounds(&pb).unwrap();
    for (a, b) in got.iter().zip(&want) {
        for (x, y) in a.to_row().iter().zip(b.to_row()) {
            assert!((x - y).abs() < 1e-6 * (1.0 + y.abs()), "{x} vs {y}");
        }
    }
}

#[test]
fn empty_or_integer_poses_bounds() {
    let tmp = temp_dir("dtype");
    handmade_capture(&tmp, 4, 64, 48, &NAMES);
    ndarray_npy::write_npy(tmp.join("poses_bounds.npy"), &Array2::<f64>::zeros((0, 17))).unwrap();
    let e = open_err(&tmp, 1);
    assert!(
        e.contains("poses_bounds.npy") && e.contains("no poses"),
        "{e}"
    );
    ndarray_npy::write_npy(tmp.join("poses_bounds.npy"), &Array2::<i64>::zeros((4, 17))).unwrap();
    let e = open_err(&tmp, 1);
    assert!(
        e.contains("poses_bounds.npy") && e.contains("dtype") && e.contains("float64"),
        "{e}"
    );
}

#[test]
fn a_hold_out_leaving_no_training_views_is_refused() {
    let tmp = temp_dir("hold");
    handmade_capture(&tmp, 4, 64, 48, &NAMES);
    let e = format!(
        "{:#}",
        llff::open(
            &tmp,
            &LlffOptions {
                factor: 1,
                hold: 1,
                ..Default::default()
            },
            DEFAULT_LEVELS
        )
        .expect_err("refused")
    );
    assert!(
        e.contains("poses_bounds.npy") && e.contains("none for training"),
        "{e}"
    );
}

#[test]
fn without_ndc_rays_span_0_9_near_to_far() {
    // nerf-pytorch's no_ndc bounds: [0.9·min near, max far] of the rescaled bounds.
    let (_tmp, data, _scene) = alcove_capture("nondc");
    let exp = expected_poses(&data.join("poses_bounds.npy"));
    let s = &llff::open(
        &data,
        &LlffOptions {
            ndc: false,
            ..Default::default()
        },
        DEFAULT_LEVELS,
    )
    .unwrap()[0];
    assert!(s.ndc.is_none());
    let near = 0.9
        * exp
            .bounds
            .iter()
            .map(|b| b[0])
            .fold(f64::INFINITY, f64::min);
    let far = exp.bounds.iter().map(|b| b[1]).fold(0.0, f64::max);
    let (n, f) = s.bounds.unwrap();
    assert!(
        (n as f64 - near).abs() < 1e-5 && (near - 1.2).abs() < 1e-12,
        "near {n} vs {near}"
    );
    assert!((f as f64 - far).abs() < 1e-5 * far, "far {f} vs {far}");
}

#[test]
fn prep_refuses_a_camera_facing_away_from_the_scene() {
    // Row 3 turned 180° about y (looking down +z): its rays cannot be mapped to NDC.
    let tmp = temp_dir("away");
    handmade_capture(&tmp, 4, 64, 48, &NAMES);
    rewrite_table(&tmp, |t| {
        // OpenGL x → −x, z → −z; LLFF columns [−y, x, z]: negate columns 1 and 2.
        for c in [1, 2, 6, 7, 11, 12] {
            t[[3, c]] = -t[[3, c]];
        }
    });
    let out = tmp.join("out");
    let mut o = prep_options(&tmp, &out);
    o.llff.factor = 1;
    let e = format!("{:#}", run(&o).expect_err("refused"));
    assert!(
        e.contains("poses_bounds.npy")
            && e.contains("003")
            && e.contains("NDC")
            && e.contains("head into the scene"),
        "{e}"
    );
    assert!(
        !out.join("train").join("manifest.json").exists(),
        "no manifest for a failed split"
    );
}
