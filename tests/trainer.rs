//! Tests of `msnerf::train::trainer`'s micro-batches: a batch run in parts draws the
//! samples it draws whole (bit for bit), a step in micro-batches gives the whole
//! batch's loss and update up to the order of the gradient sums, and the bits of a step
//! do not depend on how many threads run its micro-batches.

use msnerf::config::load_preset;
use msnerf::method::Method;
use msnerf::ray::batch::RayBatch;
use msnerf::stages::bench::synthetic_rays;
use msnerf::train::trainer::Trainer;

/// The samples of `whole` drawn in parts at `cuts` (ray indices), concatenated.
fn in_parts(m: &Method, whole: &RayBatch, cuts: &[usize], seed: u64) -> (Vec<f32>, Vec<f32>) {
    let (mut coarse_t, mut fine_t) = (Vec::new(), Vec::new());
    let ends: Vec<usize> = cuts.iter().copied().chain([whole.len()]).collect();
    let mut first = 0;
    for &end in &ends {
        let part = whole.rows(first..end);
        let coarse = m.coarse_samples_from(&part, Some(seed), first);
        let weights = ramp(
            part.len() * coarse.evals_per_ray(),
            first * coarse.evals_per_ray(),
        );
        let fine = m.fine_samples_from(&part, &coarse, &weights, Some(seed), first);
        coarse_t.extend_from_slice(&coarse.t);
        fine_t.extend_from_slice(&fine.t);
        first = end;
    }
    (coarse_t, fine_t)
}

/// Every parameter of every network, in order.
fn params(t: &mut Trainer) -> Vec<f32> {
    let mut all = Vec::new();
    for net in t.nets.mlps_mut() {
        for (_, p) in net.params_mut() {
            all.extend(p.read());
        }
    }
    all
}

/// Positive, uneven weights: `len` of them, the k-th of the whole batch's at `offset + k`.
fn ramp(len: usize, offset: usize) -> Vec<f32> {
    (0..len)
        .map(|k| 0.05 + ((offset + k) * 7919 % 101) as f32 / 101.0)
        .collect()
}

#[test]
fn a_batch_drawn_in_parts_gets_the_samples_it_gets_whole() {
    let table = synthetic_rays(40, 3);
    let ids: Vec<usize> = (0..40).collect();
    let whole = RayBatch::gather(&table, &ids);
    let preset = load_preset("cpu").unwrap();
    for name in ["nerf", "mipnerf"] {
        let m = Method::load(name, &preset).unwrap();
        let coarse = m.coarse_samples(&whole, Some(11));
        let weights = ramp(whole.len() * coarse.evals_per_ray(), 0);
        let fine = m.fine_samples(&whole, &coarse, &weights, Some(11));
        let (coarse_t, fine_t) = in_parts(&m, &whole, &[1, 17, 30], 11);
        assert!(coarse_t == coarse.t, "{name}: coarse samples differ");
        assert!(fine_t == fine.t, "{name}: fine samples differ");
    }
}

#[test]
fn a_step_in_micro_batches_matches_the_whole_batch_up_to_summation_order() {
    let table = synthetic_rays(2000, 5);
    let mut preset = load_preset("cpu").unwrap();
    preset.train.batch_rays = 96;
    for name in ["nerf", "mipnerf"] {
        let m = Method::load(name, &preset).unwrap();
        let mut whole = Trainer::new(m.clone(), preset.clone(), Some(1.0)).unwrap();
        whole.set_micro_batch_rows(usize::MAX);
        let mut parts = Trainer::new(m.clone(), preset.clone(), Some(1.0)).unwrap();
        // A few rays a micro-batch, so that every shard runs several.
        let (c, f) = m.evals_per_ray();
        parts.set_micro_batch_rows(5 * c.max(f));
        let start = params(&mut whole);
        let lr = 5e-4;
        let a = whole.step(&table, None, 0, lr);
        let b = parts.step(&table, None, 0, lr);
        // The same rays, draws and weights: the losses differ by the order of their sum.
        assert!(
            (a.loss - b.loss).abs() <= 1e-12 * a.loss.abs(),
            "{name}: loss {} whole, {} in micro-batches",
            a.loss,
            b.loss
        );
        assert!(a.applied && b.applied);
        // Adam's first update is lr·g/(|g| + ε) per parameter: a gradient off by more than
        // rounding (a micro-batch's missing or doubled) moves it by up to lr.
        let (pa, pb) = (params(&mut whole), params(&mut parts));
        let moved = pa.iter().zip(&start).filter(|(x, y)| x != y).count();
        assert!(
            moved * 2 > pa.len(),
            "{name}: the step moved few parameters"
        );
        let worst = pa
            .iter()
            .zip(&pb)
            .map(|(x, y)| (x - y).abs())
            .fold(0f32, f32::max);
        assert!(
            worst <= 0.05 * lr,
            "{name}: parameters differ by {worst:e} after one step"
        );
    }
}

#[test]
fn a_step_has_the_same_bits_on_any_number_of_threads() {
    let table = synthetic_rays(2000, 5);
    let mut preset = load_preset("cpu").unwrap();
    preset.train.batch_rays = 96;
    for name in ["nerf", "mipnerf"] {
        let m = Method::load(name, &preset).unwrap();
        // Two shards of three micro-batches each: six tasks for the threads to share.
        let (c, f) = m.evals_per_ray();
        let run = |threads: usize| {
            let mut t = Trainer::new(m.clone(), preset.clone(), Some(1.0)).unwrap();
            t.set_shards(2).unwrap();
            t.set_threads(threads).unwrap();
            t.set_micro_batch_rows(17 * c.max(f));
            let start = params(&mut t);
            let losses: Vec<u64> = (0..3)
                .map(|it| t.step(&table, None, it, 5e-4).loss.to_bits())
                .collect();
            let end = params(&mut t);
            assert!(start != end, "{name}: the steps moved nothing");
            (losses, end.iter().map(|p| p.to_bits()).collect::<Vec<_>>())
        };
        let one = run(1);
        for threads in [2, 3] {
            let other = run(threads);
            assert!(
                other.0 == one.0,
                "{name}: losses on {threads} threads differ from one thread's"
            );
            let differ = one.1.iter().zip(&other.1).filter(|(a, b)| a != b).count();
            assert!(
                differ == 0,
                "{name}: {differ} parameters on {threads} threads differ from one thread's"
            );
        }
    }
}
