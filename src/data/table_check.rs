//! Guard `table_values`: the values of a split's ray tables, checked where they are loaded.
//!
//! The manifest check ([`super::manifest::SplitManifest::load`]) proves every array has the
//! shape and dtype it claims; this one proves what is *in* them is usable: a NaN colour
//! makes every batch that draws it a non-finite loss, a zero direction a NaN sample, a
//! level index past the pyramid an out-of-bounds read. Each check is one pass over the
//! rows loaded; the first bad row is reported with the file, the array, the row, its
//! value and what was expected, so a corrupt table is found in seconds, not after a
//! training run.

use anyhow::{bail, Result};
use rayon::prelude::*;
use std::path::Path;

use super::manifest::{ImageEntry, RayTable, SplitManifest};

/// How far a stored unit view direction may be from length 1 (prep writes them
/// normalised in f32: ~1e-7 off).
pub const VIEWDIR_NORM_TOLERANCE: f32 = 1e-3;

/// Rows checked per task: large enough that a task's cost dwarfs rayon's, small enough
/// that both cores share a block's rows.
const ROWS_PER_TASK: usize = 1 << 16;

/// The first row `i` of `0..n` (row `first_row + i` of the file) for which `ok` is false,
/// as an error naming `file`, `array`, the row, its value (`show`) and `expected`. Blocks
/// of rows are scanned on every core, without copying them; the first bad row is found
/// whatever the split of the work.
fn first_bad(
    file: &Path,
    array: &str,
    first_row: usize,
    n: usize,
    expected: &str,
    ok: impl Fn(usize) -> bool + Sync,
    show: impl Fn(usize) -> String,
) -> Result<()> {
    let block = |k: usize| k * ROWS_PER_TASK..((k + 1) * ROWS_PER_TASK).min(n);
    let bad_block = (0..n.div_ceil(ROWS_PER_TASK))
        .into_par_iter()
        .position_first(|k| !block(k).all(&ok));
    let Some(k) = bad_block else {
        return Ok(());
    };
    let i = block(k)
        .find(|&i| !ok(i))
        .expect("the block holds a bad row");
    bail!(
        "{}: array '{array}' row {}: {}, expected {expected} \
         (a corrupt table: rerun `prep` for this split)",
        file.display(),
        first_row + i,
        show(i)
    )
}

/// [`first_bad`] over the rows of one table.
fn check_rows<T: std::fmt::Debug + Sync>(
    file: &Path,
    array: &str,
    first_row: usize,
    rows: &[T],
    expected: &str,
    ok: impl Fn(&T) -> bool + Sync,
) -> Result<()> {
    let show = |i: usize| format!("{:?}", rows[i]);
    first_bad(
        file,
        array,
        first_row,
        rows.len(),
        expected,
        |i| ok(&rows[i]),
        show,
    )
}

fn finite3(v: &[f32; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn positive(x: f32) -> bool {
    x.is_finite() && x > 0.0
}

/// Checks rows `first_row..first_row + t.len()` of the tables of the split in `split_dir`
/// (described by `m`) value by value.
pub fn check_table(
    split_dir: &Path,
    m: &SplitManifest,
    t: &RayTable,
    first_row: usize,
) -> Result<()> {
    let file = |name: &str| split_dir.join(m.arrays.get(name).map_or(name, |a| a.file.as_str()));
    let rows = |name: &str| (file(name), name.to_string());
    let (f, n) = rows("origins");
    check_rows(&f, &n, first_row, &t.origins, "finite coordinates", finite3)?;
    let (f, n) = rows("directions");
    check_rows(
        &f,
        &n,
        first_row,
        &t.directions,
        "a finite, non-zero direction",
        |d| finite3(d) && d.iter().any(|x| *x != 0.0),
    )?;
    let (f, n) = rows("viewdirs");
    check_rows(
        &f,
        &n,
        first_row,
        &t.viewdirs,
        "a finite unit vector",
        |d| {
            let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            finite3(d) && (norm - 1.0).abs() <= VIEWDIR_NORM_TOLERANCE
        },
    )?;
    check_colours(&file("rgb"), "rgb", first_row, &t.rgb)?;
    let (f, n) = rows("focal");
    let expected = "a finite focal length > 0 (pixels)";
    check_rows(&f, &n, first_row, &t.focal, expected, |&x| positive(x))?;
    let (f, n) = rows("radius");
    check_rows(&f, &n, first_row, &t.radius, "a finite radius > 0", |&x| {
        positive(x)
    })?;
    let (f, n) = rows("lossmult");
    let expected = "a finite loss weight > 0";
    check_rows(&f, &n, first_row, &t.lossmult, expected, |&x| positive(x))?;
    let (near, far) = (&t.near, &t.far);
    first_bad(
        &file("near"),
        "near, far",
        first_row,
        near.len(),
        "finite 0 <= near < far",
        |i| near[i].is_finite() && far[i].is_finite() && near[i] >= 0.0 && near[i] < far[i],
        |i| format!("[{:?}, {:?}]", near[i], far[i]),
    )?;
    // s(t) = s0 + s1·t is linear in t: positive at both ends, positive on the whole ray.
    let fp = &t.footprint;
    first_bad(
        &file("footprint"),
        "footprint (s0, s1) at (near, far)",
        first_row,
        fp.len(),
        "finite s0, s1 with s0 + s1·t > 0 at t = near and t = far",
        |i| {
            let [s0, s1] = fp[i];
            s0.is_finite() && s1.is_finite() && s0 + s1 * near[i] > 0.0 && s0 + s1 * far[i] > 0.0
        },
        |i| format!("{:?} at [{:?}, {:?}]", fp[i], near[i], far[i]),
    )?;
    check_levels(&file("level"), m, &t.level, first_row)
}

/// Checks colours read outside a [`RayTable`] (`score` reads `rgb.npy` block by block):
/// rows `first_row..` of `file`'s array `array`, each channel finite in [0, 1].
pub fn check_colours(file: &Path, array: &str, first_row: usize, rows: &[[f32; 3]]) -> Result<()> {
    check_rows(
        file,
        array,
        first_row,
        rows,
        "finite colours in [0, 1]",
        |c| c.iter().all(|x| (0.0..=1.0).contains(x)),
    )
}

/// Checks a coverage table (`alpha.npy`): rows `first_row..` of `file`, each in [0, 1].
pub fn check_coverage(file: &Path, first_row: usize, rows: &[f32]) -> Result<()> {
    let expected = "a finite coverage in [0, 1]";
    check_rows(file, "alpha", first_row, rows, expected, |x| {
        (0.0..=1.0).contains(x)
    })
}

/// Every ray's pyramid level is its image block's (and so one of the manifest's levels).
fn check_levels(file: &Path, m: &SplitManifest, level: &[u8], first_row: usize) -> Result<()> {
    let end = first_row + level.len();
    let blocks = m
        .images
        .iter()
        .filter(|e| e.ray_offset < end && e.ray_offset + e.ray_count > first_row);
    for e in blocks {
        let (a, b) = (
            e.ray_offset.max(first_row),
            (e.ray_offset + e.ray_count).min(end),
        );
        let rows = &level[a - first_row..b - first_row];
        let expected = format!(
            "{} (the level of image {} '{}', of the manifest's {} levels)",
            e.level,
            e.image,
            e.name,
            m.levels.len()
        );
        let (ok, show) = (
            |i: usize| rows[i] as u32 == e.level,
            |i: usize| rows[i].to_string(),
        );
        first_bad(file, "level", a, rows.len(), &expected, ok, show)?;
    }
    Ok(())
}

/// The manifest's own numbers: every image block at one of its levels, with a positive
/// size and focal length and a finite pose; the scene bounds finite with near < far.
pub fn check_manifest(path: &Path, m: &SplitManifest) -> Result<()> {
    if !(m.near.is_finite() && m.far.is_finite() && m.near >= 0.0 && m.near < m.far) {
        bail!(
            "{}: near = {}, far = {}, expected finite 0 <= near < far",
            path.display(),
            m.near,
            m.far
        );
    }
    for (i, l) in m.levels.iter().enumerate() {
        if l.level as usize != i || !positive(l.lossmult) || l.factor != 1u32 << l.level.min(31) {
            bail!(
                "{}: levels[{i}] is {l:?}, expected level {i}, factor {} and a loss weight > 0",
                path.display(),
                1u64 << i.min(63)
            );
        }
    }
    let bad_entry = |e: &ImageEntry| {
        e.level as usize >= m.levels.len()
            || e.width == 0
            || e.height == 0
            || !positive(e.focal)
            || e.c2w.iter().flatten().any(|x| !x.is_finite())
    };
    if let Some(e) = m.images.iter().find(|e| bad_entry(e)) {
        bail!(
            "{}: image block '{}' level {} ({}×{}, focal {}), expected a level below {}, \
             a non-empty size, a finite focal length > 0 and a finite pose",
            path.display(),
            e.name,
            e.level,
            e.width,
            e.height,
            e.focal,
            m.levels.len()
        );
    }
    Ok(())
}
