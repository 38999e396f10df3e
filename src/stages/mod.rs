//! One module per stage binary: each reads its inputs, calls the layers below and writes
//! its outputs atomically. The only layer that decides what a stage writes and prints;
//! `bin/*.rs` parse arguments and call these.

pub mod bench;
pub mod compare;
pub mod font;
pub mod prep;
pub mod render;
pub mod score;
pub mod seeds;
pub mod tradeoff;
pub mod train;
