//! Scene files: what to simulate, which physics are on, and what to write.
//!
//! A scene is JSON. Physics blocks are optional: a scene without `hydro` allocates no gas
//! fields and builds no neighbour trees; a scene without `gravity` builds no multipoles.
//! Unknown fields are errors (serde names them, with the line); values out of range are
//! errors naming the dotted field path. The default scene is the Evrard collapse, embedded
//! in the binary from `scenes/evrard.json`.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use treesph_kernels::KernelKind;

/// The embedded default scene (Evrard collapse, N ≈ 10⁴, to t = 3).
pub const EVRARD_SCENE_JSON: &str = include_str!("../scenes/evrard.json");

/// A complete scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// Short name, used for the run directory.
    pub name: String,
    /// Free text.
    #[serde(default)]
    pub description: String,
    /// Initial conditions.
    pub initial_conditions: InitialConditionsSpec,
    /// Self-gravity; absent = none.
    #[serde(default)]
    pub gravity: Option<GravitySpec>,
    /// Hydrodynamics; absent = collisionless particles.
    #[serde(default)]
    pub hydro: Option<HydroSpec>,
    /// Time integration.
    #[serde(default)]
    pub integrator: IntegratorSpec,
    /// Simulated end time (code units).
    pub end_time: f64,
    /// Outputs.
    #[serde(default)]
    pub output: OutputSpec,
}

/// Initial-condition generators.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum InitialConditionsSpec {
    /// GADGET's stretched-lattice Evrard sphere with about `particles` particles (1472 is
    /// GADGET's own set, grid 14).
    EvrardLattice {
        /// Approximate particle count (the lattice picks the nearest grid).
        particles: usize,
    },
    /// Randomly sampled Evrard sphere.
    EvrardRandom {
        /// Particle count.
        particles: usize,
        /// Random seed.
        #[serde(default = "default_seed")]
        seed: u64,
    },
    /// Plummer sphere (collisionless).
    Plummer {
        /// Particle count.
        particles: usize,
        /// Total mass.
        #[serde(default = "one")]
        mass: f64,
        /// Scale radius a.
        #[serde(default = "one")]
        scale_radius: f64,
        /// Random seed.
        #[serde(default = "default_seed")]
        seed: u64,
    },
}

fn default_seed() -> u64 {
    1
}
fn one() -> f64 {
    1.0
}

/// Self-gravity settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GravitySpec {
    /// `"barnes-hut"` or `"direct"`.
    #[serde(default = "default_solver")]
    pub solver: String,
    /// Opening criterion (Barnes–Hut only).
    #[serde(default)]
    pub opening: OpeningSpec,
    /// `"monopole"` or `"quadrupole"`.
    #[serde(default = "default_multipole")]
    pub multipole: String,
    /// Plummer-equivalent softening ε (spline support 2.8 ε).
    pub softening: f64,
    /// G in code units.
    #[serde(default = "one")]
    pub gravitational_constant: f64,
    /// Tree leaf size.
    #[serde(default = "default_leaf")]
    pub leaf_size: usize,
}

fn default_solver() -> String {
    "barnes-hut".into()
}
fn default_multipole() -> String {
    "quadrupole".into()
}
fn default_leaf() -> usize {
    4
}

/// Tree opening criterion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OpeningSpec {
    /// `"geometric"` (l/r < θ) or `"relative"` (GADGET: G M l²/r⁴ ≤ α |a_old|).
    #[serde(default = "default_criterion")]
    pub criterion: String,
    /// θ (geometric; also the relative criterion's first evaluation).
    #[serde(default = "default_theta")]
    pub theta: f64,
    /// α (relative).
    #[serde(default = "default_alpha")]
    pub alpha: f64,
}

impl Default for OpeningSpec {
    fn default() -> Self {
        Self {
            criterion: default_criterion(),
            theta: default_theta(),
            alpha: default_alpha(),
        }
    }
}

fn default_criterion() -> String {
    "geometric".into()
}
fn default_theta() -> f64 {
    0.5
}
fn default_alpha() -> f64 {
    0.005
}

/// Hydro settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HydroSpec {
    /// `"grad-h"` or `"classic"`.
    #[serde(default = "default_scheme")]
    pub scheme: String,
    /// `"cubic_spline"`, `"quintic_spline"`, `"wendland_c2"`, `"wendland_c4"`, `"wendland_c6"`.
    #[serde(default = "default_kernel")]
    pub kernel: String,
    /// Neighbour number `N_ngb = (4π/3) h³ ρ/m`; default: the kernel's design value.
    #[serde(default)]
    pub neighbours: Option<f64>,
    /// Equation of state.
    pub eos: EosSpec,
    /// Artificial viscosity.
    #[serde(default)]
    pub viscosity: ViscositySpec,
    /// Upper bound on h (absent = none).
    #[serde(default)]
    pub max_smoothing_length: Option<f64>,
    /// Relative tolerance of the h iteration.
    #[serde(default = "default_h_tolerance")]
    pub h_tolerance: f64,
}

fn default_scheme() -> String {
    "grad-h".into()
}
fn default_kernel() -> String {
    "cubic_spline".into()
}
fn default_h_tolerance() -> f64 {
    1e-6
}

/// Equation of state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum EosSpec {
    /// `P = (γ − 1) ρ u`.
    IdealGas {
        /// γ.
        gamma: f64,
    },
    /// `P = c² ρ`.
    Isothermal {
        /// c.
        sound_speed: f64,
    },
    /// `P = c² ρ [1 + (ρ/ρ_c)^{4/3}]^{1/2}`.
    Barotropic {
        /// c.
        sound_speed: f64,
        /// ρ_c.
        critical_density: f64,
    },
}

/// Viscosity settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViscositySpec {
    /// α.
    #[serde(default = "one")]
    pub alpha: f64,
    /// β in `v_sig = c_i + c_j − β w_ij`.
    #[serde(default = "default_beta")]
    pub beta: f64,
    /// Balsara switch.
    #[serde(default = "yes")]
    pub balsara: bool,
}

impl Default for ViscositySpec {
    fn default() -> Self {
        Self {
            alpha: 1.0,
            beta: 3.0,
            balsara: true,
        }
    }
}

fn default_beta() -> f64 {
    3.0
}
fn yes() -> bool {
    true
}

/// Integrator settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntegratorSpec {
    /// Courant factor C in Δt = 2 C h / v_sig.
    #[serde(default = "default_courant")]
    pub courant: f64,
    /// η in Δt = √(2 η ε / |a|).
    #[serde(default = "default_eta")]
    pub gravity_eta: f64,
    /// Largest step.
    #[serde(default = "default_max_step")]
    pub max_step: f64,
    /// Smallest step before the run is declared stuck.
    #[serde(default = "default_min_step")]
    pub min_step: f64,
}

impl Default for IntegratorSpec {
    fn default() -> Self {
        Self {
            courant: default_courant(),
            gravity_eta: default_eta(),
            max_step: default_max_step(),
            min_step: default_min_step(),
        }
    }
}

fn default_courant() -> f64 {
    0.15
}
fn default_eta() -> f64 {
    0.025
}
fn default_max_step() -> f64 {
    0.01
}
fn default_min_step() -> f64 {
    1e-10
}

/// What to write.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputSpec {
    /// Simulated time between rows of `energy.csv` (0 = every step).
    #[serde(default = "default_diag")]
    pub diagnostics_interval: f64,
    /// Times of GADGET format-1 snapshots (steps are shortened to hit them exactly).
    #[serde(default)]
    pub snapshot_times: Vec<f64>,
    /// `"float32"` (GADGET default) or `"float64"`.
    #[serde(default = "default_precision")]
    pub snapshot_precision: String,
    /// Time of the radial-profile plot (Evrard: 0.8, compared with the PPM solution).
    #[serde(default)]
    pub profile_time: Option<f64>,
    /// Write PNG plots at the end.
    #[serde(default = "yes")]
    pub plots: bool,
}

impl Default for OutputSpec {
    fn default() -> Self {
        Self {
            diagnostics_interval: default_diag(),
            snapshot_times: Vec::new(),
            snapshot_precision: default_precision(),
            profile_time: None,
            plots: true,
        }
    }
}

fn default_diag() -> f64 {
    0.01
}
fn default_precision() -> String {
    "float32".into()
}

fn positive(field: &str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(Error::field(
            field,
            format!("must be positive and finite, got {v}"),
        ))
    }
}

fn non_negative(field: &str, v: f64) -> Result<()> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(Error::field(
            field,
            format!("must be non-negative and finite, got {v}"),
        ))
    }
}

fn one_of(field: &str, v: &str, allowed: &[&str]) -> Result<()> {
    if allowed.contains(&v) {
        Ok(())
    } else {
        Err(Error::field(
            field,
            format!("`{v}` is not one of {allowed:?}"),
        ))
    }
}

impl Scene {
    /// The embedded Evrard scene.
    pub fn evrard() -> Self {
        Self::from_json(EVRARD_SCENE_JSON, "<embedded evrard.json>")
            .expect("the embedded scene is valid")
    }

    /// Parses and validates a scene.
    pub fn from_json(text: &str, source_name: &str) -> Result<Self> {
        let scene: Scene = serde_json::from_str(text).map_err(|e| Error::SceneParse {
            source_name: source_name.into(),
            message: e.to_string(),
        })?;
        scene.validate()?;
        Ok(scene)
    }

    /// Reads, parses and validates a scene file.
    pub fn from_file(path: &std::path::Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::from_json(&text, &path.display().to_string())
    }

    /// Range and consistency checks; the error names the field.
    pub fn validate(&self) -> Result<()> {
        if self.name.trim().is_empty() || self.name.contains(['/', '\\']) {
            return Err(Error::field(
                "name",
                "must be a non-empty name without path separators",
            ));
        }
        positive("end_time", self.end_time)?;
        let particles = match &self.initial_conditions {
            InitialConditionsSpec::EvrardLattice { particles }
            | InitialConditionsSpec::EvrardRandom { particles, .. } => {
                if self.hydro.is_none() {
                    return Err(Error::field(
                        "hydro",
                        "Evrard initial conditions are gas: the scene needs a hydro block",
                    ));
                }
                *particles
            }
            InitialConditionsSpec::Plummer {
                particles,
                mass,
                scale_radius,
                ..
            } => {
                positive("initial_conditions.mass", *mass)?;
                positive("initial_conditions.scale_radius", *scale_radius)?;
                if self.hydro.is_some() {
                    return Err(Error::field(
                        "hydro",
                        "a Plummer sphere is collisionless: remove the hydro block",
                    ));
                }
                *particles
            }
        };
        if particles == 0 {
            return Err(Error::field(
                "initial_conditions.particles",
                "must be at least 1",
            ));
        }
        if let Some(g) = &self.gravity {
            one_of("gravity.solver", &g.solver, &["barnes-hut", "direct"])?;
            one_of(
                "gravity.opening.criterion",
                &g.opening.criterion,
                &["geometric", "relative"],
            )?;
            one_of(
                "gravity.multipole",
                &g.multipole,
                &["monopole", "quadrupole"],
            )?;
            non_negative("gravity.softening", g.softening)?;
            positive("gravity.gravitational_constant", g.gravitational_constant)?;
            non_negative("gravity.opening.theta", g.opening.theta)?;
            positive("gravity.opening.alpha", g.opening.alpha)?;
            if g.leaf_size == 0 {
                return Err(Error::field("gravity.leaf_size", "must be at least 1"));
            }
            if g.solver == "direct" && g.opening != OpeningSpec::default() {
                return Err(Error::field(
                    "gravity.opening",
                    "direct summation opens nothing: remove the opening block",
                ));
            }
        }
        if let Some(h) = &self.hydro {
            one_of("hydro.scheme", &h.scheme, &["grad-h", "classic"])?;
            if KernelKind::from_name(&h.kernel).is_none() {
                let names: Vec<&str> = KernelKind::ALL.iter().map(|k| k.name()).collect();
                return Err(Error::field(
                    "hydro.kernel",
                    format!("`{}` is not one of {names:?}", h.kernel),
                ));
            }
            if let Some(n) = h.neighbours {
                if !(n.is_finite() && n >= 8.0) {
                    return Err(Error::field(
                        "hydro.neighbours",
                        format!("must be at least 8, got {n}"),
                    ));
                }
            }
            match h.eos {
                EosSpec::IdealGas { gamma } => {
                    if !(gamma.is_finite() && gamma > 1.0) {
                        return Err(Error::field(
                            "hydro.eos.gamma",
                            format!("must be > 1, got {gamma}"),
                        ));
                    }
                }
                EosSpec::Isothermal { sound_speed } => {
                    positive("hydro.eos.sound_speed", sound_speed)?
                }
                EosSpec::Barotropic {
                    sound_speed,
                    critical_density,
                } => {
                    positive("hydro.eos.sound_speed", sound_speed)?;
                    positive("hydro.eos.critical_density", critical_density)?;
                }
            }
            non_negative("hydro.viscosity.alpha", h.viscosity.alpha)?;
            non_negative("hydro.viscosity.beta", h.viscosity.beta)?;
            if let Some(m) = h.max_smoothing_length {
                positive("hydro.max_smoothing_length", m)?;
            }
            if !(h.h_tolerance > 0.0 && h.h_tolerance < 0.1) {
                return Err(Error::field(
                    "hydro.h_tolerance",
                    format!("must be in (0, 0.1), got {}", h.h_tolerance),
                ));
            }
        }
        if self.gravity.is_none() && self.hydro.is_none() {
            return Err(Error::field(
                "gravity",
                "a scene needs at least one of `gravity` and `hydro`",
            ));
        }
        let i = &self.integrator;
        positive("integrator.courant", i.courant)?;
        positive("integrator.gravity_eta", i.gravity_eta)?;
        positive("integrator.max_step", i.max_step)?;
        positive("integrator.min_step", i.min_step)?;
        if i.min_step > i.max_step {
            return Err(Error::field(
                "integrator.min_step",
                "must not exceed integrator.max_step",
            ));
        }
        let o = &self.output;
        non_negative("output.diagnostics_interval", o.diagnostics_interval)?;
        one_of(
            "output.snapshot_precision",
            &o.snapshot_precision,
            &["float32", "float64"],
        )?;
        for (k, &t) in o.snapshot_times.iter().enumerate() {
            if !(t.is_finite() && t >= 0.0 && t <= self.end_time) {
                return Err(Error::field(
                    format!("output.snapshot_times[{k}]"),
                    format!("{t} is outside [0, end_time = {}]", self.end_time),
                ));
            }
        }
        if let Some(t) = o.profile_time {
            if !(t.is_finite() && t >= 0.0 && t <= self.end_time) {
                return Err(Error::field(
                    "output.profile_time",
                    format!("{t} is outside [0, end_time]"),
                ));
            }
            if self.hydro.is_none() {
                return Err(Error::field(
                    "output.profile_time",
                    "radial gas profiles need a hydro block",
                ));
            }
        }
        Ok(())
    }
}
