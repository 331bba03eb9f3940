//! A relaxed particle glass in the periodic unit cube.
//!
//! Random positions are relaxed by repulsive isothermal SPH pressure forces with the velocity
//! reset to zero after every step (steepest descent towards uniform density), the standard
//! recipe (White 1994; SWIFT and GADGET ship glasses made this way). The result is deterministic
//! for a given `(n, seed)` and cached per process.

use glam::DVec3;
use rand::{rngs::StdRng, Rng, SeedableRng};
use std::collections::HashMap;
use std::sync::{Mutex, OnceLock};
use treesph_core::{Domain, GasFields, HydroInput, Targets, WorkLog};
use treesph_hydro::{make_scheme, Eos, SphParams, Viscosity};
use treesph_kernels::KernelKind;

type Cache = Mutex<HashMap<(usize, u64), Vec<DVec3>>>;

fn cache() -> &'static Cache {
    static CACHE: OnceLock<Cache> = OnceLock::new();
    CACHE.get_or_init(|| Mutex::new(HashMap::new()))
}

/// Relaxation steps; enough for the density scatter to fall from ~30 % (Poisson) to ~1 %.
const RELAXATION_STEPS: usize = 60;

/// A glass of `n` points in `[0, 1)³` (periodic), deterministic in `(n, seed)`.
pub fn glass_tile(n: usize, seed: u64) -> Vec<DVec3> {
    if let Some(t) = cache().lock().expect("glass cache").get(&(n, seed)) {
        return t.clone();
    }
    let tile = relax(n, seed, RELAXATION_STEPS).0;
    cache().lock().expect("glass cache").insert((n, seed), tile.clone());
    tile
}

/// Relaxes `n` random points for `steps` steps; returns the points and the relative density
/// scatter (standard deviation / mean) at the end.
pub fn relax(n: usize, seed: u64, steps: usize) -> (Vec<DVec3>, f64) {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut positions: Vec<DVec3> = (0..n).map(|_| DVec3::new(rng.gen(), rng.gen(), rng.gen())).collect();
    let domain = Domain::periodic_box(DVec3::ZERO, DVec3::ONE, [true; 3]);
    let masses = vec![1.0 / n as f64; n];
    let velocities = vec![DVec3::ZERO; n];
    let spacing = (1.0 / n as f64).cbrt();
    let mut gas = GasFields::new(vec![0.0; n], vec![2.0 * spacing; n]);
    let mut params = SphParams::for_kernel(KernelKind::WendlandC2);
    params.eos = Eos::Isothermal { sound_speed: 1.0 };
    params.viscosity = Viscosity { alpha: 0.0, conduction: 0.0, ..Default::default() };
    let mut scheme = make_scheme(params);
    let mut work = WorkLog::new();
    let mut scatter = 1.0;
    for _ in 0..=steps {
        let input = HydroInput {
            positions: &positions,
            velocities: &velocities,
            masses: &masses,
            domain: &domain,
            timesteps: &[],
        };
        scheme.compute(input, &mut gas, Targets::All, &mut work).expect("glass relaxation of finite random points");
        let mean = gas.density.iter().sum::<f64>() / n as f64;
        scatter = (gas.density.iter().map(|r| (r / mean - 1.0).powi(2)).sum::<f64>() / n as f64).sqrt();
        // Move each particle a fraction of its spacing along its force, capped so nothing
        // overshoots: Δx = min(½ a Δt², 0.1 h) with Δt the Courant step of c = 1.
        for ((x, a), h) in positions.iter_mut().zip(&gas.acceleration).zip(&gas.smoothing_length) {
            let (a, h) = (*a, *h);
            let dt = 0.3 * h;
            let mut dx = 0.5 * a * dt * dt;
            let cap = 0.1 * h;
            if dx.length() > cap {
                dx *= cap / dx.length();
            }
            *x = domain.wrap(*x + dx);
        }
    }
    (positions, scatter)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relaxation_removes_poisson_noise() {
        // Random points have an SPH density scatter of ~20–30 %; a glass is below a few %.
        let (_, before) = relax(1000, 3, 0);
        let (_, after) = relax(1000, 3, RELAXATION_STEPS);
        assert!(before > 0.1, "random start scatter {before}");
        assert!(after < 0.03, "glass scatter {after}");
        assert_eq!(glass_tile(1000, 1), glass_tile(1000, 1));
    }
}
