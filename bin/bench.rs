//! `bench`: training-step and render throughput per method and architecture.

use clap::Parser;
use std::path::PathBuf;

/// Measures, for each architecture (preset) and method, the training step (broken down
/// into sampling, encoding, MLP forward, MLP backward, compositing, optimizer), its rays/s,
/// samples/s and GFLOP/s, render rays/s, and peak memory, against matrix-product ceilings
/// measured in the same run with the same thread count (RAYON_NUM_THREADS): at each
/// architecture's own layer width and at 256, through gemm 0.19 and through the fused
/// network's kernel. The own-width ceiling is measured again just before and just after
/// each configuration, and its percentages compare with the mean of those two, so that a
/// machine whose speed drifts (a shared host) is compared with itself at the time. Times
/// are wall clock and CPU seconds (robust to other jobs' load).
/// Prints a Markdown table and writes JSON. It reports; it asserts nothing.
#[derive(Parser, Debug)]
#[command(name = "bench", version)]
struct Args {
    /// Architectures, as preset names (their model and sample counts are used).
    #[arg(long, value_delimiter = ',', default_value = "cpu,paper")]
    archs: Vec<String>,
    /// Methods.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "nerf,scale_raw,scale_pe,mipnerf"
    )]
    methods: Vec<String>,
    /// MLP evaluations per training step (the batch is sized to match).
    #[arg(long, default_value_t = 65536)]
    samples: usize,
    /// Timed steps per configuration (after one warm-up step).
    #[arg(long, default_value_t = 3)]
    steps: usize,
    /// Data-parallel shard counts to measure side by side (1 = one pass over the batch).
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    shards: Vec<usize>,
    /// Where to write the JSON report.
    #[arg(long, default_value = "work/bench.json")]
    out: PathBuf,
}

fn main() {
    let a = Args::parse();
    let run = || -> anyhow::Result<()> {
        use msnerf::config::check::{self, Origin};
        check::count(Origin::Flag, "samples", a.samples, 1, 1 << 24)?;
        check::count(Origin::Flag, "steps", a.steps, 1, 1000)?;
        for &k in &a.shards {
            check::count(Origin::Flag, "shards", k, 1, 256)?;
        }
        let sgemm = msnerf::stages::bench::sgemm_ceiling(65536, 256, 9);
        let threads = rayon::current_num_threads();
        let sgemm_sharded = msnerf::stages::bench::sgemm_sharded_ceiling(65536, 256, 9, threads);
        let dfdx_sharded =
            msnerf::stages::bench::dfdx_matmul_sharded_gflops(65536, 256, 9, threads);
        eprintln!(
            "bench: sgemm ceiling {sgemm:.1} GFLOP/s ({threads} threads), {sgemm_sharded:.1} \
             GFLOP/s as {threads} one-thread shards; dfdx's matmul {dfdx_sharded:.1} GFLOP/s \
             as shards"
        );
        let presets = a
            .archs
            .iter()
            .map(|arch| msnerf::config::load_preset(arch))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let ceilings = ceilings(&presets, threads);
        let mut rows = Vec::new();
        for (arch, preset) in a.archs.iter().zip(&presets) {
            for m in &a.methods {
                let method = msnerf::method::Method::load(m, preset)?;
                for &k in &a.shards {
                    eprintln!("bench: {arch} / {m} / {k} shard(s) …");
                    rows.push(msnerf::stages::bench::bench_one(
                        &method,
                        &preset.for_method(&method.name),
                        a.samples,
                        a.steps,
                        k,
                    )?);
                }
            }
        }
        let report = msnerf::stages::bench::BenchReport {
            threads,
            sgemm_gflops: sgemm,
            sgemm_sharded_gflops: sgemm_sharded,
            dfdx_matmul_sharded_gflops: dfdx_sharded,
            ceilings,
            rows,
            peak_rss_mib: msnerf::stages::bench::peak_rss_mib(),
        };
        println!("{}", msnerf::stages::bench::markdown(&report));
        msnerf::io::write_json(&a.out, &report)?;
        println!("wrote {}", a.out.display());
        Ok(())
    };
    if let Err(e) = run() {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

/// The ceiling at each architecture's own layer width, and at the paper's 256.
fn ceilings(
    presets: &[msnerf::config::PresetConfig],
    threads: usize,
) -> Vec<msnerf::stages::bench::Ceiling> {
    // The MLP presets' widths (other backbones have no layer width).
    let mut widths: Vec<usize> = presets.iter().filter_map(|p| p.model.width).collect();
    widths.push(256);
    widths.sort_unstable();
    widths.dedup();
    widths
        .iter()
        .map(|&w| {
            let c = msnerf::stages::bench::ceiling_at(w, 65536, 9, threads);
            eprintln!(
                "bench: ceiling at W = {w}: best {:.1} GFLOP/s, {:.1} per CPU second",
                c.gflops(),
                c.gflops_per_cpu_s()
            );
            c
        })
        .collect()
}
