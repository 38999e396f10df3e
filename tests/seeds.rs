//! What the multi-seed report computes, against values worked out by hand: the spread of
//! a metric over seeds (mean, sample standard deviation, range), the paired difference of
//! two methods seed by seed and in how many seeds its sign holds, the background-error
//! classification and its pooling, the report's cells built from them, and the trade-off
//! plots' round ticks.

use msnerf::metrics::{self, BackgroundPixel};
use msnerf::stages::compare::{self, MethodRun, MethodSeeds};
use msnerf::stages::score::{ImageScore, LevelScore, MetricPair, Scores};
use msnerf::stages::seeds::{Paired, Spread};
use msnerf::stages::tradeoff;
use std::path::PathBuf;

#[test]
fn spread_is_the_mean_sample_std_and_range() {
    // 1, 2, 3, 4: mean 2.5, squared deviations 2.25 + 0.25 + 0.25 + 2.25 = 5, /3.
    let sp = Spread::of(&[1.0, 2.0, 3.0, 4.0]).unwrap();
    assert_eq!(sp.n, 4);
    assert!((sp.mean - 2.5).abs() < 1e-12);
    assert!((sp.std.unwrap() - (5.0f64 / 3.0).sqrt()).abs() < 1e-12);
    assert_eq!((sp.min, sp.max), (1.0, 4.0));
    assert_eq!(sp.format(2, 1.0), "2.50 ± 1.29 (1.00–4.00)");
    // A fraction shown in percent.
    assert_eq!(
        Spread::of(&[0.01, 0.03]).unwrap().format(1, 100.0),
        "2.0 ± 1.4 (1.0–3.0)"
    );
    // One seed: the value alone, no spread.
    let one = Spread::of(&[7.0]).unwrap();
    assert_eq!((one.std, one.format(2, 1.0)), (None, "7.00".to_string()));
    assert!(Spread::of(&[]).is_none());
}

#[test]
fn paired_differences_count_the_seeds_that_keep_the_sign() {
    // Method a beats b by 0.5, 0.3 and loses by 0.2: mean +0.2, sign holds in 2 of 3.
    let a = [25.5, 24.3, 25.0];
    let b = [25.0, 24.0, 25.2];
    let p = Paired::of(&a, &b).unwrap();
    let want = [0.5, 0.3, -0.2];
    for (d, w) in p.diffs.iter().zip(want) {
        assert!((d - w).abs() < 1e-9, "{:?}", p.diffs);
    }
    assert!((p.spread.mean - 0.2).abs() < 1e-9);
    // Deviations 0.3, 0.1, -0.4: (0.09 + 0.01 + 0.16) / 2 = 0.13.
    assert!((p.spread.std.unwrap() - 0.13f64.sqrt()).abs() < 1e-9);
    assert_eq!(p.sign_holds, 2);
    assert!(!p.consistent());
    let q = Paired::of(&[1.0, 2.0], &[0.5, 1.0]).unwrap();
    assert_eq!(q.sign_holds, 2);
    assert!(q.consistent());
    assert!(Paired::of(&[1.0], &[1.0, 2.0]).is_none());
}

#[test]
fn background_errors_count_only_alpha_zero_pixels_off_by_more_than_the_threshold() {
    let gt = [[1.0f32; 3]; 5];
    // Object (alpha 0.5) far off: not counted; background off by 0.05: clear; off by
    // 0.15 in one channel: off; exactly 0.1: clear (strictly more); grey 0.6: off.
    let pred = [
        [0.0, 0.0, 0.0],
        [0.95, 0.95, 0.95],
        [1.0, 0.85, 1.0],
        [0.9, 0.9, 0.9],
        [0.6, 0.6, 0.6],
    ];
    let alpha = [0.5, 0.0, 0.0, 0.0, 0.0];
    // 1 − 0.9 in f32 is a hair above 0.1; compare against a threshold a hair above it.
    let px = metrics::background_errors(&pred, &gt, &alpha, 0.1 + 1e-6).unwrap();
    use BackgroundPixel::*;
    assert_eq!(px, vec![Object, Clear, Off, Clear, Off]);
    assert_eq!(metrics::background_counts(&px), (4, 2));
    assert!(metrics::background_errors(&pred, &gt, &alpha[..4], 0.1).is_err());
}

fn scores(method: &str, psnr: [f64; 2], off: [Option<f64>; 2]) -> Scores {
    let level = |l: u32| LevelScore {
        level: l,
        factor: 1 << l,
        label: msnerf::stages::score::level_label(1 << l),
        num_images: 1,
        psnr: psnr[l as usize],
        ssim: Some(0.5),
        lpips: None,
        background_off_fraction: off[l as usize],
    };
    Scores {
        format_version: msnerf::stages::score::SCORES_VERSION,
        method: Some(method.into()),
        scene: "s".into(),
        split: "test".into(),
        prep: "p".into(),
        render: "r".into(),
        levels: vec![level(0), level(1)],
        avg: MetricPair {
            psnr: (psnr[0] + psnr[1]) / 2.0,
            ssim: Some(0.5),
            lpips: None,
        },
        lpips: None,
        images: Vec::<ImageScore>::new(),
        background_threshold: Some(0.1),
    }
}

fn run(method: &str, psnr: [f64; 2], off: [Option<f64>; 2]) -> MethodRun {
    MethodRun {
        method: method.into(),
        seed: None,
        scores: scores(method, psnr, off),
        train_seconds: Some(10.0),
        render_seconds: Some(1.0),
        num_params: Some(100),
        render_dir: PathBuf::from("r"),
    }
}

#[test]
fn the_seed_report_gives_spreads_paired_differences_and_the_background_table() {
    // nerf: full 20, 21, 22; half 18, 18, 18. other: full 21, 21.5, 23 (+1, +0.5, +1);
    // half 17, 18.5, 18 (−1, +0.5, 0).
    let nerf = [
        run("nerf", [20.0, 18.0], [Some(0.01), Some(0.02)]),
        run("nerf", [21.0, 18.0], [Some(0.03), Some(0.02)]),
        run("nerf", [22.0, 18.0], [Some(0.02), Some(0.02)]),
    ];
    let other = [
        run("other", [21.0, 17.0], [Some(0.0), None]),
        run("other", [21.5, 18.5], [Some(0.0), None]),
        run("other", [23.0, 18.0], [Some(0.0), None]),
    ];
    let methods = [
        MethodSeeds {
            method: "nerf",
            runs: nerf.iter().collect(),
        },
        MethodSeeds {
            method: "other",
            runs: other.iter().collect(),
        },
    ];
    let names: Vec<String> = ["a", "b", "c"].map(String::from).to_vec();
    let bg = scores("background only", [10.0, 11.0], [Some(0.0), Some(0.0)]);
    let md = compare::markdown_seeds("s", "p", &names, &methods, "nerf", &bg, &[], "".as_ref());
    let row = |section: &str, name: &str| -> Vec<String> {
        let at = md
            .find(section)
            .unwrap_or_else(|| panic!("{section}: {md}"));
        let line = md[at..]
            .lines()
            .find(|l| l.starts_with(&format!("| {name} |")))
            .unwrap_or_else(|| panic!("{name} in {section}: {md}"));
        line.split('|').map(|c| c.trim().to_string()).collect()
    };
    // Full: mean 21, std 1; half: 18, 0; Avg per seed 19, 19.5, 20: mean 19.5, std 0.5.
    let r = row("## PSNR", "nerf");
    assert_eq!(r[2], "21.00 ± 1.00 (20.00–22.00)", "{md}");
    assert_eq!(r[3], "18.00 ± 0.00 (18.00–18.00)", "{md}");
    assert_eq!(r[4], "19.50 ± 0.50 (19.00–20.00)", "{md}");
    // Paired, full: +1, +0.5, +1 → mean 0.8333, std 0.2887, 3/3 (bold); half: −1, +0.5,
    // 0 → mean −0.1667, sign holds in 1 seed (0 counts for neither).
    let p = row("## Paired", "other");
    assert_eq!(p[2], "+1.00, +0.50, +1.00 → **+0.83 ± 0.29 (3/3)**", "{md}");
    assert_eq!(p[3], "-1.00, +0.50, +0.00 → -0.17 ± 0.76 (1/3)", "{md}");
    assert!(
        !md.contains("| nerf | +"),
        "no paired row for the baseline: {md}"
    );
    // Background: nerf full 1, 3, 2 % → 2.00 ± 1.00; other has no half-scale value.
    let b = row("## Spurious", "nerf");
    assert_eq!(b[2], "2.00 ± 1.00 (1.00–3.00)", "{md}");
    let b = row("## Spurious", "other");
    assert_eq!(
        (b[2].as_str(), b[3].as_str()),
        ("0.00 ± 0.00 (0.00–0.00)", "—")
    );
}

#[test]
fn tick_values_are_round() {
    // Render seconds 2.5 .. 8.2: no decade, one 1-2-5 value (5): every integer.
    assert_eq!(
        tradeoff::log_ticks(2.5, 8.2),
        vec![3.0, 4.0, 5.0, 6.0, 7.0, 8.0]
    );
    // 25 .. 900: one decade (100), the 1-2-5 steps 50, 100, 200, 500.
    assert_eq!(
        tradeoff::log_ticks(25.0, 900.0),
        vec![50.0, 100.0, 200.0, 500.0]
    );
    // 0.05 .. 2000: the decades 0.1, 1, 10, 100, 1000.
    assert_eq!(
        tradeoff::log_ticks(0.05, 2000.0),
        vec![0.1, 1.0, 10.0, 100.0, 1000.0]
    );
    // Linear 0 .. 6.3: step 1.
    assert_eq!(
        tradeoff::linear_ticks(0.0, 6.3),
        vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    );
    // 10^log10(20) is not exactly 20 in f64; its label is.
    assert_eq!(tradeoff::tick_label(10f64.powf(20f64.log10())), "20");
    assert_eq!(tradeoff::tick_label(0.1 + 0.2), "0.3");
}
