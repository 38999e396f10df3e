//! Training: the optimiser ([`optim`]), one step of the coarse and fine passes forward and
//! backward ([`trainer`]), validation per scale ([`validation`]) and checkpoints
//! ([`checkpoint`]), and the guards that fail a run which learnt nothing ([`collapse`])
//! or kept skipping non-finite steps ([`skip_guard`]). The loop around them is the train stage ([`crate::stages::train`]);
//! nothing here parses arguments or prints.

pub mod checkpoint;
pub mod collapse;
pub mod optim;
pub mod skip_guard;
pub mod trainer;
pub mod validation;
