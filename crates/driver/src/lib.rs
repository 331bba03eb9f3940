//! # treesph-driver
//!
//! The driver: [`scene::Scene`] (what to simulate), building a [`Simulation`] from it (initial
//! conditions, particles, the solvers the scene turns on), and the run loop with its outputs.
//! It composes the physics crates (treesph-gravity, treesph-hydro, treesph-integrators)
//! through the traits in treesph-core and is the only crate that knows all of them; the run
//! loop itself holds nothing module-specific (source terms enter through
//! [`treesph_core::SourceTerms`]).
//!
//! Data flows one way: [`scene::Scene`] → initial conditions (the scene's `initial_conditions`
//! type, from its problem folder in treesph-problems) →
//! [`treesph_core::Particles`] → each step: trees and neighbours → density → forces (as the
//! scene asks) → integrator → diagnostics and outputs (treesph-analysis, treesph-io,
//! treesph-plots).
#![warn(missing_docs)]

pub mod checkpoint;
pub mod error;
mod explain;
pub mod limits;
pub mod physics;
pub mod scene;
pub mod simulation;

pub use error::{Error, Result};
pub use scene::Scene;
pub use simulation::{RunSummary, Simulation};
