//! Typed errors at the model crate's edge.

use thiserror::Error;

/// What the model crate can refuse.
#[derive(Debug, Error)]
pub enum ModelError {
    /// Invalid sizes or options.
    #[error("invalid model config: {0}")]
    Config(String),
    /// Inputs with the wrong shape or kind.
    #[error("bad model input: {0}")]
    Input(String),
    /// A weights file and the expected configuration disagree.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// File.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// File system failure.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
}
