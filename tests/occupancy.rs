//! Tests of `msnerf::ray::occupancy` against independent references: ray spans against an
//! f64 walk in tiny steps (and an exact per-cell slab test where the walk's step is too
//! coarse), marching against dense sampling of a piecewise-constant density, the EMA and
//! threshold rules in closed form, a grid learned from an analytic sphere against a
//! closed-form cell–sphere test, early termination against an f64 cumulative product,
//! checkpoint bytes, and bad input. Fixed seeds throughout; no timing.

#![allow(clippy::needless_range_loop, clippy::type_complexity)]

use msnerf::ray::occupancy::{keep_until_transmittance, OccupancyConfig, OccupancyGrid};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

// ------------------------------------------------------------------ helpers

fn cfg(res: usize) -> OccupancyConfig {
    OccupancyConfig {
        resolution: res,
        ..OccupancyConfig::default()
    }
}

/// The f64 cell of p (faces: upper cell; `hi`: last cell), independent of the module's f32
/// mapping.
fn cell_f64(g: &OccupancyGrid, p: [f64; 3]) -> Option<usize> {
    let res = g.config().resolution;
    let (lo, hi) = (g.lo(), g.hi());
    let mut c = [0usize; 3];
    for k in 0..3 {
        let (l, h) = (lo[k] as f64, hi[k] as f64);
        if !(p[k] >= l && p[k] <= h) {
            return None;
        }
        c[k] = (((p[k] - l) / (h - l) * res as f64).floor() as usize).min(res - 1);
    }
    Some(c[0] + res * (c[1] + res * c[2]))
}

/// Cell coordinates of an id (x fastest).
fn coords(res: usize, id: usize) -> [usize; 3] {
    [id % res, id / res % res, id / (res * res)]
}

/// The f64 box [a, b] of a cell.
fn cell_box(g: &OccupancyGrid, id: usize) -> ([f64; 3], [f64; 3]) {
    let res = g.config().resolution;
    let c = coords(res, id);
    let (lo, hi) = (g.lo(), g.hi());
    let mut a = [0.0; 3];
    let mut b = [0.0; 3];
    for k in 0..3 {
        let s = (hi[k] as f64 - lo[k] as f64) / res as f64;
        a[k] = lo[k] as f64 + c[k] as f64 * s;
        b[k] = lo[k] as f64 + (c[k] + 1) as f64 * s;
    }
    (a, b)
}

/// A grid whose cells hold `values` exactly: one warm-up update measuring every cell.
fn grid_from_values(res: usize, lo: [f32; 3], hi: [f32; 3], values: &[f32]) -> OccupancyGrid {
    let mut g = OccupancyGrid::new(cfg(res), lo, hi).unwrap();
    let all: Vec<u32> = (0..g.num_cells() as u32).collect();
    g.apply_update(&all, values);
    g
}

/// A grid with exactly the cells `occ` occupied (value 1, others 0).
fn grid_with(res: usize, lo: [f32; 3], hi: [f32; 3], occ: &[usize]) -> OccupancyGrid {
    let mut v = vec![0.0; res * res * res];
    for &c in occ {
        v[c] = 1.0;
    }
    let g = grid_from_values(res, lo, hi, &v);
    for i in 0..g.num_cells() {
        assert_eq!(g.is_cell_occupied(i), occ.contains(&i), "cell {i}");
    }
    g
}

fn random_box(rng: &mut Pcg64) -> ([f32; 3], [f32; 3]) {
    let lo: [f32; 3] = [0, 1, 2].map(|_| rng.gen_range(-2.0..1.0));
    let hi: [f32; 3] = [0, 1, 2].map(|k| lo[k] + rng.gen_range(0.5..3.0));
    (lo, hi)
}

/// A random ray around the box: general, axis-parallel (components exactly 0) or along
/// two axes; origins inside and outside; near/far around the box. With a `target`, the
/// ray passes through it (if near/far allow).
fn random_ray(
    rng: &mut Pcg64,
    lo: [f32; 3],
    hi: [f32; 3],
    target: Option<[f32; 3]>,
) -> ([f32; 3], [f32; 3], f32, f32) {
    let ext: f32 = (0..3).map(|k| hi[k] - lo[k]).fold(0.0, f32::max);
    let mut o: [f32; 3] = [0, 1, 2].map(|k| rng.gen_range(lo[k] - ext..hi[k] + ext));
    let mut d: [f32; 3] = [0, 1, 2].map(|_| rng.gen_range(-1.0f32..1.0));
    if let Some(p) = target {
        d = [0, 1, 2].map(|k| (p[k] - o[k]) / ext);
    }
    match rng.gen_range(0..8) {
        0 | 1 => {
            let keep = rng.gen_range(0..3);
            for k in 0..3 {
                if k != keep {
                    d[k] = 0.0;
                    if let Some(p) = target {
                        o[k] = p[k];
                    }
                }
            }
            if d[keep] == 0.0 {
                d[keep] = 1.0;
            }
        }
        2 => {
            let k = rng.gen_range(0..3);
            d[k] = 0.0;
            if let Some(p) = target {
                o[k] = p[k];
            }
        }
        _ => {}
    }
    let near = rng.gen_range(-1.0..1.0) * ext;
    let far = near + rng.gen_range(0.1..4.0) * ext;
    (o, d, near, far)
}

/// A uniform point in cell `id`.
fn point_in_cell(rng: &mut Pcg64, g: &OccupancyGrid, id: usize) -> [f32; 3] {
    let (a, b) = cell_box(g, id);
    [0, 1, 2].map(|k| rng.gen_range(a[k]..b[k]) as f32)
}

/// The f64 span by walking the ray in `n` steps, testing each step's midpoint.
fn span_by_walk(
    g: &OccupancyGrid,
    o: [f32; 3],
    d: [f32; 3],
    near: f32,
    far: f32,
    n: usize,
) -> (Option<(f64, f64)>, f64) {
    let (a, b) = (near as f64, far as f64);
    let h = (b - a) / n as f64;
    let mut span: Option<(f64, f64)> = None;
    for i in 0..n {
        let t = a + (i as f64 + 0.5) * h;
        let p = [0, 1, 2].map(|k| o[k] as f64 + t * d[k] as f64);
        if cell_f64(g, p).is_some_and(|c| g.is_cell_occupied(c)) {
            span = Some(span.map_or((t, t), |(s, _)| (s, t)));
        }
    }
    (span, h)
}

/// The exact f64 span: the ray against every occupied cell's box (slab test), keeping
/// intersections of positive length.
fn span_by_slabs(
    g: &OccupancyGrid,
    o: [f32; 3],
    d: [f32; 3],
    near: f32,
    far: f32,
) -> Option<(f64, f64)> {
    let mut span: Option<(f64, f64)> = None;
    for id in 0..g.num_cells() {
        if !g.is_cell_occupied(id) {
            continue;
        }
        let (a, b) = cell_box(g, id);
        let (mut t0, mut t1) = (near as f64, far as f64);
        for k in 0..3 {
            let (ok, dk) = (o[k] as f64, d[k] as f64);
            if dk == 0.0 {
                if ok < a[k] || ok > b[k] {
                    t1 = f64::NEG_INFINITY;
                }
            } else {
                let (u, v) = ((a[k] - ok) / dk, (b[k] - ok) / dk);
                t0 = t0.max(u.min(v));
                t1 = t1.min(u.max(v));
            }
        }
        if t0 < t1 {
            span = Some(span.map_or((t0, t1), |(s, e)| (s.min(t0), e.max(t1))));
        }
    }
    span
}

// ------------------------------------------------------------------ spans

#[test]
fn span_matches_an_f64_walk_of_the_ray() {
    let mut rng = Pcg64::seed_from_u64(1);
    let (mut rays, mut hits, mut axis, mut slivers) = (0, 0, 0, 0);
    for trial in 0..12 {
        let res = [1, 3, 4, 8, 16][trial % 5];
        let (lo, hi) = random_box(&mut rng);
        let n = res * res * res;
        let occ: Vec<usize> = (0..rng.gen_range(1..=6.min(n)))
            .map(|_| rng.gen_range(0..n))
            .collect();
        let mut occ_sorted = occ.clone();
        occ_sorted.sort();
        occ_sorted.dedup();
        let g = grid_with(res, lo, hi, &occ_sorted);
        for i in 0..150 {
            // Half the rays aimed through an occupied cell.
            let target = (i % 2 == 0).then(|| {
                let c = occ_sorted[rng.gen_range(0..occ_sorted.len())];
                point_in_cell(&mut rng, &g, c)
            });
            let (o, d, near, far) = random_ray(&mut rng, lo, hi, target);
            rays += 1;
            axis += d.iter().filter(|&&x| x == 0.0).count().min(1);
            let got = g.occupied_span(o, d, near, far);
            let (walk, h) = span_by_walk(&g, o, d, near, far, 100_000);
            let exact = span_by_slabs(&g, o, d, near, far);
            let ctx = format!("res {res} o {o:?} d {d:?} near {near} far {far}");
            // The walk's midpoints lie at most h/2 inside the true span.
            let close = |x: f32, y: f64, tol: f64| (x as f64 - y).abs() <= tol;
            let tol_walk = h + 2e-6 * (1.0 + near.abs() as f64 + far.abs() as f64);
            match (got, walk) {
                (None, None) => {}
                (Some((a, b)), Some((wa, wb)))
                    if close(a, wa, tol_walk) && close(b, wb, tol_walk) && a <= b =>
                {
                    hits += 1;
                    assert!(a >= near && b <= far, "{ctx}: span {a}..{b} outside");
                }
                _ => {
                    // Only a sliver shorter than the walk's step may tell them apart; the
                    // exact slab test settles it.
                    slivers += 1;
                    let tol = 1e-5 * (1.0 + near.abs().max(far.abs()) as f64);
                    match (got, exact) {
                        (Some((a, b)), Some((ea, eb))) => assert!(
                            close(a, ea, tol) && close(b, eb, tol),
                            "{ctx}: DDA {got:?}, walk {walk:?}, exact {exact:?}"
                        ),
                        _ => panic!("{ctx}: DDA {got:?}, walk {walk:?}, exact {exact:?}"),
                    }
                }
            }
            // And against the exact test, always (f32 arithmetic, a small tolerance).
            let tol = 1e-4 * (1.0 + near.abs().max(far.abs()) as f64);
            match (got, exact) {
                (None, None) => {}
                (Some((a, b)), Some((ea, eb))) => assert!(
                    close(a, ea, tol) && close(b, eb, tol),
                    "{ctx}: DDA {got:?} vs exact {exact:?}"
                ),
                _ => panic!("{ctx}: DDA {got:?} vs exact {exact:?}"),
            }
        }
    }
    println!("{rays} rays, {hits} hits, {axis} with a zero component, {slivers} slivers");
    assert!(hits > rays / 4, "too few rays hit: {hits} of {rays}");
    assert!(axis > rays / 5, "too few axis-parallel rays: {axis}");
    assert!(slivers <= rays / 100, "{slivers} slivers");
}

#[test]
fn fresh_grid_is_all_occupied_and_spans_the_box() {
    let (lo, hi) = ([-1.0, 0.0, 2.0], [1.0, 0.5, 4.0]);
    let g = OccupancyGrid::new(OccupancyConfig::default(), lo, hi).unwrap();
    assert_eq!(g.num_cells(), 128 * 128 * 128);
    assert_eq!(g.occupied_fraction(), 1.0);
    assert!(g.values().iter().all(|v| *v == f32::INFINITY));
    assert_eq!(g.cell_size(), [2.0 / 128.0, 0.5 / 128.0, 2.0 / 128.0]);
    assert!(g.is_occupied_at([0.0, 0.25, 3.0]));
    assert!(g.is_occupied_at(lo) && g.is_occupied_at(hi));
    for p in [
        [1.01, 0.25, 3.0],
        [0.0, -0.01, 3.0],
        [0.0, 0.25, 4.5],
        [f32::NAN, 0.2, 3.0],
    ] {
        assert!(!g.is_occupied_at(p), "{p:?}");
    }
    // Along x through the middle: enters at x = −1 (t = 1), leaves at x = 1 (t = 3).
    let (a, b) = g
        .occupied_span([-2.0, 0.25, 3.0], [1.0, 0.0, 0.0], 0.0, 10.0)
        .unwrap();
    assert!((a - 1.0).abs() < 1e-5 && (b - 3.0).abs() < 1e-5, "{a} {b}");
    // Clipped by near/far inside the box.
    let (a, b) = g
        .occupied_span([-2.0, 0.25, 3.0], [1.0, 0.0, 0.0], 1.5, 2.5)
        .unwrap();
    assert_eq!((a, b), (1.5, 2.5));
}

#[test]
fn bad_rays_give_nothing_and_never_hang() {
    let g = grid_with(8, [0.0; 3], [1.0; 3], &[0, 100, 511]);
    let full = OccupancyGrid::new(cfg(8), [0.0; 3], [1.0; 3]).unwrap();
    let nan = f32::NAN;
    let inf = f32::INFINITY;
    let o = [0.5, 0.5, -1.0];
    let d = [0.0, 0.0, 1.0];
    let cases: Vec<([f32; 3], [f32; 3], f32, f32)> = vec![
        ([nan, 0.5, 0.5], d, 0.0, 5.0),
        (o, [0.0, nan, 1.0], 0.0, 5.0),
        (o, [inf, 0.0, 1.0], 0.0, 5.0),
        (o, d, nan, 5.0),
        (o, d, 0.0, inf),
        (o, d, -inf, 5.0),
        (o, [0.0; 3], 0.0, 5.0),
        (o, d, 5.0, 0.0),                             // near > far
        (o, d, 2.0, 2.0),                             // empty interval
        (o, d, 0.0, 0.5),                             // stops before the box
        (o, [0.0, 0.0, -1.0], 0.0, 5.0),              // points away
        ([2.0, 0.5, 0.5], [0.0, 1.0, 0.0], 0.0, 5.0), // parallel, outside the x slab
        (o, [1e-44, 0.0, 0.0], 0.0, 5.0),             // never reaches the box
    ];
    for (o, d, near, far) in cases {
        for grid in [&g, &full] {
            assert_eq!(
                grid.occupied_span(o, d, near, far),
                None,
                "{o:?} {d:?} {near} {far}"
            );
            for dt in [0.01, 0.0, -1.0, nan, inf, 1e-30] {
                let m = grid.march(o, d, near, far, dt, Some(0.5));
                assert!(m.is_empty(), "{o:?} {d:?} {near} {far} dt {dt}");
            }
        }
    }
    // Legal but extreme: huge t range with a tiny step, jitter out of range, rays along
    // faces and edges of the grid. Only finiteness and order are checked.
    for (o, d) in [
        ([0.5, 0.5, -1.0], [0.0, 0.0, 1.0]),
        ([0.0, 0.0, -1.0], [0.0, 0.0, 1.0]),
        ([0.125, 0.25, -1.0], [0.0, 0.0, 1.0]),
        ([1.0, 1.0, -1.0], [0.0, 0.0, 1.0]),
        ([-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]),
        ([0.5, 0.5, 0.5], [1e30, -1e-30, 3.0]),
    ] {
        for grid in [&g, &full] {
            let _ = grid.occupied_span(o, d, -1e30, 1e30);
            for (near, far, dt, u) in [
                (-1e30, 1e30, 1e-30, Some(0.3)),
                (-1e3, 1e3, 1e-3, Some(nan)),
                (0.0, 3.0, 0.01, Some(7.0)),
                (0.0, 3.0, 0.01, Some(-1.0)),
                (0.0, 3.0, 1e9, None),
            ] {
                let m = grid.march(o, d, near, far, dt, u);
                for w in m.windows(2) {
                    assert!(w[0].1 <= w[1].0, "unsorted {w:?}");
                }
                for &(a, b) in &m {
                    assert!(a.is_finite() && b.is_finite() && a < b && a >= near && b <= far);
                }
            }
        }
    }
}

// ------------------------------------------------------------------ marching

#[test]
fn march_keeps_exactly_the_occupied_samples_and_matches_dense_sampling() {
    let mut rng = Pcg64::seed_from_u64(2);
    let res = 8;
    let n = res * res * res;
    let (mut rays, mut hit, mut total_kept, mut total_candidates) = (0, 0, 0usize, 0usize);
    for _ in 0..6 {
        let (lo, hi) = random_box(&mut rng);
        // σ: constant per cell, zero outside a dozen cells.
        let mut sigma = vec![0.0f32; n];
        for _ in 0..12 {
            sigma[rng.gen_range(0..n)] = rng.gen_range(1.0..20.0);
        }
        let g = grid_from_values(res, lo, hi, &sigma);
        for i in 0..n {
            assert_eq!(g.is_cell_occupied(i), sigma[i] > 0.0);
        }
        let sigma_max = sigma.iter().cloned().fold(0.0, f32::max) as f64;
        let sigma_at = |p: [f64; 3]| cell_f64(&g, p).map_or(0.0, |c| sigma[c] as f64);
        let cell_len: f32 = g.cell_size().iter().cloned().fold(f32::INFINITY, f32::min);
        let occupied: Vec<usize> = (0..n).filter(|&i| sigma[i] > 0.0).collect();
        for i in 0..200 {
            let target = (i % 2 == 0).then(|| {
                let c = occupied[rng.gen_range(0..occupied.len())];
                point_in_cell(&mut rng, &g, c)
            });
            let (o, d, near, far) = random_ray(&mut rng, lo, hi, target);
            let speed = d.iter().map(|x| x * x).sum::<f32>().sqrt();
            let dt = rng.gen_range(0.02..0.3) * cell_len / speed;
            let u = if rng.gen_bool(0.5) {
                Some(rng.gen::<f32>())
            } else {
                None
            };
            rays += 1;
            let kept = g.march(o, d, near, far, dt, u);

            // Every candidate, tested one by one (the documented formula): the kept ones
            // are exactly those whose midpoint is in an occupied cell.
            let start = near + u.unwrap_or(0.0) * dt;
            let mut naive = Vec::new();
            for k in 0.. {
                let t0 = start + k as f32 * dt;
                let t1 = start + (k + 1) as f32 * dt;
                if t1 > far {
                    break;
                }
                let tm = 0.5 * (t0 + t1);
                if t0 < t1 && g.is_occupied_at([0, 1, 2].map(|i| o[i] + tm * d[i])) {
                    naive.push((t0, t1));
                }
                total_candidates += 1;
            }
            let ctx = format!("o {o:?} d {d:?} near {near} far {far} dt {dt} u {u:?}");
            assert_eq!(kept, naive, "{ctx}");
            total_kept += kept.len();
            hit += !kept.is_empty() as usize;

            // No kept midpoint in an empty cell (f64 cells; skip points on a face).
            for &(t0, t1) in &kept {
                let tm = 0.5 * (t0 as f64 + t1 as f64);
                let p = [0, 1, 2].map(|i| o[i] as f64 + tm * d[i] as f64);
                let on_face = (0..3).any(|k| {
                    let x = (p[k] - lo[k] as f64) / (hi[k] - lo[k]) as f64 * res as f64;
                    (x - x.round()).abs() < 1e-4
                });
                if !on_face {
                    assert!(
                        sigma_at(p) > 0.0,
                        "{ctx}: kept ({t0}, {t1}) in an empty cell"
                    );
                }
            }

            // Σσδ of the kept samples (σ at the midpoint) against dense f64 sampling of
            // [near, far]. Bound: each change of σ along the ray puts at most σ_max·dt in
            // the wrong sample, and the two ends leave at most dt each uncovered.
            let marched: f64 = kept
                .iter()
                .map(|&(t0, t1)| {
                    let tm = 0.5 * (t0 as f64 + t1 as f64);
                    sigma_at([0, 1, 2].map(|i| o[i] as f64 + tm * d[i] as f64)) * (t1 - t0) as f64
                })
                .sum();
            let m = 200_000;
            let h = (far as f64 - near as f64) / m as f64;
            let (mut dense, mut changes, mut prev) = (0.0, 0usize, 0.0);
            for i in 0..m {
                let t = near as f64 + (i as f64 + 0.5) * h;
                let s = sigma_at([0, 1, 2].map(|k| o[k] as f64 + t * d[k] as f64));
                dense += s * h;
                changes += (s != prev) as usize;
                prev = s;
            }
            changes += (prev != 0.0) as usize;
            let bound = sigma_max * (dt as f64 * (changes as f64 + 2.0) + h * changes as f64);
            let bound = bound * 1.001 + 1e-9;
            assert!(
                (marched - dense).abs() <= bound,
                "{ctx}: marched {marched}, dense {dense}, bound {bound}"
            );
            let (tm, td) = ((-marched).exp(), (-dense).exp());
            assert!(
                (tm - td).abs() <= bound,
                "{ctx}: transmittance {tm} vs {td}"
            );
        }
    }
    println!("{rays} rays, {hit} with samples, kept {total_kept} of {total_candidates}");
    assert!(hit > rays / 4, "{hit} of {rays} rays kept samples");
    assert!(total_kept * 5 < total_candidates, "little was skipped");
}

#[test]
fn march_on_a_full_grid_keeps_every_sample_in_the_box() {
    let g = OccupancyGrid::new(cfg(16), [0.0; 3], [1.0; 3]).unwrap();
    // Along z through the box: t in [1, 2] is inside.
    let m = g.march([0.3, 0.6, -1.0], [0.0, 0.0, 1.0], 0.0, 3.0, 0.1, None);
    assert_eq!(m.len(), 10, "{m:?}");
    assert!(
        (m[0].0 - 1.0).abs() < 1e-5 && (m[9].1 - 2.0).abs() < 1e-5,
        "{m:?}"
    );
    // Jitter moves every sample by u·dt.
    let j = g.march([0.3, 0.6, -1.0], [0.0, 0.0, 1.0], 0.0, 3.0, 0.1, Some(0.25));
    assert!(!j.is_empty() && (j[0].0 - 1.025).abs() < 1e-5, "{j:?}");
}

// ------------------------------------------------------------------ updates

#[test]
fn ema_follows_its_closed_form() {
    let c = OccupancyConfig {
        resolution: 4,
        warmup_steps: usize::MAX,
        ..OccupancyConfig::default()
    };
    let mut g = OccupancyGrid::new(c, [0.0; 3], [1.0; 3]).unwrap();
    // Per-cell constants, by the cell ids the update names.
    let first = |id: usize| 5.0 + id as f64 * 0.25;
    let later = |id: usize| {
        if id.is_multiple_of(3) {
            0.0
        } else {
            0.5 + 0.01 * id as f64
        }
    };
    let step_with = |g: &mut OccupancyGrid, step: usize, f: &dyn Fn(usize) -> f64| {
        let (cells, _) = g.update_points(step, 7);
        assert_eq!(cells.len(), 64);
        let s: Vec<f32> = cells.iter().map(|&c| f(c as usize) as f32).collect();
        g.apply_update(&cells, &s);
    };
    step_with(&mut g, 0, &first);
    for id in 0..64 {
        assert_eq!(
            g.values()[id],
            first(id) as f32,
            "first measurement replaces +inf"
        );
    }
    for k in 1..=120 {
        step_with(&mut g, k * 16, &later);
        for id in 0..64 {
            let want = (first(id) * 0.95f64.powi(k as i32)).max(later(id));
            let got = g.values()[id] as f64;
            assert!(
                (got - want).abs() <= 1e-5 * want,
                "k {k} cell {id}: {got} vs {want}"
            );
        }
    }
    // `update` is update_points + the closure + apply_update.
    let density = |p: &[f32; 3]| p[0] * 3.0 + p[1] * p[2];
    let mut h = g.clone();
    g.update(5, 9, |pts| pts.iter().map(density).collect());
    let (cells, pts) = h.update_points(5, 9);
    let s: Vec<f32> = pts.iter().map(density).collect();
    h.apply_update(&cells, &s);
    assert_eq!(g, h);
    // Non-finite and negative densities count as 0: the value only decays.
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -3.0] {
        let before = g.values().to_vec();
        g.update(0, 7, |pts| vec![bad; pts.len()]);
        for id in 0..64 {
            let want = before[id] as f64 * 0.95;
            assert!((g.values()[id] as f64 - want).abs() <= 1e-6 * want.max(1e-30));
        }
    }
    assert!(g.values().iter().all(|v| v.is_finite()));
}

/// The f64 occupancy rule: value > min(mean, cap).
fn expected_bits(values: &[f32], cap: f32) -> (f64, Vec<bool>) {
    let mean = values.iter().map(|&v| v as f64).sum::<f64>() / values.len() as f64;
    let thre = mean.min(cap as f64);
    (thre, values.iter().map(|&v| v as f64 > thre).collect())
}

#[test]
fn threshold_is_the_mean_capped_at_the_config_value() {
    let n = 512;
    let cases: Vec<(&str, Vec<f32>)> = vec![
        // Mean below 0.01: the mean decides.
        (
            "sparse",
            (0..n)
                .map(|i| if i % 3 == 0 { 0.004 } else { 0.0 })
                .collect(),
        ),
        // Mean (~25) far above 0.01: the cap decides, so 0.011 is occupied below the mean.
        (
            "dense",
            (0..n).map(|i| [100.0, 0.009, 0.011, 0.0][i % 4]).collect(),
        ),
        // All equal: value = threshold is not occupied (strict >).
        ("flat", vec![0.005; n]),
        ("zero", vec![0.0; n]),
    ];
    for (name, v) in cases {
        let g = grid_from_values(8, [0.0; 3], [1.0; 3], &v);
        let (thre, bits) = expected_bits(&v, 0.01);
        assert!((g.threshold() as f64 - thre).abs() <= 1e-6 * thre, "{name}");
        for i in 0..n {
            assert_eq!(
                g.is_cell_occupied(i),
                bits[i],
                "{name}: cell {i} value {}",
                v[i]
            );
        }
        let frac = bits.iter().filter(|&&b| b).count() as f32 / n as f32;
        assert_eq!(g.occupied_fraction(), frac, "{name}");
    }
    let g = grid_from_values(8, [0.0; 3], [1.0; 3], &[0.005; 512]);
    assert_eq!(g.occupied_fraction(), 0.0);
}

#[test]
fn step_threshold_is_nerfaccs_sigma_times_step_rule() {
    // σ > min(mean σ, occ_thre / step) must equal σ·step > min(mean σ·step, occ_thre).
    let mut rng = Pcg64::seed_from_u64(3);
    for &step in &[0.01f32, 0.002, 0.5] {
        let sigma: Vec<f32> = (0..512)
            .map(|_| {
                if rng.gen_bool(0.7) {
                    0.0
                } else {
                    10f32.powf(rng.gen_range(-3.0..3.0))
                }
            })
            .collect();
        let scaled: Vec<f32> = sigma.iter().map(|s| s * step).collect();
        let c = cfg(8).with_step_threshold(0.01, step);
        assert_eq!(c.threshold, 0.01 / step);
        let mut a = OccupancyGrid::new(c, [0.0; 3], [1.0; 3]).unwrap();
        let mut b = OccupancyGrid::new(cfg(8), [0.0; 3], [1.0; 3]).unwrap();
        let all: Vec<u32> = (0..512).collect();
        a.apply_update(&all, &sigma);
        b.apply_update(&all, &scaled);
        let (thre, bits) = expected_bits(&scaled, 0.01);
        let mut compared = 0;
        for i in 0..512 {
            // Skip values within rounding of the threshold.
            if ((scaled[i] as f64) - thre).abs() <= 1e-5 * thre {
                continue;
            }
            compared += 1;
            assert_eq!(
                a.is_cell_occupied(i),
                bits[i],
                "σ form, step {step} cell {i}"
            );
            assert_eq!(
                b.is_cell_occupied(i),
                bits[i],
                "σ·step form, step {step} cell {i}"
            );
        }
        assert!(compared > 500);
        assert!(bits.iter().any(|&x| x) && !bits.iter().all(|&x| x));
    }
}

/// Checks that each point lies in (the closure of) its cell.
fn assert_points_in_cells(g: &OccupancyGrid, cells: &[u32], pts: &[[f32; 3]]) {
    assert_eq!(cells.len(), pts.len());
    for (&id, p) in cells.iter().zip(pts) {
        let (a, b) = cell_box(g, id as usize);
        for k in 0..3 {
            let tol = 1e-6 * (1.0 + a[k].abs() + b[k].abs());
            let x = p[k] as f64;
            assert!(x >= a[k] - tol && x <= b[k] + tol, "cell {id}: {p:?}");
        }
    }
}

#[test]
fn warm_up_measures_every_cell_and_later_a_quarter_plus_the_occupied() {
    let c = OccupancyConfig {
        resolution: 16,
        ..OccupancyConfig::default()
    };
    let n = 16 * 16 * 16;
    let lo = [-1.0, -2.0, 0.5];
    let hi = [1.0, 2.0, 1.5];
    let mut g = OccupancyGrid::new(c, lo, hi).unwrap();
    for step in [0, 16, 100, 240, 255] {
        let (cells, pts) = g.update_points(step, 11);
        assert_eq!(cells, (0..n as u32).collect::<Vec<_>>(), "step {step}");
        assert_points_in_cells(&g, &cells, &pts);
    }
    assert!(g.wants_update(0) && g.wants_update(256) && !g.wants_update(17));
    assert!((1..16).all(|s| !g.wants_update(s)));
    // Learn a ball, so that some cells are occupied and most are not.
    let ball = |p: &[f32; 3]| {
        if p[0] * p[0] + p[1] * p[1] / 4.0 < 0.3 {
            50.0
        } else {
            0.0
        }
    };
    for step in (0..256).step_by(16) {
        g.update(step, 11, |pts| pts.iter().map(ball).collect());
    }
    let occupied: Vec<u32> = (0..n as u32)
        .filter(|&i| g.is_cell_occupied(i as usize))
        .collect();
    let empty = n - occupied.len();
    assert!(
        !occupied.is_empty() && empty > n / 2,
        "{} occupied",
        occupied.len()
    );
    let m = n / 4;
    // Hypergeometric: m draws of n, `empty` of them empty.
    let p = empty as f64 / n as f64;
    let mean = m as f64 * p;
    let sd = (m as f64 * p * (1.0 - p) * (n - m) as f64 / (n - 1) as f64).sqrt();
    let mut counts = vec![0usize; n];
    let steps = 40;
    for s in 0..steps {
        let step = 256 + 16 * s;
        let (cells, pts) = g.update_points(step, 11);
        assert!(cells.windows(2).all(|w| w[0] < w[1]), "sorted and distinct");
        assert_points_in_cells(&g, &cells, &pts);
        for o in &occupied {
            assert!(cells.binary_search(o).is_ok(), "occupied cell {o} left out");
        }
        let extra = cells
            .iter()
            .filter(|&&c| !g.is_cell_occupied(c as usize))
            .count();
        assert!(cells.len() <= occupied.len() + m);
        assert!(
            (extra as f64 - mean).abs() <= 5.0 * sd,
            "step {step}: {extra} empty cells chosen, expected {mean} ± {sd}"
        );
        for &c in &cells {
            counts[c as usize] += 1;
        }
    }
    // Uniform: each empty cell is chosen about a quarter of the time, in both halves of
    // the grid (by z) alike.
    for half in 0..2 {
        let cells: Vec<usize> = (0..n)
            .filter(|&i| !g.is_cell_occupied(i) && (i / 256 >= 8) == (half == 1))
            .collect();
        let rate =
            cells.iter().map(|&i| counts[i]).sum::<usize>() as f64 / (cells.len() * steps) as f64;
        assert!((rate - 0.25).abs() < 0.01, "half {half}: rate {rate}");
    }
}

#[test]
fn updates_are_deterministic_per_seed_and_step() {
    let mut g = OccupancyGrid::new(cfg(8), [0.0; 3], [1.0; 3]).unwrap();
    g.update(0, 5, |pts| {
        pts.iter()
            .map(|p| if p[0] < 0.3 { 1.0 } else { 0.0 })
            .collect()
    });
    for step in [0, 1000] {
        let a = g.update_points(step, 5);
        let b = g.update_points(step, 5);
        assert_eq!(a.0, b.0);
        let bits = |v: &[[f32; 3]]| v.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a.1), bits(&b.1));
        let c = g.update_points(step + 16, 5);
        let d = g.update_points(step, 6);
        assert_ne!(bits(&a.1), bits(&c.1), "another step, other points");
        assert_ne!(bits(&a.1), bits(&d.1), "another seed, other points");
        if step >= 256 {
            assert_ne!(a.0, c.0, "another step, other cells");
            assert_ne!(a.0, d.0, "another seed, other cells");
        }
    }
}

#[test]
fn grid_learned_from_a_sphere_marks_the_cells_it_meets() {
    let lo = [-1.0, -1.0, -1.0];
    let hi = [1.0, 1.0, 1.0];
    let (c, r) = ([0.1f64, -0.05, 0.2], 0.6f64);
    let inside = |p: &[f32; 3]| {
        let q: f64 = (0..3).map(|k| (p[k] as f64 - c[k]).powi(2)).sum();
        q < r * r
    };
    let mut g = OccupancyGrid::new(OccupancyConfig::default(), lo, hi).unwrap();
    let res = g.config().resolution;
    for step in 0..g.config().warmup_steps {
        if g.wants_update(step) {
            g.update(step, 21, |pts| {
                pts.iter()
                    .map(|p| if inside(p) { 50.0 } else { 0.0 })
                    .collect()
            });
        }
    }
    let (mut inner, mut boundary, mut boundary_occ) = (0, 0, 0);
    for id in 0..g.num_cells() {
        let (a, b) = cell_box(&g, id);
        // Closed form: nearest and farthest point of the cell from the centre.
        let near2: f64 = (0..3)
            .map(|k| (c[k].clamp(a[k], b[k]) - c[k]).powi(2))
            .sum();
        let far2: f64 = (0..3)
            .map(|k| (c[k] - a[k]).abs().max((c[k] - b[k]).abs()).powi(2))
            .sum();
        let occ = g.is_cell_occupied(id);
        if far2 < r * r {
            inner += 1;
            assert!(occ, "cell {:?} lies inside the sphere", coords(res, id));
        } else if near2 >= r * r {
            assert!(!occ, "cell {:?} misses the sphere", coords(res, id));
        } else {
            boundary += 1;
            boundary_occ += occ as usize;
        }
    }
    println!("{inner} inner cells, {boundary_occ} of {boundary} boundary cells occupied");
    assert!(inner > 1000);
    // 16 jittered looks per cell find most boundary cells (a cell whose share f of the
    // sphere is missed with probability (1 − f)^16).
    assert!(boundary_occ * 10 > boundary * 7);
    assert_eq!(g.threshold(), 0.01, "the mean (~6) is far above the cap");
}

// ------------------------------------------------------------------ early termination

#[test]
fn keep_until_transmittance_matches_an_f64_product() {
    let mut rng = Pcg64::seed_from_u64(4);
    let mut checked = 0;
    for trial in 0..3000 {
        let n = rng.gen_range(0..200);
        let sigma: Vec<f32> = (0..n)
            .map(|_| match rng.gen_range(0..10) {
                0 => 0.0,
                1 if trial % 7 == 0 => f32::NAN,
                _ => 10f32.powf(rng.gen_range(-2.0..2.5)),
            })
            .collect();
        let delta: Vec<f32> = (0..n).map(|_| rng.gen_range(0.0..0.05)).collect();
        for eps in [1e-4f32, 1e-2, 0.5, 1.0] {
            let got = keep_until_transmittance(&sigma, &delta, eps);
            // f64: T_i = Π_{j<i} exp(−σ_j δ_j) (NaN as 0); keep while T_i ≥ eps.
            let mut t = vec![1.0f64; n + 1];
            for i in 0..n {
                let s = if sigma[i].is_finite() {
                    sigma[i] as f64
                } else {
                    0.0
                };
                t[i + 1] = t[i] * (-s * delta[i] as f64).exp();
            }
            let want = (0..n).find(|&i| t[i] < eps as f64).unwrap_or(n);
            if got != want {
                // Only a transmittance within rounding of eps may fall either way.
                let disputed = t[got.min(want)];
                assert!(
                    (disputed.ln() - (eps as f64).ln()).abs() < 1e-4 && got.abs_diff(want) == 1,
                    "trial {trial} eps {eps}: got {got}, want {want}"
                );
            } else {
                checked += 1;
            }
        }
    }
    assert!(checked > 11_900);
    assert_eq!(keep_until_transmittance(&[], &[], 1e-4), 0);
    assert_eq!(keep_until_transmittance(&[1e9, 1e9], &[1.0, 1.0], 1e-4), 1);
    assert_eq!(
        keep_until_transmittance(&[1e30, 1.0], &[1e30, 1.0], 1e-4),
        1,
        "overflow"
    );
    assert_eq!(keep_until_transmittance(&[1e9; 3], &[1.0; 3], 0.0), 3);
    assert_eq!(keep_until_transmittance(&[1e9; 3], &[1.0; 3], f32::NAN), 3);
    assert_eq!(keep_until_transmittance(&[0.0; 3], &[1.0; 3], 1.5), 0);
    assert_eq!(
        keep_until_transmittance(&[1.0; 5], &[1.0; 3], 1e-4),
        3,
        "shorter slice"
    );
    assert_eq!(
        keep_until_transmittance(&[f32::NAN, 1e9, 1.0], &[1.0; 3], 0.1),
        2
    );
}

// ------------------------------------------------------------------ checkpoint bytes

/// FNV-1a, written out here again so the test does not trust the module's.
fn fnv(b: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf29ce484222325;
    for &x in b {
        h ^= x as u64;
        h = h.wrapping_mul(0x100000001b3);
    }
    h
}

fn reseal(b: &mut [u8]) {
    let n = b.len() - 8;
    let h = fnv(&b[..n]);
    b[n..].copy_from_slice(&h.to_le_bytes());
}

#[test]
fn bytes_round_trip_bitwise_and_reject_damage() {
    let c = OccupancyConfig {
        resolution: 5,
        update_every: 3,
        warmup_steps: 7,
        decay: 0.9,
        threshold: 0.02,
    };
    let fresh = OccupancyGrid::new(c, [-1.0, 0.0, 1.0], [0.0, 2.0, 1.5]).unwrap();
    let mut g = fresh.clone();
    g.update(0, 3, |p| p.iter().map(|p| (p[0] + 1.0) * 0.05).collect());
    g.update(9, 3, |p| p.iter().map(|p| p[1] * 0.01).collect());
    assert!(g.occupied_fraction() > 0.0 && g.occupied_fraction() < 1.0);
    for grid in [&fresh, &g] {
        let b = grid.to_bytes();
        let back = OccupancyGrid::from_bytes(&b).unwrap();
        assert_eq!(back.to_bytes(), b);
        assert_eq!(&back, grid);
        let bits = |g: &OccupancyGrid| g.values().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back), bits(grid));
        assert_eq!(back.threshold().to_bits(), grid.threshold().to_bits());
        assert_eq!(back.config(), grid.config());
        assert_eq!((back.lo(), back.hi()), (grid.lo(), grid.hi()));
    }
    let b = g.to_bytes();
    for len in 0..b.len() {
        let e = OccupancyGrid::from_bytes(&b[..len])
            .unwrap_err()
            .to_string();
        assert!(e.contains("occupancy grid bytes"), "{len}: {e}");
    }
    let mut longer = b.clone();
    longer.push(0);
    assert!(OccupancyGrid::from_bytes(&longer).is_err());
    for i in 0..b.len() {
        for flip in [0x01u8, 0x80] {
            let mut bad = b.clone();
            bad[i] ^= flip;
            assert!(
                OccupancyGrid::from_bytes(&bad).is_err(),
                "byte {i} ^ {flip:#x}"
            );
        }
    }
    // Damage that passes the checksum is caught by the field checks. Offsets: magic 8,
    // resolution/update_every/warmup_steps as u64, then decay, threshold, lo, hi, the
    // current threshold as f32, the values, the bits.
    let damaged = |at: usize, bytes: &[u8]| {
        let mut bad = b.clone();
        bad[at..at + bytes.len()].copy_from_slice(bytes);
        reseal(&mut bad);
        OccupancyGrid::from_bytes(&bad).unwrap_err().to_string()
    };
    assert!(damaged(8, &0u64.to_le_bytes()).contains("resolution"));
    assert!(damaged(16, &0u64.to_le_bytes()).contains("update_every"));
    assert!(damaged(32, &1.5f32.to_le_bytes()).contains("decay"));
    assert!(damaged(36, &f32::NAN.to_le_bytes()).contains("threshold"));
    assert!(damaged(40, &5.0f32.to_le_bytes()).contains("lo.x"));
    assert!(damaged(68, &f32::NAN.to_le_bytes()).contains("cell 0"));
    let bits_at = 68 + 4 * 125;
    let e = damaged(bits_at, &(!b[bits_at]).to_le_bytes());
    assert!(e.contains("disagree"), "{e}");
    let mut magic = b.clone();
    magic[0] = b'X';
    reseal(&mut magic);
    assert!(OccupancyGrid::from_bytes(&magic)
        .unwrap_err()
        .to_string()
        .contains("magic"));
}

// ------------------------------------------------------------------ bad configs

#[test]
fn bad_configs_and_boxes_are_errors_naming_the_field() {
    let ok = OccupancyConfig::default();
    let (lo, hi) = ([0.0; 3], [1.0; 3]);
    assert!(OccupancyGrid::new(ok, lo, hi).is_ok());
    let nan = f32::NAN;
    let inf = f32::INFINITY;
    let bad_cfgs: Vec<(OccupancyConfig, &str)> = vec![
        (
            OccupancyConfig {
                resolution: 0,
                ..ok
            },
            "resolution",
        ),
        (
            OccupancyConfig {
                resolution: 1025,
                ..ok
            },
            "resolution",
        ),
        (
            OccupancyConfig {
                update_every: 0,
                ..ok
            },
            "update_every",
        ),
        (OccupancyConfig { decay: 0.0, ..ok }, "decay"),
        (OccupancyConfig { decay: 1.0, ..ok }, "decay"),
        (OccupancyConfig { decay: -0.5, ..ok }, "decay"),
        (OccupancyConfig { decay: nan, ..ok }, "decay"),
        (
            OccupancyConfig {
                threshold: -1.0,
                ..ok
            },
            "threshold",
        ),
        (
            OccupancyConfig {
                threshold: nan,
                ..ok
            },
            "threshold",
        ),
        (
            OccupancyConfig {
                threshold: inf,
                ..ok
            },
            "threshold",
        ),
        (ok.with_step_threshold(0.01, 0.0), "threshold"),
    ];
    for (c, field) in bad_cfgs {
        let e = OccupancyGrid::new(c, lo, hi).unwrap_err().to_string();
        assert!(e.contains(field), "{c:?}: {e}");
    }
    let bad_boxes: Vec<([f32; 3], [f32; 3], &str)> = vec![
        ([0.0; 3], [0.0, 1.0, 1.0], "lo.x"),
        ([0.0; 3], [1.0, -1.0, 1.0], "lo.y"),
        ([0.0, 0.0, 2.0], [1.0; 3], "lo.z"),
        ([nan, 0.0, 0.0], [1.0; 3], "lo.x"),
        ([0.0; 3], [1.0, 1.0, inf], "hi.z"),
        ([0.0; 3], [1.0, 1e-45, 1.0], "hi.y"),
    ];
    for (lo, hi, field) in bad_boxes {
        let e = OccupancyGrid::new(ok, lo, hi).unwrap_err().to_string();
        assert!(e.contains(field), "{lo:?} {hi:?}: {e}");
    }
    // Edge cases that are legal.
    for c in [
        OccupancyConfig {
            resolution: 1,
            ..ok
        },
        OccupancyConfig {
            threshold: 0.0,
            warmup_steps: 0,
            update_every: 1,
            ..ok
        },
        OccupancyConfig { decay: 0.999, ..ok },
    ] {
        assert!(OccupancyGrid::new(c, lo, hi).is_ok(), "{c:?}");
    }
}

// ------------------------------------------------------------------ batches

#[test]
fn tighten_narrows_each_ray_to_its_exact_occupied_span_or_leaves_it() {
    use msnerf::ray::batch::RayBatch;
    let mut rng = Pcg64::seed_from_u64(41);
    let (lo, hi) = ([-1.0f32, -1.0, -1.0], [1.0f32, 1.0, 1.0]);
    let g = grid_with(8, lo, hi, &[3 + 8 * (4 + 8 * 4), 5 + 8 * (2 + 8 * 3)]);
    let n = 400;
    let mut rays = RayBatch::default();
    for _ in 0..n {
        let o: [f32; 3] = [0, 1, 2].map(|_| rng.gen_range(-3.0..3.0));
        // Half aimed at an occupied cell's centre, half anywhere.
        let target = if rng.gen_bool(0.5) {
            [-0.125, 0.125, 0.125]
        } else {
            [0.0; 3].map(|_: f32| rng.gen_range(-1.0..1.0))
        };
        rays.origins.push(o);
        rays.directions.push([0, 1, 2].map(|c| target[c] - o[c]));
        rays.near.push(0.0);
        rays.far.push(2.0);
    }
    let before = rays.clone();
    g.tighten(&mut rays);
    let (mut narrowed, mut kept) = (0, 0);
    for r in 0..n {
        let (o, d) = (before.origins[r], before.directions[r]);
        match span_by_slabs(&g, o, d, before.near[r], before.far[r]) {
            Some((a, b)) if b - a > 1e-5 => {
                let tol = 1e-4 * (1.0 + b.abs());
                assert!(
                    (rays.near[r] as f64 - a).abs() < tol && (rays.far[r] as f64 - b).abs() < tol,
                    "ray {r}: [{}, {}] vs exact [{a}, {b}]",
                    rays.near[r],
                    rays.far[r]
                );
                narrowed += 1;
            }
            Some(_) => {}
            None => {
                assert_eq!((rays.near[r], rays.far[r]), (before.near[r], before.far[r]));
                kept += 1;
            }
        }
    }
    assert!(
        narrowed > 100 && kept > 50,
        "{narrowed} narrowed, {kept} kept"
    );
}

#[test]
fn rays_box_holds_every_point_of_every_segment() {
    use msnerf::data::manifest::RayTable;
    use msnerf::ray::occupancy::rays_box;
    let mut rng = Pcg64::seed_from_u64(43);
    let mut t = RayTable::default();
    for _ in 0..200 {
        t.origins.push([0, 1, 2].map(|_| rng.gen_range(-4.0..4.0)));
        t.directions
            .push([0, 1, 2].map(|_| rng.gen_range(-1.0..1.0)));
        let near = rng.gen_range(0.0..2.0);
        t.near.push(near);
        t.far.push(near + rng.gen_range(0.1..4.0));
    }
    let (lo, hi) = rays_box(&t, 0.0).unwrap();
    for i in 0..t.origins.len() {
        for k in 0..=20 {
            let s = t.near[i] + (t.far[i] - t.near[i]) * k as f32 / 20.0;
            for c in 0..3 {
                let p = t.origins[i][c] as f64 + s as f64 * t.directions[i][c] as f64;
                assert!(
                    p >= lo[c] as f64 - 1e-4 && p <= hi[c] as f64 + 1e-4,
                    "ray {i}"
                );
            }
        }
    }
    // The padding adds the stated share of the size on each side.
    let (lo2, hi2) = rays_box(&t, 0.1).unwrap();
    for c in 0..3 {
        let size = hi[c] - lo[c];
        assert!(
            ((lo[c] - lo2[c]) - 0.1 * size).abs() < 1e-4
                && ((hi2[c] - hi[c]) - 0.1 * size).abs() < 1e-4
        );
    }
    assert!(rays_box(&RayTable::default(), 0.0).is_none());
}
