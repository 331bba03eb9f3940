//! Measures of particle states that the test problems share (each problem's own measure
//! against its truth is in its folder under `problems/`).

use glam::DVec3;
use treesph_core::Particles;

/// Mean density of the particles with `r_min < r < r_max` (Noh post-shock plateau).
pub fn mean_density_in_shell(p: &Particles, r_min: f64, r_max: f64) -> (f64, usize) {
    let gas = p.gas.as_ref().expect("gas particles");
    let (mut s, mut n) = (0.0, 0);
    for (x, rho) in p.positions.iter().zip(&gas.density) {
        let r = x.length();
        if r > r_min && r < r_max {
            s += rho;
            n += 1;
        }
    }
    (s / n.max(1) as f64, n)
}

/// Lagrangian radii (radii enclosing the given mass fractions) about the centre of mass.
pub fn lagrangian_radii(p: &Particles, fractions: &[f64]) -> Vec<f64> {
    lagrangian_radii_of(&p.positions, &p.masses, fractions)
}

/// [`lagrangian_radii`] of a subset given as positions and masses (one kind's block, say).
pub fn lagrangian_radii_of(positions: &[DVec3], masses: &[f64], fractions: &[f64]) -> Vec<f64> {
    let total: f64 = masses.iter().sum();
    let com: DVec3 = positions.iter().zip(masses).map(|(x, m)| *m * *x).sum::<DVec3>() / total;
    let mut r: Vec<(f64, f64)> = positions.iter().zip(masses).map(|(x, m)| ((*x - com).length(), *m)).collect();
    r.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut out = Vec::with_capacity(fractions.len());
    let mut cumulative = 0.0;
    let mut k = 0;
    for &f in fractions {
        while k < r.len() && cumulative + r[k].1 < f * total {
            cumulative += r[k].1;
            k += 1;
        }
        out.push(r[k.min(r.len() - 1)].0);
    }
    out
}

/// Slope of the least-squares line through `points` (0 for fewer than two distinct x).
pub fn least_squares_slope(points: &[(f64, f64)]) -> f64 {
    let n = points.len() as f64;
    if points.len() < 2 {
        return 0.0;
    }
    let (mx, my) = (points.iter().map(|p| p.0).sum::<f64>() / n, points.iter().map(|p| p.1).sum::<f64>() / n);
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    if sxx == 0.0 {
        return 0.0;
    }
    points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum::<f64>() / sxx
}

/// How well the gas resolves its Jeans mass (Bate & Burkert 1997): at the worst-resolved gas
/// particle, the ratio of the local Jeans mass `M_J = (π^{5/2} / 6) c_s³ / (G^{3/2} ρ^{1/2})`
/// (the mass of a sphere of diameter λ_J = √(π c_s² / G ρ)) to the smallest mass SPH resolves,
/// `2 N_ngb m`. Below 1, gravitational fragmentation is no longer resolved and what fragments
/// is numerical.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct JeansResolution {
    /// The smallest `M_J / (2 N_ngb m)` over the gas.
    pub min_ratio: f64,
    /// The gas particle (index in the gas block) where it is smallest.
    pub particle: usize,
    /// How many gas particles have a ratio below 1.
    pub unresolved: usize,
}

/// [`JeansResolution`] of the gas of `p` with Newton's constant `gravitational_constant` and
/// `neighbours` the SPH neighbour number; `None` without gas (or with no finite ratio, as for
/// gas with zero density everywhere).
pub fn jeans_resolution(p: &Particles, gravitational_constant: f64, neighbours: f64) -> Option<JeansResolution> {
    let gas = p.gas.as_ref()?;
    let coefficient = std::f64::consts::PI.powf(2.5) / 6.0 / gravitational_constant.powf(1.5);
    let mut worst: Option<JeansResolution> = None;
    let mut unresolved = 0;
    for i in 0..gas.len() {
        let (c, rho) = (gas.sound_speed[i], gas.density[i]);
        let ratio = coefficient * c * c * c / rho.sqrt() / (2.0 * neighbours * p.masses[i]);
        if !ratio.is_finite() {
            continue;
        }
        unresolved += usize::from(ratio < 1.0);
        if worst.is_none_or(|w| ratio < w.min_ratio) {
            worst = Some(JeansResolution { min_ratio: ratio, particle: i, unresolved: 0 });
        }
    }
    worst.map(|w| JeansResolution { unresolved, ..w })
}

#[cfg(test)]
mod tests {
    use super::*;
    use treesph_core::GasFields;

    /// Two gas particles with the Jeans mass worked out by hand: G = 1, c_s = 1, ρ = π⁵ / 36
    /// gives M_J = (π^{5/2} / 6) / (π^{5/2} / 6) = 1 exactly in exact arithmetic; with N_ngb = 50
    /// and m = 0.01 the resolution limit 2 N_ngb m is 1, so the ratio is 1 (to round-off). The
    /// second particle, 100× denser, has ratio 0.1 and is the one reported.
    #[test]
    fn the_jeans_ratio_is_the_worked_example() {
        let mut p = Particles::with_kinds(vec![DVec3::ZERO, DVec3::X], vec![DVec3::ZERO; 2], vec![0.01; 2], [2, 0, 0]);
        let mut gas = GasFields::new(vec![1.0; 2], vec![0.1; 2]);
        let rho = std::f64::consts::PI.powi(5) / 36.0;
        gas.density = vec![rho, 100.0 * rho];
        gas.sound_speed = vec![1.0, 1.0];
        p.gas = Some(gas);
        let j = jeans_resolution(&p, 1.0, 50.0).unwrap();
        assert_eq!((j.particle, j.unresolved), (1, 1));
        assert!((j.min_ratio - 0.1).abs() < 1e-14, "{}", j.min_ratio);
        p.gas.as_mut().unwrap().density[1] = rho;
        let j = jeans_resolution(&p, 1.0, 50.0).unwrap();
        assert!((j.min_ratio - 1.0).abs() < 1e-14, "{}", j.min_ratio);
    }
}
