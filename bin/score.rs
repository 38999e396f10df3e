//! `score`: PSNR, SSIM and LPIPS of renders against a prepared split, or of a single pair.
//! Thin: parses arguments and calls `msnerf::stages::score`.

use anyhow::{Context, Result};
use clap::{ArgGroup, Parser, ValueEnum};
use std::path::{Path, PathBuf};

use msnerf::metrics::lpips::LpipsNet;
use msnerf::stages::score;

/// Scores renders (PSNR, SSIM as mipnerf, LPIPS as lpips 0.1) against the ground truth of a
/// prepared split.
///
/// Split mode: score --prep DIR/<split> --render DIR --out DIR [--method NAME]
///   For every image and pyramid level of the split, compares <render>/<name>_d<level>.exr
///   (linear RGB, converted to sRGB and clamped to [0,1]) with the split's rgb.npy, writes
///   scores.json and scores.md to --out and prints the table.
///
/// Pair mode: score --pred a.exr --gt b.png [--bg white|black]
///   Prints the PSNR and SSIM of one pair. EXR files are linear (converted to sRGB), other
///   files are read as PNG (sRGB; RGBA is composited over --bg).
///
/// LPIPS (both modes): --lpips-weights data/lpips/alex.npz (or vgg.npz), written by
///   `make lpips-weights`; `make score` passes it when the file exists. Without it LPIPS
///   is n/a.
#[derive(Parser, Debug)]
#[command(name = "score", version, verbatim_doc_comment)]
#[command(group(ArgGroup::new("mode").required(true).args(["prep", "pred"])))]
struct Args {
    /// Split mode: the prepared split directory (a `prep` output such as runs/prep/test),
    /// whose manifest.json and rgb.npy give the ground truth.
    #[arg(long, value_name = "DIR", requires_all = ["render", "out"],
          conflicts_with_all = ["pred", "gt"])]
    prep: Option<PathBuf>,
    /// Split mode: the directory the `render` stage wrote, holding <name>_d<level>.exr
    /// for every image and level of the split.
    #[arg(long, value_name = "DIR", requires = "prep")]
    render: Option<PathBuf>,
    /// Split mode: where to write scores.json and scores.md (created if needed).
    #[arg(long, value_name = "DIR", requires = "prep")]
    out: Option<PathBuf>,
    /// Split mode: the method name recorded in scores.json and used as the table's row
    /// label (default: the render directory).
    #[arg(long, value_name = "NAME", requires = "prep")]
    method: Option<String>,
    /// Pair mode: the predicted image, .exr (linear light) or .png (sRGB).
    #[arg(long, value_name = "FILE", requires = "gt")]
    pred: Option<PathBuf>,
    /// Pair mode: the ground-truth image, .png (sRGB) or .exr (linear light).
    #[arg(long, value_name = "FILE", requires = "pred")]
    gt: Option<PathBuf>,
    /// Pair mode: the background that PNG alpha is composited over (rgb·a + bg·(1−a)).
    #[arg(long, value_enum, default_value_t = Bg::White)]
    bg: Bg,
    /// LPIPS weights: an .npz written by `make lpips-weights` (data/lpips/alex.npz for the
    /// AlexNet backbone, data/lpips/vgg.npz for VGG-16). Without it LPIPS is n/a.
    #[arg(long, value_name = "FILE")]
    lpips_weights: Option<PathBuf>,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Bg {
    White,
    Black,
}

fn run(args: Args) -> Result<()> {
    let lpips = match &args.lpips_weights {
        Some(p) => Some(LpipsNet::load(p).context("--lpips-weights")?),
        None => None,
    };
    if let (Some(pred), Some(gt)) = (&args.pred, &args.gt) {
        let bg = match args.bg {
            Bg::White => 1.0,
            Bg::Black => 0.0,
        };
        return pair(pred, gt, bg, lpips.as_ref());
    }
    // clap guarantees the split-mode arguments here (group `mode` + requires_all).
    let (Some(prep), Some(render), Some(out)) = (&args.prep, &args.render, &args.out) else {
        anyhow::bail!("give either --prep, --render and --out, or --pred and --gt");
    };
    split(prep, render, out, args.method.as_deref(), lpips.as_ref())
}

/// Pair mode: scores one image against another and prints the metrics.
fn pair(pred: &Path, gt: &Path, bg: f32, lpips: Option<&LpipsNet>) -> Result<()> {
    let s = score::score_pair(pred, gt, bg, lpips)?;
    println!(
        "{} vs {} ({}×{})",
        pred.display(),
        gt.display(),
        s.width,
        s.height
    );
    println!("PSNR {:.6} dB", s.psnr);
    match s.ssim {
        Some(v) => println!("SSIM {v:.6}"),
        None => println!(
            "SSIM n/a (images smaller than {} px)",
            msnerf::metrics::SSIM_WINDOW
        ),
    }
    match (s.lpips, lpips) {
        (Some(v), Some(net)) => println!(
            "LPIPS {v:.6} ({}{}; lower is better)",
            net.backbone().label(),
            net.random_seed()
                .map_or(String::new(), |s| format!(", RANDOM weights, seed {s}"))
        ),
        (_, Some(net)) => println!(
            "LPIPS n/a (images smaller than {} px, the {} minimum)",
            net.min_side(),
            net.backbone().label()
        ),
        (_, None) => println!("LPIPS n/a (no --lpips-weights)"),
    }
    Ok(())
}

/// Split mode: scores every render of a split, writes scores.json and scores.md, prints
/// the table.
fn split(
    prep: &Path,
    render: &Path,
    out: &Path,
    method: Option<&str>,
    lpips: Option<&LpipsNet>,
) -> Result<()> {
    msnerf::io::ensure_writable_dir(out, "--out")?;
    let scores = score::score_split(prep, render, method, lpips)?;
    let (json, md) = score::write_scores(out, &scores)?;
    print!(
        "{}",
        score::markdown_table(&[(scores.display_name(), &scores)])
    );
    println!();
    let n_src = {
        let mut ids: Vec<usize> = scores.images.iter().map(|s| s.image).collect();
        ids.sort_unstable();
        ids.dedup();
        ids.len()
    };
    println!(
        "scored {} renders ({} images × {} levels) of scene {}, split {}",
        scores.images.len(),
        n_src,
        scores.levels.len(),
        scores.scene,
        scores.split
    );
    if scores.levels.iter().any(|l| l.ssim.is_none()) {
        println!(
            "SSIM undefined (—) for levels with images smaller than {} px",
            msnerf::metrics::SSIM_WINDOW
        );
    }
    match lpips {
        None => println!(
            "LPIPS n/a: no --lpips-weights (`make lpips-weights` writes data/lpips/alex.npz)"
        ),
        Some(net) if scores.levels.iter().any(|l| l.lpips.is_none()) => println!(
            "LPIPS undefined (—) for levels with images smaller than {} px ({})",
            net.min_side(),
            net.backbone().label()
        ),
        Some(_) => {}
    }
    println!("wrote {}", json.display());
    println!("wrote {}", md.display());
    Ok(())
}

fn main() {
    let args = Args::parse();
    if let Err(e) = run(args) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
