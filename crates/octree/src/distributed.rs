//! Domain decomposition along the Morton curve, and trees that span ranks.
//!
//! A distributed run cuts the global tree (the tree [`Octree::build`] would build over all
//! particles) at a **top tree** that every rank knows (GADGET-4's `domain.cc`): its leaves are
//! Morton cells, refined while a cell holds more than `1 / (ranks × leaves_per_rank)` of the
//! particles or of the measured cost, and handed to ranks as contiguous runs of the curve,
//! balanced by cost ([`TopTree::build`]). A rank owns the particles in its top leaves.
//!
//! [`Octree::build_distributed`] then gives each rank the global tree's nodes exactly: the top
//! tree's nodes, with the subtree of every local top leaf (built by the same code, in the same
//! cube, from the same particles as the serial build) and, for every other rank's top leaf,
//! one placeholder node carrying the box and multipoles its owner computed. Internal top nodes
//! combine their children exactly as the serial build does, so every node a rank holds has the
//! serial tree's bits. That is what makes forces independent of the rank count: a walk opens
//! the same nodes whatever the decomposition, and a walk that must open a placeholder is
//! continued by the placeholder's owner (gravity's export), on the same subtree.
//!
//! Two rules keep the global tree's structure: a cell is split only while it holds more than
//! `min_split` particles (at least the leaf size, so every internal top node is internal in the
//! serial tree too; at least the gravity group size, so that no group spans two ranks), and
//! never below the deepest level of the keys.

use crate::morton::{cube_around, morton_key, BITS_PER_AXIS};
use crate::tree::{
    checked_inputs, combine_moments, sort_slots, union_box, Builder, Cell, Moments, Node, Octree, SortedSlots,
    TreeConfig,
};
use glam::DVec3;
use rayon::prelude::*;
use std::ops::Range;
use treesph_core::comm::{Collectives, Communicator};
use treesph_core::CoreError;

/// How the top tree is refined.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TopTreeConfig {
    /// Cells with at most this many particles are never split: the tree's leaf size or the
    /// gravity group size, whichever is larger (see the module documentation).
    pub min_split: usize,
    /// Top leaves aimed at per rank (GADGET-4's `TopNodeFactor`): more leaves balance the cost
    /// more finely and cost more placeholders and exports.
    pub leaves_per_rank: usize,
}

impl Default for TopTreeConfig {
    fn default() -> Self {
        Self { min_split: 32, leaves_per_rank: 16 }
    }
}

/// One leaf of the top tree: a Morton cell and the rank that owns its particles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TopLeaf {
    /// The smallest key in the cell; its keys are `first_key..end_key()`.
    pub first_key: u64,
    /// Depth of the cell below the root cube.
    pub level: u8,
    /// Particles in the cell, over all ranks, when the top tree was built.
    pub count: u64,
    /// Their summed cost.
    pub cost: f64,
    /// The rank that owns the cell.
    pub owner: u32,
}

impl TopLeaf {
    /// One past the largest key in the cell.
    pub fn end_key(&self) -> u64 {
        self.first_key + (1u64 << (3 * (BITS_PER_AXIS - self.level as u32)))
    }
}

/// The coarse levels of the global tree, the same on every rank: the root cube and the top
/// leaves in Morton order with their owners.
#[derive(Debug, Clone, PartialEq)]
pub struct TopTree {
    /// Lowest corner of the global root cube.
    pub corner: DVec3,
    /// Edge of the global root cube.
    pub size: f64,
    /// The leaves, in Morton (key) order; they cover every particle present at the build.
    pub leaves: Vec<TopLeaf>,
    ranks: usize,
}

impl TopTree {
    /// Builds the top tree over every rank's `positions`, weighting each particle by `costs`
    /// (finite, non-negative work units, e.g. its interactions in the last evaluation, or 1;
    /// rounded to whole units, so that the ranks' sums are exact in any order and can be
    /// reduced natively), and assigns the leaves to ranks ([`TopTree::assign_owners`]).
    /// Collective. Errors on non-finite positions or costs and on a run without particles.
    pub fn build<C: Communicator + ?Sized>(
        comm: &C,
        positions: &[DVec3],
        costs: &[f64],
        config: TopTreeConfig,
    ) -> Result<TopTree, CoreError> {
        if costs.len() != positions.len() {
            return Err(CoreError::InvalidInput(format!("{} costs for {} positions", costs.len(), positions.len())));
        }
        if let Some(bad) = positions.iter().position(|p| !p.is_finite()) {
            return Err(CoreError::NonFinite { field: "position", particle: bad });
        }
        if let Some(bad) = costs.iter().position(|c| !(c.is_finite() && *c >= 0.0)) {
            return Err(CoreError::InvalidInput(format!("particle {bad} has cost {}", costs[bad])));
        }
        let (lo, hi) =
            positions.iter().fold((DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)), |(lo, hi), p| {
                (lo.min(*p), hi.max(*p))
            });
        let lo = DVec3::from_slice(&comm.min_f64(&lo.to_array()));
        let hi = DVec3::from_slice(&comm.max_f64(&hi.to_array()));
        let total_count = comm.sum_u64(&[positions.len() as u64])[0];
        if total_count == 0 {
            return Err(CoreError::InvalidInput("a distributed run without particles".into()));
        }
        let (corner, size) = cube_around(lo, hi);

        // Local keys in order, with each key range's cost by prefix sums.
        let mut keyed: Vec<(u64, u64)> =
            positions.par_iter().zip(costs).map(|(p, c)| (morton_key(*p, corner, size), c.round() as u64)).collect();
        keyed.par_sort_unstable();
        let keys: Vec<u64> = keyed.iter().map(|k| k.0).collect();
        let mut prefix = Vec::with_capacity(keys.len() + 1);
        prefix.push(0u64);
        for (_, c) in &keyed {
            prefix.push(prefix.last().copied().unwrap_or(0) + c);
        }
        let local = |first: u64, end: u64| {
            let (a, b) = (keys.partition_point(|&k| k < first), keys.partition_point(|&k| k < end));
            ((b - a) as u64, prefix[b] - prefix[a])
        };

        let ranks = comm.size();
        let total_cost = comm.sum_u64(&[prefix[keys.len()]])[0];
        let divisions = (ranks * config.leaves_per_rank.max(1)) as f64;
        let (count_limit, cost_limit) = (total_count as f64 / divisions, total_cost as f64 / divisions);
        let mut pending = vec![(0u64, 0u8, total_count, total_cost)];
        let mut leaves = Vec::new();
        // Level by level: decide which cells split (the same decision on every rank, from
        // reduced counts), then reduce the children's counts and costs in one collective.
        while !pending.is_empty() {
            let mut split = Vec::new();
            for (first_key, level, count, cost) in pending.drain(..) {
                let splits = count as usize > config.min_split
                    && (level as u32) < BITS_PER_AXIS
                    && (count as f64 > count_limit || cost as f64 > cost_limit);
                if splits {
                    split.push((first_key, level));
                } else if count > 0 {
                    leaves.push(TopLeaf { first_key, level, count, cost: cost as f64, owner: 0 });
                }
            }
            if split.is_empty() {
                break;
            }
            let (mut counts, mut child_costs) = (Vec::with_capacity(8 * split.len()), Vec::new());
            for &(first_key, level) in &split {
                let span = 1u64 << (3 * (BITS_PER_AXIS - level as u32 - 1));
                for octant in 0..8 {
                    let (count, cost) = local(first_key + octant * span, first_key + (octant + 1) * span);
                    counts.push(count);
                    child_costs.push(cost);
                }
            }
            let (counts, child_costs) = (comm.sum_u64(&counts), comm.sum_u64(&child_costs));
            for (k, &(first_key, level)) in split.iter().enumerate() {
                let span = 1u64 << (3 * (BITS_PER_AXIS - level as u32 - 1));
                for octant in 0..8 {
                    let c = 8 * k + octant as usize;
                    pending.push((first_key + octant * span, level + 1, counts[c], child_costs[c]));
                }
            }
        }
        leaves.sort_by_key(|l| l.first_key);
        let mut tree = TopTree { corner, size, leaves, ranks };
        tree.assign_owners(ranks);
        Ok(tree)
    }

    /// Hands the leaves to `ranks` ranks as contiguous runs of the curve with about equal
    /// cost: a leaf goes to the rank whose share of the total cost holds the leaf's midpoint
    /// in the cumulative cost (particle counts when no cost was measured). Every rank's cost
    /// is then within one leaf's cost of the mean.
    pub fn assign_owners(&mut self, ranks: usize) {
        self.ranks = ranks;
        let total_cost: f64 = self.leaves.iter().map(|l| l.cost).sum();
        let weight = |l: &TopLeaf| if total_cost > 0.0 { l.cost } else { l.count as f64 };
        let total: f64 = self.leaves.iter().map(weight).sum();
        let mut before = 0.0;
        for leaf in &mut self.leaves {
            let w = weight(leaf);
            let share = (before + 0.5 * w) / total * ranks as f64;
            leaf.owner = (share.floor().max(0.0) as usize).min(ranks - 1) as u32;
            before += w;
        }
    }

    /// Hands the leaves to ranks by the key boundaries of an earlier decomposition
    /// (`boundaries[r]`: the first key of rank `r + 1`, ascending, one fewer than the ranks): a
    /// leaf goes to the rank whose key range holds its first key. Keeps particles where they
    /// are while the load stays balanced; see [`TopTree::boundaries`].
    pub fn assign_by_boundaries(&mut self, boundaries: &[u64]) {
        self.ranks = boundaries.len() + 1;
        for leaf in &mut self.leaves {
            leaf.owner = boundaries.partition_point(|&b| b <= leaf.first_key) as u32;
        }
    }

    /// The key boundaries between the ranks' runs of leaves (for
    /// [`TopTree::assign_by_boundaries`] in a later decomposition): for ranks `1..ranks`, the
    /// first key of its first leaf, or the previous boundary for a rank without leaves.
    pub fn boundaries(&self) -> Vec<u64> {
        let mut boundaries = Vec::with_capacity(self.ranks.saturating_sub(1));
        for r in 1..self.ranks as u32 {
            let first = self.leaves.iter().find(|l| l.owner >= r).map_or(u64::MAX, |l| l.first_key);
            boundaries.push(first);
        }
        boundaries
    }

    /// Number of ranks the leaves were assigned to.
    pub fn ranks(&self) -> usize {
        self.ranks
    }

    /// The top leaf holding `position` (clamped into the root cube), if any: cells that held
    /// no particle at the build have no leaf.
    pub fn leaf_of(&self, position: DVec3) -> Option<usize> {
        let key = morton_key(position, self.corner, self.size);
        let after = self.leaves.partition_point(|l| l.first_key <= key);
        (after > 0 && key < self.leaves[after - 1].end_key()).then(|| after - 1)
    }

    /// Each rank's summed cost (the leaves' costs, as measured at the build).
    pub fn cost_per_rank(&self) -> Vec<f64> {
        let mut cost = vec![0.0; self.ranks];
        for leaf in &self.leaves {
            cost[leaf.owner as usize] += leaf.cost;
        }
        cost
    }

    /// Load imbalance: the largest rank's cost over the mean (1 is perfect).
    pub fn imbalance(&self) -> f64 {
        let cost = self.cost_per_rank();
        let mean = cost.iter().sum::<f64>() / cost.len() as f64;
        cost.iter().copied().fold(0.0, f64::max) / mean
    }
}

/// A node standing for another rank's top leaf.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RemoteNode {
    /// Its index in the node array.
    pub node: u32,
    /// The rank that owns its particles.
    pub owner: u32,
    /// Its index among the top leaves.
    pub top_leaf: u32,
}

/// What a tree built by [`Octree::build_distributed`] knows beyond a serial tree.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Distribution {
    /// Placeholders for other ranks' top leaves, by node index.
    pub remote: Vec<RemoteNode>,
    /// This rank's top leaves: (top leaf index, node index of its subtree's root), in order.
    pub local_roots: Vec<(u32, u32)>,
    /// Per node: true for the top tree's internal nodes (they span ranks).
    pub top_internal: Vec<bool>,
}

impl Distribution {
    /// The placeholder at node `n`, if `n` is one.
    #[inline]
    pub fn remote_node(&self, n: usize) -> Option<&RemoteNode> {
        self.remote.binary_search_by_key(&(n as u32), |r| r.node).ok().map(|k| &self.remote[k])
    }

    /// The node index of top leaf `leaf`'s subtree root, if this rank owns the leaf.
    pub fn local_root(&self, leaf: usize) -> Option<usize> {
        self.local_roots.binary_search_by_key(&(leaf as u32), |r| r.0).ok().map(|k| self.local_roots[k].1 as usize)
    }
}

/// What every rank learns of one top leaf from its owner: its subtree root's box, leaf flag
/// and moments.
const SUMMARY_LEN: usize = 18;

impl Octree {
    /// This rank's part of the global tree over every rank's particles (module documentation):
    /// the top tree's nodes, the full subtrees of this rank's top leaves over `positions` (and
    /// `masses` with multipoles), and a placeholder for each other rank's top leaf. Every
    /// particle given must lie in one of this rank's top leaves (exchange the particles after
    /// building `top`). Collective. Slots, `order()` and the callbacks of queries refer to the
    /// local particles only.
    pub fn build_distributed<C: Communicator + ?Sized>(
        comm: &C,
        top: &TopTree,
        positions: &[DVec3],
        masses: Option<&[f64]>,
        config: TreeConfig,
    ) -> Result<Octree, CoreError> {
        if config.leaf_size == 0 {
            return Err(CoreError::InvalidInput("tree leaf_size must be at least 1".into()));
        }
        let masses = checked_inputs(positions, masses, config)?;
        let rank = comm.rank() as u32;
        let SortedSlots { keys, order, positions: sorted_positions, masses: sorted_masses } =
            sort_slots(positions, masses, top.corner, top.size);

        // This rank's top leaves and their slot ranges; they must hold every local particle.
        let slots = |leaf: &TopLeaf| {
            keys.partition_point(|&k| k < leaf.first_key)..keys.partition_point(|&k| k < leaf.end_key())
        };
        let local: Vec<(usize, Range<usize>)> = (0..top.leaves.len())
            .filter(|&l| top.leaves[l].owner == rank)
            .map(|l| (l, slots(&top.leaves[l])))
            .collect();
        let held: usize = local.iter().map(|(_, r)| r.len()).sum();
        if held != positions.len() {
            return Err(CoreError::InvalidInput(format!(
                "{} of this rank's {} particles lie outside its top leaves: exchange them first",
                positions.len() - held,
                positions.len()
            )));
        }

        // The local subtrees, built as the serial build builds them.
        let builder = Builder { keys: &keys, positions: &sorted_positions, masses: &sorted_masses, config };
        let built: Vec<(Vec<Node>, Vec<Moments>)> = local
            .par_iter()
            .map(|(leaf, range)| {
                let (centre, half) = cell_geometry(&top.leaves[*leaf], top.corner, top.size);
                if range.is_empty() {
                    return (Vec::new(), Vec::new());
                }
                let level = top.leaves[*leaf].level as u32;
                builder.build_subtree(Cell { first: range.start, end: range.end, level, centre, half_size: half })
            })
            .collect();

        // Every rank learns every top leaf's root box, leaf flag and moments from its owner.
        let mut summary = Vec::with_capacity(local.len() * SUMMARY_LEN);
        for ((leaf, _), (nodes, moments)) in local.iter().zip(&built) {
            let Some(root) = nodes.first() else {
                return Err(CoreError::InvalidInput(format!(
                    "top leaf {leaf} of rank {rank} holds no particle: build the top tree from the current positions"
                )));
            };
            let m = moments.first().copied().unwrap_or_default();
            summary.push(*leaf as f64);
            summary.extend(root.box_centre.to_array());
            summary.extend(root.box_half.to_array());
            summary.push(if root.leaf { 1.0 } else { 0.0 });
            summary.push(m.mass);
            summary.extend(m.centre_of_mass.to_array());
            summary.extend(m.quadrupole);
        }
        let mut summaries: Vec<Option<[f64; SUMMARY_LEN]>> = vec![None; top.leaves.len()];
        for from_rank in comm.all_gather_f64(&summary) {
            for record in from_rank.chunks_exact(SUMMARY_LEN) {
                summaries[record[0] as usize] = Some(record.try_into().expect("a summary"));
            }
        }

        let mut subtrees: Vec<Option<(Vec<Node>, Vec<Moments>)>> = vec![None; top.leaves.len()];
        for ((leaf, _), sub) in local.iter().zip(built) {
            subtrees[*leaf] = Some(sub);
        }
        let mut assembly = Assembly {
            top,
            keys: &keys,
            multipoles: config.multipoles,
            subtrees,
            summaries,
            nodes: Vec::new(),
            moments: Vec::new(),
            distribution: Distribution::default(),
        };
        let half = 0.5 * top.size;
        assembly.assemble(0..top.leaves.len(), 0, 0, top.corner + DVec3::splat(half), half)?;
        let Assembly { nodes, moments, distribution, .. } = assembly;
        Ok(Octree {
            nodes,
            moments,
            max_smoothing_length: Vec::new(),
            order,
            columns: crate::tree::slot_columns(&sorted_positions),
            positions: sorted_positions,
            masses: sorted_masses,
            smoothing_lengths: Vec::new(),
            config,
            root_half: half,
            distribution: Some(Box::new(distribution)),
        })
    }

    /// [`Octree::set_smoothing_lengths`] on a tree from [`Octree::build_distributed`]: the
    /// local particles' lengths (caller's order), and every placeholder's largest length from
    /// its owner, so that each node's maximum (the top nodes' included) is the serial tree's.
    /// Collective: one all-gather of a value per top leaf.
    pub fn set_smoothing_lengths_distributed<C: Communicator + ?Sized>(&mut self, comm: &C, smoothing_lengths: &[f64]) {
        self.set_smoothing_lengths(smoothing_lengths);
        let distribution = self.distribution.take().expect("a tree from Octree::build_distributed");
        let mut largest = vec![0.0f64; self.top_leaf_count(&distribution)];
        let local: Vec<f64> = distribution
            .local_roots
            .iter()
            .flat_map(|&(leaf, root)| [leaf as f64, self.max_smoothing_length[root as usize]])
            .collect();
        for from_rank in comm.all_gather_f64(&local) {
            for pair in from_rank.chunks_exact(2) {
                largest[pair[0] as usize] = pair[1];
            }
        }
        let mut hmax = std::mem::take(&mut self.max_smoothing_length);
        for remote in &distribution.remote {
            hmax[remote.node as usize] = largest[remote.top_leaf as usize];
        }
        // The top tree's internal nodes span ranks: their maxima again, over the placeholders.
        self.sweep_max_smoothing_lengths(&mut hmax, |n| distribution.top_internal[n]);
        self.max_smoothing_length = hmax;
        self.distribution = Some(distribution);
    }

    /// How many top leaves the tree's top tree has (local roots and placeholders together).
    fn top_leaf_count(&self, distribution: &Distribution) -> usize {
        let local = distribution.local_roots.iter().map(|r| r.0 + 1);
        let remote = distribution.remote.iter().map(|r| r.top_leaf + 1);
        local.chain(remote).max().unwrap_or(0) as usize
    }

    /// For a tree from [`Octree::build_distributed`], what it knows of the other ranks.
    pub fn distribution(&self) -> Option<&Distribution> {
        self.distribution.as_deref()
    }
}

/// Centre and half edge of a top leaf's cube, by the same arithmetic as the serial build's
/// descent from the root (so the subtree built in it has the serial tree's bits).
fn cell_geometry(leaf: &TopLeaf, corner: DVec3, size: f64) -> (DVec3, f64) {
    let mut half = 0.5 * size;
    let mut centre = corner + DVec3::splat(half);
    for level in 0..leaf.level as u32 {
        let octant = (leaf.first_key >> (3 * (BITS_PER_AXIS - 1 - level))) & 7;
        let quarter = 0.5 * half;
        let sign = |bit: u32| if (octant >> bit) & 1 == 1 { quarter } else { -quarter };
        centre += DVec3::new(sign(2), sign(1), sign(0));
        half = quarter;
    }
    (centre, half)
}

/// The node array of a distributed tree, assembled top down.
struct Assembly<'a> {
    top: &'a TopTree,
    keys: &'a [u64],
    multipoles: bool,
    subtrees: Vec<Option<(Vec<Node>, Vec<Moments>)>>,
    summaries: Vec<Option<[f64; SUMMARY_LEN]>>,
    nodes: Vec<Node>,
    moments: Vec<Moments>,
    distribution: Distribution,
}

impl Assembly<'_> {
    /// Appends the node for the cell (`first_key`, `level`) holding top leaves `leaves`, and
    /// below it their subtrees or placeholders; returns its index.
    fn assemble(
        &mut self,
        leaves: Range<usize>,
        first_key: u64,
        level: u32,
        centre: DVec3,
        half: f64,
    ) -> Result<usize, CoreError> {
        let index = self.nodes.len();
        let geometry = |mut m: Moments| {
            m.cube_centre = centre;
            m.cube_side = 2.0 * half;
            m
        };
        if leaves.len() == 1 && self.top.leaves[leaves.start].level as u32 == level {
            let leaf = leaves.start;
            if let Some((nodes, moments)) = self.subtrees[leaf].take() {
                let base = index as u32;
                self.distribution.local_roots.push((leaf as u32, base));
                self.distribution.top_internal.extend(std::iter::repeat_n(false, nodes.len()));
                self.nodes.extend(nodes.into_iter().map(|mut n| {
                    n.next += base;
                    n
                }));
                self.moments.extend(moments);
            } else {
                let s = self.summaries[leaf].ok_or_else(|| {
                    CoreError::InvalidInput(format!(
                        "no rank reported top leaf {leaf}: the ranks disagree on the top tree"
                    ))
                })?;
                let v = |k: usize| DVec3::new(s[k], s[k + 1], s[k + 2]);
                let slot = self.keys.partition_point(|&k| k < first_key) as u32;
                self.nodes.push(Node {
                    box_centre: v(1),
                    box_half: v(4),
                    first: slot,
                    count: 0,
                    next: index as u32 + 1,
                    leaf: s[7] == 1.0,
                    level: level as u8,
                });
                if self.multipoles {
                    let quadrupole = [s[12], s[13], s[14], s[15], s[16], s[17]];
                    self.moments.push(geometry(Moments {
                        mass: s[8],
                        centre_of_mass: v(9),
                        quadrupole,
                        ..Default::default()
                    }));
                }
                let owner = self.top.leaves[leaf].owner;
                self.distribution.remote.push(RemoteNode { node: index as u32, owner, top_leaf: leaf as u32 });
                self.distribution.top_internal.push(false);
            }
            return Ok(index);
        }

        // An internal node of the top tree: its children in octant order, as the serial build.
        self.nodes.push(Node {
            box_centre: DVec3::ZERO,
            box_half: DVec3::ZERO,
            first: 0,
            count: 0,
            next: 0,
            leaf: false,
            level: level as u8,
        });
        if self.multipoles {
            self.moments.push(Moments::default());
        }
        self.distribution.top_internal.push(true);
        let shift = 3 * (BITS_PER_AXIS - 1 - level);
        let quarter = 0.5 * half;
        let mut children = Vec::with_capacity(8);
        let mut start = leaves.start;
        for octant in 0..8u64 {
            let child_first = first_key + (octant << shift);
            let child_end = child_first + (1u64 << shift);
            let end = start + self.top.leaves[start..leaves.end].partition_point(|l| l.first_key < child_end);
            if end > start {
                let sign = |bit: u64| if (octant >> bit) & 1 == 1 { quarter } else { -quarter };
                let child_centre = centre + DVec3::new(sign(2), sign(1), sign(0));
                children.push(self.assemble(start..end, child_first, level + 1, child_centre, quarter)?);
            }
            start = end;
        }
        let mut node = self.nodes[index];
        (node.box_centre, node.box_half) = union_box(children.iter().map(|&c| &self.nodes[c]));
        node.first = self.nodes[children[0]].first;
        node.count = children.iter().map(|&c| self.nodes[c].count).sum();
        node.next = self.nodes.len() as u32;
        self.nodes[index] = node;
        if self.multipoles {
            self.moments[index] = geometry(combine_moments(children.iter().map(|&c| self.moments[c])));
        }
        Ok(index)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use treesph_core::comm::{run_on_threads, SingleRank};

    /// A Plummer-like cluster (a dense core and a sparse halo, so top leaves differ in level)
    /// with distinct masses.
    fn cluster(n: usize, seed: u64) -> (Vec<DVec3>, Vec<f64>) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let positions = (0..n)
            .map(|_| {
                let u: f64 = rng.gen_range(0.01..0.99);
                let r = 1.0 / (u.powf(-2.0 / 3.0) - 1.0).sqrt();
                let z: f64 = rng.gen_range(-1.0..1.0);
                let phi: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
                let s = (1.0 - z * z).sqrt();
                r * DVec3::new(s * phi.cos(), s * phi.sin(), z)
            })
            .collect();
        let masses = (0..n).map(|_| rng.gen_range(0.5..1.5)).collect();
        (positions, masses)
    }

    const CONFIG: TreeConfig = TreeConfig { leaf_size: 4, multipoles: true };
    const TOP: TopTreeConfig = TopTreeConfig { min_split: 32, leaves_per_rank: 16 };

    /// Checks rank `tree` against the serial tree: walking both depth first, every node the
    /// rank holds has the serial node's box, leaf flag, level and moments, bit for bit, and a
    /// placeholder stands for exactly one serial subtree.
    fn assert_matches_serial(tree: &Octree, serial: &Octree) {
        let d = tree.distribution().expect("a distributed tree");
        let (mut i, mut j) = (0, 0);
        while i < tree.nodes.len() {
            let (a, b) = (&tree.nodes[i], &serial.nodes[j]);
            assert_eq!((a.box_centre, a.box_half, a.leaf, a.level), (b.box_centre, b.box_half, b.leaf, b.level));
            assert_eq!(tree.moments[i], serial.moments[j], "node {i} (serial {j})");
            if d.remote_node(i).is_some() {
                j = b.next as usize;
            } else {
                if !d.top_internal[i] {
                    assert_eq!(a.count, b.count);
                }
                j += 1;
            }
            i += 1;
        }
        assert_eq!(j, serial.nodes.len(), "the rank's tree covers the whole serial tree");
    }

    #[test]
    fn on_one_rank_the_distributed_tree_is_the_serial_tree() {
        let (positions, masses) = cluster(3000, 1);
        let serial = Octree::build(&positions, Some(&masses), CONFIG).unwrap();
        let top = TopTree::build(&SingleRank, &positions, &vec![1.0; positions.len()], TOP).unwrap();
        assert!(top.leaves.len() > 8, "the top tree is refined ({} leaves)", top.leaves.len());
        let tree = Octree::build_distributed(&SingleRank, &top, &positions, Some(&masses), CONFIG).unwrap();
        assert_eq!(tree.nodes, serial.nodes);
        assert_eq!(tree.moments, serial.moments);
        assert_eq!(tree.order, serial.order);
        assert_eq!(tree.groups(32), serial.groups(32));
    }

    #[test]
    fn on_several_ranks_every_node_a_rank_holds_has_the_serial_trees_bits() {
        let (positions, masses) = cluster(5000, 2);
        let serial = Octree::build(&positions, Some(&masses), CONFIG).unwrap();
        for ranks in [2, 3, 4] {
            let held = run_on_threads(ranks, |comm| {
                // Each rank starts with a strided share, as if read from a file, and keeps
                // what the top tree gives it (the exchange, done by hand).
                let mine: Vec<usize> = (comm.rank()..positions.len()).step_by(ranks).collect();
                let p: Vec<DVec3> = mine.iter().map(|&i| positions[i]).collect();
                let top = TopTree::build(comm, &p, &vec![1.0; p.len()], TOP).unwrap();
                let owned: Vec<usize> = (0..positions.len())
                    .filter(|&i| top.leaves[top.leaf_of(positions[i]).unwrap()].owner as usize == comm.rank())
                    .collect();
                let p: Vec<DVec3> = owned.iter().map(|&i| positions[i]).collect();
                let m: Vec<f64> = owned.iter().map(|&i| masses[i]).collect();
                let tree = Octree::build_distributed(comm, &top, &p, Some(&m), CONFIG).unwrap();
                assert_matches_serial(&tree, &serial);
                // Groups lie inside the rank's own subtrees and hold only its particles.
                let grouped: u32 = tree.groups(32).iter().map(|&g| tree.nodes[g as usize].count).sum();
                assert_eq!(grouped as usize, p.len());
                (p.len(), top.imbalance())
            });
            assert_eq!(held.iter().map(|h| h.0).sum::<usize>(), positions.len());
            // Within one leaf's share of the mean: 16 leaves per rank aimed at.
            assert!(held[0].1 <= 1.1, "{ranks} ranks: imbalance {}", held[0].1);
        }
    }

    #[test]
    fn a_particle_outside_the_ranks_top_leaves_is_an_error_not_a_wrong_tree() {
        let (positions, masses) = cluster(2000, 3);
        let errors = run_on_threads(2, |comm| {
            let top = TopTree::build(comm, &positions[comm.rank() * 1000..(comm.rank() + 1) * 1000], &[1.0; 1000], TOP)
                .unwrap();
            // Without the exchange, each rank holds particles of the other's leaves.
            let range = comm.rank() * 1000..(comm.rank() + 1) * 1000;
            Octree::build_distributed(comm, &top, &positions[range.clone()], Some(&masses[range]), CONFIG)
                .err()
                .map(|e| e.to_string())
        });
        for e in errors {
            assert!(e.expect("an error").contains("outside its top leaves"));
        }
    }

    #[test]
    fn the_decomposition_balances_a_skewed_cost() {
        // Cost rising steeply with the distance from the centre: ranks get unequal particle
        // counts but equal cost.
        let (positions, _) = cluster(8000, 4);
        let costs: Vec<f64> = positions.iter().map(|p| 1.0 + 20.0 * p.length()).collect();
        let top = TopTree::build(&SingleRank, &positions, &costs, TopTreeConfig { min_split: 32, leaves_per_rank: 16 })
            .unwrap();
        let mut top4 = top.clone();
        top4.assign_owners(4);
        assert!(top4.imbalance() <= 1.1, "imbalance {}", top4.imbalance());
        let counts: Vec<u64> =
            (0..4).map(|r| top4.leaves.iter().filter(|l| l.owner == r).map(|l| l.count).sum()).collect();
        assert!(counts.iter().max() > counts.iter().min(), "cost, not count, was balanced: {counts:?}");
        // Owners run contiguously along the curve.
        assert!(top4.leaves.windows(2).all(|w| w[0].owner <= w[1].owner));
        // Boundaries reproduce the assignment they were taken from.
        let mut again = top4.clone();
        again.assign_by_boundaries(&top4.boundaries());
        assert_eq!(again, top4);
    }
}
