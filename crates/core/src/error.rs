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
    /// A particle (or the global step) needs a time step below the scene's `min_step`.
    StepBelowMinimum {
        /// The particle, with individual steps.
        particle: Option<usize>,
        /// The step it needs.
        step: f64,
        /// `integrator.min_step`.
        min_step: f64,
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
            CoreError::StepBelowMinimum { particle: Some(i), step, min_step } => {
                write!(f, "particle {i} needs a timestep of {step:e}, below integrator.min_step = {min_step:e}")
            }
            CoreError::StepBelowMinimum { particle: None, step, min_step } => {
                write!(f, "timestep {step:e} fell below integrator.min_step = {min_step:e}")
            }
            CoreError::InvalidInput(msg) => write!(f, "{msg}"),
        }
    }
}

impl std::error::Error for CoreError {}

/// A configuration value that is out of range or contradicts another, with the dotted path of
/// the field (`viscosity.alpha`). Each parameter type's `validate` reports paths relative to
/// itself; the scene prefixes its block (`hydro.viscosity.alpha`) with [`FieldError::within`].
#[derive(Debug, Clone, PartialEq)]
pub struct FieldError {
    /// Dotted path of the field.
    pub field: String,
    /// What is wrong.
    pub message: String,
}

impl FieldError {
    /// An error on `field`.
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self { field: field.into(), message: message.into() }
    }

    /// The same error seen from the enclosing block `prefix`.
    pub fn within(self, prefix: &str) -> Self {
        Self { field: format!("{prefix}.{}", self.field), message: self.message }
    }
}

impl fmt::Display for FieldError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "`{}`: {}", self.field, self.message)
    }
}

impl std::error::Error for FieldError {}

impl From<FieldError> for CoreError {
    fn from(e: FieldError) -> Self {
        CoreError::InvalidInput(format!("field {e}"))
    }
}

/// `Ok` if `value` is positive and finite, else an error naming `field`.
pub fn positive(field: &str, value: f64) -> Result<(), FieldError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(FieldError::new(field, format!("must be positive and finite, got {value}")))
    }
}

/// `Ok` if `value` is non-negative and finite, else an error naming `field`.
pub fn non_negative(field: &str, value: f64) -> Result<(), FieldError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(FieldError::new(field, format!("must be non-negative and finite, got {value}")))
    }
}
