//! Faults beyond a killed process, through the stage binaries: a disk that fills while a
//! checkpoint or a ray table is written, an output directory that cannot be written, and
//! temporary files left over by an earlier crash. The small disks and read-only mounts are
//! real tmpfs mounts, each in a private mount namespace (`unshare`), so the tests need no
//! privileges beyond user namespaces and leave nothing mounted.

use std::path::Path;
use std::process::Command;

mod common;
use common::{copy_dir, fails, ok, s, temp_dir, tiny_scene, train_tiny};

/// Runs `script` with sh in a private user and mount namespace; `$MNT` is an empty tmpfs
/// of `size_kib` KiB (`ro` adds a read-only mount). Returns (exit status, stdout, stderr).
fn in_tmpfs(mnt: &Path, size_kib: u64, options: &str, script: &str) -> (i32, String, String) {
    std::fs::create_dir_all(mnt).unwrap();
    let mount =
        format!("mount -t tmpfs -o size={size_kib}k{options} tmpfs \"$MNT\" || exit 97\n{script}");
    let out = Command::new("unshare")
        .args(["--user", "--map-root-user", "--mount", "sh", "-c", &mount])
        .env("MNT", mnt)
        .output()
        .expect("unshare runs (util-linux)");
    let (o, e) = (
        String::from_utf8_lossy(&out.stdout).to_string(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    );
    assert_ne!(
        out.status.code(),
        Some(97),
        "cannot mount a tmpfs in a user namespace: {e}"
    );
    (out.status.code().unwrap_or(-1), o, e)
}

fn listing(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn a_disk_that_fills_during_a_checkpoint_keeps_the_previous_one() {
    let dir = temp_dir("enospc-ckpt");
    let prep = tiny_scene(&dir, 16, [4, 1, 1], 1);
    let run = dir.join("run");
    train_tiny(&prep, &run, "nerf", 5, &[]);
    let before = std::fs::read(run.join("checkpoint.npz")).unwrap();
    // Room for the checkpoint, the log and a little more, not for a second checkpoint.
    let size_kib = (before.len() as u64 + 48 * 1024).div_ceil(4096) * 4;
    let (mnt, after) = (dir.join("mnt"), dir.join("after"));
    std::fs::create_dir_all(&after).unwrap();
    let script = format!(
        "cp -r '{run}' \"$MNT/run\"\n\
         '{train}' --prep '{prep}' --out \"$MNT/run\" --method nerf --preset tiny \
         --iterations 10 --checkpoint-every 10 --resume --no-progress 2> '{after}/stderr'\n\
         echo $? > '{after}/status'\n\
         ls -a \"$MNT/run\" > '{after}/listing'\n\
         cp \"$MNT/run/checkpoint.npz\" '{after}/'",
        run = s(&run),
        train = env!("CARGO_BIN_EXE_train"),
        prep = s(&prep),
        after = s(&after),
    );
    in_tmpfs(&mnt, size_kib, "", &script);
    let status = std::fs::read_to_string(after.join("status")).unwrap();
    let stderr = std::fs::read_to_string(after.join("stderr")).unwrap();
    assert_eq!(status.trim(), "1", "train must fail: {stderr}");
    for part in [
        "checkpoint.npz",
        "the previous file is kept",
        "No space left",
    ] {
        assert!(stderr.contains(part), "{part:?} missing from: {stderr}");
    }
    assert!(!stderr.contains("panicked"), "{stderr}");
    let left = std::fs::read_to_string(after.join("listing")).unwrap();
    assert!(!left.contains(".tmp"), "no temporary file is left: {left}");
    // The previous checkpoint, byte for byte, and readable.
    let kept = after.join("checkpoint.npz");
    assert!(
        std::fs::read(&kept).unwrap() == before,
        "checkpoint unchanged"
    );
    let (_, meta) = msnerf::train::checkpoint::load_networks(&kept).unwrap();
    assert_eq!(meta.iteration, 5);
}

#[test]
fn a_disk_that_fills_during_prep_leaves_no_manifest_and_no_partial_table() {
    let dir = temp_dir("enospc-prep");
    let prep = tiny_scene(&dir, 16, [4, 1, 1], 1);
    // Give prep a quarter of the room its tables take.
    let size: u64 = std::fs::read_dir(prep.join("train"))
        .unwrap()
        .flatten()
        .map(|e| e.metadata().unwrap().len())
        .sum();
    assert!(size > 64 * 1024, "the train tables are {size} bytes");
    let (mnt, after) = (dir.join("mnt"), dir.join("after"));
    std::fs::create_dir_all(&after).unwrap();
    let script = format!(
        "'{bin}' --data '{data}' --out \"$MNT/prep\" --scene checkers --no-progress \
         2> '{after}/stderr'\n\
         echo $? > '{after}/status'\n\
         find \"$MNT\" -type f | sort > '{after}/listing'",
        bin = env!("CARGO_BIN_EXE_prep"),
        data = s(&dir.join("data")),
        after = s(&after),
    );
    in_tmpfs(&mnt, size / 4 / 1024, "", &script);
    let status = std::fs::read_to_string(after.join("status")).unwrap();
    let stderr = std::fs::read_to_string(after.join("stderr")).unwrap();
    assert_eq!(status.trim(), "1", "prep must fail: {stderr}");
    assert!(stderr.contains("No space left"), "{stderr}");
    assert!(
        stderr.contains(".npy"),
        "the error names the table: {stderr}"
    );
    let left = std::fs::read_to_string(after.join("listing")).unwrap();
    assert!(!left.contains("manifest.json"), "no manifest: {left}");
    assert!(!left.contains(".tmp"), "no partial table: {left}");
}

#[test]
fn an_output_directory_that_cannot_be_written_is_refused_before_any_work() {
    let dir = temp_dir("read-only");
    let prep = tiny_scene(&dir, 16, [4, 1, 1], 1);
    let run = dir.join("run");
    train_tiny(&prep, &run, "nerf", 5, &[]);
    let (mnt, after) = (dir.join("mnt"), dir.join("after"));
    std::fs::create_dir_all(&after).unwrap();
    // Each stage is given inputs that exist (or, for train, a --prep that does not: the
    // refusal must come before the data are read). Status and stderr of each go to
    // `after/<stage>.{status,stderr}`.
    let ckpt = run.join("checkpoint.npz");
    let stages = [
        (
            "synth",
            env!("CARGO_BIN_EXE_synth"),
            "--scene checkers --width 8 --height 8 --n-train 1 --n-val 1 --n-test 1 --spp 1"
                .to_string(),
        ),
        (
            "prep",
            env!("CARGO_BIN_EXE_prep"),
            format!(
                "--data '{}' --scene checkers --no-progress",
                s(&dir.join("data"))
            ),
        ),
        (
            "train",
            env!("CARGO_BIN_EXE_train"),
            format!(
                "--prep '{}' --preset tiny --no-progress",
                s(&dir.join("nowhere"))
            ),
        ),
        (
            "render",
            env!("CARGO_BIN_EXE_render"),
            format!(
                "--checkpoint '{}' --split '{}/test' --no-progress",
                s(&ckpt),
                s(&prep)
            ),
        ),
        (
            "score",
            env!("CARGO_BIN_EXE_score"),
            format!(
                "--prep '{}/test' --render '{}'",
                s(&prep),
                s(&dir.join("renders"))
            ),
        ),
    ];
    ok(
        env!("CARGO_BIN_EXE_render"),
        &[
            "--checkpoint",
            s(&ckpt),
            "--split",
            s(&prep.join("test")),
            "--out",
            s(&dir.join("renders")),
            "--no-progress",
        ],
    );
    let script: String = stages
        .iter()
        .map(|(name, bin, args)| {
            format!(
                "'{bin}' {args} --out \"$MNT/{name}\" 2> '{a}/{name}.stderr'; \
                 echo $? > '{a}/{name}.status'\n",
                a = s(&after)
            )
        })
        .collect();
    in_tmpfs(&mnt, 1024, ",ro", &script);
    for (name, _, _) in &stages {
        let status = std::fs::read_to_string(after.join(format!("{name}.status"))).unwrap();
        let stderr = std::fs::read_to_string(after.join(format!("{name}.stderr"))).unwrap();
        assert_ne!(status.trim(), "0", "{name} must fail");
        assert!(!stderr.contains("panicked"), "{name}: {stderr}");
        for part in ["--out", "mnt", "Read-only file system"] {
            assert!(
                stderr.contains(part),
                "{name}: {part:?} missing from: {stderr}"
            );
        }
    }
}

#[test]
fn temporary_files_left_by_a_crash_are_never_read_as_the_real_ones() {
    let dir = temp_dir("leftover");
    let prep = tiny_scene(&dir, 16, [4, 1, 1], 1);
    let (run, later) = (dir.join("run"), dir.join("later"));
    train_tiny(&prep, &run, "nerf", 5, &[]);
    train_tiny(&prep, &later, "nerf", 10, &[]);

    // A complete checkpoint of iteration 10 left as `checkpoint.npz.tmp` beside the real
    // one of iteration 5: the resumed run starts from 5, and its own save replaces the
    // leftover.
    std::fs::copy(later.join("checkpoint.npz"), run.join("checkpoint.npz.tmp")).unwrap();
    let out = train_tiny(&prep, &run, "nerf", 8, &["--resume"]);
    assert!(out.contains("8 iterations"), "{out}");
    let log = msnerf::io::train_log::TrainLog::read(&run.join("train_log.csv")).unwrap();
    let its: Vec<usize> = log.rows.iter().map(|r| r.iteration).collect();
    assert!(
        its.contains(&5) && its.last() == Some(&8),
        "resumed from 5: {its:?}"
    );
    let meta = msnerf::train::checkpoint::read_meta(&run.join("checkpoint.npz")).unwrap();
    assert_eq!(meta.iteration, 8);
    assert!(!run.join("checkpoint.npz.tmp").exists());

    // Garbage as the leftover: the same.
    std::fs::write(run.join("checkpoint.npz.tmp"), b"torn").unwrap();
    train_tiny(&prep, &run, "nerf", 9, &["--resume"]);
    let meta = msnerf::train::checkpoint::read_meta(&run.join("checkpoint.npz")).unwrap();
    assert_eq!(meta.iteration, 9);

    // A split whose manifest exists only as a leftover `.tmp` is not a prepared split.
    let torn = dir.join("torn");
    copy_dir(&prep, &torn);
    let m = torn.join("val").join("manifest.json");
    std::fs::rename(&m, torn.join("val").join("manifest.json.tmp")).unwrap();
    fails(
        env!("CARGO_BIN_EXE_train"),
        &[
            "--prep",
            s(&torn),
            "--out",
            s(&dir.join("x")),
            "--preset",
            "tiny",
            "--no-progress",
        ],
        &["val", "no manifest"],
    );

    // Leftover tables of an interrupted prep are overwritten, never kept.
    let again = dir.join("again");
    copy_dir(&prep, &again);
    std::fs::write(again.join("train").join("origins.npy.tmp"), b"torn").unwrap();
    std::fs::remove_file(again.join("train").join("manifest.json")).unwrap();
    ok(
        env!("CARGO_BIN_EXE_prep"),
        &[
            "--data",
            s(&dir.join("data")),
            "--out",
            s(&again),
            "--scene",
            "checkers",
            "--no-progress",
        ],
    );
    let names = listing(&again.join("train"));
    assert!(names.iter().all(|n| !n.ends_with(".tmp")), "{names:?}");
    assert!(
        std::fs::read(again.join("train").join("origins.npy")).unwrap()
            == std::fs::read(prep.join("train").join("origins.npy")).unwrap()
    );
}
