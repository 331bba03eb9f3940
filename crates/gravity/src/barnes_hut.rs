//! Barnes–Hut tree gravity (Barnes & Hut 1986) with monopole or quadrupole nodes, the
//! geometric and the GADGET relative opening criteria, and GADGET-2 spline softening.

use crate::softening::{softened_interaction, SPLINE_SOFTENING_FACTOR};
use glam::DVec3;
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use treesph_core::{
    non_negative, positive, CoreError, Counter, FieldError, GravitySolver, Module, Particles, Targets, WorkLog,
};
use treesph_octree::{Octree, TreeConfig};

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
    // Per-particle walks favour small leaves: on the Evrard scene leaf 4 spends 40 % less time
    // in gravity than leaf 16 and 15 % less than 8 (measured, same accuracy).
    4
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
    /// Plummer-equivalent softening ε [length] (GADGET-2 spline support 2.8 ε); 0 for
    /// Newtonian gravity.
    pub softening: f64,
    /// Gravitational constant G in code units.
    #[serde(default = "one")]
    pub gravitational_constant: f64,
    /// Tree leaf size (Barnes–Hut only).
    #[serde(default = "default_leaf_size")]
    pub leaf_size: usize,
    /// η in the gravity timestep `dt = sqrt(2 η ε / |a|)` (GADGET's `ErrTolIntAccuracy`).
    #[serde(default = "default_eta")]
    pub timestep_eta: f64,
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
            timestep_eta: default_eta(),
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
        positive("timestep_eta", self.timestep_eta)?;
        if self.solver == SolverKind::Direct && self.opening != Opening::default() {
            return Err(FieldError::new("opening", "direct summation opens nothing: remove the opening block"));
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

/// One target's tree walk: returns acceleration and potential (without G) and the number of
/// interactions. `slot` is the target's own slot (excluded from the sum).
#[inline]
fn gravity_walk(tree: &Octree, slot: usize, params: &GravityParams, previous_acceleration: f64) -> (DVec3, f64, u64) {
    let positions = tree.slot_positions();
    let masses = tree.slot_masses();
    let nodes = tree.nodes();
    let all_moments = tree.moments();
    {
        let point = positions[slot];
        let support = SPLINE_SOFTENING_FACTOR * params.softening;
        let support2 = support * support;
        let quadrupole = params.order == MultipoleOrder::Quadrupole;
        // Either θ² (geometric) or α|a_old|/G with the θ_max guard (relative) decides
        // acceptance.
        let (theta2, relative_bound) = match params.opening {
            Opening::Geometric { theta } => (theta * theta, None),
            Opening::Relative { alpha, fallback_theta, theta_max } => {
                if previous_acceleration > 0.0 {
                    (theta_max * theta_max, Some(alpha * previous_acceleration / params.gravitational_constant))
                } else {
                    (fallback_theta * fallback_theta, None)
                }
            }
        };
        let mut acc = DVec3::ZERO;
        let mut pot = 0.0;
        let mut interactions = 0u64;
        let mut n = 0;
        let end = nodes.len();
        while n < end {
            let node = &nodes[n];
            if node.leaf {
                for s in node.first as usize..(node.first + node.count) as usize {
                    if s == slot {
                        continue;
                    }
                    let dx = point - positions[s];
                    let r2 = dx.length_squared();
                    if r2 == 0.0 && support == 0.0 {
                        // Coincident points without softening: the pair force is undefined;
                        // it is taken as zero (documented; softening removes the case).
                        continue;
                    }
                    let (g, phi) = softened_interaction(masses[s], r2, support);
                    acc -= g * dx;
                    pot += phi;
                }
                interactions += node.count as u64;
                n = node.next as usize;
                continue;
            }
            let moments = &all_moments[n];
            let dx = point - moments.centre_of_mass;
            let r2 = dx.length_squared();
            let side = moments.cube_side;
            let inside = (point - moments.cube_centre).abs().max_element() < 0.6 * side;
            let accept = !inside
                && r2 > support2
                && side * side < theta2 * r2
                && match relative_bound {
                    None => true,
                    // The first neglected term: M l²/r⁴ (monopole), M l³/r⁵ (quadrupole).
                    Some(bound) if quadrupole => moments.mass * side * side * side <= bound * r2 * r2 * r2.sqrt(),
                    Some(bound) => moments.mass * side * side <= bound * r2 * r2,
                };
            if !accept {
                n += 1;
                continue;
            }
            let inv_r2 = 1.0 / r2;
            let inv_r = inv_r2.sqrt();
            let inv_r3 = inv_r * inv_r2;
            acc -= moments.mass * inv_r3 * dx;
            pot -= moments.mass * inv_r;
            if quadrupole {
                // φ_Q = −(xᵀQx)/(2r⁵);  a_Q = Qx/r⁵ − (5/2)(xᵀQx) x/r⁷  (Springel et al. 2001, eq. 3; the Taylor expansion of −GM/|x|).
                let q = &moments.quadrupole;
                let qx = DVec3::new(
                    q[0] * dx.x + q[3] * dx.y + q[4] * dx.z,
                    q[3] * dx.x + q[1] * dx.y + q[5] * dx.z,
                    q[4] * dx.x + q[5] * dx.y + q[2] * dx.z,
                );
                let xqx = dx.dot(qx);
                let inv_r5 = inv_r3 * inv_r2;
                acc += inv_r5 * qx - 2.5 * xqx * inv_r5 * inv_r2 * dx;
                pot -= 0.5 * xqx * inv_r5;
            }
            interactions += 1;
            n = node.next as usize;
        }
        (acc, pot, interactions)
    }
}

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
        let walk = |s: usize| {
            let a_old = previous_acceleration.map_or(0.0, |a| a[order[s] as usize].length());
            gravity_walk(self, s, params, a_old)
        };
        let mut total = 0;
        match targets {
            Targets::All => {
                let results: Vec<(DVec3, f64, u64)> =
                    (0..self.len()).into_par_iter().with_min_len(16).map(walk).collect();
                for (s, (a, p, c)) in results.into_iter().enumerate() {
                    let i = order[s] as usize;
                    acceleration[i] += g * a;
                    potential[i] += g * p;
                    total += c;
                }
            }
            Targets::Only(list) => {
                // The targets' slots, walked in slot (Morton) order for locality; each result
                // is the same walk the full evaluation makes, so it is bit-identical to it.
                let mut slot_of = vec![0u32; self.len()];
                for (s, &i) in order.iter().enumerate() {
                    slot_of[i as usize] = s as u32;
                }
                let mut slots: Vec<u32> = list.iter().map(|&i| slot_of[i as usize]).collect();
                slots.sort_unstable();
                let results: Vec<(DVec3, f64, u64)> =
                    slots.par_iter().with_min_len(16).map(|&s| walk(s as usize)).collect();
                for (&s, (a, p, c)) in slots.iter().zip(results) {
                    let i = order[s as usize] as usize;
                    acceleration[i] += g * a;
                    potential[i] += g * p;
                    total += c;
                }
            }
        }
        total
    }
}

/// Barnes–Hut self-gravity as a [`GravitySolver`]: builds a tree with multipoles on every
/// call (charged to [`Module::TreeBuild`]) and walks it (charged to [`Module::Gravity`]).
#[derive(Debug, Clone)]
pub struct BarnesHut {
    /// Parameters.
    pub params: GravityParams,
}

impl BarnesHut {
    /// A solver with the given parameters (validated on each call).
    pub fn new(params: GravityParams) -> Self {
        Self { params }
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
        let tree = work.time(Module::TreeBuild, |_| Octree::build(positions, Some(masses), config))?;
        work.count(Counter::TreeBuilds, 1);
        work.count(Counter::MultipoleNodes, tree.node_count() as u64);
        let params = self.params;
        let interactions = work.time(Module::Gravity, |_| {
            tree.add_gravity(&params, targets, previous_acceleration, acceleration, potential)
        });
        work.count(Counter::GravityInteractions, interactions);
        Ok(())
    }

    fn limit_timesteps(&self, particles: &Particles, limits: &mut [f64]) {
        crate::softening::limit_self_gravity_timesteps(
            particles,
            self.params.timestep_eta,
            self.params.softening,
            limits,
        );
    }

    fn uses_previous_acceleration(&self) -> bool {
        matches!(self.params.opening, Opening::Relative { .. })
    }
}
