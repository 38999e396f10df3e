//! The `[model]` table of a preset: which field backbone, and its parameters, checked per
//! backbone into a [`Backbone`] (what `field::build` builds).

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

use super::check::{self, Origin};

/// Hidden widths are multiples of this: the fused MLP's kernel takes products of a multiple
/// of 16 columns, and the view layer is W/2 wide.
pub const WIDTH_MULTIPLE: usize = 32;
/// Widest hidden layer accepted (the paper's is 256): a generous bound, as every other.
pub const MAX_WIDTH: usize = 1024;

/// The backbones `model.kind` names.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    #[default]
    Mlp,
    Voxel,
}

impl ModelKind {
    fn is_default(&self) -> bool {
        *self == ModelKind::default()
    }
}

/// A field backbone resolved from `[model]`, with the parameters of its kind.
#[derive(Clone, Debug, PartialEq)]
pub enum Backbone {
    /// NeRF's MLP (`kind = "mlp"`).
    Mlp(MlpShape),
    /// A dense grid of raw density and colour, trilinearly interpolated (`kind = "voxel"`):
    /// the smallest second backbone, which proves the seam.
    Voxel(VoxelShape),
}

/// The voxel grid's size: `resolution`³ vertices spanning the cube [−bound, bound]³.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VoxelShape {
    pub resolution: usize,
    pub bound: f32,
}

/// The MLP's shape and initialisation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MlpShape {
    pub width: usize,
    pub depth: usize,
    pub skip: usize,
    pub init: Init,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// The backbone: `"mlp"` (NeRF's MLP, the default; written into a checkpoint only
    /// when it is not the default, so that files of an MLP run are what they were before
    /// there was a choice).
    #[serde(default, skip_serializing_if = "ModelKind::is_default")]
    pub kind: ModelKind,
    /// MLP: hidden width, hidden layers, the layer the position features enter again, the
    /// view layer's width (width / 2).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub width: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub skip: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub view_width: Option<usize>,
    /// Voxel grid: vertices along each axis, and the half-size of the cube it spans (world
    /// units).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resolution: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bound: Option<f32>,
    /// How the MLP's weights and biases are drawn: `"pytorch"` (PyTorch's default Linear
    /// init, as nerf-pytorch; the default) or `"glorot"` (Glorot-uniform weights, zero
    /// biases, as google/mipnerf). A name here, checked at load ([`Init::NAMES`]), so a
    /// typo reads like every other bad value; [`ModelConfig::init`] gives the kind.
    #[serde(default = "default_init")]
    pub init: String,
}

fn default_init() -> String {
    Init::PyTorch.name().to_string()
}

/// The weight initialisation of the MLP (`model.init`), for each layer of fan-in `i` and
/// fan-out `o` (a split layer counts as the whole concatenated layer it stands for).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Init {
    /// PyTorch's default `nn.Linear` init, which nerf-pytorch keeps: weights and biases
    /// U(±1/√i).
    PyTorch,
    /// Glorot-uniform weights U(±√(6/(i + o))), zero biases: google/mipnerf's `nn.Dense`
    /// with `kernel_init=glorot_uniform()` and flax's default zero `bias_init`
    /// (internal/models.py, class MLP, `dense_layer`, lines 192–193 at 84c969e).
    Glorot,
}

impl Init {
    /// The names `model.init` takes, in the order of [`Init::ALL`].
    pub const NAMES: [&'static str; 2] = ["pytorch", "glorot"];
    pub const ALL: [Init; 2] = [Init::PyTorch, Init::Glorot];

    pub fn name(self) -> &'static str {
        Self::NAMES[self as usize]
    }

    pub fn from_name(name: &str) -> Option<Init> {
        Self::NAMES
            .iter()
            .position(|n| *n == name)
            .map(|k| Self::ALL[k])
    }
}

impl ModelConfig {
    /// The initialisation `init` names (an error for a name the load check would refuse).
    pub fn init(&self) -> Result<Init> {
        match Init::from_name(&self.init) {
            Some(i) => Ok(i),
            None => bail!(
                "model.init = {}: expected one of {}",
                self.init,
                Init::NAMES.join(", ")
            ),
        }
    }

    /// The backbone this table describes, every field checked for its kind (`origin` names
    /// the file, `prefix` a per-method table in messages). A field of another kind is an
    /// error.
    pub fn backbone(&self, origin: Origin, prefix: &str) -> Result<Backbone> {
        match self.kind {
            ModelKind::Mlp => Ok(Backbone::Mlp(self.mlp_shape(origin, prefix)?)),
            ModelKind::Voxel => Ok(Backbone::Voxel(self.voxel_shape(origin)?)),
        }
    }

    /// The voxel grid's fields, checked; the MLP's are errors here.
    fn voxel_shape(&self, origin: Origin) -> Result<VoxelShape> {
        let mlp_fields = [self.width, self.depth, self.skip, self.view_width];
        if mlp_fields.iter().any(Option::is_some) {
            bail!(
                "{}: model.width / depth / skip / view_width do not apply to kind = \"voxel\": \
                 remove them",
                origin.source()
            );
        }
        let (Some(resolution), Some(bound)) = (self.resolution, self.bound) else {
            bail!(
                "{}: kind = \"voxel\" needs model.resolution and model.bound",
                origin.source()
            );
        };
        Ok(VoxelShape {
            resolution: check::count(origin, "model.resolution", resolution, 2, 256)?,
            bound: check::positive(origin, "model.bound", bound, 1e4)?,
        })
    }

    /// The MLP fields, checked: widths multiples of [`WIDTH_MULTIPLE`] up to [`MAX_WIDTH`]
    /// (what the fused kernel's products take), the view layer half as wide, the skip
    /// connection into a hidden layer.
    fn mlp_shape(&self, origin: Origin, prefix: &str) -> Result<MlpShape> {
        let need = |name: &str, v: Option<usize>| match v {
            Some(v) => Ok(v),
            None => bail!(
                "{}: model.{name} is missing (kind = \"mlp\" needs width, depth, skip and \
                 view_width)",
                origin.source()
            ),
        };
        if self.resolution.is_some() || self.bound.is_some() {
            bail!(
                "{}: model.resolution / bound do not apply to kind = \"mlp\": remove them",
                origin.source()
            );
        }
        let width = need("width", self.width)?;
        let depth = need("depth", self.depth)?;
        let skip = need("skip", self.skip)?;
        let view_width = need("view_width", self.view_width)?;
        check::multiple_of(origin, "model.width", width, WIDTH_MULTIPLE, MAX_WIDTH)?;
        check::count(origin, "model.depth", depth, 2, 16)?;
        check::count(origin, "model.skip", skip, 1, depth - 1)?;
        check::one_of(origin, "model.view_width", view_width, &[width / 2])?;
        let init = format!("{prefix}model.init");
        check::one_of(origin, &init, self.init.as_str(), &Init::NAMES)?;
        Ok(MlpShape {
            width,
            depth,
            skip,
            init: self.init()?,
        })
    }
}
