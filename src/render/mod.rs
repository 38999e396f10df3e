//! From rays to pixels with a method's networks: the hierarchical coarse → fine pass and
//! the data-parallel drivers shared by training, validation and the render stage.

pub mod pass;
