//! `compare`: the method comparison report of one scene.

use clap::Parser;
use std::path::PathBuf;

/// Collects the scores of several methods trained on the same prepared scene into one
/// report: `<scene-dir>/compare.md` (the study's per-scale table, training and render
/// time, parameter count) and side-by-side figures
/// `<scene-dir>/compare/<run>/<name>_d<level>.png` (ground truth, then each method, with a
/// zoomed crop). Each method's results are read from `<scene-dir>/<method>/<run>/`. Run
/// the methods first (`make compare` does all of it).
#[derive(Parser, Debug)]
#[command(name = "compare", version)]
struct Args {
    /// The scene's work directory (work/<scene>), holding prep/ and one directory per method.
    #[arg(long)]
    scene_dir: PathBuf,
    /// Methods to compare, in table order.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "nerf,scale_raw,scale_pe,mipnerf"
    )]
    methods: Vec<String>,
    /// The split that was rendered and scored.
    #[arg(long, default_value = "test")]
    split: String,
    /// The run name inside each method's directory (the preset, e.g. `cpu`).
    #[arg(long, default_value = "cpu")]
    run: String,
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
        let runs = a
            .methods
            .iter()
            .map(|m| {
                msnerf::stages::compare::load_run(
                    &msnerf::io::run_dir::RunDir::of(&a.scene_dir, m, &a.run),
                    m,
                    &a.split,
                )
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        let fig_dir = a.scene_dir.join("compare").join(&a.run);
        let prep = a.prep.clone().unwrap_or_else(|| a.scene_dir.join("prep"));
        let figures = msnerf::stages::compare::write_figures(
            &prep.join(&a.split),
            &runs,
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
        let md = msnerf::stages::compare::markdown(
            &scene,
            &a.run,
            &runs,
            &background,
            &figures,
            &a.scene_dir,
        );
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
