//! The driver as the test problems' [`Runner`]: each problem folder (crate treesph-problems)
//! asks for runs of its scene; [`DriverRunner`] parses the scene, applies the request (and
//! an optional tweak of any block), drops the outputs a validation run does not write, and
//! runs it with the driver.

use treesph_driver::{Result, Scene, Simulation};
use treesph_problems::{Finished, RunRequest, Runner};

/// Runs a scene (JSON text) with a tweak, to its `end_time`.
pub fn run_scene(json: &str, name: &str, tweak: impl FnOnce(&mut Scene)) -> Result<Simulation> {
    run_scene_observed(json, name, tweak, &mut |_| {})
}

/// [`run_scene`], calling `observe` at t = 0 and after every step.
pub fn run_scene_observed(
    json: &str,
    name: &str,
    tweak: impl FnOnce(&mut Scene),
    observe: &mut dyn FnMut(&Simulation),
) -> Result<Simulation> {
    let mut scene = Scene::from_json(json, name)?;
    tweak(&mut scene);
    scene.validate()?;
    let end = scene.end_time;
    let mut sim = Simulation::from_scene(scene)?;
    sim.start()?;
    observe(&sim);
    sim.advance_to(end, observe)?;
    Ok(sim)
}

/// The driver as a [`Runner`], with a tweak applied to every scene it runs (none by
/// default; the accuracy/cost study changes solver settings through it).
pub struct DriverRunner<F = fn(&mut Scene)> {
    tweak: F,
}

impl DriverRunner {
    /// Runs scenes as the problems ask for them.
    pub fn new() -> Self {
        DriverRunner { tweak: |_| {} }
    }
}

impl Default for DriverRunner {
    fn default() -> Self {
        Self::new()
    }
}

impl<F: Fn(&mut Scene)> DriverRunner<F> {
    /// Runs scenes with `tweak` applied after the request.
    pub fn with_tweak(tweak: F) -> Self {
        DriverRunner { tweak }
    }
}

impl<F: Fn(&mut Scene)> Runner for DriverRunner<F> {
    fn run(
        &self,
        request: RunRequest<'_>,
        observe: &mut dyn FnMut(&treesph_core::Particles, f64),
    ) -> std::result::Result<Finished, treesph_problems::Error> {
        let boxed = |e: treesph_driver::Error| treesph_problems::Error::Run(Box::new(e));
        let sim = run_scene_observed(
            request.scene,
            request.source_name,
            |s| {
                if let Some(ic) = request.initial_conditions {
                    s.initial_conditions = ic;
                }
                if let Some(end) = request.end_time {
                    s.end_time = end;
                }
                // Validation runs write nothing of their own, and output times would shorten
                // steps to hit them.
                s.output.snapshot_times.clear();
                s.output.profile_time = None;
                s.output.column_density = None;
                (self.tweak)(s);
            },
            &mut |sim| observe(&sim.particles, sim.time),
        )
        .map_err(boxed)?;
        Ok(Finished { time: sim.time, steps: sim.step, diagnostics: sim.diagnostics, particles: sim.particles })
    }
}
