//! # treesph-ics
//!
//! Owns the building blocks of initial conditions: lattices (cubic, close-packed) and relaxed
//! glasses, the Plummer sampler, a uniform sphere, radial remaps onto a mass profile, and the
//! [`InitialConditions`] they fill, in the particle store's kind order. Each is a
//! deterministic function of its parameters and seed (rand's `StdRng` seeded with
//! `seed_from_u64`; the lock file pins the generator). The test problems' own set-ups are in
//! their folders (`problems/<name>/`, crate treesph-problems), built from these.
//!
//! It must not know about scenes, test problems or the run loop; it uses treesph-hydro only to
//! relax glasses.
#![warn(missing_docs)]

mod building;
pub mod glass;
pub mod lattice;
pub mod plummer;

pub use building::{gas, lattice_tile, remap_radially, uniform_sphere};
pub use lattice::LatticeKind;
pub use plummer::plummer_sphere;

use glam::DVec3;
use treesph_core::Domain;

/// Particles as a generator makes them: kinematics, masses and (for gas) internal energies,
/// in the store's kind order: gas first, then collisionless particles, then sinks.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct InitialConditions {
    /// Positions.
    pub positions: Vec<DVec3>,
    /// Velocities.
    pub velocities: Vec<DVec3>,
    /// Masses.
    pub masses: Vec<f64>,
    /// Specific internal energies of the gas particles, which are the first
    /// `internal_energy.len()` particles; `None` when there is no gas.
    pub internal_energy: Option<Vec<f64>>,
    /// Accretion radii of the sink particles, which are the last `sink_accretion_radius.len()`.
    pub sink_accretion_radius: Vec<f64>,
    /// Open space or periodic box.
    pub domain: Domain,
}

impl InitialConditions {
    /// Number of particles.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// True if there are no particles.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Particles per kind (gas, collisionless, sinks).
    pub fn kind_counts(&self) -> [usize; 3] {
        let gas = self.internal_energy.as_ref().map_or(0, Vec::len);
        let sinks = self.sink_accretion_radius.len();
        [gas, self.len().saturating_sub(gas + sinks), sinks]
    }

    /// Appends `other`'s particles as collisionless ones (after any gas, before any sinks of
    /// `self`): for gas in a live halo, a stellar component, and the like.
    pub fn with_collisionless(mut self, other: InitialConditions) -> Self {
        let at = self.len() - self.sink_accretion_radius.len();
        let splice = |v: &mut Vec<DVec3>, w: Vec<DVec3>| {
            v.splice(at..at, w);
        };
        splice(&mut self.positions, other.positions);
        splice(&mut self.velocities, other.velocities);
        self.masses.splice(at..at, other.masses);
        self
    }
}

/// A uniformly random direction on the unit sphere.
pub fn random_direction(rng: &mut impl rand::Rng) -> DVec3 {
    let cos_theta: f64 = rng.gen_range(-1.0..=1.0);
    let phi: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
    let sin_theta = (1.0 - cos_theta * cos_theta).max(0.0).sqrt();
    DVec3::new(sin_theta * phi.cos(), sin_theta * phi.sin(), cos_theta)
}
