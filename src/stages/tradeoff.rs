//! What accuracy costs in time (`make tradeoff`): for every method, validation PSNR per
//! scale against training wall-clock seconds (from the periodic validation inside each
//! training run), and render PSNR and render seconds against samples per ray (re-rendering
//! the split with the trained checkpoint at several sample counts). Writes CSV, a
//! Markdown summary naming the Pareto front, and PNG plots.

use anyhow::{Context, Result};
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::config::check::{self, Origin};
use crate::data::manifest::{RayTable, SplitManifest};
use crate::io::run_dir::RunDir;
use crate::io::train_log::TrainLog;
use crate::render::chunked::{release_cached_buffers, render_chunked};
use crate::train::checkpoint::load_networks;

/// One validation point of a training run.
#[derive(Clone, Debug)]
pub struct TrainPoint {
    pub method: String,
    pub iteration: usize,
    pub seconds: f64,
    pub psnr: Vec<f64>,
}

/// One re-render of a split at a sample count.
#[derive(Clone, Debug)]
pub struct RenderPoint {
    pub method: String,
    pub n_coarse: usize,
    pub n_fine: usize,
    pub seconds: f64,
    /// Mean over images of the per-image PSNR, per level.
    pub psnr: Vec<f64>,
}

pub fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// The validation points of a run's training log.
pub fn read_training_curve(log: &Path, method: &str) -> Result<Vec<TrainPoint>> {
    let log = TrainLog::read(log).with_context(|| format!("method '{method}': train it first"))?;
    Ok(log
        .validations()
        .map(|(row, psnr)| TrainPoint {
            method: method.into(),
            iteration: row.iteration,
            seconds: row.elapsed,
            psnr: psnr.to_vec(),
        })
        .collect())
}

/// Renders every image block of a split with `n_coarse` + `n_fine` samples and returns
/// the per-level mean PSNR and the wall time.
pub fn render_point(
    checkpoint: &Path,
    split_dir: &Path,
    n_coarse: usize,
    n_fine: usize,
) -> Result<RenderPoint> {
    let (nets, meta) = load_networks(checkpoint)?;
    let m = SplitManifest::load(split_dir)?;
    let method = meta
        .method
        .clone()
        .with_samples(n_coarse, n_fine, "samples")?;
    let bg = m.background.colour();
    let levels = m.num_levels();
    let (mut sum, mut cnt) = (vec![0.0; levels], vec![0usize; levels]);
    let mut seconds = 0.0;
    for e in &m.images {
        let table = RayTable::load_range(split_dir, &m, e.ray_offset..e.ray_offset + e.ray_count)?;
        let t = Instant::now();
        let out = render_chunked(
            &nets,
            &method,
            bg,
            &table,
            0..e.ray_count,
            meta.preset.render.chunk_rays,
            |_| {},
        );
        seconds += t.elapsed().as_secs_f64();
        release_cached_buffers();
        let pred: Vec<[f32; 3]> = out
            .rgb
            .iter()
            .map(|p| p.map(|v| v.clamp(0.0, 1.0)))
            .collect();
        let psnr = crate::metrics::psnr(&pred, &table.rgb)?;
        sum[e.level as usize] += psnr.min(100.0);
        cnt[e.level as usize] += 1;
    }
    let psnr = sum
        .iter()
        .zip(&cnt)
        .map(|(s, &c)| s / c.max(1) as f64)
        .collect();
    Ok(RenderPoint {
        method: meta.method.name.clone(),
        n_coarse,
        n_fine,
        seconds,
        psnr,
    })
}

/// Indices of the points on the Pareto front of (cost ↓, quality ↑).
pub fn pareto_front(points: &[(f64, f64)]) -> Vec<usize> {
    (0..points.len())
        .filter(|&i| {
            !points.iter().enumerate().any(|(j, q)| {
                j != i
                    && q.0 <= points[i].0
                    && q.1 >= points[i].1
                    && (q.0 < points[i].0 || q.1 > points[i].1)
            })
        })
        .collect()
}

/// Ten distinct colours (matplotlib's "tab10"), so that the nine methods of one plot,
/// five MLP methods and four grid methods, each get their own; six made pairs share one.
const COLOURS: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// A line plot: one series per (label, points), x and y labels.
pub fn line_plot(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[(String, Vec<(f64, f64)>)],
    bands: &[Band],
    log_x: bool,
) -> Result<()> {
    let plot = LinePlot {
        title,
        x_label,
        y_label,
        series,
        bands,
        log_x,
        text: crate::stages::font::register_font(),
    };
    let Some((x, y)) = plot.axis_ranges() else {
        return Ok(());
    };
    // The bitmap backend picks the image format from the extension, so the temporary
    // name keeps `.png` last; it is renamed into place once complete.
    let tmp = path.with_extension("tmp.png");
    crate::io::ensure_parent(path)?;
    plot.draw(&tmp, path, x, y)?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot rename {}", tmp.display()))
}

/// The chart of a [`LinePlot`]: f64 axes on a bitmap, x ticks where [`x_ticks`] puts them.
type Chart<'a, 'b> = ChartContext<'a, BitMapBackend<'b>, Cartesian2d<Ticked, RangedCoordf64>>;

/// A linear f64 axis whose ticks are given ([`log_ticks`], [`linear_ticks`]) instead of
/// picked by plotters (which spaces them evenly, e.g. 25.119, 31.623 on a log axis).
pub struct Ticked {
    inner: RangedCoordf64,
    ticks: Vec<f64>,
}

impl Ranged for Ticked {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;
    fn map(&self, v: &f64, limit: (i32, i32)) -> i32 {
        self.inner.map(v, limit)
    }
    fn key_points<H: KeyPointHint>(&self, _hint: H) -> Vec<f64> {
        self.ticks.clone()
    }
    fn range(&self) -> std::ops::Range<f64> {
        self.inner.range()
    }
}

/// Round tick values in [lo, hi] for a log axis: the 1-2-5 steps of every decade, thinned
/// to the decades when that leaves at least 3 ticks, widened to every integer multiple
/// when fewer than 3 fall inside.
pub fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    if !(lo > 0.0 && hi >= lo && hi.is_finite()) {
        return Vec::new();
    }
    let inside = |mults: &[f64]| -> Vec<f64> {
        let (k0, k1) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
        (k0..=k1)
            .flat_map(|k| mults.iter().map(move |m| round_tick(m * 10f64.powi(k))))
            .filter(|v| *v >= lo * (1.0 - 1e-9) && *v <= hi * (1.0 + 1e-9))
            .collect()
    };
    let decades = inside(&[1.0]);
    if decades.len() >= 3 {
        return decades;
    }
    let steps = inside(&[1.0, 2.0, 5.0]);
    if steps.len() >= 3 {
        return steps;
    }
    inside(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0])
}

/// Round tick values in [lo, hi] for a linear axis: multiples of a 1-2-5 step, about 5 to 10.
pub fn linear_ticks(lo: f64, hi: f64) -> Vec<f64> {
    if !(hi > lo && lo.is_finite() && hi.is_finite()) {
        return vec![lo];
    }
    let raw = (hi - lo) / 8.0;
    let p = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * p)
        .find(|st| *st >= raw)
        .unwrap_or(10.0 * p);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last)
        .map(|i| round_tick(i as f64 * step))
        .collect()
}

/// `v` without binary noise (0.30000000000000004 → 0.3), to 12 significant digits.
fn round_tick(v: f64) -> f64 {
    format!("{v:.12e}").parse().unwrap_or(v)
}

/// A tick's label: the shortest decimal of a round value (`0.2`, `5`, `20`, `1000`).
pub fn tick_label(v: f64) -> String {
    format!("{}", round_tick(v))
}

/// plotters' errors carry no message of ours; they are reported as they print.
fn plot_error<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("{e:?}")
}

/// What [`line_plot`] draws; `text` says whether a font is there for the labels.
struct LinePlot<'a> {
    title: &'a str,
    x_label: &'a str,
    y_label: &'a str,
    series: &'a [(String, Vec<(f64, f64)>)],
    /// Per series (same index), the spread over seeds drawn as a shaded band; empty: none.
    bands: &'a [Band],
    log_x: bool,
    text: bool,
}

/// A band around a series: (x, lowest y, highest y) per point, e.g. the range over seeds.
pub type Band = Vec<(f64, f64, f64)>;

impl LinePlot<'_> {
    /// The x and y ranges of the finite points (x as log10 on a log axis), padded; `None`
    /// when there is no finite point.
    fn axis_ranges(&self) -> Option<(std::ops::Range<f64>, std::ops::Range<f64>)> {
        let band_points = self
            .bands
            .iter()
            .flatten()
            .flat_map(|b| [(b.0, b.1), (b.0, b.2)]);
        let all: Vec<(f64, f64)> = self
            .series
            .iter()
            .flat_map(|s| s.1.iter().copied())
            .chain(band_points)
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .collect();
        if all.is_empty() {
            return None;
        }
        let (mut x0, mut x1) = all
            .iter()
            .fold((f64::MAX, f64::MIN), |a, p| (a.0.min(p.0), a.1.max(p.0)));
        let (y0, y1) = all
            .iter()
            .fold((f64::MAX, f64::MIN), |a, p| (a.0.min(p.1), a.1.max(p.1)));
        if self.log_x {
            x0 = x0.max(1e-3).log10();
            x1 = x1.max(1e-3).log10();
        }
        let pad = |a: f64, b: f64| if b - a < 1e-9 { 0.5 } else { 0.05 * (b - a) };
        let (px, py) = (pad(x0, x1), pad(y0, y1));
        Some((x0 - px..x1 + px, y0 - py..y1 + py))
    }

    /// Draws the plot into the PNG `tmp` (`path` names it in messages).
    fn draw(
        &self,
        tmp: &Path,
        path: &Path,
        x: std::ops::Range<f64>,
        y: std::ops::Range<f64>,
    ) -> Result<()> {
        let root = BitMapBackend::new(tmp, (900, 560)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_error)?;
        let mut builder = ChartBuilder::on(&root);
        builder
            .margin(16)
            .x_label_area_size(if self.text { 44 } else { 8 })
            .y_label_area_size(if self.text { 56 } else { 8 });
        if self.text {
            builder.caption(self.title, ("sans-serif", 22));
        }
        // On a log axis x is log10 of the value; the ticks are round values either way.
        let ticks: Vec<f64> = if self.log_x {
            log_ticks(10f64.powf(x.start), 10f64.powf(x.end))
                .into_iter()
                .map(f64::log10)
                .collect()
        } else {
            linear_ticks(x.start, x.end)
        };
        let mut chart = builder
            .build_cartesian_2d(
                Ticked {
                    inner: x.into(),
                    ticks,
                },
                y,
            )
            .map_err(plot_error)?;
        self.draw_mesh(&mut chart)?;
        self.draw_series(&mut chart)?;
        if self.text {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 14))
                .position(SeriesLabelPosition::LowerRight)
                .draw()
                .map_err(plot_error)?;
        }
        root.present()
            .map_err(|e| anyhow::anyhow!("{}: {e:?}", path.display()))
    }

    /// The grid and the axis labels (without a font: no grid lines and no labels).
    fn draw_mesh(&self, chart: &mut Chart) -> Result<()> {
        let log_x = self.log_x;
        let xfmt = move |v: &f64| {
            if log_x {
                tick_label(10f64.powf(*v))
            } else {
                tick_label(*v)
            }
        };
        let mut mesh = chart.configure_mesh();
        mesh.x_label_formatter(&xfmt)
            .y_label_formatter(&|v| format!("{v:.1}"));
        if self.text {
            mesh.x_desc(self.x_label)
                .y_desc(self.y_label)
                .label_style(("sans-serif", 14));
        } else {
            mesh.disable_x_mesh()
                .disable_y_mesh()
                .x_labels(0)
                .y_labels(0);
        }
        mesh.draw().map_err(plot_error)
    }

    /// One line with point markers per series, each with its legend entry.
    fn draw_series(&self, chart: &mut Chart) -> Result<()> {
        let log_x = self.log_x;
        let x_of = |x: f64| if log_x { x.max(1e-3).log10() } else { x };
        // Bands first, under every line.
        for (k, band) in self.bands.iter().enumerate() {
            if band.len() < 2 {
                continue;
            }
            let c = COLOURS[k % COLOURS.len()];
            let mut poly: Vec<(f64, f64)> = band.iter().map(|b| (x_of(b.0), b.2)).collect();
            poly.extend(band.iter().rev().map(|b| (x_of(b.0), b.1)));
            chart
                .draw_series(std::iter::once(Polygon::new(poly, c.mix(0.18).filled())))
                .map_err(plot_error)?;
        }
        for (k, (label, pts)) in self.series.iter().enumerate() {
            let c = COLOURS[k % COLOURS.len()];
            let pts: Vec<(f64, f64)> = pts
                .iter()
                .map(|p| (if log_x { p.0.max(1e-3).log10() } else { p.0 }, p.1))
                .collect();
            let s = chart
                .draw_series(LineSeries::new(pts.clone(), c.stroke_width(2)))
                .map_err(plot_error)?;
            if self.text {
                s.label(label.clone()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(3))
                });
            }
            chart
                .draw_series(pts.iter().map(|p| Circle::new(*p, 3, c.filled())))
                .map_err(plot_error)?;
        }
        Ok(())
    }
}

/// Everything `make tradeoff` writes, for the summary.
pub struct TradeoffOutputs {
    pub files: Vec<PathBuf>,
    pub markdown: String,
}

/// Runs the whole trade-off study for `methods` whose runs live in
/// `<scene_dir>/<method>/<run>/`, re-rendering `split_dir` at each of `samples`. With
/// several `runs` (one per seed) the tables, CSVs and lines are the means over seeds
/// (training curves point by point, at the same validation iterations) and the plots
/// draw the range over seeds as a band around each line.
pub fn run(
    scene_dir: &Path,
    runs: &[String],
    methods: &[String],
    split_dir: &Path,
    samples: &[usize],
    out_dir: &Path,
) -> Result<TradeoffOutputs> {
    for &k in samples {
        check::count(Origin::Flag, "samples", k, 2, check::MAX_SAMPLES)?;
    }
    if runs.is_empty() {
        anyhow::bail!("--run: expected one or more run names");
    }
    // [method][seed]: a curve, and a render point per sample count.
    let mut seed_curves = Vec::new();
    let mut seed_renders = Vec::new();
    for m in methods {
        let (mut cs, mut rs) = (Vec::new(), Vec::new());
        for run in runs {
            let dir = RunDir::of(scene_dir, m, run);
            cs.push(read_training_curve(&dir.train_log(), m)?);
            let mut points = Vec::new();
            for &k in samples {
                eprintln!("tradeoff: {m} ({run}), {k} + {k} samples …");
                points.push(render_point(&dir.checkpoint(), split_dir, k, k)?);
            }
            rs.push(points);
        }
        seed_curves.push(cs);
        seed_renders.push(rs);
    }
    let curves: Vec<Vec<TrainPoint>> = seed_curves.iter().map(|c| mean_curve(c)).collect();
    let renders: Vec<RenderPoint> = seed_renders
        .iter()
        .flat_map(|per_seed| (0..samples.len()).map(|i| mean_render(per_seed, i)))
        .collect();
    let levels = curves
        .iter()
        .flatten()
        .map(|p| p.psnr.len())
        .max()
        .unwrap_or(0);
    let mut files = Vec::new();
    for (name, csv) in [
        ("tradeoff_training.csv", training_csv(&curves, levels)),
        ("tradeoff_render.csv", render_csv(&renders, levels)),
    ] {
        let f = out_dir.join(name);
        crate::io::write_bytes_atomic(&f, csv.as_bytes())?;
        files.push(f);
    }
    // Plots: validation PSNR vs training seconds, one panel per scale plus the mean.
    for j in 0..=levels {
        files.push(plot_training(out_dir, &curves, &seed_curves, levels, j)?);
    }
    files.push(plot_render(out_dir, methods, &renders, &seed_renders)?);
    let md = markdown(&curves, &renders, levels);
    let f = out_dir.join("tradeoff.md");
    crate::io::write_bytes_atomic(&f, md.as_bytes())?;
    files.push(f);
    Ok(TradeoffOutputs {
        files,
        markdown: md,
    })
}

/// The point-by-point mean of several seeds' curves (as long as the shortest): seconds
/// and PSNR per level averaged at each validation iteration.
pub fn mean_curve(seeds: &[Vec<TrainPoint>]) -> Vec<TrainPoint> {
    let n = seeds.iter().map(Vec::len).min().unwrap_or(0);
    (0..n)
        .map(|i| {
            let at: Vec<&TrainPoint> = seeds.iter().map(|c| &c[i]).collect();
            let levels = at.iter().map(|p| p.psnr.len()).min().unwrap_or(0);
            TrainPoint {
                method: at[0].method.clone(),
                iteration: at[0].iteration,
                seconds: mean(&at.iter().map(|p| p.seconds).collect::<Vec<_>>()),
                psnr: (0..levels)
                    .map(|j| mean(&at.iter().map(|p| p.psnr[j]).collect::<Vec<_>>()))
                    .collect(),
            }
        })
        .collect()
}

/// The mean over seeds of the `i`-th render point of each.
fn mean_render(seeds: &[Vec<RenderPoint>], i: usize) -> RenderPoint {
    let at: Vec<&RenderPoint> = seeds.iter().map(|r| &r[i]).collect();
    let levels = at.iter().map(|p| p.psnr.len()).min().unwrap_or(0);
    RenderPoint {
        method: at[0].method.clone(),
        n_coarse: at[0].n_coarse,
        n_fine: at[0].n_fine,
        seconds: mean(&at.iter().map(|p| p.seconds).collect::<Vec<_>>()),
        psnr: (0..levels)
            .map(|j| mean(&at.iter().map(|p| p.psnr[j]).collect::<Vec<_>>()))
            .collect(),
    }
}

/// (x, min, max) of `values` per point: the range over seeds; empty for a single seed.
fn band(xs: &[f64], values: &[Vec<f64>]) -> Band {
    if values.len() < 2 {
        return Vec::new();
    }
    xs.iter()
        .enumerate()
        .map(|(i, &x)| {
            let v = values.iter().map(|s| s[i]);
            let lo = v.clone().fold(f64::INFINITY, f64::min);
            (x, lo, v.fold(f64::NEG_INFINITY, f64::max))
        })
        .collect()
}

/// The label of scale `j` (Full, 1/2, ...).
fn level_name(j: usize) -> String {
    crate::stages::score::level_label(1 << j)
}

/// `tradeoff_training.csv`: every validation point of every run, `levels` PSNR columns.
fn training_csv(curves: &[Vec<TrainPoint>], levels: usize) -> String {
    let mut csv = String::from("method,iteration,train_seconds");
    (0..levels).for_each(|j| csv.push_str(&format!(",val_psnr_d{j}")));
    csv.push_str(",val_psnr_mean\n");
    for p in curves.iter().flatten() {
        csv.push_str(&format!("{},{},{:.3}", p.method, p.iteration, p.seconds));
        p.psnr
            .iter()
            .for_each(|v| csv.push_str(&format!(",{v:.4}")));
        csv.push_str(&format!(",{:.4}\n", mean(&p.psnr)));
    }
    csv
}

/// `tradeoff_render.csv`: every re-render, `levels` PSNR columns.
fn render_csv(renders: &[RenderPoint], levels: usize) -> String {
    let mut csv = String::from("method,n_coarse,n_fine,render_seconds");
    (0..levels).for_each(|j| csv.push_str(&format!(",psnr_d{j}")));
    csv.push_str(",psnr_mean\n");
    for r in renders {
        csv.push_str(&format!(
            "{},{},{},{:.3}",
            r.method, r.n_coarse, r.n_fine, r.seconds
        ));
        r.psnr
            .iter()
            .for_each(|v| csv.push_str(&format!(",{v:.4}")));
        csv.push_str(&format!(",{:.4}\n", mean(&r.psnr)));
    }
    csv
}

/// Plots validation PSNR at scale `j` (the mean over scales when `j == levels`) against
/// training seconds, one line per trained method; returns the PNG's path.
fn plot_training(
    out_dir: &Path,
    curves: &[Vec<TrainPoint>],
    seed_curves: &[Vec<Vec<TrainPoint>>],
    levels: usize,
    j: usize,
) -> Result<PathBuf> {
    let value = |p: &TrainPoint| {
        if j == levels {
            mean(&p.psnr)
        } else {
            p.psnr[j]
        }
    };
    let bands: Vec<Band> = curves
        .iter()
        .zip(seed_curves)
        .filter(|(c, _)| !c.is_empty())
        .map(|(c, seeds)| {
            let xs: Vec<f64> = c.iter().map(|p| p.seconds).collect();
            let v: Vec<Vec<f64>> = seeds
                .iter()
                .map(|s| s[..c.len()].iter().map(value).collect())
                .collect();
            band(&xs, &v)
        })
        .collect();
    let series: Vec<(String, Vec<(f64, f64)>)> = curves
        .iter()
        .filter(|c| !c.is_empty())
        .map(|c| {
            let pts = c
                .iter()
                .map(|p| {
                    (
                        p.seconds,
                        if j == levels {
                            mean(&p.psnr)
                        } else {
                            p.psnr[j]
                        },
                    )
                })
                .collect();
            (c[0].method.clone(), pts)
        })
        .collect();
    let (name, what) = if j == levels {
        ("mean".to_string(), "mean over scales".to_string())
    } else {
        (format!("d{j}"), level_name(j))
    };
    let f = out_dir.join(format!("tradeoff_training_{name}.png"));
    line_plot(
        &f,
        &format!("Validation PSNR ({what}) vs training time"),
        "training wall-clock seconds",
        "PSNR (dB)",
        &series,
        &bands,
        false,
    )?;
    Ok(f)
}

/// Plots render PSNR (mean over scales) against render seconds, one line per method;
/// returns the PNG's path.
fn plot_render(
    out_dir: &Path,
    methods: &[String],
    renders: &[RenderPoint],
    seed_renders: &[Vec<Vec<RenderPoint>>],
) -> Result<PathBuf> {
    let bands: Vec<Band> = methods
        .iter()
        .zip(seed_renders)
        .map(|(m, seeds)| {
            let xs: Vec<f64> = renders
                .iter()
                .filter(|r| &r.method == m)
                .map(|r| r.seconds)
                .collect();
            let v: Vec<Vec<f64>> = seeds
                .iter()
                .map(|s| s.iter().map(|r| mean(&r.psnr)).collect())
                .collect();
            band(&xs, &v)
        })
        .collect();
    let series: Vec<(String, Vec<(f64, f64)>)> = methods
        .iter()
        .map(|m| {
            (
                m.clone(),
                renders
                    .iter()
                    .filter(|r| &r.method == m)
                    .map(|r| (r.seconds, mean(&r.psnr)))
                    .collect(),
            )
        })
        .collect();
    let f = out_dir.join("tradeoff_render.png");
    line_plot(
        &f,
        "Render PSNR (mean over scales) vs render time",
        "render seconds (split, log scale)",
        "PSNR (dB)",
        &series,
        &bands,
        true,
    )?;
    Ok(f)
}

/// `tradeoff.md`: the training and rendering tables with their Pareto fronts.
fn markdown(curves: &[Vec<TrainPoint>], renders: &[RenderPoint], levels: usize) -> String {
    let mut md = String::from("# Accuracy vs time\n\n");
    md.push_str(&training_table(curves, levels));
    md.push_str(&render_table(renders, levels));
    md.push_str("\n![training](tradeoff_training_mean.png)\n\n![render](tradeoff_render.png)\n");
    md
}

/// A table's header: the leading columns `first` (aligned by `align`), one column per
/// scale, the mean and the Pareto mark.
fn table_header(first: &str, align: &str, levels: usize) -> String {
    let mut md = String::from(first);
    (0..levels).for_each(|j| md.push_str(&format!("{} | ", level_name(j))));
    md.push_str("mean | Pareto |\n");
    md.push_str(align);
    (0..=levels).for_each(|_| md.push_str("---:|"));
    md.push_str("---|\n");
    md
}

/// The end of a table row: PSNR per scale, the mean, and "front" on the Pareto front.
fn psnr_cells(psnr: &[f64], on_front: bool) -> String {
    let mut md = String::new();
    psnr.iter().for_each(|v| md.push_str(&format!("{v:.2} | ")));
    md.push_str(&format!(
        "{:.2} | {} |\n",
        mean(psnr),
        if on_front { "front" } else { "" }
    ));
    md
}

/// Final validation PSNR of each run against its training seconds.
fn training_table(curves: &[Vec<TrainPoint>], levels: usize) -> String {
    let mut md = String::from("## Training: final validation PSNR vs training seconds\n\n");
    md.push_str(&table_header("| method | train s | ", "|---|---:|", levels));
    let finals: Vec<&TrainPoint> = curves.iter().filter_map(|c| c.last()).collect();
    let front = pareto_front(
        &finals
            .iter()
            .map(|p| (p.seconds, mean(&p.psnr)))
            .collect::<Vec<_>>(),
    );
    for (i, p) in finals.iter().enumerate() {
        md.push_str(&format!("| {} | {:.1} | ", p.method, p.seconds));
        md.push_str(&psnr_cells(&p.psnr, front.contains(&i)));
    }
    md
}

/// Render PSNR of each re-render against its samples and seconds, and the front by name.
fn render_table(renders: &[RenderPoint], levels: usize) -> String {
    let mut md = String::from("\n## Rendering: PSNR vs samples per ray and render seconds\n\n");
    md.push_str(&table_header(
        "| method | samples (coarse + fine) | render s | ",
        "|---|---|---:|",
        levels,
    ));
    let front = pareto_front(
        &renders
            .iter()
            .map(|r| (r.seconds, mean(&r.psnr)))
            .collect::<Vec<_>>(),
    );
    for (i, r) in renders.iter().enumerate() {
        md.push_str(&format!(
            "| {} | {} + {} | {:.2} | ",
            r.method, r.n_coarse, r.n_fine, r.seconds
        ));
        md.push_str(&psnr_cells(&r.psnr, front.contains(&i)));
    }
    let names: Vec<String> = front
        .iter()
        .map(|&i| {
            format!(
                "{} at {}+{} ({:.2} s, {:.2} dB)",
                renders[i].method,
                renders[i].n_coarse,
                renders[i].n_fine,
                renders[i].seconds,
                mean(&renders[i].psnr)
            )
        })
        .collect();
    md.push_str(&format!(
        "\nRender Pareto front (no other point is both faster and better): {}.\n",
        names.join("; ")
    ));
    md
}
