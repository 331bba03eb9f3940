//! Errors of the driver. Each variant says where the problem is: a scene field, a file, a
//! particle.

use std::path::PathBuf;
use treesph_core::CoreError;

/// Anything that can stop a run.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The scene file is not valid JSON or has unknown/mistyped fields (serde names them).
    #[error("scene {source_name}: {message}")]
    SceneParse {
        /// File name or `<embedded>`.
        source_name: String,
        /// serde's message, which names the field and the line.
        message: String,
    },
    /// A scene field has a value out of range or contradicts another field.
    #[error("scene field `{field}`: {message}")]
    SceneField {
        /// Dotted path of the field (`gravity.softening`).
        field: String,
        /// What is wrong.
        message: String,
    },
    /// A solver rejected the state (non-finite values, unconverged h, ...).
    #[error("at t = {time}, step {step}: {source}")]
    Physics {
        /// Simulated time.
        time: f64,
        /// Step number.
        step: u64,
        /// The solver's error.
        source: CoreError,
    },
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A snapshot or data file is malformed.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong, with the byte offset where known.
        message: String,
    },
    /// Plot rendering failed.
    #[error("plot {path}: {message}")]
    Plot {
        /// The PNG being written.
        path: PathBuf,
        /// plotters' message.
        message: String,
    },
}

/// Result with the driver's error.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub(crate) fn field(field: impl Into<String>, message: impl Into<String>) -> Self {
        Error::SceneField { field: field.into(), message: message.into() }
    }

    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io { path: path.into(), source }
    }
}

/// Writes `bytes` to `path` atomically: to a temporary file in the same directory, then a
/// rename, so an interrupted run never leaves a truncated file behind.
pub fn write_atomically(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension(format!("{}.tmp", path.extension().and_then(|e| e.to_str()).unwrap_or("")));
    std::fs::write(&tmp, bytes).map_err(|e| Error::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}
