//! `prep`: a Blender dataset or an LLFF capture → multiscale ray tables (`msnerf::stages::prep`).

use clap::Parser;
use msnerf::data::pyramid::Mode;
use std::path::PathBuf;
use std::process::ExitCode;

/// Turns a Blender-format dataset (transforms_{split}.json + RGBA PNGs) or an LLFF
/// capture (poses_bounds.npy + images/, images_<factor>/; the scene config says which)
/// into a 4-level pyramid (full, 1/2, 1/4, 1/8) and per-ray tables: for each split,
/// <out>/<split>/ gets the level images, one .npy per ray attribute (origins, directions,
/// footprint, focal, radius, near, far, level, image, pixel_x, pixel_y, rgb, lossmult;
/// viewdirs for NDC scenes) and manifest.json, which documents every array and is
/// written last. LLFF captures are rescaled, recentred and split every 8th image
/// (train, val = test, test); forward-facing scenes get NDC rays.
#[derive(Parser, Debug)]
#[command(name = "prep", version)]
struct Args {
    /// Dataset directory holding transforms_{split}.json and the images, or an LLFF
    /// capture's poses_bounds.npy and images/
    /// [default: the scene config's `data`, e.g. data/nerf_synthetic/lego for lego].
    #[arg(long, value_name = "DIR")]
    data: Option<PathBuf>,

    /// Output directory: split S is written to OUT/S/ (not needed with --compare-modes).
    #[arg(long, value_name = "DIR", required_unless_present = "compare_modes")]
    out: Option<PathBuf>,

    /// Scene config, by name (checkers, lego, or ./pipelines/scenes/NAME.toml) or as a path to
    /// a .toml. It gives the background the images are composited over, the near/far ray
    /// bounds and the default --data. Without it, --data is read with the references'
    /// defaults for its layout (Blender: white, near 2, far 6; LLFF: NDC, images_4/).
    #[arg(long, value_name = "NAME_OR_TOML", required_unless_present = "data")]
    scene: Option<String>,

    /// How the lower levels are made: exact = what a camera with 2^j× bigger pixels sees;
    /// mipnerf = Mip-NeRF's convert_blender_data.py bit for bit, composited at load time.
    #[arg(long, value_enum, default_value_t = Mode::Exact)]
    mode: Mode,

    /// Comma-separated splits to prepare; each needs transforms_{split}.json.
    #[arg(
        long,
        value_name = "LIST",
        value_delimiter = ',',
        default_value = "train,val,test"
    )]
    splits: Vec<String>,

    /// Number of pyramid levels (level j is 1/2^j of full resolution; image sizes must be
    /// divisible by 2^(levels−1)).
    #[arg(long, default_value_t = msnerf::data::pyramid::DEFAULT_LEVELS,
          value_parser = clap::value_parser!(u32)
              .range(1..=msnerf::data::pyramid::MAX_LEVELS as i64))]
    levels: u32,

    /// Instead of preparing, measure how far the mipnerf ground truth is from the exact
    /// one (PSNR per level; opaque, silhouette and transparent regions) and print it.
    /// Nothing is written.
    #[arg(long)]
    compare_modes: bool,

    /// Do not draw the progress bar (it is also hidden when stderr is not a terminal).
    #[arg(long)]
    no_progress: bool,
}

fn run(args: Args) -> anyhow::Result<()> {
    let scene = match (&args.scene, &args.data) {
        (Some(name), _) => msnerf::config::load_scene(name)?,
        (None, Some(dir)) => {
            let (scene, which) = msnerf::config::SceneConfig::defaults_for(dir)?;
            println!("prep: no --scene: {} is {which}", dir.display());
            scene
        }
        (None, None) => anyhow::bail!(
            "pass --scene NAME_OR_TOML, or --data DIR of a Blender dataset or LLFF capture"
        ),
    };
    let data = match (&args.data, &scene.data) {
        (Some(d), _) => d.clone(),
        (None, Some(d)) => PathBuf::from(d),
        (None, None) => anyhow::bail!(
            "scene '{}' names no dataset directory: pass --data DIR \
             (the directory holding transforms_train.json)",
            scene.name
        ),
    };
    let out = args.out.clone().unwrap_or_default();
    let mut opts = msnerf::stages::prep::PrepOptions::new(&data, &out, &scene);
    opts.mode = args.mode;
    opts.splits = args.splits.iter().map(|s| s.trim().to_string()).collect();
    opts.levels = args.levels;
    opts.progress = !args.no_progress;

    if args.compare_modes {
        for c in msnerf::stages::prep::compare(&opts)? {
            println!("{c}");
        }
        return Ok(());
    }
    println!(
        "prep: {} → {} (scene {}, mode {}, {} levels, splits {})",
        data.display(),
        out.display(),
        scene.name,
        opts.mode,
        opts.levels,
        opts.splits.join(",")
    );
    let summary = msnerf::stages::prep::run(&opts)?;
    println!("{summary}");
    Ok(())
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("prep: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
