//! The method layer: every shipped method file resolves to the parts its reference
//! defines (docs/methods.md; the study for the footprint inputs), fields that do not
//! apply to a method are errors, and a new method made of existing parts needs one
//! `.toml` and nothing else — trained, rendered and scored here through the binaries.

use std::path::Path;

use msnerf::config::{load_preset, DensityActivation, Init, ModelConfig, PresetConfig};
use msnerf::field::SampleGeometry;
use msnerf::method::{Method, NetworkLayout, PositionEncoding, Sampler, ScaleInput};
use msnerf::train::checkpoint::{self, CheckpointMeta};
use msnerf::train::trainer::Trainer;

mod common;
use common::{ok, s, temp_dir};

fn method(name: &str, preset: &str) -> Method {
    Method::load(name, &load_preset(preset).unwrap()).unwrap()
}

/// The same length and the same bits, element by element (−0 ≠ +0, NaN = NaN of its bits).
fn same_bits(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(a, b)| a.to_bits() == b.to_bits())
}

#[test]
fn shipped_methods_resolve_to_their_references_parts() {
    let nerf = method("nerf", "cpu");
    assert_eq!(nerf.position, PositionEncoding::Pe { bands: 10 });
    assert_eq!(nerf.scale, ScaleInput::None);
    assert_eq!(nerf.networks, NetworkLayout::CoarseFine);
    assert_eq!(
        nerf.sampler,
        Sampler::Points {
            merge: true,
            padding: 1e-5
        }
    );
    assert_eq!(nerf.density.activation, DensityActivation::Relu);
    // NeRF's fine pass evaluates the coarse points again, merged with the fine ones.
    assert_eq!(nerf.evals_per_ray(), (16, 32));
    assert_eq!(nerf.position_features(), 63);

    let raw = method("scale_raw", "cpu");
    assert_eq!(raw.scale, ScaleInput::Raw { multiplier: 1.0 });
    assert_eq!(raw.position_features(), 64);
    let pe = method("scale_pe", "cpu");
    assert_eq!(
        pe.scale,
        ScaleInput::Pe {
            bands: 4,
            multiplier: 1.0
        }
    );
    assert_eq!(pe.position_features(), 71);
    for m in [&raw, &pe] {
        let same_as_nerf = (m.position, m.networks, m.sampler, m.density, m.loss);
        assert_eq!(
            same_as_nerf,
            (
                nerf.position,
                nerf.networks,
                nerf.sampler,
                nerf.density,
                nerf.loss
            )
        );
    }

    let mip = method("mipnerf", "paper");
    assert_eq!(mip.position, PositionEncoding::Ipe { degrees: 16 });
    assert_eq!(mip.networks, NetworkLayout::Shared);
    assert_eq!(
        mip.sampler,
        Sampler::Intervals {
            blur: true,
            padding: 0.01
        }
    );
    assert_eq!(
        (mip.density.activation, mip.density.bias),
        (DensityActivation::Softplus, -1.0)
    );
    assert!(mip.loss.area_weighted && mip.coarse_loss_weight() == 0.1);
    assert_eq!(mip.position_features(), 96);
    // The paper preset gives Mip-NeRF its own 128 + 128 intervals (NeRF: 64 + 128 points).
    assert_eq!(mip.evals_per_ray(), (128, 128));
    assert_eq!(method("nerf", "paper").evals_per_ray(), (64, 192));
    assert_eq!(mip.ray_weight(16.0), 16.0);
    assert_eq!(nerf.ray_weight(16.0), 1.0);
}

/// Writes `base` (a shipped method file) with `edit` applied to its text, then resolves it.
fn resolve_edited(base: &str, edit: impl Fn(String) -> String, dir: &Path) -> String {
    let text = std::fs::read_to_string(format!("pipelines/methods/{base}.toml")).unwrap();
    let path = dir.join(format!("{base}-edited.toml"));
    std::fs::write(&path, edit(text)).unwrap();
    match Method::load(s(&path), &load_preset("cpu").unwrap()) {
        Ok(m) => panic!("{base}: edited method should be refused, resolved to {m:?}"),
        Err(e) => format!("{e:#}"),
    }
}

#[test]
fn fields_that_do_not_apply_or_combinations_that_cannot_work_are_errors() {
    let dir = temp_dir("edited");
    let add = |line: &'static str| move |t: String| format!("{t}\n{line}\n");
    type Edit = Box<dyn Fn(String) -> String>;
    let cases: Vec<(&str, Edit, &str)> = vec![
        (
            "nerf",
            Box::new(add("resample_blur = true")),
            "resample_blur does not apply",
        ),
        (
            "mipnerf",
            Box::new(add("merge_coarse_samples = true")),
            "merge_coarse_samples does not apply",
        ),
        (
            "nerf",
            Box::new(add("scale_bands = 4")),
            "does not apply to scale_input = \"none\"",
        ),
        (
            "scale_raw",
            Box::new(add("scale_bands = 4")),
            "scale_bands does not apply",
        ),
        (
            "scale_pe",
            Box::new(|t: String| t.replace("scale_bands = 4", "")),
            "needs scale_bands",
        ),
        (
            "nerf",
            Box::new(|t: String| t.replace("merge_coarse_samples = true", "")),
            "needs merge_coarse_samples",
        ),
        (
            "mipnerf",
            Box::new(|t: String| {
                t.replace("sampler = \"intervals\"", "sampler = \"points\"")
                    .replace("resample_blur = true", "merge_coarse_samples = true")
            }),
            "the integrated encoding needs intervals",
        ),
        (
            "nerf",
            Box::new(|t: String| t.replace("sampler = \"points\"", "")),
            "sampler",
        ),
    ];
    for (base, edit, expect) in cases {
        let err = resolve_edited(base, edit, &dir);
        assert!(
            err.contains(expect),
            "{base}: expected {expect:?} in: {err}"
        );
        assert!(
            err.contains("-edited.toml"),
            "{base}: the error names the file: {err}"
        );
    }
}

#[test]
fn any_position_feature_width_builds_a_network() {
    // 3 + 6·9 = 57 position features, a width none of the shipped methods has: network
    // widths are run-time values, so the method resolves and its networks run.
    let dir = temp_dir("bands9");
    let text = std::fs::read_to_string("pipelines/methods/nerf.toml").unwrap();
    let path = dir.join("nerf9.toml");
    std::fs::write(
        &path,
        text.replace("position_bands = 10", "position_bands = 9"),
    )
    .unwrap();
    let preset = load_preset("tiny").unwrap();
    let m = Method::load(s(&path), &preset).unwrap();
    assert_eq!(m.position_features(), 57);
    let nets = m.build_networks(&preset.model, 1).unwrap();
    // The field encodes 57 features a sample and its network takes them.
    let table = msnerf::stages::bench::synthetic_rays(2, 1);
    let batch = msnerf::ray::batch::RayBatch::slice(&table, 0..2);
    let samples = m.coarse_samples(&batch, Some(1));
    let n = 2 * samples.evals_per_ray();
    let (sigma, rgb) = nets.coarse.forward(SampleGeometry::new(&batch, &samples));
    assert!(sigma.len() == n && rgb.len() == 3 * n);
    assert!(sigma.iter().chain(&rgb).all(|v| v.is_finite()));
}

#[test]
fn a_fifth_method_from_one_toml_trains_renders_and_scores() {
    let file =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/methods/ipe_two_networks.toml");
    let m = Method::load(s(&file), &load_preset("tiny").unwrap()).unwrap();
    assert_eq!(m.networks, NetworkLayout::CoarseFine);
    assert!(matches!(m.position, PositionEncoding::Ipe { degrees: 16 }));
    assert!(matches!(m.sampler, Sampler::Intervals { .. }));

    let dir = temp_dir("fifth");
    let (prep, run) = (common::tiny_scene(&dir, 32, [16, 2, 1], 4), dir.join("run"));
    let train = [
        "--prep",
        s(&prep),
        "--out",
        s(&run),
        "--method",
        s(&file),
        "--preset",
        "tiny",
    ];
    ok(
        env!("CARGO_BIN_EXE_train"),
        &[&train[..], &["--no-progress"]].concat(),
    );

    let log = msnerf::io::train_log::TrainLog::read(&run.join("train_log.csv")).unwrap();
    let vals: Vec<f64> = log
        .validations()
        .map(|(_, v)| v.iter().sum::<f64>() / v.len() as f64)
        .collect();
    let (first, last) = (vals[0], *vals.last().unwrap());
    assert!(
        last >= first + 3.0,
        "validation PSNR rose only from {first:.2} to {last:.2} dB"
    );
    // Two networks in the checkpoint, and the method recorded as resolved.
    let (mut nets, meta) =
        msnerf::train::checkpoint::load_networks(&run.join("checkpoint.npz")).unwrap();
    assert_eq!(nets.mlps_mut().len(), 2);
    assert_eq!(meta.method, m);

    let (render, test) = (run.join("render"), prep.join("test"));
    common::render(&run, &test, &render);
    ok(
        env!("CARGO_BIN_EXE_score"),
        &[
            "--prep",
            s(&prep.join("test")),
            "--render",
            s(&render),
            "--out",
            s(&run),
        ],
    );
    assert!(run.join("scores.json").is_file());
}

#[test]
fn the_study_preset_is_the_cpu_preset_trained_four_times_longer() {
    // The study preset's search (docs/zoo.md) changed one thing only, the iteration count: the study's
    // effect is then measured against the quick default with nothing else moved.
    let study = load_preset("study").unwrap();
    let mut cpu = load_preset("cpu").unwrap();
    assert_eq!(study.train.iterations, 4 * cpu.train.iterations);
    cpu.name = study.name.clone();
    cpu.train.iterations = study.train.iterations;
    // What a sweep asks a scheduler for is not how it trains: the longer run asks for more
    // minutes.
    assert!(study.resources.minutes > cpu.resources.minutes);
    cpu.resources = study.resources.clone();
    assert_eq!(study, cpu);
}

#[test]
fn a_preset_can_train_each_method_with_its_own_recipe() {
    let own = load_preset("cpu_own").unwrap();
    let base = load_preset("cpu").unwrap();
    let nerf = own.for_method("nerf");
    assert_eq!(
        (nerf.train.lr_init, nerf.train.safeguards.precrop_iters),
        (5e-4, 500)
    );
    let mip = own.for_method("mipnerf");
    assert_eq!((mip.train.lr_init, mip.train.lr_final), (5e-4, 5e-6));
    assert_eq!(
        (
            mip.train.safeguards.lr_warmup_steps,
            mip.train.safeguards.lr_warmup_mult
        ),
        (2500, 0.01)
    );
    assert_eq!(mip.train.safeguards.precrop_iters, 0);
    // Each its authors' initialisation: nerf-pytorch keeps PyTorch's default Linear init,
    // google/mipnerf draws Glorot-uniform weights and zero biases.
    assert_eq!(nerf.model.init().unwrap(), Init::PyTorch);
    assert_eq!(mip.model.init().unwrap(), Init::Glorot);
    let biases_zero = |p: &PresetConfig, name: &str| {
        let mut nets = method(name, "cpu_own")
            .build_networks(&p.model, p.train.seed)
            .unwrap();
        let mut params = nets.coarse.params_mut();
        let biases = params.iter_mut().filter(|(n, _)| n.ends_with(".bias"));
        biases
            .map(|(_, b)| b.read())
            .all(|b| b.iter().all(|&v| v == 0.0))
    };
    assert!(biases_zero(&mip, "mipnerf") && !biases_zero(&nerf, "nerf"));
    // The budget is the shared one; what a checkpoint records has no override table left.
    for p in [&nerf, &mip] {
        let model = ModelConfig {
            init: base.model.init.clone(),
            ..p.model.clone()
        };
        assert_eq!(
            (&model, &p.sampling, p.train.iterations, p.train.batch_rays),
            (
                &base.model,
                &base.sampling,
                base.train.iterations,
                base.train.batch_rays
            )
        );
        assert!(p.methods.is_empty());
    }
    // A method the preset does not name trains with its shared settings.
    let other = own.for_method("ipe_two_networks");
    assert_eq!(
        (
            other.train.lr_init,
            other.train.safeguards.clone(),
            other.model.clone()
        ),
        (
            own.train.lr_init,
            own.train.safeguards.clone(),
            own.model.clone()
        )
    );
}

#[test]
fn the_checkpoint_records_the_initialisation_and_resume_holds_to_it() {
    // The effective preset of Mip-NeRF under cpu_own, as `train` stores it, says "glorot";
    // rendering builds the networks from it, and resuming under another init is refused.
    let own = load_preset("cpu_own").unwrap();
    let m = method("mipnerf", "cpu_own");
    let mip = own.for_method("mipnerf");
    let mut t = Trainer::new(m.clone(), mip.clone(), Some(1.0)).unwrap();
    let meta = CheckpointMeta {
        format_version: checkpoint::CHECKPOINT_VERSION,
        method: m.clone(),
        preset: mip.clone(),
        scene: "none".into(),
        iteration: 0,
        elapsed_seconds: 0.0,
        skipped_steps: 0,
        adam_steps: t.opts.iter().map(|o| o.step).collect(),
        params: t.nets.param_layout(),
    };
    let path = temp_dir("init_ckpt").join("checkpoint.npz");
    checkpoint::save(&path, &meta, &mut t.nets, &t.opts).unwrap();
    let (mut nets, read) = checkpoint::load_networks(&path).unwrap();
    assert_eq!(read.preset.model.init, "glorot");
    assert_eq!(read, meta);
    let weights = |n: &mut Box<dyn msnerf::field::Field>| -> Vec<Vec<f32>> {
        n.params_mut().iter().map(|(_, p)| p.read()).collect()
    };
    assert_eq!(weights(&mut nets.coarse), weights(&mut t.nets.coarse));
    checkpoint::check_compatible(&path, &read, &m, &mip).unwrap();
    let mut pytorch = mip.clone();
    pytorch.model.init = "pytorch".into();
    let err = checkpoint::check_compatible(&path, &read, &m, &pytorch).unwrap_err();
    assert!(
        format!("{err:#}").contains("different configuration"),
        "{err:#}"
    );
}

#[test]
fn position_rows_of_any_range_are_the_bits_of_the_whole_pass() {
    // Rendering encodes the network's rows block by block (`Encoding::position_rows`) instead
    // of the whole pass at once (`Encoding::features`): every range, whether it starts
    // mid-ray, mid-encoder-block or straddles rays, must give the same bits as those rows of
    // the whole pass. The paper preset's rays (64, 192 and 128 samples) straddle ranges of
    // 96 rows; 5 and 37 start mid-block.
    use msnerf::ray::batch::RayBatch;
    use msnerf::stages::bench::synthetic_rays;
    for preset in ["cpu", "paper"] {
        for name in ["nerf", "scale_raw", "scale_pe", "scale_log", "mipnerf"] {
            let m = method(name, preset);
            let table = synthetic_rays(7, 3);
            let batch = RayBatch::slice(&table, 0..7);
            let coarse = m.coarse_samples(&batch, Some(1));
            let weights: Vec<f32> = (0..7 * coarse.evals_per_ray())
                .map(|i| 0.1 + (i % 5) as f32)
                .collect();
            let fine = m.fine_samples(&batch, &coarse, &weights, Some(2));
            for samples in [&coarse, &fine] {
                let at = SampleGeometry::new(&batch, samples);
                let (x, d, n) = m.encoding().features(at);
                let in_f = m.position_features();
                let views = m.encoding().view_features(at);
                assert!(views.rows == d.rows && views.repeat == d.repeat);
                for step in [96, 5, 37, n] {
                    let mut got = vec![f32::NAN; n * in_f];
                    for r0 in (0..n).step_by(step) {
                        let rows = r0..(r0 + step).min(n);
                        m.encoding().position_rows(
                            at,
                            rows.clone(),
                            &mut got[r0 * in_f..rows.end * in_f],
                        );
                    }
                    assert!(
                        same_bits(&got, &x),
                        "{name} / {preset}: ranges of {step} rows differ"
                    );
                }
            }
        }
    }
}

#[test]
fn view_features_are_each_rays_own_encoding_in_batches_of_any_length() {
    // The view directions go to the batched encoder many rays a call; each ray's row must
    // be the positional encoding of that ray's own direction, in every call (150 rays: two
    // whole calls and a partial one; 1 ray: a partial call alone).
    use msnerf::field::encoding::{pe_width, positional_encoding};
    use msnerf::method::DIRECTION_BANDS;
    use msnerf::ray::batch::RayBatch;
    use msnerf::stages::bench::synthetic_rays;
    let m = method("nerf", "cpu");
    for rays in [150, 1] {
        let table = synthetic_rays(rays, 5);
        let batch = RayBatch::slice(&table, 0..rays);
        let samples = m.coarse_samples(&batch, Some(3));
        let views = m
            .encoding()
            .view_features(SampleGeometry::new(&batch, &samples));
        let w = pe_width(DIRECTION_BANDS);
        assert_eq!(views.rows.len(), rays * w);
        assert_eq!(views.repeat, samples.evals_per_ray());
        for r in 0..rays {
            let mut want = vec![0f32; w];
            positional_encoding(batch.viewdir(r), DIRECTION_BANDS, &mut want);
            let got = &views.rows[r * w..(r + 1) * w];
            assert!(
                same_bits(got, &want),
                "ray {r} of {rays}: {got:?} != {want:?}"
            );
        }
    }
}

#[test]
fn the_sampler_is_chosen_apart_from_the_encoding_pe_of_intervals_encodes_midpoints() {
    // scale_pe with Mip-NeRF's sampler: its PE and footprint features of interval k are
    // those of a point at the interval's midpoint, and the identity columns are that
    // point, o + t·d, computed here in f64.
    let dir = temp_dir("pe_intervals");
    let text = std::fs::read_to_string("pipelines/methods/scale_pe.toml").unwrap();
    let path = dir.join("scale_pe_intervals.toml");
    let edited = text
        .replace("sampler = \"points\"", "sampler = \"intervals\"")
        .replace("merge_coarse_samples = true", "resample_blur = true");
    std::fs::write(&path, edited).unwrap();
    let preset = load_preset("cpu").unwrap();
    let m = Method::load(s(&path), &preset).unwrap();
    assert!(matches!(m.sampler, Sampler::Intervals { blur: true, .. }));
    assert_eq!(m.position, PositionEncoding::Pe { bands: 10 });

    let mut table = msnerf::data::manifest::RayTable::default();
    for r in 0..3 {
        let d = [0.1 * r as f32 - 0.1, 0.05 * r as f32, -1.0];
        table.origins.push([0.3, -0.2 + 0.1 * r as f32, 4.0]);
        table.directions.push(d);
        table.footprint.push([0.0, 1.0 / (100.0 * (1 + r) as f32)]);
        table
            .radius
            .push(1.0 / (3f32.sqrt() * 100.0 * (1 + r) as f32));
        table.near.push(2.0);
        table.far.push(6.0);
        table.level.push(r as u8);
    }
    let batch = msnerf::ray::batch::RayBatch::slice(&table, 0..3);
    let fenceposts = [2.0f32, 2.37, 3.1, 4.55, 5.9];
    let intervals = msnerf::ray::sampling::Samples {
        per_ray: fenceposts.len(),
        t: fenceposts.repeat(3),
        spacing: msnerf::ray::volume::Spacing::Intervals,
    };
    let mids: Vec<f32> = fenceposts.windows(2).map(|w| 0.5 * (w[0] + w[1])).collect();
    let points = msnerf::ray::sampling::Samples {
        per_ray: mids.len(),
        t: mids.repeat(3),
        spacing: msnerf::ray::volume::Spacing::Points,
    };
    let enc = m.encoding();
    let (xi, _, ni) = enc.features(SampleGeometry::new(&batch, &intervals));
    let (xp, _, np) = enc.features(SampleGeometry::new(&batch, &points));
    assert_eq!((ni, np), (3 * mids.len(), 3 * mids.len()));
    assert!(
        same_bits(&xi, &xp),
        "interval features differ from midpoint features"
    );
    let w = m.position_features();
    for r in 0..3 {
        let (o, d) = (table.origins[r], table.directions[r]);
        for (k, &t) in mids.iter().enumerate() {
            let row = &xi[(r * mids.len() + k) * w..][..3];
            for c in 0..3 {
                let want = o[c] as f64
                    + 0.5 * (fenceposts[k] as f64 + fenceposts[k + 1] as f64) * d[c] as f64;
                assert!(
                    (row[c] as f64 - want).abs() <= 1e-5 * (1.0 + want.abs()),
                    "ray {r} interval {k} (midpoint {t}): identity {} vs {want}",
                    row[c]
                );
            }
        }
    }
}
