//! From rays to pixels with a method's networks: the coarse → fine pass ([`pass`]), the
//! chunked, data-parallel driver shared by validation-free rendering ([`chunked`]) and the
//! per-sample dump of one ray ([`inspect`]).

pub mod chunked;
pub mod inspect;
pub mod pass;
