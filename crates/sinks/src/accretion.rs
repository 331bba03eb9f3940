//! Accretion onto sinks and the conserving update of a sink's state (BBP95 §2.3).

use glam::DVec3;
use treesph_core::{Kind, Particles};

/// A sink's mass, position, velocity and spin (angular momentum about its own centre of mass).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SinkState {
    /// Mass.
    pub mass: f64,
    /// Position (the centre of mass of what it holds).
    pub position: DVec3,
    /// Velocity.
    pub velocity: DVec3,
    /// Spin.
    pub spin: DVec3,
}

impl SinkState {
    /// An empty sink at `position` (the start of a creation).
    pub fn at(position: DVec3) -> Self {
        Self { mass: 0.0, position, velocity: DVec3::ZERO, spin: DVec3::ZERO }
    }

    /// The state of the sink at global index `i`.
    pub fn of(particles: &Particles, i: usize) -> Self {
        let k = i - particles.range(Kind::Sink).start;
        let spin = particles.sinks.as_ref().map_or(DVec3::ZERO, |s| s.spin[k]);
        Self { mass: particles.masses[i], position: particles.positions[i], velocity: particles.velocities[i], spin }
    }

    /// Writes the state back to the sink at global index `i`, adding the mass gained to its
    /// accreted mass.
    pub fn store(&self, particles: &mut Particles, i: usize) {
        let k = i - particles.range(Kind::Sink).start;
        let gained = self.mass - particles.masses[i];
        particles.masses[i] = self.mass;
        particles.positions[i] = self.position;
        particles.velocities[i] = self.velocity;
        if let Some(s) = &mut particles.sinks {
            s.spin[k] = self.spin;
            s.accreted_mass[k] += gained;
        }
    }

    /// The state after absorbing particles `members` (their fields are not touched).
    ///
    /// With `d_j` the member's separation from the old position `R` (minimum image),
    /// `M' = M + Σ m_j`, `R' = R + ΔR` with `ΔR = Σ m_j d_j / M'`, `V' = (M V + Σ m_j v_j) / M'`
    /// and `S' = S + Σ m_j d_j × v_j − M' ΔR × V'`. The total angular momentum about the origin,
    /// `M R×V + S + Σ m_j x_j×v_j`, equals `M' R'×V' + S'` exactly in exact arithmetic; working
    /// with separations from `R` keeps the round-off at the scale of the sink, not of `R`.
    pub fn absorb(self, particles: &Particles, members: &[usize]) -> Self {
        let domain = &particles.domain;
        let mut mass = self.mass;
        let mut moment = DVec3::ZERO;
        let mut momentum = self.mass * self.velocity;
        let mut angular = DVec3::ZERO;
        for &j in members {
            let m = particles.masses[j];
            let d = domain.separation(particles.positions[j], self.position);
            let v = particles.velocities[j];
            mass += m;
            moment += m * d;
            momentum += m * v;
            angular += m * d.cross(v);
        }
        let shift = moment / mass;
        let velocity = momentum / mass;
        Self {
            mass,
            position: domain.wrap(self.position + shift),
            velocity,
            spin: self.spin + angular - mass * shift.cross(velocity),
        }
    }
}

/// For each gas particle (by index in the gas block), the sink (by index in the sink block)
/// that accretes it now, if any: inside `inner_fraction × h_acc` unconditionally (the first such
/// sink), otherwise inside `h_acc` if bound, most bound to this sink, and with specific angular
/// momentum below `√(G M h_acc)` (BBP95 §2.3; the sinks' current state, in block order).
pub fn accretion_targets(
    particles: &Particles,
    inner_fraction: f64,
    gravitational_constant: f64,
) -> Vec<Option<usize>> {
    particles.range(Kind::Gas).map(|j| accretion_target(particles, j, inner_fraction, gravitational_constant)).collect()
}

/// The sink (by index in the sink block) that accretes gas particle `j` now, if any, by the
/// tests of [`accretion_targets`].
pub fn accretion_target(
    particles: &Particles,
    j: usize,
    inner_fraction: f64,
    gravitational_constant: f64,
) -> Option<usize> {
    let sinks = particles.range(Kind::Sink);
    let radii = particles.sinks.as_ref().map(|s| s.accretion_radius.as_slice()).unwrap_or_default();
    let domain = &particles.domain;
    let mut best: Option<usize> = None;
    let mut best_energy = f64::INFINITY;
    for (k, s) in sinks.clone().enumerate() {
        let h_acc = radii[k];
        let d = domain.separation(particles.positions[j], particles.positions[s]);
        let r2 = d.length_squared();
        if r2 >= h_acc * h_acc {
            continue;
        }
        if r2 < (inner_fraction * h_acc).powi(2) {
            return Some(k);
        }
        let u = particles.velocities[j] - particles.velocities[s];
        let gm = gravitational_constant * particles.masses[s];
        let energy = 0.5 * u.length_squared() - gm / r2.sqrt();
        if energy < 0.0 && energy < best_energy {
            best_energy = energy;
            // Phantom clears the choice when the most bound sink so far fails the
            // angular-momentum test, rather than keeping an earlier, less bound one.
            best = (d.cross(u).length_squared() < gm * h_acc).then_some(k);
        }
    }
    best
}
