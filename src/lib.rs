//! # treesph
//!
//! SPH coupled with Barnes–Hut tree gravity for astrophysical gas dynamics. This crate is the
//! command line (`treesph run | check | scene | validate | cost`) and one facade over the
//! workspace, so that a user writes `treesph::Scene` and `treesph::Simulation` without knowing
//! which crate owns what (ARCHITECTURE.md has the crate graph):
//!
//! * [`core`]: particles and kinds, the swap and hook traits, work accounting;
//! * [`kernels`], [`octree`], [`gravity`], [`hydro`], [`integrators`], [`sinks`]: the physics;
//! * [`problems`]: one folder per test problem (set-up, truth, measure, ladder, scene);
//! * [`ics`], [`io`] (with [`snapshot`]), [`analysis`], [`plots`]: around the physics;
//! * [`scene`], [`simulation`], [`physics`], [`error`]: the driver;
//! * [`validation`], [`validate`], [`cost`]: the long checks;
//! * [`distributed`] and [`ranks`]: runs across ranks (MPI with the `mpi` feature);
//! * [`memory`]: the allocator setting the command line starts with.
#![warn(missing_docs)]

pub mod cli;
pub mod memory;
pub mod ranks;

pub use treesph_driver::{
    checkpoint, error, limits, physics, scene, simulation, Error, Result, RunSummary, Scene, Simulation,
};

pub use treesph_analysis as analysis;
pub use treesph_analysis::{diagnostics, profiles};
pub use treesph_core as core;
pub use treesph_distributed as distributed;
pub use treesph_gravity as gravity;
pub use treesph_hydro as hydro;
pub use treesph_ics as ics;
pub use treesph_integrators as integrators;
pub use treesph_io as io;
pub use treesph_io::gadget as snapshot;
pub use treesph_kernels as kernels;
pub use treesph_octree as octree;
pub use treesph_plots as plots;
pub use treesph_problems as problems;
pub use treesph_sinks as sinks;
pub use treesph_validation::problems as validation;
pub use treesph_validation::{cost, suite as validate};
