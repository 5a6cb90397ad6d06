//! Typed errors at the env crate's edge.

use thiserror::Error;

/// Everything an env can refuse.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum EnvError {
    /// A configuration value is out of its domain.
    #[error("invalid env config: `{key}` = {}: {reason}", quote_short(value))]
    InvalidConfig {
        /// Config key (dotted path inside `[env]`).
        key: String,
        /// The offending value, as written.
        value: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The env name is not one srsv knows.
    #[error("unknown env `{0}` (known: {1})")]
    UnknownEnv(String, String),
    /// Random placement ran out of retries.
    #[error("cannot place {what} after {tries} tries: {hint}")]
    PlacementFailed {
        /// What could not be placed.
        what: String,
        /// How many tries were made in total.
        tries: usize,
        /// What to change.
        hint: String,
    },
    /// The joint action does not have the expected shape or kind.
    #[error("bad action: {0}")]
    BadAction(String),
    /// A snapshot could not be restored.
    #[error("bad env snapshot: {0}")]
    BadSnapshot(String),
}

impl EnvError {
    /// Shorthand for [`EnvError::InvalidConfig`].
    pub fn config(key: &str, value: impl ToString, reason: impl Into<String>) -> Self {
        EnvError::InvalidConfig { key: key.to_string(), value: value.to_string(), reason: reason.into() }
    }
}

/// At most the first 60 characters of a value quoted in a message (a value read from a file
/// may be anything, a whole file included).
pub fn quote_short(value: &str) -> String {
    quote_at_most(value, 60)
}

/// At most the first `chars` characters of `value`, then its length in bytes.
pub fn quote_at_most(value: &str, chars: usize) -> String {
    match value.char_indices().nth(chars) {
        Some((i, _)) => format!("{}... ({} bytes)", &value[..i], value.len()),
        None => value.to_string(),
    }
}
