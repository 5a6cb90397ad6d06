//! Typed errors of the trainer crate, sorted into "bad input" (exit code 2) and "internal".

use std::path::PathBuf;

use srsv_envs::EnvError;
// The reason may quote the value in full (a parser's "invalid type: string ..."): cut to 300
// characters, so a huge `--set` value stays a readable line.
use srsv_envs::error::{quote_at_most, quote_short};
use thiserror::Error;

/// A problem with what the user gave us: files, keys, values, flags.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Read {
        /// File.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// TOML syntax or schema error with its position.
    #[error("{path}:{line}:{column}: {message}")]
    Parse {
        /// File (or `--set`).
        path: String,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// What is wrong.
        message: String,
    },
    /// A value outside its domain.
    #[error("{source_name}: `{key}` = {}: {reason}", srsv_envs::error::quote_short(value))]
    Invalid {
        /// Where the value came from (file or `--set`).
        source_name: String,
        /// Dotted key.
        key: String,
        /// Value as written.
        value: String,
        /// What is wrong with it.
        reason: String,
    },
    /// An `--unset KEY` the file cannot give.
    #[error("--unset {key}: {reason}")]
    BadUnset {
        /// The key as given.
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// A malformed `--set key=value`.
    #[error("--set {}: {}", quote_short(assignment), quote_at_most(reason, 300))]
    BadSet {
        /// The assignment as given.
        assignment: String,
        /// What is wrong.
        reason: String,
    },
    /// Anything else the user must fix (a flag combination, a recording, a run folder).
    #[error("{0}")]
    Other(String),
}

/// Exit code of a run that diverged (NaN or infinite numbers).
pub const DIVERGED_EXIT_CODE: u8 = 3;

/// Every error of the trainer crate.
#[derive(Debug, Error)]
pub enum Error {
    /// Bad user input.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The env refused a config or an action.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// File system failure while writing outputs.
    #[error("{path}: {source}")]
    Io {
        /// File or folder.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// Training diverged: a loss, a gradient, a weight, a value or an action is not finite.
    /// Not bad input; the checkpoints of the last good epoch stay as they were.
    #[error("training diverged: {0}")]
    Diverged(String),
    /// A failure that is not the user's (a bug).
    #[error("{0}")]
    Internal(String),
}

impl Error {
    /// Process exit code: 2 for bad input, 3 for a diverged run, 1 for everything else.
    pub fn exit_code(&self) -> u8 {
        match self {
            Error::Config(_) | Error::Env(_) => 2,
            Error::Diverged(_) => DIVERGED_EXIT_CODE,
            Error::Io { .. } | Error::Internal(_) => 1,
        }
    }

    /// Shorthand for an [`Error::Io`].
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io { path: path.into(), source }
    }

    /// Shorthand for bad input described in words.
    pub fn input(msg: impl Into<String>) -> Self {
        Error::Config(ConfigError::Other(msg.into()))
    }
}

/// Result alias of the trainer crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
