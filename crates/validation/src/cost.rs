//! What accuracy costs in time: sweeps of the accuracy knobs on fixed initial conditions,
//! measured on this machine (`treesph cost`, `treesph cost --quick` for CI).
//!
//! Four studies, each a list of [`Point`]s (error against wall time):
//! * **gravity**: opening angle θ (0.2–1.0) × monopole/quadrupole, and GADGET's relative
//!   criterion α, on a Plummer sphere; error = 99th-percentile relative force error against
//!   direct summation, time = one tree build + walk.
//! * **hydro**: kernel × neighbour number; error = rms density deviation on a periodic glass
//!   (exact density known), time = one density + force evaluation; plus the Sod L1(v) error.
//! * **integration**: Courant factor and gravity η on GADGET's 1472-particle Evrard sphere;
//!   error = max |ΔE/E₀| to the end time, time = the whole run.
//! * **resolution**: cost per step of the Evrard scene and per gravity evaluation of a
//!   Plummer sphere against N, with the fitted exponent of t ∝ N^p.

use glam::DVec3;
use plotters::style::RGBColor;
use std::path::{Path, PathBuf};
use std::time::Instant;
use treesph_core::{Domain, GasFields, HydroInput, Targets, WorkLog};
use treesph_driver::error::{write_atomically, Result};
use treesph_driver::{Scene, Simulation};
use treesph_gravity::{
    walk_statistics, DirectSummation, GravityParams, MultipoleOrder, Opening, Precision, TreeGravity,
};
use treesph_hydro::{make_scheme, SphParams};
use treesph_ics::{glass::glass_tile, plummer_sphere};
use treesph_kernels::KernelKind;
use treesph_octree::{Octree, TreeConfig};
use treesph_plots::{line_chart, Curves, Series};
use treesph_problems::sod::SodTube;

/// One measured configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Point {
    /// `gravity`, `hydro`, `sod`, `integration`, `integration_ppm` or `resolution`.
    pub study: &'static str,
    /// Series within the study (`quadrupole`, `wendland_c2`, `courant`, ...).
    pub series: String,
    /// The knob's value (θ, α, N_ngb, Courant factor, N).
    pub parameter: f64,
    /// What `error` measures.
    pub metric: &'static str,
    /// The error reached.
    pub error: f64,
    /// For force errors: the median and maximum (NaN where not applicable).
    pub error_p50: f64,
    /// Maximum error (NaN where not applicable).
    pub error_max: f64,
    /// Wall time, seconds.
    pub seconds: f64,
    /// Particles.
    pub particles: usize,
    /// Exact work count of the configuration where one is defined (gravity: tree
    /// interactions of one evaluation; 0 elsewhere). Tests compare costs on it, never on wall
    /// time.
    pub interactions: u64,
}

/// Options of a study run.
#[derive(Debug, Clone)]
pub struct CostOptions {
    /// Small sizes and short runs, for CI (about a minute).
    pub quick: bool,
    /// Where the CSV, plots and report go.
    pub out_dir: PathBuf,
}

/// Best of `repeats` timings of `f` (the minimum is the least disturbed by other load).
fn time_best<R>(repeats: usize, mut f: impl FnMut() -> R) -> (f64, R) {
    let mut best = f64::INFINITY;
    let mut result = None;
    for _ in 0..repeats.max(1) {
        let start = Instant::now();
        let r = f();
        best = best.min(start.elapsed().as_secs_f64());
        result = Some(r);
    }
    (best, result.expect("at least one repeat"))
}

/// A gravity point from force-error percentiles (p99 as the error, p50 and max alongside).
fn force_point(
    series: &str,
    parameter: f64,
    e: &treesph_analysis::errors::ErrorPercentiles,
    seconds: f64,
    particles: usize,
) -> Point {
    Point {
        study: "gravity",
        series: series.into(),
        parameter,
        metric: "p99 relative force error",
        error: e.p99,
        error_p50: e.p50,
        error_max: e.max,
        seconds,
        particles,
        interactions: 0,
    }
}

/// Gravity: θ sweep for both multipole orders and the relative criterion, on a Plummer sphere.
pub fn gravity_study(n: usize, thetas: &[f64], alphas: &[f64]) -> Vec<Point> {
    let ic = plummer_sphere(n, 1.0, 1.0, 3);
    let softening = 0.01;
    let (exact, _) = DirectSummation::new(1.0, softening).evaluate(&ic.positions, &ic.masses);
    let evaluate = |params: &GravityParams, previous: Option<&[DVec3]>| {
        let tree = Octree::build(
            &ic.positions,
            Some(&ic.masses),
            TreeConfig { leaf_size: params.leaf_size, multipoles: true },
        )
        .expect("finite Plummer sphere");
        let mut acc = vec![DVec3::ZERO; ic.len()];
        let mut pot = vec![0.0; ic.len()];
        let interactions = tree.add_gravity(params, Targets::All, previous, &mut acc, &mut pot);
        (acc, interactions)
    };
    let mut points = Vec::new();
    for (order, name) in [(MultipoleOrder::Monopole, "monopole"), (MultipoleOrder::Quadrupole, "quadrupole")] {
        for &theta in thetas {
            let params =
                GravityParams { opening: Opening::Geometric { theta }, order, softening, ..Default::default() };
            let (seconds, (acc, interactions)) = time_best(3, || evaluate(&params, None));
            let e = treesph_analysis::errors::relative_force_errors(&acc, &exact);
            points.push(Point { interactions, ..force_point(name, theta, &e, seconds, n) });
        }
    }
    // The relative criterion needs |a_old|: the exact accelerations stand in for the previous
    // step's, which isolates the criterion from the history of a run.
    // The same in mixed precision (f32 interactions): its round-off, ~1e-6, stays under the
    // tree's error, so the series shows what the precision saves at the same accuracy.
    // And with the far nodes through each group's local expansion (`gravity.local_expansion`),
    // the cell–group half of a fast multipole method, in both precisions.
    let series = [
        (Precision::Double, false, "relative"),
        (Precision::Mixed, false, "relative mixed"),
        (Precision::Double, true, "relative local"),
        (Precision::Mixed, true, "relative mixed local"),
    ];
    for (precision, local_expansion, name) in series {
        for &alpha in alphas {
            let opening = Opening::relative(alpha, 0.5);
            let params = GravityParams { opening, softening, precision, local_expansion, ..Default::default() };
            let (seconds, (acc, interactions)) = time_best(3, || evaluate(&params, Some(&exact)));
            let e = treesph_analysis::errors::relative_force_errors(&acc, &exact);
            points.push(Point { interactions, ..force_point(name, alpha, &e, seconds, n) });
        }
    }
    points
}

/// Hydro: rms density error on a periodic glass and time per evaluation, per kernel and
/// neighbour number (as multiples of the kernel's design value).
pub fn hydro_study(tile: usize, multiples: &[f64]) -> Vec<Point> {
    let positions = glass_tile(tile, 7);
    let n = positions.len();
    let masses = vec![1.0 / n as f64; n];
    let velocities = vec![DVec3::ZERO; n];
    let domain = Domain::periodic_box(DVec3::ZERO, DVec3::ONE, [true; 3]);
    let mut points = Vec::new();
    for kernel in [KernelKind::CubicSpline, KernelKind::WendlandC2, KernelKind::WendlandC4, KernelKind::WendlandC6] {
        for &multiple in multiples {
            let mut params = SphParams::for_kernel(kernel);
            params.neighbours = Some(kernel.default_neighbours() * multiple);
            let mut scheme = make_scheme(params);
            let h0 = (3.0 * params.neighbour_number() / (4.0 * std::f64::consts::PI * n as f64)).cbrt();
            let mut gas = GasFields::new(vec![1.0; n], vec![h0; n]);
            let (seconds, ()) = time_best(3, || {
                let input = HydroInput {
                    positions: &positions,
                    velocities: &velocities,
                    masses: &masses,
                    domain: &domain,
                    timesteps: &[],
                };
                scheme.compute(input, &mut gas, Targets::All, &mut WorkLog::new()).expect("glass is valid input");
            });
            let rms = (gas.density.iter().map(|r| (r - 1.0).powi(2)).sum::<f64>() / n as f64).sqrt();
            points.push(Point {
                study: "hydro",
                series: kernel.name().into(),
                parameter: params.neighbour_number(),
                metric: "rms density error on a glass",
                error: rms,
                error_p50: f64::NAN,
                error_max: f64::NAN,
                seconds,
                particles: n,
                interactions: 0,
            });
        }
    }
    points
}

/// Sod L1(v_x) at t = 0.2 against wall time per step, per kernel and neighbour number (as
/// multiples of the kernel's design value).
pub fn sod_study(spacing: f64, multiples: &[f64]) -> Result<Vec<Point>> {
    let mut points = Vec::new();
    for kernel in [KernelKind::CubicSpline, KernelKind::WendlandC2, KernelKind::WendlandC4] {
        for &multiple in multiples {
            let neighbours = kernel.default_neighbours() * multiple;
            let start = Instant::now();
            let sim = crate::problems::run_scene(treesph_problems::sod::SCENE, "sod/scene.json", |s| {
                s.initial_conditions = treesph_driver::scene::InitialConditionsSpec::SodTube(SodTube {
                    spacing,
                    // Supports up to ~8.3 spacings (C4 / 300 on the light side): width above twice that.
                    width: (20.0 * spacing).max(0.1),
                    lattice: Default::default(),
                });
                s.output.snapshot_times.clear();
                let h = s.hydro.as_mut().expect("sod has hydro");
                h.kernel = kernel;
                h.neighbours = Some(neighbours);
            })?;
            let seconds = start.elapsed().as_secs_f64() / sim.step.max(1) as f64;
            let e = treesph_problems::sod::sod_errors(&sim.particles, sim.time, 1.4);
            points.push(Point {
                study: "sod",
                series: kernel.name().into(),
                parameter: neighbours,
                metric: "Sod L1(v_x) at t = 0.2 (seconds per step)",
                error: e.velocity,
                error_p50: f64::NAN,
                error_max: f64::NAN,
                seconds,
                particles: sim.particles.len(),
                interactions: 0,
            });
        }
    }
    Ok(points)
}

/// Time of the 1D PPM reference profile (Steinmetz & Müller 1993).
const PPM_TIME: f64 = 0.8;

fn gadget_1472() -> Scene {
    Scene::from_json(include_str!("../../../problems/evrard/scene_gadget_1472.json"), "evrard/scene_gadget_1472.json")
        .expect("embedded scene")
}

/// Integration: Courant factor and gravity η on the 1472-particle Evrard sphere to `end`, with
/// a global step (`courant`, `gravity_eta`) and with individual steps, limiter on
/// (`individual_courant`) and off (`individual_no_limiter`), and with individual steps at
/// Courant 0.15 against the tree rebuild fraction (`individual_rebuild_fraction`: trees kept and
/// refit until that fraction of the particles was updated; 0 rebuilds at every sync point),
/// and with individual steps at Courant 0.15 against the heating factor C_u of the step bound
/// Δt ≤ C_u u / (du/dt) (`individual_heating`), which holds the energy error of individual
/// steps through the bounce. Each point's `interactions` is its particle-update count, the
/// exact measure of what individual steps save. Runs to `end ≥ 0.8` also give an `integration_ppm` point: the median
/// |log10 ρ/ρ_PPM| in the core at t = 0.8.
pub fn integration_study(
    end: f64,
    courants: &[f64],
    etas: &[f64],
    rebuild_fractions: &[f64],
    heating_factors: &[f64],
) -> Result<Vec<Point>> {
    let mut points = Vec::new();
    let mut run = |series: &str, parameter: f64, tweak: &dyn Fn(&mut Scene)| -> Result<()> {
        let mut scene = gadget_1472();
        scene.end_time = end;
        // Tight gravity (α = 5e-4, p99 force error 2e-4) so that the time step, not the
        // tree, sets the energy error being measured.
        if let Some(g) = scene.gravity.as_mut() {
            if let Opening::Relative { alpha, .. } = &mut g.opening {
                *alpha = 5e-4;
            }
        }
        tweak(&mut scene);
        let start = Instant::now();
        let mut sim = Simulation::from_scene(scene)?;
        // Runs that pass t = 0.8 are also measured against the 1D PPM solution there (the
        // core, 0.02 < r < 0.08, where the time integration matters most).
        let profile = if end >= PPM_TIME {
            sim.advance_to(PPM_TIME, &mut |_| {})?;
            let profiles = treesph_analysis::profiles::radial_profiles(
                &sim.particles,
                5.0 / 3.0,
                treesph_analysis::profiles::PROFILE_BINS,
            );
            let reference = treesph_problems::evrard::ppm_reference(5.0 / 3.0);
            Some(treesph_analysis::profiles::deviation_from_reference(&profiles, &reference, 0.02, 0.08))
        } else {
            None
        };
        sim.advance_to(end, &mut |_| {})?;
        let seconds = start.elapsed().as_secs_f64();
        let updates = sim.work.get(treesph_core::Counter::ParticleUpdates);
        if let Some(core) = profile {
            points.push(Point {
                study: "integration_ppm",
                series: series.into(),
                parameter,
                metric: "core dex(rho) vs PPM, t = 0.8",
                error: core.density_log_ratio,
                error_p50: f64::NAN,
                error_max: f64::NAN,
                seconds,
                particles: sim.particles.len(),
                interactions: updates,
            });
        }
        points.push(Point {
            study: "integration",
            series: series.into(),
            parameter,
            metric: "max |dE/E0|",
            error: treesph_driver::simulation::max_energy_error(&sim.diagnostics),
            error_p50: f64::NAN,
            error_max: f64::NAN,
            seconds,
            particles: sim.particles.len(),
            interactions: updates,
        });
        Ok(())
    };
    for &c in courants {
        run("courant", c, &|s: &mut Scene| s.hydro.as_mut().expect("Evrard has hydro").courant = c)?;
    }
    for (series, limiter) in [("individual_courant", true), ("individual_no_limiter", false)] {
        for &c in courants {
            run(series, c, &|s: &mut Scene| {
                s.hydro.as_mut().expect("Evrard has hydro").courant = c;
                s.integrator.timesteps = treesph_integrators::TimestepMode::Individual;
                s.integrator.limiter = limiter;
            })?;
        }
    }
    for &fraction in rebuild_fractions {
        run("individual_rebuild_fraction", fraction, &|s: &mut Scene| {
            s.hydro.as_mut().expect("Evrard has hydro").courant = 0.15;
            s.integrator.timesteps = treesph_integrators::TimestepMode::Individual;
            s.integrator.tree_rebuild_fraction = fraction;
        })?;
    }
    for &factor in heating_factors {
        run("individual_heating", factor, &|s: &mut Scene| {
            let hydro = s.hydro.as_mut().expect("Evrard has hydro");
            hydro.courant = 0.15;
            hydro.heating_factor = Some(factor);
            s.integrator.timesteps = treesph_integrators::TimestepMode::Individual;
        })?;
    }
    for &eta in etas {
        run("gravity_eta", eta, &|s: &mut Scene| s.gravity.as_mut().expect("Evrard has gravity").timestep_eta = eta)?;
    }
    Ok(points)
}

/// Interleaved timing rounds of each gravity size in the resolution study.
const RESOLUTION_ROUNDS: usize = 3;

/// Resolution: seconds per step of the default Evrard scene (gravity + hydro) and seconds per
/// gravity evaluation (Plummer, the default opening, tree build included; f64 and mixed
/// precision) against N.
pub fn resolution_study(evrard_sizes: &[usize], gravity_sizes: &[usize], steps: u64) -> Result<Vec<Point>> {
    let mut points = Vec::new();
    for &n in evrard_sizes {
        let mut scene = Scene::evrard();
        scene.initial_conditions =
            treesph_driver::scene::InitialConditionsSpec::EvrardLattice(treesph_problems::evrard::EvrardLattice {
                particles: n,
            });
        // Cost per step of the whole particle set: one global step updates every particle.
        scene.integrator.timesteps = treesph_integrators::TimestepMode::Global;
        scene.hydro.as_mut().expect("Evrard has hydro").heating_factor = None;
        scene.output.snapshot_times.clear();
        scene.output.profile_time = None;
        let mut sim = Simulation::from_scene(scene)?;
        sim.start()?;
        let start = Instant::now();
        while sim.step < steps {
            let dt = sim.next_timestep(sim.scene.end_time);
            sim.advance_to(sim.time + dt, &mut |_| {})?;
        }
        let seconds = start.elapsed().as_secs_f64() / steps as f64;
        let w0 = sim.diagnostics[0].potential;
        points.push(Point {
            study: "resolution",
            series: "evrard step".into(),
            parameter: sim.particles.len() as f64,
            metric: "|W0 + 2/3| (discreteness)",
            error: (w0 + 2.0 / 3.0).abs(),
            error_p50: f64::NAN,
            error_max: f64::NAN,
            seconds,
            particles: sim.particles.len(),
            interactions: 0,
        });
    }
    // The gravity sizes are timed in interleaved rounds (every size once per round, the
    // fastest round kept), and each timing of a size repeats its evaluation until it covers as
    // many particles as one evaluation of the largest size: on a shared machine a slow spell
    // then hits every size alike, and a small size cannot be timed in a quiet instant that a
    // large one, a hundred times longer, never gets. The growth from one size to the next needs
    // both.
    let ics: Vec<_> = gravity_sizes.iter().map(|&n| plummer_sphere(n, 1.0, 1.0, 5)).collect();
    let largest = gravity_sizes.iter().copied().max().unwrap_or(1);
    for (series, precision) in
        [("gravity evaluation", Precision::Double), ("gravity evaluation mixed", Precision::Mixed)]
    {
        let params = GravityParams { softening: 0.01, precision, ..Default::default() };
        let mut best = vec![(f64::INFINITY, 0u64); ics.len()];
        for _round in 0..RESOLUTION_ROUNDS {
            for (ic, best) in ics.iter().zip(best.iter_mut()) {
                let evaluations = largest.div_ceil(ic.positions.len().max(1));
                let (seconds, interactions) = time_best(1, || {
                    let mut interactions = 0;
                    for _ in 0..evaluations {
                        let tree = Octree::build(
                            &ic.positions,
                            Some(&ic.masses),
                            TreeConfig { leaf_size: params.leaf_size, multipoles: true },
                        )
                        .expect("finite");
                        let mut acc = vec![DVec3::ZERO; ic.positions.len()];
                        let mut pot = vec![0.0; ic.positions.len()];
                        interactions = tree.add_gravity(&params, Targets::All, None, &mut acc, &mut pot);
                    }
                    interactions
                });
                let seconds = seconds / evaluations as f64;
                if seconds < best.0 {
                    *best = (seconds, interactions);
                }
            }
        }
        for (&n, &(seconds, interactions)) in gravity_sizes.iter().zip(&best) {
            points.push(Point {
                study: "resolution",
                series: series.into(),
                parameter: n as f64,
                metric: "interactions per particle",
                error: interactions as f64 / n as f64,
                error_p50: f64::NAN,
                error_max: f64::NAN,
                seconds,
                particles: n,
                interactions,
            });
        }
    }
    // The work of those evaluations, counted (the walks without the sums): how much of the
    // growth in time per particle is growth in work. `seconds` is the f64 evaluation's.
    let params = GravityParams { softening: 0.01, ..Default::default() };
    for ic in &ics {
        let n = ic.positions.len();
        let config = TreeConfig { leaf_size: params.leaf_size, multipoles: true };
        let tree = Octree::build(&ic.positions, Some(&ic.masses), config).expect("finite");
        let work = walk_statistics(&tree, &params);
        let seconds = points
            .iter()
            .find(|p| p.study == "resolution" && p.series == "gravity evaluation" && p.particles == n)
            .map_or(f64::NAN, |p| p.seconds);
        for (series, count) in WORK_SERIES.into_iter().zip([work.visits, work.node_terms, work.particle_terms]) {
            points.push(Point {
                study: "resolution_work",
                series: series.into(),
                parameter: n as f64,
                metric: "per particle",
                error: count as f64 / n as f64,
                error_p50: f64::NAN,
                error_max: f64::NAN,
                seconds,
                particles: n,
                interactions: work.node_terms + work.particle_terms,
            });
        }
    }
    Ok(points)
}

/// The `resolution_work` series: what the walks of one gravity evaluation do, per particle.
const WORK_SERIES: [&str; 3] = ["node visits", "multipole terms", "particle terms"];

/// Growth per particle of the counted work of the gravity evaluation between two sizes.
#[derive(Debug, Clone, PartialEq)]
pub struct WorkGrowth {
    /// The smaller N.
    pub small: usize,
    /// The larger N.
    pub large: usize,
    /// (series, per-particle count at `large` / at `small`) for node visits, multipole and
    /// particle terms.
    pub growth: Vec<(&'static str, f64)>,
}

/// The [`WorkGrowth`] between the two largest sizes of the `resolution_work` rows.
pub fn work_growth(points: &[Point]) -> Option<WorkGrowth> {
    let mut sizes: Vec<usize> = points.iter().filter(|p| p.study == "resolution_work").map(|p| p.particles).collect();
    sizes.sort_unstable();
    sizes.dedup();
    let [.., small, large] = sizes.as_slice() else { return None };
    let per_particle = |series: &str, n: usize| {
        points.iter().find(|p| p.study == "resolution_work" && p.series == series && p.particles == n).map(|p| p.error)
    };
    let growth = WORK_SERIES
        .into_iter()
        .filter_map(|series| Some((series, per_particle(series, *large)? / per_particle(series, *small)?)))
        .collect();
    Some(WorkGrowth { small: *small, large: *large, growth })
}

/// Least-squares slope of ln(seconds) against ln(N) for one resolution series.
pub fn fitted_exponent(points: &[Point], series: &str) -> Option<f64> {
    let xy: Vec<(f64, f64)> = points
        .iter()
        .filter(|p| p.study == "resolution" && p.series == series)
        .map(|p| (p.parameter.ln(), p.seconds.ln()))
        .collect();
    if xy.len() < 2 {
        return None;
    }
    let n = xy.len() as f64;
    let (mx, my) = (xy.iter().map(|p| p.0).sum::<f64>() / n, xy.iter().map(|p| p.1).sum::<f64>() / n);
    let sxy: f64 = xy.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let sxx: f64 = xy.iter().map(|p| (p.0 - mx).powi(2)).sum();
    Some(sxy / sxx)
}

/// CSV of all points.
pub fn csv(points: &[Point]) -> String {
    let mut s = String::from("study,series,parameter,metric,error,error_p50,error_max,seconds,particles\n");
    for p in points {
        s.push_str(&format!(
            "{},{},{},{},{:.6e},{:.6e},{:.6e},{:.6e},{}\n",
            p.study, p.series, p.parameter, p.metric, p.error, p.error_p50, p.error_max, p.seconds, p.particles
        ));
    }
    s
}

const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(0, 0, 0),
];

/// One Pareto plot per study: log₁₀ error against log₁₀ seconds, a line per series.
pub fn pareto_plots(points: &[Point], out_dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for study in ["gravity", "hydro", "sod", "integration", "integration_ppm", "resolution"] {
        let mine: Vec<&Point> = points.iter().filter(|p| p.study == study).collect();
        if mine.is_empty() {
            continue;
        }
        let mut names: Vec<&str> = mine.iter().map(|p| p.series.as_str()).collect();
        names.dedup();
        let series: Vec<Series> = names
            .iter()
            .enumerate()
            .map(|(k, name)| Series {
                name,
                colour: COLOURS[k % COLOURS.len()],
                points: mine
                    .iter()
                    .filter(|p| p.series == *name)
                    .map(|p| (p.seconds.log10(), p.error.log10()))
                    .collect(),
            })
            .collect();
        let (title, x_label, y_label) = if study == "resolution" {
            ("resolution: cost against N (log-log)".to_string(), "log10 seconds", "log10 error metric")
        } else {
            (format!("{study}: error against wall time (log-log)"), "log10 seconds", "log10 error")
        };
        let path = out_dir.join(format!("pareto_{study}.png"));
        files.push(line_chart(&path, (900, 600), &Curves { title: &title, x_label, y_label, series, log_y: false })?);
    }
    Ok(files)
}

/// Markdown report: every point in a table per study, the fitted exponents, and the
/// recommended defaults for three budgets.
pub fn report(points: &[Point], options: &CostOptions, total_seconds: f64) -> String {
    let mut s = String::new();
    s.push_str("# What accuracy costs in time\n\n");
    s.push_str(&format!(
        "Measured by `treesph cost{}` on this machine ({} cores) in {:.0} s.\n\n",
        if options.quick { " --quick" } else { "" },
        std::thread::available_parallelism().map_or(1, |n| n.get()),
        total_seconds
    ));
    for study in ["gravity", "hydro", "sod", "integration", "integration_ppm", "resolution"] {
        let mine: Vec<&Point> = points.iter().filter(|p| p.study == study).collect();
        if mine.is_empty() {
            continue;
        }
        s.push_str(&format!(
            "## {study}\n\n| series | parameter | {} | p50 | max | seconds | N |\n|---|---|---|---|---|---|---|\n",
            markdown_cell(mine[0].metric)
        ));
        for p in &mine {
            let opt = |v: f64| if v.is_nan() { "–".to_string() } else { format!("{v:.2e}") };
            s.push_str(&format!(
                "| {} | {} | {:.3e} | {} | {} | {:.3e} | {} |\n",
                p.series,
                p.parameter,
                p.error,
                opt(p.error_p50),
                opt(p.error_max),
                p.seconds,
                p.particles
            ));
        }
        s.push_str(&format!("\n![](pareto_{study}.png)\n\n"));
    }
    s.push_str(&recommendations(points));
    for series in ["evrard step", "gravity evaluation", "gravity evaluation mixed"] {
        if let Some(p) = fitted_exponent(points, series) {
            s.push_str(&format!(
                "Fitted cost exponent for {series}: t ∝ N^{p:.2} (N log N over this range gives ≈ 1.1).\n\n"
            ));
        }
        if let Some((small, large, growth)) = per_particle_growth(points, series) {
            s.push_str(&format!(
                "Cost per particle of {series} from N = {small} to {large}: {growth:.2}× (N log N gives {:.2}×).\n\n",
                (large as f64).ln() / (small as f64).ln()
            ));
        }
    }
    if let Some(WorkGrowth { small, large, growth }) = work_growth(points) {
        let list: Vec<String> = growth.iter().map(|(series, g)| format!("{series} {g:.2}×")).collect();
        s.push_str(&format!(
            "Work per particle of gravity evaluation from N = {small} to {large} (counted walks): {}.\n\n",
            list.join(", ")
        ));
    }
    s
}

/// Growth of the cost per particle between the two largest sizes of a resolution series:
/// `(smaller N, larger N, (t/N at the larger) / (t/N at the smaller))`.
pub fn per_particle_growth(points: &[Point], series: &str) -> Option<(usize, usize, f64)> {
    let mut sizes: Vec<&Point> = points.iter().filter(|p| p.study == "resolution" && p.series == series).collect();
    sizes.sort_by_key(|p| p.particles);
    let [.., small, large] = sizes.as_slice() else { return None };
    let per_particle = |p: &Point| p.seconds / p.particles as f64;
    Some((small.particles, large.particles, per_particle(large) / per_particle(small)))
}

/// A table cell: `|` (as in `max |dE/E0|`) would end the cell in Markdown, so it is escaped.
pub fn markdown_cell(text: &str) -> String {
    text.replace('|', "\\|")
}

/// Error budgets: (name, gravity p99 force error, rms glass density error, max |ΔE/E₀|).
pub const BUDGETS: [(&str, f64, f64, f64); 3] =
    [("quick look", 2e-2, 3e-2, 1e-2), ("production", 5e-3, 1e-2, 3e-3), ("reference", 1e-3, 3e-3, 5e-4)];

/// The cheapest measured configuration of a study whose error is within `bound`.
fn cheapest<'a>(points: &'a [Point], study: &str, bound: f64) -> Option<&'a Point> {
    points.iter().filter(|p| p.study == study && p.error <= bound).min_by(|a, b| a.seconds.total_cmp(&b.seconds))
}

/// The recommended settings for each budget: per study, the cheapest measured point that meets
/// the budget's error bound (or "none measured" when no point does).
pub fn recommendations(points: &[Point]) -> String {
    let mut s = String::from(
        "## Recommended settings

The cheapest measured configuration meeting each error budget.

",
    );
    s.push_str(
        "| budget | gravity (p99 force error ≤) | hydro (rms density error ≤) | integration (max \\|ΔE/E₀\\| ≤) |
|---|---|---|---|
",
    );
    for (name, g, h, e) in BUDGETS {
        let show = |p: Option<&Point>, what: &str| match p {
            Some(p) => format!("{} {what} = {} ({:.1e}, {:.2e} s)", p.series, p.parameter, p.error, p.seconds),
            None => "none measured".into(),
        };
        s.push_str(&format!(
            "| {name} | {g:.0e}: {} | {h:.0e}: {} | {e:.0e}: {} |
",
            show(cheapest(points, "gravity", g), "θ/α"),
            show(cheapest(points, "hydro", h), "N_ngb"),
            show(cheapest(points, "integration", e), "value"),
        ));
    }
    s.push('\n');
    s
}

/// Runs every study and writes `cost.csv`, the Pareto plots and `report.md`.
pub fn run(options: &CostOptions, progress: &mut dyn FnMut(&str)) -> Result<Vec<Point>> {
    std::fs::create_dir_all(&options.out_dir).map_err(|e| treesph_driver::Error::io(&options.out_dir, e))?;
    let start = Instant::now();
    let mut points = Vec::new();
    let q = options.quick;
    progress("gravity");
    let thetas: Vec<f64> = if q { vec![0.2, 0.4, 0.6, 0.8, 1.0] } else { (2..=10).map(|k| k as f64 / 10.0).collect() };
    let alphas: &[f64] = if q { &[0.001, 0.005, 0.02] } else { &[0.0005, 0.001, 0.0025, 0.005, 0.01, 0.02] };
    points.extend(gravity_study(if q { 4000 } else { 50_000 }, &thetas, alphas));
    progress("hydro");
    points.extend(hydro_study(if q { 1000 } else { 4096 }, if q { &[0.75, 1.0] } else { &[0.5, 0.75, 1.0, 1.5] }));
    progress("sod");
    points.extend(sod_study(if q { 0.04 } else { 0.02 }, if q { &[1.0] } else { &[0.75, 1.0, 1.5] })?);
    progress("integration");
    let (end, courants, etas, fractions, heating): (f64, &[f64], &[f64], &[f64], &[f64]) = if q {
        (0.5, &[0.1, 0.3], &[0.025], &[0.0, 0.05], &[0.1])
    } else {
        (3.0, &[0.05, 0.1, 0.15, 0.2, 0.3], &[0.01, 0.025, 0.05, 0.1], &[0.0, 0.01, 0.05, 0.2], &[0.03, 0.1, 0.3])
    };
    points.extend(integration_study(end, courants, etas, fractions, heating)?);
    progress("resolution");
    let (evrard, gravity, steps): (&[usize], &[usize], u64) = if q {
        (&[1000, 4000], &[2000, 8000], 2)
    } else {
        (&[1000, 3000, 10_000, 30_000, 100_000], &[1000, 10_000, 100_000, 1_000_000], 5)
    };
    points.extend(resolution_study(evrard, gravity, steps)?);
    let total = start.elapsed().as_secs_f64();
    write_atomically(&options.out_dir.join("cost.csv"), csv(&points).as_bytes())?;
    pareto_plots(&points, &options.out_dir)?;
    write_atomically(&options.out_dir.join("report.md"), report(&points, options, total).as_bytes())?;
    Ok(points)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn resolution_point(series: &str, particles: usize, seconds: f64) -> Point {
        Point {
            study: "resolution",
            series: series.into(),
            parameter: particles as f64,
            metric: "interactions per particle",
            error: 1.0,
            error_p50: f64::NAN,
            error_max: f64::NAN,
            seconds,
            particles,
            interactions: 0,
        }
    }

    #[test]
    fn per_particle_growth_compares_the_two_largest_sizes_of_one_series() {
        // t = N ln N: the cost per particle grows as ln N, so from 10⁵ to 10⁶ by ln 10⁶ / ln 10⁵
        // = 1.2 exactly; the smallest size and the other series must not enter.
        let cost = |n: usize| 1e-9 * n as f64 * (n as f64).ln();
        let points = vec![
            resolution_point("gravity evaluation", 1_000_000, cost(1_000_000)),
            resolution_point("gravity evaluation", 1_000, 1.0),
            resolution_point("gravity evaluation", 100_000, cost(100_000)),
            resolution_point("gravity evaluation mixed", 1_000_000, 1e3),
        ];
        let (small, large, growth) = per_particle_growth(&points, "gravity evaluation").unwrap();
        assert_eq!((small, large), (100_000, 1_000_000));
        assert!((growth - 1.2).abs() < 1e-12, "{growth}");
        assert!(per_particle_growth(&points, "gravity evaluation mixed").is_none(), "one size gives no growth");
    }
}
