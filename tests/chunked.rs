//! Tests of `msnerf::render::chunked`: rendering many rays gives the same bits whatever
//! the chunk size, the sub-batches a chunk is split into and the threads that take them
//! (rays are independent), for a method with two networks and one with a shared network.

use msnerf::config::load_preset;
use msnerf::method::Method;
use msnerf::render::chunked::{render_chunked, RENDER_ROWS};
use msnerf::render::pass::render_batch;
use msnerf::stages::bench::synthetic_rays;

#[test]
fn chunks_sub_batches_and_threads_do_not_change_the_bits() {
    let preset = load_preset("tiny").unwrap();
    for name in ["nerf", "mipnerf"] {
        let method = Method::load(name, &preset).unwrap();
        let nets = method.build_networks(&preset.model, 3).unwrap();
        let (coarse, fine) = method.evals_per_ray();
        // Several sub-batches per shard, and a partial last one.
        let n = 3 * RENDER_ROWS / (coarse + fine) + 17;
        let table = synthetic_rays(n, 5);
        let whole = render_batch(
            &nets,
            &method,
            Some(1.0),
            &msnerf::ray::batch::RayBatch::slice(&table, 0..n),
        )
        .1;
        for chunk in [n, 1000, 7] {
            let out = render_chunked(&nets, &method, Some(1.0), &table, 0..n, chunk, |_| {});
            assert!(
                out.rgb == whole.rgb && out.depth == whole.depth && out.acc == whole.acc,
                "{name}: chunks of {chunk} rays differ from one batch"
            );
        }
    }
}
