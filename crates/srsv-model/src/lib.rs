//! The SrSv network in Burn: encoder, decoder, sequential value head, KV-cached decode.
//!
//! - [`net::SrsvNet`]: the Burn module and its teacher-forced training pass (one decoder pass
//!   over a [`tree::TokenTree`] that holds the main sequence and every value branch);
//! - [`infer::Inference`]: the rollout path, an incremental decode with a KV cache on plain
//!   `f32` buffers, batched over env copies, tested equal to the Burn forward;
//! - [`checkpoint`]: weights in Burn's burnpack format with the config next to them.
#![warn(missing_docs)]
#![warn(clippy::too_many_lines)]

pub mod arch;
pub mod blocks;
pub mod checkpoint;
pub mod config;
pub mod decoder;
pub mod encoder;
pub mod error;
pub mod expf;
pub mod flat;
pub mod fused;
pub mod heads;
pub mod infer;
pub mod init;
pub mod kernels;
pub mod layers;
pub mod mappo;
pub mod net;
pub mod objective;
pub mod prim;
pub mod tree;
pub mod value;

pub use config::{ActionKind, Arch, SrsvConfig, Successors, VALUE_MODES, ValueMode, branch_len, branch_offset};
pub use error::ModelError;
pub use net::{HostActions, SrsvNet, TrainBatch, TrainOutputs};
