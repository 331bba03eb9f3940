use std::fmt;

/// Errors a solver reports to the driver. Each names what caused it (a particle index, a
/// parameter) so the user can find the bad input.
#[derive(Debug, Clone, PartialEq)]
pub enum CoreError {
    /// A particle field holds NaN or ±∞.
    NonFinite {
        /// Which field (`"position"`, `"velocity"`, `"mass"`, ...).
        field: &'static str,
        /// Index of the particle in the storage order at the time of the check.
        particle: usize,
    },
    /// A field that must be positive (mass, density, smoothing length) is not.
    NotPositive {
        /// Which field.
        field: &'static str,
        /// Index of the particle.
        particle: usize,
        /// The offending value.
        value: f64,
    },
    /// The smoothing-length iteration of one particle did not converge.
    SmoothingLengthNotConverged {
        /// Index of the particle.
        particle: usize,
        /// Last smoothing length tried.
        smoothing_length: f64,
        /// Iterations spent.
        iterations: usize,
    },
    /// A solver was asked for something inconsistent with its configuration.
    InvalidInput(String),
}

impl fmt::Display for CoreError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CoreError::NonFinite { field, particle } => {
                write!(f, "particle {particle}: {field} is not finite (NaN or infinite)")
            }
            CoreError::NotPositive { field, particle, value } => {
                write!(f, "particle {particle}: {field} must be positive, got {value}")
            }
            CoreError::SmoothingLengthNotConverged { particle, smoothing_length, iterations } => write!(
                f,
                "particle {particle}: smoothing length did not converge after {iterations} iterations (last h = {smoothing_length})"
            ),
            CoreError::InvalidInput(msg) => write!(f, "{msg}"),
        }
    }
}

impl std::error::Error for CoreError {}
