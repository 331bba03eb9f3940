//! # custom-gravity
//!
//! How a user adds their own gravity solver to treesph without touching any treesph crate:
//! implement [`treesph_core::GravitySolver`] in a crate that depends on `treesph-core` alone,
//! then hand a boxed instance to a simulation (`sim.physics.gravity = vec![Box::new(...)]`).
//!
//! The solver here is direct summation with **Plummer** softening, φ = −Gm/√(r² + ε²): the
//! softening of many older codes, and the convention in which GADGET's 1472-particle Evrard
//! sphere has W₀ = −0.649 at ε = 0.04.

use treesph_core::{limit_by_softening, CoreError, Counter, DVec3, GravitySolver, Module, Particles, Targets, WorkLog};

/// O(N²) direct summation with Plummer softening.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlummerDirect {
    /// Gravitational constant.
    pub gravitational_constant: f64,
    /// Plummer softening length ε.
    pub softening: f64,
}

impl GravitySolver for PlummerDirect {
    fn name(&self) -> &str {
        "plummer-direct"
    }

    fn accumulate(
        &mut self,
        positions: &[DVec3],
        masses: &[f64],
        targets: Targets<'_>,
        _previous_acceleration: Option<&[DVec3]>,
        acceleration: &mut [DVec3],
        potential: &mut [f64],
        work: &mut WorkLog,
    ) -> Result<(), CoreError> {
        if !(self.softening > 0.0 && self.softening.is_finite()) {
            return Err(CoreError::InvalidInput(format!(
                "plummer-direct softening = {} must be positive",
                self.softening
            )));
        }
        let eps2 = self.softening * self.softening;
        let g = self.gravitational_constant;
        let n = positions.len();
        work.time(Module::Gravity, |_| {
            for k in 0..targets.len(n) {
                let i = targets.get(k);
                for j in 0..n {
                    if i == j {
                        continue;
                    }
                    let dx = positions[i] - positions[j];
                    let inv = 1.0 / (dx.length_squared() + eps2).sqrt();
                    acceleration[i] -= g * masses[j] * inv * inv * inv * dx;
                    potential[i] -= g * masses[j] * inv;
                }
            }
        });
        work.count(Counter::GravityInteractions, (targets.len(n) * n.saturating_sub(1)) as u64);
        Ok(())
    }

    fn limit_timesteps(&self, particles: &Particles, limits: &mut [f64]) {
        // GADGET's √(2 η ε / |a|) with η = 0.025.
        limit_by_softening(particles, 0.025, self.softening, limits);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use treesph::{Scene, Simulation};

    #[test]
    fn a_user_solver_runs_the_gadget_evrard_scene() {
        // GADGET's 1472-particle sphere with Plummer ε = 0.04 has W₀ = −0.649 (issue 3); the
        // user's solver, plugged into an unchanged driver, must reproduce it to ±1e-3.
        let json = include_str!("../../../problems/evrard/scene_gadget_1472.json");
        let mut scene = Scene::from_json(json, "evrard_gadget_1472.json").unwrap();
        scene.end_time = 0.05;
        let mut sim = Simulation::from_scene(scene).unwrap();
        sim.physics.gravity = vec![Box::new(PlummerDirect { gravitational_constant: 1.0, softening: 0.04 })];
        sim.advance_to(0.05, &mut |_| {}).unwrap();
        let w0 = sim.diagnostics[0].potential;
        assert!((w0 + 0.649).abs() < 1e-3, "W₀ = {w0}");
        assert!(sim.step > 0 && sim.diagnostics.last().unwrap().kinetic > 0.0);
    }
}
