//! The one error type of the library.
//!
//! Every variant renders as a single line that names where the problem is:
//! a file and line, a file and field path, or the candidate that failed.

use thiserror::Error;

/// Errors raised by kilc. Each displays as one line fit for `error: ...`.
#[derive(Debug, Error)]
pub enum KilcError {
    /// Malformed or invalid input at a location (`file:line`, `file: field`, ...).
    #[error("{location}: {message}")]
    Input {
        /// Where: `FILE:LINE`, `FILE: field.path`, or a field path alone.
        location: String,
        /// What is wrong, in plain words.
        message: String,
    },
    /// The closed loop `1 + P C` has a pole on or outside the unit circle.
    #[error(
        "{origin}: closed loop is unstable: pole {worst} has |p| = {modulus:.6} >= 1 ({count} of {total} poles outside the open unit disk)"
    )]
    Unstable {
        /// The model file (or description) whose loop is unstable.
        origin: String,
        /// The pole of largest modulus, formatted `re+imj`.
        worst: String,
        /// Its modulus.
        modulus: f64,
        /// How many poles are not strictly inside the unit disk.
        count: usize,
        /// Number of closed-loop poles.
        total: usize,
    },
    /// A numerical computation failed (not positive definite, non-finite, ...).
    #[error("numerical failure in {what}: {reason}")]
    Numerical {
        /// The computation or candidate that failed.
        what: String,
        /// Why, for instance `non-positive pivot 17`.
        reason: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The path involved.
        path: String,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
}

impl KilcError {
    /// Shorthand for an [`KilcError::Input`] error.
    pub fn input(location: impl Into<String>, message: impl Into<String>) -> Self {
        KilcError::Input { location: location.into(), message: message.into() }
    }

    /// Shorthand for a [`KilcError::Numerical`] error.
    pub fn numerical(what: impl Into<String>, reason: impl Into<String>) -> Self {
        KilcError::Numerical { what: what.into(), reason: reason.into() }
    }

    /// Prefix the location of an input error (e.g. add the file name to a field path).
    pub fn at(self, prefix: &str) -> Self {
        match self {
            KilcError::Input { location, message } if location.is_empty() => KilcError::Input { location: prefix.to_string(), message },
            KilcError::Input { location, message } => KilcError::Input { location: format!("{prefix}: {location}"), message },
            other => other,
        }
    }
}

/// Result alias used throughout the crate.
pub type Result<T> = std::result::Result<T, KilcError>;
