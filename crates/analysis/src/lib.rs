//! # treesph-analysis
//!
//! Owns what is measured on particles: energies and conserved quantities ([`diagnostics`]),
//! radial profiles and their deviation from a reference ([`profiles`]), column-density
//! projections ([`projection`]), error statistics ([`errors`]) and the measures the test
//! problems share ([`measures`]: Lagrangian radii, shell densities, trends). The problems'
//! truths and their own measures live in their folders (`problems/`, crate
//! treesph-problems).
//!
//! It reads the particle store (treesph-core) and kernel shapes (treesph-kernels); it must not
//! know about scenes, solvers or the run loop, so every measure here can be applied to any
//! snapshot.
#![warn(missing_docs)]

pub mod diagnostics;
pub mod errors;
pub mod measures;
pub mod profiles;
pub mod projection;
