//! `pipelines/tables.py` (`make tables`): the result tables of README.md and docs/ are
//! generated from the score files committed under `pipelines/results/`. The committed
//! tables match what the generator writes, their cells are the statistics of those files
//! (recomputed here in f64), and a hand edit or a changed score file is caught.

mod common;

use common::{copy_dir, s, temp_dir};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn tables(args: &[&str], root: &Path) -> Output {
    Command::new("python3")
        .arg(root.join("pipelines/tables.py"))
        .args(args)
        .arg("--root")
        .arg(root)
        .output()
        .expect("python3 runs (CI installs it)")
}

/// `(file, spec, body)` of every generated block of README.md and docs/.
fn blocks(root: &Path) -> Vec<(PathBuf, String, String)> {
    let mut files = vec![root.join("README.md")];
    let mut stack = vec![root.join("docs")];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "md") {
                files.push(p);
            }
        }
    }
    let mut out = vec![];
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap_or_default();
        let mut rest = text.as_str();
        while let Some(i) = rest.find("<!-- table: ") {
            let after = &rest[i + "<!-- table: ".len()..];
            let end = after
                .find(" -->\n")
                .expect("a block's opening line ends in ' -->'");
            let spec = after[..end].trim().to_string();
            let body_start = &after[end + " -->\n".len()..];
            let close = body_start
                .find("<!-- /table -->")
                .expect("a block is closed");
            out.push((f.clone(), spec, body_start[..close].to_string()));
            rest = &body_start[close..];
        }
    }
    out
}

fn option<'a>(spec: &'a str, key: &str) -> Option<&'a str> {
    spec.split_whitespace()
        .find_map(|kv| kv.strip_prefix(key)?.strip_prefix('='))
}

#[test]
fn committed_tables_are_what_the_generator_writes() {
    let out = tables(&["write", "--check"], &root());
    assert!(
        out.status.success(),
        "stale tables (run `make tables`):\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!blocks(&root()).is_empty(), "no generated table found");
}

#[test]
fn method_cells_are_mean_and_std_over_the_committed_seeds() {
    let mut checked = 0;
    for (file, spec, body) in blocks(&root()) {
        if !spec.starts_with("methods ") || option(&spec, "metric").is_some_and(|m| m != "psnr") {
            continue;
        }
        let (scene, preset) = (
            option(&spec, "scene").unwrap(),
            option(&spec, "preset").unwrap(),
        );
        let path = root().join(format!("pipelines/results/{scene}/{preset}.json"));
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        for row in body
            .lines()
            .filter(|l| l.starts_with("| ") && !l.starts_with("| Method"))
        {
            let cells: Vec<&str> = row.trim_matches('|').split('|').map(str::trim).collect();
            let Some(runs) = r["runs"].get(cells[0]).and_then(|v| v.as_array()) else {
                continue; // the background-only row
            };
            for (level, cell) in cells[1..cells.len() - 1].iter().enumerate() {
                let v: Vec<f64> = runs
                    .iter()
                    .map(|x| x["psnr"][level].as_f64().unwrap())
                    .collect();
                let n = v.len() as f64;
                let mean = v.iter().sum::<f64>() / n;
                // One seed has no spread: its cell is the mean alone.
                let want = if v.len() > 1 {
                    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
                    format!("{mean:.2} ± {:.2}", var.sqrt())
                } else {
                    format!("{mean:.2}")
                };
                assert_eq!(
                    *cell,
                    want,
                    "{}: {spec}: {} at level {level}",
                    file.display(),
                    cells[0]
                );
                checked += 1;
            }
        }
    }
    assert!(checked > 0, "no PSNR methods table found");
}

/// A copy of what the generator reads and writes.
fn scratch_copy(tag: &str) -> common::TempDir {
    let d = temp_dir(tag);
    std::fs::create_dir_all(d.join("pipelines")).unwrap();
    std::fs::copy(root().join("README.md"), d.join("README.md")).unwrap();
    std::fs::copy(
        root().join("pipelines/tables.py"),
        d.join("pipelines/tables.py"),
    )
    .unwrap();
    copy_dir(&root().join("docs"), &d.join("docs"));
    copy_dir(
        &root().join("pipelines/results"),
        &d.join("pipelines/results"),
    );
    d
}

#[test]
fn a_hand_edited_cell_is_stale_and_make_tables_restores_it() {
    let d = scratch_copy("tables_edit");
    let (file, _, body) = blocks(&d).into_iter().next().expect("a generated table");
    let text = std::fs::read_to_string(&file).unwrap();
    // Change the first digit of the table's first number row.
    let row = body
        .lines()
        .find(|l| l.starts_with("| ") && l.contains('.'))
        .unwrap();
    let pos = row.find(|c: char| c.is_ascii_digit()).unwrap();
    let digit = row.as_bytes()[pos];
    let planted = format!(
        "{}{}{}",
        &row[..pos],
        if digit == b'9' {
            '8'
        } else {
            (digit + 1) as char
        },
        &row[pos + 1..]
    );
    std::fs::write(&file, text.replacen(row, &planted, 1)).unwrap();
    let out = tables(&["write", "--check"], &d);
    let err = String::from_utf8_lossy(&out.stderr);
    let rel = file.strip_prefix(&*d).unwrap();
    assert!(!out.status.success(), "a planted edit passed the check");
    assert!(
        err.contains(s(rel)),
        "the error names {}: {err}",
        rel.display()
    );
    assert!(tables(&["write"], &d).status.success());
    assert_eq!(std::fs::read_to_string(&file).unwrap(), text);
    assert!(tables(&["write", "--check"], &d).status.success());
}

#[test]
fn a_changed_score_file_makes_its_tables_stale() {
    let d = scratch_copy("tables_scores");
    let (_, spec, _) = blocks(&d)
        .into_iter()
        .find(|b| b.1.starts_with("methods "))
        .expect("a methods table");
    let (scene, preset) = (
        option(&spec, "scene").unwrap(),
        option(&spec, "preset").unwrap(),
    );
    let path = d.join(format!("pipelines/results/{scene}/{preset}.json"));
    let mut r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let method = r["runs"]
        .as_object()
        .unwrap()
        .keys()
        .next()
        .unwrap()
        .clone();
    let v = r["runs"][&method][0]["psnr"][0].as_f64().unwrap();
    r["runs"][&method][0]["psnr"][0] = serde_json::json!(v + 0.5);
    std::fs::write(&path, serde_json::to_string(&r).unwrap()).unwrap();
    let out = tables(&["write", "--check"], &d);
    assert!(
        !out.status.success(),
        "a changed score file passed the check"
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("stale"));
}

#[test]
fn a_block_naming_a_missing_score_file_is_an_error() {
    let d = scratch_copy("tables_missing");
    let readme = d.join("README.md");
    let text = std::fs::read_to_string(&readme).unwrap();
    std::fs::write(
        &readme,
        format!("{text}\n<!-- table: methods scene=nowhere preset=cpu -->\n<!-- /table -->\n"),
    )
    .unwrap();
    let out = tables(&["write", "--check"], &d);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("README.md:") && err.contains("pipelines/results/nowhere/cpu.json"),
        "{err}"
    );
}
