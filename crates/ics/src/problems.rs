//! Initial conditions of the test problems. All use equal-mass particles, so
//! density contrasts come from spacing, and all are deterministic in their parameters.

use super::glass::glass_tile;
use super::lattice::{fill_box, fill_sphere, LatticeKind};
use super::InitialConditions;
use glam::DVec3;
use std::f64::consts::PI;
pub use treesph_analysis::analytic::equilibria::{
    gresho_pressure, gresho_velocity, mcnally_profile, polytrope_density,
};
use treesph_core::Domain;

/// Points of the glass tile used when `LatticeKind::Glass` is asked for (4096 per tile).
const GLASS_TILE_POINTS: usize = 4096;

fn tile(kind: LatticeKind) -> Vec<DVec3> {
    match kind {
        LatticeKind::Cubic | LatticeKind::ClosePacked => Vec::new(),
        LatticeKind::Glass => glass_tile(GLASS_TILE_POINTS, 1),
    }
}

fn gas(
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

/// Sod (1978) shock tube in 3D, periodic in all directions: x ∈ [−1, 1) holds the dense state
/// (ρ = 1, P = 1) for |x| < ½ and the light state (ρ = 0.125, P = 0.1) elsewhere, so there are
/// two mirror-image tubes; the one at x = +½ is the standard one (shock moving to +x). The
/// cross-section is `width` × `width`. `spacing` is the dense-side spacing (light side: 2×).
/// γ = 1.4 is the caller's EOS; `u = P / ((γ − 1) ρ)`.
pub fn sod_tube(spacing: f64, width: f64, gamma: f64, kind: LatticeKind) -> InitialConditions {
    let t = tile(kind);
    // Round the cross-section to a whole number of light-side cells (2 × spacing).
    let width = (width / (2.0 * spacing)).round().max(2.0) * 2.0 * spacing;
    let mut positions = fill_box(DVec3::new(-0.5, 0.0, 0.0), DVec3::new(1.0, width, width), spacing, kind, &t);
    positions.extend(fill_box(DVec3::new(0.5, 0.0, 0.0), DVec3::new(1.0, width, width), 2.0 * spacing, kind, &t));
    let n_dense = positions.iter().filter(|p| p.x < 0.5).count();
    let mass = 1.0 * width * width / n_dense as f64;
    let domain = Domain::periodic_box(DVec3::new(-0.5, 0.0, 0.0), DVec3::new(2.0, width, width), [true; 3]);
    sod_gas(positions, mass, gamma, domain)
}

/// Sod's states at rest: the dense gas (ρ = 1, P = 1) for x < ½, the light (0.125, 0.1) beyond.
fn sod_gas(positions: Vec<DVec3>, mass: f64, gamma: f64, domain: Domain) -> InitialConditions {
    gas(
        positions,
        mass,
        |_| DVec3::ZERO,
        |p| if p.x < 0.5 { 1.0 / ((gamma - 1.0) * 1.0) } else { 0.1 / ((gamma - 1.0) * 0.125) },
        domain,
    )
}

/// The same Sod tube in one dimension (for `hydro.dimensions = 1`): equal-mass particles on
/// the x axis, spacing `spacing` on the dense side and 8 × `spacing` on the light side (the
/// 1D density is mass per length), periodic along x on [−½, 3/2) with the standard interface
/// at x = ½.
pub fn sod_tube_1d(spacing: f64, gamma: f64) -> InitialConditions {
    let dense = (1.0 / spacing).round().max(1.0) as usize;
    let light = (1.0 / (8.0 * spacing)).round().max(1.0) as usize;
    let mut positions: Vec<DVec3> =
        (0..dense).map(|i| DVec3::new(-0.5 + (i as f64 + 0.5) / dense as f64, 0.0, 0.0)).collect();
    positions.extend((0..light).map(|i| DVec3::new(0.5 + (i as f64 + 0.5) / light as f64, 0.0, 0.0)));
    let mass = 1.0 / dense as f64;
    let domain = Domain::periodic_box(DVec3::new(-0.5, 0.0, 0.0), DVec3::new(2.0, 1.0, 1.0), [true, false, false]);
    sod_gas(positions, mass, gamma, domain)
}

/// Sedov–Taylor blast: energy `energy` deposited, kernel-weighted over the `injection_neighbours`
/// particles nearest the centre, in a uniform medium ρ = 1 with pressure `background_pressure`
/// (≈ 0) filling the periodic box `[−½, ½)³` at `spacing`.
pub fn sedov_blast(
    spacing: f64,
    energy: f64,
    background_pressure: f64,
    gamma: f64,
    injection_neighbours: usize,
    kind: LatticeKind,
) -> InitialConditions {
    let t = tile(kind);
    let positions = fill_box(DVec3::splat(-0.5), DVec3::ONE, spacing, kind, &t);
    let mass = 1.0 / positions.len() as f64;
    let domain = Domain::periodic_box(DVec3::splat(-0.5), DVec3::ONE, [true; 3]);
    blast(positions, mass, energy, background_pressure, gamma, injection_neighbours, domain)
}

/// The Sedov blast in two dimensions (for `hydro.dimensions = 2`), as GANDALF's Sedov test
/// sets it up: a hexagonal lattice of `rows` × `rows` particles filling the periodic box
/// [−1, 1) × [−√3/2, √3/2) (so the lattice is regular: row spacing √3/2 × column spacing),
/// ρ = 1, the energy kernel-weighted over the `injection_neighbours` particles nearest the
/// centre. `energy` is per unit length of the line explosion.
pub fn sedov_blast_2d(
    rows: usize,
    energy: f64,
    background_pressure: f64,
    gamma: f64,
    injection_neighbours: usize,
) -> InitialConditions {
    let rows = rows.max(2) & !1; // an even row count keeps the offset rows periodic
    let (width, height) = (2.0, 3f64.sqrt());
    let (dx, dy) = (width / rows as f64, height / rows as f64);
    let mut positions = Vec::with_capacity(rows * rows);
    for j in 0..rows {
        let offset = if j % 2 == 0 { 0.25 } else { 0.75 };
        for i in 0..rows {
            positions.push(DVec3::new(-1.0 + (i as f64 + offset) * dx, -0.5 * height + (j as f64 + 0.5) * dy, 0.0));
        }
    }
    let mass = width * height / positions.len() as f64;
    let domain =
        Domain::periodic_box(DVec3::new(-1.0, -0.5 * height, 0.0), DVec3::new(width, height, 1.0), [true, true, false]);
    blast(positions, mass, energy, background_pressure, gamma, injection_neighbours, domain)
}

/// Uniform gas of density 1 (masses `mass`) with `energy` deposited around the origin,
/// weighted by a cubic spline whose support holds the `injection_neighbours` nearest particles.
fn blast(
    positions: Vec<DVec3>,
    mass: f64,
    energy: f64,
    background_pressure: f64,
    gamma: f64,
    injection_neighbours: usize,
    domain: Domain,
) -> InitialConditions {
    let n = positions.len();
    let u_background = background_pressure / ((gamma - 1.0) * 1.0);
    // Radius holding the injection particles; weights from a cubic spline of that support.
    let mut r: Vec<f64> = positions.iter().map(|p| p.length()).collect();
    r.sort_by(f64::total_cmp);
    let support = r[injection_neighbours.clamp(1, n - 1)] * 1.0001;
    let weight = |p: DVec3| {
        let q = p.length() / support;
        if q >= 1.0 {
            0.0
        } else if q < 0.5 {
            1.0 - 6.0 * q * q + 6.0 * q * q * q
        } else {
            2.0 * (1.0 - q).powi(3)
        }
    };
    let total: f64 = positions.iter().map(|p| weight(*p)).sum();
    gas(positions, mass, |_| DVec3::ZERO, |p| u_background + energy * weight(p) / (total * mass), domain)
}

/// Noh (1987) implosion: a sphere of radius `radius`, ρ = 1, v = −r̂, u = `internal_energy`
/// (≈ 0), in open space.
pub fn noh_implosion(spacing: f64, radius: f64, internal_energy: f64, kind: LatticeKind) -> InitialConditions {
    let t = tile(kind);
    let positions = fill_sphere(radius, spacing, kind, &t);
    let mass = spacing.powi(3);
    gas(
        positions,
        mass,
        |p| if p.length() > 0.0 { -p.normalize() } else { DVec3::ZERO },
        |_| internal_energy,
        Domain::open(),
    )
}

/// Gresho & Chan (1990) vortex: periodic box [0, 1)² × [0, `depth`), ρ = 1, centre (½, ½);
/// v_φ = 5r (r < 0.2), 2 − 5r (0.2 ≤ r < 0.4), 0 beyond, in hydrostatic balance with
/// P = 5 + 12.5 r² ; 9 + 12.5 r² − 20 r + 4 ln(5r) ; 3 + 4 ln 2.
pub fn gresho_vortex(spacing: f64, depth: f64, gamma: f64, kind: LatticeKind) -> InitialConditions {
    let t = tile(kind);
    let depth = (depth / spacing).round().max(4.0) * spacing;
    let positions = fill_box(DVec3::ZERO, DVec3::new(1.0, 1.0, depth), spacing, kind, &t);
    let mass = depth / positions.len() as f64;
    let domain = Domain::periodic_box(DVec3::ZERO, DVec3::new(1.0, 1.0, depth), [true; 3]);
    let centre = DVec3::new(0.5, 0.5, 0.0);
    gas(
        positions,
        mass,
        |p| {
            let d = DVec3::new(p.x - centre.x, p.y - centre.y, 0.0);
            let r = d.length();
            let v_phi = gresho_velocity(r);
            if r > 0.0 {
                v_phi * DVec3::new(-d.y / r, d.x / r, 0.0)
            } else {
                DVec3::ZERO
            }
        },
        |p| {
            let r = DVec3::new(p.x - centre.x, p.y - centre.y, 0.0).length();
            gresho_pressure(r) / (gamma - 1.0)
        },
        domain,
    )
}

/// Kelvin–Helmholtz instability with the smooth interface of McNally et al. (2012): periodic
/// box [0, 1)² × [0, `depth`), P = 2.5, v_y = 0.01 sin(4πx). Equal-mass particles: a uniform
/// lattice is remapped in y through the inverse cumulative mass of ρ(y).
pub fn kelvin_helmholtz(spacing: f64, depth: f64, gamma: f64, kind: LatticeKind) -> InitialConditions {
    let t = tile(kind);
    let depth = (depth / spacing).round().max(4.0) * spacing;
    let mean_density = 1.5;
    // Lattice at the mean density's spacing, then y ↦ M⁻¹(y · M_total).
    let mean_spacing = spacing * (2.0f64 / mean_density).cbrt();
    let uniform = fill_box(DVec3::ZERO, DVec3::new(1.0, 1.0, depth), mean_spacing, kind, &t);
    let samples = 20_000;
    let mut cumulative = vec![0.0; samples + 1];
    for k in 0..samples {
        let y = (k as f64 + 0.5) / samples as f64;
        cumulative[k + 1] = cumulative[k] + mcnally_profile(y).0 / samples as f64;
    }
    let total = cumulative[samples];
    let remap = |y: f64| {
        let target = y * total;
        let k = cumulative.partition_point(|&c| c < target).clamp(1, samples);
        let frac = (target - cumulative[k - 1]) / (cumulative[k] - cumulative[k - 1]);
        (k as f64 - 1.0 + frac) / samples as f64
    };
    let positions: Vec<DVec3> = uniform.iter().map(|p| DVec3::new(p.x, remap(p.y), p.z)).collect();
    let mass = total * depth / positions.len() as f64;
    let domain = Domain::periodic_box(DVec3::ZERO, DVec3::new(1.0, 1.0, depth), [true; 3]);
    gas(
        positions,
        mass,
        |p| DVec3::new(mcnally_profile(p.y).1, 0.01 * (4.0 * PI * p.x).sin(), 0.0),
        |p| 2.5 / ((gamma - 1.0) * mcnally_profile(p.y).0),
        domain,
    )
}

/// Uniform sphere of mass `mass` and radius `radius` at rest with specific internal energy
/// `internal_energy` (≈ 0 for the seed's cold collapse), open space.
pub fn uniform_sphere(
    particles: usize,
    mass: f64,
    radius: f64,
    internal_energy: f64,
    kind: LatticeKind,
) -> InitialConditions {
    let t = tile(kind);
    // Spacing so that the sphere holds about `particles` points.
    let spacing = radius * (4.0 * PI / 3.0 / particles as f64).cbrt();
    let positions = fill_sphere(radius, spacing, kind, &t);
    let m = mass / positions.len() as f64;
    gas(positions, m, |_| DVec3::ZERO, |_| internal_energy, Domain::open())
}

/// Radially remaps a uniform sphere of radius `radius` so that the enclosed-mass fraction at r
/// is `fraction(r)` (monotonic, 0 at 0 and 1 at `radius`), by bisection.
fn remap_radially(points: Vec<DVec3>, radius: f64, fraction: impl Fn(f64) -> f64) -> Vec<DVec3> {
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

/// Gas in a live halo: a gas sphere and a collisionless halo that share one Plummer profile of
/// total mass `mass` and scale radius `scale`, the gas holding `gas_fraction` of the mass
/// (0.1: a halo of nine times the gas mass), both in equilibrium in the total potential. G = 1.
///
/// * The gas is a `kind` lattice (a glass by default: a random sample's SPH density is biased
///   high by its Poisson clumping and relaxes by ~25 % in the first sound-crossing time)
///   remapped radially onto the Plummer mass profile, truncated where M(<r) = 0.999 M as the
///   halo is; it is at rest and hydrostatic: with ρ_gas = f ρ, the Jeans equation of the total
///   sphere, d(ρσ²)/dr = −ρ G M(r)/r², gives P_gas = ρ_gas σ²(r) with the Plummer dispersion
///   σ² = G M / (6 a) (1 + r²/a²)^{−1/2} (Binney & Tremaine 2008, §4.3), so u = σ² / (γ − 1).
/// * The halo is a Plummer sample of the total mass (its velocities are the self-consistent
///   distribution function's, which is what particles tracing the total density need in the
///   total potential), its masses scaled to `(1 − f) M`, and its velocities then scaled so the
///   whole system is in virial equilibrium, 2 K_halo + 3(γ − 1) U_gas = |W| with W of the
///   sample (a raw sample is off by its O(N^{−1/2}) noise and would relax).
///
/// Gas comes first, then the halo (the store's kind order).
#[allow(clippy::too_many_arguments)]
pub fn gas_in_plummer_halo(
    gas_particles: usize,
    halo_particles: usize,
    mass: f64,
    scale: f64,
    gas_fraction: f64,
    gamma: f64,
    seed: u64,
    kind: LatticeKind,
) -> InitialConditions {
    let truncation = 0.999_f64;
    let r_max = scale / (truncation.powf(-2.0 / 3.0) - 1.0).sqrt();
    let t = tile(kind);
    let spacing = r_max * (4.0 * PI / 3.0 / gas_particles.max(1) as f64).cbrt();
    let uniform = fill_sphere(r_max, spacing, kind, &t);
    let positions = remap_radially(uniform, r_max, |r| {
        let x = r / scale;
        (x * x * x / (1.0 + x * x).powf(1.5)) / truncation
    });
    let gas_mass = gas_fraction * mass / positions.len().max(1) as f64;
    let dispersion = |r: f64| mass / (6.0 * scale) / (1.0 + r * r / (scale * scale)).sqrt();
    let gas = gas(positions, gas_mass, |_| DVec3::ZERO, |p| dispersion(p.length()) / (gamma - 1.0), Domain::open());
    let mut halo = super::plummer_sphere(halo_particles, mass, scale, seed);
    let halo_mass = (1.0 - gas_fraction) * mass / halo_particles.max(1) as f64;
    halo.masses.iter_mut().for_each(|m| *m = halo_mass);
    let mut ic = gas.with_collisionless(halo);
    let w = super::plummer::pairwise_potential_energy(&ic.positions, &ic.masses);
    let n_gas = ic.kind_counts()[0];
    let thermal: f64 = ic.internal_energy.as_ref().map_or(0.0, |u| u.iter().zip(&ic.masses).map(|(u, m)| u * m).sum());
    let kinetic: f64 =
        ic.velocities[n_gas..].iter().zip(&ic.masses[n_gas..]).map(|(v, m)| 0.5 * m * v.length_squared()).sum();
    let target = 0.5 * (w.abs() - 3.0 * (gamma - 1.0) * thermal);
    if kinetic > 0.0 && target > 0.0 {
        let factor = (target / kinetic).sqrt();
        ic.velocities[n_gas..].iter_mut().for_each(|v| *v *= factor);
    }
    ic
}

/// n = 1 polytrope (γ = 2) of mass `mass` and radius `radius` (G = 1) in hydrostatic
/// equilibrium: ρ = ρ_c sin ξ / ξ, ξ = π r / R, P = K ρ² with K = 2 G R² / π; so u = K ρ.
pub fn polytrope_n1(particles: usize, mass: f64, radius: f64, kind: LatticeKind) -> InitialConditions {
    let t = tile(kind);
    let spacing = radius * (4.0 * PI / 3.0 / particles as f64).cbrt();
    let uniform = fill_sphere(radius, spacing, kind, &t);
    let positions = remap_radially(uniform, radius, |r| {
        let xi = PI * r / radius;
        (xi.sin() - xi * xi.cos()) / PI
    });
    let m = mass / positions.len() as f64;
    let k = 2.0 * radius * radius / PI;
    let rho_c = PI * mass / (4.0 * radius.powi(3));
    gas(positions, m, |_| DVec3::ZERO, move |p| k * polytrope_density(p.length(), radius, rho_c), Domain::open())
}

/// Boss & Bodenheimer (1979) rotating cloud as set up by Bate & Burkert (1997), in code units
/// M = R = G = 1: a uniform sphere in solid-body rotation `omega` about z with the m = 2
/// perturbation ρ = ρ₀[1 + `amplitude` cos 2φ], made by remapping azimuths of a uniform lattice
/// through the inverse of φ + (A/2) sin 2φ. `u` is set to `(3/2) c_s²`, so that Σ m u is the
/// thermal energy of an isothermal gas with sound speed `sound_speed`.
pub fn boss_bodenheimer(
    particles: usize,
    omega: f64,
    amplitude: f64,
    sound_speed: f64,
    kind: LatticeKind,
) -> InitialConditions {
    let mut ic = uniform_sphere(particles, 1.0, 1.0, 1.5 * sound_speed * sound_speed, kind);
    for p in &mut ic.positions {
        let r_cyl = (p.x * p.x + p.y * p.y).sqrt();
        if r_cyl == 0.0 {
            continue;
        }
        let phi0 = p.y.atan2(p.x).rem_euclid(2.0 * PI);
        // Solve φ + (A/2) sin 2φ = φ₀ by Newton (the map is monotonic for A < 1).
        let mut phi = phi0;
        for _ in 0..30 {
            let f = phi + 0.5 * amplitude * (2.0 * phi).sin() - phi0;
            phi -= f / (1.0 + amplitude * (2.0 * phi).cos());
        }
        p.x = r_cyl * phi.cos();
        p.y = r_cyl * phi.sin();
    }
    ic.velocities = ic.positions.iter().map(|p| omega * DVec3::new(-p.y, p.x, 0.0)).collect();
    ic
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sod_tube_has_the_right_states_and_equal_masses() {
        let ic = sod_tube(0.02, 0.12, 1.4, LatticeKind::Cubic);
        let dense = ic.positions.iter().filter(|p| p.x < 0.5).count();
        let light = ic.len() - dense;
        assert_eq!(dense, 8 * light, "density ratio 8 with equal masses");
        let u = ic.internal_energy.as_ref().unwrap();
        assert!((u[0] - 2.5).abs() < 1e-12 && (u[ic.len() - 1] - 2.0).abs() < 1e-12);
        // Mass of the dense slab = ρ V = 1 × 1 × w².
        let w = ic.domain.length.y;
        assert!((dense as f64 * ic.masses[0] - w * w).abs() < 1e-12);
    }

    #[test]
    fn sedov_injection_holds_the_blast_energy() {
        let ic = sedov_blast(1.0 / 20.0, 1.0, 1e-6, 5.0 / 3.0, 32, LatticeKind::Cubic);
        let u = ic.internal_energy.as_ref().unwrap();
        let e: f64 = u.iter().zip(&ic.masses).map(|(u, m)| u * m).sum();
        let background = 1e-6 / (2.0 / 3.0);
        assert!((e - 1.0 - background).abs() < 1e-9, "E = {e}");
    }

    #[test]
    fn boss_bodenheimer_cloud_has_the_published_energy_ratios() {
        // Bate & Burkert (1997): E_th/|W| = 0.26, E_rot/|W| = 0.16, with c_s = 0.3222 and
        // Ω = 0.6987 in code units (1.66e4 cm/s and 7.2e-13 /s for M = 1 M☉, R = 5e16 cm).
        // Uniform sphere: W = −3/5; lattice discreteness and the perturbation move the ratios
        // by < 1 %.
        let ic = boss_bodenheimer(20_000, 0.6987, 0.1, 0.3222, LatticeKind::Cubic);
        let w = 0.6;
        let e_th: f64 = ic.internal_energy.as_ref().unwrap().iter().zip(&ic.masses).map(|(u, m)| u * m).sum();
        let e_rot: f64 = ic.velocities.iter().zip(&ic.masses).map(|(v, m)| 0.5 * m * v.length_squared()).sum();
        assert!((e_th / w - 0.26).abs() < 0.005, "E_th/|W| = {}", e_th / w);
        assert!((e_rot / w - 0.16).abs() < 0.005, "E_rot/|W| = {}", e_rot / w);
        // The m = 2 mode: ⟨cos 2φ⟩ = A/2 for ρ ∝ 1 + A cos 2φ.
        let mode: f64 = ic.positions.iter().map(|p| (2.0 * p.y.atan2(p.x)).cos()).sum::<f64>() / ic.len() as f64;
        assert!((mode - 0.05).abs() < 0.005, "⟨cos 2φ⟩ = {mode}");
    }

    #[test]
    fn polytrope_mass_profile_follows_lane_emden() {
        let ic = polytrope_n1(20_000, 1.0, 1.0, LatticeKind::Cubic);
        let mut r: Vec<f64> = ic.positions.iter().map(|p| p.length()).collect();
        r.sort_by(f64::total_cmp);
        // Enclosed mass fraction at the median radius must be ½.
        let xi = PI * r[r.len() / 2];
        let f = (xi.sin() - xi * xi.cos()) / PI;
        assert!((f - 0.5).abs() < 0.01, "M(<r_median) = {f}");
    }

    #[test]
    fn kelvin_helmholtz_particles_follow_the_mcnally_mass_profile() {
        // The cumulative mass in y must match ∫ρ(y)dy to within one lattice row (the remap is
        // exact up to row quantisation: ~58 rows at this spacing, so 1.5/58 ≈ 0.026).
        let ic = kelvin_helmholtz(1.0 / 64.0, 4.0 / 64.0, 5.0 / 3.0, LatticeKind::Cubic);
        let mut y: Vec<f64> = ic.positions.iter().map(|p| p.y).collect();
        y.sort_by(f64::total_cmp);
        let steps = 4000;
        let total: f64 =
            (0..steps).map(|k| mcnally_profile((k as f64 + 0.5) / steps as f64).0).sum::<f64>() / steps as f64;
        let mut worst: f64 = 0.0;
        for probe in 1..40 {
            let yp = probe as f64 / 40.0;
            let k = (yp * steps as f64) as usize;
            let analytic =
                (0..k).map(|s| mcnally_profile((s as f64 + 0.5) / steps as f64).0).sum::<f64>() / steps as f64 / total;
            let particles = y.partition_point(|&v| v < yp) as f64 / y.len() as f64;
            worst = worst.max((analytic - particles).abs());
        }
        assert!(worst < 0.026, "cumulative mass off by {worst}");
        // Dense layer around y = 0.375 has twice the mass per unit y of the light one at 0.125.
        let band = |lo: f64, hi: f64| y.partition_point(|&v| v < hi) - y.partition_point(|&v| v < lo);
        let ratio = band(0.28, 0.47) as f64 / band(0.03, 0.22) as f64;
        assert!((ratio - 2.0).abs() < 0.25, "density ratio {ratio}");
    }
}
