//! `tradeoff`: what accuracy costs in time.

use clap::Parser;
use std::path::PathBuf;

/// For every method: validation PSNR per scale against training seconds (read from each
/// run's train_log.csv, i.e. the periodic validation inside the run), and render PSNR and
/// render seconds against samples per ray (re-rendering a split with the trained
/// checkpoint). Writes tradeoff_training.csv, tradeoff_render.csv, tradeoff.md (naming the
/// Pareto fronts) and PNG plots into --out.
#[derive(Parser, Debug)]
#[command(name = "tradeoff", version)]
struct Args {
    /// The scene's work directory (work/<scene>), with one directory per method.
    #[arg(long)]
    scene_dir: PathBuf,
    /// The run(s) inside each method's directory: the preset name, or one run per seed
    /// (`cpu-seed0,cpu-seed1,cpu-seed2`: lines are means over seeds, bands their range).
    #[arg(long, value_delimiter = ',', default_value = "cpu")]
    run: Vec<String>,
    /// Methods. `<method>@<preset>` reads that preset's runs (`zip@grid` with `--run
    /// cpu` reads `zip/grid`): grid and MLP methods on the same axes.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "nerf,scale_raw,scale_pe,mipnerf"
    )]
    methods: Vec<String>,
    /// The prepared split to re-render (default: <scene-dir>/prep/test).
    #[arg(long)]
    split: Option<PathBuf>,
    /// Samples per ray to render with (coarse = fine = each value).
    #[arg(long, value_delimiter = ',', default_value = "4,8,16,32")]
    samples: Vec<usize>,
    /// Output directory (default: <scene-dir>/tradeoff/<run>).
    #[arg(long)]
    out: Option<PathBuf>,
}

fn main() {
    let a = Args::parse();
    let split = a
        .split
        .clone()
        .unwrap_or_else(|| a.scene_dir.join("prep").join("test"));
    let out = a.out.clone().unwrap_or_else(|| {
        let name = a.run.first().cloned().unwrap_or_default();
        a.scene_dir.join("tradeoff").join(name)
    });
    match msnerf::stages::tradeoff::run(&a.scene_dir, &a.run, &a.methods, &split, &a.samples, &out)
    {
        Ok(o) => {
            println!("{}", o.markdown);
            for f in o.files {
                println!("wrote {}", f.display());
            }
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(1);
        }
    }
}
