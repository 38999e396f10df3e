//! Scene configs (`pipelines/scenes/*.toml`): where the data is, its layout, background
//! and ray bounds; for procedural scenes the description `synth` renders.

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

use super::check::{self, Origin};
use super::parse;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Background {
    /// Composite RGBA images over white (Blender objects).
    White,
    /// Composite over black.
    Black,
    /// Images carry no alpha (forward-facing captures): use RGB as is.
    None,
}

impl Background {
    /// The background colour for compositing, if any.
    pub fn colour(self) -> Option<f32> {
        match self {
            Background::White => Some(1.0),
            Background::Black => Some(0.0),
            Background::None => None,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SceneKind {
    /// Rendered by `synth` into the nerf_synthetic layout.
    Synthetic,
    /// A real nerf_synthetic (Blender) dataset on disk.
    Blender,
    /// A real LLFF forward-facing capture on disk (`poses_bounds.npy` + `images/`).
    Llff,
}

/// The on-disk layout of a scene's dataset.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DatasetFormat {
    /// `transforms_{split}.json` + RGBA PNGs (nerf_synthetic).
    #[default]
    Blender,
    /// `poses_bounds.npy` + `images/` (`images_N/`), LLFF.
    Llff,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneConfig {
    pub name: String,
    pub kind: SceneKind,
    /// Dataset directory for `blender` scenes (relative to the repository root).
    #[serde(default)]
    pub data: Option<String>,
    pub background: Background,
    /// Ray bounds in camera depth (t along the unnormalised direction).
    pub near: f32,
    pub far: f32,
    /// Dataset layout of a `synthetic` scene (what `synth` writes); `llff` scenes are LLFF
    /// and `blender` scenes Blender whatever this says (a contradiction is an error).
    #[serde(default)]
    pub format: Option<DatasetFormat>,
    /// The scene is forward-facing: rays are mapped to NDC (LLFF layout only).
    #[serde(default)]
    pub forward_facing: bool,
    /// LLFF: the images used are 1/factor of the originals (`images_<factor>/`, or
    /// `images/` shrunk at load). Default 4, as Mip-NeRF's LLFF config.
    #[serde(default)]
    pub factor: Option<u32>,
    /// Only these views of the test split are prepared (indices into its frames, in the
    /// order given): a fixed subset keeps scoring big images affordable, the same for
    /// every method.
    #[serde(default)]
    pub test_views: Option<Vec<usize>>,
    /// Procedural description, read by `synth` (only for `synthetic` scenes).
    #[serde(default)]
    pub synth: Option<toml::Value>,
}

impl SceneConfig {
    /// The layout of the scene's dataset on disk.
    pub fn format(&self) -> DatasetFormat {
        match self.kind {
            SceneKind::Llff => DatasetFormat::Llff,
            SceneKind::Blender => DatasetFormat::Blender,
            SceneKind::Synthetic => self.format.unwrap_or_default(),
        }
    }
}

impl SceneConfig {
    /// The scene `prep` uses for a dataset given without a scene config: the references'
    /// conventions for the layout found in `dir` (Blender: white background, near 2,
    /// far 6; LLFF: NDC rays, `images_4/`, no background), and a line saying which.
    pub fn defaults_for(dir: &Path) -> Result<(Self, String)> {
        let name = dir
            .file_name()
            .map_or("scene".into(), |n| n.to_string_lossy().to_string());
        let blender = dir.join("transforms_train.json").is_file();
        let llff = dir.join("poses_bounds.npy").is_file();
        let scene = |kind, background, near, far, forward_facing, factor| SceneConfig {
            name: name.clone(),
            kind,
            data: Some(dir.display().to_string()),
            background,
            near,
            far,
            format: None,
            forward_facing,
            factor,
            test_views: None,
            synth: None,
        };
        Ok(match (blender, llff) {
            (true, false) => (
                scene(SceneKind::Blender, Background::White, 2.0, 6.0, false, None),
                "a Blender dataset: using the Blender defaults (background white, near 2, far 6)"
                    .into(),
            ),
            (false, true) => (
                scene(SceneKind::Llff, Background::None, 0.0, 1.0, true, Some(4)),
                "an LLFF capture: using the LLFF defaults (NDC rays, images_4/, no background)"
                    .into(),
            ),
            (true, true) => bail!(
                "{}: holds both transforms_train.json and poses_bounds.npy: pass --scene",
                dir.display()
            ),
            (false, false) => bail!(
                "{}: neither a Blender dataset (transforms_train.json) nor an LLFF capture \
                 (poses_bounds.npy); pass --data DIR of one, or --scene",
                dir.display()
            ),
        })
    }
}

/// Largest ray bound accepted (world units, or NDC t).
pub const MAX_DEPTH: f32 = 1e6;

/// Reads a scene by name or path and checks it.
pub fn load_scene(name_or_path: &str) -> Result<SceneConfig> {
    let (source, scene): (String, SceneConfig) = parse("scenes", name_or_path)?;
    let origin = Origin::File(&source);
    check::real(origin, "near", scene.near, 0.0, MAX_DEPTH)?;
    check::real(origin, "far", scene.far, 0.0, MAX_DEPTH)?;
    if scene.far <= scene.near {
        bail!(
            "{source}: near = {} and far = {}: expected near < far",
            scene.near,
            scene.far
        );
    }
    if scene.kind == SceneKind::Synthetic && scene.synth.is_none() {
        bail!("{source}: a synthetic scene needs a [synth] table");
    }
    if let Some(f) = scene.format {
        if scene.kind != SceneKind::Synthetic && f != scene.format() {
            bail!(
                "{source}: format = \"{}\" contradicts kind = \"{}\" \
                 (format is only for synthetic scenes)",
                format!("{f:?}").to_lowercase(),
                format!("{:?}", scene.kind).to_lowercase()
            );
        }
    }
    if scene.forward_facing && scene.format() != DatasetFormat::Llff {
        bail!(
            "{source}: forward_facing = true needs the LLFF layout \
             (kind = \"llff\", or format = \"llff\" for a synthetic scene)"
        );
    }
    if scene.factor.is_some() && scene.format() != DatasetFormat::Llff {
        bail!(
            "{source}: factor is an LLFF setting (images_<factor>/); \
             this scene is in the Blender layout"
        );
    }
    if let Some(f) = scene.factor {
        check::count(origin, "factor", f as usize, 1, 64)?;
    }
    if let Some(views) = &scene.test_views {
        let mut sorted = views.clone();
        sorted.sort_unstable();
        sorted.dedup();
        if views.is_empty() || sorted.len() != views.len() {
            bail!("{source}: test_views = {views:?}: expected distinct view indices, at least one");
        }
    }
    Ok(scene)
}
