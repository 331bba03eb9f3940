//! The creation tests of BBP95 §2.2 for one candidate.

use crate::SinkParams;
use glam::DVec3;
use treesph_core::{Kind, Particles};
use treesph_gravity::{adaptive_interaction, softened_interaction, SPLINE_SOFTENING_FACTOR};

/// Why a candidate did not become a sink, in the order the tests are applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Refusal {
    /// `∇·v > 0` at the candidate: the gas is expanding.
    Expanding = 0,
    /// `h > h_acc`: the clump is wider than a sink.
    WideKernel,
    /// A clump member is not active now (its fields are not current).
    InactiveNeighbours,
    /// `α = E_th / |E_pot| > ½`: pressure supported.
    Hot,
    /// `α + β > 1`: rotation and pressure together support it.
    Rotating,
    /// Another clump member sits lower in the potential.
    NotPotentialMinimum,
    /// `E_kin + E_th + E_pot ≥ 0`: not bound.
    Unbound,
}

impl Refusal {
    /// Every test, in order.
    pub const ALL: [Refusal; 7] = [
        Refusal::Expanding,
        Refusal::WideKernel,
        Refusal::InactiveNeighbours,
        Refusal::Hot,
        Refusal::Rotating,
        Refusal::NotPotentialMinimum,
        Refusal::Unbound,
    ];

    /// The test, for reports.
    pub const fn describe(self) -> &'static str {
        match self {
            Refusal::Expanding => "div v <= 0",
            Refusal::WideKernel => "h <= h_acc",
            Refusal::InactiveNeighbours => "all neighbours active",
            Refusal::Hot => "alpha <= 1/2",
            Refusal::Rotating => "alpha + beta <= 1",
            Refusal::NotPotentialMinimum => "potential minimum",
            Refusal::Unbound => "E_kin + E_th + E_pot < 0",
        }
    }
}

/// How the thermal energy of gas is measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ThermalEnergy {
    /// `m u` (the equation of state evolves the specific internal energy).
    Specific,
    /// `1.5 m P / ρ` (isothermal or barotropic gas, whose `u` is not evolved).
    FromPressure,
}

/// What the creation tests measure energies with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SinkPhysics {
    /// Newton's constant of the gravity solver.
    pub gravitational_constant: f64,
    /// Plummer-equivalent softening ε of the gravity solver (0: Newtonian).
    pub softening: f64,
    /// The gravity solver softens gas by its smoothing length (adaptive softening): a pair of
    /// clump members then has the mean of the potentials softened by their two h, as the
    /// forces they feel (`softening` is then unused here, the clump being gas).
    pub adaptive_softening: bool,
    /// Thermal energy measure.
    pub thermal: ThermalEnergy,
}

/// The energies of a clump, relative to its candidate.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ClumpEnergies {
    /// `½ Σ m |Δv|²`.
    pub kinetic: f64,
    /// `Σ m u` or `1.5 Σ m P/ρ`.
    pub thermal: f64,
    /// `|(E_x, E_y, E_z)|`, the rotational energies about the three axes.
    pub rotational: f64,
    /// Pairwise gravitational energy of the clump (negative).
    pub potential: f64,
}

/// A candidate that passed: the gas particles (global indices) a new sink absorbs, and their
/// energies.
#[derive(Debug, Clone, PartialEq)]
pub struct Clump {
    /// The candidate and every gas particle within its `h`.
    pub members: Vec<usize>,
    /// The energies the tests used.
    pub energies: ClumpEnergies,
}

/// The densest gas particle above the threshold and farther than r_crit from every sink, if
/// any. Denser particles that lie within r_crit of a sink are counted in `excluded`.
pub fn candidate(particles: &Particles, params: &SinkParams, excluded: &mut u64) -> Option<usize> {
    candidate_among(particles, params, excluded, particles.range(Kind::Gas))
}

/// [`candidate`] among the gas particles `gas` only (global indices, the active ones at a
/// sync point inside a macro step).
pub fn candidate_among(
    particles: &Particles,
    params: &SinkParams,
    excluded: &mut u64,
    gas: impl IntoIterator<Item = usize>,
) -> Option<usize> {
    let fields = particles.gas.as_ref()?;
    let sinks = particles.range(Kind::Sink);
    let r_crit2 = params.exclusion_radius().powi(2);
    let mut order: Vec<usize> = gas.into_iter().filter(|&i| fields.density[i] > params.density_threshold).collect();
    let gas = fields;
    // Densest first; ties by index, so the choice is deterministic.
    order.sort_by(|&a, &b| gas.density[b].total_cmp(&gas.density[a]).then(a.cmp(&b)));
    for i in order {
        let near = sinks.clone().any(|s| {
            particles.domain.separation(particles.positions[i], particles.positions[s]).length_squared() < r_crit2
        });
        if !near {
            return Some(i);
        }
        *excluded += 1;
    }
    None
}

/// Applies the creation tests to candidate `c` (a gas particle). `active` flags the particles
/// active now (`None`: every particle). The clump is found by a direct scan of the gas, which
/// is exact and costs O(N) once per step, only when a candidate exists.
pub fn examine(
    particles: &Particles,
    c: usize,
    params: &SinkParams,
    physics: &SinkPhysics,
    active: Option<&[bool]>,
) -> Result<Clump, Refusal> {
    let gas = particles.gas.as_ref().expect("a candidate is a gas particle");
    let potential = particles.gravity.as_ref().map(|g| g.potential.as_slice()).unwrap_or_default();
    let h = gas.smoothing_length[c];
    if gas.velocity_divergence[c] > 0.0 {
        return Err(Refusal::Expanding);
    }
    if h > params.accretion_radius {
        return Err(Refusal::WideKernel);
    }
    let clump = measure_clump(particles, c, physics);
    if let Some(active) = active {
        if clump.members.iter().any(|&j| !active[j]) {
            return Err(Refusal::InactiveNeighbours);
        }
    }
    let (e, members) = (clump.energies, &clump.members);
    let alpha = e.thermal / e.potential.abs();
    let beta = e.rotational / e.potential.abs();
    if alpha.is_nan() || alpha > 0.5 {
        return Err(Refusal::Hot);
    }
    if beta.is_nan() || alpha + beta > 1.0 {
        return Err(Refusal::Rotating);
    }
    if let Some(&phi_c) = potential.get(c) {
        if members.iter().any(|&j| potential[j] < phi_c) {
            return Err(Refusal::NotPotentialMinimum);
        }
    }
    if e.kinetic + e.thermal + e.potential >= 0.0 {
        return Err(Refusal::Unbound);
    }
    Ok(clump)
}

/// The clump of gas particle `c` (the gas within its `h`, itself included) and its energies
/// relative to `c`, as the creation tests measure them (whatever their outcome): for
/// diagnostics of refused candidates.
pub fn measure_clump(particles: &Particles, c: usize, physics: &SinkPhysics) -> Clump {
    let gas = particles.gas.as_ref().expect("a candidate is a gas particle");
    let h = gas.smoothing_length[c];
    let domain = &particles.domain;
    let centre = particles.positions[c];
    let members: Vec<usize> = particles
        .range(Kind::Gas)
        .filter(|&j| domain.separation(particles.positions[j], centre).length_squared() < h * h)
        .collect();
    let v_c = particles.velocities[c];
    let mut e = ClumpEnergies::default();
    let mut rotation = DVec3::ZERO;
    for &j in &members {
        let m = particles.masses[j];
        let d = domain.separation(particles.positions[j], centre);
        let u = particles.velocities[j] - v_c;
        e.kinetic += 0.5 * m * u.length_squared();
        e.thermal += m * match physics.thermal {
            ThermalEnergy::Specific => gas.internal_energy[j],
            ThermalEnergy::FromPressure => 1.5 * gas.pressure[j] / gas.density[j],
        };
        // Rotational energy about the axis through the candidate along x: ½ m (L_x)² / ρ_x²
        // with L_x = Δy Δv_z − Δz Δv_y and ρ_x² = Δy² + Δz² (and cyclically).
        let l = d.cross(u);
        let lever = DVec3::new(d.y * d.y + d.z * d.z, d.z * d.z + d.x * d.x, d.x * d.x + d.y * d.y);
        for axis in 0..3 {
            if lever[axis] > 0.0 {
                rotation[axis] += 0.5 * m * l[axis] * l[axis] / lever[axis];
            }
        }
    }
    e.rotational = rotation.length();
    e.potential = pair_energy(particles, &members, physics);
    Clump { members, energies: e }
}

/// The pairwise gravitational energy of the gas particles `members` (global indices; negative),
/// with the gravity solver's softening as [`SinkPhysics`] describes it: the energy their
/// mutual forces derive from.
pub fn pair_energy(particles: &Particles, members: &[usize], physics: &SinkPhysics) -> f64 {
    let (Some(gas), domain) = (particles.gas.as_ref(), &particles.domain) else { return 0.0 };
    let support = SPLINE_SOFTENING_FACTOR * physics.softening;
    let gas_start = particles.range(Kind::Gas).start;
    let h_of = |i: usize| gas.smoothing_length[i - gas_start];
    let mut energy = 0.0;
    for (a, &j) in members.iter().enumerate() {
        for &k in &members[a + 1..] {
            let r2 = domain.separation(particles.positions[j], particles.positions[k]).length_squared();
            let (_, phi) = if physics.adaptive_softening {
                adaptive_interaction(particles.masses[k], r2, h_of(j), h_of(k))
            } else {
                softened_interaction(particles.masses[k], r2, support)
            };
            energy += physics.gravitational_constant * particles.masses[j] * phi;
        }
    }
    energy
}
