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
use crate::metrics::{self, BackgroundPixel};
use crate::stages::score::{self, Scores};
use crate::stages::seeds::{Paired, Spread};

/// One method's results, read from its run directory.
#[derive(Clone)]
pub struct MethodRun {
    pub method: String,
    /// The seed it was trained with (its checkpoint's preset), if recorded.
    pub seed: Option<u64>,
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
        seed: json_field(&dir.train_summary(), "seed").map(|v| v as u64),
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

/// Writes one comparison figure per (test image, level), columns ground truth then `runs`
/// in order, 4 px gaps, four rows: the whole view upscaled to about `display` pixels; the
/// ground truth's most detailed window zoomed; the error |pred − gt| (max over channels,
/// sRGB) on one colour scale shared by the row, its colour bar under the ground truth;
/// and the background mask of [`metrics::background_errors`]: ground-truth background
/// (alpha 0) white where the render is within [`metrics::BACKGROUND_THRESHOLD`], red where
/// it is off by more, the object grey (the mask row needs a split prepared with coverage).
pub fn write_figures(
    prep_split: &Path,
    runs: &[MethodRun],
    levels: &[u32],
    out_dir: &Path,
    display: usize,
) -> Result<Vec<PathBuf>> {
    check_figure_options(levels, display)?;
    let m = SplitManifest::load(prep_split)?;
    let truth = score::GroundTruth::open(prep_split, &m)?;
    let mut written = Vec::new();
    for e in m.images.iter().filter(|e| levels.contains(&e.level)) {
        let (w, h) = (e.width as usize, e.height as usize);
        let gt_f = truth.block(e.ray_offset, e.ray_count)?;
        let alpha = truth.alpha(e.ray_offset, e.ray_count)?;
        let to_u8 = |px: &[[f32; 3]]| -> Vec<[u8; 3]> {
            px.iter().map(|p| p.map(image::to_u8_round)).collect()
        };
        let mut columns = vec![to_u8(&gt_f)];
        let mut errors = Vec::new();
        let mut masks = Vec::new();
        for r in runs {
            let path = score::render_path(&r.render_dir, e);
            let (pw, ph, pred) = score::read_exr_srgb(&path)?;
            if (pw, ph) != (w, h) {
                anyhow::bail!(
                    "{}: render is {pw}×{ph}, the split's image {}×{}",
                    path.display(),
                    w,
                    h
                );
            }
            columns.push(to_u8(&pred));
            errors.push(
                pred.iter()
                    .zip(&gt_f)
                    .map(|(p, g)| (0..3).map(|c| (p[c] - g[c]).abs()).fold(0f32, f32::max))
                    .collect::<Vec<f32>>(),
            );
            if let Some(a) = &alpha {
                masks.push(metrics::background_errors(
                    &pred,
                    &gt_f,
                    a,
                    metrics::BACKGROUND_THRESHOLD,
                )?);
            }
        }
        let names = panel_names(runs, &e.name, e.level);
        let k = (display / w.max(1)).max(1);
        let mut rows = vec![Row::views(&columns, w, h, k, names)];
        rows.push(Row::zooms(&columns, w, h, display));
        rows.push(Row::errors(&errors, w, h, k));
        if let Some(a) = &alpha {
            rows.push(Row::masks(a, &masks, w, h, k));
        }
        let fig = Figure::compose(rows);
        let path = out_dir.join(format!("{}_d{}.png", e.name, e.level));
        fig.write(&path)?;
        written.push(path);
    }
    Ok(written)
}

/// One panel: RGB8 pixels, width, height.
type Panel = (Vec<[u8; 3]>, usize, usize);

/// One row of a figure: a panel per column, and a label per column written above it (an
/// empty label writes nothing; a row with none has no label strip).
struct Row {
    panels: Vec<Panel>,
    labels: Vec<String>,
    /// Text inside the panel of column 0 (x, y, text): a colour bar's ticks.
    ticks: Vec<(usize, usize, String)>,
}

impl Row {
    fn views(columns: &[Vec<[u8; 3]>], w: usize, h: usize, k: usize, names: Vec<String>) -> Row {
        Row {
            panels: columns
                .iter()
                .map(|px| (upscale(px, w, h, k), w * k, h * k))
                .collect(),
            labels: names,
            ticks: Vec::new(),
        }
    }

    /// The ground truth's most detailed window of every column, zoomed.
    fn zooms(columns: &[Vec<[u8; 3]>], w: usize, h: usize, display: usize) -> Row {
        let side = (w / 4).max(4).min(w).min(h);
        let (cx, cy) = detail_window(&columns[0], w, h, side);
        let zk = (display / side).max(1);
        let panels = columns
            .iter()
            .map(|px| {
                let crop: Vec<[u8; 3]> = (0..side)
                    .flat_map(|y| (0..side).map(move |x| (x, y)))
                    .map(|(x, y)| px[(cy + y) * w + cx + x])
                    .collect();
                (upscale(&crop, side, side, zk), side * zk, side * zk)
            })
            .collect();
        Row {
            panels,
            labels: Vec::new(),
            ticks: Vec::new(),
        }
    }

    /// Error maps on one scale [0, vmax] (vmax: the row's largest error, rounded up to a
    /// round number); column 0 holds the colour bar.
    fn errors(errors: &[Vec<f32>], w: usize, h: usize, k: usize) -> Row {
        let largest = errors.iter().flatten().copied().fold(0f32, f32::max);
        let vmax = round_up(largest.max(1e-3) as f64);
        let (tw, th) = (w * k, h * k);
        let bar_h = (th / 5).clamp(6, 24);
        let mut bar = vec![[255u8; 3]; tw * th];
        for y in 0..bar_h {
            for x in 0..tw {
                bar[y * tw + x] = colour_map(x as f64 / (tw.max(2) - 1) as f64);
            }
        }
        let mut panels = vec![(bar, tw, th)];
        let mut labels = vec![format!("|pred − gt|, 0 to {vmax}")];
        for e in errors {
            let px: Vec<[u8; 3]> = e
                .iter()
                .map(|&v| colour_map((v as f64 / vmax).min(1.0)))
                .collect();
            panels.push((upscale(&px, w, h, k), tw, th));
            let mean = e.iter().map(|&v| v as f64).sum::<f64>() / e.len().max(1) as f64;
            labels.push(format!("mean {mean:.3}"));
        }
        let ticks = [0.0, 0.5, 1.0]
            .iter()
            .map(|&f| {
                let x = (f * tw.saturating_sub(30) as f64) as usize;
                (x, bar_h, format!("{}", round_digits(f * vmax)))
            })
            .collect();
        Row {
            panels,
            labels,
            ticks,
        }
    }

    /// The ground truth's background (column 0: white background, grey object) and each
    /// render's off background pixels in red.
    fn masks(alpha: &[f32], masks: &[Vec<BackgroundPixel>], w: usize, h: usize, k: usize) -> Row {
        const OBJECT: [u8; 3] = [190, 190, 190];
        const OFF: [u8; 3] = [220, 20, 20];
        let gt: Vec<[u8; 3]> = alpha
            .iter()
            .map(|&a| if a == 0.0 { [255; 3] } else { OBJECT })
            .collect();
        let mut panels = vec![(upscale(&gt, w, h, k), w * k, h * k)];
        let mut labels = vec!["background (alpha 0)".to_string()];
        for m in masks {
            let px: Vec<[u8; 3]> = m
                .iter()
                .map(|p| match p {
                    BackgroundPixel::Object => OBJECT,
                    BackgroundPixel::Clear => [255; 3],
                    BackgroundPixel::Off => OFF,
                })
                .collect();
            panels.push((upscale(&px, w, h, k), w * k, h * k));
            let (n, off) = metrics::background_counts(m);
            labels.push(if n == 0 {
                "no background".to_string()
            } else {
                format!(
                    "off > {}: {:.2}%",
                    metrics::BACKGROUND_THRESHOLD,
                    100.0 * off as f64 / n as f64
                )
            });
        }
        Row {
            panels,
            labels,
            ticks: Vec::new(),
        }
    }
}

/// The smallest of 1, 2, 2.5, 5 × 10^k at least `v`.
fn round_up(v: f64) -> f64 {
    let p = 10f64.powf(v.log10().floor());
    let m = [1.0, 2.0, 2.5, 5.0, 10.0]
        .into_iter()
        .find(|m| m * p >= v * (1.0 - 1e-9))
        .unwrap_or(10.0);
    round_digits(m * p)
}

/// `v` without binary noise in its last digits (0.30000000000000004 → 0.3).
fn round_digits(v: f64) -> f64 {
    format!("{v:.6}").parse().unwrap_or(v)
}

/// A dark-to-bright colour ramp (black, purple, red, orange, pale yellow: the shape of
/// matplotlib's inferno) at `t` in [0, 1].
fn colour_map(t: f64) -> [u8; 3] {
    const STOPS: [[f64; 3]; 5] = [
        [0.0, 0.0, 4.0],
        [87.0, 16.0, 110.0],
        [188.0, 55.0, 84.0],
        [249.0, 142.0, 9.0],
        [252.0, 255.0, 164.0],
    ];
    let t = t.clamp(0.0, 1.0) * (STOPS.len() - 1) as f64;
    let i = (t.floor() as usize).min(STOPS.len() - 2);
    let f = t - i as f64;
    [0, 1, 2].map(|c| (STOPS[i][c] * (1.0 - f) + STOPS[i + 1][c] * f).round() as u8)
}

/// A comparison figure: rows of panels in columns, as RGB8 bytes.
struct Figure {
    rgb: Vec<u8>,
    width: usize,
    height: usize,
    /// Text to draw: (x, y, text).
    texts: Vec<(usize, usize, String)>,
}

impl Figure {
    /// Lays out `rows`: every column as wide as its widest panel, a label strip above each
    /// row that has labels (when there is a font to write them), 4 px gaps.
    fn compose(rows: Vec<Row>) -> Self {
        let gap = 4;
        let font = crate::stages::font::register_font();
        let cols = rows.iter().map(|r| r.panels.len()).max().unwrap_or(0);
        let col_w: Vec<usize> = (0..cols)
            .map(|c| {
                rows.iter()
                    .filter_map(|r| r.panels.get(c))
                    .map(|p| p.1)
                    .max()
                    .unwrap_or(0)
            })
            .collect();
        let col_x: Vec<usize> = (0..cols)
            .map(|c| col_w[..c].iter().sum::<usize>() + c * gap)
            .collect();
        let fig_w = col_w.iter().sum::<usize>() + cols.saturating_sub(1) * gap;
        let strip = |r: &Row| {
            if font && r.labels.iter().any(|l| !l.is_empty()) {
                LABEL_STRIP
            } else {
                0
            }
        };
        let row_h: Vec<usize> = rows
            .iter()
            .map(|r| strip(r) + r.panels.iter().map(|p| p.2).max().unwrap_or(0))
            .collect();
        let fig_h = row_h.iter().sum::<usize>() + rows.len().saturating_sub(1) * gap;
        let mut fig = vec![[255u8; 3]; fig_w * fig_h];
        let mut texts = Vec::new();
        let mut y0 = 0;
        for (r, row) in rows.iter().enumerate() {
            let top = y0 + strip(row);
            for (c, (px, pw, ph)) in row.panels.iter().enumerate() {
                for y in 0..*ph {
                    let at = (top + y) * fig_w + col_x[c];
                    fig[at..at + pw].copy_from_slice(&px[y * pw..(y + 1) * pw]);
                }
                if font && strip(row) > 0 {
                    if let Some(l) = row.labels.get(c).filter(|l| !l.is_empty()) {
                        texts.push((col_x[c], y0, l.clone()));
                    }
                }
            }
            if font {
                for (x, dy, text) in &row.ticks {
                    texts.push((col_x[0] + x, top + dy, text.clone()));
                }
            }
            y0 += row_h[r] + gap;
        }
        Figure {
            rgb: fig.iter().flatten().copied().collect(),
            width: fig_w,
            height: fig_h,
            texts,
        }
    }

    /// Draws the texts and writes the PNG, atomically.
    fn write(mut self, path: &Path) -> Result<()> {
        if !self.texts.is_empty() {
            draw_labels(&mut self.rgb, self.width, self.height, &self.texts)?;
        }
        image::write_png_rgb8(path, self.width as u32, self.height as u32, &self.rgb)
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

/// Writes `labels` (left edge, top, text) into an RGB8 figure.
fn draw_labels(
    rgb: &mut [u8],
    width: usize,
    height: usize,
    labels: &[(usize, usize, String)],
) -> Result<()> {
    use plotters::prelude::*;
    let root = BitMapBackend::with_buffer(rgb, (width as u32, height as u32)).into_drawing_area();
    let style = ("sans-serif", 15).into_font().color(&BLACK);
    for (x0, y0, text) in labels {
        root.draw_text(text, &style, (*x0 as i32 + 3, *y0 as i32 + 3))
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
    let seeds: Vec<Vec<&MethodRun>> = runs.iter().map(|r| vec![r]).collect();
    s.push_str(&background_table(&seeds));
    let names: Vec<&str> = runs.iter().map(|r| r.method.as_str()).collect();
    s.push_str(&figures_section(&names, figures, figure_base));
    s
}

fn figures_section(names: &[&str], figures: &[PathBuf], figure_base: &Path) -> String {
    let mut s = format!(
        "\n## Figures\n\nColumns: ground truth, {}. \
         Rows: the whole view (nearest-neighbour upscaled); \
         the ground truth's most detailed window, zoomed; \
         the error |pred − gt| (max over channels, sRGB) on one colour scale per figure, \
         its colour bar under the ground truth; \
         the ground-truth background (alpha 0) with the pixels off by more than {} in red.\n\n",
        names.join(", "),
        metrics::BACKGROUND_THRESHOLD
    );
    for f in figures {
        let rel = f.strip_prefix(figure_base).unwrap_or(f);
        s.push_str(&format!("![{}]({})\n\n", rel.display(), rel.display()));
    }
    s
}

/// The levels of the first run, (level, column label), by increasing level.
fn level_columns(seeds: &[Vec<&MethodRun>]) -> Vec<(u32, String)> {
    seeds
        .first()
        .and_then(|v| v.first())
        .map(|r| {
            r.scores
                .levels
                .iter()
                .map(|l| (l.level, l.label.clone()))
                .collect()
        })
        .unwrap_or_default()
}

/// The spurious-background table: per method and scale, the fraction of ground-truth
/// background pixels rendered off by more than the threshold, over seeds.
fn background_table(seeds: &[Vec<&MethodRun>]) -> String {
    let cols = level_columns(seeds);
    let has = seeds
        .iter()
        .flatten()
        .any(|r| r.scores.background_threshold.is_some());
    let mut s = String::from("\n## Spurious background pixels\n\n");
    if !has {
        s.push_str("n/a: the split was prepared without coverage (`alpha.npy`; rerun `prep`).\n");
        return s;
    }
    s.push_str(&format!(
        "Per scale, the percentage of ground-truth background pixels (alpha 0) whose \
         render is off by more than {} in some channel (sRGB, [0, 1]); pooled over the \
         test views{}. — : no background pixels at that scale.\n\n",
        metrics::BACKGROUND_THRESHOLD,
        if seeds.iter().any(|v| v.len() > 1) {
            "; mean ± std (min–max) over seeds"
        } else {
            ""
        }
    ));
    s.push_str(&header(&cols, false));
    for runs in seeds {
        let mut cells = vec![runs[0].method.clone()];
        for (level, _) in &cols {
            let v: Vec<f64> = runs
                .iter()
                .filter_map(|r| level_of(&r.scores, *level)?.background_off_fraction)
                .collect();
            cells.push(if v.len() == runs.len() {
                Spread::of(&v).map_or("—".into(), |sp| sp.format(2, 100.0))
            } else {
                "—".into()
            });
        }
        s.push_str(&format!("| {} |\n", cells.join(" | ")));
    }
    s
}

fn level_of(s: &Scores, level: u32) -> Option<&score::LevelScore> {
    s.levels.iter().find(|l| l.level == level)
}

/// `| Method | <levels> | (Avg) |` and the alignment row.
fn header(cols: &[(u32, String)], avg: bool) -> String {
    let mut h: Vec<String> = vec!["Method".into()];
    h.extend(cols.iter().map(|c| c.1.clone()));
    if avg {
        h.push("Avg".into());
    }
    format!(
        "| {} |\n|---|{}\n",
        h.join(" | "),
        "---:|".repeat(h.len() - 1)
    )
}

/// One method's results over seeds: `runs[i]` is the run of seed i (the i-th run name).
pub struct MethodSeeds<'a> {
    pub method: &'a str,
    pub runs: Vec<&'a MethodRun>,
}

/// A metric of one run at a level (`None`: the average over levels).
fn metric(r: &MethodRun, level: Option<u32>, ssim: bool) -> Option<f64> {
    let s = &r.scores;
    match (level, ssim) {
        (Some(l), false) => level_of(s, l).map(|x| x.psnr),
        (Some(l), true) => level_of(s, l).and_then(|x| x.ssim),
        (None, false) => Some(s.avg.psnr),
        (None, true) => s.avg.ssim,
    }
}

/// The values of a metric over seeds, if every seed has it.
fn over_seeds(runs: &[&MethodRun], level: Option<u32>, ssim: bool) -> Option<Vec<f64>> {
    runs.iter().map(|r| metric(r, level, ssim)).collect()
}

/// The report over several seeds: for every method and scale mean ± standard deviation
/// and range of PSNR and SSIM, the paired PSNR difference of every method against
/// `baseline` (per seed, then its spread and in how many seeds its sign holds), the
/// spurious-background table and the costs. `methods[m].runs[i]` is seed i's run.
#[allow(clippy::too_many_arguments)]
pub fn markdown_seeds(
    scene: &str,
    preset: &str,
    run_names: &[String],
    methods: &[MethodSeeds],
    baseline: &str,
    background: &Scores,
    figures: &[PathBuf],
    figure_base: &Path,
) -> String {
    let n = run_names.len();
    let seeds: Vec<Vec<&MethodRun>> = methods.iter().map(|m| m.runs.clone()).collect();
    let cols = level_columns(&seeds);
    let mut levels: Vec<Option<u32>> = cols.iter().map(|c| Some(c.0)).collect();
    levels.push(None);
    let names: Vec<String> = run_names.iter().map(|r| format!("`{r}`")).collect();
    let mut s = format!(
        "# Method comparison: scene `{scene}`, preset `{preset}`, {n} seeds\n\n\
         Runs {} (one per seed): every method trained on the same multiscale rays with the \
         same iteration budget, seed i of every method with the same seed. Per cell: mean \
         ± standard deviation over seeds (sample, n − 1) and the range (min–max). \
         Avg is the mean over scales. Every seed's scores: `compare/{}/scores.json`.\n",
        names.join(", "),
        run_names[0]
    );
    for (title, ssim, digits) in [("PSNR (dB)", false, 2), ("SSIM", true, 4)] {
        s.push_str(&format!("\n## {title}\n\n"));
        s.push_str(&header(&cols, true));
        for m in methods {
            let mut cells = vec![m.method.to_string()];
            for l in &levels {
                cells.push(
                    over_seeds(&m.runs, *l, ssim)
                        .and_then(|v| Spread::of(&v))
                        .map_or("—".into(), |sp| sp.format(digits, 1.0)),
                );
            }
            s.push_str(&format!("| {} |\n", cells.join(" | ")));
        }
        let mut cells = vec!["*background only*".to_string()];
        for l in &levels {
            let v = match (l, ssim) {
                (Some(l), false) => level_of(background, *l).map(|x| x.psnr),
                (Some(l), true) => level_of(background, *l).and_then(|x| x.ssim),
                (None, false) => Some(background.avg.psnr),
                (None, true) => background.avg.ssim,
            };
            cells.push(v.map_or("—".into(), |v| format!("{v:.digits$}")));
        }
        s.push_str(&format!("| {} |\n", cells.join(" | ")));
    }
    if let Some(base) = methods.iter().find(|m| m.method == baseline) {
        s.push_str(&format!(
            "\n## Paired PSNR difference against `{baseline}` (dB)\n\n\
             Per cell: the difference method − {baseline} of each seed (same seed, same \
             rays), then their mean ± std, and in how many seeds the sign of the mean \
             holds. **Bold**: the sign holds in every seed; otherwise the difference is \
             within the seed spread.\n\n"
        ));
        s.push_str(&header(&cols, true));
        for m in methods.iter().filter(|m| m.method != baseline) {
            let mut cells = vec![m.method.to_string()];
            for l in &levels {
                let p = over_seeds(&m.runs, *l, false)
                    .zip(over_seeds(&base.runs, *l, false))
                    .and_then(|(a, b)| Paired::of(&a, &b));
                cells.push(p.map_or("—".into(), |p| paired_cell(&p)));
            }
            s.push_str(&format!("| {} |\n", cells.join(" | ")));
        }
    }
    s.push_str(&background_table(&seeds));
    s.push_str(
        "\n## Cost (mean over seeds)\n\n\
         | Method | Train (s) | Render (s) | Parameters |\n|---|---:|---:|---:|\n",
    );
    let mean_of = |v: Vec<Option<f64>>| -> Option<f64> {
        let v: Option<Vec<f64>> = v.into_iter().collect();
        v.and_then(|v| Spread::of(&v)).map(|sp| sp.mean)
    };
    for m in methods {
        s.push_str(&format!(
            "| {} | {} | {} | {} |\n",
            m.method,
            fmt_opt(mean_of(m.runs.iter().map(|r| r.train_seconds).collect()), 1),
            fmt_opt(
                mean_of(m.runs.iter().map(|r| r.render_seconds).collect()),
                1
            ),
            m.runs[0].num_params.map_or("—".into(), |n| n.to_string())
        ));
    }
    let method_names: Vec<&str> = methods.iter().map(|m| m.method).collect();
    s.push_str(&format!("\nFigures: seed run `{}`.\n", run_names[0]));
    s.push_str(&figures_section(&method_names, figures, figure_base));
    s
}

/// `+0.41, +0.62, +0.30 → +0.44 ± 0.16 (3/3)`, bold when the sign holds in every seed.
fn paired_cell(p: &Paired) -> String {
    let per: Vec<String> = p.diffs.iter().map(|d| format!("{d:+.2}")).collect();
    let summary = format!(
        "{:+.2} ± {:.2} ({}/{})",
        p.spread.mean,
        p.spread.std.unwrap_or(0.0),
        p.sign_holds,
        p.diffs.len()
    );
    if p.consistent() {
        format!("{} → **{summary}**", per.join(", "))
    } else {
        format!("{} → {summary}", per.join(", "))
    }
}

/// Every seed's scores in one file (`compare/<first run>/scores.json`).
#[derive(serde::Serialize)]
pub struct SeedRows<'a> {
    pub scene: &'a str,
    pub runs: &'a [String],
    /// One row per (method, run), method-major.
    pub rows: Vec<SeedRow<'a>>,
}

#[derive(serde::Serialize)]
pub struct SeedRow<'a> {
    pub method: &'a str,
    pub run: &'a str,
    pub seed: Option<u64>,
    pub scores: &'a Scores,
}
