//! Guard `skipped_steps`: a run that keeps skipping non-finite steps fails with one message
//! naming the cause and the remedies, instead of finishing with half its steps thrown away.

use msnerf::train::skip_guard::{SkipFailure, SkipGuard, MAX_SKIPS_IN_A_ROW};

mod common;
use common::{copy_dir, temp_dir, tiny_scene, train_tiny_fails};

#[test]
fn a_run_may_skip_one_percent_of_its_steps_and_fewer_than_ten_in_a_row() {
    // 1 % of the planned iterations, rounded down.
    assert_eq!(SkipGuard::allowed(99), 0);
    assert_eq!(SkipGuard::allowed(300), 3);
    assert_eq!(SkipGuard::allowed(4000), 40);
    assert_eq!(MAX_SKIPS_IN_A_ROW, 10);

    // 300 planned: every other step skipped; the 4th skip (iteration 8) is one too many.
    let mut g = SkipGuard::new(300, 0);
    for it in 1..=7 {
        assert_eq!(g.observe(it, it % 2 == 1), None, "iteration {it}");
    }
    let f = g.observe(8, false).expect("the 4th skip fails the run");
    assert_eq!(
        f,
        SkipFailure::TooMany {
            iteration: 8,
            skipped: 4,
            allowed: 3,
            planned: 300
        }
    );
    let msg = f.to_string();
    for part in [
        "training failed",
        "4 steps",
        "1 % of 300",
        "--lr-scale",
        "`prep`",
    ] {
        assert!(msg.contains(part), "{part:?} missing from: {msg}");
    }

    // 10,000 planned (100 allowed): nine in a row and one applied step are fine; ten in a
    // row are a diverged network.
    let mut g = SkipGuard::new(10_000, 0);
    for it in 1..=9 {
        assert_eq!(g.observe(it, false), None);
    }
    assert_eq!(g.observe(10, true), None);
    for it in 11..=19 {
        assert_eq!(g.observe(it, false), None);
    }
    assert_eq!(
        g.observe(20, false),
        Some(SkipFailure::InARow {
            iteration: 20,
            count: 10
        })
    );
    assert_eq!(g.skipped(), 19);

    // A resumed run counts the skips of the processes before it.
    let mut g = SkipGuard::new(300, 3);
    assert!(matches!(
        g.observe(201, false),
        Some(SkipFailure::TooMany { skipped: 4, .. })
    ));
}

/// Directions of 3·10^38 (f32's largest is 3.4·10^38) pass the load checks (finite,
/// non-zero) but make every sample distance along them infinite: every batch that draws
/// one has a non-finite gradient. One ray in 10 is one in every 256-ray batch, far over
/// the 3 skips a 300-step run may have; the run must stop at its 4th step, say why, and
/// leave no summary for `make` to take as done.
#[test]
fn a_run_whose_steps_keep_overflowing_fails_and_says_why() {
    let dir = temp_dir("skips");
    let prep = tiny_scene(&dir, 16, [4, 1, 1], 1);
    let bad = dir.join("prep-overflow");
    copy_dir(&prep, &bad);
    let path = bad.join("train").join("directions.npy");
    let mut d: ndarray::Array2<f32> = ndarray_npy::read_npy(&path).unwrap();
    for mut row in d.rows_mut().into_iter().step_by(10) {
        row.fill(3e38);
    }
    ndarray_npy::write_npy(&path, &d).unwrap();
    let out = dir.join("run");
    let mention = [
        "training failed",
        "non-finite",
        "more than the 3",
        "train_log.csv",
    ];
    train_tiny_fails(&bad, &out, &[], &mention);
    assert!(!out.join("train_summary.json").exists());
    let log = msnerf::io::train_log::TrainLog::read(&out.join("train_log.csv")).unwrap();
    let last = log.rows.last().unwrap();
    assert_eq!(last.note, "stopped: 4 skipped steps");
    let skipped = log
        .rows
        .iter()
        .filter(|r| r.note.starts_with("skipped step"))
        .count();
    assert_eq!(
        skipped, 3,
        "the three allowed skips are logged before the stop"
    );
}
