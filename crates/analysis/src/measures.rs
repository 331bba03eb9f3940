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
