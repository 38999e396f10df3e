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
    Hashgrid,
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
    /// A multiresolution hash encoding with two small MLPs (`kind = "hashgrid"`; Müller et
    /// al. 2022, instant-NGP).
    Hashgrid(HashgridShape),
}

/// The hash grid's shape: `levels` grids from `min_res` to `max_res` cells along each axis
/// over the cube [−bound, bound]³, each level a table of 2^`log2_table` entries (fewer
/// where the level's vertices fit one-to-one) of `features` floats.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HashgridShape {
    pub levels: usize,
    pub features: usize,
    pub log2_table: u32,
    pub min_res: usize,
    pub max_res: usize,
    pub bound: f32,
}

impl HashgridShape {
    /// The defaults of the optional fields (instant-NGP's L = 16, F = 2, T = 2^19,
    /// N_min = 16; N_max = 1024 for a scene of bound 1.5), with `bound`, which is required.
    pub fn with_bound(bound: f32) -> Self {
        Self {
            levels: 16,
            features: 2,
            log2_table: 19,
            min_res: 16,
            max_res: 1024,
            bound,
        }
    }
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
    /// Hash grid (with `bound`, which it shares with the voxel grid): levels, features per
    /// entry (1, 2, 4 or 8), log2 of each level's table size (10 to 22), coarsest and
    /// finest resolution (cells along each axis). All optional ([`HashgridShape::with_bound`]
    /// gives the defaults); not written when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub levels: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub features: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log2_table: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_res: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_res: Option<usize>,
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
            ModelKind::Hashgrid => Ok(Backbone::Hashgrid(self.hashgrid_shape(origin)?)),
        }
    }

    /// The hash grid's fields that are set (for the other kinds' refusals), by name.
    fn hashgrid_fields_set(&self) -> Vec<&'static str> {
        [
            ("model.levels", self.levels.is_some()),
            ("model.features", self.features.is_some()),
            ("model.log2_table", self.log2_table.is_some()),
            ("model.min_res", self.min_res.is_some()),
            ("model.max_res", self.max_res.is_some()),
        ]
        .into_iter()
        .filter_map(|(n, set)| set.then_some(n))
        .collect()
    }

    /// The hash grid's fields, checked; the MLP's and the voxel grid's `resolution` are
    /// errors here, each named.
    fn hashgrid_shape(&self, origin: Origin) -> Result<HashgridShape> {
        let others: Vec<&str> = [
            ("model.width", self.width.is_some()),
            ("model.depth", self.depth.is_some()),
            ("model.skip", self.skip.is_some()),
            ("model.view_width", self.view_width.is_some()),
            ("model.resolution", self.resolution.is_some()),
        ]
        .into_iter()
        .filter_map(|(n, set)| set.then_some(n))
        .collect();
        if !others.is_empty() {
            bail!(
                "{}: {} do(es) not apply to kind = \"hashgrid\": remove them",
                origin.source(),
                others.join(", ")
            );
        }
        let Some(bound) = self.bound else {
            bail!(
                "{}: kind = \"hashgrid\" needs model.bound (the half-size of the cube it spans)",
                origin.source()
            );
        };
        let d = HashgridShape::with_bound(bound);
        let levels = check::count(
            origin,
            "model.levels",
            self.levels.unwrap_or(d.levels),
            1,
            32,
        )?;
        let features = check::one_of(
            origin,
            "model.features",
            self.features.unwrap_or(d.features),
            &[1, 2, 4, 8],
        )?;
        let log2_table = check::count(
            origin,
            "model.log2_table",
            self.log2_table.unwrap_or(d.log2_table) as usize,
            10,
            22,
        )? as u32;
        let min_res = check::count(
            origin,
            "model.min_res",
            self.min_res.unwrap_or(d.min_res),
            2,
            1 << 16,
        )?;
        let max_res = check::count(
            origin,
            "model.max_res",
            self.max_res.unwrap_or(d.max_res),
            min_res,
            1 << 19,
        )?;
        Ok(HashgridShape {
            levels,
            features,
            log2_table,
            min_res,
            max_res,
            bound: check::positive(origin, "model.bound", bound, 1e4)?,
        })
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
        let hashgrid = self.hashgrid_fields_set();
        if !hashgrid.is_empty() {
            bail!(
                "{}: {} (hash grid) do(es) not apply to kind = \"voxel\": remove them",
                origin.source(),
                hashgrid.join(", ")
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
        let mut others = Vec::new();
        if self.resolution.is_some() || self.bound.is_some() {
            others.push("model.resolution / bound");
        }
        others.extend(self.hashgrid_fields_set());
        if !others.is_empty() {
            bail!(
                "{}: {} do(es) not apply to kind = \"mlp\": remove them",
                origin.source(),
                others.join(", ")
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
