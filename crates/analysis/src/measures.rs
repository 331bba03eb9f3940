//! Error norms and measures of simulated states against the analytic truths (used by the CI
//! bars in `tests/` and by the validation suite).

use crate::analytic::riemann::{Riemann, State};
use crate::analytic::sedov::Sedov;
use glam::DVec3;
use treesph_core::Particles;

/// Mean absolute errors per particle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct L1Errors {
    /// L1 of density.
    pub density: f64,
    /// L1 of velocity (the component or radial part compared).
    pub velocity: f64,
    /// L1 of pressure.
    pub pressure: f64,
    /// Particles compared.
    pub particles: usize,
}

fn gas_state(p: &Particles, i: usize) -> (f64, f64) {
    let gas = p.gas.as_ref().expect("gas particles");
    (gas.density[i], gas.pressure[i])
}

/// The Sod problem as treesph-ics's `sod_tube` sets it up: L1 errors over the particles of the
/// standard tube, 0 ≤ x < 1 (interface at x = ½), against the exact solution at time `t`.
pub fn sod_errors(p: &Particles, t: f64, gamma: f64) -> L1Errors {
    let exact = Riemann::solve(
        State { density: 1.0, velocity: 0.0, pressure: 1.0 },
        State { density: 0.125, velocity: 0.0, pressure: 0.1 },
        gamma,
    );
    let mut e = L1Errors::default();
    for i in 0..p.len() {
        let x = p.positions[i].x;
        if !(0.0..1.0).contains(&x) {
            continue;
        }
        let s = exact.sample((x - 0.5) / t);
        let (rho, pressure) = gas_state(p, i);
        e.density += (rho - s.density).abs();
        e.velocity += (p.velocities[i].x - s.velocity).abs();
        e.pressure += (pressure - s.pressure).abs();
        e.particles += 1;
    }
    let n = e.particles.max(1) as f64;
    L1Errors { density: e.density / n, velocity: e.velocity / n, pressure: e.pressure / n, particles: e.particles }
}

/// Sedov blast measurements.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SedovMeasurement {
    /// Shock radius: the radius of the peak of the binned density profile (bins of R_s/50,
    /// the peak located to sub-bin precision by a parabola through three bins).
    pub shock_radius: f64,
    /// Analytic R_s = ξ₀ (E t²/ρ)^{1/5}.
    pub exact_shock_radius: f64,
    /// L1 errors over 0.4 < r/R_s < 1, each normalised by the exact post-shock value
    /// (density 4ρ₀, velocity and pressure behind the shock).
    pub errors: L1Errors,
}

/// Measures a Sedov blast centred on the origin (energy `energy`, density `density`).
pub fn sedov_measurement(p: &Particles, t: f64, gamma: f64, energy: f64, density: f64) -> SedovMeasurement {
    sedov_measurement_in(p, t, &Sedov::new(gamma), energy, density)
}

/// GANDALF's Sedov norm (tests/hydro_tests/test_sedov.py): the mean of |P − P_exact| over the
/// particles with `r_min < r < r_max` in absolute radius, unnormalised (so it includes
/// undisturbed gas beyond the shock when `r_max > R_s`).
pub fn sedov_absolute_pressure_l1(
    p: &Particles,
    t: f64,
    sedov: &Sedov,
    energy: f64,
    density: f64,
    r_min: f64,
    r_max: f64,
) -> f64 {
    let gas = p.gas.as_ref().expect("gas particles");
    let (mut sum, mut n) = (0.0, 0usize);
    for (x, pressure) in p.positions.iter().zip(&gas.pressure) {
        let r = x.length();
        if r > r_min && r < r_max {
            sum += (pressure - sedov.state(energy, density, t, r).2).abs();
            n += 1;
        }
    }
    sum / n.max(1) as f64
}

/// [`sedov_measurement`] against a given similarity solution (spherical or cylindrical).
pub fn sedov_measurement_in(p: &Particles, t: f64, sedov: &Sedov, energy: f64, density: f64) -> SedovMeasurement {
    let rs = sedov.shock_radius(energy, density, t);
    let (rho_s, v_s, p_s) = sedov.state(energy, density, t, rs * (1.0 - 1e-9));
    // Binned density peak (bins of R_s/50 out to 1.5 R_s).
    let bins = 75;
    let width = 1.5 * rs / bins as f64;
    let mut sums = vec![(0.0, 0usize); bins];
    let mut e = L1Errors::default();
    for i in 0..p.len() {
        let x = p.positions[i];
        let r = x.length();
        let (rho, pressure) = gas_state(p, i);
        let k = (r / width) as usize;
        if k < bins {
            sums[k].0 += rho;
            sums[k].1 += 1;
        }
        if r > 0.4 * rs && r < rs {
            let (rho_x, v_x, p_x) = sedov.state(energy, density, t, r);
            let v_r = if r > 0.0 { p.velocities[i].dot(x) / r } else { 0.0 };
            e.density += (rho - rho_x).abs() / rho_s;
            e.velocity += (v_r - v_x).abs() / v_s;
            e.pressure += (pressure - p_x).abs() / p_s;
            e.particles += 1;
        }
    }
    let mean = |k: usize| if sums[k].1 > 0 { sums[k].0 / sums[k].1 as f64 } else { 0.0 };
    let peak = (0..bins).filter(|&k| sums[k].1 > 0).max_by(|&a, &b| mean(a).total_cmp(&mean(b))).unwrap_or(0);
    // Parabola through the peak bin and its neighbours: sub-bin position of the maximum.
    let offset = if peak > 0 && peak + 1 < bins {
        let (a, b, c) = (mean(peak - 1), mean(peak), mean(peak + 1));
        let curvature = a - 2.0 * b + c;
        if curvature < 0.0 {
            (0.5 * (a - c) / curvature).clamp(-0.5, 0.5)
        } else {
            0.0
        }
    } else {
        0.0
    };
    let n = e.particles.max(1) as f64;
    SedovMeasurement {
        shock_radius: (peak as f64 + 0.5 + offset) * width,
        exact_shock_radius: rs,
        errors: L1Errors {
            density: e.density / n,
            velocity: e.velocity / n,
            pressure: e.pressure / n,
            particles: e.particles,
        },
    }
}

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

/// The exact Noh density at radius `r`, time `t` (γ = 5/3, ρ₀ = 1, |v₀| = 1): 64 inside the
/// shock at r = t/3, the converging pre-shock flow (1 + t/r)² outside.
pub fn noh_density(r: f64, t: f64) -> f64 {
    if r < t / 3.0 {
        64.0
    } else {
        (1.0 + t / r).powi(2)
    }
}

/// Noh measurements.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NohMeasurement {
    /// Mean density over t/6 < r < 0.8 t/3: inside the shock, away from the wall-heated centre
    /// and from the smoothed shock front.
    pub post_shock_density: f64,
    /// Particles in that shell.
    pub post_shock_particles: usize,
    /// Mean |ρ − ρ_exact| / 64 over the particles with r < 0.5.
    pub density_l1: f64,
}

/// Measures a Noh implosion centred on the origin at time `t`.
pub fn noh_measurement(p: &Particles, t: f64) -> NohMeasurement {
    let (post_shock_density, post_shock_particles) = mean_density_in_shell(p, t / 6.0, 0.8 * t / 3.0);
    let gas = p.gas.as_ref().expect("gas particles");
    let (mut sum, mut n) = (0.0, 0usize);
    for (x, rho) in p.positions.iter().zip(&gas.density) {
        let r = x.length();
        if r < 0.5 {
            sum += (rho - noh_density(r, t)).abs() / 64.0;
            n += 1;
        }
    }
    NohMeasurement { post_shock_density, post_shock_particles, density_l1: sum / n.max(1) as f64 }
}

/// Cylindrical radius and azimuthal velocity about the Gresho vortex axis (x, y) = (½, ½).
pub fn gresho_polar(x: DVec3, v: DVec3) -> (f64, f64) {
    let d = DVec3::new(x.x - 0.5, x.y - 0.5, 0.0);
    let r = d.length();
    let v_phi = if r > 0.0 { (d.x * v.y - d.y * v.x) / r } else { 0.0 };
    (r, v_phi)
}

/// Mean |v_φ − v_φ,exact| over the particles with r < 0.5.
pub fn gresho_l1(p: &Particles) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for (x, v) in p.positions.iter().zip(&p.velocities) {
        let (r, v_phi) = gresho_polar(*x, *v);
        if r < 0.5 {
            sum += (v_phi - crate::analytic::equilibria::gresho_velocity(r)).abs();
            n += 1;
        }
    }
    sum / n.max(1) as f64
}

/// Mass fractions whose Lagrangian radii the cold-collapse measurement follows.
pub const COLLAPSE_FRACTIONS: [f64; 3] = [0.1, 0.5, 0.9];

/// Time at which every shell of a pressure-free uniform sphere (M = R = G = 1) reaches half its
/// initial radius: √(1/2) (arccos √½ + ½) = 0.90891.
pub const COLD_COLLAPSE_HALF_TIME: f64 = 0.908_912_4;

/// Pressure-free collapse: t(x) = √(R³/2GM) (arccos √x + √(x(1 − x))) for r/r₀ = x, as
/// (t, x) points from x = 1 to 0.02 (M = R = G = 1).
pub fn free_fall_curve() -> Vec<(f64, f64)> {
    (0..=200)
        .map(|k| 1.0 - 0.98 * k as f64 / 200.0)
        .map(|x: f64| ((0.5f64).sqrt() * (x.sqrt().acos() + (x * (1.0 - x)).sqrt()), x))
        .collect()
}

/// Mass fractions of the Plummer Lagrangian radii.
pub const PLUMMER_FRACTIONS: [f64; 3] = [0.1, 0.5, 0.9];

/// Crossing time of the Plummer sphere in N-body units (M = G = 1, E = −¼): 2√2.
pub const PLUMMER_CROSSING_TIME: f64 = 2.828_427_124_746_19;

/// Central density of the M = R = 1 n = 1 polytrope: π M / (4 R³).
pub const POLYTROPE_CENTRAL_DENSITY: f64 = std::f64::consts::PI / 4.0;

/// Mean |ρ − ρ_Lane–Emden| / ρ_c over the particles with r < 0.9 (M = R = 1, about the origin).
pub fn polytrope_l1(p: &Particles) -> f64 {
    let gas = p.gas.as_ref().expect("gas particles");
    let (mut sum, mut n) = (0.0, 0usize);
    for (x, rho) in p.positions.iter().zip(&gas.density) {
        let r = x.length();
        if r < 0.9 {
            let exact = crate::analytic::equilibria::polytrope_density(r, 1.0, POLYTROPE_CENTRAL_DENSITY);
            sum += (rho - exact).abs() / POLYTROPE_CENTRAL_DENSITY;
            n += 1;
        }
    }
    sum / n.max(1) as f64
}

/// Growth rate of a sharp, incompressible shear interface with the McNally et al. (2012)
/// parameters: σ = k |ΔU| √(ρ₁ρ₂)/(ρ₁ + ρ₂) = 4π · 1 · √2 / 3 = 5.924 (= 2π/τ_KH, their
/// τ_KH = 1.06). Their smoothed layer (Δ = 0.025, kΔ = 0.31) grows more slowly: this is the
/// upper bound the measured rate is compared with.
pub const KH_SHARP_GROWTH_RATE: f64 = 5.923_843_917;

/// The y-velocity mode amplitude of McNally et al. (2012) eqs. 10–13: weighted Fourier sums of
/// v_y sin(4πx) and v_y cos(4πx) with weight exp(−4π |y − ¼|) (or |(1 − y) − ¼| above y = ½)
/// and volume m/ρ; M = 2 √(s² + c²) / d.
pub fn kh_mode_amplitude(p: &Particles) -> f64 {
    let gas = p.gas.as_ref().expect("gas particles");
    let (mut s, mut c, mut d) = (0.0, 0.0, 0.0);
    for i in 0..p.len() {
        let x = p.positions[i];
        let y = if x.y < 0.5 { x.y } else { 1.0 - x.y };
        let weight = (-4.0 * std::f64::consts::PI * (y - 0.25).abs()).exp() * p.masses[i] / gas.density[i];
        let phase = 4.0 * std::f64::consts::PI * x.x;
        s += p.velocities[i].y * phase.sin() * weight;
        c += p.velocities[i].y * phase.cos() * weight;
        d += weight;
    }
    2.0 * (s * s + c * c).sqrt() / d
}

/// Time window of the growth-rate fit: the seeded v_y first decays while the shear layer
/// adjusts (minimum near t ≈ 0.45 at spacing 1/64), then grows exponentially.
pub const KH_FIT_WINDOW: (f64, f64) = (0.7, 1.5);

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
