//! The `[synth]` table of a scene config: its serde schema, its validation, and the
//! resolved [`SynthScene`] the renderer works from.
//!
//! Parsing goes `toml::Value` → private `Raw*` structs (serde, `deny_unknown_fields`) →
//! checks with messages that name the file and the field → [`SynthScene`], whose colours
//! are linear and whose materials are referenced by index. Command-line overrides
//! ([`SynthOptions`]) are applied before the checks, and a message about an overridden
//! value names the flag instead of the file.

use anyhow::{anyhow, bail, Result};
use glam::Vec3;
use serde::Deserialize;
use std::collections::BTreeMap;

use crate::config::{load_scene, load_text, SceneConfig, SceneKind};
use crate::io::image::srgb_to_linear;

use super::geometry::{Primitive, Shape};

/// Samples a pixel when neither the scene nor the command line says (a 4×4 grid).
pub const DEFAULT_SPP: u32 = 16;
/// Largest accepted width or height (a guard against typos that would exhaust memory).
pub const MAX_SIZE: u32 = 16384;
/// Largest accepted samples per pixel (32×32).
pub const MAX_SPP: u32 = 1024;
/// Highest camera elevation in degrees: at 90° the camera's up vector (world +z) would be
/// parallel to its viewing direction and `look_at` would be undefined.
pub const MAX_ELEVATION_DEG: f32 = 89.0;

// ---------------------------------------------------------------- raw schema

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSynth {
    width: u32,
    height: u32,
    /// Required by the orbit rig ([synth.camera]); the forward-facing rig has no splits.
    #[serde(default)]
    n_train: Option<u32>,
    #[serde(default)]
    n_val: Option<u32>,
    #[serde(default)]
    n_test: Option<u32>,
    seed: u64,
    #[serde(default)]
    spp: Option<u32>,
    effects: Vec<Effect>,
    /// Exactly one of `camera` (orbit, Blender layout) and `forward_facing` (LLFF layout).
    #[serde(default)]
    camera: Option<RawCamera>,
    #[serde(default)]
    forward_facing: Option<RawForward>,
    #[serde(default)]
    light: Option<RawLight>,
    materials: BTreeMap<String, RawMaterial>,
    /// Kept as values so that an error inside one primitive can name its index.
    primitives: Vec<toml::Value>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCamera {
    radius: f32,
    camera_angle_x: f32,
    elevation_deg: [f32; 2],
    test_elevation_deg: f32,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawForward {
    camera_angle_x: f32,
    centre: [f32; 3],
    target: [f32; 3],
    spread: [f32; 2],
    grid: [u32; 2],
    #[serde(default)]
    jitter: Option<f32>,
    #[serde(default)]
    tilt_deg: Option<f32>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLight {
    #[serde(default)]
    direction: Option<[f32; 3]>,
    #[serde(default)]
    colour: Option<[f32; 3]>,
    #[serde(default)]
    ambient: Option<[f32; 3]>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMaterial {
    #[serde(default)]
    colour: Option<[f32; 3]>,
    #[serde(default)]
    checker: Option<RawChecker>,
    #[serde(default)]
    stripes: Option<RawStripes>,
    #[serde(default)]
    specular: Option<f32>,
    #[serde(default)]
    shininess: Option<f32>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawChecker {
    colours: [[f32; 3]; 2],
    period: f32,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawStripes {
    colours: [[f32; 3]; 2],
    period: f32,
    direction: [f32; 3],
}

/// A primitive table: `shape` picks the struct its other keys are read into.
enum RawPrimitive {
    Sphere(RawSphere),
    Box(RawBox),
    Cylinder(RawCylinder),
}

/// The accepted `shape` values.
const SHAPES: &str = "\"sphere\", \"box\", \"cylinder\"";

impl RawPrimitive {
    /// Reads `shape`, then the rest of the table as that shape's struct. (A serde
    /// internally tagged enum would buffer the table and lose the key path in messages.)
    fn parse(v: &toml::Value, source: &str, table: &str) -> Result<Self> {
        let t = v
            .as_table()
            .ok_or_else(|| anyhow!("{source}: {table}: expected a table"))?;
        let shape = match t.get("shape") {
            Some(toml::Value::String(s)) => s.as_str(),
            Some(other) => {
                bail!("{source}: {table}.shape = {other}: expected a string, one of {SHAPES}")
            }
            None => bail!("{source}: {table}: missing field `shape` (one of {SHAPES})"),
        };
        let mut rest = t.clone();
        rest.remove("shape");
        let rest = toml::Value::Table(rest);
        Ok(match shape {
            "sphere" => RawPrimitive::Sphere(deserialize(&rest, source, table)?),
            "box" => RawPrimitive::Box(deserialize(&rest, source, table)?),
            "cylinder" => RawPrimitive::Cylinder(deserialize(&rest, source, table)?),
            other => bail!(
                "{source}: {table}.shape = \"{other}\": unknown shape, expected one of {SHAPES}"
            ),
        })
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSphere {
    centre: [f32; 3],
    radius: f32,
    material: String,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBox {
    min: [f32; 3],
    max: [f32; 3],
    material: String,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCylinder {
    base: [f32; 3],
    radius: f32,
    height: f32,
    material: String,
}

// ---------------------------------------------------------------- resolved scene

/// A shading term a scene may declare in `effects`. The renderer evaluates exactly the
/// declared terms (see [`SynthScene::effects`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Effect {
    /// Uniform ambient light: `albedo · light.ambient`.
    Ambient,
    /// Diffuse reflection of the directional light: `albedo · light.colour · max(0, n·l)`.
    Lambert,
    /// Blinn-Phong highlight, the one view-dependent term:
    /// `specular · light.colour · max(0, n·h)^shininess` where n·l > 0.
    Specular,
    /// The directional terms are zero where a ray towards the light hits geometry.
    Shadows,
}

/// The declared effects as flags.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Effects {
    pub ambient: bool,
    pub lambert: bool,
    pub specular: bool,
    pub shadows: bool,
}

impl Effects {
    /// The flags as the list a config declares, in a fixed order.
    pub fn list(&self) -> Vec<Effect> {
        let mut v = Vec::new();
        if self.ambient {
            v.push(Effect::Ambient);
        }
        if self.lambert {
            v.push(Effect::Lambert);
        }
        if self.specular {
            v.push(Effect::Specular);
        }
        if self.shadows {
            v.push(Effect::Shadows);
        }
        v
    }

    /// Whether a term needs the directional light.
    pub fn directional(&self) -> bool {
        self.lambert || self.specular
    }
}

/// The lights, in linear radiometric units. Terms the scene does not declare are zero.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Light {
    /// Unit vector from a surface towards the directional light.
    pub direction: Vec3,
    /// Irradiance of the directional light (RGB).
    pub colour: Vec3,
    /// Ambient irradiance (RGB).
    pub ambient: Vec3,
}

/// How a material's diffuse colour (albedo, linear) varies over space. Textures are solid
/// 3-D functions of the world-space hit point, so no surface parametrisation is needed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Albedo {
    Uniform(Vec3),
    /// 3-D checkerboard of cubes of side `cell` (half the period): colour 0 where
    /// ⌊x/cell⌋ + ⌊y/cell⌋ + ⌊z/cell⌋ is even.
    Checker {
        colours: [Vec3; 2],
        cell: f32,
    },
    /// Slabs of thickness `cell` (half the period) across the unit vector `direction`:
    /// colour 0 where ⌊p·direction / cell⌋ is even.
    Stripes {
        colours: [Vec3; 2],
        cell: f32,
        direction: Vec3,
    },
}

impl Albedo {
    /// The linear albedo at world point `p`.
    pub fn at(&self, p: Vec3) -> Vec3 {
        match *self {
            Albedo::Uniform(c) => c,
            Albedo::Checker { colours, cell } => {
                let q = (p / cell).floor();
                // The sum of three floors of |x| < 2^24 is exact in f32's integer range.
                let parity = (q.x as i64 + q.y as i64 + q.z as i64).rem_euclid(2);
                colours[parity as usize]
            }
            Albedo::Stripes {
                colours,
                cell,
                direction,
            } => {
                let parity = ((p.dot(direction) / cell).floor() as i64).rem_euclid(2);
                colours[parity as usize]
            }
        }
    }

    /// The cell size of a texture (half its period), `None` for a uniform colour.
    pub fn cell(&self) -> Option<f32> {
        match *self {
            Albedo::Uniform(_) => None,
            Albedo::Checker { cell, .. } | Albedo::Stripes { cell, .. } => Some(cell),
        }
    }
}

/// A named material.
#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    pub name: String,
    pub albedo: Albedo,
    /// Strength of the Blinn-Phong highlight (0 unless the scene declares `specular`).
    pub specular: f32,
    /// Blinn-Phong exponent.
    pub shininess: f32,
}

/// Where the cameras are: on a sphere of `radius` around the origin, looking at it, with
/// world +z up (the nerf_synthetic convention).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraRig {
    pub radius: f32,
    /// Horizontal field of view in radians (the transforms' `camera_angle_x`).
    pub camera_angle_x: f32,
    /// Train and val cameras: elevation range in degrees, sampled uniformly by area of
    /// the spherical band, azimuth uniform.
    pub elevation_deg: [f32; 2],
    /// Test cameras: a regular orbit at this elevation (degrees).
    pub test_elevation_deg: f32,
}

/// A handheld forward-facing capture (the LLFF layout): cameras on a jittered grid in the
/// plane through `centre` across the viewing direction, each looking at `target` with a
/// small random tilt, world +z up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ForwardRig {
    pub centre: Vec3,
    pub target: Vec3,
    /// Width and height of the sweep of camera centres, world units.
    pub spread: [f32; 2],
    /// Views across and up: grid[0]·grid[1] views, ordered row by row from the top left.
    pub grid: [u32; 2],
    /// Each centre moves by up to ±jitter of a grid cell, uniformly (0..0.5).
    pub jitter: f32,
    /// Each look-at point moves by up to tan(tilt)·distance across the view (degrees).
    pub tilt_deg: f32,
    /// The scene's LLFF `factor`: `images_<factor>/` is written beside `images/`.
    pub factor: u32,
}

/// A validated procedural scene with its render settings (command-line overrides
/// applied). Built by [`SynthScene::load`] or [`SynthScene::from_scene`], which check
/// every field; the renderer relies on those checks.
#[derive(Clone, Debug)]
pub struct SynthScene {
    /// The scene's `name`.
    pub name: String,
    /// Where the config came from (a path or "embedded ..."), for messages.
    pub source: String,
    pub width: u32,
    pub height: u32,
    pub n_train: u32,
    pub n_val: u32,
    pub n_test: u32,
    pub seed: u64,
    /// Samples a pixel, a perfect square (a stratified √spp × √spp grid).
    pub spp: u32,
    pub effects: Effects,
    /// The orbit rig; for forward-facing scenes only `camera_angle_x` is used (and
    /// `radius` is the distance from the capture centre to the target).
    pub camera: CameraRig,
    /// The forward-facing rig (LLFF layout), when the scene has one.
    pub forward: Option<ForwardRig>,
    pub light: Light,
    pub materials: Vec<Material>,
    pub primitives: Vec<Primitive>,
    /// A sphere (centre, radius) enclosing every primitive.
    pub bound: (Vec3, f32),
}

/// Overrides of the scene's render settings (the `synth` binary's flags); `None` keeps
/// the scene's value.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SynthOptions {
    pub width: Option<u32>,
    pub height: Option<u32>,
    pub n_train: Option<u32>,
    pub n_val: Option<u32>,
    pub n_test: Option<u32>,
    pub seed: Option<u64>,
    pub spp: Option<u32>,
}

impl SynthScene {
    /// Loads a scene by name or `.toml` path (as [`crate::config::load_scene`] does),
    /// parses its `[synth]` table and applies `opts`.
    pub fn load(name_or_path: &str, opts: &SynthOptions) -> Result<Self> {
        let (source, _) = load_text("scenes", name_or_path)?;
        let scene = load_scene(name_or_path)?;
        Self::from_scene(&scene, &source, opts)
    }

    /// Parses and checks `scene.synth`; `source` names the config file in messages.
    pub fn from_scene(scene: &SceneConfig, source: &str, opts: &SynthOptions) -> Result<Self> {
        if scene.kind != SceneKind::Synthetic {
            bail!(
                "{source}: scene '{}' has kind = \"{}\"; \
                 synth renders only kind = \"synthetic\" scenes",
                scene.name,
                format!("{:?}", scene.kind).to_lowercase()
            );
        }
        let value = scene
            .synth
            .as_ref()
            .ok_or_else(|| anyhow!("{source}: scene '{}' has no [synth] table", scene.name))?;
        let raw: RawSynth = deserialize(value, source, "synth")?;
        build(scene, source, raw, opts)
    }

    /// Number of views over all splits.
    pub fn n_views(&self) -> u64 {
        self.n_train as u64 + self.n_val as u64 + self.n_test as u64
    }

    /// Total pixel rows a dataset render goes through (the unit of its progress reports).
    pub fn total_rows(&self) -> u64 {
        self.n_views() * self.height as u64
    }
}

/// Deserialises a TOML value; the message names the file, the table and the field
/// (toml reports the key path as "in `a.b`").
fn deserialize<T: serde::de::DeserializeOwned>(
    value: &toml::Value,
    source: &str,
    table: &str,
) -> Result<T> {
    T::deserialize(value.clone()).map_err(|e| {
        let msg = e.to_string().trim().replace('\n', " ");
        anyhow!("{source}: {table}: {msg}")
    })
}

/// Names a field of the config file in messages ("<file>: synth.<field>").
struct Namer<'a> {
    source: &'a str,
}

impl Namer<'_> {
    fn field(&self, name: &str) -> String {
        format!("{}: synth.{name}", self.source)
    }
}

fn finite3(v: [f32; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn check_colour(c: [f32; 3], what: &str) -> Result<Vec3> {
    if !c.iter().all(|x| (0.0..=1.0).contains(x)) {
        bail!("{what} = {c:?}: colour components must lie in [0, 1] (sRGB-encoded)");
    }
    Ok(Vec3::from(c.map(srgb_to_linear)))
}

fn check_radiance(c: [f32; 3], what: &str) -> Result<Vec3> {
    if !c.iter().all(|x| x.is_finite() && *x >= 0.0) {
        bail!("{what} = {c:?}: components must be finite and >= 0 (linear)");
    }
    Ok(Vec3::from(c))
}

fn check_period(p: f32, what: &str) -> Result<f32> {
    if !(p.is_finite() && p > 0.0) {
        bail!("{what} = {p}: must be a positive length in world units");
    }
    Ok(p)
}

fn build(
    scene: &SceneConfig,
    source: &str,
    raw: RawSynth,
    opts: &SynthOptions,
) -> Result<SynthScene> {
    let n = Namer { source };
    // The checks run in this order, so a config with several errors reports the first.
    let size = Size::pick(&raw, opts, &n)?;
    let (n_train, n_val, n_test) = view_counts(&raw, opts, &n)?;
    let seed = opts.seed.unwrap_or(raw.seed);
    let spp = samples_per_pixel(raw.spp, opts.spp, &n)?;
    let effects = declared_effects(&raw.effects, &n)?;
    let light = light(raw.light, effects, &n)?;
    let materials = raw
        .materials
        .iter()
        .map(|(name, m)| material(name, m, effects, &n))
        .collect::<Result<Vec<_>>>()?;
    let primitives = primitives(&raw.primitives, &materials, &n)?;

    let bound = bounding_sphere(&primitives);
    let (camera, forward) = match &raw.forward_facing {
        Some(f) => {
            let (camera, forward) = forward_camera(f, &n, scene, &size)?;
            (camera, Some(forward))
        }
        None => (
            orbit_rig(
                raw.camera.as_ref().expect("one rig, checked above"),
                &n,
                scene,
                bound,
            )?,
            None,
        ),
    };

    Ok(SynthScene {
        name: scene.name.clone(),
        source: source.to_string(),
        width: size.width,
        height: size.height,
        n_train,
        n_val,
        n_test,
        seed,
        spp,
        effects,
        camera,
        forward,
        light,
        materials,
        primitives,
        bound,
    })
}

impl Namer<'_> {
    /// A setting and how messages name it: the override wins, and its message names the flag.
    fn pick(&self, v: u32, o: Option<u32>, field: &str, flag: &str) -> (u32, String) {
        match o {
            Some(x) => (x, format!("{flag} {x}")),
            None => (v, format!("{} = {v}", self.field(field))),
        }
    }
}

/// The image size, each side with how messages name where it came from (field or flag).
struct Size {
    width: u32,
    height: u32,
    labels: [String; 2],
}

impl Size {
    /// Width and height from the scene or the flags, checked against the pyramid.
    fn pick(raw: &RawSynth, opts: &SynthOptions, n: &Namer) -> Result<Self> {
        let (width, wl) = n.pick(raw.width, opts.width, "width", "--width");
        let (height, hl) = n.pick(raw.height, opts.height, "height", "--height");
        let size = Size {
            width,
            height,
            labels: [wl, hl],
        };
        for (v, l) in size.sides() {
            if v == 0 || v % 8 != 0 || v > MAX_SIZE {
                bail!(
                    "{l}: must be a positive multiple of 8 (for the 1/2, 1/4, 1/8 pyramid), \
                     at most {MAX_SIZE}"
                );
            }
        }
        Ok(size)
    }

    fn sides(&self) -> [(u32, &str); 2] {
        [
            (self.width, &self.labels[0]),
            (self.height, &self.labels[1]),
        ]
    }
}

/// Views of train, val and test: the orbit rig's counts (or their flags), or the
/// forward-facing grid's views, all in train (prep holds the test views out). Also checks
/// that the scene has exactly one rig.
fn view_counts(raw: &RawSynth, opts: &SynthOptions, n: &Namer) -> Result<(u32, u32, u32)> {
    let source = n.source;
    Ok(match (&raw.camera, &raw.forward_facing) {
        (Some(_), None) => {
            let need = |v: Option<u32>, k: &str| {
                v.ok_or_else(|| {
                    anyhow!(
                        "{}: missing (views of that split of the orbit rig)",
                        n.field(k)
                    )
                })
            };
            // Every split needs a view (prep reads val and test, train validates on val),
            // and more than 10000 views a split is a typo, not a dataset.
            let count = |raw: Option<u32>, opt: Option<u32>, k: &str, flag: &str| -> Result<u32> {
                let (v, label) = n.pick(need(raw, k)?, opt, k, flag);
                if !(1..=10_000).contains(&v) {
                    bail!("{label}: expected between 1 and 10000 views");
                }
                Ok(v)
            };
            let n_train = count(raw.n_train, opts.n_train, "n_train", "--n-train")?;
            let n_val = count(raw.n_val, opts.n_val, "n_val", "--n-val")?;
            let n_test = count(raw.n_test, opts.n_test, "n_test", "--n-test")?;
            (n_train, n_val, n_test)
        }
        (None, Some(f)) => {
            for (v, o, k, flag) in [
                (raw.n_train, opts.n_train, "n_train", "--n-train"),
                (raw.n_val, opts.n_val, "n_val", "--n-val"),
                (raw.n_test, opts.n_test, "n_test", "--n-test"),
            ] {
                if v.is_some() {
                    bail!(
                        "{}: not used by the forward-facing rig \
                         (the LLFF split holds out every 8th view); set synth.forward_facing.grid",
                        n.field(k)
                    );
                }
                if o.is_some() {
                    bail!(
                        "{flag}: not used by the forward-facing rig of {source} \
                         (the LLFF split holds out every 8th view)"
                    );
                }
            }
            let views = f.grid[0].saturating_mul(f.grid[1]);
            if !(2..=10_000).contains(&views) {
                bail!(
                    "{} = {:?}: expected at least 2 views (and at most 10000)",
                    n.field("forward_facing.grid"),
                    f.grid
                );
            }
            (views, 0, 0)
        }
        (Some(_), Some(_)) => bail!(
            "{}: give one camera rig, [synth.camera] (orbit, Blender layout) \
             or [synth.forward_facing] (LLFF layout), not both",
            n.field("camera")
        ),
        (None, None) => bail!(
            "{}: missing: give [synth.camera] (orbit, Blender layout) \
             or [synth.forward_facing] (LLFF layout)",
            n.field("camera")
        ),
    })
}

/// Samples a pixel: the flag, the scene's `spp` or [`DEFAULT_SPP`], a perfect square.
fn samples_per_pixel(raw: Option<u32>, flag: Option<u32>, n: &Namer) -> Result<u32> {
    let (spp, sl) = match (flag, raw) {
        (Some(x), _) => (x, format!("--spp {x}")),
        (None, Some(x)) => (x, format!("{} = {x}", n.field("spp"))),
        (None, None) => (DEFAULT_SPP, format!("default spp {DEFAULT_SPP}")),
    };
    let side = (spp as f64).sqrt().round() as u32;
    if spp == 0 || spp > MAX_SPP || side * side != spp {
        bail!(
            "{sl}: samples per pixel must be a perfect square \
             (a stratified n×n grid: 1, 4, 9, 16, 25, 64, ...) of at most {MAX_SPP}"
        );
    }
    Ok(spp)
}

/// The `effects` list as flags: no repeats, and something that emits light.
fn declared_effects(list: &[Effect], n: &Namer) -> Result<Effects> {
    if list.is_empty() {
        bail!(
            "{}: declare at least one shading term \
             (\"ambient\", \"lambert\", \"specular\", \"shadows\")",
            n.field("effects")
        );
    }
    let mut effects = Effects::default();
    for (i, e) in list.iter().enumerate() {
        if list[..i].contains(e) {
            bail!("{}: {:?} is listed twice", n.field("effects"), e);
        }
        match e {
            Effect::Ambient => effects.ambient = true,
            Effect::Lambert => effects.lambert = true,
            Effect::Specular => effects.specular = true,
            Effect::Shadows => effects.shadows = true,
        }
    }
    if effects.shadows && !effects.directional() {
        bail!(
            "{}: \"shadows\" needs a directional term (\"lambert\" or \"specular\") to shadow",
            n.field("effects")
        );
    }
    if !effects.ambient && !effects.directional() {
        bail!(
            "{}: declare \"ambient\", \"lambert\" or \"specular\" (nothing would emit light)",
            n.field("effects")
        );
    }
    Ok(effects)
}

/// `[synth.light]`: exactly the parameters the declared effects use.
fn light(raw: Option<RawLight>, effects: Effects, n: &Namer) -> Result<Light> {
    let raw_light = raw.unwrap_or(RawLight {
        direction: None,
        colour: None,
        ambient: None,
    });
    let mut light = Light {
        direction: Vec3::Z,
        colour: Vec3::ZERO,
        ambient: Vec3::ZERO,
    };
    if effects.directional() {
        (light.direction, light.colour) = directional_light(&raw_light, n)?;
    } else {
        for (v, f) in [
            (raw_light.direction, "light.direction"),
            (raw_light.colour, "light.colour"),
        ] {
            if v.is_some() {
                bail!(
                    "{}: set, but effects lists neither \"lambert\" nor \"specular\" \
                     (the renderer simulates only declared effects; \
                     remove it or declare the effect)",
                    n.field(f)
                );
            }
        }
    }
    match (effects.ambient, raw_light.ambient) {
        (true, Some(a)) => light.ambient = check_radiance(a, &n.field("light.ambient"))?,
        (true, None) => bail!(
            "{}: missing; \"ambient\" needs the ambient light's colour",
            n.field("light.ambient")
        ),
        (false, Some(_)) => bail!(
            "{}: set, but effects does not list \"ambient\" (remove it or declare the effect)",
            n.field("light.ambient")
        ),
        (false, None) => {}
    }
    Ok(light)
}

/// The directional light's unit direction and colour, both required by lambert/specular.
fn directional_light(raw_light: &RawLight, n: &Namer) -> Result<(Vec3, Vec3)> {
    let d = raw_light.direction.ok_or_else(|| {
        anyhow!(
            "{}: missing; \"lambert\"/\"specular\" need the direction towards the light",
            n.field("light.direction")
        )
    })?;
    let dv = Vec3::from(d);
    if !finite3(d) || dv.length() < 1e-6 {
        bail!(
            "{} = {d:?}: must be a finite non-zero vector",
            n.field("light.direction")
        );
    }
    let c = raw_light.colour.ok_or_else(|| {
        anyhow!(
            "{}: missing; \"lambert\"/\"specular\" need the light's colour",
            n.field("light.colour")
        )
    })?;
    Ok((dv.normalize(), check_radiance(c, &n.field("light.colour"))?))
}

/// `[synth.materials.<name>]`: its albedo, then its highlight.
fn material(name: &str, m: &RawMaterial, effects: Effects, n: &Namer) -> Result<Material> {
    let albedo = albedo(name, m, n)?;
    let (specular, shininess) = highlight(name, m, effects, n)?;
    Ok(Material {
        name: name.to_string(),
        albedo,
        specular,
        shininess,
    })
}

/// A material's albedo: exactly one of `colour`, `checker`, `stripes`.
fn albedo(name: &str, m: &RawMaterial, n: &Namer) -> Result<Albedo> {
    let f = |k: &str| n.field(&format!("materials.{name}.{k}"));
    Ok(match (m.colour, &m.checker, &m.stripes) {
        (Some(c), None, None) => Albedo::Uniform(check_colour(c, &f("colour"))?),
        (None, Some(t), None) => Albedo::Checker {
            colours: [
                check_colour(t.colours[0], &f("checker.colours"))?,
                check_colour(t.colours[1], &f("checker.colours"))?,
            ],
            cell: 0.5 * check_period(t.period, &f("checker.period"))?,
        },
        (None, None, Some(t)) => {
            let d = Vec3::from(t.direction);
            if !finite3(t.direction) || d.length() < 1e-6 {
                bail!(
                    "{} = {:?}: must be a finite non-zero vector",
                    f("stripes.direction"),
                    t.direction
                );
            }
            Albedo::Stripes {
                colours: [
                    check_colour(t.colours[0], &f("stripes.colours"))?,
                    check_colour(t.colours[1], &f("stripes.colours"))?,
                ],
                cell: 0.5 * check_period(t.period, &f("stripes.period"))?,
                direction: d.normalize(),
            }
        }
        _ => bail!(
            "{}: give exactly one of colour, checker, stripes",
            n.field(&format!("materials.{name}"))
        ),
    })
}

/// A material's Blinn-Phong (specular, shininess): only with "specular" declared.
fn highlight(name: &str, m: &RawMaterial, effects: Effects, n: &Namer) -> Result<(f32, f32)> {
    let f = |k: &str| n.field(&format!("materials.{name}.{k}"));
    Ok(match (effects.specular, m.specular, m.shininess) {
        (false, None, None) => (0.0, 1.0),
        (false, _, _) => bail!(
            "{}: specular/shininess set, but effects does not list \"specular\" \
             (remove them or declare the effect)",
            n.field(&format!("materials.{name}"))
        ),
        (true, s, k) => {
            let s = s.unwrap_or(0.0);
            let k = k.unwrap_or(32.0);
            if !(0.0..=1.0).contains(&s) {
                bail!("{} = {s}: must lie in [0, 1]", f("specular"));
            }
            if !(k.is_finite() && k >= 1.0) {
                bail!("{} = {k}: must be a finite exponent >= 1", f("shininess"));
            }
            (s, k)
        }
    })
}

/// `[[synth.primitives]]`: at least one, each checked in order.
fn primitives(values: &[toml::Value], materials: &[Material], n: &Namer) -> Result<Vec<Primitive>> {
    if values.is_empty() {
        bail!("{}: the scene has no primitives", n.field("primitives"));
    }
    values
        .iter()
        .enumerate()
        .map(|(i, v)| primitive(i, v, materials, n))
        .collect()
}

/// Primitive `index`: its shape, its material (by name), its faces against the texture.
fn primitive(
    index: usize,
    v: &toml::Value,
    materials: &[Material],
    n: &Namer,
) -> Result<Primitive> {
    let p = RawPrimitive::parse(v, n.source, &format!("synth.primitives[{index}]"))?;
    let f = PrimitiveFields { n, index };
    let (shape, material) = f.shape(p)?;
    let material = f.material_index(&material, materials)?;
    check_faces_off_boundaries(&shape, &materials[material], &f.field(""))?;
    Ok(Primitive { shape, material })
}

/// Names and checks the fields of `synth.primitives[index]`.
struct PrimitiveFields<'a> {
    n: &'a Namer<'a>,
    index: usize,
}

impl PrimitiveFields<'_> {
    fn field(&self, k: &str) -> String {
        self.n.field(&format!("primitives[{}].{k}", self.index))
    }

    fn positive(&self, x: f32, k: &str) -> Result<f32> {
        if !(x.is_finite() && x > 0.0) {
            bail!("{} = {x}: must be positive", self.field(k));
        }
        Ok(x)
    }

    fn point(&self, x: [f32; 3], k: &str) -> Result<Vec3> {
        if !finite3(x) {
            bail!("{} = {x:?}: must be finite", self.field(k));
        }
        Ok(Vec3::from(x))
    }

    /// The checked shape and the name of its material.
    fn shape(&self, p: RawPrimitive) -> Result<(Shape, String)> {
        Ok(match p {
            RawPrimitive::Sphere(s) => (
                Shape::Sphere {
                    centre: self.point(s.centre, "centre")?,
                    radius: self.positive(s.radius, "radius")?,
                },
                s.material,
            ),
            RawPrimitive::Box(b) => {
                let (lo, hi) = (self.point(b.min, "min")?, self.point(b.max, "max")?);
                if !lo.cmplt(hi).all() {
                    bail!(
                        "{}: min = {:?} must be below max = {:?} on every axis",
                        self.n.field(&format!("primitives[{}]", self.index)),
                        b.min,
                        b.max
                    );
                }
                (Shape::Box { min: lo, max: hi }, b.material)
            }
            RawPrimitive::Cylinder(c) => (
                Shape::Cylinder {
                    base: self.point(c.base, "base")?,
                    radius: self.positive(c.radius, "radius")?,
                    height: self.positive(c.height, "height")?,
                },
                c.material,
            ),
        })
    }

    /// The index of the material named `material`.
    fn material_index(&self, material: &str, materials: &[Material]) -> Result<usize> {
        materials
            .iter()
            .position(|m| m.name == material)
            .ok_or_else(|| {
                let names: Vec<&str> = materials.iter().map(|m| m.name.as_str()).collect();
                anyhow!(
                    "{} = \"{material}\": no such material (defined: {})",
                    self.field("material"),
                    names.join(", ")
                )
            })
    }
}

/// The forward-facing rig, its factor checked against the image size, and the orbit
/// fields it still fills (`camera_angle_x`; `radius`, the distance to the target).
fn forward_camera(
    f: &RawForward,
    n: &Namer,
    scene: &SceneConfig,
    size: &Size,
) -> Result<(CameraRig, ForwardRig)> {
    let forward = forward_rig(f, n, scene)?;
    for (v, l) in size.sides() {
        if v % (8 * forward.factor) != 0 {
            bail!(
                "{l}: must be a multiple of 8 × factor = {} \
                 (the images_{}/ folder, then the 1/2, 1/4, 1/8 pyramid)",
                8 * forward.factor,
                forward.factor
            );
        }
    }
    let radius = (forward.target - forward.centre).length();
    let camera = CameraRig {
        radius,
        camera_angle_x: f.camera_angle_x,
        elevation_deg: [0.0, 0.0],
        test_elevation_deg: 0.0,
    };
    Ok((camera, forward))
}

/// Checks `[synth.camera]` (the orbit rig) against the scene's depth range.
fn orbit_rig(
    c: &RawCamera,
    n: &Namer,
    scene: &SceneConfig,
    bound: (Vec3, f32),
) -> Result<CameraRig> {
    if scene.format() != crate::config::DatasetFormat::Blender {
        bail!(
            "{}: the orbit rig writes the Blender layout, \
             but the scene says format = \"llff\" (use [synth.forward_facing])",
            n.field("camera")
        );
    }
    if !(c.radius.is_finite() && c.radius > 0.0) {
        bail!(
            "{} = {}: must be positive",
            n.field("camera.radius"),
            c.radius
        );
    }
    if !(c.camera_angle_x > 0.0 && c.camera_angle_x < 3.0) {
        bail!(
            "{} = {}: horizontal field of view in radians, expected in (0, 3)",
            n.field("camera.camera_angle_x"),
            c.camera_angle_x
        );
    }
    let [lo, hi] = c.elevation_deg;
    if !(lo >= 0.0 && lo <= hi && hi <= MAX_ELEVATION_DEG) {
        bail!(
            "{} = [{lo}, {hi}]: expected 0 <= min <= max <= {MAX_ELEVATION_DEG} degrees \
             (upper hemisphere)",
            n.field("camera.elevation_deg")
        );
    }
    let te = c.test_elevation_deg;
    if !(0.0..=MAX_ELEVATION_DEG).contains(&te) {
        bail!(
            "{} = {te}: expected 0 <= elevation <= {MAX_ELEVATION_DEG} degrees",
            n.field("camera.test_elevation_deg")
        );
    }
    // A camera at distance r from the origin looking at it sees a point p at depth
    // r − p·ê, |p·ê| <= |p|, so every depth lies in [r − R, r + R], R = max |p|.
    let extent = bound.0.length() + bound.1;
    if !(c.radius - extent >= scene.near && c.radius + extent <= scene.far && c.radius > extent) {
        bail!(
            "{} = {} with primitives reaching {extent:.3} from the origin \
             gives depths [{:.3}, {:.3}], outside the scene's near = {} .. far = {}",
            n.field("camera.radius"),
            c.radius,
            c.radius - extent,
            c.radius + extent,
            scene.near,
            scene.far
        );
    }
    Ok(CameraRig {
        radius: c.radius,
        camera_angle_x: c.camera_angle_x,
        elevation_deg: [lo, hi],
        test_elevation_deg: te,
    })
}

/// Checks `[synth.forward_facing]`: the field of view, a sweep smaller than the distance
/// to the target (a handheld capture moves little relative to the scene), jitter and tilt.
fn forward_rig(f: &RawForward, n: &Namer, scene: &SceneConfig) -> Result<ForwardRig> {
    if !(f.camera_angle_x > 0.0 && f.camera_angle_x < 3.0) {
        bail!(
            "{} = {}: horizontal field of view in radians, expected in (0, 3)",
            n.field("forward_facing.camera_angle_x"),
            f.camera_angle_x
        );
    }
    if !(finite3(f.centre) && finite3(f.target)) {
        bail!(
            "{}: centre and target must be finite points",
            n.field("forward_facing")
        );
    }
    let (centre, target) = (Vec3::from(f.centre), Vec3::from(f.target));
    let dist = (target - centre).length();
    let view = (target - centre) / dist;
    if !(dist > 1e-3) || view.z.abs() > 0.9 {
        bail!(
            "{}: the cameras must look from centre towards a distinct target, \
             not straight up or down (world +z is up)",
            n.field("forward_facing")
        );
    }
    let [sx, sy] = f.spread;
    if !(sx >= 0.0 && sy >= 0.0 && sx.max(sy) < dist) {
        bail!(
            "{} = {:?}: expected non-negative extents smaller than the distance to the target \
             ({dist:.3}): a forward-facing capture moves little",
            n.field("forward_facing.spread"),
            f.spread
        );
    }
    let jitter = f.jitter.unwrap_or(0.25);
    if !(0.0..=0.5).contains(&jitter) {
        bail!(
            "{} = {jitter}: expected a fraction of a grid cell in [0, 0.5]",
            n.field("forward_facing.jitter")
        );
    }
    let tilt_deg = f.tilt_deg.unwrap_or(1.0);
    if !(0.0..=10.0).contains(&tilt_deg) {
        bail!(
            "{} = {tilt_deg}: expected 0 to 10 degrees",
            n.field("forward_facing.tilt_deg")
        );
    }
    if !scene.forward_facing || scene.format() != crate::config::DatasetFormat::Llff {
        bail!(
            "{}: a forward-facing rig needs format = \"llff\" and forward_facing = true \
             (NDC rays) in the scene config",
            n.field("forward_facing")
        );
    }
    let factor = scene.factor.unwrap_or(4);
    Ok(ForwardRig {
        centre,
        target,
        spread: f.spread,
        grid: f.grid,
        jitter,
        tilt_deg,
        factor,
    })
}

/// A sphere enclosing every primitive: centred on the union of their boxes.
fn bounding_sphere(prims: &[Primitive]) -> (Vec3, f32) {
    let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
    for p in prims {
        let (a, b) = p.shape.aabb();
        lo = lo.min(a);
        hi = hi.max(b);
    }
    let centre = 0.5 * (lo + hi);
    let radius = prims
        .iter()
        .map(|p| p.shape.farthest_from(centre))
        .fold(0.0, f32::max);
    (centre, radius * (1.0 + 1e-5) + 1e-6)
}

/// A flat face lying on a texture cell boundary would flicker between the two colours
/// with rounding noise; reject it so the author shifts the face (or the pattern).
fn check_faces_off_boundaries(shape: &Shape, m: &Material, what: &str) -> Result<()> {
    let Some(cell) = m.albedo.cell() else {
        return Ok(());
    };
    // Flat faces as (axis, coordinate).
    let faces: Vec<(usize, f32)> = match *shape {
        Shape::Sphere { .. } => Vec::new(),
        Shape::Box { min, max } => (0..3).flat_map(|k| [(k, min[k]), (k, max[k])]).collect(),
        Shape::Cylinder { base, height, .. } => vec![(2, base.z), (2, base.z + height)],
    };
    for (axis, coord) in faces {
        let relevant = match m.albedo {
            Albedo::Checker { .. } => true,
            // Stripe boundaries are planes across `direction`: parallel to the face only
            // when the direction is the face's axis.
            Albedo::Stripes { direction, .. } => (direction[axis].abs() - 1.0).abs() < 1e-6,
            Albedo::Uniform(_) => false,
        };
        let x = coord / cell;
        if relevant && (x - x.round()).abs() < 1e-3 {
            bail!(
                "{}: the flat face at {} = {coord} lies on a cell boundary \
                 of material {}'s texture (cell = period/2 = {cell}); shift the face",
                what.trim_end_matches('.'),
                ["x", "y", "z"][axis],
                m.name
            );
        }
    }
    Ok(())
}
