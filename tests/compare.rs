//! The compare stage end to end on a tiny scene: compare.md has every method's row, the
//! background-only reference row (equal to what `score_background` computes) and each
//! method's margin over it; the figures are written, their panels named when a font is
//! available. A grid method at its own preset (`grid@grid`) joins the MLP method's table,
//! read from its preset's run directory.

mod common;
use common::{ok, s, temp_dir};

#[test]
fn compare_reports_methods_beside_the_background_only_row() {
    let dir = temp_dir("compare");
    let scene = dir.join("toy");
    let prep = common::tiny_scene(&scene, 32, [8, 1, 1], 1);
    let run = scene.join("nerf").join("tiny");
    let t = [
        "--prep",
        s(&prep),
        "--out",
        s(&run),
        "--method",
        "nerf",
        "--preset",
        "tiny",
    ];
    ok(
        env!("CARGO_BIN_EXE_train"),
        &[&t[..], &["--iterations", "100", "--no-progress"]].concat(),
    );
    let (test, render) = (prep.join("test"), run.join("render").join("test"));
    common::render(&run, &test, &render);
    let sc = [
        "--prep",
        s(&test),
        "--render",
        s(&render),
        "--out",
        s(&run),
        "--method",
        "nerf",
    ];
    ok(env!("CARGO_BIN_EXE_score"), &sc);
    let c = [
        "--scene-dir",
        s(&scene),
        "--methods",
        "nerf",
        "--run",
        "tiny",
        "--levels",
        "0,1",
    ];
    ok(env!("CARGO_BIN_EXE_compare"), &c);

    let md = std::fs::read_to_string(scene.join("compare.md")).unwrap();
    let row = |name: &str| {
        md.lines()
            .find(|l| l.starts_with(&format!("| {name} |")))
            .map(str::to_string)
    };
    assert!(row("nerf").is_some(), "{md}");
    let bg_row = row("*background only*").expect("background-only row");
    let bg = msnerf::stages::score::score_background(&test).unwrap();
    let first_cell: f64 = bg_row.split('|').nth(2).unwrap().trim().parse().unwrap();
    assert!(
        (first_cell - bg.levels[0].psnr).abs() < 1e-3,
        "{bg_row} vs {:?}",
        bg.levels[0].psnr
    );
    assert!(
        md.contains("Smallest margin over *background only*") && md.contains("nerf +"),
        "{md}"
    );
    // One figure per test image and chosen level.
    let figs = scene.join("compare").join("tiny");
    for level in [0, 1] {
        let f = figs.join(format!("r_0_d{level}.png"));
        let img = msnerf::io::image::read_png(&f).unwrap();
        // Two columns of 256 px at least (ground truth, nerf), 4 px apart.
        assert!(
            img.width >= 2 * 256 + 4,
            "{} is {}×{}",
            f.display(),
            img.width,
            img.height
        );
    }
    assert!(figs.join("background_scores.json").is_file());

    // A grid method trained at the grid preset, compared beside nerf's `tiny` run.
    let grid_run = scene.join("grid").join("grid");
    let g = [
        "--prep",
        s(&prep),
        "--out",
        s(&grid_run),
        "--method",
        "grid",
        "--preset",
        "grid",
        "--iterations",
        "30",
        "--no-progress",
    ];
    ok(env!("CARGO_BIN_EXE_train"), &g);
    let grid_render = grid_run.join("render").join("test");
    common::render(&grid_run, &test, &grid_render);
    let gs = [
        "--prep",
        s(&test),
        "--render",
        s(&grid_render),
        "--out",
        s(&grid_run),
        "--method",
        "grid",
    ];
    ok(env!("CARGO_BIN_EXE_score"), &gs);
    let c = [
        "--scene-dir",
        s(&scene),
        "--methods",
        "nerf,grid@grid",
        "--run",
        "tiny",
        "--levels",
        "0",
    ];
    ok(env!("CARGO_BIN_EXE_compare"), &c);
    let md = std::fs::read_to_string(scene.join("compare.md")).unwrap();
    let grid_scores = msnerf::stages::score::load_scores(&grid_run.join("scores.json")).unwrap();
    let grid_row = md
        .lines()
        .find(|l| l.starts_with("| grid@grid |"))
        .unwrap_or_else(|| panic!("no grid@grid row: {md}"));
    let cell: f64 = grid_row.split('|').nth(2).unwrap().trim().parse().unwrap();
    assert!(
        (cell - grid_scores.levels[0].psnr).abs() < 1e-2,
        "{grid_row} vs the grid run's {:?}",
        grid_scores.levels[0].psnr
    );
    assert!(row("nerf").is_some(), "{md}");
}
