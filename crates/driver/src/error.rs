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
    /// Reading or writing a file failed, or a file is malformed (names the file and, where
    /// known, the byte offset).
    #[error(transparent)]
    File(#[from] treesph_io::IoError),
    /// The run was asked to stop (SIGINT, SIGTERM, or [`crate::Simulation::stop`]) and
    /// stopped between two steps, after writing its checkpoint.
    #[error("stopped at t = {time}, step {step}{}", match checkpoint {
        Some(p) => format!(": checkpoint written to {}; continue with `treesph resume {}`", p.display(), p.parent().map_or(".".into(), |d| d.display().to_string())),
        None => String::new(),
    })]
    Interrupted {
        /// Simulated time.
        time: f64,
        /// Step number.
        step: u64,
        /// The checkpoint written before stopping.
        checkpoint: Option<PathBuf>,
    },
    /// A time step fell below `integrator.min_step`; the run wrote a final snapshot (and a
    /// checkpoint where its state was whole) before stopping.
    #[error("at t = {time}, step {step}: {source}; final snapshot {}{}", snapshot.display(), match checkpoint {
        Some(p) => format!(", checkpoint {}", p.display()),
        None => ", no checkpoint".to_string(),
    })]
    BelowMinimumStep {
        /// Simulated time.
        time: f64,
        /// Step number.
        step: u64,
        /// The integrator's report.
        source: CoreError,
        /// The final snapshot.
        snapshot: PathBuf,
        /// The checkpoint, if one holds the run's state.
        checkpoint: Option<PathBuf>,
    },
    /// Plot rendering failed.
    #[error(transparent)]
    Plot(#[from] treesph_plots::PlotError),
}

impl From<treesph_problems::Error> for Error {
    fn from(e: treesph_problems::Error) -> Self {
        use treesph_problems::Error as P;
        match e {
            P::Field(f) => Error::field(f.field, f.message),
            P::File(f) => Error::File(f),
            P::Plot(p) => Error::Plot(p),
            // A runner's error is the driver's own when the driver ran the problem.
            P::Run(other) => match other.downcast::<Error>() {
                Ok(driver) => *driver,
                Err(other) => Error::field("initial_conditions", other.to_string()),
            },
        }
    }
}

/// Result with the driver's error.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// A scene field error.
    pub fn field(field: impl Into<String>, message: impl Into<String>) -> Self {
        Error::SceneField { field: field.into(), message: message.into() }
    }

    /// An OS error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::File(treesph_io::IoError::os(path, source))
    }
}

/// [`treesph_io::write_atomically`] with the driver's error.
pub fn write_atomically(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    Ok(treesph_io::write_atomically(path, bytes)?)
}
