//! # treesph-core
//!
//! The small crate every other treesph crate agrees on. It owns:
//!
//! * [`Particles`]: structure-of-arrays particle storage with particle [`Kind`]s (gas,
//!   collisionless, sinks) in blocks. Gas fields live in an optional [`GasFields`], sink fields
//!   in an optional [`SinkFields`] and gravity outputs in an optional [`GravityFields`], so a
//!   scene pays only for the kinds and physics it has.
//! * The swap traits [`GravitySolver`] and [`HydroScheme`]. They are deliberately narrow: a
//!   gravity solver sees positions and masses and writes accelerations and potentials; a hydro
//!   scheme sees kinematics and the gas fields and writes hydro accelerations and `du/dt`.
//!   Both compute for an explicit set of [`Targets`] with every particle as a source, and each
//!   limits the timesteps of the particles it acts on. Neither knows the other exists, and
//!   neither knows about trees: a solver that wants a tree builds one (treesph-octree), one
//!   that does not (direct summation, an external potential) does not pay for it. A user
//!   replaces one side by implementing one trait in their own crate that depends on this crate
//!   alone.
//! * The hook [`SourceTerms`] for cooling, heating, sinks and star formation: methods with
//!   no-op defaults, called at documented points of the step.
//! * [`WorkLog`]: per-module wall time and work counters (tree builds, multipole
//!   computations, neighbour searches, pair interactions). Tests use it to prove that a scene
//!   does only the work it calls for; the driver prints it at the end of every run.
//! * [`Domain`]: open space or a box periodic along chosen axes (minimum-image convention).
//! * [`comm`]: the [`comm::Communicator`] through which the ranks of a distributed run
//!   exchange data (one all-to-all, with gathers and reductions built on it), and an in-process
//!   implementation on threads for tests.
//! * [`cpu`]: the run-time choice between a hot loop's baseline and AVX2 builds, shared by the
//!   solver crates so that one binary uses what the CPU offers and gives the same bits.
//!
//! It must not know about kernels, trees, EOS, scenes or MPI, and depends on glam and serde alone.
#![warn(missing_docs)]

pub mod comm;
pub mod cpu;
mod domain;
mod error;
mod particles;
mod traits;
mod work;

pub use domain::Domain;
pub use error::{non_negative, positive, CoreError, FieldError};
pub use particles::{GasFields, GravityFields, Kind, Particles, SinkFields, StepState, SyncPoint};
pub use traits::{limit_by_softening, ForceModel, GravitySolver, HydroInput, HydroScheme, SourceTerms, Targets};
pub use work::{Counter, Module, WorkLog};

pub use glam::DVec3;
