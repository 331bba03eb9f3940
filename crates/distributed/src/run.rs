//! A run over ranks: self-gravity and SPH on a global kick-drift-kick step, the distributed
//! pieces composed.

use crate::exchange::exchange_particles;
use crate::halo::{all_within_guess, exchange_density_fields, gather_first_layer, gather_halo, is_active, Halo};
use glam::DVec3;
use std::time::Instant;
use treesph_core::comm::{bytes_to_f64s, f64s_to_bytes, Collectives, Communicator};
use treesph_core::{
    limit_by_softening, CoreError, Counter, ForceModel, GravityFields, HydroInput, HydroScheme, Kind, Module,
    Particles, Targets, WorkLog,
};
use treesph_gravity::{
    add_gravity_distributed, limit_gravity_timesteps, ExternalPotential, GravityParams, Opening,
    SPLINE_SOFTENING_FACTOR,
};
use treesph_integrators::{HierarchicalLeapfrog, MacroStep};
use treesph_octree::{morton_order_in_blocks, Octree, TopTree, TopTreeConfig, TreeConfig};

/// What one force evaluation of a [`DistributedRun`] did on this rank.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepReport {
    /// Particles this rank holds after the exchange.
    pub particles: usize,
    /// Ghost gas particles it imported (both layers).
    pub ghosts: usize,
    /// Gravity interactions of its particles.
    pub interactions: u64,
    /// Bytes this rank sent to other ranks during the evaluation (exchange, tree, walks, halo).
    pub bytes_sent: u64,
    /// Of these, the gravity tree's top-leaf summaries and the walks' exports and answers.
    pub bytes_gravity: u64,
    /// Of these, the ghosts of both layers and the smoothing-length checks.
    pub bytes_hydro: u64,
    /// Load imbalance the decomposition aimed at: the largest rank's cost over the mean, from
    /// the costs measured at the previous evaluation.
    pub imbalance: f64,
    /// Load imbalance this evaluation had: the largest rank's work (gravity interactions plus
    /// SPH neighbours) over the mean.
    pub measured_imbalance: f64,
}

/// The totals of a run over all ranks, reduced in rank order (the same bits on every rank).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Totals {
    /// Kinetic energy.
    pub kinetic: f64,
    /// Potential energy: self-gravity's `½ Σ m φ` plus the external potential's `Σ m φ_ext`.
    pub potential: f64,
    /// Thermal energy `Σ m u` (for an EOS without an energy equation, the hydro scheme's
    /// compression energy, as the serial driver counts it).
    pub thermal: f64,
    /// Momentum.
    pub momentum: DVec3,
    /// Σ m x × v (about the origin).
    pub angular_momentum: DVec3,
    /// Mass.
    pub mass: f64,
    /// Particles.
    pub count: u64,
}

/// Particles under self-gravity and (for gas) SPH, integrated by the kick-drift-kick leapfrog
/// of `treesph-integrators` (the same operations in the same order: half kick, drift, the
/// internal-energy limiter, the hydro scheme's prediction, full-step prediction of `v` and `u`
/// for the forces, closing kick) with a global step ([`DistributedRun::step`]), or by its
/// hierarchical integrator on individual time steps ([`DistributedRun::macro_step`]), on any
/// number of ranks, optionally in an external potential, with gravity's softening fixed or
/// adaptive (`GravityParams::adaptive_softening`: the SPH loops then run before gravity, whose
/// supports are the gas's new smoothing lengths; the hydro scheme must be made with the
/// softening's correction, `HydroParams::adaptive_softening_gravity`). Every evaluation
/// builds the top tree of the current positions; the ranks keep their key ranges of the Morton
/// curve while the load imbalance stays within [`DistributedRun::repartition_threshold`], and
/// are rebalanced by each particle's work in the previous evaluation (gravity interactions plus
/// SPH neighbours) when it does not. The particles are exchanged to their owners, the
/// distributed gravity tree is built and walked, and the hydro scheme runs on the rank's gas
/// with imported ghosts.
pub struct DistributedRun<'c, C: Communicator + ?Sized> {
    comm: &'c C,
    /// This rank's particles.
    pub particles: Particles,
    /// Self-gravity (Barnes–Hut), if any.
    pub gravity: Option<GravityParams>,
    /// A fixed external potential, if any (set with [`DistributedRun::set_external_potential`]).
    external: Option<ExternalPotential>,
    hydro: Option<Box<dyn HydroScheme>>,
    /// Top-tree refinement.
    pub top_config: TopTreeConfig,
    /// Repartition when the load imbalance (largest rank's work over the mean, from the last
    /// evaluation) exceeds `1 + repartition_threshold`; until then each rank keeps its key
    /// range of the curve (GADGET-4 and SWIFT repartition on such a threshold). 0: balance at
    /// every step.
    pub repartition_threshold: f64,
    /// The key boundaries between the ranks in force (empty before the first decomposition).
    boundaries: Vec<u64>,
    /// Decompositions that rebalanced the ranks.
    pub repartitions: u64,
    /// Largest step.
    pub max_step: f64,
    /// Time.
    pub time: f64,
    /// Each particle's work in the last evaluation (1 before the first).
    costs: Vec<f64>,
    /// This rank's work log: tree builds, gravity, the SPH loops, the integration, and the
    /// counters of the serial driver's work table.
    pub(crate) work: WorkLog,
    /// Wall time this rank spent moving particles between ranks and importing ghosts
    /// (exchange, decomposition and halo; the gravity walk's exports are in its gravity time).
    communication: std::time::Duration,
    /// The integrator of [`DistributedRun::macro_step`] (its buffers, kept between macro steps).
    integrator: HierarchicalLeapfrog,
    /// Whether [`DistributedRun::macro_step`] applies the neighbour timestep limiter.
    limiter: bool,
    /// With the limiter on: the gas and ghosts of the last evaluation (or of the macro step's
    /// start), which the limiter walks at the sync point that follows.
    limiter_halo: Option<Halo>,
    /// Sink particles, if the run has them ([`DistributedRun::set_sinks`]).
    pub(crate) sinks: Option<crate::sinks::RankSinks>,
}

impl<'c, C: Communicator + ?Sized> DistributedRun<'c, C> {
    /// A run over this rank's share of the particles (any share: the first evaluation moves
    /// them to their owners), with forces evaluated at once (twice with a relative opening
    /// criterion, as the serial driver does, so that the second has a previous acceleration).
    /// Collective.
    pub fn new(
        comm: &'c C,
        particles: Particles,
        gravity: Option<GravityParams>,
        hydro: Option<Box<dyn HydroScheme>>,
        max_step: f64,
    ) -> Result<(Self, StepReport), CoreError> {
        Self::with_decomposition(comm, particles, gravity, hydro, max_step, 16, 0.1)
    }

    /// As [`DistributedRun::new`], with `leaves_per_rank` top-tree leaves aimed at per rank
    /// and the [`DistributedRun::repartition_threshold`]. Collective.
    pub fn with_decomposition(
        comm: &'c C,
        mut particles: Particles,
        gravity: Option<GravityParams>,
        hydro: Option<Box<dyn HydroScheme>>,
        max_step: f64,
        leaves_per_rank: usize,
        repartition_threshold: f64,
    ) -> Result<(Self, StepReport), CoreError> {
        if let Some(params) = &gravity {
            params.validate().map_err(|e| CoreError::from(e.within("gravity")))?;
            let n = particles.len();
            particles.gravity.get_or_insert_with(|| GravityFields::new(n));
        }
        if particles.count(Kind::Gas) > 0 && hydro.is_none() {
            return Err(CoreError::InvalidInput("gas particles need a hydro scheme".into()));
        }
        if !(max_step.is_finite() && max_step > 0.0) {
            return Err(CoreError::InvalidInput(format!("max_step {max_step} must be positive and finite")));
        }
        particles.validate()?;
        let min_split = gravity.map_or(1, |g| g.group_size.max(g.leaf_size));
        let costs = vec![1.0; particles.len()];
        let mut run = Self {
            comm,
            particles,
            gravity,
            hydro,
            top_config: TopTreeConfig { min_split, leaves_per_rank: leaves_per_rank.max(1) },
            repartition_threshold,
            boundaries: Vec::new(),
            repartitions: 0,
            max_step,
            time: 0.0,
            costs,
            work: WorkLog::default(),
            communication: std::time::Duration::ZERO,
            integrator: HierarchicalLeapfrog::new(false),
            limiter: false,
            limiter_halo: None,
            external: None,
            sinks: None,
        };
        if let Some(gas) = &mut run.particles.gas {
            gas.evaluation_interval.fill(0.0);
        }
        let report = run.evaluate_afresh()?;
        // One evaluation's particle-updates, as the serial driver counts its first evaluation
        // (whose gravity it also takes twice with a relative criterion).
        run.work.count(Counter::ParticleUpdates, run.particles.len() as u64);
        Ok((run, report))
    }

    /// The communicator the run is on.
    pub fn comm(&self) -> &'c C {
        self.comm
    }

    /// What a checkpoint keeps of this rank.
    pub(crate) fn state(&self) -> crate::checkpoint::RankState {
        crate::checkpoint::RankState {
            rank: self.comm.rank() as u32,
            ranks: self.comm.size() as u32,
            time: self.time,
            particles: self.particles.clone(),
            costs: self.costs.clone(),
            boundaries: self.boundaries.clone(),
            repartitions: self.repartitions,
        }
    }

    /// A run continuing from a checkpoint's state, without evaluating (the particles hold the
    /// last evaluation's rates).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn from_state(
        comm: &'c C,
        state: crate::checkpoint::RankState,
        gravity: Option<GravityParams>,
        hydro: Option<Box<dyn HydroScheme>>,
        max_step: f64,
        leaves_per_rank: usize,
        repartition_threshold: f64,
    ) -> Result<Self, CoreError> {
        if let Some(params) = &gravity {
            params.validate().map_err(|e| CoreError::from(e.within("gravity")))?;
        }
        if state.particles.count(Kind::Gas) > 0 && hydro.is_none() {
            return Err(CoreError::InvalidInput("gas particles need a hydro scheme".into()));
        }
        if state.costs.len() != state.particles.len() {
            return Err(CoreError::InvalidInput("a checkpoint with one cost per particle".into()));
        }
        state.particles.validate()?;
        let min_split = gravity.map_or(1, |g| g.group_size.max(g.leaf_size));
        Ok(Self {
            comm,
            particles: state.particles,
            gravity,
            hydro,
            top_config: TopTreeConfig { min_split, leaves_per_rank: leaves_per_rank.max(1) },
            repartition_threshold,
            boundaries: state.boundaries,
            repartitions: state.repartitions,
            max_step,
            time: state.time,
            costs: state.costs,
            work: WorkLog::default(),
            communication: std::time::Duration::ZERO,
            integrator: HierarchicalLeapfrog::new(false),
            limiter: false,
            limiter_halo: None,
            external: None,
            sinks: None,
        })
    }

    /// Forces of the current state from scratch, as a new run evaluates them: the gravity
    /// fields zeroed (so a relative opening criterion falls back to the geometric one), then a
    /// decomposition and an evaluation, twice with a relative criterion (decomposed again,
    /// balanced by the first evaluation's measured work), as the serial driver evaluates a new
    /// or changed particle set. Collective.
    pub(crate) fn evaluate_afresh(&mut self) -> Result<StepReport, CoreError> {
        if self.gravity.is_some() {
            self.particles.gravity = Some(GravityFields::new(self.particles.len()));
        }
        self.limiter_halo = None;
        let mut report = self.decompose_and_evaluate()?;
        if matches!(self.gravity, Some(GravityParams { opening: Opening::Relative { .. }, .. })) {
            report = self.decompose_and_evaluate()?;
        }
        Ok(report)
    }

    /// Decomposes and exchanges at the current positions, then evaluates the forces.
    fn decompose_and_evaluate(&mut self) -> Result<StepReport, CoreError> {
        let sent_before = self.comm.bytes_sent();
        let top = self.redistribute()?;
        let mut report = self.evaluate(&top)?;
        report.bytes_sent = self.comm.bytes_sent() - sent_before;
        Ok(report)
    }

    /// Builds the top tree of the current positions, balanced by the last measured work, and
    /// moves every particle to its owner under it. Collective.
    fn redistribute(&mut self) -> Result<TopTree, CoreError> {
        let particles = std::mem::take(&mut self.particles);
        let (particles, top) = self.move_to_owners(particles, true)?;
        self.particles = particles;
        Ok(top)
    }

    /// Builds the top tree of `particles`' current positions and moves every particle to its
    /// owner under it: with `rebalance`, by the last measured work (repartitioning when the
    /// ranks' current ranges are out of balance by more than the threshold); without, on the
    /// ranks' current key ranges (inside a macro step of individual steps, where the costs of
    /// a whole macro step are not yet known). Collective.
    fn move_to_owners(&mut self, particles: Particles, rebalance: bool) -> Result<(Particles, TopTree), CoreError> {
        let start = Instant::now();
        let unit;
        let costs = if rebalance && self.costs.len() == particles.len() {
            &self.costs
        } else {
            unit = vec![1.0; particles.len()];
            &unit
        };
        let split = self.tree_particles(&particles);
        let mut top = TopTree::build(self.comm, &particles.positions[..split], &costs[..split], self.top_config)?;
        if self.boundaries.len() + 1 == self.comm.size() {
            // The cost-balanced assignment `build` made, unless the ranks' current ranges
            // are balanced within the threshold.
            let balanced = top.clone();
            top.assign_by_boundaries(&self.boundaries);
            if rebalance && top.imbalance() > 1.0 + self.repartition_threshold {
                top = balanced;
                self.repartitions += 1;
            }
        } else {
            self.repartitions += 1;
        }
        self.boundaries = top.boundaries();
        let mut particles = exchange_particles(self.comm, particles, &top, self.sinks.is_some())?;
        // Each kind block in Morton order, as the serial driver keeps it: the SPH loops run in
        // index order and read their neighbours' fields by index (unsorted, the hydro loops
        // took 2.3 times as long on the random Evrard sample).
        let order = morton_order_in_blocks(&particles.positions, &particles.counts());
        particles.reorder(&order);
        self.communication += start.elapsed();
        Ok((particles, top))
    }

    /// Forces at the current state for every particle, already on its owner under `top`.
    fn evaluate(&mut self, top: &TopTree) -> Result<StepReport, CoreError> {
        let mut particles = std::mem::take(&mut self.particles);
        let mut work = std::mem::take(&mut self.work);
        let report = self.evaluate_on(&mut particles, top, Targets::All, None, &mut work);
        self.particles = particles;
        self.work = work;
        report
    }

    /// Forces at the current state for the `targets` of `particles` (on their owners under
    /// `top`); every particle on every rank is a source and a neighbour. With individual steps
    /// `now` is the sync point's tick: a ghost is then a density target only if its step ends
    /// now (`Particles::step_state`), and the other ghosts show the fields their owner
    /// predicted, as inactive neighbours do on one rank. Writes accelerations, gravity and gas
    /// fields at the targets only. Collective.
    fn evaluate_on(
        &mut self,
        particles: &mut Particles,
        top: &TopTree,
        targets: Targets<'_>,
        now: Option<u64>,
        work: &mut WorkLog,
    ) -> Result<StepReport, CoreError> {
        let sent_before = self.comm.bytes_sent();
        let n = particles.len();
        targets.validate(n)?;
        let target_count = targets.len(n);
        let mut total = vec![DVec3::ZERO; n];
        let mut costs = vec![0.0; n];
        if let Some(field) = self.external {
            let start = Instant::now();
            let gravity = particles.gravity.get_or_insert_with(|| GravityFields::new(n));
            for k in 0..target_count {
                let i = targets.get(k);
                let (a, phi) = field.field(particles.positions[i]);
                total[i] = a;
                gravity.external_potential[i] = phi;
            }
            work.add_time(Module::Gravity, start.elapsed());
            work.count(Counter::ExternalPotentialEvaluations, target_count as u64);
        }
        // Gravity softened by h (adaptive softening) needs this evaluation's h: the SPH loops
        // first, as on one rank; otherwise gravity first.
        let hydro_first = self.gravity.is_some_and(|g| g.adaptive_softening);
        let mut ghosts = 0;
        let mut bytes_hydro = 0;
        if hydro_first {
            ghosts = self.hydro_part(particles, top, targets, now, &mut total, &mut costs, work)?;
            bytes_hydro = self.comm.bytes_sent() - sent_before;
        }
        let before_gravity = self.comm.bytes_sent();
        let interactions = self.gravity_part(particles, top, targets, &mut total, &mut costs, work)?;
        let bytes_gravity = self.comm.bytes_sent() - before_gravity;
        if !hydro_first {
            ghosts = self.hydro_part(particles, top, targets, now, &mut total, &mut costs, work)?;
            bytes_hydro = self.comm.bytes_sent() - before_gravity - bytes_gravity;
        }
        for k in 0..target_count {
            let i = targets.get(k);
            particles.accelerations[i] = total[i];
        }
        self.costs = costs.into_iter().map(|c: f64| c.max(1.0)).collect();
        let work: Vec<f64> = self.comm.all_gather_f64(&[self.costs.iter().sum()]).into_iter().map(|w| w[0]).collect();
        let mean = work.iter().sum::<f64>() / work.len() as f64;
        Ok(StepReport {
            particles: n,
            ghosts,
            interactions,
            bytes_sent: self.comm.bytes_sent() - sent_before,
            bytes_gravity,
            bytes_hydro,
            imbalance: top.imbalance(),
            measured_imbalance: work.iter().copied().fold(0.0, f64::max) / mean,
        })
    }

    /// Self-gravity at `targets` (the distributed tree built and walked): adds it to `total`
    /// and the walks' interactions to `costs`, writes the gravity fields; returns the
    /// interactions. With adaptive softening the gas's smoothing lengths of this evaluation
    /// are the supports (the hydro part runs first). Collective.
    fn gravity_part(
        &mut self,
        particles: &mut Particles,
        top: &TopTree,
        targets: Targets<'_>,
        total: &mut [DVec3],
        costs: &mut [f64],
        work: &mut WorkLog,
    ) -> Result<u64, CoreError> {
        let n = particles.len();
        let target_count = targets.len(n);
        let Some(params) = self.gravity else {
            return Ok(0);
        };
        let p = &mut *particles;
        // With sinks, the tree holds the particles before the sink block (on rank 0), and the
        // sinks' pairs are summed directly below, as on one rank.
        let split = self.tree_particles(p);
        let tree_targets = targets.below(split);
        let config = TreeConfig { leaf_size: params.leaf_size, multipoles: true };
        let mut tree = work.time(Module::TreeBuild, |_| {
            Octree::build_distributed(self.comm, top, &p.positions[..split], Some(&p.masses[..split]), config)
        })?;
        if params.adaptive_softening {
            // Each particle's spline support: gas its smoothing length, the others the fixed
            // softening's (as the serial driver sets them).
            let gas = p.range(Kind::Gas);
            let h = p.gas.as_ref().map(|g| g.smoothing_length.as_slice()).unwrap_or_default();
            let other = SPLINE_SOFTENING_FACTOR * params.softening;
            let supports: Vec<f64> =
                (0..split).map(|i| if gas.contains(&i) { h[i - gas.start] } else { other }).collect();
            work.time(Module::TreeBuild, |_| tree.set_smoothing_lengths_distributed(self.comm, &supports));
        }
        work.count(Counter::TreeBuilds, 1);
        let gravity_start = Instant::now();
        let gravity = p.gravity.get_or_insert_with(|| GravityFields::new(n));
        let previous = (gravity.acceleration.iter().any(|a| *a != DVec3::ZERO)).then(|| gravity.acceleration.clone());
        let (mut acceleration, mut potential) = (vec![DVec3::ZERO; n], vec![0.0; n]);
        let counts = add_gravity_distributed(
            self.comm,
            &tree,
            &params,
            tree_targets,
            previous.as_ref().map(|a| &a[..split]),
            &mut acceleration[..split],
            &mut potential[..split],
        );
        for (c, k) in costs.iter_mut().zip(&counts) {
            *c += *k as f64;
        }
        let mut interactions = counts.iter().sum();
        work.add_time(Module::Gravity, gravity_start.elapsed());
        if let Some(sinks) = &mut self.sinks {
            let start = Instant::now();
            interactions += sinks.add_gravity(
                self.comm,
                &p.positions,
                &p.masses,
                &p.ids,
                split,
                targets,
                &mut acceleration,
                &mut potential,
            )?;
            work.add_time(Module::Gravity, start.elapsed());
        }
        work.count(Counter::GravityInteractions, interactions);
        for k in 0..target_count {
            let i = targets.get(k);
            total[i] += acceleration[i];
            gravity.acceleration[i] = acceleration[i];
            gravity.potential[i] = potential[i];
        }
        Ok(interactions)
    }

    /// How many of `particles` the gravity tree and the top tree hold: all of them, or with
    /// sinks the particles before the sink block (the sinks stay on rank 0, outside the trees).
    fn tree_particles(&self, particles: &Particles) -> usize {
        if self.sinks.is_some() {
            particles.range(Kind::Sink).start
        } else {
            particles.len()
        }
    }

    /// SPH at the gas `targets` with ghosts imported from the ranks around: adds the hydro
    /// acceleration to `total` and the neighbour counts to `costs`, writes the gas fields at
    /// the targets (keeping the halo for the limiter with individual steps); returns the
    /// ghosts imported. Collective.
    #[allow(clippy::too_many_arguments)]
    fn hydro_part(
        &mut self,
        particles: &mut Particles,
        top: &TopTree,
        targets: Targets<'_>,
        now: Option<u64>,
        total: &mut [DVec3],
        costs: &mut [f64],
        work: &mut WorkLog,
    ) -> Result<usize, CoreError> {
        let n = particles.len();
        let Some(hydro) = &mut self.hydro else {
            return Ok(0);
        };
        {
            let gas_end = particles.range(Kind::Gas).end;
            let local_targets = gas_targets(targets, n, gas_end);
            // A scheme that splits its loops gets its ghosts' densities from their owners (one
            // ghost layer, each density solved once); one that cannot solves them itself from a
            // second layer.
            let split = hydro.splits_loops();
            let mut kappa = 1.25;
            let halo = loop {
                let halo_start = Instant::now();
                let mut halo = if split {
                    gather_first_layer(self.comm, particles, top, kappa, now)?
                } else {
                    gather_halo(self.comm, particles, top, kappa, now)?
                };
                self.communication += halo_start.elapsed();
                // The particles whose smoothing lengths are solved here, guessed within the
                // layers' stretch: the local ones, and without the split the layer-1 ghosts.
                let solved = if split { halo.local } else { halo.targets };
                let before: Vec<f64> =
                    halo.store.gas.as_ref().map(|g| g.smoothing_length[..solved].to_vec()).unwrap_or_default();
                // The gas fields are taken out of the store while the scheme writes them.
                let mut gas = halo.store.gas.take().expect("gas fields");
                let view = &halo;
                let store = &view.store;
                hydro.particles_rearranged();
                let result = if split {
                    let comm = self.comm;
                    let mut exchanged = std::time::Duration::ZERO;
                    let result = hydro.compute_with_exchange(
                        store_input(store),
                        &mut gas,
                        Targets::Only(&local_targets),
                        work,
                        &mut |gas| {
                            let start = Instant::now();
                            exchange_density_fields(comm, view, gas, now);
                            exchanged += start.elapsed();
                            Ok(())
                        },
                    );
                    self.communication += exchanged;
                    result
                } else {
                    // The local targets, then the layer-1 ghosts whose densities this rank
                    // solves as their owners do: all of them with a global step, the active
                    // ones otherwise.
                    let mut density_targets = local_targets.clone();
                    density_targets
                        .extend((view.local..view.targets).filter(|&k| is_active(store, k, now)).map(|k| k as u32));
                    hydro.compute_with_density_targets(
                        store_input(store),
                        &mut gas,
                        Targets::Only(&density_targets),
                        Targets::Only(&local_targets),
                        work,
                    )
                };
                // The layers are checked first: a force loop that paired a particle with a
                // ghost whose support outgrew its guess may have failed on that ghost's stale
                // fields, and is repeated with wider layers anyway.
                let complete = all_within_guess(self.comm, &before, &gas.smoothing_length[..solved], kappa);
                halo.store.gas = Some(gas);
                if complete {
                    // Every rank fails together, so that none waits in a collective for one
                    // that has returned.
                    let failures = self.comm.sum_u64(&[u64::from(result.is_err())])[0];
                    result?;
                    if failures > 0 {
                        return Err(CoreError::InvalidInput("the hydro scheme failed on another rank".into()));
                    }
                    break halo;
                }
                // Some smoothing length outgrew the imported layers: again, wider, from the
                // same guesses (the store is rebuilt from the particles, untouched).
                kappa *= 1.5;
            };
            let ghosts = halo.store.len() - halo.local;
            let local = halo.local;
            // The store's first `local` particles are this rank's gas block, in order.
            let keep: Vec<bool> = (0..halo.store.len()).map(|k| k < local).collect();
            particles.gas = halo.store.select(&keep).gas;
            if now.is_some() && self.limiter {
                self.limiter_halo = Some(halo);
            }
            let gas = particles.gas.as_ref().expect("gas fields");
            for &i in &local_targets {
                let i = i as usize;
                total[i] += gas.acceleration[i];
                costs[i] += gas.neighbour_count[i] as f64;
            }
            Ok(ghosts)
        }
    }

    /// The global step: `max_step`, lowered by the hydro scheme's and gravity's criteria of
    /// every particle on every rank. Collective.
    pub fn timestep(&self) -> f64 {
        let mut limits = vec![self.max_step; self.particles.len()];
        self.limit_steps(&self.particles, &mut limits);
        let local = limits.into_iter().fold(self.max_step, f64::min);
        self.comm.min_f64(&[local])[0]
    }

    /// One step of `dt`: the operations of `treesph_integrators::Leapfrog::step` (without
    /// source terms), with the decomposition and exchange after the drift. Collective.
    pub fn step(&mut self, dt: f64) -> Result<StepReport, CoreError> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(CoreError::InvalidInput(format!("timestep {dt} must be positive and finite")));
        }
        let half = 0.5 * dt;
        let evolve_u = self.hydro.as_ref().is_some_and(|h| h.evolves_internal_energy());
        let integration_start = Instant::now();
        {
            let p = &mut self.particles;
            let domain = p.domain;
            for ((v, x), a) in p.velocities.iter_mut().zip(p.positions.iter_mut()).zip(&p.accelerations) {
                *v += half * *a;
                *x = domain.wrap(*x + dt * *v);
            }
            if let (Some(gas), true) = (&mut p.gas, evolve_u) {
                for (u, du) in gas.internal_energy.iter_mut().zip(&gas.internal_energy_rate) {
                    *u = limited(*u, du * half);
                }
            }
        }
        // The particles carry their old rates (`accelerations`, `internal_energy_rate`) to
        // their new owners; everything below is per particle again.
        let sent_before = self.comm.bytes_sent();
        let mut integration = integration_start.elapsed();
        let top = self.redistribute()?;
        let integration_start = Instant::now();
        let p = &mut self.particles;
        let old_acceleration = p.accelerations.clone();
        for (v, a) in p.velocities.iter_mut().zip(&old_acceleration) {
            *v += half * *a;
        }
        let mut half_kicked = Vec::new();
        if let (Some(hydro), Some(gas)) = (&self.hydro, &mut p.gas) {
            hydro.drift(gas, dt);
            if evolve_u {
                half_kicked = gas.internal_energy.clone();
                for ((u, u_half), du) in gas.internal_energy.iter_mut().zip(&half_kicked).zip(&gas.internal_energy_rate)
                {
                    *u = limited(*u_half, du * half);
                }
            }
            gas.evaluation_interval.fill(dt);
        }
        integration += integration_start.elapsed();
        let mut report = self.evaluate(&top)?;
        self.work.count(Counter::ParticleUpdates, self.particles.len() as u64);
        report.bytes_sent = self.comm.bytes_sent() - sent_before;
        let integration_start = Instant::now();
        let p = &mut self.particles;
        for ((v, a_new), a_old) in p.velocities.iter_mut().zip(&p.accelerations).zip(&old_acceleration) {
            *v += half * (*a_new - *a_old);
        }
        if let (Some(gas), true) = (&mut p.gas, evolve_u) {
            for ((u, u_half), du) in gas.internal_energy.iter_mut().zip(&half_kicked).zip(&gas.internal_energy_rate) {
                *u = limited(*u_half, du * half);
            }
        }
        self.work.add_time(Module::Integration, integration + integration_start.elapsed());
        self.time += dt;
        Ok(report)
    }

    /// Adds a fixed external potential (each particle feels it at its own position, so it
    /// needs no communication) to every evaluation, its energy to [`Totals::potential`] and its
    /// criterion to the steps, and to the forces of the current state: each particle's
    /// acceleration is recomputed from its parts (the field, then the self-gravity and hydro
    /// accelerations the particles hold, added in the order an evaluation adds them), so that a
    /// run resumed from a checkpoint, whose accelerations include the field already, gets the
    /// same bits. Call it once, before the first step.
    pub fn set_external_potential(&mut self, potential: ExternalPotential) -> Result<(), CoreError> {
        potential.validate().map_err(|e| CoreError::from(e.within("external_potential")))?;
        if self.external.is_some() {
            return Err(CoreError::InvalidInput("the run has an external potential already".into()));
        }
        self.external = Some(potential);
        let p = &mut self.particles;
        let n = p.positions.len();
        let gas = p.range(Kind::Gas);
        let gravity = p.gravity.get_or_insert_with(|| GravityFields::new(n));
        for i in 0..n {
            let (field, phi) = potential.field(p.positions[i]);
            gravity.external_potential[i] = phi;
            let mut total = field;
            if self.gravity.is_some() {
                total += gravity.acceleration[i];
            }
            if let (Some(g), true) = (&p.gas, gas.contains(&i)) {
                total += g.acceleration[i - gas.start];
            }
            p.accelerations[i] = total;
        }
        Ok(())
    }

    /// Lowers `limits` (one per particle of `p`) to the hydro scheme's, self-gravity's and the
    /// external potential's criteria.
    fn limit_steps(&self, p: &Particles, limits: &mut [f64]) {
        if let (Some(hydro), Some(gas)) = (&self.hydro, &p.gas) {
            let block = p.range(Kind::Gas);
            hydro.limit_timesteps(gas, &p.accelerations[block.clone()], &mut limits[block]);
        }
        if let Some(g) = &self.gravity {
            limit_gravity_timesteps(p, g, limits);
        }
        if let Some(field) = &self.external {
            limit_by_softening(p, field.timestep_eta(), field.length_scale(), limits);
        }
        if let Some(sinks) = &self.sinks {
            sinks.limit_timesteps(p, limits);
        }
    }

    /// Turns the neighbour timestep limiter of [`DistributedRun::macro_step`] on or off (off
    /// when the run is made).
    pub fn set_limiter(&mut self, on: bool) {
        self.limiter = on;
    }

    /// One macro step of length `top_step` with individual, hierarchical time steps: the
    /// operations of `treesph_integrators::HierarchicalLeapfrog`, the ranks agreeing on each
    /// sync point and, with the limiter ([`DistributedRun::set_limiter`]), on each of its
    /// rounds: a particle's neighbours on other ranks are the last evaluation's ghosts, whose
    /// steps their owners send, and a neighbour on another rank that must be shortened or woken
    /// is sent to its owner. The particles are balanced by cost at the start (each particle's work
    /// at the last full evaluation times its evaluations per macro step, so the cost summed
    /// over the time bins); at each sync point they move to the owners of their drifted
    /// positions on the ranks' current key ranges, with their place on the timeline, and the
    /// forces are evaluated for the active particles only, inactive ghosts showing what their
    /// owners predicted. Returns the integrator's report (this rank's updates; sync points and
    /// the shortest step are the same on every rank) and the last evaluation's, with the bytes
    /// sent over the whole macro step. A step below `min_step` stops every rank. Collective.
    pub fn macro_step(&mut self, top_step: f64, min_step: f64) -> Result<(MacroStep, StepReport), CoreError> {
        if !(top_step.is_finite() && top_step > 0.0) {
            return Err(CoreError::InvalidInput(format!("timestep {top_step} must be positive and finite")));
        }
        let sent_before = self.comm.bytes_sent();
        let top = self.redistribute()?;
        self.limiter_halo = None;
        if self.limiter && self.hydro.is_some() {
            // Every particle is active at the first sync point: its neighbours on other ranks
            // at the current smoothing lengths (no solve follows, so no stretch is needed).
            let start = Instant::now();
            self.limiter_halo = Some(gather_first_layer(self.comm, &self.particles, &top, 1.0, None)?);
            self.communication += start.elapsed();
        }
        let mut particles = std::mem::take(&mut self.particles);
        let mut work = std::mem::take(&mut self.work);
        let mut integrator = std::mem::take(&mut self.integrator);
        integrator.limiter = self.limiter;
        let start_time = self.time;
        let result = {
            let mut forces = RankForces { run: self, top, now: 0, last: StepReport::default() };
            integrator
                .macro_step(&mut particles, &mut forces, &mut (), start_time, top_step, min_step, &mut work)
                .map(|report| (report, forces.last))
        };
        self.integrator = integrator;
        self.work = work;
        self.particles = particles;
        let (mut report, mut last) = result?;
        // The integrator saw this rank's particles only.
        report.shortest_step = self.comm.min_f64(&[report.shortest_step])[0];
        // Every particle ended its step at the macro step's end, so the costs are this
        // evaluation's for all; weighted by evaluations per macro step they balance the next.
        for (cost, step) in self.costs.iter_mut().zip(&self.particles.timesteps) {
            if step.is_finite() && *step > 0.0 {
                *cost *= (top_step / step).max(1.0);
            }
        }
        self.time += top_step;
        last.bytes_sent = self.comm.bytes_sent() - sent_before;
        Ok((report, last))
    }

    /// This rank's work log since the run was made (or resumed): module times and counters as
    /// in the serial driver's work table.
    pub fn work(&self) -> &WorkLog {
        &self.work
    }

    /// Wall time this rank has spent in particle exchanges, decompositions and ghost imports.
    pub fn communication_time(&self) -> std::time::Duration {
        self.communication
    }

    /// Energies, momentum, mass and count over all ranks. Collective.
    pub fn totals(&self) -> Totals {
        let p = &self.particles;
        let (potential, external) = match (&p.gravity, self.gravity.is_some(), self.external.is_some()) {
            (Some(g), self_gravity, external) => (
                if self_gravity { g.potential.as_slice() } else { &[][..] },
                if external { g.external_potential.as_slice() } else { &[][..] },
            ),
            (None, ..) => (&[][..], &[][..]),
        };
        let mut local = [0.0; 10];
        for i in 0..p.len() {
            let spin = p.masses[i] * p.positions[i].cross(p.velocities[i]);
            local[7] += spin.x;
            local[8] += spin.y;
            local[9] += spin.z;
            local[0] += 0.5 * p.masses[i] * p.velocities[i].length_squared();
            local[1] += 0.5 * p.masses[i] * potential.get(i).copied().unwrap_or(0.0)
                + p.masses[i] * external.get(i).copied().unwrap_or(0.0);
            let momentum = p.masses[i] * p.velocities[i];
            local[3] += momentum.x;
            local[4] += momentum.y;
            local[5] += momentum.z;
            local[6] += p.masses[i];
        }
        if let Some(gas) = &p.gas {
            let offset = p.range(Kind::Gas).start;
            let masses = &p.masses[p.range(Kind::Gas)];
            // An EOS without an energy equation stores its share of the energy elsewhere.
            local[2] =
                self.hydro.as_ref().and_then(|h| h.thermal_energy(gas, masses)).unwrap_or_else(|| {
                    gas.internal_energy.iter().enumerate().map(|(k, u)| p.masses[offset + k] * u).sum()
                });
        }
        let total = self.comm.sum_f64(&local);
        let count = self.comm.sum_u64(&[p.len() as u64])[0];
        Totals {
            kinetic: total[0],
            potential: total[1],
            thermal: total[2],
            momentum: DVec3::new(total[3], total[4], total[5]),
            angular_momentum: DVec3::new(total[7], total[8], total[9]),
            mass: total[6],
            count,
        }
    }
}

/// A [`DistributedRun`]'s solvers as the force model of the hierarchical integrator: each
/// evaluation is collective over the ranks, which agree on the sync points.
struct RankForces<'r, 'c, C: Communicator + ?Sized> {
    run: &'r mut DistributedRun<'c, C>,
    /// The top tree of the last redistribution.
    top: TopTree,
    /// The current sync point's tick.
    now: u64,
    /// The last evaluation's report.
    last: StepReport,
}

impl<C: Communicator + ?Sized> ForceModel for RankForces<'_, '_, C> {
    fn evaluate(
        &mut self,
        particles: &mut Particles,
        targets: Targets<'_>,
        work: &mut WorkLog,
    ) -> Result<(), CoreError> {
        // A NaN is reported at the sync point it appears, naming the particle, on every rank.
        let valid = particles.validate();
        let failures = self.run.comm.sum_u64(&[u64::from(valid.is_err())])[0];
        valid?;
        if failures > 0 {
            return Err(CoreError::InvalidInput("a particle on another rank is not valid".into()));
        }
        work.count(Counter::ParticleUpdates, targets.len(particles.len()) as u64);
        let Self { run, top, now, last } = self;
        *last = run.evaluate_on(particles, top, targets, Some(*now), work)?;
        Ok(())
    }

    fn limit_timesteps(&self, p: &Particles, limits: &mut [f64]) {
        self.run.limit_steps(p, limits);
    }

    fn evolves_internal_energy(&self) -> bool {
        self.run.hydro.as_ref().is_some_and(|h| h.evolves_internal_energy())
    }

    fn drift(&mut self, particles: &mut Particles, dt: f64) {
        if let (Some(hydro), Some(gas)) = (&self.run.hydro, &mut particles.gas) {
            hydro.drift(gas, dt);
        }
    }

    fn synchronise(&mut self, next_tick: u64, ok: bool) -> (u64, bool) {
        // Ticks are below 2^53, exact in an f64.
        let agreed = self.run.comm.min_f64(&[next_tick as f64, if ok { 1.0 } else { 0.0 }]);
        self.now = agreed[0] as u64;
        (self.now, agreed[1] > 0.0)
    }

    fn all_ranks(&mut self, flag: bool) -> bool {
        self.run.comm.min_f64(&[if flag { 1.0 } else { 0.0 }])[0] > 0.0
    }

    fn limit_neighbour_timesteps(
        &mut self,
        particles: &Particles,
        active: Targets<'_>,
        steps: &mut [f64],
        requests: &mut Vec<(u32, f64)>,
    ) {
        let (Some(hydro), Some(halo)) = (&mut self.run.hydro, &self.run.limiter_halo) else {
            return;
        };
        let comm = self.run.comm;
        let local = halo.local;
        // The ghosts' steps from their owners (an active ghost's proposal of this round).
        let outgoing: Vec<Vec<u8>> = halo
            .exported
            .iter()
            .map(|sent| f64s_to_bytes(&sent.iter().map(|&j| steps[j as usize]).collect::<Vec<_>>()))
            .collect();
        let mut store_steps = steps[..local].to_vec();
        store_steps.resize(halo.store.len(), f64::INFINITY);
        for (from, bytes) in comm.all_to_all(outgoing).into_iter().enumerate() {
            for (&k, step) in halo.imported[from].iter().zip(bytes_to_f64s(&bytes)) {
                store_steps[k as usize] = step;
            }
        }
        let gas_end = particles.range(Kind::Gas).end;
        let gas_active = gas_targets(active, particles.len(), gas_end);
        let store = &halo.store;
        let mut store_requests = Vec::new();
        if let Some(gas) = &store.gas {
            let input = store_input(store);
            hydro.limit_neighbour_timesteps(
                input,
                gas,
                Targets::Only(&gas_active),
                &mut store_steps,
                &mut store_requests,
            );
        }
        steps[..local].copy_from_slice(&store_steps[..local]);
        // Requests for local neighbours stand; those for ghosts go to their owners as
        // (position in the owner's export list, bound).
        let mut origin = vec![(0u32, 0u32); store.len() - local];
        for (r, slots) in halo.imported.iter().enumerate() {
            for (k, &slot) in slots.iter().enumerate() {
                origin[slot as usize - local] = (r as u32, k as u32);
            }
        }
        let mut remote = vec![Vec::new(); comm.size()];
        for (j, bound) in store_requests {
            if (j as usize) < local {
                requests.push((j, bound));
            } else {
                let (r, k) = origin[j as usize - local];
                remote[r as usize].extend([k as f64, bound]);
            }
        }
        let outgoing: Vec<Vec<u8>> = remote.iter().map(|v| f64s_to_bytes(v)).collect();
        for (from, bytes) in comm.all_to_all(outgoing).into_iter().enumerate() {
            for pair in bytes_to_f64s(&bytes).chunks_exact(2) {
                requests.push((halo.exported[from][pair[0] as usize], pair[1]));
            }
        }
    }

    fn redistribute(&mut self, particles: &mut Particles) -> Result<(), CoreError> {
        let (moved, top) = self.run.move_to_owners(std::mem::take(particles), false)?;
        *particles = moved;
        self.top = top;
        Ok(())
    }
}

/// The hydro scheme's view of a gas-only store (a rank's gas and its ghosts).
fn store_input(store: &Particles) -> HydroInput<'_> {
    HydroInput {
        positions: &store.positions,
        velocities: &store.velocities,
        masses: &store.masses,
        domain: &store.domain,
        timesteps: &store.timesteps,
    }
}

/// The targets (of `n` particles) in the gas block `0..gas_end`, as a list.
fn gas_targets(targets: Targets<'_>, n: usize, gas_end: usize) -> Vec<u32> {
    (0..targets.len(n)).map(|k| targets.get(k) as u32).filter(|&i| (i as usize) < gas_end).collect()
}

/// `u + Δu`, never below `u/2`: the leapfrog's internal-energy limiter.
#[inline]
fn limited(u: f64, change: f64) -> f64 {
    (u + change).max(0.5 * u)
}
