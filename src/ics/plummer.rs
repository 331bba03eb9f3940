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
    }
}
