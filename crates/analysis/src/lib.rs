//! # treesph-analysis
//!
//! Owns what is measured on particles: energies and conserved quantities ([`diagnostics`]),
//! radial profiles and the Evrard PPM reference ([`profiles`]), column-density projections
//! ([`projection`]), error statistics ([`errors`]), the analytic truths the test problems are
//! checked against ([`analytic`]: the exact Riemann solver, the Sedov–Taylor solution, the
//! stationary equilibria) and the problems' error norms ([`measures`]).
//!
//! It reads the particle store (treesph-core) and kernel shapes (treesph-kernels); it must not
//! know about scenes, solvers or the run loop, so every measure here can be applied to any
//! snapshot.
#![warn(missing_docs)]

pub mod analytic;
pub mod diagnostics;
pub mod errors;
pub mod measures;
pub mod profiles;
pub mod projection;
