//! The pyramid against independent truths: brute-force f64 block means (exact mode), the
//! recipe of docs/conventions.md ("Multiscale pyramid") written out here and numpy's own
//! output (mipnerf mode), level alignment of the baked rays, and the loss multipliers.

// Test code: reference values are printed to full precision, parallel arrays share one
// index, and table-driven cases are tuples.
#![allow(
    clippy::excessive_precision,
    clippy::needless_range_loop,
    clippy::type_complexity
)]

use msnerf::config::{load_scene, Background};
use msnerf::data::manifest::{RayTable, SplitManifest};
use msnerf::data::pyramid::{self, build, Mode};
use msnerf::io::image::RgbaImage;
use rand::{Rng, SeedableRng};

mod common;
use common::fixture::{write_split, FixtureSpec};
use common::temp_dir;

/// An 8-bit image from codes, as `read_png` would return it.
fn image_from_codes(w: u32, h: u32, codes: &[[u8; 4]]) -> RgbaImage {
    RgbaImage {
        width: w,
        height: h,
        pixels: codes.iter().map(|p| p.map(|v| v as f32 / 255.0)).collect(),
        bit_depth: 8,
        had_alpha: true,
    }
}

/// Random codes: a third of the pixels transparent, a third opaque, a third partial.
fn random_codes(w: u32, h: u32, seed: u64) -> Vec<[u8; 4]> {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    (0..w * h)
        .map(|_| {
            let a = match rng.gen_range(0..3) {
                0 => 0,
                1 => 255,
                _ => rng.gen_range(1..255),
            };
            [rng.gen(), rng.gen(), rng.gen(), a]
        })
        .collect()
}

fn s2l(c: f64) -> f64 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

fn l2s(l: f64) -> f64 {
    if l <= 0.0031308 {
        12.92 * l
    } else {
        1.055 * l.powf(1.0 / 2.4) - 0.055
    }
}

/// Exact mode by brute force: f64 means over each 2^j×2^j block of the full image.
fn brute_exact(w: usize, codes: &[[u8; 4]], h: usize, j: u32, bg: Option<f64>) -> Vec<[u8; 3]> {
    let k = 1usize << j;
    let mut out = Vec::new();
    for by in 0..h / k {
        for bx in 0..w / k {
            let (mut p, mut s, mut a) = ([0f64; 3], [0f64; 3], 0f64);
            for y in by * k..(by + 1) * k {
                for x in bx * k..(bx + 1) * k {
                    let c = codes[y * w + x];
                    let al = c[3] as f64 / 255.0;
                    for ch in 0..3 {
                        let lin = s2l(c[ch] as f64 / 255.0);
                        p[ch] += lin * al;
                        s[ch] += lin;
                    }
                    a += al;
                }
            }
            let n = (k * k) as f64;
            let (a, p, s) = (a / n, p.map(|v| v / n), s.map(|v| v / n));
            let c = |ch: usize| match bg {
                Some(b) => p[ch] + b * (1.0 - a),
                None if a > 0.0 => p[ch] / a,
                None => s[ch],
            };
            out.push([0, 1, 2].map(|ch| (l2s(c(ch).clamp(0.0, 1.0)) * 255.0).round() as u8));
        }
    }
    out
}

#[test]
fn exact_mode_equals_brute_force_block_means() {
    for (seed, (w, h)) in [(16u32, 16u32), (24, 8), (8, 40)].into_iter().enumerate() {
        let codes = random_codes(w, h, seed as u64);
        let img = image_from_codes(w, h, &codes);
        for (bg, bgl) in [
            (Background::White, Some(1.0)),
            (Background::Black, Some(0.0)),
            (Background::None, None),
        ] {
            let levels = build(&img, 4, Mode::Exact, bg).unwrap();
            assert_eq!(levels.len(), 4);
            for lv in &levels {
                let want = brute_exact(w as usize, &codes, h as usize, lv.level, bgl);
                assert_eq!(
                    (lv.width, lv.height, lv.channels),
                    (w >> lv.level, h >> lv.level, 3)
                );
                let got: Vec<[u8; 3]> = lv.bytes.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
                assert_eq!(got, want, "{w}×{h} {bg:?} level {}", lv.level);
                let rgb: Vec<[f32; 3]> = want.iter().map(|q| q.map(|v| v as f32 / 255.0)).collect();
                assert_eq!(lv.rgb, rgb);
            }
        }
    }
}

#[test]
fn exact_mode_level0_of_opaque_images_round_trips_every_code() {
    let codes: Vec<[u8; 4]> = (0..256)
        .map(|k| [k as u8, 255 - k as u8, (k * 7 % 256) as u8, 255])
        .collect();
    let img = image_from_codes(16, 16, &codes);
    for bg in [Background::White, Background::Black, Background::None] {
        let l0 = &build(&img, 1, Mode::Exact, bg).unwrap()[0];
        let want: Vec<u8> = codes.iter().flat_map(|c| [c[0], c[1], c[2]]).collect();
        assert_eq!(l0.bytes, want);
    }
}

/// Mip-NeRF's recipe (docs/conventions.md, "Multiscale pyramid"), written out: f32 RGBA/255, each
/// level the 2×2 mean of the previous float level (numpy's order: ((a00 + a01) + a10) + a11, / 4),
/// saved as uint8 by truncation; the loader composites the quantised level: rgb·a + bg·(1 − a).
fn recipe_mipnerf(
    w: usize,
    h: usize,
    codes: &[[u8; 4]],
    levels: u32,
    bg: Option<f32>,
) -> Vec<(Vec<u8>, Vec<[f32; 3]>)> {
    let mut img: Vec<[f32; 4]> = codes.iter().map(|p| p.map(|v| v as f32 / 255.0)).collect();
    let (mut w, mut h) = (w, h);
    let mut out = Vec::new();
    for j in 0..levels {
        if j > 0 {
            let mut next = Vec::with_capacity(w * h / 4);
            for y in 0..h / 2 {
                for x in 0..w / 2 {
                    let at = |dy: usize, dx: usize| img[(2 * y + dy) * w + 2 * x + dx];
                    let mut v = [0f32; 4];
                    for c in 0..4 {
                        v[c] = (((at(0, 0)[c] + at(0, 1)[c]) + at(1, 0)[c]) + at(1, 1)[c]) / 4.0;
                    }
                    next.push(v);
                }
            }
            img = next;
            w /= 2;
            h /= 2;
        }
        let q: Vec<u8> = img
            .iter()
            .flat_map(|p| p.map(|v| (v * 255.0).floor() as u8))
            .collect();
        let rgb = q
            .chunks(4)
            .map(|p| {
                let f = [p[0], p[1], p[2], p[3]].map(|v| v as f32 / 255.0);
                [0, 1, 2].map(|c| match bg {
                    Some(b) => f[c] * f[3] + b * (1.0 - f[3]),
                    None => f[c],
                })
            })
            .collect();
        out.push((q, rgb));
    }
    out
}

#[test]
fn mipnerf_mode_equals_the_reference_recipe() {
    for (seed, (w, h)) in [(16u32, 16u32), (32, 8), (8, 24)].into_iter().enumerate() {
        let codes = random_codes(w, h, 100 + seed as u64);
        let img = image_from_codes(w, h, &codes);
        for (bg, b) in [
            (Background::White, Some(1.0)),
            (Background::Black, Some(0.0)),
            (Background::None, None),
        ] {
            let got = build(&img, 4, Mode::Mipnerf, bg).unwrap();
            let want = recipe_mipnerf(w as usize, h as usize, &codes, 4, b);
            for (lv, (q, rgb)) in got.iter().zip(&want) {
                assert_eq!(lv.channels, 4);
                assert_eq!(&lv.bytes, q, "{w}×{h} level {}", lv.level);
                assert_eq!(&lv.rgb, rgb, "{w}×{h} {bg:?} level {}", lv.level);
            }
            // The float levels are the exact area means of the original (straight RGBA,
            // sRGB-encoded): flooring them in f64 agrees to within one code, almost always exactly.
            let (mut n, mut same) = (0, 0);
            for lv in &got {
                let k = 1usize << lv.level;
                for (idx, q) in lv.bytes.iter().enumerate() {
                    let (px, c) = (idx / 4, idx % 4);
                    let (bx, by) = (px % lv.width as usize, px / lv.width as usize);
                    let mut s = 0f64;
                    for y in by * k..(by + 1) * k {
                        for x in bx * k..(bx + 1) * k {
                            s += codes[y * w as usize + x][c] as f64;
                        }
                    }
                    let exact = (s / (k * k) as f64).floor() as i32;
                    assert!((exact - *q as i32).abs() <= 1);
                    n += 1;
                    same += (exact == *q as i32) as usize;
                }
            }
            assert!(same * 100 >= n * 99, "{same}/{n}");
        }
    }
}

#[test]
fn mipnerf_mode_matches_numpy_output() {
    // Generated with numpy 2.4 running the convert_blender_data.py recipe (np.float32 / 255,
    // np.mean over 2×2 blocks, (img * 255).astype(np.uint8)) on a 32×32 RGBA image with
    // codes = top byte of (i · 2654435761) mod 2^32, i the flat RGBA index. At this size
    // a different summation order of the 2×2 mean changes 16 (or more) of the bytes.
    let codes: Vec<[u8; 4]> = (0..1024u64)
        .map(|p| [0, 1, 2, 3].map(|c| ((((4 * p + c) * 2_654_435_761) & 0xffff_ffff) >> 24) as u8))
        .collect();
    assert_eq!(&codes[0..2], &[[0, 158, 60, 218], [120, 23, 181, 83]]);
    let d1 = concat!(
        "496886a47b597896ad8b69879e7d5b7990af4d6b82a07e5d7492708e6684a280\
         577594b2896785a47b597795ac4b69879e7c5b79906e8c6b82a07e5c7392b04e",
        "819f7d5b7391af4d6482a17f56749271886684a27a587694ab8968869d7b5978\
         8fad4b69809f7d5b72906f8d6482a07f567492b0876684a279577694ab896785",
        "78577593aa8866859c7a58768eac8a687f9d7c5a718fad4c63819f7d5473916f\
         866483a178567492aa8866849b7a58768dab4a687f9d7b5a718fad8b62819f7d",
        "708eac8a62809e7c537190ae856381a077557391a88765839a7857758caa8867\
         7e9c7a586f8eac4a617f9e7c53718fad8563819f76557391a88664839a785674",
        "a7856482997755748ba987657c9b79576e8cab89607e9c7b52708eac8362809e\
         75537290a7856382997755738aa987657c9a79576e8caa88607e9c7a516f8eac",
        "5f7d9b79506f8dab82607f9d7452708ea68462809776547289a786647b997756\
         6d8ba9875e7d9b79906e8dab82607e9cb452708ea58362809775537289a78563",
        "9674537188a684637a9876546b8aa8865d7b9a784f6d8baa815f7d9b72516f8d\
         a482617f96b4527088a68462799876546b89a7865d7b99778e6d8ba9805e7d9b",
        "8e6c8aa87f5e7c9ab14f6e8ca3815f7e9573516f86a583617896b5536a88a684\
         5c7a98764d6c8aa87f5d7b9a718f6d8ba2815f7d94b2516f86a4826178967452",
        "85a38260779573526987a5835a7997758c6a89a77e5c7a98b04e6c8aa1805e7c\
         93718f6e85a3815f7795b3516886a5835a7896754c6a88a67d5c7a986f8d6c8a",
        "7d5b79976e8d6b89a07e5d7b92b04e6c84a2805e759472906785a382597795b3\
         8a6987a57c5a7997ae4c6a89a07e5c7a91708e6c83a1805e7593b1506785a381",
        "7492b14f6684a28158769472896886a47b597796ad8b69879e7d5b7990ae4d6b\
         82a07e5d7492708e6584a280577594b2896785a47b597795ac4b69879e7c5b79",
        "ac4a68869d7c5a788fad8b6a819f7d5b7391af4d6482a17f56749271886684a2\
         79587694ab8968869d7b59788fad4b69809f7d5b72906f8d6482a07f567492b0",
        "6381a07e557391af866583a178567593aa8866859c7a58768dac8a687f9d7c5a\
         718fad4c63819f7d5473916f866483a178567492aa8866849b7a58768dab4a68",
        "9a7957758caa89677e9c7a59708eac8a61809e7c537190ae856381a077557391\
         a88765839a7857758caa88677e9c7a586f8eac4a617f9e7c53718fad8563819f",
        "52708ead8462809e75547290a7856482997755748ba987657c9b79576e8caa89\
         607e9c7b52708eac8362809e75537290a7856381997755738aa987657c9a7857",
        "89a886647b9978566d8ba9885f7d9b79506f8dab82607f9d7452708ea6846280\
         9776547289a786647b9977556d8ba9875e7d9b79906e8cab82607e9cb452708e",
    );
    let d2 = concat!(
        "6e7c8a7981807e7c8583717f888775837c8a78867f6e7c8a83717f8d86848371\
         7d7b8987807f7d8b8482806f778684727b7987757e7c7b8982806e7c85838280",
        "7c7a78877f7e7c7a83817f7d768483817a7886848d7b7a88917f7d7b7482817f\
         8b7977858e7d7b7972807e7c75739280798775837c8a79777f8e7c7a8381807e",
        "7a8876747d8b7a78817f7d8b8472818f887684828b7988766f7d8b7972808e7d\
         897785737c8a8977807e8c7a8381707e878573817a8876857e7c7a88816f7d8c",
        "788684827b7988867f7d7b8982807f7d86848270798785747c7b8977807e6c8b\
         778583817a7887857e7c7a88817f7d7c7483817f787684838b7a78868f7d7b7a",
    );
    let d3 = "7b7d848282847a797d7b7d84847e7c7f857b7980787e847f7f817b8282847e7c\
              7f857f76827c7e85857f7d7f787a8482797f8583807e7c827b818379867c7a80";
    // Composited over white, first 4 pixels of level 3 (f32, printed by numpy as f64).
    let d3_composite: [f32; 12] = [
        0.736101508140564,
        0.7400999665260315,
        0.7540946006774902,
        0.7673971652984619,
        0.7711187601089478,
        0.7525105476379395,
        0.736101508140564,
        0.7320414781570435,
        0.736101508140564,
        0.7597693204879761,
        0.7480506896972656,
        0.7441445589065552,
    ];
    let levels = build(
        &image_from_codes(32, 32, &codes),
        4,
        Mode::Mipnerf,
        Background::White,
    )
    .unwrap();
    let hex = |b: &[u8]| b.iter().map(|v| format!("{v:02x}")).collect::<String>();
    assert_eq!(
        levels[0].bytes,
        codes.iter().flatten().copied().collect::<Vec<_>>()
    );
    for (j, want) in [(1, d1), (2, d2), (3, d3)] {
        assert_eq!(hex(&levels[j].bytes), want, "level {j}");
    }
    let got: Vec<f32> = levels[3].rgb.iter().flatten().copied().take(12).collect();
    assert_eq!(got, d3_composite);
}

#[test]
fn mipnerf_level0_round_trips_all_256_codes() {
    let codes: Vec<[u8; 4]> = (0..256)
        .map(|k| [k as u8, (255 - k) as u8, (k * 37 % 256) as u8, k as u8])
        .collect();
    let l0 = &build(
        &image_from_codes(16, 16, &codes),
        1,
        Mode::Mipnerf,
        Background::White,
    )
    .unwrap()[0];
    assert_eq!(
        l0.bytes,
        codes.iter().flatten().copied().collect::<Vec<_>>()
    );
    // Truncation, not rounding: 0.5 and 254.9/255 floor down.
    assert_eq!(pyramid::quantise_floor(0.5), 127);
    assert_eq!(pyramid::quantise_floor(254.9 / 255.0), 254);
}

#[test]
fn sizes_that_do_not_divide_are_refused() {
    let img = image_from_codes(12, 16, &random_codes(12, 16, 0));
    let e = build(&img, 4, Mode::Exact, Background::White)
        .unwrap_err()
        .to_string();
    assert!(e.contains("divisible by 8"), "{e}");
    assert!(build(&img, 3, Mode::Exact, Background::White).is_ok());
}

#[test]
fn silhouettes_darken_under_straight_alpha_averaging_when_transparent_pixels_hold_black() {
    // A white opaque half-plane, the edge inside 2×2 blocks (columns 0..=4 opaque).
    let (w, h) = (16u32, 8u32);
    let make = |transparent: [u8; 3]| -> Vec<[u8; 4]> {
        (0..w * h)
            .map(|i| {
                if i % w <= 4 {
                    [255, 255, 255, 255]
                } else {
                    [transparent[0], transparent[1], transparent[2], 0]
                }
            })
            .collect()
    };
    let compare = |codes: &[[u8; 4]]| {
        let img = image_from_codes(w, h, codes);
        let e = build(&img, 4, Mode::Exact, Background::White).unwrap();
        let m = build(&img, 4, Mode::Mipnerf, Background::White).unwrap();
        let mut acc = Vec::new();
        pyramid::accumulate_comparison(&e, &m, &mut acc);
        (e, acc)
    };
    let (e, black) = compare(&make([0, 0, 0]));
    // Exact: white over white stays white everywhere.
    assert!(e.iter().all(|l| l.rgb.iter().all(|p| *p == [1.0; 3])));
    // Level 1, block of columns 4..6: half white, half transparent black → mipnerf
    // floor(127.5)/255 · floor(127.5)/255 + (1 − 127/255) ≈ 0.750: 64 codes darker.
    let silhouette = black[1].silhouette;
    assert_eq!(silhouette.pixels, 4);
    assert!(
        (silhouette.mean_diff_codes() + 63.8).abs() < 0.5,
        "{}",
        silhouette.mean_diff_codes()
    );
    assert_eq!(black[1].opaque.max_abs, 0.0);
    assert!(black[3].silhouette.mean_diff_codes() < -30.0);
    // The same edge with transparent pixels holding white: no darkening, only flooring
    // (≤ 1 code).
    let (_, white) = compare(&make([255, 255, 255]));
    for l in &white {
        assert!(
            l.all.max_abs <= 1.0 / 255.0 + 1e-6,
            "level {} {}",
            l.level,
            l.all.max_abs
        );
    }
}

#[test]
fn intrinsics_and_loss_multipliers_per_level() {
    for j in 0..4 {
        assert_eq!(
            pyramid::level_focal(1111.111, j),
            1111.111 / (1 << j) as f32
        );
        assert_eq!(pyramid::lossmult(j), [1.0, 4.0, 16.0, 64.0][j as usize]);
        assert_eq!(pyramid::level_size(800, 600, j), (800 >> j, 600 >> j));
    }
}

#[test]
fn baked_levels_are_aligned_and_equally_weighted() {
    let tmp = temp_dir("aligned");
    let data = tmp.join("data");
    let spec = FixtureSpec {
        width: 32,
        height: 16,
        images: 2,
        ..Default::default()
    };
    write_split(&data, "train", &spec).unwrap();
    let out = data.parent().unwrap().join("out");
    let scene = load_scene("checkers").unwrap();
    let mut opts = msnerf::stages::prep::PrepOptions::new(&data, &out, &scene);
    opts.splits = vec!["train".into()];
    msnerf::stages::prep::run(&opts).unwrap();
    let dir = out.join("train");
    let m = SplitManifest::load(&dir).unwrap();
    let t = RayTable::load(&dir, &m).unwrap();
    let f0 = 0.5 * 32.0 / (0.5 * spec.camera_angle_x as f64).tan();
    let mut weight = [0f64; 4];
    for e in &m.images {
        let k = (1u32 << e.level) as f64;
        assert!((e.focal as f64 - f0 / k).abs() < 1e-4);
        let r = e.c2w;
        for idx in 0..e.ray_count {
            let (i, row) = (
                (idx % e.width as usize) as f64,
                (idx / e.width as usize) as f64,
            );
            // The full-resolution ray through continuous coordinates (2^j(i+0.5), 2^j(k+0.5)).
            let cam = [
                (k * (i + 0.5) - 16.0) / f0,
                -(k * (row + 0.5) - 8.0) / f0,
                -1.0,
            ];
            let world: Vec<f64> = (0..3)
                .map(|a| (0..3).map(|b| r[a][b] as f64 * cam[b]).sum())
                .collect();
            let d = t.directions[e.ray_offset + idx];
            for a in 0..3 {
                assert!(
                    (d[a] as f64 - world[a]).abs() < 1e-5,
                    "level {} pixel ({i}, {row})",
                    e.level
                );
            }
            weight[e.level as usize] += t.lossmult[e.ray_offset + idx] as f64;
        }
    }
    // Σ lossmult per scale = the full-resolution pixel count, the same for every scale.
    assert_eq!(weight, [2.0 * 32.0 * 16.0; 4]);
}

#[test]
fn encode_u8_is_rounded_srgb_encoding() {
    // Every code's own linear value maps back to it, and a dense sweep agrees with
    // round(255 · encode(l)) computed with powf.
    for k in 0..=255u32 {
        assert_eq!(pyramid::encode_u8(s2l(k as f64 / 255.0)), k as u8);
    }
    for i in 0..=1_000_000u32 {
        let l = i as f64 / 1e6 + 1.234e-8;
        assert_eq!(
            pyramid::encode_u8(l),
            (l2s(l) * 255.0).round() as u8,
            "l = {l}"
        );
    }
    assert_eq!(
        (
            pyramid::encode_u8(-0.5),
            pyramid::encode_u8(2.0),
            pyramid::encode_u8(f64::NAN)
        ),
        (0, 255, 0)
    );
}

/// The measurement behind the report: exact vs mipnerf on generated 400×400 data whose
/// transparent pixels hold black, then white (same pictures otherwise), so the silhouette
/// term of straight-alpha averaging shows up as the difference between the two tables.
/// `cargo test --release --test pyramid -- --ignored --nocapture mode_comparison_report`
#[test]
#[ignore]
fn mode_comparison_report() {
    for (tag, rgb) in [("black", [0u8; 3]), ("white", [255u8; 3])] {
        let tmp = temp_dir(&format!("report-{tag}"));
        let data = tmp.join("data");
        write_split(
            &data,
            "train",
            &FixtureSpec {
                width: 400,
                height: 400,
                images: 20,
                transparent_rgb: rgb,
                ..Default::default()
            },
        )
        .unwrap();
        let split = msnerf::data::DatasetSplit::open_blender(&data, "train", 4).unwrap();
        let c = pyramid::compare_modes(&split, 4, Background::White).unwrap();
        println!("transparent pixels hold {tag}:\n{c}");
        let _ = std::fs::remove_dir_all(data.parent().unwrap());
    }
}

#[test]
fn exact_mode_accepts_values_off_the_8_bit_grid() {
    // An image made in memory (not read from a PNG): values are used as they are.
    let v = [0.3337f32, 0.0021, 0.9, 1.0];
    let img = RgbaImage {
        width: 2,
        height: 2,
        pixels: vec![v; 4],
        bit_depth: 8,
        had_alpha: true,
    };
    let l = build(&img, 2, Mode::Exact, Background::Black).unwrap();
    let want = [0, 1, 2].map(|c| (v[c] as f64 * 255.0).round() as u8);
    assert_eq!(&l[0].bytes[..3], &want);
    assert_eq!(&l[1].bytes[..], &want);
}
