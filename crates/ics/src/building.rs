//! Building blocks of the set-ups (the test problems' own generators live in their folders
//! under `problems/`): a lattice tile, gas particles from field functions, a radial remap onto
//! a mass profile, and the uniform sphere several problems start from. All use equal-mass
//! particles, so density contrasts come from spacing, and all are deterministic in their
//! parameters.

use super::glass::glass_tile;
use super::lattice::{fill_sphere, LatticeKind};
use super::InitialConditions;
use glam::DVec3;
use std::f64::consts::PI;
use treesph_core::Domain;

/// Points of the glass tile used when `LatticeKind::Glass` is asked for (4096 per tile).
const GLASS_TILE_POINTS: usize = 4096;

/// The tile a lattice of `kind` repeats: the relaxed glass tile for a glass, nothing for the
/// regular lattices (which need none).
pub fn lattice_tile(kind: LatticeKind) -> Vec<DVec3> {
    match kind {
        LatticeKind::Cubic | LatticeKind::ClosePacked => Vec::new(),
        LatticeKind::Glass => glass_tile(GLASS_TILE_POINTS, 1),
    }
}

/// Gas particles of mass `mass` at `positions`, with velocity and specific internal energy
/// given as functions of position.
pub fn gas(
    positions: Vec<DVec3>,
    mass: f64,
    velocity: impl Fn(DVec3) -> DVec3,
    internal_energy: impl Fn(DVec3) -> f64,
    domain: Domain,
) -> InitialConditions {
    let n = positions.len();
    InitialConditions {
        velocities: positions.iter().map(|p| velocity(*p)).collect(),
        internal_energy: Some(positions.iter().map(|p| internal_energy(*p)).collect()),
        masses: vec![mass; n],
        positions,
        domain,
        ..Default::default()
    }
}

/// Uniform sphere of mass `mass` and radius `radius` at rest with specific internal energy
/// `internal_energy` (≈ 0 for the cold collapse), open space.
pub fn uniform_sphere(
    particles: usize,
    mass: f64,
    radius: f64,
    internal_energy: f64,
    kind: LatticeKind,
) -> InitialConditions {
    let t = lattice_tile(kind);
    // Spacing so that the sphere holds about `particles` points.
    let spacing = radius * (4.0 * PI / 3.0 / particles as f64).cbrt();
    let positions = fill_sphere(radius, spacing, kind, &t);
    let m = mass / positions.len() as f64;
    gas(positions, m, |_| DVec3::ZERO, |_| internal_energy, Domain::open())
}

/// Radially remaps a uniform sphere of radius `radius` so that the enclosed-mass fraction at r
/// is `fraction(r)` (monotonic, 0 at 0 and 1 at `radius`), by bisection.
pub fn remap_radially(points: Vec<DVec3>, radius: f64, fraction: impl Fn(f64) -> f64) -> Vec<DVec3> {
    points
        .into_iter()
        .map(|p| {
            let r0 = p.length();
            if r0 == 0.0 {
                return p;
            }
            let target = (r0 / radius).powi(3);
            let (mut lo, mut hi) = (0.0, radius);
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if fraction(mid) < target {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            p * (0.5 * (lo + hi) / r0)
        })
        .collect()
}
