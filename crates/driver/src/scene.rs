//! Scene files: what to simulate, which physics are on, and what to write.
//!
//! A scene is JSON. Physics blocks are optional: a scene without `hydro` allocates no gas
//! fields and builds no neighbour trees; a scene without `gravity` builds no multipoles.
//! Unknown fields are errors (serde names them, with the line); values out of range are
//! errors naming the dotted field path. The default scene is the Evrard collapse, embedded
//! in the binary from `scenes/evrard.json`.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use treesph_gravity::ExternalPotential;
use treesph_ics::LatticeKind;
use treesph_kernels::KernelKind;

/// The embedded default scene (Evrard collapse, N ≈ 10⁴, to t = 3).
pub const EVRARD_SCENE_JSON: &str = include_str!("../../../scenes/evrard.json");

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
    /// A fixed external potential (alone or on top of self-gravity).
    #[serde(default)]
    pub external_potential: Option<ExternalPotential>,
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
        /// Rescale the sample to exact virial equilibrium, W = −3π/32 M²/a and 2K = |W|
        /// (`treesph_ics::plummer::scale_to_virial_equilibrium`).
        #[serde(default = "yes")]
        virial_scaling: bool,
    },
    /// Uniform gas sphere at rest (the seed's cold collapse when `internal_energy` ≈ 0).
    UniformSphere {
        /// Approximate particle count.
        particles: usize,
        /// Total mass.
        #[serde(default = "one")]
        mass: f64,
        /// Radius.
        #[serde(default = "one")]
        radius: f64,
        /// Specific internal energy.
        #[serde(default)]
        internal_energy: f64,
        /// Lattice.
        #[serde(default)]
        lattice: LatticeKind,
    },
    /// Sod shock tube, periodic, two mirror tubes in x ∈ [−½, 3/2); standard one at x = ½.
    SodTube {
        /// Dense-side particle spacing.
        spacing: f64,
        /// Cross-section edge.
        #[serde(default = "default_sod_width")]
        width: f64,
        /// Lattice.
        #[serde(default)]
        lattice: LatticeKind,
    },
    /// Sedov–Taylor blast in the periodic unit box.
    SedovBlast {
        /// Particle spacing.
        spacing: f64,
        /// Blast energy.
        #[serde(default = "one")]
        energy: f64,
        /// Background pressure.
        #[serde(default = "default_cold_pressure")]
        background_pressure: f64,
        /// Particles sharing the injected energy.
        #[serde(default = "default_injection")]
        injection_neighbours: usize,
        /// Lattice.
        #[serde(default)]
        lattice: LatticeKind,
    },
    /// Noh implosion of a sphere.
    NohImplosion {
        /// Particle spacing.
        spacing: f64,
        /// Sphere radius.
        #[serde(default = "one")]
        radius: f64,
        /// Specific internal energy (≈ 0).
        #[serde(default = "default_cold_energy")]
        internal_energy: f64,
        /// Lattice.
        #[serde(default)]
        lattice: LatticeKind,
    },
    /// Gresho–Chan vortex in a periodic slab.
    GreshoVortex {
        /// Particle spacing.
        spacing: f64,
        /// Slab depth (z).
        #[serde(default = "default_depth")]
        depth: f64,
        /// Lattice.
        #[serde(default)]
        lattice: LatticeKind,
    },
    /// Kelvin–Helmholtz instability, McNally et al. (2012) smooth interface, periodic slab.
    KelvinHelmholtz {
        /// Dense-layer particle spacing.
        spacing: f64,
        /// Slab depth (z).
        #[serde(default = "default_depth")]
        depth: f64,
        /// Lattice.
        #[serde(default)]
        lattice: LatticeKind,
    },
    /// n = 1 polytrope in hydrostatic equilibrium (γ = 2).
    PolytropeN1 {
        /// Approximate particle count.
        particles: usize,
        /// Mass.
        #[serde(default = "one")]
        mass: f64,
        /// Radius.
        #[serde(default = "one")]
        radius: f64,
        /// Lattice.
        #[serde(default)]
        lattice: LatticeKind,
    },
    /// Boss & Bodenheimer (1979) rotating cloud with an m = 2 perturbation (Bate & Burkert
    /// 1997), code units M = R = G = 1.
    BossBodenheimer {
        /// Approximate particle count.
        particles: usize,
        /// Solid-body angular velocity (0.6987 = 7.2e-13 s⁻¹ for M☉ and 5e16 cm).
        #[serde(default = "default_bb_omega")]
        omega: f64,
        /// Amplitude of the cos 2φ density perturbation.
        #[serde(default = "default_bb_amplitude")]
        amplitude: f64,
        /// Isothermal sound speed (0.3222 = 1.66e4 cm/s).
        #[serde(default = "default_bb_sound_speed")]
        sound_speed: f64,
        /// Lattice.
        #[serde(default)]
        lattice: LatticeKind,
    },
    /// Particles read from a GADGET format-1 snapshot (gas if it holds type-0 particles).
    GadgetFile {
        /// File path (relative to the working directory).
        path: PathBuf,
    },
}

fn default_sod_width() -> f64 {
    0.16
}
fn default_cold_pressure() -> f64 {
    1e-6
}
fn default_cold_energy() -> f64 {
    1e-6
}
fn default_injection() -> usize {
    32
}
fn default_depth() -> f64 {
    0.16
}
fn default_bb_omega() -> f64 {
    0.6987
}
fn default_bb_amplitude() -> f64 {
    0.1
}
fn default_bb_sound_speed() -> f64 {
    0.3222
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
        Self { criterion: default_criterion(), theta: default_theta(), alpha: default_alpha() }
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
    /// Space dimensions of the hydro (3; 1 or 2 for planar test problems: the kernel is
    /// normalised in that dimension and `N_ngb = 2hρ/m` or `πh²ρ/m`).
    #[serde(default = "default_dimensions")]
    pub dimensions: i32,
}

fn default_dimensions() -> i32 {
    3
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
    /// Artificial conduction α_u (Price 2008; 0 = off, the default; see
    /// [`treesph_hydro::Viscosity::conduction`]).
    #[serde(default)]
    pub conduction: f64,
    /// `"constant"` (α everywhere) or `"cullen_dehnen"` (per-particle α ≤ `alpha`, see
    /// [`treesph_hydro::ViscositySwitch::CullenDehnen`]).
    #[serde(default = "default_switch")]
    pub switch: String,
    /// Floor of the switch's α.
    #[serde(default)]
    pub alpha_min: f64,
    /// Decay time of the switch's α, in signal crossing times of the kernel support.
    #[serde(default = "default_decay")]
    pub decay: f64,
}

impl Default for ViscositySpec {
    fn default() -> Self {
        Self {
            alpha: 1.0,
            beta: 3.0,
            balsara: true,
            conduction: 0.0,
            switch: default_switch(),
            alpha_min: 0.0,
            decay: default_decay(),
        }
    }
}

fn default_switch() -> String {
    "constant".into()
}
fn default_decay() -> f64 {
    0.25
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
    /// C_a in Δt = C_a √(h / (2|a|)) for gas (Phantom's force criterion).
    #[serde(default = "default_acceleration_factor")]
    pub acceleration_factor: f64,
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
            acceleration_factor: default_acceleration_factor(),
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
fn default_acceleration_factor() -> f64 {
    0.25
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
    /// Column-density images (gas projected along z) at given times.
    #[serde(default)]
    pub column_density: Option<ColumnDensitySpec>,
}

/// Column-density images.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColumnDensitySpec {
    /// Times of the images.
    pub times: Vec<f64>,
    /// Half-width of the square imaged, centred on the origin.
    pub extent: f64,
    /// Image size in pixels.
    #[serde(default = "default_pixels")]
    pub pixels: usize,
}

fn default_pixels() -> usize {
    512
}

impl Default for OutputSpec {
    fn default() -> Self {
        Self {
            diagnostics_interval: default_diag(),
            snapshot_times: Vec::new(),
            snapshot_precision: default_precision(),
            profile_time: None,
            plots: true,
            column_density: None,
        }
    }
}

fn default_diag() -> f64 {
    0.0
}
fn default_precision() -> String {
    "float32".into()
}

fn positive(field: &str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(Error::field(field, format!("must be positive and finite, got {v}")))
    }
}

fn non_negative(field: &str, v: f64) -> Result<()> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(Error::field(field, format!("must be non-negative and finite, got {v}")))
    }
}

fn one_of(field: &str, v: &str, allowed: &[&str]) -> Result<()> {
    if allowed.contains(&v) {
        Ok(())
    } else {
        Err(Error::field(field, format!("`{v}` is not one of {allowed:?}")))
    }
}

impl Scene {
    /// The embedded Evrard scene.
    pub fn evrard() -> Self {
        Self::from_json(EVRARD_SCENE_JSON, "<embedded evrard.json>").expect("the embedded scene is valid")
    }

    /// Parses and validates a scene.
    pub fn from_json(text: &str, source_name: &str) -> Result<Self> {
        let scene: Scene = serde_json::from_str(text)
            .map_err(|e| Error::SceneParse { source_name: source_name.into(), message: e.to_string() })?;
        scene.validate()?;
        Ok(scene)
    }

    /// Reads, parses and validates a scene file.
    pub fn from_file(path: &std::path::Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::from_json(&text, &path.display().to_string())
    }

    fn validate_initial_conditions(&self) -> Result<()> {
        use InitialConditionsSpec as Ic;
        let gas_needed = |what: &str| {
            if self.hydro.is_none() {
                Err(Error::field("hydro", format!("{what} initial conditions are gas: the scene needs a hydro block")))
            } else {
                Ok(())
            }
        };
        let count = |n: usize| {
            if n == 0 {
                Err(Error::field("initial_conditions.particles", "must be at least 1"))
            } else {
                Ok(())
            }
        };
        // A spacing of 10⁻³ fills a unit volume with 10⁹ particles in 3D; in d dimensions the
        // same count comes at 10^{−9/d}.
        let dimensions = self.hydro.as_ref().map_or(3, |h| h.dimensions.clamp(1, 3));
        let finest = 10f64.powf(-9.0 / dimensions as f64);
        let spacing = |d: f64, limit: f64| {
            positive("initial_conditions.spacing", d)?;
            if d > limit {
                Err(Error::field(
                    "initial_conditions.spacing",
                    format!("{d} leaves fewer than a few particles across the problem (≤ {limit})"),
                ))
            } else if d < finest {
                Err(Error::field("initial_conditions.spacing", format!("{d} would make more than 10⁹ particles")))
            } else {
                Ok(())
            }
        };
        match &self.initial_conditions {
            Ic::EvrardLattice { particles } | Ic::EvrardRandom { particles, .. } => {
                gas_needed("Evrard")?;
                count(*particles)
            }
            Ic::Plummer { particles, mass, scale_radius, .. } => {
                positive("initial_conditions.mass", *mass)?;
                positive("initial_conditions.scale_radius", *scale_radius)?;
                if self.hydro.is_some() {
                    return Err(Error::field("hydro", "a Plummer sphere is collisionless: remove the hydro block"));
                }
                count(*particles)
            }
            Ic::UniformSphere { particles, mass, radius, internal_energy, .. } => {
                gas_needed("uniform-sphere")?;
                positive("initial_conditions.mass", *mass)?;
                positive("initial_conditions.radius", *radius)?;
                non_negative("initial_conditions.internal_energy", *internal_energy)?;
                count(*particles)
            }
            Ic::SodTube { spacing: d, width, .. } => {
                gas_needed("Sod")?;
                spacing(*d, 0.1)?;
                positive("initial_conditions.width", *width)
            }
            Ic::SedovBlast { spacing: d, energy, background_pressure, injection_neighbours, .. } => {
                gas_needed("Sedov")?;
                spacing(*d, 0.1)?;
                positive("initial_conditions.energy", *energy)?;
                non_negative("initial_conditions.background_pressure", *background_pressure)?;
                if *injection_neighbours == 0 {
                    return Err(Error::field("initial_conditions.injection_neighbours", "must be at least 1"));
                }
                Ok(())
            }
            Ic::NohImplosion { spacing: d, radius, internal_energy, .. } => {
                gas_needed("Noh")?;
                positive("initial_conditions.radius", *radius)?;
                spacing(*d, 0.1 * radius)?;
                non_negative("initial_conditions.internal_energy", *internal_energy)
            }
            Ic::GreshoVortex { spacing: d, depth, .. } | Ic::KelvinHelmholtz { spacing: d, depth, .. } => {
                gas_needed("vortex / shear-layer")?;
                spacing(*d, 0.05)?;
                positive("initial_conditions.depth", *depth)
            }
            Ic::PolytropeN1 { particles, mass, radius, .. } => {
                gas_needed("polytrope")?;
                positive("initial_conditions.mass", *mass)?;
                positive("initial_conditions.radius", *radius)?;
                count(*particles)
            }
            Ic::BossBodenheimer { particles, omega, amplitude, sound_speed, .. } => {
                gas_needed("Boss–Bodenheimer")?;
                non_negative("initial_conditions.omega", *omega)?;
                if !(amplitude.is_finite() && (0.0..1.0).contains(amplitude)) {
                    return Err(Error::field(
                        "initial_conditions.amplitude",
                        format!("must be in [0, 1), got {amplitude}"),
                    ));
                }
                positive("initial_conditions.sound_speed", *sound_speed)?;
                count(*particles)
            }
            Ic::GadgetFile { path } => {
                if path.as_os_str().is_empty() {
                    return Err(Error::field("initial_conditions.path", "must name a file"));
                }
                Ok(())
            }
        }
    }

    /// Range and consistency checks; the error names the field.
    pub fn validate(&self) -> Result<()> {
        if self.name.trim().is_empty() || self.name.contains(['/', '\\']) {
            return Err(Error::field("name", "must be a non-empty name without path separators"));
        }
        positive("end_time", self.end_time)?;
        self.validate_initial_conditions()?;
        if let Some(g) = &self.gravity {
            one_of("gravity.solver", &g.solver, &["barnes-hut", "direct"])?;
            one_of("gravity.opening.criterion", &g.opening.criterion, &["geometric", "relative"])?;
            one_of("gravity.multipole", &g.multipole, &["monopole", "quadrupole"])?;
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
                return Err(Error::field("hydro.kernel", format!("`{}` is not one of {names:?}", h.kernel)));
            }
            if let Some(n) = h.neighbours {
                if !(n.is_finite() && n >= 8.0) {
                    return Err(Error::field("hydro.neighbours", format!("must be at least 8, got {n}")));
                }
            }
            match h.eos {
                EosSpec::IdealGas { gamma } => {
                    if !(gamma.is_finite() && gamma > 1.0) {
                        return Err(Error::field("hydro.eos.gamma", format!("must be > 1, got {gamma}")));
                    }
                }
                EosSpec::Isothermal { sound_speed } => positive("hydro.eos.sound_speed", sound_speed)?,
                EosSpec::Barotropic { sound_speed, critical_density } => {
                    positive("hydro.eos.sound_speed", sound_speed)?;
                    positive("hydro.eos.critical_density", critical_density)?;
                }
            }
            non_negative("hydro.viscosity.alpha", h.viscosity.alpha)?;
            non_negative("hydro.viscosity.beta", h.viscosity.beta)?;
            non_negative("hydro.viscosity.conduction", h.viscosity.conduction)?;
            non_negative("hydro.viscosity.alpha_min", h.viscosity.alpha_min)?;
            positive("hydro.viscosity.decay", h.viscosity.decay)?;
            if !matches!(h.viscosity.switch.as_str(), "constant" | "cullen_dehnen") {
                return Err(Error::field(
                    "hydro.viscosity.switch",
                    format!("unknown switch '{}': expected constant | cullen_dehnen", h.viscosity.switch),
                ));
            }
            if let Some(m) = h.max_smoothing_length {
                positive("hydro.max_smoothing_length", m)?;
            }
            if !(1..=3).contains(&h.dimensions) {
                return Err(Error::field("hydro.dimensions", format!("must be 1, 2 or 3, got {}", h.dimensions)));
            }
            if !(h.h_tolerance > 0.0 && h.h_tolerance < 0.1) {
                return Err(Error::field("hydro.h_tolerance", format!("must be in (0, 0.1), got {}", h.h_tolerance)));
            }
        }
        if self.gravity.is_none() && self.hydro.is_none() && self.external_potential.is_none() {
            return Err(Error::field(
                "gravity",
                "a scene needs at least one of `gravity`, `hydro` and `external_potential`",
            ));
        }
        if let Some(p) = &self.external_potential {
            p.validate().map_err(|(field, message)| Error::field(field, message))?;
        }
        let i = &self.integrator;
        positive("integrator.courant", i.courant)?;
        positive("integrator.gravity_eta", i.gravity_eta)?;
        positive("integrator.acceleration_factor", i.acceleration_factor)?;
        positive("integrator.max_step", i.max_step)?;
        positive("integrator.min_step", i.min_step)?;
        if i.min_step > i.max_step {
            return Err(Error::field("integrator.min_step", "must not exceed integrator.max_step"));
        }
        let o = &self.output;
        non_negative("output.diagnostics_interval", o.diagnostics_interval)?;
        one_of("output.snapshot_precision", &o.snapshot_precision, &["float32", "float64"])?;
        for (k, &t) in o.snapshot_times.iter().enumerate() {
            if !(t.is_finite() && t >= 0.0 && t <= self.end_time) {
                return Err(Error::field(
                    format!("output.snapshot_times[{k}]"),
                    format!("{t} is outside [0, end_time = {}]", self.end_time),
                ));
            }
        }
        if let Some(c) = &o.column_density {
            positive("output.column_density.extent", c.extent)?;
            if !(16..=4096).contains(&c.pixels) {
                return Err(Error::field(
                    "output.column_density.pixels",
                    format!("must be in 16..=4096, got {}", c.pixels),
                ));
            }
            for (k, &t) in c.times.iter().enumerate() {
                if !(t.is_finite() && t >= 0.0 && t <= self.end_time) {
                    return Err(Error::field(
                        format!("output.column_density.times[{k}]"),
                        format!("{t} is outside [0, end_time]"),
                    ));
                }
            }
            if self.hydro.is_none() {
                return Err(Error::field("output.column_density", "column densities need a hydro block"));
            }
        }
        if let Some(t) = o.profile_time {
            if !(t.is_finite() && t >= 0.0 && t <= self.end_time) {
                return Err(Error::field("output.profile_time", format!("{t} is outside [0, end_time]")));
            }
            if self.hydro.is_none() {
                return Err(Error::field("output.profile_time", "radial gas profiles need a hydro block"));
            }
        }
        Ok(())
    }
}

/// Every scene field with its unit and default, printed by `treesph scene --explain`.
pub const EXPLAIN: &str = r#"treesph scene fields (JSON). Code units: G = 1 unless gravity.gravitational_constant says
otherwise; lengths, masses and times in the scene's own units. h is the kernel SUPPORT radius.
Unknown fields are errors.

field                                   unit / type        default        meaning
name                                    string             (required)     run directory name
description                             string             ""             free text
end_time                                time               (required)     simulated end time
initial_conditions.type                 string             (required)     evrard_lattice | evrard_random | plummer |
                                                                          uniform_sphere | sod_tube | sedov_blast |
                                                                          noh_implosion | gresho_vortex |
                                                                          kelvin_helmholtz | polytrope_n1 |
                                                                          boss_bodenheimer | gadget_file
  .particles                            count              (required)     evrard_*, plummer, uniform_sphere,
                                                                          polytrope_n1, boss_bodenheimer
  .seed                                 integer            1              evrard_random, plummer
  .virial_scaling                       bool               true           plummer: rescale to exact 2K = |W|, W = -3 pi M^2/(32 a)
  .mass                                 mass               1              plummer, uniform_sphere, polytrope_n1
  .scale_radius                         length             1              plummer
  .radius                               length             1              uniform_sphere, noh_implosion, polytrope_n1
  .internal_energy                      energy/mass        0 (1e-6 Noh)   uniform_sphere, noh_implosion
  .spacing                              length             (required)     sod_tube (dense side), sedov_blast,
                                                                          noh_implosion, gresho_vortex, kelvin_helmholtz
  .width                                length             0.16           sod_tube cross-section (> 2 kernel supports)
  .depth                                length             0.16           gresho_vortex, kelvin_helmholtz slab depth (> 2 supports)
  .energy                               energy             1              sedov_blast
  .background_pressure                  pressure           1e-6           sedov_blast
  .injection_neighbours                 count              32             sedov_blast
  .omega                                1/time             0.6987         boss_bodenheimer (7.2e-13 /s)
  .amplitude                            -                  0.1            boss_bodenheimer m = 2 perturbation
  .sound_speed                          velocity           0.3222         boss_bodenheimer (1.66e4 cm/s)
  .lattice                              string             cubic          cubic | close_packed | glass
  .path                                 file               (required)     gadget_file (format 1)
gravity                                 block              absent         self-gravity off when absent
  .solver                               string             barnes-hut     barnes-hut | direct
  .opening.criterion                    string             geometric      geometric (l/r < theta) | relative
                                                                          (G M l^2/r^4 <= alpha |a_old|)
  .opening.theta                        -                  0.5            opening angle (also relative's first step)
  .opening.alpha                        -                  0.005          relative criterion tolerance
  .multipole                            string             quadrupole     monopole | quadrupole
  .softening                            length             (required)     Plummer-equivalent eps (spline support 2.8 eps)
  .gravitational_constant               -                  1              G
  .leaf_size                            count              4              tree leaf size
hydro                                   block              absent         no gas fields allocated when absent
  .scheme                               string             grad-h         grad-h | classic
  .kernel                               string             cubic_spline   cubic_spline | quintic_spline | wendland_c2 |
                                                                          wendland_c4 | wendland_c6
  .neighbours                           count              kernel's       N_ngb = (4 pi/3) h^3 rho / m (cubic 64,
                                                                          quintic 128, C2 100, C4 200, C6 300)
  .eos.type                             string             (required)     ideal_gas | isothermal | barotropic
  .eos.gamma                            -                  (required)     ideal_gas adiabatic index
  .eos.sound_speed                      velocity           (required)     isothermal, barotropic
  .eos.critical_density                 density            (required)     barotropic (P = c^2 rho [1 + (rho/rho_c)^(4/3)]^(1/2))
  .viscosity.alpha                      -                  1              Monaghan (1997) viscosity strength (0 = off)
  .viscosity.beta                       -                  3              v_sig = c_i + c_j - beta w_ij
  .viscosity.balsara                    bool               true           Balsara (1995) shear switch
  .viscosity.conduction                 -                  0              Price (2008) artificial conduction (0 = off)
  .viscosity.switch                     string             constant       constant | cullen_dehnen (per-particle alpha <= alpha,
                                                                          raised where d(div v)/dt < 0: Cullen & Dehnen 2010)
  .viscosity.alpha_min                  -                  0              cullen_dehnen: floor of alpha
  .viscosity.decay                      -                  0.25           cullen_dehnen: decay time in h / v_sig
  .max_smoothing_length                 length             none           cap on h (isolated particles take the cap)
  .h_tolerance                          -                  1e-6           relative tolerance of the h iteration
  .dimensions                           count              3              1 | 2 | 3: planar test problems (sod_tube has a
                                                                          1D form, sedov_blast a 2D one on GANDALF's hexagonal
                                                                          lattice, spacing = column spacing); N_ngb = V_d h^d
                                                                          rho/m (V = 2, pi, 4pi/3)
external_potential                      block              absent         fixed potential, added to self-gravity if any
  .type                                 string             (required)     point_mass | plummer | isothermal | uniform_field
  .mass                                 G*mass             (required)     point_mass, plummer
  .centre                               length[3]          [0,0,0]        point_mass, plummer, isothermal
  .softening                            length             0              point_mass (Plummer softening)
  .scale_radius                         length             (required)     plummer
  .circular_velocity                    velocity           (required)     isothermal (phi = v_c^2/2 ln(r^2 + r_c^2))
  .core_radius                          length             (required)     isothermal
  .acceleration                         accel.[3]          (required)     uniform_field
integrator.courant                      -                  0.15           dt = 2 C h / v_sig (GADGET-2 CourantFac)
integrator.gravity_eta                  -                  0.025          dt = sqrt(2 eta eps / |a|)
integrator.acceleration_factor          -                  0.25           gas: dt = C_a sqrt(h / (2 |a|)) (Phantom C_force)
integrator.max_step                     time               0.01           largest step
integrator.min_step                     time               1e-10          a smaller step stops the run with an error
output.diagnostics_interval             time               0              energy.csv row spacing (0 = every step)
output.snapshot_times                   time[]             []             GADGET format-1 snapshots
output.snapshot_precision               string             float32        float32 | float64
output.profile_time                     time               none           radial profiles (PNG + CSV)
output.plots                            bool               true           energy plots at the end
output.column_density.times             time[]             (required)     column-density PNGs (projection along z)
output.column_density.extent            length             (required)     half-width of the imaged square
output.column_density.pixels            count              512            image size
"#;
