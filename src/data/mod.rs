//! Data: cameras ([`camera`]), datasets on disk as `prep` reads them, the multiscale pyramid
//! ([`pyramid`]), and the prepared ray tables every later stage reads ([`manifest`]).
//! Knows nothing of networks or methods.
//!
//! - [`blender`]: the Blender / nerf_synthetic layout (`transforms_{split}.json` + RGBA PNGs,
//!   docs/conventions.md, "Blender layout"), validated up front, images decoded one at a
//!   time.
//! - [`llff`]: LLFF forward-facing captures (`poses_bounds.npy` + images,
//!   docs/conventions.md, "LLFF captures"), opened into the same split type.
//! - [`table_check`]: the values of the ray tables and the manifest, checked on load.

pub mod blender;
pub mod camera;
pub mod llff;
pub mod manifest;
pub mod pyramid;
pub mod table_check;

pub use blender::{DatasetSplit, Frame};
