//! Scene files: what to simulate, which physics are on, and what to write.
//!
//! A scene is JSON. Physics blocks are optional: a scene without `hydro` allocates no gas
//! fields and builds no neighbour trees; a scene without `gravity` builds no multipoles.
//! Unknown fields are errors (serde names them, with the line); values out of range are
//! errors naming the dotted field path. The default scene is the Evrard collapse, embedded
//! in the binary from `scenes/evrard.json`.

use crate::error::{Error, Result};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use treesph_core::FieldError;
use treesph_gravity::{ExternalPotential, GravityParams};
use treesph_hydro::SphParams;
use treesph_ics::LatticeKind;
use treesph_integrators::TimestepCriteria;
use treesph_io::hdf5::UnitSystem;
use treesph_io::{Precision, SnapshotFormat};

/// The embedded default scene (Evrard collapse, N ≈ 10⁴, to t = 3).
pub const EVRARD_SCENE_JSON: &str = include_str!("../../../scenes/evrard.json");

/// A complete scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// Short name, used for the run directory.
    pub name: String,
    /// Free text.
    #[serde(default)]
    pub description: String,
    /// Initial conditions.
    pub initial_conditions: InitialConditionsSpec,
    /// Self-gravity; absent = none (no multipoles are computed).
    #[serde(default)]
    pub gravity: Option<GravityParams>,
    /// Hydrodynamics; absent = collisionless particles (no gas fields, no neighbour trees).
    #[serde(default)]
    pub hydro: Option<SphParams>,
    /// A fixed external potential (alone or on top of self-gravity).
    #[serde(default)]
    pub external_potential: Option<ExternalPotential>,
    /// The integrator's step bounds (the physical criteria belong to the hydro and gravity
    /// blocks).
    #[serde(default)]
    pub integrator: TimestepCriteria,
    /// Simulated end time (code units).
    pub end_time: f64,
    /// Outputs.
    #[serde(default)]
    pub output: OutputSpec,
}

/// Initial-condition generators.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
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
    /// Gas in a live halo: a gas sphere inside a collisionless Plummer halo, sharing one
    /// Plummer profile, the gas hydrostatic in the total potential
    /// (`treesph_ics::gas_in_plummer_halo`).
    GasInPlummerHalo {
        /// Gas particles.
        gas_particles: usize,
        /// Halo (collisionless) particles.
        halo_particles: usize,
        /// Total mass of gas and halo.
        #[serde(default = "one")]
        mass: f64,
        /// Plummer scale radius a of both.
        #[serde(default = "one")]
        scale_radius: f64,
        /// Fraction of the mass in gas (0.1: a halo of nine times the gas mass).
        #[serde(default = "default_gas_fraction")]
        gas_fraction: f64,
        /// Random seed of the halo sample.
        #[serde(default = "default_seed")]
        seed: u64,
        /// The gas's lattice before the radial remap.
        #[serde(default = "glass")]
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

fn glass() -> LatticeKind {
    LatticeKind::Glass
}

fn default_gas_fraction() -> f64 {
    0.1
}

fn default_seed() -> u64 {
    1
}
fn one() -> f64 {
    1.0
}
fn yes() -> bool {
    true
}

/// What to write.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct OutputSpec {
    /// Simulated time between rows of `energy.csv` (0 = every step).
    #[serde(default = "default_diag")]
    pub diagnostics_interval: f64,
    /// Times of snapshots (steps are shortened to hit them exactly).
    #[serde(default)]
    pub snapshot_times: Vec<f64>,
    /// Snapshot format: `hdf5` (GADGET-4 / SWIFT layout, the default) or `gadget` (format 1).
    #[serde(default)]
    pub snapshot_format: SnapshotFormat,
    /// Float width of snapshot fields (HDF5: all but `Coordinates`, which are always f64;
    /// float32 is what GADGET format-1 readers expect).
    #[serde(default)]
    pub snapshot_precision: Precision,
    /// What one code unit of length, mass and time is in CGS, written into HDF5 snapshots
    /// (`/Units` and every dataset's conversion factor). Without it the factors are 1 and the
    /// file says the units were not declared.
    #[serde(default)]
    pub units: Option<UnitSystem>,
    /// Wall-clock minutes between checkpoints (`checkpoint.treesph` in the run directory);
    /// 0 writes one after every step. A run also writes one when it is asked to stop
    /// (SIGINT, SIGTERM).
    #[serde(default = "default_checkpoint_minutes")]
    pub checkpoint_minutes: f64,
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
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

fn default_checkpoint_minutes() -> f64 {
    // GADGET-4's CpuTimeBetRestartFile and SWIFT's restart interval are of this order.
    15.0
}

fn default_pixels() -> usize {
    512
}

impl Default for OutputSpec {
    fn default() -> Self {
        Self {
            diagnostics_interval: default_diag(),
            snapshot_times: Vec::new(),
            snapshot_format: SnapshotFormat::default(),
            snapshot_precision: Precision::Single,
            units: None,
            checkpoint_minutes: default_checkpoint_minutes(),
            profile_time: None,
            plots: true,
            column_density: None,
        }
    }
}

fn default_diag() -> f64 {
    0.0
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

impl Scene {
    /// The embedded Evrard scene.
    pub fn evrard() -> Self {
        Self::from_json(EVRARD_SCENE_JSON, "<embedded evrard.json>").expect("the embedded scene is valid")
    }

    /// Parses and validates a scene.
    pub fn from_json(text: &str, source_name: &str) -> Result<Self> {
        let mut deserializer = serde_json::Deserializer::from_str(text);
        let scene: Scene = serde_path_to_error::deserialize(&mut deserializer).map_err(|e| {
            let path = e.path().to_string();
            let message = if path.is_empty() || path == "." {
                e.inner().to_string()
            } else {
                format!("field `{path}`: {}", e.inner())
            };
            Error::SceneParse { source_name: source_name.into(), message }
        })?;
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
            Ic::GasInPlummerHalo { gas_particles, halo_particles, mass, scale_radius, gas_fraction, .. } => {
                gas_needed("gas-in-halo")?;
                positive("initial_conditions.mass", *mass)?;
                positive("initial_conditions.scale_radius", *scale_radius)?;
                if !(gas_fraction.is_finite() && *gas_fraction > 0.0 && *gas_fraction < 1.0) {
                    return Err(Error::field(
                        "initial_conditions.gas_fraction",
                        format!("must be in (0, 1), got {gas_fraction}"),
                    ));
                }
                if *halo_particles == 0 {
                    return Err(Error::field("initial_conditions.halo_particles", "must be at least 1"));
                }
                count(*gas_particles)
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
        let block = |prefix: &str, r: std::result::Result<(), FieldError>| {
            r.map_err(|e| {
                let e = e.within(prefix);
                Error::field(e.field, e.message)
            })
        };
        if let Some(g) = &self.gravity {
            block("gravity", g.validate())?;
        }
        if let Some(h) = &self.hydro {
            block("hydro", h.validate())?;
        }
        if self.gravity.is_none() && self.hydro.is_none() && self.external_potential.is_none() {
            return Err(Error::field(
                "gravity",
                "a scene needs at least one of `gravity`, `hydro` and `external_potential`",
            ));
        }
        if let Some(p) = &self.external_potential {
            block("external_potential", p.validate())?;
        }
        block("integrator", self.integrator.validate())?;
        let o = &self.output;
        non_negative("output.diagnostics_interval", o.diagnostics_interval)?;
        non_negative("output.checkpoint_minutes", o.checkpoint_minutes)?;
        if let Some(u) = &o.units {
            positive("output.units.length_cgs", u.length_cgs)?;
            positive("output.units.mass_cgs", u.mass_cgs)?;
            positive("output.units.time_cgs", u.time_cgs)?;
        }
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

/// Every scene field with its type, default and meaning, generated from the scene types' JSON
/// Schema (their doc comments and serde defaults), printed by `treesph scene --explain`.
pub fn explain() -> String {
    let schema = serde_json::to_value(schemars::schema_for!(Scene)).expect("schemas serialise");
    crate::explain::render(&schema)
}
