//! Evrard (1988) adiabatic collapse: a gas sphere of mass M = 1 and radius R = 1 with
//! ρ(r) = M / (2π R² r), at rest, u = 0.05 G M / R, γ = 5/3 (G = 1). Then M(<r) = r², and the
//! exact potential energy is W₀ = −2/3.

use super::{random_direction, InitialConditions};
use glam::DVec3;
use rand::{rngs::StdRng, Rng, SeedableRng};
use treesph_core::Domain;

/// Initial specific internal energy of the Evrard sphere.
pub const EVRARD_INTERNAL_ENERGY: f64 = 0.05;

/// GADGET's stretched lattice: cell-centred grid points `x = (i + ½)(2/G) − 1`, `i = 0..G−1`
/// on each axis, each point scaled by `√r` (so `r → r^{3/2}`, which turns a uniform density
/// into ρ ∝ 1/r), kept if `r < 1`. `G = 14` gives exactly 1472 particles (GADGET's
/// gas-sphere example). Masses are equal, summing to 1.
pub fn evrard_lattice(grid: usize) -> InitialConditions {
    let mut positions = Vec::new();
    let spacing = 2.0 / grid as f64;
    for i in 0..grid {
        for j in 0..grid {
            for k in 0..grid {
                let x = DVec3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * spacing - DVec3::ONE;
                let r = x.length();
                if r < 1.0 {
                    positions.push(x * r.sqrt());
                }
            }
        }
    }
    gas_sphere(positions)
}

/// The lattice size whose [`evrard_lattice`] holds about `n` particles:
/// `(4π/3)(G/2)³ ≈ n`.
pub fn evrard_lattice_grid_for(n: usize) -> usize {
    ((6.0 * n as f64 / std::f64::consts::PI).cbrt()).round().max(1.0) as usize
}

/// `n` particles sampling ρ ∝ 1/r at random: `M(<r) = r²` so `r = √U`, isotropic directions.
pub fn evrard_random(n: usize, seed: u64) -> InitialConditions {
    let mut rng = StdRng::seed_from_u64(seed);
    let positions = (0..n)
        .map(|_| {
            let r = rng.gen::<f64>().sqrt();
            r * random_direction(&mut rng)
        })
        .collect();
    gas_sphere(positions)
}

fn gas_sphere(positions: Vec<DVec3>) -> InitialConditions {
    let n = positions.len();
    InitialConditions {
        velocities: vec![DVec3::ZERO; n],
        masses: vec![1.0 / n.max(1) as f64; n],
        internal_energy: Some(vec![EVRARD_INTERNAL_ENERGY; n]),
        positions,
        domain: Domain::open(),
        ..Default::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gadget_lattice_has_1472_particles_for_grid_14() {
        let ic = evrard_lattice(14);
        assert_eq!(ic.len(), 1472);
        assert!((ic.masses.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(ic.positions.iter().all(|p| p.length() < 1.0));
        assert_eq!(evrard_lattice_grid_for(1472), 14);
    }

    #[test]
    fn random_sampling_follows_m_of_r_equals_r_squared() {
        // Kolmogorov–Smirnov distance of the radial CDF against r²; for n = 20000 the 99.9 %
        // critical value is 1.95/√n ≈ 0.014.
        let ic = evrard_random(20_000, 7);
        let mut r: Vec<f64> = ic.positions.iter().map(|p| p.length()).collect();
        r.sort_by(f64::total_cmp);
        let n = r.len() as f64;
        let ks = r.iter().enumerate().map(|(i, &ri)| ((i as f64 + 0.5) / n - ri * ri).abs()).fold(0.0, f64::max);
        assert!(ks < 0.014, "KS distance {ks}");
        assert_eq!(evrard_random(100, 3), evrard_random(100, 3), "same seed, same particles");
    }
}
