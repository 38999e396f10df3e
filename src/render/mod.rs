//! From rays to pixels with a method's networks: the coarse → fine pass ([`pass`]), the
//! chunked, data-parallel driver shared by validation-free rendering ([`chunked`]) and the
//! per-sample dump of one ray ([`inspect`]). What differs between methods is asked of the
//! [`crate::method::Method`]; nothing here reads a method's name or fields, or any file.

pub mod chunked;
pub mod density;
pub mod inspect;
pub mod pass;
