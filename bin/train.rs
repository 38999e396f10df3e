//! `train`: fits a method's networks to a prepared dataset.

use clap::Parser;
use std::path::PathBuf;

/// Trains NeRF / scale-conditioned NeRF / Mip-NeRF on prepared multiscale rays.
///
/// Reads `<prep>/train` (rays drawn uniformly over every image and scale) and `<prep>/val`
/// (a fixed subset for validation PSNR per scale). Writes `<out>/checkpoint.npz`
/// (weights, Adam state, config, iteration; opens with numpy.load) and
/// `<out>/train_log.csv` (iteration, loss, train PSNR, learning rate, elapsed seconds,
/// validation PSNR per scale). Ctrl-C or SIGTERM writes a checkpoint and stops;
/// `--resume` continues from it and ends bitwise identical to an uninterrupted run
/// (same seed and thread count).
#[derive(Parser, Debug)]
#[command(name = "train", version)]
struct Args {
    /// Prepared dataset directory (the output of `prep`, with train/ and val/ inside).
    #[arg(long)]
    prep: PathBuf,
    /// Output directory for the checkpoint and the training log.
    #[arg(long)]
    out: PathBuf,
    /// Method: nerf, scale_raw, scale_pe, mipnerf (or a path to a method .toml).
    #[arg(long, default_value = "scale_pe")]
    method: String,
    /// Preset: tiny, cpu, paper (or a path to a preset .toml).
    #[arg(long, default_value = "cpu")]
    preset: String,
    /// Continue from <out>/checkpoint.npz if it exists (must be the same method and preset).
    #[arg(long)]
    resume: bool,
    /// Override the preset's iteration count.
    #[arg(long)]
    iterations: Option<usize>,
    /// Override how often (iterations) a checkpoint is written.
    #[arg(long)]
    checkpoint_every: Option<usize>,
    /// Override the preset's seed (`train.seed`): initial weights, ray batches and the
    /// validation subset all follow from it. `make compare SEEDS="0 1 2"` trains one run per
    /// seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Multiply the learning rate (for stress tests of the non-finite-step guard).
    #[arg(long)]
    lr_scale: Option<f32>,
    /// Add to the density bias (for stress tests of the non-finite-step guard); the
    /// checkpoint records the biased method, so `render` uses what training used.
    #[arg(long)]
    density_bias_offset: Option<f32>,
    /// Train on when the run collapses (validation PSNR stays at the background-only PSNR,
    /// i.e. the networks render nothing): a warning instead of an error.
    #[arg(long)]
    allow_collapse: bool,
    /// Do not draw a progress bar.
    #[arg(long)]
    no_progress: bool,
}

fn main() {
    let args = Args::parse();
    let run = || -> anyhow::Result<()> {
        let overrides = msnerf::config::PresetOverrides {
            iterations: args.iterations,
            checkpoint_every: args.checkpoint_every,
            lr_scale: args.lr_scale,
            seed: args.seed,
        };
        let preset = msnerf::config::load_preset(&args.preset)?.with_overrides(&overrides)?;
        let mut method = msnerf::method::Method::load(&args.method, &preset)?;
        // The preset as this method trains with it (its per-method overrides applied).
        let preset = preset.for_method(&method.name);
        if let Some(offset) = args.density_bias_offset {
            method = method.with_density_bias_offset(offset)?;
        }
        let opts = msnerf::stages::train::TrainOptions {
            prep_dir: args.prep.clone(),
            out_dir: args.out.clone(),
            method,
            preset,
            resume: args.resume,
            progress: !args.no_progress,
            allow_collapse: args.allow_collapse,
        };
        let s = msnerf::stages::train::train(&opts)?;
        let val: Vec<String> = s.val_psnr.iter().map(|p| format!("{p:.2}")).collect();
        println!(
            "train: {} / {}: {} iterations in {:.1} s ({} parameters){}",
            opts.method.name,
            opts.preset.name,
            s.iterations,
            s.elapsed_seconds,
            s.num_params,
            if s.interrupted { ", interrupted" } else { "" }
        );
        let bg: Vec<String> = s
            .background_psnr
            .iter()
            .map(|p| format!("{p:.2}"))
            .collect();
        println!(
            "  train PSNR {:.2} dB; validation PSNR per scale [{}] dB (background only: [{}] dB); \
             skipped steps {}",
            s.final_train_psnr,
            val.join(", "),
            bg.join(", "),
            s.skipped_steps
        );
        if s.collapsed {
            println!("  warning: the run collapsed (renders only the background): see the log");
        }
        println!("  wrote {}", s.checkpoint.display());
        println!("  wrote {}", s.log.display());
        if s.interrupted {
            std::process::exit(130);
        }
        Ok(())
    };
    if let Err(e) = run() {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
