//! The validation suite behind `treesph validate`: every test problem with a truth,
//! run at two or more resolutions, compared with that truth (L1 norms or the problem's own
//! measure), with the measured convergence order and a PNG per problem. Writes
//! `<out>/<problem>/{<problem>.png, results.md}` and `<out>/summary.md`.
//!
//! The CI bars (`tests/integration/validation.rs`) call the same measuring functions in
//! [`crate::problems`] at the smallest resolution; this module adds the resolution ladders,
//! orders and figures, which take minutes.

use crate::problems as v;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;
use treesph_analysis::analytic::riemann::{Riemann, State};
use treesph_analysis::analytic::sedov::Sedov;
use treesph_analysis::profiles::{deviation_from_reference, evrard_ppm_reference, radial_profiles};
use treesph_driver::error::{write_atomically, Result};
use treesph_driver::scene::InitialConditionsSpec as Ic;
use treesph_driver::Simulation;
use treesph_plots::{comparison_panels, Panel};

/// One resolution of one problem.
#[derive(Debug, Clone)]
pub struct Row {
    /// Resolution parameter shown in the table (spacing or particle count).
    pub resolution: String,
    /// Linear resolution scale used for convergence orders (particle spacing, or N^{-1/3}).
    pub scale: f64,
    /// Particles.
    pub particles: usize,
    /// Named error measures (smaller is better).
    pub errors: Vec<(&'static str, f64)>,
    /// Wall time of the run, seconds.
    pub seconds: f64,
}

/// A problem's results.
#[derive(Debug, Clone)]
pub struct ProblemResult {
    /// Folder name under the output directory.
    pub name: &'static str,
    /// What is compared against what.
    pub truth: &'static str,
    /// The scene and how to run one resolution by hand.
    pub command: String,
    /// Rows, coarse to fine.
    pub rows: Vec<Row>,
    /// The figure.
    pub plot: PathBuf,
    /// Whether the measures are errors that should converge (orders are then printed).
    pub errors_converge: bool,
}

impl ProblemResult {
    /// Convergence order of each measure between the two finest rows:
    /// `log(e_coarse / e_fine) / log(scale_coarse / scale_fine)`.
    pub fn orders(&self) -> Vec<(&'static str, f64)> {
        let n = self.rows.len();
        if n < 2 {
            return Vec::new();
        }
        let (a, b) = (&self.rows[n - 2], &self.rows[n - 1]);
        a.errors
            .iter()
            .zip(&b.errors)
            .map(|((name, ea), (_, eb))| (*name, (ea / eb).ln() / (a.scale / b.scale).ln()))
            .collect()
    }

    /// Markdown table of the rows and orders.
    pub fn markdown(&self) -> String {
        let mut s = format!("## {}\n\nTruth: {}. Run one resolution: `{}`.\n\n", self.name, self.truth, self.command);
        // Measure names like |R_s/R - 1| carry pipes, which end a Markdown cell: escape them.
        let names: Vec<String> =
            self.rows.first().map(|r| r.errors.iter().map(|e| e.0.replace('|', "\\|")).collect()).unwrap_or_default();
        let _ = writeln!(s, "| resolution | particles | {} | wall s |", names.join(" | "));
        let _ = writeln!(s, "|---|---|{}---|", "---|".repeat(names.len()));
        for r in &self.rows {
            let errs: Vec<String> = r.errors.iter().map(|e| format!("{:.3e}", e.1)).collect();
            let _ = writeln!(s, "| {} | {} | {} | {:.1} |", r.resolution, r.particles, errs.join(" | "), r.seconds);
        }
        let orders: Vec<String> = self.orders().iter().map(|o| format!("{:.2}", o.1)).collect();
        if self.errors_converge && !orders.is_empty() {
            let _ = writeln!(s, "| order (finest pair) | | {} | |", orders.join(" | "));
        }
        s
    }
}

/// Options of the suite.
#[derive(Debug, Clone)]
pub struct ValidateOptions {
    /// Only the two coarsest resolutions of each problem.
    pub quick: bool,
    /// Run only these problems (names as in [`PROBLEMS`]); empty = all.
    pub only: Vec<String>,
    /// Output directory.
    pub out_dir: PathBuf,
}

type Runner = fn(&ValidateOptions, &mut dyn FnMut(&str)) -> Result<ProblemResult>;

/// The problems, in the order the suite runs them.
pub const PROBLEMS: [(&str, Runner); 11] = [
    ("sod", sod),
    ("sod_1d", sod_1d),
    ("sedov", sedov),
    ("sedov_2d", sedov_2d),
    ("noh", noh),
    ("gresho", gresho),
    ("kelvin_helmholtz", kelvin_helmholtz),
    ("cold_collapse", cold_collapse),
    ("plummer", plummer),
    ("polytrope", polytrope),
    ("evrard", evrard),
];

/// Runs the whole suite; `progress` receives a message before each run. Writes the summary.
pub fn run(options: &ValidateOptions, progress: &mut dyn FnMut(&str)) -> Result<Vec<ProblemResult>> {
    if let Some(unknown) = options.only.iter().find(|o| !PROBLEMS.iter().any(|p| p.0 == o.as_str())) {
        let names: Vec<&str> = PROBLEMS.iter().map(|p| p.0).collect();
        return Err(treesph_driver::Error::field(
            "--only",
            format!("unknown problem `{unknown}`; known: {}", names.join(", ")),
        ));
    }
    let start = Instant::now();
    std::fs::create_dir_all(&options.out_dir).map_err(|e| treesph_driver::Error::io(&options.out_dir, e))?;
    let mut results = Vec::new();
    for (name, runner) in PROBLEMS {
        if !options.only.is_empty() && !options.only.iter().any(|o| o == name) {
            continue;
        }
        let r = runner(options, progress)?;
        write_atomically(&options.out_dir.join(r.name).join("results.md"), r.markdown().as_bytes())?;
        results.push(r);
    }
    let mut summary = format!(
        "# Validation summary\n\nRegenerated by `treesph validate{}` in {:.0} s on this machine.\n\n",
        if options.quick { " --quick" } else { "" },
        start.elapsed().as_secs_f64()
    );
    for r in &results {
        summary.push_str(&r.markdown());
        let _ = writeln!(summary, "\n![{}]({}/{})\n", r.name, r.name, r.plot.file_name().unwrap().to_string_lossy());
    }
    let summary_name = if options.only.is_empty() {
        "summary.md".to_string()
    } else {
        format!("summary-{}.md", options.only.join("-"))
    };
    write_atomically(&options.out_dir.join(summary_name), summary.as_bytes())?;
    Ok(results)
}

/// Resolutions per problem in a full run and with `--quick` (the coarsest ones).
const FULL_RUNGS: usize = 3;
const QUICK_RUNGS: usize = 2;

fn ladder<T: Copy>(options: &ValidateOptions, full: &[T]) -> Vec<T> {
    debug_assert_eq!(full.len(), FULL_RUNGS, "every problem climbs the same number of rungs");
    full[..runs_per_problem(options.quick).min(full.len())].to_vec()
}

fn folder(options: &ValidateOptions, name: &str) -> Result<PathBuf> {
    let dir = options.out_dir.join(name);
    std::fs::create_dir_all(&dir).map_err(|e| treesph_driver::Error::io(&dir, e))?;
    Ok(dir)
}

fn sampled(lo: f64, hi: f64, n: usize, f: impl Fn(f64) -> f64) -> Vec<(f64, f64)> {
    (0..=n).map(|k| lo + (hi - lo) * k as f64 / n as f64).map(|x| (x, f(x))).collect()
}

fn gas_columns(sim: &Simulation) -> (&[f64], &[f64]) {
    let gas = sim.particles.gas.as_ref().expect("gas problem");
    (&gas.density, &gas.pressure)
}

fn dots<'a>(
    title: String,
    x_label: &'a str,
    y_label: &'a str,
    points: Vec<(f64, f64)>,
    exact: Vec<(f64, f64)>,
) -> Panel<'a> {
    Panel {
        title,
        x_label,
        y_label,
        simulated: points,
        dots: true,
        simulated_label: "treesph (particles)".into(),
        exact,
        exact_label: "exact",
    }
}

fn timed<T>(f: impl FnOnce() -> Result<T>) -> Result<(T, f64)> {
    let start = Instant::now();
    let r = f()?;
    Ok((r, start.elapsed().as_secs_f64()))
}

/// What one run of a ladder measured.
struct Measured<R> {
    result: R,
    particles: usize,
    errors: Vec<(&'static str, f64)>,
}

/// Runs `run` at every resolution of the ladder (`full`, or its first two with `--quick`),
/// timing each, and returns the table rows and the finest run's result (for the figure).
fn climb<P: Copy, R>(
    options: &ValidateOptions,
    full: &[P],
    progress: &mut dyn FnMut(&str),
    problem: &str,
    label: impl Fn(P) -> String,
    scale: impl Fn(P, usize) -> f64,
    run: impl Fn(P) -> Result<Measured<R>>,
) -> Result<(Vec<Row>, R)> {
    let mut rows = Vec::new();
    let mut finest = None;
    for p in ladder(options, full) {
        progress(&format!("{problem}, {}", label(p)));
        let (m, seconds) = timed(|| run(p))?;
        let scale = scale(p, m.particles);
        rows.push(Row { resolution: label(p), scale, particles: m.particles, errors: m.errors, seconds });
        finest = Some(m.result);
    }
    Ok((rows, finest.expect("every ladder has a resolution")))
}

fn spacing_label(d: f64) -> String {
    format!("spacing {d}")
}

fn count_label(n: usize) -> String {
    format!("N = {n}")
}

/// Linear resolution of `particles` particles: N^{-1/3}.
fn count_scale<P>(_: P, particles: usize) -> f64 {
    (particles as f64).powf(-1.0 / 3.0)
}

/// Sod tube at t = 0.2 against the exact Riemann solution (Toro 2009).
pub fn sod(options: &ValidateOptions, progress: &mut dyn FnMut(&str)) -> Result<ProblemResult> {
    sod_in(options, progress, "sod", &[0.02, 0.01, 0.005], v::sod, "treesph run scenes/sod.json")
}

/// The Sod tube in one dimension (GANDALF's shock-tube bar is a 1D test).
pub fn sod_1d(options: &ValidateOptions, progress: &mut dyn FnMut(&str)) -> Result<ProblemResult> {
    sod_in(options, progress, "sod_1d", &[0.0025, 0.00125, 0.000625], v::sod_1d, "treesph run scenes/sod_1d.json")
}

type SodRunner = fn(f64) -> Result<(Simulation, v::L1Errors)>;

fn sod_in(
    options: &ValidateOptions,
    progress: &mut dyn FnMut(&str),
    name: &'static str,
    ladder: &[f64],
    runner: SodRunner,
    command: &str,
) -> Result<ProblemResult> {
    let (rows, sim) = climb(
        options,
        ladder,
        progress,
        name,
        spacing_label,
        |d, _| d,
        |d| {
            let (sim, e) = runner(d)?;
            let errors = vec![("L1(rho)", e.density), ("L1(v_x)", e.velocity), ("L1(P)", e.pressure)];
            Ok(Measured { particles: sim.particles.len(), errors, result: sim })
        },
    )?;
    let exact = Riemann::solve(
        State { density: 1.0, velocity: 0.0, pressure: 1.0 },
        State { density: 0.125, velocity: 0.0, pressure: 0.1 },
        1.4,
    );
    let t = sim.time;
    let (rho, pressure) = gas_columns(&sim);
    let inside: Vec<usize> =
        (0..sim.particles.len()).filter(|&i| (0.0..1.0).contains(&sim.particles.positions[i].x)).collect();
    let x = |i: usize| sim.particles.positions[i].x;
    let state = |x: f64| exact.sample((x - 0.5) / t);
    let title = |q: &str| format!("Sod {q}, t = {t:.1}, spacing {}", rows.last().unwrap().scale);
    let panels = [
        dots(
            title("density"),
            "x",
            "rho",
            inside.iter().map(|&i| (x(i), rho[i])).collect(),
            sampled(0.0, 1.0, 2000, |x| state(x).density),
        ),
        dots(
            title("velocity"),
            "x",
            "v_x",
            inside.iter().map(|&i| (x(i), sim.particles.velocities[i].x)).collect(),
            sampled(0.0, 1.0, 2000, |x| state(x).velocity),
        ),
        dots(
            title("pressure"),
            "x",
            "P",
            inside.iter().map(|&i| (x(i), pressure[i])).collect(),
            sampled(0.0, 1.0, 2000, |x| state(x).pressure),
        ),
    ];
    let plot = comparison_panels(&folder(options, name)?.join(format!("{name}.png")), &panels)?;
    Ok(ProblemResult {
        name,
        truth:
            "exact Riemann solution (crates/analysis/src/analytic/riemann.rs); L1 = mean |q - q_exact| over the particles of 0 <= x < 1",
        command: command.into(),
        rows,
        plot,
        errors_converge: true,
    })
}

/// Sedov–Taylor blast at t = 0.05 against the similarity solution.
pub fn sedov(options: &ValidateOptions, progress: &mut dyn FnMut(&str)) -> Result<ProblemResult> {
    let (rows, sim) = climb(
        options,
        &[16usize, 32, 48],
        progress,
        "sedov",
        |c| format!("{c}^3"),
        |c, _| 1.0 / c as f64,
        |c| {
            let (sim, m) = v::sedov(1.0 / c as f64)?;
            let errors = vec![
                ("|R_s/R_exact - 1|", (m.shock_radius / m.exact_shock_radius - 1.0).abs()),
                ("L1(rho)/rho_s", m.errors.density),
                ("L1(v)/v_s", m.errors.velocity),
                ("L1(P)/P_s", m.errors.pressure),
            ];
            Ok(Measured { particles: sim.particles.len(), errors, result: sim })
        },
    )?;
    let plot = sedov_panels(options, "sedov", &sim, &Sedov::new(5.0 / 3.0), &rows.last().unwrap().resolution)?;
    Ok(ProblemResult {
        name: "sedov",
        truth: "Sedov-Taylor similarity solution (crates/analysis/src/analytic/sedov.rs), R_s = 1.15167 (E t^2/rho)^(1/5); shock radius = peak of the binned density; L1 over 0.4 < r/R_s < 1 normalised by the post-shock values",
        command: "treesph run scenes/sedov.json".into(),
        rows,
        plot,
        errors_converge: true,
    })
}

/// The Sedov blast in 2D as GANDALF's test runs it (its L1(P) bar is a 2D test).
pub fn sedov_2d(options: &ValidateOptions, progress: &mut dyn FnMut(&str)) -> Result<ProblemResult> {
    let (rows, sim) = climb(
        options,
        &[64usize, 128, 256],
        progress,
        "sedov_2d",
        |c| format!("{c}^2"),
        |c, _| 1.0 / c as f64,
        |c| {
            let run = v::sedov_2d(c)?;
            let m = run.measurement;
            let errors = vec![
                ("|R_s/R_exact - 1|", (m.shock_radius / m.exact_shock_radius - 1.0).abs()),
                ("GANDALF L1(P)", run.gandalf_pressure_l1),
                ("L1(rho)/rho_s", m.errors.density),
                ("L1(P)/P_s", m.errors.pressure),
            ];
            Ok(Measured { particles: run.simulation.particles.len(), errors, result: run.simulation })
        },
    )?;
    let sedov = Sedov::with_dimensions(5.0 / 3.0, 2);
    let plot = sedov_panels(options, "sedov_2d", &sim, &sedov, &rows.last().unwrap().resolution)?;
    Ok(ProblemResult {
        name: "sedov_2d",
        truth: "cylindrical Sedov-Taylor solution (crates/analysis/src/analytic/sedov.rs, nu = 2), R_s = 1.1538 (E t^2/rho)^(1/4); GANDALF L1(P) = mean |P - P_exact| over 0.4 < r < 1 (absolute r, its test's norm); the other L1 over 0.4 < r/R_s < 1 normalised by the post-shock values",
        command: "treesph run scenes/sedov_2d.json".into(),
        rows,
        plot,
        errors_converge: true,
    })
}

/// Density, radial velocity and pressure against the similarity solution.
fn sedov_panels(
    options: &ValidateOptions,
    name: &str,
    sim: &Simulation,
    sedov: &Sedov,
    resolution: &str,
) -> Result<PathBuf> {
    let t = sim.time;
    let rs = sedov.shock_radius(1.0, 1.0, t);
    let exact = |r: f64| if r < rs { sedov.state(1.0, 1.0, t, r) } else { (1.0, 0.0, 0.0) };
    let (rho, pressure) = gas_columns(sim);
    let p = &sim.particles;
    let r = |i: usize| p.positions[i].length();
    let near: Vec<usize> = (0..p.len()).filter(|&i| r(i) < 1.5 * rs).collect();
    let v_r = |i: usize| if r(i) > 0.0 { p.velocities[i].dot(p.positions[i]) / r(i) } else { 0.0 };
    let title = |q: &str| format!("Sedov {q}, t = {t}, {resolution}");
    let panels = [
        dots(
            title("density"),
            "r",
            "rho",
            near.iter().map(|&i| (r(i), rho[i])).collect(),
            sampled(0.0, 1.5 * rs, 1500, |r| exact(r).0),
        ),
        dots(
            title("radial velocity"),
            "r",
            "v_r",
            near.iter().map(|&i| (r(i), v_r(i))).collect(),
            sampled(0.0, 1.5 * rs, 1500, |r| exact(r).1),
        ),
        dots(
            title("pressure"),
            "r",
            "P",
            near.iter().map(|&i| (r(i), pressure[i])).collect(),
            sampled(0.0, 1.5 * rs, 1500, |r| exact(r).2),
        ),
    ];
    Ok(comparison_panels(&folder(options, name)?.join(format!("{name}.png")), &panels)?)
}

/// Noh implosion at t = 0.6: ρ = 64 inside the shock at r = t/3, (1 + t/r)² outside.
pub fn noh(options: &ValidateOptions, progress: &mut dyn FnMut(&str)) -> Result<ProblemResult> {
    let (rows, sim) = climb(
        options,
        &[0.1, 0.05, 0.035],
        progress,
        "noh",
        spacing_label,
        |d, _| d,
        |d| {
            let sim = v::noh(d)?;
            let m = v::noh_measurement(&sim.particles, sim.time);
            let errors =
                vec![("|rho_post/64 - 1|", (m.post_shock_density / 64.0 - 1.0).abs()), ("L1(rho)/64", m.density_l1)];
            Ok(Measured { particles: sim.particles.len(), errors, result: sim })
        },
    )?;
    let t = sim.time;
    let (rho, _) = gas_columns(&sim);
    let p = &sim.particles;
    let points = (0..p.len()).map(|i| (p.positions[i].length(), rho[i])).filter(|q| q.0 < 0.6).collect();
    let panels = [dots(
        format!("Noh density, t = {t}, {}", rows.last().unwrap().resolution),
        "r",
        "rho",
        points,
        sampled(0.005, 0.6, 1000, |r| v::noh_density(r, t)),
    )];
    let plot = comparison_panels(&folder(options, "noh")?.join("noh.png"), &panels)?;
    Ok(ProblemResult {
        name: "noh",
        truth: "Noh (1987): rho = 64 for r < t/3, (1 + t/r)^2 outside; post-shock mean over t/6 < r < 0.8 t/3 (away from the wall-heated centre); L1 over r < 0.5",
        command: "treesph run scenes/noh.json".into(),
        rows,
        plot,
        errors_converge: true,
    })
}

/// Gresho–Chan vortex at t = 1: the stationary v_φ(r).
pub fn gresho(options: &ValidateOptions, progress: &mut dyn FnMut(&str)) -> Result<ProblemResult> {
    let (rows, sim) = climb(
        options,
        &[0.04, 0.028, 0.02],
        progress,
        "gresho",
        spacing_label,
        |d, _| d,
        |d| {
            let sim = v::gresho(d)?;
            let errors = vec![("L1(v_phi)", v::gresho_l1(&sim.particles))];
            Ok(Measured { particles: sim.particles.len(), errors, result: sim })
        },
    )?;
    let p = &sim.particles;
    let points = (0..p.len())
        .map(|i| {
            let (r, v_phi) = v::gresho_polar(p.positions[i], p.velocities[i]);
            (r, v_phi)
        })
        .filter(|q| q.0 < 0.5)
        .collect();
    let panels = [dots(
        format!("Gresho v_phi, t = {}, {}", sim.time, rows.last().unwrap().resolution),
        "r",
        "v_phi",
        points,
        sampled(0.0, 0.5, 500, treesph_analysis::analytic::equilibria::gresho_velocity),
    )];
    let plot = comparison_panels(&folder(options, "gresho")?.join("gresho.png"), &panels)?;
    Ok(ProblemResult {
        name: "gresho",
        truth: "the initial, stationary v_phi(r) of Gresho & Chan (1990); L1 = mean |v_phi - v_exact| over particles with r < 0.5",
        command: "treesph run scenes/gresho.json".into(),
        rows,
        plot,
        errors_converge: true,
    })
}

/// Kelvin–Helmholtz (McNally et al. 2012): growth rate of the seeded mode in its linear phase.
pub fn kelvin_helmholtz(options: &ValidateOptions, progress: &mut dyn FnMut(&str)) -> Result<ProblemResult> {
    let label = |c: usize| format!("spacing 1/{c}");
    let (rows, run) = climb(
        options,
        &[32usize, 48, 64],
        progress,
        "kelvin-helmholtz",
        label,
        |c, _| 1.0 / c as f64,
        |c| {
            let run = v::kelvin_helmholtz(1.0 / c as f64)?;
            let errors = vec![
                ("growth rate", run.growth_rate),
                ("|sigma/sigma_sharp - 1|", (run.growth_rate / v::KH_SHARP_GROWTH_RATE - 1.0).abs()),
            ];
            Ok(Measured { particles: run.particles, errors, result: run })
        },
    )?;
    let label = &rows.last().expect("a row per run").resolution;
    let w0 = v::KH_FIT_WINDOW.0;
    let m0 = run.amplitude.iter().find(|p| p.0 >= w0).map_or(run.amplitude[0].1, |p| p.1);
    let panels = [Panel {
        title: format!("KH mode amplitude (log), {label}"),
        x_label: "t",
        y_label: "ln M",
        simulated: run.amplitude.iter().filter(|p| p.1 > 0.0).map(|p| (p.0, p.1.ln())).collect(),
        dots: false,
        simulated_label: "treesph".into(),
        exact: vec![(w0, m0.ln()), (w0 + 0.3, m0.ln() + 0.3 * v::KH_SHARP_GROWTH_RATE)],
        exact_label: "sharp-interface rate 5.92 (upper bound)",
    }];
    let plot = comparison_panels(&folder(options, "kelvin_helmholtz")?.join("kelvin_helmholtz.png"), &panels)?;
    Ok(ProblemResult {
        name: "kelvin_helmholtz",
        truth: "linear growth of the seeded v_y mode (McNally et al. 2012 amplitude, eqs. 10-13), slope of ln M over 0.7 <= t <= 1.5 (after the initial adjustment), against the sharp incompressible interface rate 5.92 (an upper bound: no closed form exists for the smooth, compressible layer, so convergence across resolutions is the check).",
        command: "treesph run scenes/kelvin_helmholtz.json".into(),
        rows,
        plot,
        errors_converge: false,
    })
}

/// Pressure-free collapse of a uniform sphere: time for the half-mass radius to halve.
pub fn cold_collapse(options: &ValidateOptions, progress: &mut dyn FnMut(&str)) -> Result<ProblemResult> {
    let (rows, run) =
        climb(options, &[2000usize, 10000, 30000], progress, "cold collapse", count_label, count_scale, |n| {
            let run = v::cold_collapse(n)?;
            let errors =
                vec![("|t_half/t_exact - 1|", (run.half_radius_time / v::COLD_COLLAPSE_HALF_TIME - 1.0).abs())];
            Ok(Measured { particles: run.particles, errors, result: run })
        })?;
    let mut panels = Vec::new();
    for (k, f) in v::COLLAPSE_FRACTIONS.iter().enumerate() {
        panels.push(Panel {
            title: format!("{:.0} % Lagrangian radius, {}", 100.0 * f, rows.last().unwrap().resolution),
            x_label: "t",
            y_label: "r / r(0)",
            simulated: run.radii.iter().map(|(t, r)| (*t, r[k] / run.radii[0].1[k])).collect(),
            dots: false,
            simulated_label: "treesph".into(),
            exact: v::free_fall_curve(),
            exact_label: "pressure-free collapse",
        });
    }
    let plot = comparison_panels(&folder(options, "cold_collapse")?.join("cold_collapse.png"), &panels)?;
    Ok(ProblemResult {
        name: "cold_collapse",
        truth: "pressure-free homologous collapse, t = sqrt(R^3/2GM) (arccos sqrt(x) + sqrt(x(1-x))): r/r0 = 1/2 at t = 0.9089",
        command: "treesph run scenes/cold_collapse.json".into(),
        rows,
        plot,
        errors_converge: true,
    })
}

/// Plummer sphere, gravity only, over 10 crossing times: Lagrangian radii constant.
pub fn plummer(options: &ValidateOptions, progress: &mut dyn FnMut(&str)) -> Result<ProblemResult> {
    let (rows, run) =
        climb(options, &[4096usize, 16_384, 65_536], progress, "plummer", count_label, count_scale, |n| {
            let run = v::plummer(n)?;
            let errors = vec![
                ("max dev r10", run.max_drift[0]),
                ("max dev r50", run.max_drift[1]),
                ("max dev r90", run.max_drift[2]),
                ("trend r10", run.trend[0].abs()),
                ("trend r50", run.trend[1].abs()),
                ("trend r90", run.trend[2].abs()),
            ];
            Ok(Measured { particles: run.particles, errors, result: run })
        })?;
    let mut panels = Vec::new();
    for (k, f) in v::PLUMMER_FRACTIONS.iter().enumerate() {
        let r0 = run.radii[0].1[k];
        panels.push(Panel {
            title: format!("{:.0} % Lagrangian radius, {}", 100.0 * f, rows.last().unwrap().resolution),
            x_label: "t / t_cross",
            y_label: "r / r(0)",
            simulated: run.radii.iter().map(|(t, r)| (*t / v::PLUMMER_CROSSING_TIME, r[k] / r0)).collect(),
            dots: false,
            simulated_label: "treesph".into(),
            exact: vec![(0.0, 1.0), (10.0, 1.0)],
            exact_label: "equilibrium",
        });
    }
    let plot = comparison_panels(&folder(options, "plummer")?.join("plummer.png"), &panels)?;
    Ok(ProblemResult {
        name: "plummer",
        truth: "equilibrium: the 10/50/90 % Lagrangian radii stay at their initial values; max dev = max over t <= 10 t_cross of |r/r(0) - 1| (includes the sample's Poisson noise), trend = |change of the least-squares line through r/r(0) over the run|",
        command: "treesph run scenes/plummer.json".into(),
        rows,
        plot,
        errors_converge: true,
    })
}

/// n = 1 polytrope after 5 time units: the Lane–Emden density profile stays.
pub fn polytrope(options: &ValidateOptions, progress: &mut dyn FnMut(&str)) -> Result<ProblemResult> {
    let (rows, sim) =
        climb(options, &[2000usize, 5000, 10000], progress, "polytrope", count_label, count_scale, |n| {
            let sim = v::polytrope(n)?;
            let errors = vec![("L1(rho)/rho_c", v::polytrope_l1(&sim.particles))];
            Ok(Measured { particles: sim.particles.len(), errors, result: sim })
        })?;
    let (rho, _) = gas_columns(&sim);
    let p = &sim.particles;
    let points = (0..p.len()).map(|i| (p.positions[i].length(), rho[i])).collect();
    let panels = [dots(
        format!("n = 1 polytrope density, t = {}, {}", sim.time, rows.last().unwrap().resolution),
        "r",
        "rho",
        points,
        sampled(0.0, 1.0, 500, |r| {
            treesph_analysis::analytic::equilibria::polytrope_density(r, 1.0, v::POLYTROPE_CENTRAL_DENSITY)
        }),
    )];
    let plot = comparison_panels(&folder(options, "polytrope")?.join("polytrope.png"), &panels)?;
    Ok(ProblemResult {
        name: "polytrope",
        truth: "Lane-Emden n = 1: rho = rho_c sin(pi r/R)/(pi r/R), rho_c = pi M/(4 R^3); L1 over particles with r < 0.9 R, divided by rho_c",
        command: "treesph run scenes/polytrope.json".into(),
        rows,
        plot,
        errors_converge: true,
    })
}

/// Evrard collapse at t = 0.8 against the 1D PPM solution (Steinmetz & Müller 1993).
pub fn evrard(options: &ValidateOptions, progress: &mut dyn FnMut(&str)) -> Result<ProblemResult> {
    let reference = evrard_ppm_reference(5.0 / 3.0);
    let (rows, (sim, profiles)) =
        climb(options, &[1472usize, 10000, 30000], progress, "evrard", count_label, count_scale, |n| {
            let sim = v::run_scene(treesph_driver::scene::EVRARD_SCENE_JSON, "evrard.json", |s| {
                s.initial_conditions = Ic::EvrardLattice { particles: n };
                s.end_time = 0.8;
                s.output.snapshot_times.clear();
                s.output.profile_time = None;
            })?;
            let profiles = radial_profiles(&sim.particles, 5.0 / 3.0, 40);
            let infall = deviation_from_reference(&profiles, &reference, 0.35, 0.9);
            let core = deviation_from_reference(&profiles, &reference, 0.02, 0.08);
            let errors = vec![
                ("infall dex(rho)", infall.density_log_ratio),
                ("infall |dv|", infall.radial_velocity),
                ("infall dex(A)", infall.entropy_log_ratio),
                ("core dex(rho)", core.density_log_ratio),
            ];
            Ok(Measured { particles: sim.particles.len(), errors, result: (sim, profiles) })
        })?;
    let plot = treesph_plots::profile_plot(&folder(options, "evrard")?, &sim.scene.name, sim.gamma(), &profiles, 0.8)?;
    Ok(ProblemResult {
        name: "evrard",
        truth: "1D PPM solution at t = 0.8 (Steinmetz & Mueller 1993, from GADGET-4); median over radial bins of |log10 ratio| (density, entropy A) and |v_r - v_ppm|, infall 0.35 < r < 0.9 and core 0.02 < r < 0.08",
        command: "treesph run (embedded scene; profiles at t = 0.8)".into(),
        rows,
        plot,
        errors_converge: true,
    })
}

/// Runs per problem (for a progress bar's length).
pub fn runs_per_problem(quick: bool) -> usize {
    if quick {
        QUICK_RUNGS
    } else {
        FULL_RUNGS
    }
}

/// The default output directory of the suite.
pub fn default_out_dir(quick: bool) -> PathBuf {
    Path::new(if quick { "runs/validate-quick" } else { "validation" }).to_path_buf()
}
