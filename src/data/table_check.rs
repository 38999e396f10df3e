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
use std::path::Path;

use super::manifest::{ImageEntry, RayTable, SplitManifest};

/// How far a stored unit view direction may be from length 1 (prep writes them
/// normalised in f32: ~1e-7 off).
pub const VIEWDIR_NORM_TOLERANCE: f32 = 1e-3;

/// The first row of `rows` (row `first_row + i` of the file) for which `ok` is false, as
/// an error naming `file`, `array`, the row, its value and `expected`.
fn first_bad<T: std::fmt::Debug>(
    file: &Path,
    array: &str,
    first_row: usize,
    rows: &[T],
    expected: &str,
    ok: impl Fn(&T) -> bool,
) -> Result<()> {
    match rows.iter().position(|r| !ok(r)) {
        None => Ok(()),
        Some(i) => bail!(
            "{}: array '{array}' row {}: {:?}, expected {expected} \
             (a corrupt table: rerun `prep` for this split)",
            file.display(),
            first_row + i,
            rows[i]
        ),
    }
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
    let check3 = |name: &str, rows: &[[f32; 3]], expected: &str, ok: &dyn Fn(&[f32; 3]) -> bool| {
        first_bad(&file(name), name, first_row, rows, expected, ok)
    };
    let check1 = |name: &str, rows: &[f32], expected: &str, ok: &dyn Fn(&f32) -> bool| {
        first_bad(&file(name), name, first_row, rows, expected, ok)
    };
    check3("origins", &t.origins, "finite coordinates", &finite3)?;
    check3(
        "directions",
        &t.directions,
        "a finite, non-zero direction",
        &|d| finite3(d) && d.iter().any(|x| *x != 0.0),
    )?;
    check3("viewdirs", &t.viewdirs, "a finite unit vector", &|d| {
        finite3(d)
            && ((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() - 1.0).abs()
                <= VIEWDIR_NORM_TOLERANCE
    })?;
    check3("rgb", &t.rgb, "finite colours in [0, 1]", &|c| {
        c.iter().all(|x| (0.0..=1.0).contains(x))
    })?;
    check1(
        "focal",
        &t.focal,
        "a finite focal length > 0 (pixels)",
        &|f| positive(*f),
    )?;
    check1("radius", &t.radius, "a finite radius > 0", &|r| {
        positive(*r)
    })?;
    check1("lossmult", &t.lossmult, "a finite loss weight > 0", &|w| {
        positive(*w)
    })?;
    let bounds: Vec<[f32; 2]> = t.near.iter().zip(&t.far).map(|(&n, &f)| [n, f]).collect();
    first_bad(
        &file("near"),
        "near, far",
        first_row,
        &bounds,
        "finite 0 <= near < far",
        |&[n, f]| n.is_finite() && f.is_finite() && n >= 0.0 && n < f,
    )?;
    // s(t) = s0 + s1·t is linear in t: positive at both ends, positive on the whole ray.
    let footprint: Vec<[f32; 4]> = t
        .footprint
        .iter()
        .zip(&bounds)
        .map(|(&[s0, s1], &[n, f])| [s0, s1, n, f])
        .collect();
    first_bad(
        &file("footprint"),
        "footprint (s0, s1, near, far)",
        first_row,
        &footprint,
        "finite s0, s1 with s0 + s1·t > 0 at t = near and t = far",
        |&[s0, s1, n, f]| {
            s0.is_finite() && s1.is_finite() && s0 + s1 * n > 0.0 && s0 + s1 * f > 0.0
        },
    )?;
    check_levels(&file("level"), m, &t.level, first_row)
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
        first_bad(file, "level", a, rows, &expected, |&l| l as u32 == e.level)?;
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
