//! # treesph-gravity
//!
//! Owns gravity: Barnes–Hut multipole walks over the [`treesph_octree::Octree`] (monopole or
//! quadrupole nodes; the geometric and GADGET's relative opening criteria), direct summation
//! as the exact reference, GADGET-2 spline softening, sink particles' gravity by direct
//! summation ([`SinkGravity`]), and fixed external potentials. Every
//! solver implements [`treesph_core::GravitySolver`]: it adds accelerations and potentials at
//! a set of target particles with all particles as sources, and limits their timesteps by
//! GADGET's `√(2 η ε / |a|)`. Tree walks are shared by groups of nearby targets and their
//! interaction lists summed by vectorised loops with runtime instruction-set dispatch
//! ([`interactions`]), in f64 or, with [`Precision::Mixed`], each interaction in f32; with
//! `local_expansion` the nodes far from a group enter one Taylor expansion about its centre
//! instead ([`local`]).
//!
//! Across ranks, [`add_gravity_distributed`] walks a tree from
//! `Octree::build_distributed`, exporting the groups whose walks reach other ranks' subtrees
//! to their owners, so that forces do not depend on the rank count.
//!
//! It must not know about hydrodynamics, integrators or scenes; a user's own gravity solver
//! depends on treesph-core alone and replaces this crate without touching any other.
//!
//! ## Conventions
//! * Softening `ε` is the Plummer-equivalent length; the GADGET-2 spline kernel is exactly
//!   Newtonian beyond `2.8 ε`.
//! * Quadrupole `Q_kl = Σ m (3 x_k x_l − r² δ_kl)` about the node's centre of mass (Hernquist
//!   1987), computed by the tree build.
#![warn(missing_docs)]

mod barnes_hut;
mod direct;
mod distributed;
mod external;
pub mod interactions;
pub mod local;
mod point_masses;
mod softening;

pub use barnes_hut::{
    walk_statistics, BarnesHut, GravityParams, MultipoleOrder, Opening, Precision, SolverKind, TreeGravity,
    WalkStatistics,
};
pub use direct::DirectSummation;
pub use distributed::add_gravity_distributed;
pub use external::{ExternalField, ExternalPotential};
pub use point_masses::SinkGravity;
pub use softening::{
    adaptive_interaction, limit_gravity_timesteps, limit_self_gravity_timesteps, softened_interaction,
    SPLINE_SOFTENING_FACTOR,
};
