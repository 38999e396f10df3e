//! Datasets on disk, as read by `prep`.
//!
//! - [`blender`]: the Blender / nerf_synthetic layout (`transforms_{split}.json` + RGBA PNGs,
//!   REFERENCE.md §1), validated up front, images decoded one at a time.
//! - [`fixture`]: writes small (or lego-sized) synthetic datasets in that layout, for tests
//!   and benchmarks that must not depend on a download.

pub mod blender;
pub mod fixture;

pub use blender::{BlenderSplit, Frame};
