//! Rendering many rays with bounded memory: chunks of rays, each split into sub-batches of
//! about [`RENDER_ROWS`] network evaluations that single-threaded pools, one per core,
//! take in turn (dfdx's own kernels are single-threaded, so shards keep both cores busy),
//! and the pools and tensor caches that go with them.

use crate::data::manifest::RayTable;
use crate::field::networks::Networks;
use crate::method::Method;
use crate::ray::batch::RayBatch;
use crate::render::pass::{render_batch, PassOutput};

/// `n` single-threaded pools, one per data-parallel shard (training and rendering).
pub fn single_thread_pools(
    n: usize,
) -> Result<Vec<rayon::ThreadPool>, rayon::ThreadPoolBuildError> {
    (0..n.max(1))
        .map(|_| rayon::ThreadPoolBuilder::new().num_threads(1).build())
        .collect()
}

/// The results of `task(state, i)` for every i < n, in task order: thread k runs on
/// `pools[k]` with `states[k]` (as many threads as states, at most one per pool) and takes
/// the next task whenever it is free, so a core the host slows holds up no other's work.
/// Which thread ran which task changes nothing but the timing.
pub fn tasks_in_turn<S: Send, R: Send + Sync>(
    pools: &[rayon::ThreadPool],
    states: &mut [S],
    n: usize,
    task: impl Fn(&mut S, usize) -> R + Sync,
) -> Vec<R> {
    let done: Vec<std::sync::OnceLock<R>> = (0..n).map(|_| std::sync::OnceLock::new()).collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let (done_ref, next, task) = (&done, &next, &task);
    std::thread::scope(|scope| {
        for (state, pool) in states.iter_mut().zip(pools) {
            scope.spawn(move || {
                pool.install(|| loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if i >= n {
                        break;
                    }
                    let result = task(state, i);
                    assert!(done_ref[i].set(result).is_ok(), "task {i} ran twice");
                })
            });
        }
    });
    done.into_iter()
        .map(|r| r.into_inner().expect("every task ran"))
        .collect()
}

/// One single-threaded pool per core, for data-parallel rendering (see
/// `Trainer::step` for why shards beat one multi-threaded pass on dfdx). If the pools
/// cannot be started, rendering falls back to one pass.
fn shard_pools() -> &'static [rayon::ThreadPool] {
    static POOLS: std::sync::OnceLock<Vec<rayon::ThreadPool>> = std::sync::OnceLock::new();
    POOLS.get_or_init(|| single_thread_pools(rayon::current_num_threads()).unwrap_or_default())
}

/// Empties the tensor caches of this thread and of the rendering shards (see
/// [`crate::field::mlp::release_cached_buffers`]).
pub fn release_cached_buffers() {
    crate::field::mlp::release_cached_buffers();
    for p in shard_pools() {
        p.install(crate::field::mlp::release_cached_buffers);
    }
}

/// Network evaluations per render sub-batch: a sub-batch's samples, raw outputs and
/// weights stay reusable heap memory instead of fresh pages for every chunk (a shard of a
/// paper chunk is 786k evaluations) and in the caches between stages. The position features
/// are never materialised: each block of network rows is encoded just before it runs.
pub const RENDER_ROWS: usize = 16_384;

/// Renders many rays in chunks of `chunk` rays (bounded memory); returns the fine pass, in
/// ray order. A chunk's sub-batches of about [`RENDER_ROWS`] evaluations go to whichever
/// shard thread is free next, each thread with its own copy of the networks: a fixed
/// split of a chunk into one shard per thread waited on the core the host slowed. Rays are
/// independent, so the pixels do not depend on the split nor on which thread ran what.
pub fn render_chunked(
    nets: &Networks,
    method: &Method,
    background: Option<f32>,
    table: &RayTable,
    range: std::ops::Range<usize>,
    chunk: usize,
    mut on_chunk: impl FnMut(usize),
) -> PassOutput {
    let pools = shard_pools();
    let (coarse, fine) = method.evals_per_ray();
    let rays = (RENDER_ROWS / (coarse + fine)).max(1);
    let mut out = PassOutput::default();
    let mut start = range.start;
    while start < range.end {
        let end = (start + chunk.max(1)).min(range.end);
        let subs: Vec<std::ops::Range<usize>> = (start..end)
            .step_by(rays)
            .map(|a| a..(a + rays).min(end))
            .collect();
        let render = |nets: &Networks, i: usize| {
            let batch = RayBatch::slice(table, subs[i].clone());
            render_batch(nets, method, background, &batch).1
        };
        let threads = pools.len().min(subs.len());
        let parts: Vec<PassOutput> = if threads <= 1 {
            // On the caller, whose pool's threads share each sub-batch's rows.
            (0..subs.len()).map(|i| render(nets, i)).collect()
        } else {
            let mut clones: Vec<Networks> = (0..threads).map(|_| nets.clone_networks()).collect();
            tasks_in_turn(pools, &mut clones, subs.len(), |nets, i| render(nets, i))
        };
        for fine in parts {
            out.rgb.extend(fine.rgb);
            out.depth.extend(fine.depth);
            out.acc.extend(fine.acc);
        }
        on_chunk(end - start);
        start = end;
    }
    out
}
