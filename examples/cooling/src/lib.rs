//! # cooling
//!
//! How a user adds a source term to treesph without touching any treesph crate: implement
//! [`treesph_core::SourceTerms`] in a crate that depends on `treesph-core` alone, then push a
//! boxed instance onto a simulation's sources (`sim.sources.push(Box::new(...))`). The run
//! loop calls it at the documented points of every step; nothing in treesph knows about
//! cooling.
//!
//! The source term here is optically thin radiative cooling with a constant cooling function
//! Λ: the energy radiated per unit volume and time is `Λ n²` with `n = ρ / μ` the number
//! density (μ the mean particle mass), so per unit mass
//!
//! `du/dt = −Λ n² / ρ = −Λ ρ / μ²`.
//!
//! For a uniform gas at rest the density stays constant and `u(t) = u₀ − Λ ρ t / μ²` until the
//! floor is reached. The kick integrates this exactly over each half step (the rate is
//! constant at fixed density) and the timestep limit keeps a step below `safety · u / |du/dt|`,
//! so no particle loses more than that fraction of its energy in one step.

use treesph_core::{CoreError, Kind, Particles, SourceTerms, Targets, WorkLog};

/// Constant-Λ optically thin cooling.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConstantLambdaCooling {
    /// Cooling function Λ (code units: energy × volume / time).
    pub lambda: f64,
    /// Mean particle mass μ in `n = ρ / μ`.
    pub mean_particle_mass: f64,
    /// Specific internal energy below which the gas does not cool.
    pub energy_floor: f64,
    /// Largest fraction of `u` a particle may radiate in one step (the timestep criterion).
    pub safety: f64,
}

impl ConstantLambdaCooling {
    /// `du/dt` of gas at density `density` (before the floor).
    #[inline]
    pub fn rate(&self, density: f64) -> f64 {
        -self.lambda * density / (self.mean_particle_mass * self.mean_particle_mass)
    }
}

impl SourceTerms for ConstantLambdaCooling {
    fn name(&self) -> &str {
        "constant-lambda cooling"
    }

    fn limit_timesteps(&self, particles: &Particles, limits: &mut [f64]) {
        let Some(gas) = &particles.gas else { return };
        for (i, dt) in limits.iter_mut().enumerate().take(gas.len()) {
            let (u, rate) = (gas.internal_energy[i], self.rate(gas.density[i]));
            if rate < 0.0 && u > self.energy_floor {
                *dt = dt.min(self.safety * u / -rate);
            }
        }
    }

    fn kick(
        &mut self,
        particles: &mut Particles,
        targets: Targets<'_>,
        dt: f64,
        _: &mut WorkLog,
    ) -> Result<(), CoreError> {
        let n_gas = particles.count(Kind::Gas);
        let Some(gas) = &mut particles.gas else { return Ok(()) };
        for k in 0..targets.len(n_gas) {
            let i = targets.get(k);
            if i >= n_gas {
                break;
            }
            let u = &mut gas.internal_energy[i];
            if *u > self.energy_floor {
                *u = (*u + self.rate(gas.density[i]) * dt).max(self.energy_floor);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use treesph::{Scene, Simulation};

    #[test]
    fn uniform_static_gas_cools_as_the_analytic_solution() {
        // The Sedov scene's periodic unit box at spacing 1/12 without the blast: a uniform
        // lattice at rest, ρ = 1, u₀ = 1.5 (P = 1 for γ = 5/3). Λ = 0.5, μ = 1: du/dt = −0.5
        // until the floor 0.1 at t = 2.8; run to t = 2.0, where u = 0.5.
        let mut scene = Scene::from_json(include_str!("../../../problems/sedov/scene.json"), "sedov.json").unwrap();
        scene.initial_conditions =
            treesph::scene::InitialConditionsSpec::SedovBlast(treesph::problems::sedov::SedovBlast {
                spacing: 1.0 / 12.0,
                energy: 1e-12,
                background_pressure: 1.0,
                injection_neighbours: 1,
                lattice: Default::default(),
            });
        scene.end_time = 2.0;
        scene.integrator.max_step = 0.05;
        scene.output.snapshot_times.clear();
        let mut sim = Simulation::from_scene(scene).unwrap();
        let cooling = ConstantLambdaCooling { lambda: 0.5, mean_particle_mass: 1.0, energy_floor: 0.1, safety: 0.1 };
        sim.sources.push(Box::new(cooling));
        let mut worst_code: f64 = 0.0;
        let mut worst_continuum: f64 = 0.0;
        let mut rows = 0;
        sim.start().unwrap();
        let rho_sph = sim.particles.gas.as_ref().unwrap().density[0];
        sim.advance_to(2.0, &mut |s| {
            let gas = s.particles.gas.as_ref().unwrap();
            // Truth with the code's own (lattice) density at t = 0. The density is re-solved at
            // every step to the h iteration's tolerance (|Δh|/h ≤ 1e-6), which moves it by up
            // to ~1e-6 relative; the integration itself is exact for a constant rate.
            let u_code = 1.5 - cooling.lambda * rho_sph * s.time;
            // Truth with the continuum density ρ = 1: off by the kernel's lattice density bias
            // (cubic spline, N_ngb = 64: 1.1e-3 of ρ, so ≤ 1.1e-3 × 0.5 × 2 / 0.5 = 2.2e-3 of u).
            let u_continuum = 1.5 - cooling.lambda * 1.0 * s.time;
            for &u in &gas.internal_energy {
                worst_code = worst_code.max((u / u_code - 1.0).abs());
                worst_continuum = worst_continuum.max((u / u_continuum - 1.0).abs());
            }
            rows += 1;
        })
        .unwrap();
        let u_end = sim.particles.gas.as_ref().unwrap().internal_energy[0];
        eprintln!(
            "{rows} steps; u(2) = {u_end}; max relative error vs u(t) with the SPH density {worst_code:.2e}, \
             with ρ = 1 {worst_continuum:.2e}; SPH density {rho_sph}"
        );
        assert!(rows >= 40, "the cooling timestep limit (≤ 0.1 u/|du/dt|) must act: {rows} steps");
        assert!(worst_code < 1e-6, "u(t) off the analytic line by {worst_code:e}");
        assert!(worst_continuum < 3e-3, "u(t) off the continuum line by {worst_continuum:e}");
        // Uniform cooling changes no pressure gradient: the gas stays at rest, up to the
        // pressure noise of the density re-solve (~1e-7 relative; measured |v| 1.7e-6, while
        // the sound speed is ~1).
        let v_max = sim.particles.velocities.iter().map(|v| v.length()).fold(0.0, f64::max);
        assert!(v_max < 1e-5, "the cooling gas moved: |v| = {v_max:e}");
    }
}
