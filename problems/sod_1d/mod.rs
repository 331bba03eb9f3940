//! The Sod tube in one dimension (`hydro.dimensions = 1`): GANDALF's shock-tube bar is a 1D
//! test. Set-up, truth and measure are [`crate::sod`]'s ([`crate::sod::SodTube`] makes the 1D
//! tube when the scene's hydro is one-dimensional); the ladder halves the spacing from
//! 0.0025.

use crate::sod::{climb_tube, sod_errors, L1Errors};
use crate::{Error, Finished, InitialConditionsSpec, ProblemResult, RunRequest, Runner, ValidateOptions};

/// The scene (`problems/sod_1d/scene.json`).
pub const SCENE: &str = include_str!("scene.json");

/// The 1D tube at dense-side spacing `spacing`: L1 errors at t = 0.2 over the same particles
/// as [`crate::sod::run`].
pub fn run(runner: &dyn Runner, spacing: f64) -> Result<(Finished, L1Errors), Error> {
    let edit = |ic: &mut InitialConditionsSpec| {
        if let InitialConditionsSpec::SodTube(tube) = ic {
            tube.spacing = spacing;
        }
    };
    let run = runner.run(RunRequest::new(SCENE, "sod_1d/scene.json").with_edited_initial_conditions(edit), &mut |_, _| {})?;
    let e = sod_errors(&run.particles, run.time, 1.4);
    Ok((run, e))
}

/// The Sod tube in one dimension against the exact Riemann solution.
pub fn ladder(
    options: &ValidateOptions,
    runner: &dyn Runner,
    progress: &mut dyn FnMut(&str),
) -> Result<ProblemResult, Error> {
    climb_tube(
        options,
        progress,
        "sod_1d",
        &[0.0025, 0.00125, 0.000625],
        |d| run(runner, d),
        "treesph run problems/sod_1d/scene.json",
    )
}
