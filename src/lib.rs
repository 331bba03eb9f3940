//! # treesph
//!
//! The driver: scenes, initial conditions, the run loop, diagnostics and outputs. It composes
//! the physics crates (treesph-octree for gravity, treesph-hydro for SPH, treesph-integrators
//! for time stepping) through the traits in treesph-core and is the only crate that knows all
//! of them.
#![warn(missing_docs)]

pub mod ics;
pub mod study;

pub use treesph_core as core;
pub use treesph_hydro as hydro;
pub use treesph_integrators as integrators;
pub use treesph_kernels as kernels;
pub use treesph_octree as octree;
