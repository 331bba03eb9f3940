//! # treesph-io
//!
//! Owns what treesph writes to and reads from disk, apart from plots: GADGET format-1
//! snapshots ([`gadget`]) with gas, collisionless and sink particles, and the atomic write
//! every output goes through, so that an interrupted run never leaves a truncated file.
//!
//! It knows the particle store (treesph-core) and nothing else: no scenes, no solvers.
#![warn(missing_docs)]

pub mod gadget;

use std::path::{Path, PathBuf};

/// A file could not be read or written, or holds something malformed.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// Reading or writing failed.
    #[error("{path}: {source}")]
    Os {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is malformed.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong, with the byte offset where known.
        message: String,
    },
}

/// Result with [`IoError`].
pub type Result<T, E = IoError> = std::result::Result<T, E>;

impl IoError {
    /// An OS error on `path`.
    pub fn os(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        IoError::Os { path: path.into(), source }
    }
}

/// Writes `bytes` to `path` atomically: to a temporary file in the same directory, then a
/// rename, so an interrupted run never leaves a truncated file behind.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension(format!("{}.tmp", path.extension().and_then(|e| e.to_str()).unwrap_or("")));
    std::fs::write(&tmp, bytes).map_err(|e| IoError::os(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| IoError::os(path, e))
}
