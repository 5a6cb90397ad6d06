//! Blocks that fill the mixing slots of the architecture ablations (see [`crate::arch`]).
//!
//! Each file holds one block: its Burn module (the reference), its fused forward and backward
//! on flat buffers, and what its decode step needs. The attention, LayerNorm, linear and head
//! kernels that every architecture shares live in [`crate::attention`], [`crate::fused`] and
//! [`crate::infer`]; the tests of every architecture's composition are in `fused` and the
//! crate's integration tests.

pub mod fusion_mlp;
pub mod mean_agg;
pub mod token_mlp;
