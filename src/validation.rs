//! Error norms of simulated states against the analytic truths (used by the CI bars in
//! `tests/` and by the full suite in `examples/validate.rs`).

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

/// The Sod problem of [`crate::ics::problems::sod_tube`]: L1 errors over the particles of the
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
    /// Shock radius: the radius of the peak of the binned density profile.
    pub shock_radius: f64,
    /// Analytic R_s = ξ₀ (E t²/ρ)^{1/5}.
    pub exact_shock_radius: f64,
    /// L1 errors over 0.4 < r/R_s < 1, each normalised by the exact post-shock value
    /// (density 4ρ₀, velocity and pressure behind the shock).
    pub errors: L1Errors,
}

/// Measures a Sedov blast centred on the origin (energy `energy`, density `density`).
pub fn sedov_measurement(p: &Particles, t: f64, gamma: f64, energy: f64, density: f64) -> SedovMeasurement {
    let sedov = Sedov::new(gamma);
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
    let peak = sums
        .iter()
        .enumerate()
        .filter(|(_, s)| s.1 > 0)
        .max_by(|a, b| (a.1 .0 / a.1 .1 as f64).total_cmp(&(b.1 .0 / b.1 .1 as f64)))
        .map_or(0, |(k, _)| k);
    let n = e.particles.max(1) as f64;
    SedovMeasurement {
        shock_radius: (peak as f64 + 0.5) * width,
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
    let total: f64 = p.masses.iter().sum();
    let com: DVec3 = p.positions.iter().zip(&p.masses).map(|(x, m)| *m * *x).sum::<DVec3>() / total;
    let mut r: Vec<(f64, f64)> = p.positions.iter().zip(&p.masses).map(|(x, m)| ((*x - com).length(), *m)).collect();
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

/// Runs a scene file from `scenes/` (embedded at compile time) with a tweak, to `end_time`.
pub fn run_scene(json: &str, name: &str, tweak: impl FnOnce(&mut crate::Scene)) -> crate::Result<crate::Simulation> {
    let mut scene = crate::Scene::from_json(json, name)?;
    tweak(&mut scene);
    scene.validate()?;
    let end = scene.end_time;
    let mut sim = crate::Simulation::from_scene(scene)?;
    sim.advance_to(end, &mut |_| {})?;
    Ok(sim)
}

/// Embedded problem scenes.
pub mod scenes {
    /// `scenes/sod.json`.
    pub const SOD: &str = include_str!("../scenes/sod.json");
    /// `scenes/sedov.json`.
    pub const SEDOV: &str = include_str!("../scenes/sedov.json");
    /// `scenes/noh.json`.
    pub const NOH: &str = include_str!("../scenes/noh.json");
    /// `scenes/plummer.json`.
    pub const PLUMMER: &str = include_str!("../scenes/plummer.json");
    /// `scenes/cold_collapse.json`.
    pub const COLD_COLLAPSE: &str = include_str!("../scenes/cold_collapse.json");
}

/// Sod tube at dense-side spacing `spacing`: L1 errors at t = 0.2.
pub fn sod(spacing: f64) -> crate::Result<(crate::Simulation, L1Errors)> {
    let sim = run_scene(scenes::SOD, "sod.json", |s| {
        s.initial_conditions = crate::scene::InitialConditionsSpec::SodTube {
            spacing,
            width: (6.0 * 2.0 * spacing).max(0.1),
            lattice: Default::default(),
        };
        s.output.snapshot_times.clear();
    })?;
    let e = sod_errors(&sim.particles, sim.time, 1.4);
    Ok((sim, e))
}

/// Sedov blast at spacing `spacing` to t = 0.05.
pub fn sedov(spacing: f64) -> crate::Result<(crate::Simulation, SedovMeasurement)> {
    let sim = run_scene(scenes::SEDOV, "sedov.json", |s| {
        if let crate::scene::InitialConditionsSpec::SedovBlast { spacing: d, .. } = &mut s.initial_conditions {
            *d = spacing;
        }
        s.output.snapshot_times.clear();
    })?;
    let m = sedov_measurement(&sim.particles, sim.time, 5.0 / 3.0, 1.0, 1.0);
    Ok((sim, m))
}
