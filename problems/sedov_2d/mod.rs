//! The Sedov blast in two dimensions as GANDALF's test runs it (its L1(P) bar is a 2D test):
//! [`crate::sedov::SedovBlast`] on a hexagonal lattice when the scene's hydro is
//! two-dimensional, against the cylindrical similarity solution (ν = 2), to t = 0.5.

use crate::sedov::similarity::Sedov;
use crate::sedov::{panels, sedov_absolute_pressure_l1, sedov_measurement_in, SedovMeasurement};
use crate::suite::{climb, Measured};
use crate::{Error, Finished, InitialConditionsSpec, ProblemResult, RunRequest, Runner, ValidateOptions};

/// The scene (`problems/sedov_2d/scene.json`).
pub const SCENE: &str = include_str!("scene.json");

/// A 2D Sedov run with its measures.
pub struct Sedov2dRun {
    /// The finished run (t = 0.5).
    pub run: Finished,
    /// The measurements of [`sedov_measurement_in`] against the cylindrical solution.
    pub measurement: SedovMeasurement,
    /// GANDALF's norm: mean |P − P_exact| over 0.4 < r < 1 ([`sedov_absolute_pressure_l1`]).
    pub gandalf_pressure_l1: f64,
}

/// The 2D blast with `rows` × `rows` particles, to t = 0.5.
pub fn run(runner: &dyn Runner, rows: usize) -> Result<Sedov2dRun, Error> {
    let edit = |ic: &mut InitialConditionsSpec| {
        if let InitialConditionsSpec::SedovBlast(blast) = ic {
            blast.spacing = 2.0 / rows as f64;
        }
    };
    let run = runner.run(RunRequest::new(SCENE, "sedov_2d/scene.json").with_edited_initial_conditions(edit), &mut |_, _| {})?;
    let sedov = Sedov::with_dimensions(5.0 / 3.0, 2);
    let measurement = sedov_measurement_in(&run.particles, run.time, &sedov, 1.0, 1.0);
    let gandalf_pressure_l1 = sedov_absolute_pressure_l1(&run.particles, run.time, &sedov, 1.0, 1.0, 0.4, 1.0);
    Ok(Sedov2dRun { run, measurement, gandalf_pressure_l1 })
}

/// The Sedov blast in 2D against the cylindrical similarity solution.
pub fn ladder(
    options: &ValidateOptions,
    runner: &dyn Runner,
    progress: &mut dyn FnMut(&str),
) -> Result<ProblemResult, Error> {
    let (rows, sim) = climb(
        options,
        &[64usize, 128, 256],
        progress,
        "sedov_2d",
        |c| format!("{c}^2"),
        |c, _| 1.0 / c as f64,
        |c| {
            let r = run(runner, c)?;
            let m = r.measurement;
            let errors = vec![
                ("|R_s/R_exact - 1|", (m.shock_radius / m.exact_shock_radius - 1.0).abs()),
                ("GANDALF L1(P)", r.gandalf_pressure_l1),
                ("L1(rho)/rho_s", m.errors.density),
                ("L1(P)/P_s", m.errors.pressure),
            ];
            Ok(Measured { particles: r.run.particles.len(), errors, result: r.run })
        },
    )?;
    let sedov = Sedov::with_dimensions(5.0 / 3.0, 2);
    let plot = panels(options, "sedov_2d", &sim, &sedov, &rows.last().unwrap().resolution)?;
    Ok(ProblemResult {
        name: "sedov_2d",
        truth: "cylindrical Sedov-Taylor solution (problems/sedov/similarity.rs, nu = 2), R_s = 1.1538 (E t^2/rho)^(1/4); GANDALF L1(P) = mean |P - P_exact| over 0.4 < r < 1 (absolute r, its test's norm); the other L1 over 0.4 < r/R_s < 1 normalised by the post-shock values",
        command: "treesph run problems/sedov_2d/scene.json".into(),
        rows,
        plot,
        errors_converge: true,
    })
}
