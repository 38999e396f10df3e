//! Tests of `msnerf::method::inputs` for `scale_log`: the footprint input log₂(s / s_ref) moves by
//! exactly one unit per pyramid level for a fixed 3-D point, and is the same at two image sizes for
//! the same relative footprint (where the study's s = t/f differs by the ratio of the focal
//! lengths).

use msnerf::config::load_preset;
use msnerf::data::manifest::RayTable;
use msnerf::field::encoding::{log_footprint_encoding, safe_log_footprint};
use msnerf::method::{Method, ScaleInput};
use msnerf::ray::batch::RayBatch;
use msnerf::ray::sampling::Samples;
use msnerf::ray::volume::Spacing;

/// Training rays of a Blender-like camera with focal `f` at full resolution: the
/// footprint (0, 1/f_j) of every level j, near 2.
fn table(f: f32) -> RayTable {
    let mut t = RayTable::default();
    for j in 0..4u8 {
        let fj = f / (1u32 << j) as f32;
        t.footprint.push([0.0, 1.0 / fj]);
        t.near.push(2.0);
        t.far.push(6.0);
        t.level.push(j);
        t.origins.push([0.0, 0.0, 4.0]);
        t.directions.push([0.0, 0.0, -1.0]);
        t.radius.push(1.0 / (3f32.sqrt() * fj));
    }
    t
}

fn scale_log(table: &RayTable) -> Method {
    let m = Method::load("scale_log", &load_preset("cpu").unwrap()).unwrap();
    m.with_footprint_reference(table).unwrap()
}

/// The footprint features of one sample at depth `t` on ray `r` of `table`.
fn footprint_features(m: &Method, table: &RayTable, r: usize, t: f32) -> Vec<f32> {
    let batch = RayBatch::slice(table, r..r + 1);
    let samples = Samples {
        per_ray: 1,
        t: vec![t],
        spacing: Spacing::Points,
    };
    let (x, _, n) = m
        .encoding()
        .features(msnerf::field::SampleGeometry::new(&batch, &samples));
    assert_eq!(n, 1);
    let w = m.position_features();
    x[w - m.scale_features()..w].to_vec()
}

#[test]
fn one_unit_per_level_for_a_fixed_point() {
    let f = 1111.111f32;
    let tab = table(f);
    let m = scale_log(&tab);
    let ScaleInput::Log { bands, reference } = m.scale else {
        panic!("scale_log resolves to Log")
    };
    // s_ref is the footprint of a full-resolution pixel at the near bound: 2/f.
    assert!((reference as f64 - 2.0 / f as f64).abs() <= 1e-6 * reference as f64);
    // A point at depth 3.7 seen from the same camera at every level: x_j = x_0 + j.
    let t = 3.7f32;
    let x0 = safe_log_footprint(t / f, reference);
    assert!((x0 as f64 - (3.7f64 / 2.0).log2()).abs() < 1e-6);
    for j in 0..4 {
        let xj = safe_log_footprint(t * (1u32 << j) as f32 / f, reference);
        assert!(
            (xj - (x0 + j as f32)).abs() <= 1e-6,
            "level {j}: x = {xj}, x0 + j = {}",
            x0 + j as f32
        );
        let mut want = vec![0f32; 2 * bands];
        log_footprint_encoding(x0 + j as f32, bands, &mut want);
        let got = footprint_features(&m, &tab, j, t);
        for (g, w) in got.iter().zip(&want) {
            assert!(
                (g - w).abs() <= 1e-6,
                "level {j}: features {got:?} vs {want:?}"
            );
        }
    }
}

#[test]
fn the_same_relative_footprint_gives_the_same_input_at_two_image_sizes() {
    // lego's camera at 128 and at 800 px: s = t/f differs by 6.25×, x does not.
    let (small, large) = (table(177.777_77), table(1111.111));
    let (ms, ml) = (scale_log(&small), scale_log(&large));
    for j in 0..4 {
        for t in [2.0f32, 3.1, 4.0, 5.9] {
            let (a, b) = (
                footprint_features(&ms, &small, j, t),
                footprint_features(&ml, &large, j, t),
            );
            for (x, y) in a.iter().zip(&b) {
                assert!(
                    (x - y).abs() <= 1e-6,
                    "level {j}, depth {t}: {a:?} vs {b:?}"
                );
            }
        }
    }
    // While scale_pe's input, s itself, is 6.25× apart.
    let pe = Method::load("scale_pe", &load_preset("cpu").unwrap()).unwrap();
    let (a, b) = (
        footprint_features(&pe, &small, 3, 6.0),
        footprint_features(&pe, &large, 3, 6.0),
    );
    assert!(
        a.iter().zip(&b).any(|(x, y)| (x - y).abs() > 0.1),
        "{a:?} vs {b:?}"
    );
}

#[test]
fn the_log_footprint_guard_keeps_zero_and_nan_finite() {
    for s in [0.0f32, -1.0, f32::NAN, 1e-30] {
        let x = safe_log_footprint(s, 1e-3);
        assert!(x.is_finite() && x >= -16.0, "s = {s}: x = {x}");
    }
    assert_eq!(safe_log_footprint(1e-3, 1e-3), 0.0);
    assert_eq!(safe_log_footprint(0.5, 0.0625), 3.0);
}
