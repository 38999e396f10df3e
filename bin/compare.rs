//! `compare`: the method comparison report of one scene.

use anyhow::Context;
use clap::Parser;
use std::path::PathBuf;

/// Collects the scores of several methods trained on the same prepared scene into one
/// report: `<scene-dir>/compare.md` (the study's per-scale table, the fraction of
/// background pixels rendered off, training and render time, parameter count) and
/// side-by-side figures `<scene-dir>/compare/<run>/<name>_d<level>.png` (ground truth, then
/// each method; a zoomed crop, error maps and background masks below). Each method's
/// results are read from `<scene-dir>/<method>/<run>/`.
///
/// With several runs (`--run tiny-seed0,tiny-seed1,tiny-seed2`, one per seed) the report
/// gives mean ± standard deviation and range over seeds, and the paired difference of
/// every method against the first (`--baseline`) seed by seed; every seed's scores go to
/// `<scene-dir>/compare/<first run>/scores.json`, the figures show the first run. Run the
/// methods first (`make compare SEEDS="0 1 2"` does all of it).
#[derive(Parser, Debug)]
#[command(name = "compare", version)]
struct Args {
    /// The scene's work directory (work/<scene>), holding prep/ and one directory per method.
    #[arg(long)]
    scene_dir: PathBuf,
    /// Methods to compare, in table order. `<method>@<preset>` reads that preset's runs
    /// (`grid@grid` beside `nerf` with `--run cpu-seed0` reads `grid/grid-seed0`): grid
    /// and MLP methods in one table.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "nerf,scale_raw,scale_pe,mipnerf"
    )]
    methods: Vec<String>,
    /// The split that was rendered and scored.
    #[arg(long, default_value = "test")]
    split: String,
    /// The run name(s) inside each method's directory: the preset (`cpu`), or one run per
    /// seed (`cpu-seed0,cpu-seed1,cpu-seed2`).
    #[arg(long, value_delimiter = ',', default_value = "cpu")]
    run: Vec<String>,
    /// The method every other is compared with seed by seed (several runs only).
    #[arg(long, default_value = "nerf")]
    baseline: String,
    /// The prepared dataset (default: <scene-dir>/prep).
    #[arg(long)]
    prep: Option<PathBuf>,
    /// Pyramid levels to draw figures for (2 = 1/4, 3 = 1/8).
    #[arg(long, value_delimiter = ',', default_value = "2,3")]
    levels: Vec<u32>,
    /// Width in pixels each image is upscaled to in the figures.
    #[arg(long, default_value_t = 256)]
    display: usize,
}

fn main() {
    let a = Args::parse();
    let run = || -> anyhow::Result<()> {
        msnerf::stages::compare::check_figure_options(&a.levels, a.display)?;
        if a.run.is_empty() || a.run.iter().any(|r| r.is_empty()) {
            anyhow::bail!(
                "--run: expected one or more run names, e.g. `cpu` or `cpu-seed0,cpu-seed1`"
            );
        }
        // runs[m][i]: method m, run i.
        let runs = a
            .methods
            .iter()
            .map(|m| {
                a.run
                    .iter()
                    .map(|r| {
                        let dir = msnerf::io::run_dir::RunDir::of(&a.scene_dir, m, r);
                        msnerf::stages::compare::load_run(&dir, m, &a.split)
                            .with_context(|| format!("run '{r}'"))
                    })
                    .collect::<anyhow::Result<Vec<_>>>()
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        let first: Vec<_> = runs.iter().map(|v| v[0].clone()).collect();
        let fig_dir = a.scene_dir.join("compare").join(&a.run[0]);
        let prep = a.prep.clone().unwrap_or_else(|| a.scene_dir.join("prep"));
        let figures = msnerf::stages::compare::write_figures(
            &prep.join(&a.split),
            &first,
            &a.levels,
            &fig_dir,
            a.display,
        )?;
        let scene = a
            .scene_dir
            .file_name()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_default();
        let background = msnerf::stages::score::score_background(&prep.join(&a.split))?;
        msnerf::io::write_json(&fig_dir.join("background_scores.json"), &background)?;
        let preset = a.run[0].split("-seed").next().unwrap_or(&a.run[0]);
        let md = if a.run.len() == 1 {
            msnerf::stages::compare::markdown(
                &scene,
                &a.run[0],
                &first,
                &background,
                &figures,
                &a.scene_dir,
            )
        } else {
            use msnerf::stages::compare::{MethodSeeds, SeedRow, SeedRows};
            let methods: Vec<MethodSeeds> = runs
                .iter()
                .map(|v| MethodSeeds {
                    method: &v[0].method,
                    runs: v.iter().collect(),
                })
                .collect();
            let rows = SeedRows {
                scene: &scene,
                runs: &a.run,
                rows: runs
                    .iter()
                    .flat_map(|v| v.iter().zip(&a.run))
                    .map(|(r, name)| SeedRow {
                        method: &r.method,
                        run: name,
                        seed: r.seed,
                        scores: &r.scores,
                    })
                    .collect(),
            };
            let all = fig_dir.join("scores.json");
            msnerf::io::write_json(&all, &rows)?;
            println!("wrote {}", all.display());
            msnerf::stages::compare::markdown_seeds(
                &scene,
                preset,
                &a.run,
                &methods,
                &a.baseline,
                &background,
                &figures,
                &a.scene_dir,
            )
        };
        let out = a.scene_dir.join("compare.md");
        msnerf::io::write_bytes_atomic(&out, md.as_bytes())?;
        println!("{md}");
        println!("wrote {}", out.display());
        println!("wrote {} figures in {}", figures.len(), fig_dir.display());
        Ok(())
    };
    if let Err(e) = run() {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
