//! The force loop with each pair visited once, for sync points where every particle is a
//! target (every step of a global-step run, and the sync points where the longest bin closes,
//! which carry most of the particle-updates of an individual-step run).
//!
//! The gather loop evaluates each pair from both sides: `i` finds `j` and sums `j`'s
//! contribution, and later `j` finds `i` and does the same arithmetic again. Here the
//! neighbour tree is cut into cells, the first nodes down from the root with at most
//! [`CELL_PARTICLES`] particles (contiguous slot ranges); every pair of cells whose boxes come
//! within the larger of their largest smoothing lengths is visited once (SWIFT's pair tasks),
//! each particle of the first cell tests those of the second (after a test of its own reach
//! against the second's box), and each accepted pair's terms are computed once
//! ([`PairForce::pair_both`]) and added to both particles.
//!
//! No two threads write one particle, and every particle's sums are added in an order fixed by
//! the tree alone: the cell pairs are coloured greedily (in cell order, each pair the first
//! round in which neither of its cells has a pair yet) and the rounds run one after another,
//! the pairs of a round in parallel. A cell appears at most once per round, so within a round
//! its particles are written by one task, and across rounds in round order, whatever the
//! number of threads: the results are bit-identical on one and two threads. They differ from
//! the gather loop's only in the order of the additions (the pair terms are the same bits).

use crate::scheme::{ForceInput, ForceOutput, PairForce};
use crate::Viscosity;
use glam::DVec3;
use rayon::prelude::*;
use treesph_core::Domain;
use treesph_kernels::Kernel;
use treesph_octree::Octree;

/// Particles per cell at most. On the Evrard sphere (10⁴ particles, global step, to t = 0.6)
/// the force loop took 0.84, 0.81 and 0.80 of the gather loop's time with 32, 48 and 64 (and
/// 0.87 with 96 on the loop benchmark's 10⁵ sphere against 0.91 with 64): larger cells test
/// more candidates per particle, smaller ones pay more per task.
const CELL_PARTICLES: usize = 64;

/// The cells of a neighbour tree and their interacting pairs, in rounds.
pub(crate) struct CellPairs {
    /// Node index of each cell, in node (slot) order.
    cells: Vec<u32>,
    /// The pairs `(a, b)` of cell numbers, `a ≤ b`, of each round.
    rounds: Vec<Vec<(u32, u32)>>,
}

impl CellPairs {
    /// The pairs of cells of `tree` (whose smoothing lengths are set) that may hold a pair
    /// with `r < max(h_i, h_j)`: boxes within the larger of the two cells' largest `h`, found
    /// by one walk per cell, and coloured into rounds (module documentation).
    pub(crate) fn new(tree: &Octree, domain: &Domain) -> Self {
        let nodes = tree.nodes();
        let largest_h = tree.node_max_smoothing_lengths();
        let mut cells: Vec<u32> = Vec::new();
        let mut n = 0;
        while n < nodes.len() {
            let node = &nodes[n];
            if node.count as usize <= CELL_PARTICLES || node.leaf {
                if node.count > 0 {
                    cells.push(n as u32);
                }
                n = node.next as usize;
            } else {
                n += 1;
            }
        }
        let mut cell_number = vec![u32::MAX; nodes.len()];
        for (k, &n) in cells.iter().enumerate() {
            cell_number[n as usize] = k as u32;
        }
        // Each cell's partners at or after it: a walk from the root that stops at cells (the
        // relation is symmetric, so each pair is found from its first cell).
        let partners: Vec<Vec<u32>> = cells
            .par_iter()
            .enumerate()
            .map(|(a, &cell)| {
                let own = &nodes[cell as usize];
                let own_h = largest_h[cell as usize];
                let mut out = Vec::new();
                let mut n = 0;
                while n < nodes.len() {
                    let node = &nodes[n];
                    let gap = (domain.separation(own.box_centre, node.box_centre).abs() - node.box_half - own.box_half)
                        .max(DVec3::ZERO);
                    let reach = own_h.max(largest_h[n]);
                    if gap.length_squared() >= reach * reach {
                        n = node.next as usize;
                        continue;
                    }
                    let b = cell_number[n];
                    if b != u32::MAX {
                        if b as usize >= a {
                            out.push(b);
                        }
                        n = node.next as usize;
                    } else if node.count == 0 {
                        n = node.next as usize;
                    } else {
                        n += 1;
                    }
                }
                out
            })
            .collect();
        // Greedy colouring: one bit per round in each cell's set of rounds taken.
        let mut taken: Vec<Vec<u64>> = vec![Vec::new(); cells.len()];
        let mut rounds: Vec<Vec<(u32, u32)>> = Vec::new();
        for (a, list) in partners.iter().enumerate() {
            for &b in list {
                let b = b as usize;
                let word = |set: &Vec<u64>, w: usize| set.get(w).copied().unwrap_or(0);
                let mut w = 0;
                let round = loop {
                    let both = word(&taken[a], w) | word(&taken[b], w);
                    if both != u64::MAX {
                        break 64 * w + (!both).trailing_zeros() as usize;
                    }
                    w += 1;
                };
                for cell in [a, b] {
                    let set = &mut taken[cell];
                    if set.len() <= round / 64 {
                        set.resize(round / 64 + 1, 0);
                    }
                    set[round / 64] |= 1 << (round % 64);
                }
                if rounds.len() <= round {
                    rounds.resize_with(round + 1, Vec::new);
                }
                rounds[round].push((a as u32, b as u32));
            }
        }
        Self { cells, rounds }
    }

    /// Number of cells (one walk each).
    pub(crate) fn cell_count(&self) -> usize {
        self.cells.len()
    }

    /// The pairs `(a, b)` of cell numbers of each round, rounds in their order.
    #[cfg(target_arch = "x86_64")]
    pub(crate) fn rounds(&self) -> &[Vec<(u32, u32)>] {
        &self.rounds
    }

    /// The tree node of cell number `cell`.
    #[cfg(target_arch = "x86_64")]
    pub(crate) fn cell_node(&self, cell: u32) -> usize {
        self.cells[cell as usize] as usize
    }
}

/// One particle's running sums: acceleration, du/dt, largest signal velocity, shortest and
/// longest neighbour step, pairs (the vector loop, `crate::pair_lanes`, returns a row's own
/// sums in it too).
#[derive(Clone, Copy)]
pub(crate) struct SlotSums {
    pub(crate) acceleration: DVec3,
    pub(crate) energy_rate: f64,
    pub(crate) signal_velocity: f64,
    pub(crate) shortest: f64,
    pub(crate) longest: f64,
    pub(crate) pairs: u64,
}

impl SlotSums {
    /// One neighbour's contribution: the pair's terms and signal velocity, the neighbour's step.
    #[inline(always)]
    fn add(&mut self, acceleration: DVec3, energy_rate: f64, signal_velocity: f64, timestep: f64) {
        self.acceleration += acceleration;
        self.energy_rate += energy_rate;
        self.signal_velocity = self.signal_velocity.max(signal_velocity);
        self.shortest = self.shortest.min(timestep);
        self.longest = self.longest.max(timestep);
        self.pairs += 1;
    }
}

/// The sums of every slot, written through a raw pointer by the tasks of a round: each task
/// owns the slots of its two cells for the round (the colouring's guarantee).
struct SharedSums(*mut SlotSums);
// SAFETY: tasks of one round write disjoint slots (module documentation); rounds are separated
// by the end of a parallel loop.
unsafe impl Sync for SharedSums {}
unsafe impl Send for SharedSums {}

impl SharedSums {
    /// Slot `s`'s sums.
    ///
    /// # Safety
    /// `s` is in range, and no other reference to slot `s` is alive (the caller's task owns it).
    #[inline(always)]
    #[allow(clippy::mut_from_ref)]
    unsafe fn slot(&self, s: usize) -> &mut SlotSums {
        &mut *self.0.add(s)
    }
}

/// The force loop's outputs for every particle (the caller's order), each pair visited once.
pub(crate) fn force_sums<K: Kernel, F: PairForce>(
    kernel: &K,
    viscosity: &Viscosity,
    tree: &Octree,
    domain: &Domain,
    pairs: &CellPairs,
    inputs: &[ForceInput],
) -> Vec<ForceOutput> {
    // The grad-h pair terms eight partners at a time where the CPU has AVX-512 (`pair_lanes`).
    #[cfg(target_arch = "x86_64")]
    if !domain.is_periodic()
        && treesph_core::cpu::avx512()
        && std::any::TypeId::of::<F>() == std::any::TypeId::of::<crate::GradH>()
    {
        return crate::pair_lanes::force_sums(kernel, viscosity, tree, pairs, inputs);
    }
    if domain.is_periodic() {
        force_sums_with::<K, F>(kernel, viscosity, tree, domain, pairs, inputs, |a, b| domain.separation(a, b))
    } else {
        force_sums_with::<K, F>(kernel, viscosity, tree, domain, pairs, inputs, |a, b| a - b)
    }
}

#[inline(always)]
fn force_sums_with<K: Kernel, F: PairForce>(
    kernel: &K,
    viscosity: &Viscosity,
    tree: &Octree,
    domain: &Domain,
    pairs: &CellPairs,
    inputs: &[ForceInput],
    separation: impl Fn(DVec3, DVec3) -> DVec3 + Sync,
) -> Vec<ForceOutput> {
    let order = tree.order();
    // The inputs in slot order: a cell's particles are then contiguous.
    let slot_inputs: Vec<ForceInput> = order.par_iter().map(|&i| inputs[i as usize]).collect();
    let mut sums: Vec<SlotSums> = slot_inputs
        .par_iter()
        .map(|me| SlotSums {
            acceleration: DVec3::ZERO,
            energy_rate: 0.0,
            // A particle alone still has its own signal velocity 2c for the Courant step.
            signal_velocity: 2.0 * me.sound_speed,
            shortest: f64::INFINITY,
            longest: 0.0,
            pairs: 0,
        })
        .collect();
    let shared = &SharedSums(sums.as_mut_ptr());
    let nodes = tree.nodes();
    let positions = tree.slot_positions();
    let smoothing_lengths = tree.slot_smoothing_lengths();
    let largest_h = tree.node_max_smoothing_lengths();
    for round in &pairs.rounds {
        round.par_iter().with_min_len(2).for_each_init(
            || Vec::<u32>::with_capacity(128),
            |accepted, &(a, b)| {
                let cell_a = &nodes[pairs.cells[a as usize] as usize];
                let cell_b = &nodes[pairs.cells[b as usize] as usize];
                let reach_b = largest_h[pairs.cells[b as usize] as usize];
                let (first_b, end_b) = (cell_b.first as usize, (cell_b.first + cell_b.count) as usize);
                treesph_core::cpu::widest(
                    #[inline(always)]
                    || {
                        for s in cell_a.first as usize..(cell_a.first + cell_a.count) as usize {
                            let point = positions[s];
                            let h = smoothing_lengths[s];
                            // Cell b's box out of reach of this particle (its h and b's largest):
                            // no pair, as the gather loop's leaf test from this side.
                            let gap = (separation(point, cell_b.box_centre).abs() - cell_b.box_half).max(DVec3::ZERO);
                            let reach = h.max(reach_b);
                            if gap.length_squared() >= reach * reach {
                                continue;
                            }
                            // Within one cell each pair once: the slots after this one.
                            let start = if a == b { s + 1 } else { first_b };
                            // The partners first, selected without a branch (eight at a time with
                            // AVX-512; about half the candidates fail), then the pairs.
                            let kept = tree.keep_symmetric_in_run(domain, point, h, start..end_b, accepted);
                            let me = &slot_inputs[s];
                            // SAFETY: this task owns the slots of cells a and b in this round.
                            let mine = unsafe { shared.slot(s) };
                            for &t in &accepted[..kept] {
                                let dx = separation(point, positions[t as usize]);
                                let r2 = dx.length_squared();
                                let other = &slot_inputs[t as usize];
                                let r = r2.sqrt();
                                let (a_i, du_i, a_j, du_j, v_sig) =
                                    F::pair_both(kernel, viscosity, me, other, dx, r, 1.0 / r);
                                mine.add(a_i, du_i, v_sig, other.timestep);
                                // SAFETY: as above; t ≠ s (t > s within one cell, another cell
                                // otherwise).
                                unsafe { shared.slot(t as usize) }.add(a_j, du_j, v_sig, me.timestep);
                            }
                        }
                    },
                )
            },
        );
    }
    let mut results = vec![ForceOutput::default(); order.len()];
    for (s, &i) in order.iter().enumerate() {
        let t = &sums[s];
        results[i as usize] = (t.acceleration, t.energy_rate, t.signal_velocity, (t.shortest, t.longest), t.pairs);
    }
    results
}
