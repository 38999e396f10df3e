//! The method comparison report (`make compare`): the study's Table 1 layout for every
//! method trained on the same data, with training time, render time and parameter count,
//! and side-by-side figures (ground truth, then each method) with a zoomed crop, like the
//! study's Figures 2 and 3.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

use crate::config::check::{self, Origin};
use crate::data::manifest::SplitManifest;
use crate::data::pyramid::MAX_LEVELS;
use crate::io::image;
use crate::io::run_dir::{render_summary, RunDir};
use crate::stages::score::{self, Scores};

/// One method's results, read from its run directory.
pub struct MethodRun {
    pub method: String,
    pub scores: Scores,
    pub train_seconds: Option<f64>,
    pub render_seconds: Option<f64>,
    pub num_params: Option<u64>,
    pub render_dir: PathBuf,
}

fn json_field(path: &Path, field: &str) -> Option<f64> {
    let text = std::fs::read_to_string(path).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    v.get(field)?.as_f64()
}

/// Reads a run directory's `scores.json`, `train_summary.json` and `render/<split>/`.
pub fn load_run(dir: &RunDir, method: &str, split: &str) -> Result<MethodRun> {
    let scores = score::load_scores(&dir.scores_json()).with_context(|| {
        format!("method '{method}': no scores (run `make score method={method}` first)")
    })?;
    let render_dir = dir.render(split);
    Ok(MethodRun {
        method: method.to_string(),
        scores,
        train_seconds: json_field(&dir.train_summary(), "elapsed_seconds"),
        render_seconds: json_field(&render_summary(&render_dir), "seconds"),
        num_params: json_field(&dir.train_summary(), "num_params").map(|v| v as u64),
        render_dir,
    })
}

/// Nearest-neighbour upscale of an RGB8 image by an integer factor.
fn upscale(px: &[[u8; 3]], w: usize, h: usize, k: usize) -> Vec<[u8; 3]> {
    let mut out = Vec::with_capacity(w * h * k * k);
    for y in 0..h * k {
        for x in 0..w * k {
            out.push(px[(y / k) * w + x / k]);
        }
    }
    out
}

/// The square window of side `side` with the most detail (largest luminance variance) in
/// the ground truth: where methods differ most visibly.
fn detail_window(px: &[[u8; 3]], w: usize, h: usize, side: usize) -> (usize, usize) {
    let lum =
        |p: [u8; 3]| (p[0] as f64 * 0.2126 + p[1] as f64 * 0.7152 + p[2] as f64 * 0.0722) / 255.0;
    let mut best = (0, 0, -1.0);
    let step = (side / 4).max(1);
    for y0 in (0..=h.saturating_sub(side)).step_by(step) {
        for x0 in (0..=w.saturating_sub(side)).step_by(step) {
            let (mut s, mut s2, mut n) = (0.0, 0.0, 0.0);
            for y in y0..y0 + side {
                for x in x0..x0 + side {
                    let l = lum(px[y * w + x]);
                    s += l;
                    s2 += l * l;
                    n += 1.0;
                }
            }
            let var = s2 / n - (s / n) * (s / n);
            if var > best.2 {
                best = (x0, y0, var);
            }
        }
    }
    (best.0, best.1)
}

/// Checks the figures' options (`compare --levels`, `--display`).
pub fn check_figure_options(levels: &[u32], display: usize) -> Result<()> {
    check::count(Origin::Flag, "display", display, 16, 4096)?;
    for &l in levels {
        check::count(
            Origin::Flag,
            "levels",
            l as usize,
            0,
            MAX_LEVELS as usize - 1,
        )?;
    }
    Ok(())
}

/// Writes one comparison figure per (test image, level): a top row with ground truth and
/// each method's render, upscaled to `display` pixels, and a bottom row with the same
/// zoomed crop of each. Columns: ground truth, then `runs` in order, 4 px gaps.
pub fn write_figures(
    prep_split: &Path,
    runs: &[MethodRun],
    levels: &[u32],
    out_dir: &Path,
    display: usize,
) -> Result<Vec<PathBuf>> {
    check_figure_options(levels, display)?;
    let m = SplitManifest::load(prep_split)?;
    let rgb_path = m.array_path(prep_split, "rgb")?;
    let mut written = Vec::new();
    for e in m.images.iter().filter(|e| levels.contains(&e.level)) {
        let gt: Vec<[u8; 3]> =
            crate::io::npy::read_rows::<f32>(&rgb_path, 3, e.ray_offset, e.ray_count)?
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]].map(image::to_u8_round))
                .collect();
        let mut columns = vec![gt];
        for r in runs {
            let path = r.render_dir.join(format!("{}_d{}.png", e.name, e.level));
            let img = image::read_png(&path)?;
            let px = img
                .pixels
                .iter()
                .map(|p| [0, 1, 2].map(|c| image::to_u8_round(p[c])));
            columns.push(px.collect());
        }
        let mut fig = Figure::compose(&columns, e.width as usize, e.height as usize, display);
        if fig.top > 0 {
            let names = panel_names(runs, &e.name, e.level);
            let labels: Vec<(usize, String)> = names
                .into_iter()
                .enumerate()
                .map(|(c, n)| (fig.column_x(c), n))
                .collect();
            draw_labels(&mut fig.rgb, fig.width, fig.height, &labels)?;
        }
        let path = out_dir.join(format!("{}_d{}.png", e.name, e.level));
        image::write_png_rgb8(&path, fig.width as u32, fig.height as u32, &fig.rgb)?;
        written.push(path);
    }
    Ok(written)
}

/// A comparison figure: the panels laid out in columns, as RGB8 bytes.
struct Figure {
    rgb: Vec<u8>,
    width: usize,
    height: usize,
    /// Height of the label strip above the panels (0 without a font).
    top: usize,
    /// Width of a column and the gap between columns.
    column: usize,
    gap: usize,
}

impl Figure {
    /// Lays out `columns` (w×h images): each upscaled to about `display` pixels on top, the
    /// ground truth's most detailed window zoomed below, the same window for every column.
    fn compose(columns: &[Vec<[u8; 3]>], w: usize, h: usize, display: usize) -> Self {
        let k = (display / w.max(1)).max(1);
        let side = (w / 4).max(4).min(w);
        let (cx, cy) = detail_window(&columns[0], w, h, side);
        let zk = (display / side).max(1);
        let (tw, th) = (w * k, h * k);
        let (zw, zh) = (side * zk, side * zk);
        let gap = 4;
        let cols = columns.len();
        let fig_w = cols * tw.max(zw) + (cols - 1) * gap;
        // A strip above the panels for their names, when there is a font to write them.
        let top = if crate::stages::font::register_font() {
            LABEL_STRIP
        } else {
            0
        };
        let fig_h = top + th + gap + zh;
        let mut fig = vec![[255u8; 3]; fig_w * fig_h];
        for (c, px) in columns.iter().enumerate() {
            let x0 = c * (tw.max(zw) + gap);
            let big = upscale(px, w, h, k);
            for y in 0..th {
                let row = (top + y) * fig_w + x0;
                fig[row..row + tw].copy_from_slice(&big[y * tw..(y + 1) * tw]);
            }
            let crop: Vec<[u8; 3]> = (0..side)
                .flat_map(|y| (0..side).map(move |x| (x, y)))
                .map(|(x, y)| px[(cy + y) * w + cx + x])
                .collect();
            let zoom = upscale(&crop, side, side, zk);
            for y in 0..zh {
                let row = (top + th + gap + y) * fig_w + x0;
                fig[row..row + zw].copy_from_slice(&zoom[y * zw..(y + 1) * zw]);
            }
        }
        Figure {
            rgb: fig.iter().flatten().copied().collect(),
            width: fig_w,
            height: fig_h,
            top,
            column: tw.max(zw),
            gap,
        }
    }

    /// Left edge of column `c`.
    fn column_x(&self, c: usize) -> usize {
        c * (self.column + self.gap)
    }
}

/// Height in pixels of the strip holding the panels' names.
const LABEL_STRIP: usize = 20;

/// The name of each panel of a figure: "ground truth", then each method with its PSNR on
/// this image at this level.
fn panel_names(runs: &[MethodRun], image: &str, level: u32) -> Vec<String> {
    let mut names = vec!["ground truth".to_string()];
    for r in runs {
        let psnr = r
            .scores
            .images
            .iter()
            .find(|s| s.name == image && s.level == level);
        names.push(match psnr {
            Some(s) => format!("{} {:.2} dB", r.method, s.psnr),
            None => r.method.clone(),
        });
    }
    names
}

/// Writes `labels` (left edge, text) into the top strip of an RGB8 figure.
fn draw_labels(
    rgb: &mut [u8],
    width: usize,
    height: usize,
    labels: &[(usize, String)],
) -> Result<()> {
    use plotters::prelude::*;
    let root = BitMapBackend::with_buffer(rgb, (width as u32, height as u32)).into_drawing_area();
    let style = ("sans-serif", 15).into_font().color(&BLACK);
    for (x0, text) in labels {
        root.draw_text(text, &style, (*x0 as i32 + 3, 3))
            .map_err(|e| anyhow::anyhow!("figure label {text:?}: {e:?}"))?;
    }
    root.present()
        .map_err(|e| anyhow::anyhow!("figure labels: {e:?}"))?;
    Ok(())
}

fn fmt_opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("—".to_string(), |x| format!("{x:.digits$}"))
}

/// The Markdown report: the per-scale table, the cost table and the figure list.
pub fn markdown(
    scene: &str,
    preset: &str,
    runs: &[MethodRun],
    background: &Scores,
    figures: &[PathBuf],
    figure_base: &Path,
) -> String {
    let mut rows: Vec<(String, &Scores)> =
        runs.iter().map(|r| (r.method.clone(), &r.scores)).collect();
    rows.push(("*background only*".into(), background));
    let mut s = format!("# Method comparison: scene `{scene}`, preset `{preset}`\n\n");
    s.push_str(
        "All methods trained on the same multiscale rays with the same seed and \
         iteration budget.\n",
    );
    s.push_str("PSNR (dB) and SSIM on the test views per scale; Avg is the mean over scales. ");
    let scores: Vec<&Scores> = runs.iter().map(|r| &r.scores).collect();
    s.push_str(&format!("{}.\n", score::lpips_sentence(&scores)));
    s.push_str(
        "*Background only*: a render with no density anywhere \
         (the background colour, or black, everywhere), what a collapsed run scores.\n\n",
    );
    s.push_str(&score::markdown_table(&rows));
    s.push_str("\nSmallest margin over *background only* across scales (PSNR dB): ");
    let margins: Vec<String> = runs
        .iter()
        .map(|r| {
            let m = r.scores.levels.iter().filter_map(|l| {
                let b = background.levels.iter().find(|b| b.level == l.level)?;
                Some(l.psnr - b.psnr)
            });
            format!("{} {:+.2}", r.method, m.fold(f64::INFINITY, f64::min))
        })
        .collect();
    s.push_str(&margins.join(", "));
    s.push('\n');
    s.push_str("\n| Method | Train (s) | Render (s) | Parameters |\n|---|---:|---:|---:|\n");
    for r in runs {
        s.push_str(&format!(
            "| {} | {} | {} | {} |\n",
            r.method,
            fmt_opt(r.train_seconds, 1),
            fmt_opt(r.render_seconds, 1),
            r.num_params.map_or("—".into(), |n| n.to_string())
        ));
    }
    let names: Vec<&str> = runs.iter().map(|r| r.method.as_str()).collect();
    s.push_str(&format!(
        "\n## Figures\n\nColumns: ground truth, {}. \
         Top: the whole view (nearest-neighbour upscaled); \
         bottom: the ground truth's most detailed window, zoomed.\n\n",
        names.join(", ")
    ));
    for f in figures {
        let rel = f.strip_prefix(figure_base).unwrap_or(f);
        s.push_str(&format!("![{}]({})\n\n", rel.display(), rel.display()));
    }
    s
}
