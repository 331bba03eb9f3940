//! Composition of the force solvers a scene turns on, as one [`ForceModel`].

use glam::DVec3;
use treesph_core::{CoreError, ForceModel, GravitySolver, HydroInput, HydroScheme, Particles, WorkLog};

/// The solvers of one scene. Empty `gravity` and `None` hydro mean those physics are off and
/// cost nothing.
pub struct Physics {
    /// Gravity sources, called in turn; each adds its acceleration and potential.
    pub gravity: Vec<Box<dyn GravitySolver>>,
    /// SPH scheme.
    pub hydro: Option<Box<dyn HydroScheme>>,
    previous_gravity: Vec<DVec3>,
    has_previous: bool,
}

impl Physics {
    /// Composes the given solvers.
    pub fn new(gravity: Vec<Box<dyn GravitySolver>>, hydro: Option<Box<dyn HydroScheme>>) -> Self {
        Self { gravity, hydro, previous_gravity: Vec::new(), has_previous: false }
    }

    /// Forgets the previous gravitational accelerations (after particles are replaced).
    pub fn reset(&mut self) {
        self.has_previous = false;
    }
}

impl ForceModel for Physics {
    fn evaluate(&mut self, particles: &mut Particles, work: &mut WorkLog) -> Result<(), CoreError> {
        // A cheap O(N) check each evaluation: a NaN is reported at the step it appears, naming
        // the particle, instead of spreading silently.
        particles.validate()?;
        let n = particles.len();
        particles.accelerations.iter_mut().for_each(|a| *a = DVec3::ZERO);
        if !self.gravity.is_empty() {
            let g = particles.gravity.get_or_insert_with(|| treesph_core::GravityFields::new(n));
            self.previous_gravity.clear();
            self.previous_gravity.extend_from_slice(&g.acceleration);
            g.acceleration.iter_mut().for_each(|a| *a = DVec3::ZERO);
            g.potential.iter_mut().for_each(|p| *p = 0.0);
            g.external_potential.iter_mut().for_each(|p| *p = 0.0);
            let previous = if self.has_previous { Some(self.previous_gravity.as_slice()) } else { None };
            for solver in &mut self.gravity {
                if solver.is_external() {
                    solver.accumulate(
                        &particles.positions,
                        &particles.masses,
                        previous,
                        &mut g.acceleration,
                        &mut g.external_potential,
                        work,
                    )?;
                } else {
                    solver.accumulate(
                        &particles.positions,
                        &particles.masses,
                        previous,
                        &mut g.acceleration,
                        &mut g.potential,
                        work,
                    )?;
                }
            }
            for (a, ga) in particles.accelerations.iter_mut().zip(&g.acceleration) {
                *a += *ga;
            }
            self.has_previous = true;
        }
        if let Some(hydro) = &mut self.hydro {
            let gas = particles.gas.as_mut().ok_or_else(|| {
                CoreError::InvalidInput("a hydro scheme is on but the particles carry no gas fields".into())
            })?;
            let input = HydroInput {
                positions: &particles.positions,
                velocities: &particles.velocities,
                masses: &particles.masses,
                domain: &particles.domain,
            };
            hydro.compute(input, gas, work)?;
            for (a, ha) in particles.accelerations.iter_mut().zip(&gas.acceleration) {
                *a += *ha;
            }
        }
        Ok(())
    }

    fn softening_length(&self) -> f64 {
        self.gravity.iter().map(|g| g.softening_length()).filter(|&e| e > 0.0).fold(0.0, |a: f64, e| {
            if a == 0.0 {
                e
            } else {
                a.min(e)
            }
        })
    }

    fn evolves_internal_energy(&self) -> bool {
        self.hydro.as_ref().is_some_and(|h| h.evolves_internal_energy())
    }
}
