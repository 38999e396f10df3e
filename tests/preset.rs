//! The `tiny` preset, what the tests and a first look use, trains every method on the
//! embedded scene without collapsing: each run ends with the collapse guard silent, no
//! step skipped, and a validation PSNR 3 dB above the background-only one at every scale.
//! Seeds 0 and 1 are the two that collapsed with the old preset (`scale_raw` and NeRF);
//! seed 2 and the forward-facing scene were measured too (docs/robustness.md, "Every
//! preset trains every method"), not run here for time.

mod common;
use common::{ok, prep_embedded, s, temp_dir, tiny_train_args};

#[test]
fn tiny_trains_every_method_on_checkers_with_seeds_0_and_1() {
    let dir = temp_dir("tiny-every-method");
    let (data, prep) = (dir.join("data"), dir.join("prep"));
    ok(
        env!("CARGO_BIN_EXE_synth"),
        &["--scene", "checkers", "--out", s(&data)],
    );
    prep_embedded(&data, &prep);
    let methods = ["nerf", "scale_raw", "scale_pe", "scale_log", "mipnerf"];
    for method in methods {
        for seed in ["0", "1"] {
            let out = dir.join(format!("{method}-{seed}"));
            let args = tiny_train_args(&prep, &out, method, &["--seed", seed]);
            ok(env!("CARGO_BIN_EXE_train"), &args);
            let text = std::fs::read_to_string(out.join("train_summary.json")).unwrap();
            let v: serde_json::Value = serde_json::from_str(&text).unwrap();
            let run = format!("{method} seed {seed}");
            assert_eq!(v["collapsed"], false, "{run}");
            assert_eq!(v["skipped_steps"], 0, "{run}");
            let val = v["val_psnr"].as_array().unwrap();
            let bg = v["background_psnr"].as_array().unwrap();
            assert_eq!(val.len(), 4, "{run}");
            for (l, (p, b)) in val.iter().zip(bg).enumerate() {
                let (p, b) = (p.as_f64().unwrap(), b.as_f64().unwrap());
                assert!(
                    p > b + 3.0,
                    "{run}: level {l} PSNR {p:.2} vs background {b:.2}"
                );
            }
        }
    }
}
