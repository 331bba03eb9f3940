//! The two swap points of treesph.
//!
//! Why this shape: the run loop needs from gravity only "acceleration and potential at each
//! particle" and from hydro only "acceleration, `du/dt` and a signal velocity at each gas
//! particle". Anything richer (a shared tree, neighbour lists, multipoles) would tie the two
//! sides together and make one impossible to replace without the other. Each solver keeps its
//! own scratch state (`&mut self`) so that it can reuse allocations between steps.

use crate::{CoreError, Domain, GasFields, WorkLog};
use glam::DVec3;

/// A source of gravitational acceleration: a self-gravity solver (Barnes–Hut tree, direct
/// summation) or a fixed external potential.
///
/// Implementations **add** their contribution to `acceleration` and `potential`; the driver
/// zeroes both before calling the first solver, so several solvers (self-gravity plus an
/// external field) compose by being called in turn.
pub trait GravitySolver: Send {
    /// Short name for reports (`"barnes-hut"`, `"direct"`, `"plummer-potential"`).
    fn name(&self) -> &str;

    /// Adds the acceleration and potential per unit mass at every particle.
    ///
    /// `previous_acceleration` is the total gravitational acceleration of the last evaluation
    /// (same particle order), for relative opening criteria; `None` on the first call.
    fn accumulate(
        &mut self,
        positions: &[DVec3],
        masses: &[f64],
        previous_acceleration: Option<&[DVec3]>,
        acceleration: &mut [DVec3],
        potential: &mut [f64],
        work: &mut WorkLog,
    ) -> Result<(), CoreError>;

    /// Plummer-equivalent softening length ε, used by the gravity timestep criterion
    /// `Δt = √(2ηε/|a|)`; 0 if the solver has none.
    fn softening_length(&self) -> f64 {
        0.0
    }

    /// True for external (fixed) potentials: their potential energy is `Σ m φ`, not half of it.
    fn is_external(&self) -> bool {
        false
    }
}

/// What a hydro scheme reads besides the gas fields.
#[derive(Debug, Clone, Copy)]
pub struct HydroInput<'a> {
    /// Positions.
    pub positions: &'a [DVec3],
    /// Velocities at the force-evaluation time (predicted, in a KDK step).
    pub velocities: &'a [DVec3],
    /// Masses.
    pub masses: &'a [f64],
    /// Open space or periodic box.
    pub domain: &'a Domain,
}

/// An SPH scheme: density (and smoothing length), EOS, and the momentum and energy equations.
///
/// `compute` reads `internal_energy` and the previous `smoothing_length` (as a first guess) and
/// writes every other field of [`GasFields`], in particular `acceleration`,
/// `internal_energy_rate` and `max_signal_velocity`.
pub trait HydroScheme: Send {
    /// Short name for reports (`"grad-h"`, `"classic"`).
    fn name(&self) -> &str;

    /// Evaluates density, pressure and hydro forces for all gas particles.
    fn compute(&mut self, input: HydroInput<'_>, gas: &mut GasFields, work: &mut WorkLog) -> Result<(), CoreError>;

    /// False for EOS without an energy equation (isothermal, barotropic): the integrator then
    /// leaves `internal_energy` untouched.
    fn evolves_internal_energy(&self) -> bool {
        true
    }
}

/// Everything that produces forces for the integrator: the driver composes gravity and hydro
/// solvers into one `ForceModel`; the integrator sees nothing else.
pub trait ForceModel {
    /// Writes `particles.accelerations` (total) and, for gas, `internal_energy_rate`,
    /// `max_signal_velocity` and the other gas fields, at the current positions and velocities.
    fn evaluate(&mut self, particles: &mut crate::Particles, work: &mut WorkLog) -> Result<(), CoreError>;

    /// Plummer-equivalent gravitational softening for the `√(2ηε/|a|)` criterion; 0 if none.
    fn softening_length(&self) -> f64;

    /// Whether `internal_energy` is integrated (false without gas or for isothermal gas).
    fn evolves_internal_energy(&self) -> bool;
}
