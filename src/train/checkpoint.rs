//! Checkpoints: weights, optimiser state, config and iteration in one `.npz`.
//!
//! numpy opens it unchanged: `np.load("ckpt.npz")` lists `mlp0.layer0.weight`, …
//! (`mlp0` = coarse or shared MLP, `mlp1` = fine MLP), `adam.mlp0.m.<param>`,
//! `adam.mlp0.v.<param>`, and `meta`, the UTF-8 JSON of [`CheckpointMeta`] as uint8.
//! Written to a temporary name and renamed, so a crash mid-write leaves the previous
//! checkpoint intact.

use anyhow::{bail, Context, Result};
use ndarray::Array1;
use ndarray_npy::{NpzReader, NpzWriter};
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use crate::config::PresetConfig;
use crate::field::networks::Networks;
use crate::method::Method;
use crate::ray::occupancy::OccupancyGrid;
use crate::train::optim::Adam;

/// 2: the method is stored resolved (a [`Method`]), and method and preset as trained
/// (after command-line overrides).
pub const CHECKPOINT_VERSION: u32 = 2;

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct CheckpointMeta {
    pub format_version: u32,
    /// The method as trained (after overrides): what `render` uses.
    pub method: Method,
    /// The preset as trained (after overrides).
    pub preset: PresetConfig,
    pub scene: String,
    /// Iterations completed.
    pub iteration: usize,
    /// Training wall-clock seconds so far (summed over resumed runs).
    pub elapsed_seconds: f64,
    /// Steps skipped because the loss or a gradient was not finite.
    pub skipped_steps: usize,
    /// Adam update counts, one per optimiser.
    pub adam_steps: Vec<u64>,
    /// Parameter names and sizes per MLP, for validation on load.
    pub params: Vec<Vec<(String, usize)>>,
}

/// Refuses to write non-finite weights: a NaN checkpoint would cost a day to discover.
pub fn check_finite(nets: &mut Networks) -> Result<()> {
    for (k, m) in nets.mlps_mut().into_iter().enumerate() {
        for (name, p) in m.params_mut() {
            if p.read().iter().any(|v| !v.is_finite()) {
                bail!("parameter mlp{k}.{name} is not finite: refusing to write a checkpoint");
            }
        }
    }
    Ok(())
}

pub fn save(path: &Path, meta: &CheckpointMeta, nets: &mut Networks, opts: &[Adam]) -> Result<()> {
    check_finite(nets)?;
    crate::io::write_atomic(path, |tmp| {
        let f = File::create(tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
        let mut npz = NpzWriter::new(std::io::BufWriter::new(f));
        let meta_bytes = serde_json::to_vec(meta)?;
        npz.add_array("meta.npy", &Array1::from(meta_bytes))?;
        for (k, m) in nets.mlps_mut().into_iter().enumerate() {
            for (i, (name, p)) in m.params_mut().into_iter().enumerate() {
                npz.add_array(format!("mlp{k}.{name}.npy"), &Array1::from(p.read()))?;
                npz.add_array(
                    format!("adam.mlp{k}.m.{name}.npy"),
                    &Array1::from(opts[k].m[i].clone()),
                )?;
                npz.add_array(
                    format!("adam.mlp{k}.v.{name}.npy"),
                    &Array1::from(opts[k].v[i].clone()),
                )?;
            }
        }
        if let Some(grid) = &nets.occupancy {
            npz.add_array(OCCUPANCY_ENTRY, &Array1::from(grid.to_bytes()))?;
        }
        npz.finish()
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        Ok(())
    })
}

fn open(path: &Path) -> Result<NpzReader<File>> {
    let f =
        File::open(path).with_context(|| format!("cannot open checkpoint {}", path.display()))?;
    NpzReader::new(f).with_context(|| {
        format!(
            "{}: not a readable checkpoint (truncated or corrupt .npz)",
            path.display()
        )
    })
}

/// Reads only the metadata of a checkpoint.
pub fn read_meta(path: &Path) -> Result<CheckpointMeta> {
    let mut npz = open(path)?;
    let bytes: Array1<u8> = npz.by_name("meta.npy").with_context(|| {
        format!(
            "{}: no readable 'meta' entry (truncated or not a msnerf checkpoint)",
            path.display()
        )
    })?;
    let meta: CheckpointMeta = serde_json::from_slice(bytes.as_slice().unwrap_or(&[]))
        .with_context(|| format!("{}: malformed checkpoint metadata", path.display()))?;
    if meta.format_version != CHECKPOINT_VERSION {
        bail!(
            "{}: checkpoint format {}, expected {}",
            path.display(),
            meta.format_version,
            CHECKPOINT_VERSION
        );
    }
    Ok(meta)
}

/// Checks that a checkpoint belongs to this method and preset, naming both when not.
pub fn check_compatible(
    path: &Path,
    meta: &CheckpointMeta,
    method: &Method,
    preset: &PresetConfig,
) -> Result<()> {
    if meta.method.name != method.name || meta.preset.name != preset.name {
        bail!(
            "{}: checkpoint of method '{}' with preset '{}' \
             cannot be loaded as method '{}' with preset '{}'",
            path.display(),
            meta.method.name,
            meta.preset.name,
            method.name,
            preset.name
        );
    }
    if meta.method != *method
        || meta.preset.model != preset.model
        || meta.preset.occupancy != preset.occupancy
    {
        bail!(
            "{}: checkpoint of method '{}' / preset '{}' \
             was made with a different configuration of them (edited pipelines/ file?)",
            path.display(),
            meta.method.name,
            meta.preset.name
        );
    }
    Ok(())
}

/// Loads weights (and, if `opts` is given, Adam moments) into networks built for the
/// same method and preset.
pub fn load_into(
    path: &Path,
    meta: &CheckpointMeta,
    nets: &mut Networks,
    opts: Option<&mut [Adam]>,
) -> Result<()> {
    let layout = nets.param_layout();
    if layout != meta.params {
        bail!(
            "{}: parameter layout differs from the network built for method '{}' / preset '{}'",
            path.display(),
            meta.method.name,
            meta.preset.name
        );
    }
    let mut npz = open(path)?;
    let mut read = |name: String, len: usize, value: Value| -> Result<Vec<f32>> {
        let a: Array1<f32> = npz
            .by_name(&format!("{name}.npy"))
            .with_context(|| format!("{}: entry '{name}' missing or truncated", path.display()))?;
        if a.len() != len {
            bail!(
                "{}: entry '{name}' has {} values, expected {len}",
                path.display(),
                a.len()
            );
        }
        let a = a.into_raw_vec();
        check_values(path, &name, &a, value)?;
        Ok(a)
    };
    let mut opts = opts;
    for (k, m) in nets.mlps_mut().into_iter().enumerate() {
        for (i, (name, p)) in m.params_mut().into_iter().enumerate() {
            let w = read(format!("mlp{k}.{name}"), p.len(), Value::Finite)?;
            p.write(&w);
            if let Some(o) = opts.as_deref_mut() {
                o[k].m[i] = read(format!("adam.mlp{k}.m.{name}"), p.len(), Value::Finite)?;
                o[k].v[i] = read(format!("adam.mlp{k}.v.{name}"), p.len(), Value::NonNegative)?;
                o[k].step = meta.adam_steps[k];
            }
        }
    }
    if meta.preset.occupancy.is_some() {
        let bytes: Array1<u8> = npz.by_name(OCCUPANCY_ENTRY).with_context(|| {
            format!(
                "{}: entry '{OCCUPANCY_ENTRY}' missing or truncated (the preset has an \
                 [occupancy] table)",
                path.display()
            )
        })?;
        let grid = OccupancyGrid::from_bytes(bytes.as_slice().unwrap_or(&[]))
            .with_context(|| format!("{}: entry '{OCCUPANCY_ENTRY}'", path.display()))?;
        nets.occupancy = Some(Arc::new(grid));
    }
    Ok(())
}

/// The occupancy grid's entry (`OccupancyGrid::to_bytes`, uint8), when the preset has one.
const OCCUPANCY_ENTRY: &str = "occupancy.npy";

/// What an entry's values must be: weights and first moments finite, Adam's second
/// moments (running means of squared gradients) finite and >= 0.
#[derive(Clone, Copy)]
enum Value {
    Finite,
    NonNegative,
}

/// Guard `checkpoint_values`: a checkpoint whose weights hold a NaN renders NaN or
/// garbage without a word, so it is refused on load, naming the entry and the first bad
/// value.
fn check_values(path: &Path, name: &str, values: &[f32], want: Value) -> Result<()> {
    let ok = |v: f32| match want {
        Value::Finite => v.is_finite(),
        Value::NonNegative => v.is_finite() && v >= 0.0,
    };
    if let Some(i) = values.iter().position(|&v| !ok(v)) {
        bail!(
            "{}: entry '{name}' value {i} of {} is {}, expected {} \
             (a corrupt checkpoint or a diverged run: retrain, or resume from an earlier copy)",
            path.display(),
            values.len(),
            values[i],
            match want {
                Value::Finite => "a finite number",
                Value::NonNegative => "a finite number >= 0",
            }
        );
    }
    Ok(())
}

/// Loads a checkpoint into freshly built networks; returns them with its metadata.
pub fn load_networks(path: &Path) -> Result<(Networks, CheckpointMeta)> {
    let meta = read_meta(path)?;
    let mut nets = meta
        .method
        .build_networks(&meta.preset.model, meta.preset.train.seed)?;
    load_into(path, &meta, &mut nets, None)?;
    Ok((nets, meta))
}
