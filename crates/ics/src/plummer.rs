//! Plummer (1911) sphere in virial equilibrium, sampled as Aarseth, Hénon & Wielen (1974).

use super::{random_direction, InitialConditions};
use glam::DVec3;
use rand::{rngs::StdRng, Rng, SeedableRng};
use treesph_core::Domain;

/// `n` equal-mass collisionless particles of total mass `mass` and scale radius `scale` (G = 1):
/// ρ(r) = (3M / 4πa³)(1 + r²/a²)^{−5/2}. Radii are drawn from the inverse cumulative mass
/// `r = a (U^{−2/3} − 1)^{−1/2}` with `U` truncated at 0.999 (Aarseth et al. 1974, to avoid
/// distant outliers); speeds `q v_esc` with `q` from `g(q) ∝ q²(1 − q²)^{7/2}` by rejection.
/// The centre of mass is moved to rest at the origin. Potential energy: W = −3π/32 · GM²/a.
pub fn plummer_sphere(n: usize, mass: f64, scale: f64, seed: u64) -> InitialConditions {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut positions = Vec::with_capacity(n);
    let mut velocities = Vec::with_capacity(n);
    for _ in 0..n {
        let u: f64 = rng.gen_range(1e-10..0.999);
        let r = scale / (u.powf(-2.0 / 3.0) - 1.0).sqrt();
        positions.push(r * random_direction(&mut rng));
        let q = loop {
            let x: f64 = rng.gen();
            let y: f64 = rng.gen_range(0.0..0.1);
            if y < x * x * (1.0 - x * x).powf(3.5) {
                break x;
            }
        };
        let v_escape = (2.0 * mass).sqrt() * (r * r + scale * scale).powf(-0.25);
        velocities.push(q * v_escape * random_direction(&mut rng));
    }
    if n > 0 {
        let com = positions.iter().copied().sum::<DVec3>() / n as f64;
        let vcom = velocities.iter().copied().sum::<DVec3>() / n as f64;
        positions.iter_mut().for_each(|p| *p -= com);
        velocities.iter_mut().for_each(|v| *v -= vcom);
    }
    InitialConditions {
        positions,
        velocities,
        masses: vec![mass / n.max(1) as f64; n],
        internal_energy: None,
        domain: Domain::open(),
        ..Default::default()
    }
}

/// Rescales a sampled sphere to exact virial equilibrium in its own potential (the standard
/// N-body scaling, Heggie & Mathieu 1986): positions are scaled so that the sample's potential
/// energy `potential` becomes `target_potential` (−3π/32 · GM²/a for a Plummer sphere), then
/// velocities so that 2K = |W|. A random sample of N points has a virial ratio 2K/|W| off by
/// O(N^{−1/2}) (1.7 % for N = 4,096 with seed 1); such a sample is not in equilibrium and
/// relaxes, which would be mistaken for a code error. G = 1.
pub fn scale_to_virial_equilibrium(ic: &mut InitialConditions, potential: f64, target_potential: f64) {
    let kinetic: f64 = ic.velocities.iter().zip(&ic.masses).map(|(v, m)| 0.5 * m * v.length_squared()).sum();
    if ic.positions.len() < 2 || target_potential >= 0.0 || potential >= 0.0 || kinetic <= 0.0 {
        return;
    }
    // W ∝ 1/length: a length factor λ takes W to W/λ.
    let length = potential / target_potential;
    ic.positions.iter_mut().for_each(|p| *p *= length);
    let speed = (0.5 * target_potential.abs() / kinetic).sqrt();
    ic.velocities.iter_mut().for_each(|v| *v *= speed);
}

/// The unsoftened pairwise potential energy −Σ_{i<j} m_i m_j / r_ij (G = 1) by direct summation:
/// O(N²), parallel; ~0.2 s at N = 16k (callers use a tree beyond 10⁵ particles).
pub fn pairwise_potential_energy(positions: &[DVec3], masses: &[f64]) -> f64 {
    use rayon::prelude::*;
    -(0..positions.len())
        .into_par_iter()
        .map(|i| {
            let mut s = 0.0;
            for j in i + 1..positions.len() {
                let d = positions[i].distance(positions[j]);
                if d > 0.0 {
                    s += masses[j] / d;
                }
            }
            masses[i] * s
        })
        .sum::<f64>()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn energies(ic: &InitialConditions) -> (f64, f64) {
        let (x, m) = (&ic.positions, &ic.masses);
        let mut w = 0.0;
        for i in 0..x.len() {
            for j in i + 1..x.len() {
                w -= m[i] * m[j] / x[i].distance(x[j]);
            }
        }
        let k = ic.velocities.iter().zip(m).map(|(v, m)| 0.5 * m * v.length_squared()).sum();
        (k, w)
    }

    #[test]
    fn a_random_sample_is_off_equilibrium_by_its_noise_and_scaling_fixes_it() {
        // N-body units: a = 3π/16 gives W = −1/2 in the N → ∞ limit.
        let a = 3.0 * std::f64::consts::PI / 16.0;
        let mut ic = plummer_sphere(2000, 1.0, a, 1);
        let (k, w) = energies(&ic);
        // The raw sample: virial ratio within a few N^{-1/2} of 1, but not 1.
        let q = 2.0 * k / w.abs();
        assert!((q - 1.0).abs() < 3.0 / (2000f64).sqrt() && (q - 1.0).abs() > 1e-4, "2K/|W| = {q}");
        let w = pairwise_potential_energy(&ic.positions, &ic.masses);
        assert!((w - energies(&ic).1).abs() < 1e-12 * w.abs());
        scale_to_virial_equilibrium(&mut ic, w, -0.5);
        let (k, w) = energies(&ic);
        assert!((w + 0.5).abs() < 1e-12, "W = {w}");
        assert!((2.0 * k / w.abs() - 1.0).abs() < 1e-12, "2K/|W| = {}", 2.0 * k / w.abs());
    }
}
