//! What every problem folder's ladder shares: how a run is asked for ([`Runner`], which
//! treesph-validation implements with the driver, so this crate never depends on it), the
//! table row of one resolution, the problem's result with its convergence orders, the suite
//! that runs every registered ladder and writes `<out>/<problem>/{<problem>.png, results.md}`
//! and `<out>/summary.md`, and the figure helpers.

use crate::{Error, InitialConditionsSpec, PROBLEMS};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;
use treesph_analysis::diagnostics::Diagnostics;
use treesph_core::Particles;
use treesph_plots::Panel;

/// A problem's validation ladder: runs it at each resolution through `runner`, reporting
/// each run to `progress` before it starts, and draws the finest.
pub type Ladder = fn(&ValidateOptions, &dyn Runner, &mut dyn FnMut(&str)) -> Result<ProblemResult, Error>;

/// One run a problem asks for: its scene (JSON, usually the folder's `scene.json`) with the
/// initial conditions and end time replaced. Validation runs write no snapshots, profiles or
/// images (the runner drops those outputs, whose times would also shorten steps).
#[derive(Debug, Clone)]
pub struct RunRequest<'a> {
    /// The scene's JSON text.
    pub scene: &'a str,
    /// Its name in error messages.
    pub source_name: &'a str,
    /// Replaces the scene's `initial_conditions` when given.
    pub initial_conditions: Option<InitialConditionsSpec>,
    /// Replaces the scene's `end_time` when given.
    pub end_time: Option<f64>,
}

impl<'a> RunRequest<'a> {
    /// The scene as it is.
    pub fn new(scene: &'a str, source_name: &'a str) -> Self {
        Self { scene, source_name, initial_conditions: None, end_time: None }
    }

    /// With other initial conditions.
    pub fn with_initial_conditions(mut self, initial_conditions: InitialConditionsSpec) -> Self {
        self.initial_conditions = Some(initial_conditions);
        self
    }

    /// With the scene's own initial conditions, changed by `edit` (a problem's run sets one
    /// parameter of its own set-up, a spacing or a particle count).
    pub fn with_edited_initial_conditions(self, edit: impl FnOnce(&mut InitialConditionsSpec)) -> Self {
        let mut ic = initial_conditions_of(self.scene);
        edit(&mut ic);
        self.with_initial_conditions(ic)
    }

    /// With another end time.
    pub fn until(mut self, end_time: f64) -> Self {
        self.end_time = Some(end_time);
        self
    }
}

/// What a finished run hands back to the problem that asked for it.
#[derive(Debug, Clone)]
pub struct Finished {
    /// The particles at the end.
    pub particles: Particles,
    /// The simulated time reached.
    pub time: f64,
    /// Every row of the run's `energy.csv`.
    pub diagnostics: Vec<Diagnostics>,
    /// Steps taken (sync points with individual time steps).
    pub steps: u64,
}

/// Runs scenes for the problems. treesph-validation implements it with the driver; a test
/// can implement it with anything that integrates a scene.
pub trait Runner {
    /// Runs `request` to its end time, calling `observe` with the particles and the time at
    /// t = 0 and after every step.
    fn run(&self, request: RunRequest<'_>, observe: &mut dyn FnMut(&Particles, f64)) -> Result<Finished, Error>;
}

/// The `initial_conditions` of a scene's JSON text (a problem's run changes one parameter of
/// its own scene's set-up).
pub fn initial_conditions_of(scene: &str) -> InitialConditionsSpec {
    #[derive(serde::Deserialize)]
    struct Only {
        initial_conditions: InitialConditionsSpec,
    }
    let only: Only = serde_json::from_str(scene).expect("a problem folder's scene parses");
    only.initial_conditions
}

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

/// Runs every registered ladder (or those in `options.only`) through `runner`; `progress`
/// receives a message before each run. Writes each problem's `results.md` and the summary.
pub fn run(
    options: &ValidateOptions,
    runner: &dyn Runner,
    progress: &mut dyn FnMut(&str),
) -> Result<Vec<ProblemResult>, Error> {
    if let Some(unknown) = options.only.iter().find(|o| !PROBLEMS.iter().any(|p| p.0 == o.as_str())) {
        let names: Vec<&str> = PROBLEMS.iter().map(|p| p.0).collect();
        return Err(treesph_core::FieldError::new(
            "--only",
            format!("unknown problem `{unknown}`; known: {}", names.join(", ")),
        )
        .into());
    }
    let start = Instant::now();
    std::fs::create_dir_all(&options.out_dir).map_err(|e| treesph_io::IoError::os(&options.out_dir, e))?;
    let mut results = Vec::new();
    for &(name, ladder) in PROBLEMS {
        if !options.only.is_empty() && !options.only.iter().any(|o| o == name) {
            continue;
        }
        let r = ladder(options, runner, progress)?;
        treesph_io::write_atomically(&options.out_dir.join(r.name).join("results.md"), r.markdown().as_bytes())?;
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
    treesph_io::write_atomically(&options.out_dir.join(summary_name), summary.as_bytes())?;
    Ok(results)
}

/// Resolutions per problem in a full run and with `--quick` (the coarsest ones).
const FULL_RUNGS: usize = 3;
const QUICK_RUNGS: usize = 2;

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

fn ladder<T: Copy>(options: &ValidateOptions, full: &[T]) -> Vec<T> {
    debug_assert_eq!(full.len(), FULL_RUNGS, "every problem climbs the same number of rungs");
    full[..runs_per_problem(options.quick).min(full.len())].to_vec()
}

/// The problem's output folder, created.
pub fn folder(options: &ValidateOptions, name: &str) -> Result<PathBuf, Error> {
    let dir = options.out_dir.join(name);
    std::fs::create_dir_all(&dir).map_err(|e| treesph_io::IoError::os(&dir, e))?;
    Ok(dir)
}

/// `f` at `n + 1` evenly spaced points of [lo, hi].
pub fn sampled(lo: f64, hi: f64, n: usize, f: impl Fn(f64) -> f64) -> Vec<(f64, f64)> {
    (0..=n).map(|k| lo + (hi - lo) * k as f64 / n as f64).map(|x| (x, f(x))).collect()
}

/// The gas density and pressure columns of a finished run.
pub fn gas_columns(run: &Finished) -> (&[f64], &[f64]) {
    let gas = run.particles.gas.as_ref().expect("gas problem");
    (&gas.density, &gas.pressure)
}

/// A panel of particle dots against an exact curve.
pub fn dots<'a>(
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

/// What one run of a ladder measured.
pub struct Measured<R> {
    /// What the figure is drawn from (the finest run's is kept).
    pub result: R,
    /// Particles.
    pub particles: usize,
    /// Named error measures.
    pub errors: Vec<(&'static str, f64)>,
}

/// Runs `run` at every resolution of the ladder (`full`, or its first two with `--quick`),
/// timing each, and returns the table rows and the finest run's result (for the figure).
pub fn climb<P: Copy, R>(
    options: &ValidateOptions,
    full: &[P],
    progress: &mut dyn FnMut(&str),
    problem: &str,
    label: impl Fn(P) -> String,
    scale: impl Fn(P, usize) -> f64,
    run: impl Fn(P) -> Result<Measured<R>, Error>,
) -> Result<(Vec<Row>, R), Error> {
    let mut rows = Vec::new();
    let mut finest = None;
    for p in ladder(options, full) {
        progress(&format!("{problem}, {}", label(p)));
        let start = Instant::now();
        let m = run(p)?;
        let seconds = start.elapsed().as_secs_f64();
        let scale = scale(p, m.particles);
        rows.push(Row { resolution: label(p), scale, particles: m.particles, errors: m.errors, seconds });
        finest = Some(m.result);
    }
    Ok((rows, finest.expect("every ladder has a resolution")))
}

/// `spacing d`.
pub fn spacing_label(d: f64) -> String {
    format!("spacing {d}")
}

/// `N = n`.
pub fn count_label(n: usize) -> String {
    format!("N = {n}")
}

/// Linear resolution of `particles` particles: N^{-1/3}.
pub fn count_scale<P>(_: P, particles: usize) -> f64 {
    (particles as f64).powf(-1.0 / 3.0)
}
