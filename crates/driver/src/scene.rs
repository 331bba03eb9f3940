//! Scene files: what to simulate, which physics are on, and what to write.
//!
//! A scene is JSON. Physics blocks are optional: a scene without `hydro` allocates no gas
//! fields and builds no neighbour trees; a scene without `gravity` builds no multipoles.
//! Unknown fields are errors (serde names them, with the line); values out of range are
//! errors naming the dotted field path. The default scene is the Evrard collapse, embedded
//! in the binary from `problems/evrard/scene.json`. The `initial_conditions` block is
//! treesph-problems' [`InitialConditionsSpec`]: one type per problem folder.

use crate::error::{Error, Result};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use treesph_core::FieldError;
use treesph_gravity::{ExternalPotential, GravityParams};
use treesph_hydro::SphParams;
use treesph_integrators::TimestepCriteria;
use treesph_io::hdf5::UnitSystem;
use treesph_io::{Precision, SnapshotFormat};
pub use treesph_problems::InitialConditionsSpec;

/// The embedded default scene (Evrard collapse, N ≈ 10⁴, to t = 3).
pub const EVRARD_SCENE_JSON: &str = treesph_problems::evrard::SCENE;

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
    /// Sink particles: creation from collapsing gas and accretion, and the sinks' own steps (needs gravity);
    /// absent = none form (sinks in the initial conditions then only feel and exert gravity).
    #[serde(default)]
    pub sinks: Option<treesph_sinks::SinkParams>,
    /// The integrator's step bounds (the physical criteria belong to the hydro and gravity
    /// blocks).
    #[serde(default)]
    pub integrator: TimestepCriteria,
    /// Simulated end time (code units).
    pub end_time: f64,
    /// Outputs.
    #[serde(default)]
    pub output: OutputSpec,
    /// How a run across ranks decomposes the particles (used only under an MPI launcher).
    #[serde(default)]
    pub distributed: DistributedSpec,
}

/// The domain decomposition of a run across ranks (the scene's `distributed` block).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DistributedSpec {
    /// Rebalance the ranks when the largest rank's work in the last evaluation exceeds the
    /// mean by more than this fraction; until then each keeps its range of the Morton curve.
    #[serde(default = "default_repartition_threshold")]
    pub repartition_threshold: f64,
    /// Top-tree leaves aimed at per rank (GADGET-4's `TopNodeFactor`): more balance the work
    /// more finely and cost more placeholders and exports.
    #[serde(default = "default_top_leaves_per_rank")]
    pub top_leaves_per_rank: usize,
}

fn default_repartition_threshold() -> f64 {
    // GADGET-4 and SWIFT rebalance at about this imbalance.
    0.1
}
fn default_top_leaves_per_rank() -> usize {
    16
}

impl Default for DistributedSpec {
    fn default() -> Self {
        Self {
            repartition_threshold: default_repartition_threshold(),
            top_leaves_per_rank: default_top_leaves_per_rank(),
        }
    }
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
    /// A free-fall time (code units), to give each image's time as t / t_ff too.
    #[serde(default)]
    pub free_fall_time: Option<f64>,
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

    /// What the initial-condition types may know of this scene; `potential_energy` is what
    /// set-ups scaled to virial equilibrium call.
    pub fn initial_conditions_context<'a>(
        &self,
        potential_energy: &'a dyn Fn(&treesph_ics::InitialConditions) -> Result<f64, treesph_problems::Error>,
    ) -> treesph_problems::Context<'a> {
        treesph_problems::Context {
            hydro: self.hydro.is_some(),
            dimensions: self.hydro.as_ref().map_or(3, |h| h.dimensions.clamp(1, 3) as usize),
            gamma: crate::simulation::scene_gamma(self),
            potential_energy,
        }
    }

    fn validate_initial_conditions(&self) -> Result<()> {
        let unused = |_: &treesph_ics::InitialConditions| Ok(0.0);
        let context = self.initial_conditions_context(&unused);
        self.initial_conditions.as_type().validate(&context).map_err(|e| Error::field(e.field, e.message))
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
        treesph_core::non_negative("distributed.repartition_threshold", self.distributed.repartition_threshold)
            .map_err(|e| Error::field(e.field, e.message))?;
        if self.distributed.top_leaves_per_rank == 0 {
            return Err(Error::field("distributed.top_leaves_per_rank", "must be at least 1"));
        }
        if let Some(h) = &self.hydro {
            block("hydro", h.validate())?;
        }
        if self.gravity.is_some_and(|g| g.adaptive_softening) {
            let grad_h = self.hydro.is_some_and(|h| h.scheme == treesph_hydro::SchemeKind::GradH && h.dimensions == 3);
            if !grad_h {
                return Err(Error::field(
                    "gravity.adaptive_softening",
                    "softens gas by its smoothing length, and its energy-conserving correction needs the \
                     grad-h SPH scheme in three dimensions: add a hydro block with scheme \"grad-h\"",
                ));
            }
        }
        if let Some(sinks) = &self.sinks {
            block("sinks", sinks.validate())?;
            if self.gravity.is_none() {
                return Err(Error::field(
                    "sinks",
                    "sink particles need self-gravity (their creation tests and accretion measure binding energies): \
                     add a gravity block",
                ));
            }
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
            if let Some(t) = c.free_fall_time {
                positive("output.column_density.free_fall_time", t)?;
            }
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
