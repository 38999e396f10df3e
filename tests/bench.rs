//! Tests of `msnerf::stages::bench`'s report: the fastest step is the fastest of those it
//! timed, and every row of its table has a cell under every column.

use msnerf::config::load_preset;
use msnerf::method::Method;
use msnerf::stages::bench::{bench_one, markdown, BenchReport};

#[test]
fn the_best_step_is_the_fastest_timed_and_each_row_fills_the_table() {
    let preset = load_preset("tiny").unwrap();
    let m = Method::load("nerf", &preset).unwrap();
    let row = bench_one(&m, &preset, 2048, 4, 2).unwrap();
    // The fastest of four steps: positive, and no slower than their mean.
    assert!(row.step_best_s > 0.0 && row.step_best_s <= row.step.total);
    let report = BenchReport {
        threads: row.threads,
        sgemm_gflops: 1.0,
        sgemm_sharded_gflops: 1.0,
        dfdx_matmul_sharded_gflops: 1.0,
        ceilings: vec![row.own_ceiling_before.clone()],
        rows: vec![row],
        peak_rss_mib: 1.0,
    };
    let table = markdown(&report);
    let header = table.lines().find(|l| l.starts_with("| arch |")).unwrap();
    let data = table.lines().find(|l| l.starts_with("| tiny |")).unwrap();
    let cells = |l: &str| l.split(" | ").count();
    assert_eq!(cells(data), cells(header), "{header}\n{data}");
}
