//! Rendering many rays with bounded memory: chunks of rays, each split into one shard per
//! core on single-threaded pools (dfdx's own kernels are single-threaded, so shards keep
//! both cores busy), each shard's rays rendered in sub-batches of about [`RENDER_ROWS`]
//! network evaluations, and the pools and tensor caches that go with them.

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

/// The fine pass of rays `range` of a table, in sub-batches of about [`RENDER_ROWS`]
/// evaluations (rays are independent: the result does not depend on the split).
fn render_range(
    nets: &Networks,
    method: &Method,
    background: Option<f32>,
    table: &RayTable,
    range: std::ops::Range<usize>,
) -> PassOutput {
    let (coarse, fine) = method.evals_per_ray();
    let rays = (RENDER_ROWS / (coarse + fine)).max(1);
    let mut out = PassOutput::default();
    let mut start = range.start;
    while start < range.end {
        let end = (start + rays).min(range.end);
        let batch = RayBatch::slice(table, start..end);
        let fine = render_batch(nets, method, background, &batch).1;
        out.rgb.extend(fine.rgb);
        out.depth.extend(fine.depth);
        out.acc.extend(fine.acc);
        start = end;
    }
    out
}

/// Renders many rays in chunks of `chunk` rays (bounded memory), each chunk split into one
/// shard per core; returns the fine pass, in ray order.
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
    let mut out = PassOutput::default();
    let mut start = range.start;
    while start < range.end {
        let end = (start + chunk.max(1)).min(range.end);
        let n = end - start;
        let shards = pools.len().clamp(1, n);
        let parts: Vec<PassOutput> = if shards == 1 {
            vec![render_range(nets, method, background, table, start..end)]
        } else {
            std::thread::scope(|scope| {
                let handles: Vec<_> = (0..shards)
                    .map(|k| {
                        let (a, b) = (start + k * n / shards, start + (k + 1) * n / shards);
                        let nets = nets.clone_networks();
                        let pool = &pools[k];
                        scope.spawn(move || {
                            pool.install(move || {
                                render_range(&nets, method, background, table, a..b)
                            })
                        })
                    })
                    .collect();
                handles
                    .into_iter()
                    .map(|h| h.join().expect("render shard"))
                    .collect()
            })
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
