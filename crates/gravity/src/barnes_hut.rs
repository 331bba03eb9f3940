//! Barnes–Hut tree gravity (Barnes & Hut 1986) with monopole or quadrupole nodes, the
//! geometric and the GADGET relative opening criteria, and GADGET-2 spline softening.

use crate::interactions::{evaluate, evaluate_adaptive, evaluate_mixed, MixedLists, NodeList, ParticleList, SimdLevel};
use crate::local::{LocalExpansion, EXPANSION_SIDE_RATIO};
use crate::softening::SPLINE_SOFTENING_FACTOR;
use glam::DVec3;
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use treesph_core::{
    non_negative, positive, CoreError, Counter, FieldError, GravitySolver, Module, Particles, Targets, WorkLog,
};
use treesph_octree::{Octree, ReusedTree, TreeConfig, TreeUpdate};

/// Multipole order of node interactions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum MultipoleOrder {
    /// Mass at the centre of mass only.
    Monopole,
    /// Monopole plus traceless quadrupole (the dipole vanishes about the centre of mass).
    #[default]
    Quadrupole,
}

/// Floating-point precision of the tree walks' interaction sums.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Precision {
    /// Every interaction in f64.
    #[default]
    Double,
    /// The walk, positions and final sums in f64, each interaction and the lanes' partial sums
    /// in f32 (SWIFT's choice), about twice as many per instruction
    /// ([`crate::interactions::evaluate_mixed`]); its round-off stays far below the tree's
    /// truncation error. Fixed softening only.
    Mixed,
}

/// Which self-gravity solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
pub enum SolverKind {
    /// Barnes–Hut tree walks ([`BarnesHut`]).
    #[default]
    #[serde(rename = "barnes-hut")]
    BarnesHut,
    /// Direct summation, O(N²) ([`crate::DirectSummation`]): exact, for small N and tests.
    #[serde(rename = "direct")]
    Direct,
}

/// When a node may be used as a whole instead of being opened.
///
/// In both cases a node is always opened when the target lies within 1.2× the node's cube
/// (GADGET-2's guard against nodes whose centre of mass is far from their geometric centre) or
/// within the softening support `2.8 ε` of its centre of mass (so softened interactions are
/// always particle–particle and exact).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "criterion", rename_all = "snake_case", deny_unknown_fields)]
pub enum Opening {
    /// Barnes & Hut (1986): accept if `l / r < θ`, `l` the node's edge, `r` the distance to
    /// its centre of mass.
    Geometric {
        /// Opening angle θ.
        #[serde(default = "default_theta")]
        theta: f64,
    },
    /// GADGET's relative criterion (Springel 2005, eq. 18): accept a node if the size of its
    /// first neglected multipole term is below `α |a_old|`, with `a_old` the target's
    /// self-gravity acceleration from the previous evaluation. That term is `G M l² / r⁴` for
    /// monopole nodes (the quadrupole term) and `G M l³ / r⁵` for quadrupole nodes (the
    /// octupole term), as GADGET-4's tree walk scales it with its multipole order; and a node
    /// is always opened when `l / r > θ_max`, GADGET-4's guard against pathological errors at
    /// large angles (where `α |a_old|` is large compared with the node's own force). Without a
    /// previous acceleration (the first evaluation) the geometric criterion with `theta` is
    /// used.
    Relative {
        /// Tolerance α on the relative force error (GADGET's `ErrTolForceAcc`; 0.005 typical).
        #[serde(default = "default_alpha")]
        alpha: f64,
        /// θ for evaluations without a previous acceleration.
        #[serde(default = "default_theta", rename = "theta")]
        fallback_theta: f64,
        /// Largest opening angle ever accepted (GADGET-4's `ErrTolThetaMax`).
        #[serde(default = "default_theta_max")]
        theta_max: f64,
    },
}

impl Opening {
    /// The relative criterion with tolerance `alpha`, geometric `fallback_theta` for the first
    /// evaluation and GADGET-4's default θ_max.
    pub fn relative(alpha: f64, fallback_theta: f64) -> Self {
        Opening::Relative { alpha, fallback_theta, theta_max: default_theta_max() }
    }
}

impl Default for Opening {
    fn default() -> Self {
        Opening::Geometric { theta: default_theta() }
    }
}

fn default_theta() -> f64 {
    0.5
}
fn default_theta_max() -> f64 {
    // GADGET-4's example parameter files use ErrTolThetaMax = 1.0.
    1.0
}
fn default_alpha() -> f64 {
    0.005
}
fn one() -> f64 {
    1.0
}
fn default_leaf_size() -> usize {
    // Small leaves keep the lists short: with group walks of 32 on the Evrard scene to t = 0.8,
    // gravity takes 2.05 / 2.63 / 3.50 s with leaves of 4 / 8 / 16 (measured, same accuracy).
    4
}
fn default_group_size() -> usize {
    // Measured with the vectorised lists (AVX-512, 2 threads, release): gravity time on the
    // Evrard scene to t = 0.8 is 2.34 / 2.05 / 2.19 s for groups of 16 / 32 / 64 (4.43 s with
    // the earlier per-particle walks), on a 16k Plummer sphere over one crossing time
    // 7.81 / 4.58 / 4.15 / 4.15 s for 8 / 32 / 64 / 128 (8.61 s per particle). Since the lists
    // run faster (AVX-512 sums, then f32 terms) the walk is the larger share and larger groups
    // pay: on 2026-12-25, the default Evrard scene (mixed precision, individual steps, to t = 3)
    // spent 7.95 / 8.60 s in gravity with groups of 32, 6.52 / 7.28 s with 64, 5.58 / 5.99 /
    // 6.16 / 5.55 s with 96, 5.12 / 6.47 s with 128 and 5.30 / 6.10 s with 192 (alternated);
    // SWIFT's 10⁵ Evrard IC to t = 0.1 (global step, mixed) 2.68 / 2.70 s with 32, 1.66 / 2.08 s
    // with 64, 1.55 / 2.00 s with 96, 2.02 / 1.87 s with 128, 1.45 / 1.67 s with 192. Larger
    // groups do more interactions (6.4 → 8.8×10⁹ from 32 to 96 on the Evrard run) but never less
    // accurate ones: a node serves the group only if it passes the criterion for every target
    // (max |ΔE/E₀| there 9.71×10⁻⁴ with 32, 8.76×10⁻⁴ with 96). Beyond 96 the times are within
    // the machine's noise, and smaller groups keep small problems from becoming direct sums.
    96
}
fn default_eta() -> f64 {
    0.025
}

/// Parameters of self-gravity (the scene's `gravity` block, defined once here).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct GravityParams {
    /// Self-gravity solver.
    #[serde(default)]
    pub solver: SolverKind,
    /// Opening criterion (Barnes–Hut only).
    #[serde(default)]
    pub opening: Opening,
    /// Node multipole order (Barnes–Hut only).
    #[serde(default, rename = "multipole")]
    pub order: MultipoleOrder,
    /// Plummer-equivalent softening ε (a length) (GADGET-2 spline support 2.8 ε); 0 for
    /// Newtonian gravity.
    pub softening: f64,
    /// Gravitational constant G in code units.
    #[serde(default = "one")]
    pub gravitational_constant: f64,
    /// Tree leaf size (Barnes–Hut only).
    #[serde(default = "default_leaf_size")]
    pub leaf_size: usize,
    /// Targets per shared tree walk: the walk is made once for each group of at most this many
    /// nearby particles (a tree node), and its interaction lists serve them all.
    #[serde(default = "default_group_size")]
    pub group_size: usize,
    /// η in the gravity timestep `dt = sqrt(2 η ε / |a|)` (GADGET's `ErrTolIntAccuracy`).
    #[serde(default = "default_eta")]
    pub timestep_eta: f64,
    /// Adaptive softening for gas (Price & Monaghan 2007): each gas particle is softened by
    /// its own smoothing length (the spline support equals `h`, i.e. ε = h/2.8 in GADGET's
    /// Plummer-equivalent terms, the same kernel as the density), a pair feels the mean of its
    /// two softened forces, and the SPH force loop adds the correction that makes the
    /// softening's change with `h` conserve energy. `softening` then applies to the other
    /// particles. Needs the grad-h SPH scheme.
    #[serde(default)]
    pub adaptive_softening: bool,
    /// Precision of the interaction sums (Barnes–Hut only): `double`, or `mixed` (each
    /// interaction in f32 as SWIFT does, the walk and the sums in f64; its round-off, ~10⁻⁶
    /// of a force, is far below the tree's error; fixed softening only).
    #[serde(default)]
    pub precision: Precision,
    /// Far nodes through one local expansion per group (Barnes–Hut only; [`crate::local`]): a
    /// node the group accepts whose cube side is at least [`crate::local::EXPANSION_SIDE_RATIO`]
    /// times the half-diagonal of the group's box enters a Taylor expansion of the potential
    /// about the box's centre, evaluated once per target, instead of every target's list (the
    /// cell–group half of a fast multipole method). Off by default: measured, it saves a few
    /// per cent at 10⁶ in f64 and nothing in mixed precision (README).
    #[serde(default)]
    pub local_expansion: bool,
}

impl Default for GravityParams {
    fn default() -> Self {
        Self {
            solver: SolverKind::BarnesHut,
            gravitational_constant: 1.0,
            softening: 0.0,
            opening: Opening::default(),
            order: MultipoleOrder::Quadrupole,
            leaf_size: default_leaf_size(),
            group_size: default_group_size(),
            timestep_eta: default_eta(),
            adaptive_softening: false,
            precision: Precision::Double,
            local_expansion: false,
        }
    }
}

impl GravityParams {
    /// Checks that every parameter is finite and in range; errors name the field (relative to
    /// the gravity block).
    pub fn validate(&self) -> Result<(), FieldError> {
        positive("gravitational_constant", self.gravitational_constant)?;
        non_negative("softening", self.softening)?;
        match self.opening {
            Opening::Geometric { theta } => non_negative("opening.theta", theta)?,
            Opening::Relative { alpha, fallback_theta, theta_max } => {
                positive("opening.alpha", alpha)?;
                non_negative("opening.theta", fallback_theta)?;
                positive("opening.theta_max", theta_max)?;
            }
        }
        if self.leaf_size == 0 {
            return Err(FieldError::new("leaf_size", "must be at least 1"));
        }
        if self.group_size == 0 {
            return Err(FieldError::new("group_size", "must be at least 1"));
        }
        positive("timestep_eta", self.timestep_eta)?;
        if self.solver == SolverKind::Direct && self.opening != Opening::default() {
            return Err(FieldError::new("opening", "direct summation opens nothing: remove the opening block"));
        }
        if self.precision == Precision::Mixed && self.solver == SolverKind::Direct {
            return Err(FieldError::new(
                "precision",
                "mixed precision is a tree-walk option: direct summation is the f64 reference",
            ));
        }
        if self.local_expansion && self.solver == SolverKind::Direct {
            return Err(FieldError::new(
                "local_expansion",
                "local expansions are a tree-walk option: direct summation sums every pair",
            ));
        }
        if self.precision == Precision::Mixed && self.adaptive_softening {
            return Err(FieldError::new(
                "precision",
                "mixed precision needs fixed softening (adaptive softening sums in f64)",
            ));
        }
        Ok(())
    }

    /// The solver these parameters describe.
    pub fn build(&self) -> Box<dyn GravitySolver> {
        match self.solver {
            SolverKind::BarnesHut => Box::new(BarnesHut::new(*self)),
            SolverKind::Direct => {
                let mut direct = crate::DirectSummation::new(self.gravitational_constant, self.softening);
                direct.timestep_eta = self.timestep_eta;
                Box::new(direct)
            }
        }
    }
}

/// Tree gravity on an [`Octree`] built with multipoles (an extension trait, so that the tree
/// crate knows no force law).
pub trait TreeGravity {
    /// Adds tree-gravity acceleration and potential at the target particles (caller's order;
    /// every tree particle is a source) and returns the number of interactions.
    fn add_gravity(
        &self,
        params: &GravityParams,
        targets: Targets<'_>,
        previous_acceleration: Option<&[DVec3]>,
        acceleration: &mut [DVec3],
        potential: &mut [f64],
    ) -> u64;
}

/// Group walks (Barnes 1990; GADGET-4 and SWIFT walk the tree once per group of targets): the
/// tree is cut into groups, the largest nodes holding at most `group_size` particles (or
/// leaves). One walk per group collects the particles and multipole nodes that every target of
/// the group may use, in structure-of-arrays lists, which each target then sums
/// ([`crate::interactions::evaluate`], vectorised).
///
/// A node is accepted for the group only if the opening criterion holds for every point of the
/// group's tight bounding box: the distance to the node's centre of mass is taken from the
/// nearest point of the box, the "target inside the node" test from the box, and the relative
/// criterion's `|a_old|` is the smallest of the group's particles (SWIFT's choice for its
/// cell-based criterion). Every node a target uses thus passes that target's own criterion
/// (the group opens more nodes than each target's walk would). The lists depend on the group,
/// not on which of its particles are targets, so a partial evaluation is bit-identical to the
/// full one.
pub(crate) struct GroupWalk<'a> {
    pub(crate) tree: &'a Octree,
    pub(crate) params: &'a GravityParams,
    /// What the walk reads of every node it visits, one cache line per node ([`WalkRecord`]).
    records: Vec<WalkRecord>,
    pub(crate) level: SimdLevel,
    /// Adaptive softening: the tree carries each particle's spline support as its smoothing
    /// length ([`Octree::set_smoothing_lengths`]), and nodes are opened within the larger of
    /// the group's and the node's largest support.
    pub(crate) adaptive: bool,
    /// Mixed precision: the units of the f32 lists (the root cube's edge and the total mass),
    /// else `None`.
    pub(crate) mixed_units: Option<(f64, f64)>,
    /// Far nodes go into the group's local expansion ([`GravityParams::local_expansion`]).
    pub(crate) local: bool,
}

/// What a walk reads of each node it visits, in one 64-byte line: the opening test's centre of
/// mass, cube and (rounded) mass, and where the node's subtree ends; a second line holds what a
/// used node gives the lists (its moments, or a leaf's particles). The tree keeps these in two
/// arrays (its nodes and their moments), so every visit touched two or three lines; at
/// N = 10⁶ (122 MB of nodes and moments, beyond the last-level cache) the loads of those lines
/// were half of the walk's time. A node's full entries are read only where it is used: its
/// particles (leaves and the group), its quadrupole (accepted), its exact mass (the rare test
/// the rounded mass cannot decide).
#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct WalkRecord {
    centre_of_mass: DVec3,
    cube_centre: DVec3,
    cube_side: f64,
    /// The mass rounded to f32: the relative criterion decides on it wherever the rounding
    /// (a relative 2⁻²⁴) cannot change the decision ([`rounded_mass_decides`]).
    rounded_mass: f32,
    /// [`treesph_octree::Node::next`].
    next: u32,
    // Second line: what an accepted node adds to the lists, and a leaf's particles.
    mass: f64,
    quadrupole: [f64; 6],
    /// [`treesph_octree::Node::first`].
    first: u32,
    /// [`treesph_octree::Node::count`].
    count: u32,
}

impl WalkRecord {
    fn of(tree: &Octree) -> Vec<Self> {
        tree.nodes()
            .par_iter()
            .zip(tree.moments())
            .map(|(node, moments)| WalkRecord {
                centre_of_mass: moments.centre_of_mass,
                cube_centre: moments.cube_centre,
                cube_side: moments.cube_side,
                rounded_mass: moments.mass as f32,
                next: node.next,
                mass: moments.mass,
                quadrupole: moments.quadrupole,
                first: node.first,
                count: node.count,
            })
            .collect()
    }
}

/// Per-thread scratch lists of a group walk (reused, so the walks allocate nothing once warm).
#[derive(Default)]
pub(crate) struct Scratch {
    pub(crate) particles: ParticleList,
    pub(crate) nodes: NodeList,
    /// The particle list's supports (adaptive softening only).
    pub(crate) supports: Vec<f64>,
    /// The lists in f32 (mixed precision only).
    pub(crate) mixed: MixedLists,
    /// The nodes for the local expansion (with [`GravityParams::local_expansion`]).
    pub(crate) far: NodeList,
    /// Their local expansion about the group's centre.
    pub(crate) local: LocalExpansion,
    /// Nodes the walks visited since the last [`Scratch::clear`] ([`walk_statistics`]).
    pub(crate) visits: usize,
}

impl Scratch {
    /// Empties the lists for the next walk (keeping their capacity).
    pub(crate) fn clear(&mut self) {
        self.particles.clear();
        self.nodes.clear();
        self.supports.clear();
        self.far.clear();
        self.visits = 0;
    }

    /// The sources the lists and the local expansion hold (each an interaction of every
    /// target): particles, nodes and expanded nodes.
    pub(crate) fn sources(&self) -> usize {
        self.particles.len() + self.nodes.len() + self.far.len()
    }
}

impl<'a> GroupWalk<'a> {
    /// The walk for `tree` with `params` on the widest instruction set of this CPU.
    pub(crate) fn new(tree: &'a Octree, params: &'a GravityParams) -> Self {
        let mixed_units = (params.precision == Precision::Mixed).then(|| {
            let root = tree.moments().first().copied().unwrap_or_default();
            (root.cube_side, root.mass)
        });
        GroupWalk {
            tree,
            params,
            records: WalkRecord::of(tree),
            level: SimdLevel::detected(),
            adaptive: params.adaptive_softening,
            mixed_units,
            local: params.local_expansion,
        }
    }

    /// Readies the collected lists for evaluation: in mixed precision, rounds them to f32
    /// about the group's box centre `origin`.
    #[inline]
    pub(crate) fn prepare(&self, origin: DVec3, scratch: &mut Scratch) {
        if let Some((length, mass)) = self.mixed_units {
            scratch.mixed.set(&scratch.particles, &scratch.nodes, origin, length, mass);
        }
        if self.local {
            let quadrupole = self.params.order == MultipoleOrder::Quadrupole;
            scratch.local.reset(origin);
            treesph_core::cpu::widest(
                #[inline(always)]
                || scratch.local.add_nodes(&scratch.far, quadrupole),
            );
        }
    }

    /// One target's acceleration and potential (without G) from the prepared lists: `skip` is
    /// its index in the particle list (if it is there), `support` its spline support.
    #[inline]
    pub(crate) fn evaluate_target(
        &self,
        point: DVec3,
        skip: Option<usize>,
        support: f64,
        scratch: &Scratch,
    ) -> (DVec3, f64) {
        let quadrupole = self.params.order == MultipoleOrder::Quadrupole;
        let (particles, nodes) = (&scratch.particles, &scratch.nodes);
        let (acceleration, potential) = if self.adaptive {
            evaluate_adaptive(self.level, point, skip, support, particles, &scratch.supports, nodes, quadrupole)
        } else if self.mixed_units.is_some() {
            let double = || evaluate(self.level, point, skip, support, particles, nodes, quadrupole);
            evaluate_mixed(self.level, point, skip, support, &scratch.mixed, quadrupole, double)
        } else {
            evaluate(self.level, point, skip, support, particles, nodes, quadrupole)
        };
        if self.local {
            let (far_acceleration, far_potential) = scratch.local.evaluate(point);
            (acceleration + far_acceleration, potential + far_potential)
        } else {
            (acceleration, potential)
        }
    }

    /// Builds group `group`'s lists; returns the index in the particle list at which the
    /// group's own particles start.
    #[inline(always)]
    fn collect(&self, group: usize, min_previous_acceleration: f64, scratch: &mut Scratch) -> usize {
        scratch.clear();
        let own = &self.tree.nodes()[group];
        let (box_centre, box_half) = (own.box_centre, own.box_half);
        let everything = 0..self.tree.node_count();
        let support = self.group_support(group);
        self.collect_range(everything, group, box_centre, box_half, support, min_previous_acceleration, scratch, |_| {})
    }

    /// The spline support of group `group`'s targets: the largest of its particles' with
    /// adaptive softening, else the one fixed support.
    pub(crate) fn group_support(&self, group: usize) -> f64 {
        if self.adaptive {
            let own = &self.tree.nodes()[group];
            let slots = &self.tree.slot_smoothing_lengths()[own.first as usize..(own.first + own.count) as usize];
            slots.iter().copied().fold(0.0, f64::max)
        } else {
            SPLINE_SOFTENING_FACTOR * self.params.softening
        }
    }

    /// The walk over the nodes `range` (a subtree, or the whole array) for the group with the
    /// tight box (`box_centre`, `box_half`) and targets' spline support `support` whose node is
    /// `group` (`usize::MAX` for a group of another rank), appending to the scratch lists
    /// (with adaptive softening the particle list's supports too); returns where the group's own particles
    /// start in the particle list. In a tree that spans ranks, each placeholder the walk would
    /// open (or, for a leaf, use particle by particle) goes to `remote` instead: its owner
    /// continues the walk there ([`crate::distributed`]).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub(crate) fn collect_range(
        &self,
        range: std::ops::Range<usize>,
        group: usize,
        box_centre: DVec3,
        box_half: DVec3,
        support: f64,
        min_previous_acceleration: f64,
        scratch: &mut Scratch,
        mut remote: impl FnMut(usize),
    ) -> usize {
        let tree = self.tree;
        let params = self.params;
        let nodes = tree.nodes();
        let positions = tree.slot_positions();
        let masses = tree.slot_masses();
        let (slot_supports, node_supports) = if self.adaptive {
            (tree.slot_smoothing_lengths(), tree.node_max_smoothing_lengths())
        } else {
            (&[][..], &[][..])
        };
        let support2 = support * support;
        let quadrupole = params.order == MultipoleOrder::Quadrupole;
        let (theta2, relative_bound) = match params.opening {
            Opening::Geometric { theta } => (theta * theta, None),
            Opening::Relative { alpha, fallback_theta, theta_max } => {
                if min_previous_acceleration > 0.0 {
                    (theta_max * theta_max, Some(alpha * min_previous_acceleration / params.gravitational_constant))
                } else {
                    (fallback_theta * fallback_theta, None)
                }
            }
        };
        // A node much larger than the group goes into the local expansion about the box's
        // centre (`crate::local`: its error then stays below the node's own truncation error).
        let expand_side2 = if self.local {
            EXPANSION_SIDE_RATIO * EXPANSION_SIDE_RATIO * box_half.length_squared()
        } else {
            f64::INFINITY
        };
        let records = &self.records;
        let distributed = tree.distribution().is_some();
        let mut own_start = 0;
        let mut n = range.start;
        let end = range.end;
        let mut visits = 0;
        while n < end {
            visits += 1;
            let record = &records[n];
            let next = record.next as usize;
            prefetch(records, next);
            if n == group {
                own_start = scratch.particles.len();
            }
            // A leaf's subtree is itself, and so is a childless placeholder of another rank's
            // node (no particles here); a node with particles whose subtree is itself is a
            // leaf. So the node array (another line, at N = 10⁶ mostly a miss) is read only
            // for placeholders, and a leaf's particles come from the record's second line.
            if n == group || (next == n + 1 && (record.count > 0 || nodes[n].leaf)) {
                debug_assert!(n == group || nodes[n].leaf);
                let particles = record.first as usize..(record.first + record.count) as usize;
                if record.count == 0 {
                    // Only a placeholder of another rank's leaf is a leaf without particles.
                    remote(n);
                }
                for s in particles.clone() {
                    scratch.particles.push(positions[s], masses[s]);
                }
                if self.adaptive {
                    scratch.supports.extend_from_slice(&slot_supports[particles]);
                }
                n = next;
                continue;
            }
            if n < group && group < next {
                // An ancestor of the group: it holds the targets, so it is opened.
                n += 1;
                continue;
            }
            // Nearest point of the group's box to the centre of mass.
            let gap = ((record.centre_of_mass - box_centre).abs() - box_half).max(DVec3::ZERO);
            let r2 = gap.length_squared();
            let side = record.cube_side;
            // GADGET-2's guard: open if any target may lie within 1.2× the node's cube.
            let inside = ((box_centre - record.cube_centre).abs() - box_half).max_element() < 0.6 * side;
            // Softened pairs are summed particle by particle: a node is used whole only beyond
            // the softening of the group's targets and of its own particles.
            let softened_reach2 =
                if self.adaptive { support2.max(node_supports[n] * node_supports[n]) } else { support2 };
            let accept = !inside
                && r2 > softened_reach2
                && side * side < theta2 * r2
                && match relative_bound {
                    None => true,
                    // The first neglected term: M l²/r⁴ (monopole), M l³/r⁵ (quadrupole),
                    // decided on the rounded mass where it can be, else on the exact one.
                    Some(bound) => {
                        let (power, rhs) = if quadrupole {
                            (side * side * side, bound * r2 * r2)
                        } else {
                            (side * side, bound * r2 * r2)
                        };
                        rounded_mass_decides(record.rounded_mass as f64 * power, rhs, r2, quadrupole).unwrap_or_else(
                            || {
                                let mass = record.mass;
                                if quadrupole {
                                    quadrupole_bound_holds(mass * side * side * side, rhs, r2)
                                } else {
                                    mass * side * side <= rhs
                                }
                            },
                        )
                    }
                };
            if accept {
                if side * side >= expand_side2 {
                    scratch.far.push(record.centre_of_mass, record.mass, &record.quadrupole);
                } else {
                    scratch.nodes.push(record.centre_of_mass, record.mass, &record.quadrupole);
                }
                n = next;
            } else if distributed
                && nodes[n].count == 0
                && tree.distribution().is_some_and(|d| d.remote_node(n).is_some())
            {
                remote(n);
                n = next;
            } else {
                n += 1;
            }
        }
        scratch.visits += visits;
        own_start
    }
}

/// What the group walks of one evaluation do, counted ([`walk_statistics`]): how the work of
/// a gravity evaluation grows with N, apart from how fast each step of it runs.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct WalkStatistics {
    /// Groups (one walk each).
    pub groups: u64,
    /// Targets (every particle).
    pub targets: u64,
    /// Nodes the walks visited (tested, opened or used).
    pub visits: u64,
    /// Multipole terms summed: each target's node-list entries.
    pub node_terms: u64,
    /// Particle terms summed: each target's particle-list entries, itself excluded.
    pub particle_terms: u64,
}

/// Counts the group walks of one evaluation of every particle of `tree` with `params` (as
/// [`TreeGravity::add_gravity`] with no previous accelerations walks them), without the sums.
pub fn walk_statistics(tree: &Octree, params: &GravityParams) -> WalkStatistics {
    assert!(tree.has_multipoles(), "gravity needs a tree built with multipoles");
    let walk = GroupWalk::new(tree, params);
    tree.groups(params.group_size)
        .into_par_iter()
        .map_init(Scratch::default, |scratch, group| {
            walk.collect(group as usize, 0.0, scratch);
            let targets = tree.nodes()[group as usize].count as u64;
            WalkStatistics {
                groups: 1,
                targets,
                visits: scratch.visits as u64,
                node_terms: targets * (scratch.nodes.len() + scratch.far.len()) as u64,
                particle_terms: targets * (scratch.particles.len() as u64 - 1),
            }
        })
        .reduce(WalkStatistics::default, |a, b| WalkStatistics {
            groups: a.groups + b.groups,
            targets: a.targets + b.targets,
            visits: a.visits + b.visits,
            node_terms: a.node_terms + b.node_terms,
            particle_terms: a.particle_terms + b.particle_terms,
        })
}

/// The relative criterion's quadrupole test `M l³ ≤ (α |a_old| / G) r⁴ · √r²` as the walk has
/// always taken it (`lhs <= rhs * r2.sqrt()`), with `lhs = M l³` and `rhs = bound r⁴`, but
/// decided from the squares (`lhs²` against `rhs² r²`) wherever they differ by more than their
/// round-off, so that the square root, a few per cent of a run's time in the walk, is taken only
/// within 10⁻¹² of the boundary. Each square carries at most a few ulps of relative error, and
/// the product `rhs · √r²` squared lies within a few ulps of `rhs² r²`, so outside the 10⁻¹²
/// band both decide alike; squares that are not normal numbers (overflow, underflow, zero)
/// (an intermediate too) take the square root. The same decisions, so the same bits.
#[inline(always)]
fn quadrupole_bound_holds(lhs: f64, rhs: f64, r2: f64) -> bool {
    let (lhs2, rhs_squared) = (lhs * lhs, rhs * rhs);
    let rhs2 = rhs_squared * r2;
    if lhs2.is_normal() && rhs_squared.is_normal() && rhs2.is_normal() {
        if lhs2 < rhs2 * (1.0 - 1e-12) {
            return true;
        }
        if lhs2 > rhs2 * (1.0 + 1e-12) {
            return false;
        }
    }
    lhs <= rhs * r2.sqrt()
}

/// Asks for `records[n]`'s first line ahead of its use: the walk goes on either at the next node
/// in the array, which the hardware fetches ahead, or past the subtree (`next`), which it does
/// not.
#[inline(always)]
fn prefetch(records: &[WalkRecord], n: usize) {
    #[cfg(target_arch = "x86_64")]
    if let Some(record) = records.get(n) {
        // SAFETY: a prefetch is a hint; it reads nothing and cannot fault.
        unsafe {
            std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>((record as *const WalkRecord).cast())
        };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (records, n);
}

/// The relative criterion's test (`lhs ≤ rhs · √r²` for quadrupoles, `lhs ≤ rhs` for
/// monopoles) with `lhs` formed from the f32-rounded mass: decided where `lhs` is more than
/// 10⁻⁶ (relative) from the boundary, which the rounding (2⁻²⁴ ≈ 6×10⁻⁸) and the products'
/// round-off (a few 10⁻¹⁶) cannot cross, so the decision is the exact mass's; `None` inside
/// that band or where a square is not a normal number (a zero or subnormal mass among them).
#[inline(always)]
fn rounded_mass_decides(lhs: f64, rhs: f64, r2: f64, quadrupole: bool) -> Option<bool> {
    const BAND: f64 = 1e-6;
    let (lhs, rhs) = if quadrupole { (lhs * lhs, rhs * rhs * r2) } else { (lhs, rhs) };
    if !(lhs.is_normal() && rhs.is_normal()) {
        return None;
    }
    if lhs < rhs * (1.0 - 2.0 * BAND) {
        Some(true)
    } else if lhs > rhs * (1.0 + 2.0 * BAND) {
        Some(false)
    } else {
        None
    }
}

/// Which of the tree's slots hold targets: `None` for every particle, else one flag per slot
/// (the target list is in the caller's order, the walks run in slot order).
pub(crate) fn target_slots(tree: &Octree, targets: Targets<'_>) -> Option<Vec<bool>> {
    let Targets::Only(list) = targets else {
        return None;
    };
    let mut slot_of = vec![0u32; tree.len()];
    for (s, &i) in tree.order().iter().enumerate() {
        slot_of[i as usize] = s as u32;
    }
    let mut mark = vec![false; tree.len()];
    for &i in list {
        mark[slot_of[i as usize] as usize] = true;
    }
    Some(mark)
}

/// One target's acceleration and potential (without G) and its interaction count.
type TargetResult = (DVec3, f64, u64);

impl TreeGravity for Octree {
    fn add_gravity(
        &self,
        params: &GravityParams,
        targets: Targets<'_>,
        previous_acceleration: Option<&[DVec3]>,
        acceleration: &mut [DVec3],
        potential: &mut [f64],
    ) -> u64 {
        assert!(self.has_multipoles(), "gravity needs a tree built with multipoles");
        assert_eq!(acceleration.len(), self.len());
        assert_eq!(potential.len(), self.len());
        let g = params.gravitational_constant;
        let order = self.order();
        let nodes = self.nodes();
        // Which slots are targets.
        let is_target = target_slots(self, targets);
        let targeted = |s: usize| is_target.as_ref().is_none_or(|m| m[s]);
        let adaptive = params.adaptive_softening;
        assert!(
            !adaptive || self.slot_smoothing_lengths().len() == self.len(),
            "adaptive softening needs the supports set on the tree"
        );
        let walk = GroupWalk::new(self, params);
        let support = SPLINE_SOFTENING_FACTOR * params.softening;
        // Results in slot order, one contiguous range per group.
        let mut results: Vec<TargetResult> = vec![(DVec3::ZERO, 0.0, 0u64); self.len()];
        let mut ranges: Vec<(u32, &mut [TargetResult])> = Vec::new();
        let mut rest = results.as_mut_slice();
        for group in self.groups(params.group_size) {
            let count = nodes[group as usize].count as usize;
            let (mine, tail) = rest.split_at_mut(count);
            ranges.push((group, mine));
            rest = tail;
        }
        ranges.into_par_iter().for_each_init(Scratch::default, |scratch, (group, out)| {
            let node = &nodes[group as usize];
            let first = node.first as usize;
            let slots = first..first + node.count as usize;
            if !slots.clone().any(targeted) {
                return;
            }
            let a_old = slots
                .clone()
                .map(|s| previous_acceleration.map_or(0.0, |a| a[order[s] as usize].length()))
                .fold(f64::INFINITY, f64::min);
            // The walk compiled for AVX2 where the CPU has it (same bits: `treesph_core::cpu`).
            let own_start = treesph_core::cpu::widest(
                #[inline(always)]
                || walk.collect(group as usize, a_old, scratch),
            );
            let interactions = (scratch.sources() - 1) as u64;
            walk.prepare(node.box_centre, scratch);
            for (k, s) in slots.enumerate() {
                if !targeted(s) {
                    continue;
                }
                let point = self.slot_positions()[s];
                let target_support = if adaptive { self.slot_smoothing_lengths()[s] } else { support };
                let (a, p) = walk.evaluate_target(point, Some(own_start + k), target_support, scratch);
                out[k] = (a, p, interactions);
            }
        });
        let mut total = 0;
        for (s, &(a, p, c)) in results.iter().enumerate() {
            if targeted(s) {
                let i = order[s] as usize;
                acceleration[i] += g * a;
                potential[i] += g * p;
                total += c;
            }
        }
        total
    }
}

/// Barnes–Hut self-gravity as a [`GravitySolver`]: builds a tree with multipoles (charged to
/// [`Module::TreeBuild`]) and walks it (charged to [`Module::Gravity`]). By default the tree
/// is built at every call; with [`GravitySolver::set_tree_rebuild_fraction`] it is kept and
/// refit between builds ([`ReusedTree`]), which gives the same forces to the tree's accuracy
/// (the refit moments are exact; only which nodes the walks open changes).
#[derive(Debug, Clone)]
pub struct BarnesHut {
    /// Parameters.
    pub params: GravityParams,
    tree: ReusedTree,
    /// Per-particle spline supports (adaptive softening), set before each call.
    supports: Option<Vec<f64>>,
}

impl BarnesHut {
    /// A solver with the given parameters (validated on each call).
    pub fn new(params: GravityParams) -> Self {
        Self { params, tree: ReusedTree::new(0.0), supports: None }
    }
}

impl GravitySolver for BarnesHut {
    fn name(&self) -> &str {
        "barnes-hut"
    }

    fn accumulate(
        &mut self,
        positions: &[DVec3],
        masses: &[f64],
        targets: Targets<'_>,
        previous_acceleration: Option<&[DVec3]>,
        acceleration: &mut [DVec3],
        potential: &mut [f64],
        work: &mut WorkLog,
    ) -> Result<(), CoreError> {
        self.params.validate().map_err(|e| CoreError::from(e.within("gravity")))?;
        let config = TreeConfig { leaf_size: self.params.leaf_size, multipoles: true };
        let target_count = targets.len(positions.len());
        let (mut tree, update) =
            work.time(Module::TreeBuild, |_| self.tree.acquire(positions, Some(masses), config, target_count))?;
        work.count(if update == TreeUpdate::Built { Counter::TreeBuilds } else { Counter::TreeRefits }, 1);
        work.count(Counter::MultipoleNodes, tree.node_count() as u64);
        let mut params = self.params;
        params.adaptive_softening = self.supports.is_some();
        if let Some(supports) = &self.supports {
            if supports.len() != positions.len() {
                return Err(CoreError::InvalidInput("one softening support per particle is needed".into()));
            }
            work.time(Module::TreeBuild, |_| tree.set_smoothing_lengths(supports));
        }
        let interactions = work.time(Module::Gravity, |_| {
            tree.add_gravity(&params, targets, previous_acceleration, acceleration, potential)
        });
        work.count(Counter::GravityInteractions, interactions);
        self.tree.keep(tree);
        Ok(())
    }

    fn set_tree_rebuild_fraction(&mut self, fraction: f64) {
        self.tree = ReusedTree::new(fraction);
    }

    fn particles_rearranged(&mut self) {
        self.tree.forget();
    }

    fn particles_removed(&mut self, new_index: &[u32]) {
        self.tree.remove_particles(new_index);
    }

    fn limit_timesteps(&self, particles: &Particles, limits: &mut [f64]) {
        crate::softening::limit_timesteps_on_lengths(
            particles,
            self.params.timestep_eta,
            self.params.softening,
            self.supports.is_some(),
            limits,
        );
    }

    fn uses_previous_acceleration(&self) -> bool {
        matches!(self.params.opening, Opening::Relative { .. })
    }

    fn set_softening_supports(&mut self, supports: Option<&[f64]>) -> Result<(), CoreError> {
        crate::direct::store_supports(&mut self.supports, supports)
    }
}

#[cfg(test)]
mod tests {
    use super::{quadrupole_bound_holds, rounded_mass_decides, walk_statistics, GravityParams, TreeGravity};
    use rand::{rngs::StdRng, Rng, SeedableRng};
    use treesph_core::{DVec3, Targets};
    use treesph_octree::{Octree, TreeConfig};

    #[test]
    fn the_counted_walk_terms_are_the_evaluations_interactions() {
        // A clustered cloud of 20,000 points (groups of several sizes, multipoles and
        // particles in every list): the terms the statistics count are those the evaluation
        // sums, every particle is a target of exactly one group, and a walk visits at least
        // the root and its own group's leaves.
        let mut rng = StdRng::seed_from_u64(9);
        let positions: Vec<DVec3> = (0..20_000)
            .map(|_| {
                let p = DVec3::new(rng.gen(), rng.gen(), rng.gen());
                p * p * p
            })
            .collect();
        let masses = vec![1.0 / 20_000.0; positions.len()];
        let params = GravityParams { softening: 0.001, ..Default::default() };
        let tree =
            Octree::build(&positions, Some(&masses), TreeConfig { leaf_size: params.leaf_size, multipoles: true })
                .unwrap();
        let (mut acceleration, mut potential) = (vec![DVec3::ZERO; positions.len()], vec![0.0; positions.len()]);
        let interactions = tree.add_gravity(&params, Targets::All, None, &mut acceleration, &mut potential);
        let counted = walk_statistics(&tree, &params);
        assert_eq!(counted.node_terms + counted.particle_terms, interactions);
        assert_eq!(counted.targets, positions.len() as u64);
        assert_eq!(counted.groups, tree.groups(params.group_size).len() as u64);
        assert!(counted.node_terms > 0 && counted.particle_terms > 0);
        assert!(counted.visits >= 2 * counted.groups, "{counted:?}");
    }

    #[test]
    fn the_squared_quadrupole_test_decides_as_the_square_root_does() {
        // Random magnitudes over the whole f64 range, and points a few ulps either side of the
        // boundary (where squares alone would decide some cases wrongly), plus zeros.
        let exact = |lhs: f64, rhs: f64, r2: f64| lhs <= rhs * r2.sqrt();
        let mut rng = StdRng::seed_from_u64(3);
        let mut near = 0;
        for _ in 0..200_000 {
            let r2 = 10f64.powf(rng.gen_range(-300.0..300.0));
            let rhs = 10f64.powf(rng.gen_range(-300.0..300.0));
            let boundary = rhs * r2.sqrt();
            let lhs = if rng.gen_bool(0.5) {
                // Within ±4 ulps of the boundary.
                let bits = boundary.to_bits() as i64 + rng.gen_range(-4..=4);
                near += 1;
                f64::from_bits(bits.max(0) as u64)
            } else {
                boundary * 10f64.powf(rng.gen_range(-3.0..3.0))
            };
            assert_eq!(quadrupole_bound_holds(lhs, rhs, r2), exact(lhs, rhs, r2), "{lhs:e} {rhs:e} {r2:e}");
        }
        assert!(near > 90_000);
        for (lhs, rhs, r2) in [(0.0, 1.0, 1.0), (1.0, 0.0, 1.0), (0.0, 0.0, 1.0), (1e-320, 1e-170, 1e-300)] {
            assert_eq!(quadrupole_bound_holds(lhs, rhs, r2), exact(lhs, rhs, r2));
        }
    }

    #[test]
    fn the_rounded_mass_decides_only_where_the_exact_mass_decides_alike() {
        // Masses over a wide range, each criterion (quadrupole and monopole) placed so that the
        // exact mass's lhs lies within 10⁻⁵ of the boundary or within a factor 10 of it: every
        // decision the f32-rounded mass makes must be the exact mass's; near the boundary some
        // must be left to the exact mass (the band is exercised), far from it none.
        let mut rng = StdRng::seed_from_u64(5);
        let (mut undecided_near, mut decided_far, mut far) = (0, 0, 0);
        for k in 0..200_000 {
            let quadrupole = k % 2 == 0;
            let mass = 10f64.powf(rng.gen_range(-30.0..30.0));
            let side = 10f64.powf(rng.gen_range(-5.0..5.0));
            let r2 = 10f64.powf(rng.gen_range(-8.0..8.0));
            let power = if quadrupole { side * side * side } else { side * side };
            let exact_lhs = if quadrupole { mass * side * side * side } else { mass * side * side };
            let is_near = rng.gen_bool(0.5);
            let offset = if is_near { 1.0 + rng.gen_range(-1e-5..1e-5) } else { 10f64.powf(rng.gen_range(-1.0..1.0)) };
            // rhs such that lhs / boundary = offset.
            let rhs = if quadrupole { exact_lhs / offset / r2.sqrt() } else { exact_lhs / offset };
            let exact = if quadrupole { quadrupole_bound_holds(exact_lhs, rhs, r2) } else { exact_lhs <= rhs };
            match rounded_mass_decides((mass as f32) as f64 * power, rhs, r2, quadrupole) {
                Some(decision) => {
                    assert_eq!(
                        decision, exact,
                        "mass {mass:e} side {side:e} r2 {r2:e} rhs {rhs:e} quadrupole {quadrupole}"
                    );
                    if !is_near {
                        decided_far += 1;
                    }
                }
                None if is_near => undecided_near += 1,
                None => {}
            }
            if !is_near {
                far += 1;
            }
        }
        assert!(undecided_near > 10_000, "the band is exercised: {undecided_near}");
        assert_eq!(decided_far, far, "outside the band every case is decided");
        // A zero or subnormal mass is left to the exact test.
        assert_eq!(rounded_mass_decides(0.0, 1.0, 1.0, true), None);
        assert_eq!(rounded_mass_decides(1e-310, 1.0, 1.0, false), None);
    }
}
