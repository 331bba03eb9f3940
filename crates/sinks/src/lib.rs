//! # treesph-sinks
//!
//! Owns sink particles (Bate, Bonnell & Price 1995, "BBP95"): point masses that replace gas
//! which has collapsed beyond what the simulation resolves, and that go on accreting the gas
//! falling into them. It runs as a [`SourceTerms`] after each step (at synchronised times, so
//! every particle is active there): first accretion onto the existing sinks, then at most one
//! new sink from the densest gas. With individual time steps it also acts at every sync point
//! inside a macro step ([`SourceTerms::at_sync`]), on the gas active there (a sink may be
//! mid-step: its opening velocity is set to predict its new velocity); it measures what each
//! absorption takes out of the energy itself ([`SinkParticles::absorption_energy`]) and lists
//! the active gas within a kernel support of what it absorbed, for the integrator to evaluate
//! again. It also limits the sinks' own time steps.
//!
//! It reads the particle store only (gas density, smoothing length, `∇·v`, internal energy or
//! pressure; the gravitational potential per unit mass; positions, velocities, masses) and must
//! not know about the hydro scheme, the tree, or the integrator. Gravity between sinks and gas
//! is the gravity crate's (`treesph_gravity::SinkGravity`, direct summation with the
//! softenings of this crate's [`SinkParams`], composed by the driver); this crate only takes
//! the softening function from it, to measure a clump's binding energy with the forces the
//! clump feels.
//!
//! ## Conventions
//! `h` is the kernel **support radius** here as everywhere in treesph. Phantom and BBP95 write
//! `h` for half of it (the cubic spline's support is `2h` there), so Phantom's "within `2h`" is
//! "within `h`" here and its `h ≤ h_acc / 2` is `h ≤ h_acc` here.
//!
//! ## Creation (BBP95 §2.2, in the order Phantom's `ptmass_create` applies the tests)
//! The candidate is the densest gas particle above `density_threshold` that lies farther than
//! `exclusion_radius` from every sink. Its clump is the gas within its `h` (itself included);
//! positions and velocities are taken relative to the candidate. It becomes a sink only if
//! 1. `∇·v ≤ 0` at the candidate ([`Refusal::Expanding`]);
//! 2. `h ≤ h_acc` ([`Refusal::WideKernel`]);
//! 3. every clump member is active ([`Refusal::InactiveNeighbours`]);
//! 4. `α = E_th / |E_pot| ≤ ½` ([`Refusal::Hot`]);
//! 5. `α + β ≤ 1`, `β = E_rot / |E_pot|` ([`Refusal::Rotating`]);
//! 6. the candidate's potential is the lowest of the clump ([`Refusal::NotPotentialMinimum`]);
//! 7. `E_kin + E_th + E_pot < 0` ([`Refusal::Unbound`]).
//!
//! With `unconditional_factor > 0` (Phantom's `f_crit_override`), a candidate denser than that
//! factor times the threshold skips the tests 1–7.
//!
//! `E_kin = ½ Σ m |Δv|²`; `E_rot = |(E_x, E_y, E_z)|` with `E_x = ½ Σ m (Δy Δv_z − Δz Δv_y)² /
//! (Δy² + Δz²)` and cyclically (the rotational energy about each axis through the candidate);
//! `E_th = Σ m u` when the equation of state evolves `u`, else `Σ m · 1.5 P/ρ` (Phantom's
//! choice for isothermal and barotropic gas); `E_pot` is the clump's own pairwise energy with
//! the gravity solver's softening. The whole clump is absorbed into the new sink.
//!
//! ## Accretion (BBP95 §2.3)
//! A gas particle inside `f_acc · h_acc` of a sink is accreted unconditionally; between
//! `f_acc · h_acc` and `h_acc` only if it is bound to the sink (`½|Δv|² − G M / r < 0`), more
//! bound to it than to any sink before it, and its specific angular momentum about the sink is
//! below `√(G M h_acc)` (it would not orbit outside `h_acc`). The sink takes the accreted mass,
//! moves to the centre of mass, takes the momentum, and keeps the angular momentum the gas had
//! about the new centre of mass as spin, so that mass, momentum and angular momentum are
//! conserved to round-off ([`SinkState::absorb`]).
//!
//! ## Merging (optional, Phantom's `r_merge_uncond` and `r_merge_cond`)
//! Before accretion, sinks closer than `merge_radius`, or closer than `merge_radius_bound` and
//! bound to each other, merge (closest pair first) into the heavier one, with the same
//! conservation; the energy a merger or an accretion takes out of the particles is the
//! driver's `removed_energy`.

mod accretion;
mod creation;
#[cfg(test)]
mod tests;

pub use accretion::{accretion_target, accretion_targets, SinkState};
pub use creation::{
    candidate, candidate_among, examine, measure_clump, pair_energy, Clump, ClumpEnergies, Refusal, SinkPhysics,
    ThermalEnergy,
};

use glam::DVec3;
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use treesph_core::{non_negative, positive, CoreError, FieldError, Kind, Particles, SourceTerms, SyncPoint, WorkLog};
use treesph_gravity::{adaptive_interaction, softened_interaction, SPLINE_SOFTENING_FACTOR};

fn default_inner_fraction() -> f64 {
    // Phantom's default f_acc.
    0.8
}
fn default_timestep_factor() -> f64 {
    // Phantom's sink step with the leapfrog: C_force × dtfacphi = 0.25 × 0.05.
    0.0125
}
fn yes() -> bool {
    true
}

/// Parameters of sink particles (the scene's `sinks` block).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SinkParams {
    /// Density above which gas may become a sink, ρ_crit (code units; Phantom's default is
    /// 10⁻¹⁰ g cm⁻³).
    pub density_threshold: f64,
    /// Accretion radius h_acc of new sinks (code length units).
    pub accretion_radius: f64,
    /// No sink forms within this distance of an existing one, r_crit (default: 2 h_acc, the
    /// smallest value Phantom accepts without a warning).
    #[serde(default)]
    pub exclusion_radius: Option<f64>,
    /// Gas inside `inner_fraction × h_acc` is accreted without tests, f_acc (default 0.8).
    #[serde(default = "default_inner_fraction")]
    pub inner_fraction: f64,
    /// A sink's step is at most `timestep_factor × √|φ| / |a|`, and so is a gas or
    /// collisionless particle's with the potential and acceleration due to the sinks alone
    /// (default 0.0125, Phantom's `C_force × dtfacphi`).
    #[serde(default = "default_timestep_factor")]
    pub timestep_factor: f64,
    /// Whether new sinks form (false: only sinks of the initial conditions accrete).
    #[serde(default = "yes")]
    pub create: bool,
    /// A candidate denser than this factor times `density_threshold` becomes a sink without
    /// the energy tests (Phantom's `f_crit_override`; default 0, never). For pressure-supported
    /// cores whose clump within `h` is far below a Jeans mass, so that α = E_th/|E_pot| ≫ ½
    /// however bound the core is on larger scales.
    #[serde(default)]
    pub unconditional_factor: f64,
    /// Plummer-equivalent softening of the gravity between a sink and a gas or collisionless
    /// particle (default: the gravity block's softening, so that gas feels a new sink as it
    /// felt the clump the sink replaced; Phantom's default is 0, with accretion checked every
    /// substep, where treesph checks it once per step of `max_step`).
    #[serde(default)]
    pub softening_gas: Option<f64>,
    /// Plummer-equivalent softening between two sinks (default 0, Newtonian, as in Phantom).
    #[serde(default)]
    pub softening_sinks: f64,
    /// Two sinks closer than this merge whatever their motion (Phantom's `r_merge_uncond`;
    /// default 0, never).
    #[serde(default)]
    pub merge_radius: f64,
    /// Two sinks closer than this merge if they are bound to each other (Phantom's
    /// `r_merge_cond`; default 0, never).
    #[serde(default)]
    pub merge_radius_bound: f64,
    /// With individual time steps, sinks accrete and form at every sync point, from the gas
    /// active there (default; Phantom likewise tests accretion at every
    /// step of the gas), instead of only at the macro steps' ends, where every particle is
    /// synchronised. Mergers happen at macro steps' ends either way. Runs across ranks need
    /// `false` for now.
    #[serde(default = "yes")]
    pub at_sync_points: bool,
}

impl SinkParams {
    /// r_crit, with its default.
    pub fn exclusion_radius(&self) -> f64 {
        self.exclusion_radius.unwrap_or(2.0 * self.accretion_radius)
    }

    /// Range checks; the error names the field.
    pub fn validate(&self) -> Result<(), FieldError> {
        positive("density_threshold", self.density_threshold)?;
        positive("accretion_radius", self.accretion_radius)?;
        if let Some(r) = self.exclusion_radius {
            non_negative("exclusion_radius", r)?;
        }
        positive("timestep_factor", self.timestep_factor)?;
        if let Some(e) = self.softening_gas {
            non_negative("softening_gas", e)?;
        }
        non_negative("softening_sinks", self.softening_sinks)?;
        non_negative("merge_radius", self.merge_radius)?;
        non_negative("unconditional_factor", self.unconditional_factor)?;
        non_negative("merge_radius_bound", self.merge_radius_bound)?;
        if !(self.inner_fraction > 0.0 && self.inner_fraction <= 1.0) {
            return Err(FieldError::new("inner_fraction", format!("must lie in (0, 1], got {}", self.inner_fraction)));
        }
        Ok(())
    }
}

/// What happened to a sink.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EventKind {
    /// It formed from a clump of gas.
    Created,
    /// It accreted gas.
    Accreted,
    /// It absorbed another sink (of this identifier).
    Merged(u64),
}

/// One sink event, for the end-of-run report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SinkEvent {
    /// Time of the event.
    pub time: f64,
    /// Identifier of the sink.
    pub id: u64,
    /// Gas particles it absorbed (0 for a merger).
    pub absorbed: usize,
    /// What happened.
    pub kind: EventKind,
}

/// Sink creation and accretion as a source term.
#[derive(Debug, Clone)]
pub struct SinkParticles {
    /// Parameters.
    pub params: SinkParams,
    /// What the energies are measured with.
    pub physics: SinkPhysics,
    /// Refusals per creation test, in [`Refusal::ALL`] order.
    pub refusals: [u64; Refusal::ALL.len()],
    /// Candidates closer than r_crit to a sink (not a refusal: they are never examined).
    pub excluded: u64,
    /// Sinks created without the energy tests (denser than `unconditional_factor ×
    /// density_threshold`).
    pub forced: u64,
    /// Creations and accretions, in order.
    pub events: Vec<SinkEvent>,
    /// Energy taken out of `K + U + W` at sync points inside macro steps, not yet handed to
    /// the driver ([`SourceTerms::take_removed_energy`]).
    removed_at_sync: f64,
    /// Position and smoothing length of each gas particle absorbed at the current sync point,
    /// to find the active gas whose forces included it.
    absorbed_at_sync: Vec<(DVec3, f64)>,
}

impl SinkParticles {
    /// Sinks with parameters `params`, energies measured with `physics`.
    pub fn new(params: SinkParams, physics: SinkPhysics) -> Self {
        Self {
            params,
            physics,
            refusals: [0; Refusal::ALL.len()],
            excluded: 0,
            forced: 0,
            events: Vec::new(),
            removed_at_sync: 0.0,
            absorbed_at_sync: Vec::new(),
        }
    }

    /// The refusal counts as a table (one line per test), for the end of a run.
    pub fn refusal_table(&self) -> String {
        let mut table = String::from("sink creation test             refusals\n");
        for (r, n) in Refusal::ALL.iter().zip(self.refusals) {
            table.push_str(&format!("{:<30} {n:>8}\n", r.describe()));
        }
        table.push_str(&format!("{:<30} {:>8}\n", "(within r_crit of a sink)", self.excluded));
        if self.params.unconditional_factor > 0.0 {
            table.push_str(&format!("{:<30} {:>8}\n", "(created without the tests)", self.forced));
        }
        table
    }

    /// Merges sinks closer than `merge_radius`, or than `merge_radius_bound` and bound to each
    /// other (`½ μ |Δv|² − G m₁ m₂ / r < 0`), closest pair first, until no pair qualifies: the
    /// heavier sink (the first in block order on a tie) absorbs the other's mass, momentum and
    /// spin, and their orbital angular momentum about the new centre of mass goes into the spin,
    /// so mass, momentum and angular momentum are conserved to round-off; the merged sink keeps
    /// the larger accretion radius. Returns how many sinks merged away.
    pub fn merge(&mut self, particles: &mut Particles, time: f64) -> usize {
        let reach = self.params.merge_radius.max(self.params.merge_radius_bound);
        let g = self.physics.gravitational_constant;
        let mut merged = 0;
        while reach > 0.0 && particles.count(Kind::Sink) > 1 {
            let sinks = particles.range(Kind::Sink);
            let mut closest: Option<(f64, usize, usize)> = None;
            for a in sinks.clone() {
                for b in a + 1..sinks.end {
                    let d = particles.domain.separation(particles.positions[b], particles.positions[a]);
                    let r = d.length();
                    let (ma, mb) = (particles.masses[a], particles.masses[b]);
                    let u = particles.velocities[b] - particles.velocities[a];
                    let bound = 0.5 * ma * mb / (ma + mb) * u.length_squared() - g * ma * mb / r < 0.0;
                    let qualifies = r < self.params.merge_radius || (r < self.params.merge_radius_bound && bound);
                    if qualifies && closest.is_none_or(|(best, _, _)| r < best) {
                        closest = Some((r, a, b));
                    }
                }
            }
            let Some((_, a, b)) = closest else { break };
            let (keeper, gone) = if particles.masses[b] > particles.masses[a] { (b, a) } else { (a, b) };
            let offset = sinks.start;
            let (gone_spin, gone_radius) = particles
                .sinks
                .as_ref()
                .map_or((DVec3::ZERO, 0.0), |s| (s.spin[gone - offset], s.accretion_radius[gone - offset]));
            let mut state = SinkState::of(particles, keeper).absorb(particles, &[gone]);
            state.spin += gone_spin;
            state.store(particles, keeper);
            if let Some(s) = &mut particles.sinks {
                let k = keeper - offset;
                s.accretion_radius[k] = s.accretion_radius[k].max(gone_radius);
            }
            let gone_id = particles.ids[gone];
            let mut keep = vec![true; particles.len()];
            keep[gone] = false;
            particles.retain(&keep);
            let keeper = if gone < keeper { keeper - 1 } else { keeper };
            self.events.push(SinkEvent {
                time,
                id: particles.ids[keeper],
                absorbed: 0,
                kind: EventKind::Merged(gone_id),
            });
            merged += 1;
        }
        merged
    }

    /// Accretes gas onto the existing sinks; returns how many gas particles were accreted.
    pub fn accrete(&mut self, particles: &mut Particles, time: f64) -> usize {
        let gas: Vec<usize> = particles.range(Kind::Gas).collect();
        self.accrete_among(particles, &gas, time, None).0
    }

    /// Accretes those of the gas particles `gas` (global indices) that the tests give to a
    /// sink. Returns how many were accreted and, at a sync point inside a macro step (`sync`),
    /// the energy the absorptions took out of `K + U + W` ([`SinkParticles::absorption_energy`];
    /// 0 otherwise, the driver measuring it). A sink that is synchronised takes the
    /// mass-weighted acceleration of what it holds ([`combined_acceleration`]); one that is
    /// mid-step keeps its acceleration less the pull of what it absorbs, `a`, and gets the
    /// opening velocity `v_½ = V − a (t − t_mid)` that predicts its new velocity `V`.
    fn accrete_among(
        &mut self,
        particles: &mut Particles,
        gas: &[usize],
        time: f64,
        sync: Option<&SyncPoint<'_>>,
    ) -> (usize, f64) {
        if particles.count(Kind::Sink) == 0 || gas.is_empty() {
            return (0, 0.0);
        }
        let (inner, g) = (self.params.inner_fraction, self.physics.gravitational_constant);
        let sinks = particles.range(Kind::Sink);
        let mut members: Vec<Vec<usize>> = vec![Vec::new(); sinks.len()];
        for &j in gas {
            if let Some(k) = accretion_target(particles, j, inner, g) {
                members[k].push(j);
            }
        }
        let mut keep = vec![true; particles.len()];
        let (mut accreted, mut energy) = (0, 0.0);
        for (k, list) in members.iter().enumerate().filter(|(_, l)| !l.is_empty()) {
            let s = sinks.start + k;
            if sync.is_some() {
                energy += self.absorption_energy(particles, Some(s), list);
                self.note_absorbed(particles, list);
            }
            // A sink mid-step was last evaluated at its step's start, against gas that has
            // moved since: mixing its acceleration with the gas's fresh ones would not cancel
            // their mutual pull. It keeps its own less the pull of what it absorbs (now
            // internal), and takes the opening velocity that predicts its new velocity with it.
            let mid_step = sync.and_then(|sync| {
                let state = particles.step_state.as_ref()?;
                (state.end[s] != sync.now).then(|| sync.since_mid_step(state, s))
            });
            let acceleration = combined_acceleration(particles, Some(s), list);
            let pull = self.pull_on(particles, s, list);
            let state = SinkState::of(particles, s).absorb(particles, list);
            state.store(particles, s);
            match (mid_step, &mut particles.step_state) {
                (Some(since_mid), Some(step_state)) => {
                    particles.accelerations[s] -= pull;
                    if let Some(g) = &mut particles.gravity {
                        g.acceleration[s] -= pull;
                    }
                    step_state.half_velocity[s] = state.velocity - since_mid * particles.accelerations[s];
                }
                _ => set_acceleration(particles, s, acceleration),
            }
            for &i in list {
                keep[i] = false;
            }
            accreted += list.len();
            self.events.push(SinkEvent { time, id: particles.ids[s], absorbed: list.len(), kind: EventKind::Accreted });
        }
        if accreted > 0 {
            particles.retain(&keep);
        }
        (accreted, energy)
    }

    /// The energy that absorbing the gas particles `members` into sink `sink` (`None`: into a
    /// new sink) takes out of `K + U + W`, what the driver would measure as the jump in the
    /// diagnostics across the event with every force re-evaluated: the kinetic energy of the
    /// members and the sink relative to their new centre of mass, the members' heat (`Σ m u`
    /// when the equation of state evolves `u`; with a barotropic one the driver's compression
    /// energy is not the sinks' to measure), the gravitational energy of the pairs that become
    /// internal to the sink (gas–gas with the gravity solver's softening, sink–gas with
    /// `softening_gas`), and the change of their pull on every other particle now that their
    /// mass sits at the sink ([`SinkParticles::external_energy_change`]).
    pub fn absorption_energy(&self, particles: &Particles, sink: Option<usize>, members: &[usize]) -> f64 {
        let Some(&first) = members.first() else { return 0.0 };
        let before = sink.map_or_else(|| SinkState::at(particles.positions[first]), |s| SinkState::of(particles, s));
        let after = before.absorb(particles, members);
        let mut kinetic = 0.5 * before.mass * (before.velocity - after.velocity).length_squared();
        let mut thermal = 0.0;
        let gas_start = particles.range(Kind::Gas).start;
        for &j in members {
            kinetic += 0.5 * particles.masses[j] * (particles.velocities[j] - after.velocity).length_squared();
            if let (ThermalEnergy::Specific, Some(gas)) = (self.physics.thermal, &particles.gas) {
                thermal += particles.masses[j] * gas.internal_energy[j - gas_start];
            }
        }
        let mut potential = pair_energy(particles, members, &self.physics);
        if let Some(s) = sink {
            let support = SPLINE_SOFTENING_FACTOR * self.sink_gas_softening();
            for &j in members {
                let r2 = particles.domain.separation(particles.positions[j], particles.positions[s]).length_squared();
                let (_, phi) = softened_interaction(particles.masses[j], r2, support);
                potential += self.physics.gravitational_constant * particles.masses[s] * phi;
            }
        }
        kinetic + thermal + potential + self.external_energy_change(particles, sink, members, &after)
    }

    /// Remembers where the gas particles `members`, about to be absorbed at a sync point, are
    /// and how far their kernels reach.
    fn note_absorbed(&mut self, particles: &Particles, members: &[usize]) {
        let gas_start = particles.range(Kind::Gas).start;
        let Some(gas) = &particles.gas else { return };
        self.absorbed_at_sync
            .extend(members.iter().map(|&j| (particles.positions[j], gas.smoothing_length[j - gas_start])));
    }

    /// The active particles (at tick `now`) whose last forces included a gas particle absorbed
    /// at this sync point: the gas within the larger of the two kernel supports of one (an SPH
    /// pair interacts if either kernel reaches), and the sinks, which absorbed them. The
    /// gravity of an absorbed particle on farther gas is left as evaluated: its mass moved by
    /// less than h_acc, into the sink.
    fn touched_by_absorption(&self, particles: &Particles, now: u64, touched: &mut Vec<u32>) {
        let (Some(state), Some(gas)) = (&particles.step_state, &particles.gas) else { return };
        if self.absorbed_at_sync.is_empty() {
            return;
        }
        let domain = &particles.domain;
        for i in particles.range(Kind::Gas).filter(|&i| state.end[i] == now) {
            let (x, h) = (particles.positions[i], gas.smoothing_length[i]);
            let reached = |&(y, h_j): &(DVec3, f64)| domain.separation(x, y).length_squared() < h.max(h_j).powi(2);
            if self.absorbed_at_sync.iter().any(reached) {
                touched.push(i as u32);
            }
        }
        touched.extend(particles.range(Kind::Sink).filter(|&s| state.end[s] == now).map(|s| s as u32));
    }

    /// The acceleration of sink `s` due to the particles `members` where they are now.
    fn pull_on(&self, particles: &Particles, s: usize, members: &[usize]) -> DVec3 {
        let support = SPLINE_SOFTENING_FACTOR * self.sink_gas_softening();
        let x = particles.positions[s];
        let pull: DVec3 = members
            .iter()
            .map(|&j| {
                let d = particles.domain.separation(particles.positions[j], x);
                softened_interaction(particles.masses[j], d.length_squared(), support).0 * d
            })
            .sum();
        self.physics.gravitational_constant * pull
    }

    /// Plummer-equivalent softening between a sink and a gas or collisionless particle.
    fn sink_gas_softening(&self) -> f64 {
        self.params.softening_gas.unwrap_or(self.physics.softening)
    }

    /// `W_before − W_after` of the pairs between the particles that stay outside and the
    /// absorbed ones (`members` and sink `sink`), which after the event are one sink `after`:
    /// each outside particle's energy in the field of the members and the sink where they
    /// were, less its energy in the field of the sink where it now is, with each pair's
    /// softening. A direct sum over every particle, O(N) per absorbed particle: where gas near
    /// a sink is accreted its neighbours are close, so this is not a small correction to leave
    /// out (a shell falling onto a sink: E + removed drifts by 1.7×10⁻³ of E₀ without it).
    /// Summed in particle order, so the result does not depend on the thread count.
    pub fn external_energy_change(
        &self,
        particles: &Particles,
        sink: Option<usize>,
        members: &[usize],
        after: &SinkState,
    ) -> f64 {
        let n = particles.len();
        let mut absorbed = vec![false; n];
        for &j in members.iter().chain(sink.iter()) {
            absorbed[j] = true;
        }
        let sinks_start = particles.range(Kind::Sink).start;
        let n_gas = particles.count(Kind::Gas);
        let smoothing = particles.gas.as_ref().map(|g| g.smoothing_length.as_slice()).unwrap_or_default();
        let adaptive = self.physics.adaptive_softening;
        let gas_support = SPLINE_SOFTENING_FACTOR * self.physics.softening;
        let other_support = SPLINE_SOFTENING_FACTOR * self.sink_gas_softening();
        let sink_support = SPLINE_SOFTENING_FACTOR * self.params.softening_sinks;
        let old_sink = sink.map(|s| (particles.positions[s], particles.masses[s]));
        let domain = &particles.domain;
        let (positions, masses) = (&particles.positions, &particles.masses);
        let terms: Vec<f64> = (0..n)
            .into_par_iter()
            .with_min_len(256)
            .map(|i| {
                if absorbed[i] {
                    return 0.0;
                }
                let x = positions[i];
                let r2 = |y: DVec3| domain.separation(y, x).length_squared();
                let is_sink = i >= sinks_start;
                let to_sink = if is_sink { sink_support } else { other_support };
                let mut before = 0.0;
                for &j in members {
                    before += if is_sink {
                        softened_interaction(masses[j], r2(positions[j]), other_support).1
                    } else if adaptive && i < n_gas {
                        adaptive_interaction(masses[j], r2(positions[j]), smoothing[i], smoothing[j]).1
                    } else {
                        softened_interaction(masses[j], r2(positions[j]), gas_support).1
                    };
                }
                if let Some((position, mass)) = old_sink {
                    before += softened_interaction(mass, r2(position), to_sink).1;
                }
                let now = softened_interaction(after.mass, r2(after.position), to_sink).1;
                masses[i] * (before - now)
            })
            .collect();
        self.physics.gravitational_constant * terms.iter().sum::<f64>()
    }

    /// Examines the candidate (if any) and turns its clump into a sink if it passes every test.
    /// `active` flags the particles active now (`None`: all of them). Returns whether a sink
    /// formed.
    pub fn create(&mut self, particles: &mut Particles, time: f64, active: Option<&[bool]>) -> bool {
        if !self.params.create || particles.count(Kind::Gas) == 0 || particles.gravity.is_none() {
            return false;
        }
        let Some(c) = candidate(particles, &self.params, &mut self.excluded) else { return false };
        self.form(particles, c, time, active, false).is_some()
    }

    /// Puts candidate `c` through the tests (or the override) and, if it passes, turns its
    /// clump into a sink that takes the clump's mass-weighted acceleration and gravity fields,
    /// its members' shortest last step and, when the integrator's state is lent, the tick at
    /// which their steps end. Returns `None` if refused, else the energy the absorption took
    /// out if `measure` (0 otherwise).
    fn form(
        &mut self,
        particles: &mut Particles,
        c: usize,
        time: f64,
        active: Option<&[bool]>,
        measure: bool,
    ) -> Option<f64> {
        let forced = self.params.unconditional_factor > 0.0
            && particles
                .gas
                .as_ref()
                .is_some_and(|g| g.density[c] > self.params.unconditional_factor * self.params.density_threshold);
        let clump = if forced {
            let clump = measure_clump(particles, c, &self.physics);
            if active.is_some_and(|active| clump.members.iter().any(|&j| !active[j])) {
                // Even without the tests, unsynchronised gas is not absorbed: it waits for a
                // sync point (at the latest the macro step's end) where it is active.
                self.refusals[Refusal::InactiveNeighbours as usize] += 1;
                return None;
            }
            self.forced += 1;
            clump
        } else {
            match examine(particles, c, &self.params, &self.physics, active) {
                Ok(clump) => clump,
                Err(refusal) => {
                    self.refusals[refusal as usize] += 1;
                    return None;
                }
            }
        };
        let members = &clump.members;
        let energy = if measure { self.absorption_energy(particles, None, members) } else { 0.0 };
        if measure {
            self.note_absorbed(particles, members);
        }
        let acceleration = combined_acceleration(particles, None, members);
        let last_step =
            members.iter().filter_map(|&j| particles.timesteps.get(j)).copied().fold(f64::INFINITY, f64::min);
        let tick = particles.step_state.as_ref().map(|s| s.end[c]);
        let state = SinkState::at(particles.positions[c]).absorb(particles, members);
        let id = particles.unused_id();
        let mut keep = vec![true; particles.len()];
        for &i in members {
            keep[i] = false;
        }
        particles.retain(&keep);
        let s = particles.push_sink(
            id,
            state.position,
            state.velocity,
            state.mass,
            self.params.accretion_radius,
            state.spin,
        );
        set_acceleration(particles, s, acceleration);
        if let Some(step) = particles.timesteps.get_mut(s) {
            *step = last_step;
        }
        if let (Some(tick), Some(step_state)) = (tick, &mut particles.step_state) {
            step_state.begin[s] = tick;
            step_state.end[s] = tick;
            step_state.half_velocity[s] = state.velocity;
        }
        self.events.push(SinkEvent { time, id, absorbed: members.len(), kind: EventKind::Created });
        Some(energy)
    }
}

/// Accelerations (total and self-gravity) and potential of a sink and the particles it absorbs,
/// `(a, a_grav, φ)`.
type AccelerationFields = (DVec3, DVec3, f64);

/// The mass-weighted mean of the accelerations and potentials of sink `sink` (if any) and of
/// the particles `members`, all evaluated at the same time: the total force on what the sink
/// holds after absorbing them (their mutual forces cancel in the sum), so that the sink's next
/// kick, taken before its next force evaluation, conserves momentum.
fn combined_acceleration(particles: &Particles, sink: Option<usize>, members: &[usize]) -> AccelerationFields {
    let (mut mass, mut total, mut gravity, mut potential) = (0.0, DVec3::ZERO, DVec3::ZERO, 0.0);
    for i in sink.into_iter().chain(members.iter().copied()) {
        let m = particles.masses[i];
        mass += m;
        total += m * particles.accelerations[i];
        if let Some(g) = &particles.gravity {
            gravity += m * g.acceleration[i];
            potential += m * g.potential[i];
        }
    }
    if mass > 0.0 {
        (total / mass, gravity / mass, potential / mass)
    } else {
        (DVec3::ZERO, DVec3::ZERO, 0.0)
    }
}

/// Stores [`combined_acceleration`]'s fields at particle `i`.
fn set_acceleration(particles: &mut Particles, i: usize, (total, gravity, potential): AccelerationFields) {
    particles.accelerations[i] = total;
    if let Some(g) = &mut particles.gravity {
        g.acceleration[i] = gravity;
        g.potential[i] = potential;
    }
}

impl SourceTerms for SinkParticles {
    fn name(&self) -> &str {
        "sink particles"
    }

    fn limit_timesteps(&self, particles: &Particles, limits: &mut [f64]) {
        // dt ≤ C √|φ| / |a| for each sink (Phantom's `dtsinksink`): a fraction of the time in
        // which the acceleration changes the velocity by the local escape speed's order.
        let Some(gravity) = &particles.gravity else { return };
        let sinks = particles.range(Kind::Sink);
        for i in sinks.clone() {
            let a = particles.accelerations[i].length();
            let phi = gravity.potential[i].abs();
            if a > 0.0 && phi > 0.0 {
                limits[i] = limits[i].min(self.params.timestep_factor * phi.sqrt() / a);
            }
        }
        // Every sink takes the shortest sink step (Phantom integrates its sinks together): with
        // individual steps a sink on a shorter bin than its partner would feel their pair force
        // more often than the partner, and the pair's momentum would drift by far more than
        // round-off (13 % of Σ m|v| over 10 orbits of an eccentric binary of mass ratio 100).
        let shortest = limits[sinks.clone()].iter().copied().fold(f64::INFINITY, f64::min);
        limits[sinks].iter_mut().for_each(|dt| *dt = shortest);
    }

    fn after_step(&mut self, particles: &mut Particles, time: f64, _work: &mut WorkLog) -> Result<bool, CoreError> {
        let merged = self.merge(particles, time);
        let accreted = self.accrete(particles, time);
        // At the end of a (macro) step every particle is synchronised, hence active.
        let created = self.create(particles, time, None);
        let changed = merged > 0 || accreted > 0 || created;
        if changed {
            particles.validate()?;
        }
        Ok(changed)
    }

    fn at_sync(
        &mut self,
        particles: &mut Particles,
        sync: &SyncPoint<'_>,
        reevaluate: &mut Vec<u32>,
        _work: &mut WorkLog,
    ) -> Result<bool, CoreError> {
        if !self.params.at_sync_points || particles.step_state.is_none() {
            return Ok(false);
        }
        self.absorbed_at_sync.clear();
        // The active gas (the gas block is first). Only synchronised gas is absorbed: its
        // velocity is the leapfrog's own, not a prediction; a sink may be mid-step.
        let n_gas = particles.count(Kind::Gas);
        let gas: Vec<usize> = sync.active.iter().map(|&i| i as usize).take_while(|&i| i < n_gas).collect();
        if gas.is_empty() {
            return Ok(false);
        }
        let (accreted, energy) = self.accrete_among(particles, &gas, sync.time, Some(sync));
        self.removed_at_sync += energy;
        let mut created = false;
        if self.params.create && particles.gravity.is_some() && particles.count(Kind::Gas) > 0 {
            // Accretion shifted the indices: the active set is read again from the state.
            let state = particles.step_state.as_ref().expect("the state lent by the integrator");
            let gas = (0..particles.count(Kind::Gas)).filter(|&i| state.end[i] == sync.now);
            if let Some(c) = candidate_among(particles, &self.params, &mut self.excluded, gas) {
                let flags: Vec<bool> = state.end.iter().map(|&end| end == sync.now).collect();
                if let Some(energy) = self.form(particles, c, sync.time, Some(&flags), true) {
                    self.removed_at_sync += energy;
                    created = true;
                }
            }
        }
        let changed = accreted > 0 || created;
        if changed {
            particles.validate()?;
            self.touched_by_absorption(particles, sync.now, reevaluate);
        }
        Ok(changed)
    }

    fn take_removed_energy(&mut self) -> f64 {
        std::mem::take(&mut self.removed_at_sync)
    }

    fn as_any(&self) -> Option<&dyn std::any::Any> {
        Some(self)
    }

    fn summary(&self) -> Option<String> {
        let created = self.events.iter().filter(|e| e.kind == EventKind::Created).count();
        let accreted: usize = self.events.iter().filter(|e| e.kind == EventKind::Accreted).map(|e| e.absorbed).sum();
        let merged = self.events.iter().filter(|e| matches!(e.kind, EventKind::Merged(_))).count();
        Some(format!(
            "sinks: {created} created, {accreted} gas particles accreted after creation, {merged} mergers\n{}",
            self.refusal_table()
        ))
    }
}
