use crate::{CoreError, Domain};
use glam::DVec3;
use std::ops::Range;

/// What a particle is. Every kind has the common fields (id, position, velocity, mass,
/// acceleration) and feels gravity; only gas has hydrodynamic fields and only sinks have sink
/// fields.
///
/// The numbering follows GADGET's particle types where they mean the same thing: gas is type
/// 0, collisionless matter (dark matter, stars) type 1, sinks type 5 ([`Kind::gadget_type`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Kind {
    /// SPH gas.
    Gas,
    /// Collisionless matter: dark matter, stars.
    Collisionless,
    /// Sink particles (accreting point masses).
    Sink,
}

impl Kind {
    /// Every kind, in storage order.
    pub const ALL: [Kind; 3] = [Kind::Gas, Kind::Collisionless, Kind::Sink];

    /// Position of the kind's block in the store (0, 1, 2).
    #[inline]
    pub const fn index(self) -> usize {
        self as usize
    }

    /// Name used in reports.
    pub const fn name(self) -> &'static str {
        match self {
            Kind::Gas => "gas",
            Kind::Collisionless => "collisionless",
            Kind::Sink => "sink",
        }
    }

    /// The GADGET particle type of this kind (0, 1 or 5).
    pub const fn gadget_type(self) -> usize {
        match self {
            Kind::Gas => 0,
            Kind::Collisionless => 1,
            Kind::Sink => 5,
        }
    }
}

/// Particle storage as a structure of arrays: one `Vec` per field.
///
/// ## Layout
/// Particles are stored in **kind blocks**, gas first, then collisionless, then sinks (GADGET's
/// layout, by particle type): `range(Kind::Gas)` is `0..n_gas`, and the gas fields of gas
/// particle `i` are at index `i` of [`GasFields`]; the sink fields of the particle at global
/// index `range(Kind::Sink).start + k` are at index `k` of [`SinkFields`]. Hydro therefore sees
/// the gas block as plain slices, with no index indirection, and gravity sees all particles.
/// Within each block the driver keeps particles in Morton (Z-curve) order, so that neighbours
/// in space are neighbours in memory; [`Particles::reorder`] accepts only permutations that
/// keep every particle in its block, which is how kind membership survives the sort.
///
/// ## Distributed runs
/// A rank's store holds the particles it owns. Particles change owner through
/// [`Particles::select`] (the leaving ones, with every field) and [`Particles::append`] (the
/// arriving ones, each at the end of its kind block). Copies of other ranks' gas for the SPH
/// loops (ghosts) are appended to a separate gas-only store in the same way; solvers take
/// explicit target sets ([`crate::Targets`]) and treat every stored particle as a source, so
/// they need nothing else for ghosts.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Particles {
    /// Persistent particle identifiers (survive reordering; written to snapshots).
    pub ids: Vec<u64>,
    /// Positions.
    pub positions: Vec<DVec3>,
    /// Velocities.
    pub velocities: Vec<DVec3>,
    /// Masses (must be positive and finite).
    pub masses: Vec<f64>,
    /// Total acceleration (gravity + hydro + external), written by the force evaluation.
    pub accelerations: Vec<DVec3>,
    /// Each particle's current time step, written by an integrator with individual time
    /// steps (∞ before the first is assigned); empty with a global step. Modules read it to
    /// compare neighbours' steps (the timestep limiter).
    pub timesteps: Vec<f64>,
    /// Gravity outputs (all particles); `None` when the scene has no gravity of any kind.
    pub gravity: Option<GravityFields>,
    /// Gas fields (the gas block); `None` when the scene has no hydro.
    pub gas: Option<GasFields>,
    /// Sink fields (the sink block); `None` when there are no sinks.
    pub sinks: Option<SinkFields>,
    /// Where each particle stands on the timeline of an integrator with individual time steps,
    /// while such an integrator lends it to the force model (for a distributed run to move it
    /// with the particles between ranks, and to tell active ghosts from inactive ones); `None`
    /// at every other time, between macro steps in particular.
    pub step_state: Option<StepState>,
    /// Open space or a periodic box.
    pub domain: Domain,
    /// Particles per kind, in [`Kind::ALL`] order.
    counts: [usize; 3],
    /// The largest identifier any particle has had, plus one: new identifiers start here, so
    /// that an identifier that left with a removed particle (accreted gas, a merged sink) is
    /// never given again.
    next_id: u64,
}

/// A particle's place on an integer timeline of individual time steps: the ticks at which its
/// current step began and ends, and its velocity and internal energy after its opening half
/// kick (the integrator drifts and predicts from these). One entry per particle (the internal
/// energy is 0 for particles that are not gas); reordered, removed and appended with the
/// particles.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StepState {
    /// Tick at which the current step began.
    pub begin: Vec<u64>,
    /// Tick at which it ends.
    pub end: Vec<u64>,
    /// Velocity after the opening half kick.
    pub half_velocity: Vec<DVec3>,
    /// Specific internal energy after the opening half kick (gas; 0 otherwise).
    pub half_energy: Vec<f64>,
}

impl StepState {
    /// A state for `n` particles, every step from tick 0 to tick 0.
    pub fn new(n: usize) -> Self {
        Self { begin: vec![0; n], end: vec![0; n], half_velocity: vec![DVec3::ZERO; n], half_energy: vec![0.0; n] }
    }

    /// Particles held.
    pub fn len(&self) -> usize {
        self.begin.len()
    }

    /// True if it holds none.
    pub fn is_empty(&self) -> bool {
        self.begin.is_empty()
    }

    fn gathered(&self, idx: &[u32]) -> Self {
        Self {
            begin: gather(&self.begin, idx),
            end: gather(&self.end, idx),
            half_velocity: gather(&self.half_velocity, idx),
            half_energy: gather(&self.half_energy, idx),
        }
    }

    fn append(&mut self, other: StepState, mine: [usize; 3], theirs: [usize; 3]) {
        splice_blocks(&mut self.begin, other.begin, mine, theirs);
        splice_blocks(&mut self.end, other.end, mine, theirs);
        splice_blocks(&mut self.half_velocity, other.half_velocity, mine, theirs);
        splice_blocks(&mut self.half_energy, other.half_energy, mine, theirs);
    }

    fn push(&mut self) {
        self.begin.push(0);
        self.end.push(0);
        self.half_velocity.push(DVec3::ZERO);
        self.half_energy.push(0.0);
    }
}

/// A sync point of individual time steps, as the integrator hands it to the source terms
/// ([`crate::SourceTerms::at_sync`]): the particles active there (ascending), the time, the
/// tick on the integrator's timeline (the `end` of every active particle's [`StepState`]) and
/// the physical length of one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SyncPoint<'a> {
    /// The particles whose step ends now, ascending.
    pub active: &'a [u32],
    /// Physical time.
    pub time: f64,
    /// Tick of the timeline.
    pub now: u64,
    /// Physical length of one tick.
    pub tick: f64,
}

impl SyncPoint<'_> {
    /// `t − t_mid` for particle `i` by its state: the time since the middle of its current
    /// step, from which the integrator predicts its velocity, `v = v_½ + a (t − t_mid)`.
    pub fn since_mid_step(&self, state: &StepState, i: usize) -> f64 {
        self.tick * ((self.now - state.begin[i]) as f64 - 0.5 * (state.end[i] - state.begin[i]) as f64)
    }
}

/// Gravity outputs per particle.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GravityFields {
    /// Self-gravity acceleration (external fields excluded: they add to the total
    /// acceleration directly). The relative opening criterion reads it as |a_old|.
    pub acceleration: Vec<DVec3>,
    /// Gravitational potential per unit mass; `W = ½ Σ m φ_self + Σ m φ_ext`.
    pub potential: Vec<f64>,
    /// Potential of external fields alone (counted once, not halved, in the energy).
    pub external_potential: Vec<f64>,
}

/// Gas (SPH) fields per particle. Conventions: `smoothing_length` is the kernel **support
/// radius** (W = 0 for r ≥ h); `internal_energy` is specific (per unit mass).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GasFields {
    /// Specific internal energy `u`.
    pub internal_energy: Vec<f64>,
    /// `du/dt` from the hydro scheme (adiabatic + viscous heating).
    pub internal_energy_rate: Vec<f64>,
    /// SPH density.
    pub density: Vec<f64>,
    /// Kernel support radius `h`.
    pub smoothing_length: Vec<f64>,
    /// Pressure from the EOS.
    pub pressure: Vec<f64>,
    /// Sound speed from the EOS.
    pub sound_speed: Vec<f64>,
    /// Grad-h correction `f_i = [1 + (h_i / 3ρ_i) ∂ρ_i/∂h_i]⁻¹` (1 for schemes without it).
    pub grad_h_factor: Vec<f64>,
    /// `∇·v` (pairwise form). The hydro scheme reads the previous evaluation's value before
    /// overwriting it: the viscosity switch differences the two for `d(∇·v)/dt`.
    pub velocity_divergence: Vec<f64>,
    /// `|∇×v|`.
    pub velocity_curl: Vec<f64>,
    /// Balsara (1995) switch `B ∈ [0, 1]`.
    pub balsara: Vec<f64>,
    /// Per-particle viscosity strength α_i of a time-dependent switch (Cullen & Dehnen 2010);
    /// the scheme's constant α when no switch is on.
    pub viscosity_alpha: Vec<f64>,
    /// Time since each particle's previous hydro evaluation, set by the integrator before
    /// each force evaluation (0 before the first one: there is no previous state). Per
    /// particle because with individual time steps each particle is evaluated on its own step.
    pub evaluation_interval: Vec<f64>,
    /// `max_j v_sig,ij`, for the Courant criterion.
    pub max_signal_velocity: Vec<f64>,
    /// Shortest and longest time step among the neighbours in the last force loop (from
    /// [`crate::Particles::timesteps`]; ∞ and 0 when steps are global), for the timestep
    /// limiter.
    pub neighbour_timesteps: Vec<(f64, f64)>,
    /// Hydrodynamic acceleration (pressure + viscosity).
    pub acceleration: Vec<DVec3>,
    /// Number of neighbours inside `h` (including the particle itself).
    pub neighbour_count: Vec<u32>,
    /// `½ G ζ_i / Ω_i`, the factor of the correction force that gravity softened with
    /// `ε = h` needs for energy conservation (Price & Monaghan 2007; the hydro scheme's force
    /// loop applies it); 0 without adaptive softening.
    #[serde(default)]
    pub softening_correction: Vec<f64>,
}

/// Sink-particle fields (Bate, Bonnell & Price 1995), per sink.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SinkFields {
    /// Accretion radius `h_acc`: gas inside it may be accreted.
    pub accretion_radius: Vec<f64>,
    /// Mass accreted since the sink formed.
    pub accreted_mass: Vec<f64>,
    /// Spin angular momentum (the angular momentum of accreted gas about the sink).
    pub spin: Vec<DVec3>,
}

impl SinkFields {
    /// Sinks with the given accretion radii, nothing accreted yet, no spin.
    pub fn new(accretion_radius: Vec<f64>) -> Self {
        let n = accretion_radius.len();
        Self { accretion_radius, accreted_mass: vec![0.0; n], spin: vec![DVec3::ZERO; n] }
    }

    /// Number of sinks.
    pub fn len(&self) -> usize {
        self.accretion_radius.len()
    }

    /// True if there are none.
    pub fn is_empty(&self) -> bool {
        self.accretion_radius.is_empty()
    }

    fn gathered(&self, idx: &[u32]) -> Self {
        Self {
            accretion_radius: gather(&self.accretion_radius, idx),
            accreted_mass: gather(&self.accreted_mass, idx),
            spin: gather(&self.spin, idx),
        }
    }
}

impl GasFields {
    /// Gas fields for `n` particles with the given internal energies; smoothing lengths start
    /// at `initial_smoothing_length` and are solved for by the hydro scheme.
    pub fn new(internal_energy: Vec<f64>, initial_smoothing_length: Vec<f64>) -> Self {
        let n = internal_energy.len();
        assert_eq!(n, initial_smoothing_length.len(), "one smoothing length per particle");
        Self {
            internal_energy,
            internal_energy_rate: vec![0.0; n],
            density: vec![0.0; n],
            smoothing_length: initial_smoothing_length,
            pressure: vec![0.0; n],
            sound_speed: vec![0.0; n],
            grad_h_factor: vec![1.0; n],
            velocity_divergence: vec![0.0; n],
            velocity_curl: vec![0.0; n],
            balsara: vec![1.0; n],
            viscosity_alpha: vec![0.0; n],
            evaluation_interval: vec![0.0; n],
            max_signal_velocity: vec![0.0; n],
            neighbour_timesteps: vec![(f64::INFINITY, 0.0); n],
            acceleration: vec![DVec3::ZERO; n],
            neighbour_count: vec![0; n],
            softening_correction: vec![0.0; n],
        }
    }

    /// Number of particles.
    pub fn len(&self) -> usize {
        self.internal_energy.len()
    }

    /// True if there are no particles.
    pub fn is_empty(&self) -> bool {
        self.internal_energy.is_empty()
    }

    fn gathered(&self, idx: &[u32]) -> Self {
        Self {
            internal_energy: gather(&self.internal_energy, idx),
            internal_energy_rate: gather(&self.internal_energy_rate, idx),
            density: gather(&self.density, idx),
            smoothing_length: gather(&self.smoothing_length, idx),
            pressure: gather(&self.pressure, idx),
            sound_speed: gather(&self.sound_speed, idx),
            grad_h_factor: gather(&self.grad_h_factor, idx),
            velocity_divergence: gather(&self.velocity_divergence, idx),
            velocity_curl: gather(&self.velocity_curl, idx),
            balsara: gather(&self.balsara, idx),
            viscosity_alpha: gather(&self.viscosity_alpha, idx),
            evaluation_interval: gather(&self.evaluation_interval, idx),
            max_signal_velocity: gather(&self.max_signal_velocity, idx),
            neighbour_timesteps: gather(&self.neighbour_timesteps, idx),
            acceleration: gather(&self.acceleration, idx),
            neighbour_count: gather(&self.neighbour_count, idx),
            softening_correction: gather(&self.softening_correction, idx),
        }
    }

    fn append(&mut self, other: GasFields) {
        self.internal_energy.extend(other.internal_energy);
        self.internal_energy_rate.extend(other.internal_energy_rate);
        self.density.extend(other.density);
        self.smoothing_length.extend(other.smoothing_length);
        self.pressure.extend(other.pressure);
        self.sound_speed.extend(other.sound_speed);
        self.grad_h_factor.extend(other.grad_h_factor);
        self.velocity_divergence.extend(other.velocity_divergence);
        self.velocity_curl.extend(other.velocity_curl);
        self.balsara.extend(other.balsara);
        self.viscosity_alpha.extend(other.viscosity_alpha);
        self.evaluation_interval.extend(other.evaluation_interval);
        self.max_signal_velocity.extend(other.max_signal_velocity);
        self.neighbour_timesteps.extend(other.neighbour_timesteps);
        self.acceleration.extend(other.acceleration);
        self.neighbour_count.extend(other.neighbour_count);
        self.softening_correction.extend(other.softening_correction);
    }
}

impl GravityFields {
    /// Zeroed gravity fields for `n` particles.
    pub fn new(n: usize) -> Self {
        Self { acceleration: vec![DVec3::ZERO; n], potential: vec![0.0; n], external_potential: vec![0.0; n] }
    }

    fn gathered(&self, idx: &[u32]) -> Self {
        Self {
            acceleration: gather(&self.acceleration, idx),
            potential: gather(&self.potential, idx),
            external_potential: gather(&self.external_potential, idx),
        }
    }
}

/// `[v[idx[0]], v[idx[1]], …]`: a permutation, or a selection in order. An empty field (one a
/// checkpoint of an older format did not carry, filled when first computed) stays empty.
fn gather<T: Copy>(v: &[T], idx: &[u32]) -> Vec<T> {
    if v.is_empty() {
        return Vec::new();
    }
    idx.iter().map(|&k| v[k as usize]).collect()
}

/// The indices `k` with `keep[k]`, in order.
fn kept_indices(keep: &[bool]) -> Vec<u32> {
    keep.iter().enumerate().filter(|(_, &k)| k).map(|(i, _)| i as u32).collect()
}

/// `mine` becomes, kind block by kind block, its own block followed by `theirs`.
fn splice_blocks<T>(mine: &mut Vec<T>, theirs: Vec<T>, mine_counts: [usize; 3], their_counts: [usize; 3]) {
    let mut spliced = Vec::with_capacity(mine.len() + theirs.len());
    let (mut a, mut b) = (std::mem::take(mine).into_iter(), theirs.into_iter());
    for (m, t) in mine_counts.into_iter().zip(their_counts) {
        spliced.extend(a.by_ref().take(m));
        spliced.extend(b.by_ref().take(t));
    }
    *mine = spliced;
}

impl Particles {
    /// Collisionless particles (no gas fields) with the given positions, velocities and
    /// masses; ids are 0..n.
    pub fn new(positions: Vec<DVec3>, velocities: Vec<DVec3>, masses: Vec<f64>) -> Self {
        let n = positions.len();
        Self::with_kinds(positions, velocities, masses, [0, n, 0])
    }

    /// Particles of several kinds: the first `counts[0]` are gas, the next `counts[1]`
    /// collisionless, the last `counts[2]` sinks (see the layout above); ids are 0..n. No kind
    /// fields are allocated: the caller attaches [`GasFields`] or [`SinkFields`] as needed.
    pub fn with_kinds(positions: Vec<DVec3>, velocities: Vec<DVec3>, masses: Vec<f64>, counts: [usize; 3]) -> Self {
        let n = positions.len();
        assert_eq!(n, velocities.len(), "one velocity per particle");
        assert_eq!(n, masses.len(), "one mass per particle");
        assert_eq!(n, counts.iter().sum::<usize>(), "kind counts add up to the particle count");
        Self {
            ids: (0..n as u64).collect(),
            positions,
            velocities,
            masses,
            accelerations: vec![DVec3::ZERO; n],
            timesteps: Vec::new(),
            gravity: None,
            gas: None,
            sinks: None,
            step_state: None,
            domain: Domain::open(),
            next_id: n as u64,
            counts,
        }
    }

    /// Number of particles.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// True if there are no particles.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Number of particles of one kind.
    #[inline]
    pub fn count(&self, kind: Kind) -> usize {
        self.counts[kind.index()]
    }

    /// Particles per kind, in [`Kind::ALL`] order.
    pub fn counts(&self) -> [usize; 3] {
        self.counts
    }

    /// Global indices of one kind's block.
    #[inline]
    pub fn range(&self, kind: Kind) -> Range<usize> {
        let start: usize = self.counts[..kind.index()].iter().sum();
        start..start + self.counts[kind.index()]
    }

    /// The kind of the particle at global index `i`.
    #[inline]
    pub fn kind_of(&self, i: usize) -> Kind {
        if i < self.counts[0] {
            Kind::Gas
        } else if i < self.counts[0] + self.counts[1] {
            Kind::Collisionless
        } else {
            Kind::Sink
        }
    }

    /// Total mass.
    pub fn total_mass(&self) -> f64 {
        self.masses.iter().sum()
    }

    /// Reorders every array so that new index `k` holds old particle `order[k]`. The
    /// permutation must map each kind block onto itself (reordering within blocks), so kinds
    /// and kind fields move with their particles.
    pub fn reorder(&mut self, order: &[u32]) {
        assert_eq!(order.len(), self.len(), "a permutation of all particles");
        for kind in Kind::ALL {
            let r = self.range(kind);
            assert!(
                order[r.clone()].iter().all(|&k| r.contains(&(k as usize))),
                "a reordering keeps every particle within its kind block"
            );
        }
        let next_id = self.next_id;
        *self = self.gathered(order, self.counts);
        self.next_id = next_id;
    }

    /// Removes the particles `i` with `!keep[i]` (one flag per particle), keeping the order of
    /// the others and every kind block and kind field consistent. Used when gas is accreted or
    /// turned into sinks; the caller's force and timestep state no longer matches afterwards
    /// (the run loop re-evaluates forces when a source term reports a change).
    pub fn retain(&mut self, keep: &[bool]) {
        *self = self.select(keep);
    }

    /// The store of the particles `idx` (a permutation of all, or a selection in order that
    /// keeps the kind blocks), whose kind blocks then hold `counts`, with every field.
    fn gathered(&self, idx: &[u32], counts: [usize; 3]) -> Particles {
        let gas_end = self.count(Kind::Gas) as u32;
        let sink_start = self.range(Kind::Sink).start as u32;
        // The kind fields' own indices: the gas block is first, the sink block last.
        let gas: Vec<u32> = idx.iter().copied().take_while(|&k| k < gas_end).collect();
        let sinks: Vec<u32> = idx.iter().filter(|&&k| k >= sink_start).map(|&k| k - sink_start).collect();
        Particles {
            ids: gather(&self.ids, idx),
            positions: gather(&self.positions, idx),
            velocities: gather(&self.velocities, idx),
            masses: gather(&self.masses, idx),
            accelerations: gather(&self.accelerations, idx),
            timesteps: gather(&self.timesteps, idx),
            gravity: self.gravity.as_ref().map(|g| g.gathered(idx)),
            gas: self.gas.as_ref().map(|g| g.gathered(&gas)),
            sinks: self.sinks.as_ref().map(|s| s.gathered(&sinks)),
            step_state: self.step_state.as_ref().map(|s| s.gathered(idx)),
            domain: self.domain,
            counts,
            // The left-out particles' identifiers are not to be given again.
            next_id: self.unused_id(),
        }
    }

    /// The particles `i` with `selected[i]` (one flag per particle), in their order, as a store
    /// of their own with every field: what one rank sends another when particles change owner.
    /// It copies the selected particles only.
    pub fn select(&self, selected: &[bool]) -> Particles {
        assert_eq!(selected.len(), self.len(), "one flag per particle");
        let counts = Kind::ALL.map(|kind| selected[self.range(kind)].iter().filter(|&&k| k).count());
        self.gathered(&kept_indices(selected), counts)
    }

    /// Appends `other`'s particles to this store, each at the end of its kind block (the
    /// layout is kept: gas, then collisionless, then sinks), with every field: how a rank takes
    /// in particles it receives. Both stores must carry the same optional fields (gravity, gas,
    /// sinks where they have sinks, per-particle time steps) and the same domain.
    pub fn append(&mut self, other: Particles) {
        assert_eq!(self.domain, other.domain, "appended particles live in the same domain");
        assert_eq!(self.gravity.is_some(), other.gravity.is_some(), "both stores have gravity fields or neither");
        let (mine, theirs) = (self.counts, other.counts);
        // Per-particle steps are either absent (a global step) or one per particle; an empty
        // store has none either way.
        let steps = |p: &Particles| if p.is_empty() { None } else { Some(!p.timesteps.is_empty()) };
        if let (Some(a), Some(b)) = (steps(self), steps(&other)) {
            assert_eq!(a, b, "both stores have time steps or neither");
        }
        self.next_id = self.unused_id().max(other.unused_id());
        splice_blocks(&mut self.ids, other.ids, mine, theirs);
        splice_blocks(&mut self.positions, other.positions, mine, theirs);
        splice_blocks(&mut self.velocities, other.velocities, mine, theirs);
        splice_blocks(&mut self.masses, other.masses, mine, theirs);
        splice_blocks(&mut self.accelerations, other.accelerations, mine, theirs);
        if !self.timesteps.is_empty() || !other.timesteps.is_empty() {
            splice_blocks(&mut self.timesteps, other.timesteps, mine, theirs);
        }
        if let (Some(g), Some(o)) = (&mut self.gravity, other.gravity) {
            splice_blocks(&mut g.acceleration, o.acceleration, mine, theirs);
            splice_blocks(&mut g.potential, o.potential, mine, theirs);
            splice_blocks(&mut g.external_potential, o.external_potential, mine, theirs);
        }
        match (&mut self.step_state, other.step_state) {
            (Some(s), Some(o)) => s.append(o, mine, theirs),
            (None, Some(o)) if mine.iter().sum::<usize>() == 0 => self.step_state = Some(o),
            (_, None) if theirs.iter().sum::<usize>() == 0 => {}
            (None, None) => {}
            _ => panic!("both stores have step states or neither"),
        }
        match (&mut self.gas, other.gas) {
            (Some(g), Some(o)) => g.append(o),
            (None, Some(o)) if mine[0] == 0 => self.gas = Some(o),
            (_, None) if theirs[0] == 0 => {}
            _ => panic!("both stores have gas fields or neither"),
        }
        match (&mut self.sinks, other.sinks) {
            (Some(s), Some(o)) => {
                s.accretion_radius.extend(o.accretion_radius);
                s.accreted_mass.extend(o.accreted_mass);
                s.spin.extend(o.spin);
            }
            (None, Some(o)) => self.sinks = Some(o),
            (_, None) => {}
        }
        for (count, added) in self.counts.iter_mut().zip(theirs) {
            *count += added;
        }
    }

    /// Appends a sink (the sink block is last, so the layout is kept) with identifier `id`,
    /// nothing accreted yet, and returns its global index. Its acceleration and gravity fields
    /// are zero and its time step unset until the next force evaluation.
    pub fn push_sink(
        &mut self,
        id: u64,
        position: DVec3,
        velocity: DVec3,
        mass: f64,
        accretion_radius: f64,
        spin: DVec3,
    ) -> usize {
        self.next_id = self.next_id.max(id + 1);
        self.ids.push(id);
        self.positions.push(position);
        self.velocities.push(velocity);
        self.masses.push(mass);
        self.accelerations.push(DVec3::ZERO);
        if !self.timesteps.is_empty() {
            self.timesteps.push(f64::INFINITY);
        }
        if let Some(g) = &mut self.gravity {
            g.acceleration.push(DVec3::ZERO);
            g.potential.push(0.0);
            g.external_potential.push(0.0);
        }
        if let Some(s) = &mut self.step_state {
            s.push();
        }
        let sinks = self.sinks.get_or_insert_with(|| SinkFields::new(Vec::new()));
        sinks.accretion_radius.push(accretion_radius);
        sinks.accreted_mass.push(0.0);
        sinks.spin.push(spin);
        self.counts[Kind::Sink.index()] += 1;
        self.len() - 1
    }

    /// An identifier no particle has had (one more than the largest ever present, removed
    /// particles included; identifiers assigned from outside count from when they are seen).
    pub fn unused_id(&self) -> u64 {
        self.ids.iter().max().map_or(0, |m| m + 1).max(self.next_id)
    }

    /// Checks the fields every solver relies on: finite positions and velocities, positive
    /// finite masses, and (for gas) finite non-negative internal energy and positive finite
    /// smoothing lengths, and kind fields sized to their blocks. Returns the first offending
    /// particle.
    pub fn validate(&self) -> Result<(), CoreError> {
        for i in 0..self.len() {
            if !self.positions[i].is_finite() {
                return Err(CoreError::NonFinite { field: "position", particle: i });
            }
            if !self.velocities[i].is_finite() {
                return Err(CoreError::NonFinite { field: "velocity", particle: i });
            }
            let m = self.masses[i];
            if !m.is_finite() {
                return Err(CoreError::NonFinite { field: "mass", particle: i });
            }
            if m <= 0.0 {
                return Err(CoreError::NotPositive { field: "mass", particle: i, value: m });
            }
        }
        if let Some(gas) = &self.gas {
            if gas.len() != self.count(Kind::Gas) {
                return Err(CoreError::InvalidInput(format!(
                    "gas fields hold {} particles but there are {} gas particles",
                    gas.len(),
                    self.count(Kind::Gas)
                )));
            }
            for i in 0..gas.len() {
                let u = gas.internal_energy[i];
                if !u.is_finite() {
                    return Err(CoreError::NonFinite { field: "internal energy", particle: i });
                }
                if u < 0.0 {
                    return Err(CoreError::NotPositive { field: "internal energy", particle: i, value: u });
                }
                let h = gas.smoothing_length[i];
                if !h.is_finite() {
                    return Err(CoreError::NonFinite { field: "smoothing length", particle: i });
                }
                if h <= 0.0 {
                    return Err(CoreError::NotPositive { field: "smoothing length", particle: i, value: h });
                }
            }
        }
        if let Some(sinks) = &self.sinks {
            if sinks.len() != self.count(Kind::Sink) {
                return Err(CoreError::InvalidInput(format!(
                    "sink fields hold {} sinks but there are {} sink particles",
                    sinks.len(),
                    self.count(Kind::Sink)
                )));
            }
            let start = self.range(Kind::Sink).start;
            for (k, r) in sinks.accretion_radius.iter().enumerate() {
                if !(r.is_finite() && *r >= 0.0) {
                    return Err(CoreError::NotPositive { field: "accretion radius", particle: start + k, value: *r });
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two gas, one collisionless and two sink particles with every optional field, each
    /// field's value distinct per particle.
    fn mixed_store() -> Particles {
        let n = 5;
        let p = |i: usize| DVec3::new(i as f64, 2.0 * i as f64, -(i as f64));
        let mut particles = Particles::with_kinds(
            (0..n).map(p).collect(),
            (0..n).map(|i| p(i) * 0.5).collect(),
            (0..n).map(|i| 1.0 + i as f64).collect(),
            [2, 1, 2],
        );
        particles.ids = vec![10, 11, 12, 13, 14];
        particles.timesteps = (0..n).map(|i| 0.1 * (i + 1) as f64).collect();
        particles.gravity = Some(GravityFields::new(n));
        particles.gravity.as_mut().unwrap().potential = (0..n).map(|i| -(i as f64)).collect();
        particles.gas = Some(GasFields::new(vec![3.0, 4.0], vec![0.5, 0.6]));
        particles.sinks = Some(SinkFields::new(vec![0.01, 0.02]));
        particles
    }

    #[test]
    fn selecting_particles_and_appending_them_back_keeps_every_field_and_the_kind_blocks() {
        let all = mixed_store();
        // Split as an exchange between two ranks would: odd and even positions.
        let odd: Vec<bool> = (0..all.len()).map(|i| i % 2 == 1).collect();
        let even: Vec<bool> = odd.iter().map(|o| !o).collect();
        let mut joined = all.select(&even);
        assert_eq!(joined.counts(), [1, 1, 1]);
        joined.append(all.select(&odd));
        assert_eq!(joined.counts(), all.counts());
        joined.validate().unwrap();
        // Within each block, even-indexed particles first: gas [0, 1], collisionless [2],
        // sinks [4, 3].
        let order = [0u32, 1, 2, 4, 3];
        assert_eq!(joined.ids, order.iter().map(|&k| all.ids[k as usize]).collect::<Vec<_>>());
        let mut expected = all.clone();
        expected.reorder(&order);
        assert_eq!(joined.positions, expected.positions);
        assert_eq!(joined.timesteps, expected.timesteps);
        assert_eq!(joined.gravity, expected.gravity);
        assert_eq!(joined.gas, expected.gas);
        assert_eq!(joined.sinks, expected.sinks);
        // Nothing selected, appended, changes nothing.
        let mut same = all.clone();
        same.append(all.select(&[false; 5]));
        let mut expected = all.clone();
        // (Only the identifier counter moves: it now counts from the identifiers it has seen.)
        expected.next_id = all.unused_id();
        assert_eq!(same, expected);
    }

    #[test]
    fn reorder_moves_every_field_together() {
        let mut p = Particles::with_kinds(
            vec![DVec3::X, DVec3::Y, DVec3::Z],
            vec![DVec3::ZERO, DVec3::ONE, DVec3::NEG_ONE],
            vec![1.0, 2.0, 3.0],
            [3, 0, 0],
        );
        p.gas = Some(GasFields::new(vec![10.0, 20.0, 30.0], vec![0.1, 0.2, 0.3]));
        p.reorder(&[2, 0, 1]);
        assert_eq!(p.ids, vec![2, 0, 1]);
        assert_eq!(p.masses, vec![3.0, 1.0, 2.0]);
        assert_eq!(p.positions[0], DVec3::Z);
        let gas = p.gas.as_ref().unwrap();
        assert_eq!(gas.internal_energy, vec![30.0, 10.0, 20.0]);
        assert_eq!(gas.smoothing_length, vec![0.3, 0.1, 0.2]);
    }

    #[test]
    fn retain_and_push_sink_keep_blocks_and_fields_together() {
        // Three gas, one collisionless; remove the middle gas particle, then add a sink.
        let n = 4;
        let mut p = Particles::with_kinds(
            (0..n).map(|i| DVec3::splat(i as f64)).collect(),
            vec![DVec3::ZERO; n],
            (1..=n).map(|m| m as f64).collect(),
            [3, 1, 0],
        );
        p.gas = Some(GasFields::new(vec![10.0, 20.0, 30.0], vec![0.1, 0.2, 0.3]));
        p.gravity = Some(GravityFields::new(n));
        p.retain(&[true, false, true, true]);
        assert_eq!(p.counts(), [2, 1, 0]);
        assert_eq!(p.ids, vec![0, 2, 3]);
        assert_eq!(p.masses, vec![1.0, 3.0, 4.0]);
        assert_eq!(p.gas.as_ref().unwrap().internal_energy, vec![10.0, 30.0]);
        assert_eq!(p.gravity.as_ref().unwrap().potential.len(), 3);
        let id = p.unused_id();
        assert_eq!(id, 4);
        let k = p.push_sink(id, DVec3::ONE, DVec3::X, 2.0, 0.5, DVec3::Z);
        assert_eq!((k, p.counts()), (3, [2, 1, 1]));
        assert_eq!(p.kind_of(3), Kind::Sink);
        assert_eq!(p.sinks.as_ref().unwrap().spin, vec![DVec3::Z]);
        p.validate().unwrap();
        // Removing the collisionless particle keeps the sink's fields with the sink.
        p.retain(&[true, true, false, true]);
        assert_eq!(p.counts(), [2, 0, 1]);
        assert_eq!(p.ids, vec![0, 2, 4]);
        p.validate().unwrap();
        // Removing the sink, the particle with the largest identifier, does not free its
        // identifier: the next one is 5, not 4 again.
        p.retain(&[true, true, false]);
        assert_eq!(p.unused_id(), 5);
    }

    #[test]
    fn kinds_keep_their_blocks_and_fields_through_a_reorder() {
        // Two gas, two collisionless, two sinks; reverse each block.
        let n = 6;
        let mut p = Particles::with_kinds(
            (0..n).map(|i| DVec3::splat(i as f64)).collect(),
            vec![DVec3::ZERO; n],
            (1..=n).map(|m| m as f64).collect(),
            [2, 2, 2],
        );
        p.gas = Some(GasFields::new(vec![10.0, 20.0], vec![0.1, 0.2]));
        p.sinks = Some(SinkFields::new(vec![0.5, 0.6]));
        assert_eq!(p.range(Kind::Collisionless), 2..4);
        assert_eq!(p.kind_of(4), Kind::Sink);
        p.reorder(&[1, 0, 3, 2, 5, 4]);
        assert_eq!(p.ids, vec![1, 0, 3, 2, 5, 4]);
        assert_eq!(p.gas.as_ref().unwrap().internal_energy, vec![20.0, 10.0]);
        assert_eq!(p.sinks.as_ref().unwrap().accretion_radius, vec![0.6, 0.5]);
        assert!(p.validate().is_ok());
    }

    #[test]
    #[should_panic(expected = "within its kind block")]
    fn a_reorder_across_kind_blocks_is_refused() {
        let mut p = Particles::with_kinds(vec![DVec3::ZERO; 2], vec![DVec3::ZERO; 2], vec![1.0; 2], [1, 1, 0]);
        p.reorder(&[1, 0]);
    }

    #[test]
    fn validate_names_the_bad_particle() {
        let mut p =
            Particles::new(vec![DVec3::ZERO, DVec3::new(f64::NAN, 0.0, 0.0)], vec![DVec3::ZERO; 2], vec![1.0; 2]);
        assert_eq!(p.validate(), Err(CoreError::NonFinite { field: "position", particle: 1 }));
        p.positions[1] = DVec3::ONE;
        p.masses[0] = -1.0;
        assert!(matches!(p.validate(), Err(CoreError::NotPositive { field: "mass", particle: 0, .. })));
    }
}
