//! `render`: renders a prepared split with a trained checkpoint.

use clap::Parser;
use std::path::PathBuf;

/// Renders every image of a prepared split at every scale with a trained checkpoint.
///
/// Writes `<out>/<name>_d<level>.exr` (float channels R, G, B in linear light, A =
/// accumulated opacity, Z = expected camera depth) and `<out>/<name>_d<level>.png`
/// (sRGB preview), plus `render_summary.json` (files, rays, seconds).
#[derive(Parser, Debug)]
#[command(name = "render", version)]
struct Args {
    /// Checkpoint written by `train` (checkpoint.npz).
    #[arg(long)]
    checkpoint: PathBuf,
    /// Prepared split directory (e.g. work/checkers/prep/test).
    #[arg(long)]
    split: PathBuf,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    /// Rays per network batch (bounds memory; default from the checkpoint's preset).
    #[arg(long)]
    chunk: Option<usize>,
    /// Render only these image indices (comma-separated).
    #[arg(long, value_delimiter = ',')]
    images: Option<Vec<usize>>,
    /// Dump every coarse and fine sample (depth, footprint s = z/f or the frustum Gaussian,
    /// density, compositing weight) of these pixels as .npy under <out>/samples/:
    /// comma-separated image:level:x:y, e.g. `0:0:64:64,0:3:8:8` (the same point at full
    /// and 1/8 resolution).
    #[arg(long, value_delimiter = ',')]
    dump: Vec<msnerf::stages::render::PixelRef>,
    /// Do not draw a progress bar.
    #[arg(long)]
    no_progress: bool,
}

fn main() {
    let args = Args::parse();
    let opts = msnerf::stages::render::RenderOptions {
        checkpoint: args.checkpoint,
        split_dir: args.split,
        out_dir: args.out,
        chunk_rays: args.chunk,
        images: args.images,
        dump: args.dump,
        progress: !args.no_progress,
    };
    match msnerf::stages::render::render(&opts) {
        Ok(s) => {
            println!(
                "render: {} / {}: {} rays in {:.1} s ({:.0} rays/s), {} files in {}",
                s.method,
                s.preset,
                s.rays,
                s.seconds,
                s.rays_per_second,
                s.files.len(),
                opts.out_dir.display()
            );
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(1);
        }
    }
}
