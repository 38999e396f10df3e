//! `synth`: renders a procedural scene into a nerf_synthetic-style dataset directory.
//! All the work is in `msnerf::synth`; this parses flags and reports progress.

use anyhow::Result;
use clap::Parser;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

use msnerf::synth::{render_dataset, SynthOptions, SynthScene};

/// Render a procedural scene (the [synth] table of a scene config) into the
/// nerf_synthetic layout (orbit scenes: transforms_{train,val,test}.json and straight-alpha
/// RGBA PNGs with a transparent background) or the LLFF layout (forward-facing scenes:
/// poses_bounds.npy, images/ and images_<factor>/), each pixel a supersampled area average.
#[derive(Parser, Debug)]
#[command(name = "synth", version)]
struct Args {
    /// Scene config: a name (looked up in ./pipelines/scenes/, then the embedded copies)
    /// or a path to a .toml file. The scene must be of kind "synthetic".
    #[arg(long, default_value = "checkers")]
    scene: String,
    /// Output directory (created if needed); existing files of the same names are replaced.
    #[arg(long)]
    out: PathBuf,
    /// Image width in pixels, a multiple of 8 [default: the scene's synth.width].
    #[arg(long)]
    width: Option<u32>,
    /// Image height in pixels, a multiple of 8 [default: the scene's synth.height].
    #[arg(long)]
    height: Option<u32>,
    /// Number of training views (random poses) [default: synth.n_train].
    #[arg(long)]
    n_train: Option<u32>,
    /// Number of validation views (random poses) [default: synth.n_val].
    #[arg(long)]
    n_val: Option<u32>,
    /// Number of test views (a regular orbit) [default: synth.n_test].
    #[arg(long)]
    n_test: Option<u32>,
    /// Seed of the random poses and the sample jitter; the output is byte-identical for
    /// a seed [default: synth.seed].
    #[arg(long)]
    seed: Option<u64>,
    /// Samples a pixel, a perfect square (stratified n×n grid); lower it to render big
    /// images faster [default: synth.spp, or 16].
    #[arg(long)]
    spp: Option<u32>,
}

fn main() {
    if let Err(e) = run() {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run() -> Result<()> {
    let args = Args::parse();
    let opts = SynthOptions {
        width: args.width,
        height: args.height,
        n_train: args.n_train,
        n_val: args.n_val,
        n_test: args.n_test,
        seed: args.seed,
        spp: args.spp,
    };
    let scene = SynthScene::load(&args.scene, &opts)?;
    match scene.forward {
        Some(f) => eprintln!(
            "synth: scene '{}' ({}): forward-facing, {}×{}, {} views ({}×{} grid), {} spp, \
             seed {}, LLFF layout",
            scene.name,
            scene.source,
            scene.width,
            scene.height,
            scene.n_views(),
            f.grid[0],
            f.grid[1],
            scene.spp,
            scene.seed
        ),
        None => eprintln!(
            "synth: scene '{}' ({}): {}×{}, {}+{}+{} views, {} spp, seed {}",
            scene.name,
            scene.source,
            scene.width,
            scene.height,
            scene.n_train,
            scene.n_val,
            scene.n_test,
            scene.spp,
            scene.seed
        ),
    }
    let bar = ProgressBar::new(scene.total_rows());
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{wide_bar}] {percent:>3}% rows {pos}/{len}, ETA {eta}",
        )
        .expect("static progress template")
        .progress_chars("=> "),
    );
    let result = render_dataset(&scene, &args.out, &|n| bar.inc(n));
    bar.finish_and_clear();
    let summary = result?;
    println!("wrote {}:", summary.out_dir.display());
    for p in &summary.transforms {
        println!("  {}", p.display());
    }
    for (dir, n) in &summary.image_dirs {
        match (n, scene.forward.is_some()) {
            (0, _) => println!("  {}/ (no images)", dir.display()),
            (_, false) => println!("  {}/r_0..r_{}.png ({n} images)", dir.display(), n - 1),
            (_, true) => println!("  {}/000..{:03}.png ({n} images)", dir.display(), n - 1),
        }
    }
    println!("  {}", summary.info.display());
    println!(
        "{} views of {}×{} at {} spp in {:.2} s",
        scene.n_views(),
        summary.width,
        summary.height,
        summary.spp,
        summary.elapsed.as_secs_f64()
    );
    Ok(())
}
