//! The test problems as runs: each function runs a problem's scene (from `scenes/`, embedded
//! at compile time) at one resolution and returns the simulation and its measures against the
//! truth (treesph-analysis). The CI bars in `tests/` call these at their smallest resolution;
//! the suite ([`crate::suite`]) climbs a ladder of resolutions.

use treesph_analysis::analytic::sedov::Sedov;
pub use treesph_analysis::measures::*;
use treesph_driver::{Result, Scene, Simulation};

/// Runs a scene file from `scenes/` (embedded at compile time) with a tweak, to `end_time`.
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

/// Embedded problem scenes.
pub mod scenes {
    /// `scenes/sod.json`.
    pub const SOD: &str = include_str!("../../../scenes/sod.json");
    /// `scenes/sedov_2d.json`.
    pub const SEDOV_2D: &str = include_str!("../../../scenes/sedov_2d.json");
    /// `scenes/sod_1d.json`.
    pub const SOD_1D: &str = include_str!("../../../scenes/sod_1d.json");
    /// `scenes/sedov.json`.
    pub const SEDOV: &str = include_str!("../../../scenes/sedov.json");
    /// `scenes/noh.json`.
    pub const NOH: &str = include_str!("../../../scenes/noh.json");
    /// `scenes/plummer.json`.
    pub const PLUMMER: &str = include_str!("../../../scenes/plummer.json");
    /// `scenes/cold_collapse.json`.
    pub const COLD_COLLAPSE: &str = include_str!("../../../scenes/cold_collapse.json");
    /// `scenes/gresho.json`.
    pub const GRESHO: &str = include_str!("../../../scenes/gresho.json");
    /// `scenes/polytrope.json`.
    pub const POLYTROPE: &str = include_str!("../../../scenes/polytrope.json");
    /// `scenes/kelvin_helmholtz.json`.
    pub const KELVIN_HELMHOLTZ: &str = include_str!("../../../scenes/kelvin_helmholtz.json");
}

/// Sod tube at dense-side spacing `spacing`: L1 errors at t = 0.2.
pub fn sod(spacing: f64) -> Result<(Simulation, L1Errors)> {
    let sim = run_scene(scenes::SOD, "sod.json", |s| {
        s.initial_conditions = treesph_driver::scene::InitialConditionsSpec::SodTube {
            spacing,
            // The light side's support (3.63 × its spacing 2 × `spacing` for 200 neighbours)
            // must stay below half the periodic width: 16 × `spacing` at least.
            width: (16.0 * spacing).max(0.1),
            lattice: Default::default(),
        };
        s.output.snapshot_times.clear();
    })?;
    let e = sod_errors(&sim.particles, sim.time, 1.4);
    Ok((sim, e))
}

/// The Sod tube in one dimension (scenes/sod_1d.json) at dense-side spacing `spacing`: L1
/// errors at t = 0.2 over the same particles as [`sod`].
pub fn sod_1d(spacing: f64) -> Result<(Simulation, L1Errors)> {
    let sim = run_scene(scenes::SOD_1D, "sod_1d.json", |s| {
        if let treesph_driver::scene::InitialConditionsSpec::SodTube { spacing: d, .. } = &mut s.initial_conditions {
            *d = spacing;
        }
        s.output.snapshot_times.clear();
    })?;
    let e = sod_errors(&sim.particles, sim.time, 1.4);
    Ok((sim, e))
}

/// Sedov blast at spacing `spacing` to t = 0.05.
pub fn sedov(spacing: f64) -> Result<(Simulation, SedovMeasurement)> {
    let sim = run_scene(scenes::SEDOV, "sedov.json", |s| {
        if let treesph_driver::scene::InitialConditionsSpec::SedovBlast { spacing: d, .. } = &mut s.initial_conditions {
            *d = spacing;
        }
        s.output.snapshot_times.clear();
    })?;
    let m = sedov_measurement(&sim.particles, sim.time, 5.0 / 3.0, 1.0, 1.0);
    Ok((sim, m))
}

/// A 2D Sedov run (scenes/sedov_2d.json, GANDALF's setup) with `rows` × `rows` particles.
pub struct Sedov2dRun {
    /// The finished simulation (t = 0.5).
    pub simulation: Simulation,
    /// The measurements of [`sedov_measurement_in`] against the cylindrical solution.
    pub measurement: SedovMeasurement,
    /// GANDALF's norm: mean |P − P_exact| over 0.4 < r < 1 ([`sedov_absolute_pressure_l1`]).
    pub gandalf_pressure_l1: f64,
}

/// The Sedov blast in 2D as GANDALF's test runs it, with `rows` × `rows` particles, to t = 0.5.
pub fn sedov_2d(rows: usize) -> Result<Sedov2dRun> {
    let sim = run_scene(scenes::SEDOV_2D, "sedov_2d.json", |s| {
        if let treesph_driver::scene::InitialConditionsSpec::SedovBlast { spacing: d, .. } = &mut s.initial_conditions {
            *d = 2.0 / rows as f64;
        }
        s.output.snapshot_times.clear();
    })?;
    let sedov = Sedov::with_dimensions(5.0 / 3.0, 2);
    let measurement = sedov_measurement_in(&sim.particles, sim.time, &sedov, 1.0, 1.0);
    let gandalf_pressure_l1 = sedov_absolute_pressure_l1(&sim.particles, sim.time, &sedov, 1.0, 1.0, 0.4, 1.0);
    Ok(Sedov2dRun { simulation: sim, measurement, gandalf_pressure_l1 })
}

/// Noh implosion (scenes/noh.json) at spacing `spacing`, to t = 0.6.
pub fn noh(spacing: f64) -> Result<Simulation> {
    run_scene(scenes::NOH, "noh.json", |s| {
        if let treesph_driver::scene::InitialConditionsSpec::NohImplosion { spacing: d, .. } = &mut s.initial_conditions
        {
            *d = spacing;
        }
        s.output.snapshot_times.clear();
    })
}

/// Gresho vortex (scenes/gresho.json) at spacing `spacing`, to t = 1.
pub fn gresho(spacing: f64) -> Result<Simulation> {
    run_scene(scenes::GRESHO, "gresho.json", |s| {
        if let treesph_driver::scene::InitialConditionsSpec::GreshoVortex { spacing: d, depth, .. } =
            &mut s.initial_conditions
        {
            *d = spacing;
            // Wendland C4 / 200 support is 3.63 spacings: the periodic depth must exceed two.
            *depth = 8.0 * spacing;
        }
        s.output.snapshot_times.clear();
    })
}

/// A cold-collapse run.
#[derive(Debug, Clone)]
pub struct CollapseRun {
    /// Particles.
    pub particles: usize,
    /// (t, Lagrangian radii at [`COLLAPSE_FRACTIONS`]) at t = 0 and after every step.
    pub radii: Vec<(f64, Vec<f64>)>,
    /// When the 50 % radius first reached half its initial value (linear interpolation).
    pub half_radius_time: f64,
}

/// Uniform cold sphere (scenes/cold_collapse.json) with about `n` particles, to t = 1.
pub fn cold_collapse(n: usize) -> Result<CollapseRun> {
    let mut radii = Vec::new();
    let sim = run_scene_observed(
        scenes::COLD_COLLAPSE,
        "cold_collapse.json",
        |s| {
            if let treesph_driver::scene::InitialConditionsSpec::UniformSphere { particles, .. } =
                &mut s.initial_conditions
            {
                *particles = n;
            }
        },
        &mut |sim| radii.push((sim.time, lagrangian_radii(&sim.particles, &COLLAPSE_FRACTIONS))),
    )?;
    let r0 = radii[0].1[1];
    let half_radius_time = radii.windows(2).find(|w| w[1].1[1] <= 0.5 * r0).map_or(f64::NAN, |w| {
        let (t0, a) = (w[0].0, w[0].1[1] / r0 - 0.5);
        let (t1, b) = (w[1].0, w[1].1[1] / r0 - 0.5);
        t0 + (t1 - t0) * a / (a - b)
    });
    Ok(CollapseRun { particles: sim.particles.len(), radii, half_radius_time })
}

/// A Plummer run.
#[derive(Debug, Clone)]
pub struct PlummerRun {
    /// Particles.
    pub particles: usize,
    /// (t, Lagrangian radii at [`PLUMMER_FRACTIONS`]) at t = 0 and after every step.
    pub radii: Vec<(f64, Vec<f64>)>,
    /// max_t |r(t)/r(0) − 1| per fraction: Poisson noise of the finite sample plus any trend.
    pub max_drift: [f64; 3],
    /// Secular change over the run per fraction: the least-squares line through r(t)/r(0),
    /// its value at the end minus its value at the start. Noise averages out of it; what is
    /// left is the integrator's and the tree's systematic error plus two-body relaxation
    /// (t_relax ≈ N / (8 ln N) crossing times: 73 at N = 5,000).
    pub trend: [f64; 3],
}

/// Plummer sphere (scenes/plummer.json, gravity only) with `n` particles over 10 crossing times.
pub fn plummer(n: usize) -> Result<PlummerRun> {
    plummer_with(n, |_| {})
}

/// [`plummer`] with a further tweak of the scene (e.g. a cheaper opening criterion).
pub fn plummer_with(n: usize, tweak: impl FnOnce(&mut Scene)) -> Result<PlummerRun> {
    let mut radii = Vec::new();
    let sim = run_scene_observed(
        scenes::PLUMMER,
        "plummer.json",
        |s| {
            if let treesph_driver::scene::InitialConditionsSpec::Plummer { particles, .. } = &mut s.initial_conditions {
                *particles = n;
            }
            tweak(s);
        },
        &mut |sim| radii.push((sim.time, lagrangian_radii(&sim.particles, &PLUMMER_FRACTIONS))),
    )?;
    let mut max_drift = [0.0f64; 3];
    for (_, r) in &radii {
        for k in 0..3 {
            max_drift[k] = max_drift[k].max((r[k] / radii[0].1[k] - 1.0).abs());
        }
    }
    let trend = [0, 1, 2].map(|k| {
        let points: Vec<(f64, f64)> = radii.iter().map(|(t, r)| (*t, r[k] / radii[0].1[k])).collect();
        let span = points.last().map_or(0.0, |p| p.0) - points[0].0;
        least_squares_slope(&points) * span
    });
    Ok(PlummerRun { particles: sim.particles.len(), radii, max_drift, trend })
}

/// n = 1 polytrope (scenes/polytrope.json) with about `n` particles, to t = 5.
pub fn polytrope(n: usize) -> Result<Simulation> {
    run_scene(scenes::POLYTROPE, "polytrope.json", |s| {
        if let treesph_driver::scene::InitialConditionsSpec::PolytropeN1 { particles, .. } = &mut s.initial_conditions {
            *particles = n;
        }
        s.output.snapshot_times.clear();
    })
}

/// A Kelvin–Helmholtz run: the mode amplitude over time and its fitted growth rate.
#[derive(Debug, Clone)]
pub struct KelvinHelmholtzRun {
    /// Particles.
    pub particles: usize,
    /// (t, mode amplitude) at t = 0 and after every step.
    pub amplitude: Vec<(f64, f64)>,
    /// Least-squares slope of ln M over [`KH_FIT_WINDOW`].
    pub growth_rate: f64,
}

/// McNally et al. (2012) Kelvin–Helmholtz (scenes/kelvin_helmholtz.json) at spacing `spacing`
/// to t = 1.5.
pub fn kelvin_helmholtz(spacing: f64) -> Result<KelvinHelmholtzRun> {
    let mut amplitude = Vec::new();
    let sim = run_scene_observed(
        scenes::KELVIN_HELMHOLTZ,
        "kelvin_helmholtz.json",
        |s| {
            if let treesph_driver::scene::InitialConditionsSpec::KelvinHelmholtz { spacing: d, depth, .. } =
                &mut s.initial_conditions
            {
                *d = spacing;
                // The light layer's support (4.6 spacings for C4 / 200) below half the depth.
                *depth = 10.0 * spacing;
            }
            s.end_time = 1.5;
            s.output.snapshot_times.clear();
            s.output.column_density = None;
        },
        &mut |sim| amplitude.push((sim.time, kh_mode_amplitude(&sim.particles))),
    )?;
    let fit: Vec<(f64, f64)> = amplitude
        .iter()
        .filter(|(t, m)| (KH_FIT_WINDOW.0..=KH_FIT_WINDOW.1).contains(t) && *m > 0.0)
        .map(|(t, m)| (*t, m.ln()))
        .collect();
    Ok(KelvinHelmholtzRun { particles: sim.particles.len(), amplitude, growth_rate: least_squares_slope(&fit) })
}
