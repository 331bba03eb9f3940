//! A gravity-only leapfrog over ranks: the distributed pieces composed into a run.

use crate::exchange::exchange_particles;
use glam::DVec3;
use treesph_core::comm::{Collectives, Communicator};
use treesph_core::{CoreError, GravityFields, Particles};
use treesph_gravity::{add_gravity_distributed, GravityParams};
use treesph_octree::{Octree, TopTree, TopTreeConfig, TreeConfig};

/// What one force evaluation of a [`GravityRun`] did on this rank.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepReport {
    /// Particles this rank holds after the exchange.
    pub particles: usize,
    /// Their gravity interactions.
    pub interactions: u64,
    /// Bytes this rank sent to other ranks during the evaluation (exchange, tree, walks).
    pub bytes_sent: u64,
    /// Load imbalance of the decomposition: the largest rank's cost over the mean, from the
    /// costs measured at the previous evaluation.
    pub imbalance: f64,
}

/// Collisionless particles under self-gravity, integrated by a kick-drift-kick leapfrog with a
/// fixed global step, on any number of ranks. Every evaluation decomposes the particles
/// (balanced by each particle's interactions in the previous one), exchanges them, builds the
/// distributed tree and walks it, as GADGET-4 does at each domain decomposition.
pub struct GravityRun<'c, C: Communicator + ?Sized> {
    comm: &'c C,
    /// This rank's particles.
    pub particles: Particles,
    /// Gravity parameters (Barnes–Hut).
    pub params: GravityParams,
    /// Top-tree refinement.
    pub top_config: TopTreeConfig,
    /// Time.
    pub time: f64,
    /// Each particle's interactions in the last evaluation (1 before the first).
    costs: Vec<f64>,
}

impl<'c, C: Communicator + ?Sized> GravityRun<'c, C> {
    /// A run over this rank's share of the particles (any share: the first evaluation moves
    /// them to their owners), with accelerations evaluated at once. Collective.
    pub fn new(comm: &'c C, mut particles: Particles, params: GravityParams) -> Result<(Self, StepReport), CoreError> {
        params.validate().map_err(|e| CoreError::from(e.within("gravity")))?;
        let n = particles.len();
        particles.gravity.get_or_insert_with(|| GravityFields::new(n));
        let costs = vec![1.0; particles.len()];
        let top_config = TopTreeConfig { min_split: params.group_size.max(params.leaf_size), leaves_per_rank: 16 };
        let mut run = Self { comm, particles, params, top_config, time: 0.0, costs };
        let report = run.evaluate()?;
        Ok((run, report))
    }

    /// Decomposes, exchanges and evaluates self-gravity at the current positions. Collective.
    pub fn evaluate(&mut self) -> Result<StepReport, CoreError> {
        let sent_before = self.comm.bytes_sent();
        let top = TopTree::build(self.comm, &self.particles.positions, &self.costs, self.top_config)?;
        let particles = std::mem::take(&mut self.particles);
        let mut particles = exchange_particles(self.comm, particles, &top)?;
        let config = TreeConfig { leaf_size: self.params.leaf_size, multipoles: true };
        let tree = Octree::build_distributed(self.comm, &top, &particles.positions, Some(&particles.masses), config)?;
        let n = particles.len();
        let (mut acceleration, mut potential) = (vec![DVec3::ZERO; n], vec![0.0; n]);
        let gravity = particles.gravity.get_or_insert_with(|| GravityFields::new(n));
        let interactions = add_gravity_distributed(
            self.comm,
            &tree,
            &self.params,
            treesph_core::Targets::All,
            None,
            &mut acceleration,
            &mut potential,
        );
        gravity.acceleration.clone_from(&acceleration);
        gravity.potential = potential;
        particles.accelerations = acceleration;
        self.costs = interactions.iter().map(|&c| c as f64).collect();
        self.particles = particles;
        Ok(StepReport {
            particles: n,
            interactions: interactions.iter().sum(),
            bytes_sent: self.comm.bytes_sent() - sent_before,
            imbalance: top.imbalance(),
        })
    }

    /// One kick-drift-kick step of `dt`. Collective.
    pub fn step(&mut self, dt: f64) -> Result<StepReport, CoreError> {
        self.kick(0.5 * dt);
        for (x, v) in self.particles.positions.iter_mut().zip(&self.particles.velocities) {
            *x += dt * *v;
        }
        let report = self.evaluate()?;
        self.kick(0.5 * dt);
        self.time += dt;
        Ok(report)
    }

    fn kick(&mut self, dt: f64) {
        for (v, a) in self.particles.velocities.iter_mut().zip(&self.particles.accelerations) {
            *v += dt * *a;
        }
    }

    /// Kinetic energy, potential energy `½ Σ m φ`, total momentum and particle count over all
    /// ranks (reduced in rank order: the same bits on every rank). Collective.
    pub fn totals(&self) -> (f64, f64, DVec3, u64) {
        let p = &self.particles;
        let potential = p.gravity.as_ref().map_or(&[][..], |g| g.potential.as_slice());
        let mut local = [0.0; 5];
        for i in 0..p.len() {
            local[0] += 0.5 * p.masses[i] * p.velocities[i].length_squared();
            local[1] += 0.5 * p.masses[i] * potential.get(i).copied().unwrap_or(0.0);
            let momentum = p.masses[i] * p.velocities[i];
            local[2] += momentum.x;
            local[3] += momentum.y;
            local[4] += momentum.z;
        }
        let total = self.comm.sum_f64(&local);
        let count = self.comm.sum_u64(&[p.len() as u64])[0];
        (total[0], total[1], DVec3::new(total[2], total[3], total[4]), count)
    }
}
