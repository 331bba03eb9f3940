//! Tree construction: Morton sort, depth-first node array, optional multipoles.

use crate::morton::{bounding_cube, morton_key, BITS_PER_AXIS};
use glam::DVec3;
use rayon::prelude::*;
use treesph_core::CoreError;

/// How a tree is built.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TreeConfig {
    /// A node with at most this many particles is a leaf (nodes at the maximum depth of 21
    /// levels are leaves whatever they hold, which is how coincident particles are handled).
    pub leaf_size: usize,
    /// Compute mass, centre of mass and quadrupole per node (needed for gravity only).
    pub multipoles: bool,
}

impl Default for TreeConfig {
    fn default() -> Self {
        Self { leaf_size: 8, multipoles: true }
    }
}

/// What a walk needs of one node: its particles' tight bounding box (as centre and half
/// extents, so a box–point distance is three subtractions) and its particle range. Exactly one
/// 64-byte cache line.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C, align(64))]
pub struct Node {
    /// Centre of the tight bounding box.
    pub box_centre: DVec3,
    /// Half extents of the tight bounding box.
    pub box_half: DVec3,
    /// First particle slot.
    pub first: u32,
    /// Number of particles.
    pub count: u32,
    /// Index of the first node after this node's subtree.
    pub next: u32,
    /// Leaf flag; an internal node's first child is the next node in the array.
    pub leaf: bool,
    /// Depth below the root (0): the node's cube has edge `root edge / 2^level`.
    pub level: u8,
}

/// Mass moments and cube geometry of one node (only with [`TreeConfig::multipoles`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Moments {
    /// Total mass of the node's particles.
    pub mass: f64,
    /// Their centre of mass.
    pub centre_of_mass: DVec3,
    /// Traceless quadrupole about the centre of mass: xx, yy, zz, xy, xz, yz.
    pub quadrupole: [f64; 6],
    /// Centre of the node's cube (for GADGET's "target inside the node" test).
    pub cube_centre: DVec3,
    /// Edge of the node's cube (`l` in the opening criteria).
    pub cube_side: f64,
}

/// A Morton-ordered octree over a set of points.
#[derive(Debug, Clone)]
pub struct Octree {
    pub(crate) nodes: Vec<Node>,
    pub(crate) moments: Vec<Moments>,
    /// Per node: the largest smoothing length of its particles (after `set_smoothing_lengths`).
    pub(crate) max_smoothing_length: Vec<f64>,
    /// `order[slot]` = caller's index of the particle in that slot.
    pub(crate) order: Vec<u32>,
    /// Positions in slot (Morton) order.
    pub(crate) positions: Vec<DVec3>,
    /// The same positions as three columns (x, y, z), for the vector scan of shared leaves
    /// (`Octree::for_each_within_shared_scan`); every method that moves or drops slots keeps
    /// them equal to `positions`.
    pub(crate) columns: [Vec<f64>; 3],
    /// Masses in slot order (empty without multipoles).
    pub(crate) masses: Vec<f64>,
    /// Smoothing lengths in slot order (empty until set).
    pub(crate) smoothing_lengths: Vec<f64>,
    pub(crate) config: TreeConfig,
    /// Half the edge of the root's cube (a node's cube edge is `2 root_half / 2^level`).
    pub(crate) root_half: f64,
    /// For a tree that spans ranks ([`Octree::build_distributed`]): its placeholders and top
    /// nodes; `None` for a serial tree.
    pub(crate) distribution: Option<Box<crate::distributed::Distribution>>,
}

/// Subtrees with more particles than this are built on a separate rayon task.
const PARALLEL_BUILD_THRESHOLD: usize = 4096;

impl Octree {
    /// Builds the tree. `masses` is required when `config.multipoles` is set and ignored
    /// otherwise. Errors name the first particle with a non-finite coordinate or a
    /// non-positive mass. Zero particles give an empty tree whose queries find nothing.
    pub fn build(positions: &[DVec3], masses: Option<&[f64]>, config: TreeConfig) -> Result<Self, CoreError> {
        if config.leaf_size == 0 {
            return Err(CoreError::InvalidInput("tree leaf_size must be at least 1".into()));
        }
        if positions.len() >= u32::MAX as usize {
            return Err(CoreError::InvalidInput(format!(
                "{} particles exceed the tree's u32 index range",
                positions.len()
            )));
        }
        let masses = checked_inputs(positions, masses, config)?;

        let n = positions.len();
        let (corner, size) = bounding_cube(positions);
        let SortedSlots { keys, order, positions: sorted_positions, masses: sorted_masses } =
            sort_slots(positions, masses, corner, size);

        let mut tree = Octree {
            nodes: Vec::new(),
            moments: Vec::new(),
            max_smoothing_length: Vec::new(),
            order,
            columns: slot_columns(&sorted_positions),
            positions: sorted_positions,
            masses: sorted_masses,
            smoothing_lengths: Vec::new(),
            config,
            root_half: 0.5 * size,
            distribution: None,
        };
        if n > 0 {
            let builder = Builder { keys: &keys, positions: &tree.positions, masses: &tree.masses, config };
            let half = 0.5 * size;
            let root = Cell { first: 0, end: n, level: 0, centre: corner + DVec3::splat(half), half_size: half };
            let (nodes, moments) = builder.build_subtree(root);
            tree.nodes = nodes;
            tree.moments = moments;
        }
        Ok(tree)
    }

    /// Number of particles.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// True for a tree over no particles.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Number of nodes.
    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }

    /// Whether node mass moments were computed.
    pub fn has_multipoles(&self) -> bool {
        self.config.multipoles
    }

    /// Groups of nearby particles for shared walks: the largest nodes holding at most
    /// `max_count` particles, and leaves, in slot order (their slot ranges partition the slots).
    /// In a tree that spans ranks, groups lie inside this rank's top leaves (no group spans
    /// two ranks: the top tree splits no cell of at most the group size).
    pub fn groups(&self, max_count: usize) -> Vec<u32> {
        let mut groups = Vec::new();
        let mut n = 0;
        while n < self.nodes.len() {
            let node = &self.nodes[n];
            if let Some(d) = &self.distribution {
                if d.top_internal[n] {
                    n += 1;
                    continue;
                }
                if node.count == 0 {
                    // Another rank's top leaf.
                    n = node.next as usize;
                    continue;
                }
            }
            if node.leaf || node.count as usize <= max_count {
                groups.push(n as u32);
                n = node.next as usize;
            } else {
                n += 1;
            }
        }
        groups
    }

    /// `order()[slot]` is the caller's index of the particle stored in `slot`.
    pub fn order(&self) -> &[u32] {
        &self.order
    }

    /// The nodes in depth-first order: a node's first child is the next node, and `next` skips
    /// its subtree (stackless walks: open a node by going to `n + 1`, skip it by going to
    /// `next`).
    pub fn nodes(&self) -> &[Node] {
        &self.nodes
    }

    /// Per node (same indices as [`Octree::nodes`]): mass moments and cube geometry; empty for
    /// a tree built without multipoles.
    pub fn moments(&self) -> &[Moments] {
        &self.moments
    }

    /// Positions in slot (Morton) order.
    pub fn slot_positions(&self) -> &[DVec3] {
        &self.positions
    }

    /// Masses in slot order (empty without multipoles).
    pub fn slot_masses(&self) -> &[f64] {
        &self.masses
    }

    /// Smoothing lengths in slot order (empty before [`Octree::set_smoothing_lengths`]).
    pub fn slot_smoothing_lengths(&self) -> &[f64] {
        &self.smoothing_lengths
    }

    /// Each node's largest smoothing length (same indices as [`Octree::nodes`]; empty before
    /// [`Octree::set_smoothing_lengths`]).
    pub fn node_max_smoothing_lengths(&self) -> &[f64] {
        &self.max_smoothing_length
    }

    /// Records smoothing lengths (caller's order) and each node's maximum, needed by the
    /// symmetric neighbour query `r < max(h_i, h_j)`. Cost O(N + nodes).
    pub fn set_smoothing_lengths(&mut self, smoothing_lengths: &[f64]) {
        assert_eq!(smoothing_lengths.len(), self.len(), "one smoothing length per particle");
        self.smoothing_lengths = self.order.par_iter().map(|&i| smoothing_lengths[i as usize]).collect();
        let mut hmax = vec![0.0f64; self.nodes.len()];
        self.sweep_max_smoothing_lengths(&mut hmax, |_| true);
        self.max_smoothing_length = hmax;
    }

    /// Sets `hmax[n]` for every node `n` with `update(n)`: a leaf's largest slot smoothing
    /// length, an internal node's largest child value. Children follow their parent in the
    /// array, so a reverse sweep sees children first.
    pub(crate) fn sweep_max_smoothing_lengths(&self, hmax: &mut [f64], update: impl Fn(usize) -> bool) {
        for n in (0..self.nodes.len()).rev() {
            if !update(n) {
                continue;
            }
            let node = self.nodes[n];
            hmax[n] = if node.leaf {
                let range = node.first as usize..(node.first + node.count) as usize;
                self.smoothing_lengths[range].iter().copied().fold(0.0, f64::max)
            } else {
                let mut m = 0.0f64;
                let mut child = n + 1;
                while child < node.next as usize {
                    m = m.max(hmax[child]);
                    child = self.nodes[child].next as usize;
                }
                m
            };
        }
    }

    /// Moves the tree's particles to `positions` (the caller's order, the same particles as
    /// at the build) and recomputes every node's tight box and, with multipoles, its mass
    /// moments from the new positions and `masses`, keeping the node structure and the slot
    /// order: O(N) without the Morton sort. Between rebuilds this is how GADGET-4 (`drift_node`)
    /// and SWIFT (`cell_drift`) keep trees usable when only a few particles were active.
    ///
    /// Boxes and moments are exact for the new positions, so neighbour queries and multipole
    /// forces stay correct; only the partition ages (boxes overlap more, walks visit more).
    /// A node's cube (`Moments::cube_centre`, `cube_side`, used by the opening criteria) keeps
    /// its centre and grows to hold the node's box, so the criteria stay conservative.
    /// Smoothing lengths must be set again before symmetric queries.
    ///
    /// Returns `false` when the partition has aged past use: some leaf's particles spread
    /// over more than four times its cube's edge (a particle crossed a periodic boundary, or
    /// moved far). The tree is still correct then, but a rebuild is due.
    pub fn refit(&mut self, positions: &[DVec3], masses: Option<&[f64]>) -> Result<bool, CoreError> {
        if positions.len() != self.len() {
            return Err(CoreError::InvalidInput(format!(
                "a tree over {} particles cannot be refit to {} positions",
                self.len(),
                positions.len()
            )));
        }
        let masses = checked_inputs(positions, masses, self.config)?;
        if self.distribution.is_some() {
            // Its top nodes hold other ranks' moments: only a collective build renews them.
            return Ok(false);
        }
        let order = &self.order;
        self.positions.par_iter_mut().zip(order.par_iter()).for_each(|(p, &i)| *p = positions[i as usize]);
        update_slot_columns(&mut self.columns, &self.positions);
        if let Some(m) = masses {
            self.masses.par_iter_mut().zip(order.par_iter()).for_each(|(slot, &i)| *slot = m[i as usize]);
        }
        self.smoothing_lengths.clear();
        self.max_smoothing_length.clear();
        if self.nodes.is_empty() {
            return Ok(true);
        }
        // Subtrees of at most `PARALLEL_BUILD_THRESHOLD` particles are refit on separate rayon
        // tasks, each by one reverse sweep over its contiguous node range (children follow
        // their parent, so a reverse sweep sees every child first); their ancestors follow.
        let mut cube_halves = [self.root_half; BITS_PER_AXIS as usize + 1];
        for level in 1..cube_halves.len() {
            cube_halves[level] = 0.5 * cube_halves[level - 1];
        }
        let refit = Refit { positions: &self.positions, masses: &self.masses, cube_halves };
        let (mut subtrees, mut ancestors) = (Vec::new(), Vec::new());
        let mut n = 0;
        while n < self.nodes.len() {
            let node = &self.nodes[n];
            if node.leaf || node.count as usize <= PARALLEL_BUILD_THRESHOLD {
                subtrees.push(n..node.next as usize);
                n = node.next as usize;
            } else {
                ancestors.push(n);
                n += 1;
            }
        }
        let multipoles = self.config.multipoles;
        let mut pieces = Vec::with_capacity(subtrees.len());
        let (mut nodes, mut moments): (&mut [Node], &mut [Moments]) = (&mut self.nodes, &mut self.moments);
        let mut offset = 0;
        for range in &subtrees {
            let (_, rest) = std::mem::take(&mut nodes).split_at_mut(range.start - offset);
            let (piece, rest) = rest.split_at_mut(range.len());
            nodes = rest;
            let (mpiece, mrest) = if multipoles {
                let (_, m) = std::mem::take(&mut moments).split_at_mut(range.start - offset);
                m.split_at_mut(range.len())
            } else {
                (&mut [][..], &mut [][..])
            };
            moments = mrest;
            offset = range.end;
            pieces.push((piece, mpiece, range.start));
        }
        let fits = pieces
            .into_par_iter()
            .map(|(nodes, moments, base)| {
                (0..nodes.len()).rev().fold(true, |fits, k| refit.node(nodes, moments, base, k) & fits)
            })
            .reduce(|| true, |a, b| a & b);
        for &n in ancestors.iter().rev() {
            refit.node(&mut self.nodes, &mut self.moments, 0, n);
        }
        Ok(fits)
    }

    /// Drops particles and renumbers the rest without a rebuild: `new_index[i]` is the new
    /// caller index of the particle that had caller index `i`, or [`REMOVED`]. The kept
    /// particles keep their slots' order (so the tree stays Morton-ordered); a node left
    /// without particles goes with its subtree, and every other node keeps its place in the
    /// hierarchy. O(N + nodes), against a build's sort: after a sink swallows a few gas
    /// particles at a sync point the trees are kept instead of rebuilt.
    ///
    /// Node boxes and each node's largest smoothing length are left as they were: they bound
    /// a superset of the node's particles, so neighbour queries stay correct (only slightly
    /// looser) until the next refit. The mass moments still count the removed mass, so a
    /// multipole tree must be refit ([`Octree::refit`], as [`crate::ReusedTree::acquire`]
    /// does) before its next force evaluation.
    ///
    /// Errors, leaving the tree unchanged, when `new_index` has not one entry per particle,
    /// when the kept particles' new indices are not exactly `0..kept` (each once), or for a
    /// tree that spans ranks (its top nodes hold other ranks' moments).
    pub fn remove_particles(&mut self, new_index: &[u32]) -> Result<(), CoreError> {
        let n = self.len();
        if new_index.len() != n {
            return Err(CoreError::InvalidInput(format!(
                "a tree over {n} particles was given {} new indices",
                new_index.len()
            )));
        }
        if self.distribution.is_some() {
            return Err(CoreError::InvalidInput("a tree that spans ranks cannot drop particles locally".into()));
        }
        let kept = new_index.iter().filter(|&&k| k != REMOVED).count();
        let mut seen = vec![false; kept];
        for &k in new_index.iter().filter(|&&k| k != REMOVED) {
            match seen.get_mut(k as usize) {
                Some(slot) if !*slot => *slot = true,
                _ => {
                    return Err(CoreError::InvalidInput(format!(
                        "new index {k} is out of range for {kept} kept particles, or given twice"
                    )))
                }
            }
        }
        // Slots: compact in place, counting the kept slots before each old slot.
        let (with_masses, with_h) = (!self.masses.is_empty(), !self.smoothing_lengths.is_empty());
        let mut kept_before = Vec::with_capacity(n + 1);
        let mut written = 0;
        for slot in 0..n {
            kept_before.push(written as u32);
            let new = new_index[self.order[slot] as usize];
            if new != REMOVED {
                self.order[written] = new;
                self.positions[written] = self.positions[slot];
                if with_masses {
                    self.masses[written] = self.masses[slot];
                }
                if with_h {
                    self.smoothing_lengths[written] = self.smoothing_lengths[slot];
                }
                written += 1;
            }
        }
        kept_before.push(written as u32);
        self.order.truncate(written);
        self.positions.truncate(written);
        update_slot_columns(&mut self.columns, &self.positions);
        self.masses.truncate(written);
        self.smoothing_lengths.truncate(written);
        // Nodes: a node's slots are contiguous, so its new range follows from the counts;
        // nodes are in depth-first order and an emptied node's subtree is empty too, so the
        // kept nodes stay depth-first and `next` maps to the count of kept nodes before it.
        let (with_moments, with_hmax) = (!self.moments.is_empty(), !self.max_smoothing_length.is_empty());
        let mut nodes_kept_before = Vec::with_capacity(self.nodes.len() + 1);
        let mut kept_nodes = 0;
        for k in 0..self.nodes.len() {
            nodes_kept_before.push(kept_nodes as u32);
            let node = self.nodes[k];
            let first = kept_before[node.first as usize];
            let count = kept_before[(node.first + node.count) as usize] - first;
            if count > 0 {
                self.nodes[kept_nodes] = Node { first, count, ..node };
                if with_moments {
                    self.moments[kept_nodes] = self.moments[k];
                }
                if with_hmax {
                    self.max_smoothing_length[kept_nodes] = self.max_smoothing_length[k];
                }
                kept_nodes += 1;
            }
        }
        nodes_kept_before.push(kept_nodes as u32);
        self.nodes.truncate(kept_nodes);
        for node in &mut self.nodes {
            node.next = nodes_kept_before[node.next as usize];
        }
        self.moments.truncate(kept_nodes);
        self.max_smoothing_length.truncate(kept_nodes);
        Ok(())
    }
}

/// The entry of [`Octree::remove_particles`]'s index map for a particle that is gone.
pub const REMOVED: u32 = u32::MAX;

/// What [`Octree::refit`] reads while it rewrites the nodes.
struct Refit<'a> {
    positions: &'a [DVec3],
    masses: &'a [f64],
    /// Half the cube edge per level.
    cube_halves: [f64; BITS_PER_AXIS as usize + 1],
}

impl Refit<'_> {
    /// Refits node `k` of `nodes` (global index `base + k`; `moments` alike, or empty without
    /// multipoles) from its particles (a leaf) or its already refit children. Returns whether
    /// a leaf's particles still fit four times its cube's edge (true for internal nodes).
    fn node(&self, nodes: &mut [Node], moments: &mut [Moments], base: usize, k: usize) -> bool {
        let node = nodes[k];
        let cube_half = self.cube_halves[node.level as usize];
        let range = node.first as usize..(node.first + node.count) as usize;
        let (centre, half) = if node.leaf {
            points_box(&self.positions[range.clone()])
        } else {
            union_box(ChildIter { nodes, base, next: k + 1, end: node.next as usize - base }.map(|c| &nodes[c]))
        };
        if !moments.is_empty() {
            let combined = if node.leaf {
                leaf_moments(&self.positions[range.clone()], &self.masses[range])
            } else {
                combine_moments(
                    ChildIter { nodes, base, next: k + 1, end: node.next as usize - base }.map(|c| moments[c]),
                )
            };
            // The cube keeps its centre and grows to hold the node's box.
            let built = moments[k];
            let reach = ((centre - built.cube_centre).abs() + half).max_element();
            moments[k] = Moments { cube_centre: built.cube_centre, cube_side: 2.0 * cube_half.max(reach), ..combined };
        }
        nodes[k].box_centre = centre;
        nodes[k].box_half = half;
        !node.leaf || half.max_element() <= 4.0 * cube_half
    }
}

/// The local indices of a node's children in a slice of the node array that starts at global
/// index `base`: from its first child `next` to `end`, the end of its subtree.
#[derive(Clone)]
struct ChildIter<'a> {
    nodes: &'a [Node],
    base: usize,
    next: usize,
    end: usize,
}

impl Iterator for ChildIter<'_> {
    type Item = usize;
    fn next(&mut self) -> Option<usize> {
        (self.next < self.end).then(|| {
            let child = self.next;
            self.next = self.nodes[child].next as usize - self.base;
            child
        })
    }
}

pub(crate) struct Builder<'a> {
    pub(crate) keys: &'a [u64],
    pub(crate) positions: &'a [DVec3],
    pub(crate) masses: &'a [f64],
    pub(crate) config: TreeConfig,
}

/// A run of consecutive nodes of the depth-first array (with their moments, if any), built on
/// one rayon task; its nodes' `next` indices count from the run's first node.
struct Piece {
    nodes: Vec<Node>,
    moments: Vec<Moments>,
}

/// The cell a subtree is built over: slots `first..end` (sorted by key) at `level`, in the cube
/// of centre `centre` and half edge `half_size`.
#[derive(Clone, Copy)]
pub(crate) struct Cell {
    pub(crate) first: usize,
    pub(crate) end: usize,
    pub(crate) level: u32,
    pub(crate) centre: DVec3,
    pub(crate) half_size: f64,
}

impl Cell {
    fn count(&self) -> usize {
        self.end - self.first
    }
}

impl Builder<'_> {
    /// The subtree over `cell` in depth-first order, `next` indices counting from its root.
    /// Subtrees of more than `PARALLEL_BUILD_THRESHOLD` particles build their children on rayon
    /// tasks, each into its own runs of nodes ([`Piece`]), which are copied once into the result
    /// in parallel. (They were appended level by level, so at N = 10⁶ every node was copied
    /// three times, on one thread at the root, into freshly grown arrays: half of the build's
    /// time.)
    pub(crate) fn build_subtree(&self, cell: Cell) -> (Vec<Node>, Vec<Moments>) {
        let mut pieces = self.pieces(cell);
        if pieces.len() == 1 {
            let piece = pieces.pop().expect("one piece");
            return (piece.nodes, piece.moments);
        }
        // Where each piece starts in the whole array.
        let mut starts = Vec::with_capacity(pieces.len());
        let mut total = 0;
        for piece in &pieces {
            starts.push(total);
            total += piece.nodes.len();
        }
        let piece_of = |k: usize| {
            let p = starts.partition_point(|&start| start <= k) - 1;
            (p, k - starts[p])
        };
        let nodes = (0..total)
            .into_par_iter()
            .map(|k| {
                let (p, offset) = piece_of(k);
                let mut node = pieces[p].nodes[offset];
                node.next += starts[p] as u32;
                node
            })
            .collect();
        let moments = if self.config.multipoles {
            (0..total)
                .into_par_iter()
                .map(|k| {
                    let (p, offset) = piece_of(k);
                    pieces[p].moments[offset]
                })
                .collect()
        } else {
            Vec::new()
        };
        (nodes, moments)
    }

    /// The subtree of [`Builder::build_subtree`] as runs of nodes in depth-first order: one run
    /// for a subtree of at most `PARALLEL_BUILD_THRESHOLD` particles (or a leaf), else the
    /// root alone followed by its children's runs, built on rayon tasks.
    fn pieces(&self, cell: Cell) -> Vec<Piece> {
        let count = cell.count();
        if count <= PARALLEL_BUILD_THRESHOLD || self.is_leaf(&cell) {
            // Room for two nodes per leaf's worth of particles. Clustered sets need more (a
            // Plummer sphere of 10⁶ has 0.69 nodes per particle with leaves of 4) and grow the
            // run once; reserving a node per particle measured no faster.
            let estimate = 2 * count / self.config.leaf_size + 16;
            let mut nodes = Vec::with_capacity(estimate);
            let mut moments = Vec::with_capacity(if self.config.multipoles { estimate } else { 0 });
            self.build_node(&mut nodes, &mut moments, cell);
            return vec![Piece { nodes, moments }];
        }
        let (children, child_count) = self.octants(&cell);
        let built: Vec<Vec<Piece>> = children[..child_count].par_iter().map(|&child| self.pieces(child)).collect();
        // Each child's root is its first run's first node; the subtree ends after them all.
        let size: usize = built.iter().flatten().map(|piece| piece.nodes.len()).sum();
        let mut root = self.new_node(&cell, 0);
        root.next = 1 + size as u32;
        (root.box_centre, root.box_half) = union_box(built.iter().map(|runs| &runs[0].nodes[0]));
        let moments = if self.config.multipoles {
            let combined = combine_moments(built.iter().map(|runs| runs[0].moments[0]));
            vec![with_geometry(combined, &cell)]
        } else {
            Vec::new()
        };
        let mut pieces = Vec::with_capacity(1 + built.iter().map(Vec::len).sum::<usize>());
        pieces.push(Piece { nodes: vec![root], moments });
        pieces.extend(built.into_iter().flatten());
        pieces
    }

    /// Whether the node over `cell` is a leaf.
    fn is_leaf(&self, cell: &Cell) -> bool {
        cell.count() <= self.config.leaf_size || cell.level >= BITS_PER_AXIS
    }

    /// The node over `cell`, stored at `index`, before its box and the end of its subtree are
    /// known.
    fn new_node(&self, cell: &Cell, index: usize) -> Node {
        Node {
            box_centre: DVec3::ZERO,
            box_half: DVec3::ZERO,
            first: cell.first as u32,
            count: cell.count() as u32,
            next: index as u32 + 1,
            leaf: self.is_leaf(cell),
            level: cell.level as u8,
        }
    }

    /// The non-empty octants of `cell`'s (sorted) key range, as cells one level down, and how
    /// many there are.
    fn octants(&self, cell: &Cell) -> ([Cell; 8], usize) {
        let shift = 3 * (BITS_PER_AXIS - 1 - cell.level);
        let keys = &self.keys[cell.first..cell.end];
        let mut bounds = [0usize; 9];
        for (octant, bound) in bounds.iter_mut().enumerate().skip(1).take(7) {
            *bound = keys.partition_point(|k| ((k >> shift) & 7) < octant as u64);
        }
        bounds[8] = cell.count();
        let quarter = 0.5 * cell.half_size;
        let mut children = [*cell; 8];
        let mut child_count = 0;
        for o in 0..8 {
            if bounds[o + 1] > bounds[o] {
                let sign = |bit: usize| {
                    if (o >> bit) & 1 == 1 {
                        quarter
                    } else {
                        -quarter
                    }
                };
                children[child_count] = Cell {
                    first: cell.first + bounds[o],
                    end: cell.first + bounds[o + 1],
                    level: cell.level + 1,
                    centre: cell.centre + DVec3::new(sign(2), sign(1), sign(0)),
                    half_size: quarter,
                };
                child_count += 1;
            }
        }
        (children, child_count)
    }

    /// Appends the subtree over `cell` to `nodes`/`moments` in depth-first order, on this
    /// thread.
    fn build_node(&self, nodes: &mut Vec<Node>, moments: &mut Vec<Moments>, cell: Cell) {
        let index = nodes.len();
        let mut node = self.new_node(&cell, index);
        let slots = cell.first..cell.end;
        if node.leaf {
            (node.box_centre, node.box_half) = points_box(&self.positions[slots.clone()]);
            nodes.push(node);
            if self.config.multipoles {
                let leaf = leaf_moments(&self.positions[slots.clone()], &self.masses[slots]);
                moments.push(with_geometry(leaf, &cell));
            }
            return;
        }
        nodes.push(node);
        if self.config.multipoles {
            moments.push(Moments::default());
        }
        let (children, child_count) = self.octants(&cell);
        let mut child_roots = [0usize; 8];
        for (k, &child) in children[..child_count].iter().enumerate() {
            child_roots[k] = nodes.len();
            self.build_node(nodes, moments, child);
        }
        let child_roots = &child_roots[..child_count];
        let mut root = nodes[index];
        root.next = nodes.len() as u32;
        (root.box_centre, root.box_half) = union_box(child_roots.iter().map(|&c| &nodes[c]));
        nodes[index] = root;
        if self.config.multipoles {
            let combined = combine_moments(child_roots.iter().map(|&c| moments[c]));
            moments[index] = with_geometry(combined, &cell);
        }
    }
}

/// `moments` with `cell`'s cube.
fn with_geometry(mut moments: Moments, cell: &Cell) -> Moments {
    moments.cube_centre = cell.centre;
    moments.cube_side = 2.0 * cell.half_size;
    moments
}

/// Particles in slot order: Morton keys in the cube (`corner`, `size`), ascending (ties in index
/// order), the permutation, and the positions and masses (empty without) permuted by it.
pub(crate) struct SortedSlots {
    pub(crate) keys: Vec<u64>,
    pub(crate) order: Vec<u32>,
    pub(crate) positions: Vec<DVec3>,
    pub(crate) masses: Vec<f64>,
}

/// Sorts the particles into slot (Morton) order in the cube (`corner`, `size`).
pub(crate) fn sort_slots(positions: &[DVec3], masses: Option<&[f64]>, corner: DVec3, size: f64) -> SortedSlots {
    let mut keyed: Vec<(u64, u32)> =
        positions.par_iter().enumerate().map(|(i, p)| (morton_key(*p, corner, size), i as u32)).collect();
    keyed.par_sort_unstable();
    let keys: Vec<u64> = keyed.par_iter().map(|k| k.0).collect();
    let order: Vec<u32> = keyed.par_iter().map(|k| k.1).collect();
    drop(keyed);
    let sorted_positions = order.par_iter().map(|&i| positions[i as usize]).collect();
    let sorted_masses = match masses {
        Some(m) => order.par_iter().map(|&i| m[i as usize]).collect(),
        None => Vec::new(),
    };
    SortedSlots { keys, order, positions: sorted_positions, masses: sorted_masses }
}

/// Checks what a build or refit is given; returns the masses when the tree has multipoles.
/// Errors name the first particle with a non-finite coordinate or a non-positive mass.
pub(crate) fn checked_inputs<'a>(
    positions: &[DVec3],
    masses: Option<&'a [f64]>,
    config: TreeConfig,
) -> Result<Option<&'a [f64]>, CoreError> {
    if let Some(bad) = first_failing(positions, |p| p.is_finite()) {
        return Err(CoreError::NonFinite { field: "position", particle: bad });
    }
    if !config.multipoles {
        return Ok(None);
    }
    let m = masses.ok_or_else(|| CoreError::InvalidInput("a tree with multipoles needs masses".into()))?;
    if m.len() != positions.len() {
        return Err(CoreError::InvalidInput(format!("{} masses for {} positions", m.len(), positions.len())));
    }
    if let Some(bad) = first_failing(m, |m| m.is_finite() && *m > 0.0) {
        return Err(if m[bad].is_finite() {
            CoreError::NotPositive { field: "mass", particle: bad, value: m[bad] }
        } else {
            CoreError::NonFinite { field: "mass", particle: bad }
        });
    }
    Ok(Some(m))
}

/// The first index whose item fails `ok`. Chunks are scanned in parallel with plain loops:
/// rayon's per-item `position_first` cost as much as the rest of a refit.
fn first_failing<T: Sync>(items: &[T], ok: impl Fn(&T) -> bool + Sync) -> Option<usize> {
    const CHUNK: usize = 8192;
    let chunk = items.par_chunks(CHUNK).position_first(|c| !c.iter().fold(true, |all, x| all & ok(x)))?;
    Some(chunk * CHUNK + items[chunk * CHUNK..].iter().position(|x| !ok(x))?)
}

/// Tight bounding box (centre, half extents) of a non-empty set of points.
fn points_box(points: &[DVec3]) -> (DVec3, DVec3) {
    let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    for p in points {
        lo = lo.min(*p);
        hi = hi.max(*p);
    }
    (0.5 * (lo + hi), 0.5 * (hi - lo))
}

/// Tight bounding box of a union of nodes' boxes.
pub(crate) fn union_box<'a>(children: impl Iterator<Item = &'a Node>) -> (DVec3, DVec3) {
    let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    for c in children {
        lo = lo.min(c.box_centre - c.box_half);
        hi = hi.max(c.box_centre + c.box_half);
    }
    (0.5 * (lo + hi), 0.5 * (hi - lo))
}

/// Mass, centre of mass and quadrupole of a leaf's particles.
fn leaf_moments(positions: &[DVec3], masses: &[f64]) -> Moments {
    let mut mass = 0.0;
    let mut weighted = DVec3::ZERO;
    for (p, m) in positions.iter().zip(masses) {
        mass += m;
        weighted += *m * *p;
    }
    let com = weighted / mass;
    let mut q = [0.0; 6];
    for (p, m) in positions.iter().zip(masses) {
        add_point_quadrupole(&mut q, *m, *p - com);
    }
    Moments { mass, centre_of_mass: com, quadrupole: q, ..Default::default() }
}

/// Adds `m (3 d dᵀ − d² I)` to a packed quadrupole.
#[inline(always)]
fn add_point_quadrupole(q: &mut [f64; 6], m: f64, d: DVec3) {
    let d2 = d.length_squared();
    q[0] += m * (3.0 * d.x * d.x - d2);
    q[1] += m * (3.0 * d.y * d.y - d2);
    q[2] += m * (3.0 * d.z * d.z - d2);
    q[3] += m * 3.0 * d.x * d.y;
    q[4] += m * 3.0 * d.x * d.z;
    q[5] += m * 3.0 * d.y * d.z;
}

/// Moments of a union of nodes: masses add, and each child's quadrupole is shifted to the new
/// centre of mass by the parallel-axis term `m_c (3 d dᵀ − d² I)`, `d = com_c − com`.
pub(crate) fn combine_moments(children: impl Iterator<Item = Moments>) -> Moments {
    // One pass to gather the (at most eight) children, then two over the local copies.
    let mut local = [(0.0, DVec3::ZERO, [0.0; 6]); 8];
    let mut count = 0;
    for c in children {
        local[count] = (c.mass, c.centre_of_mass, c.quadrupole);
        count += 1;
    }
    let local = &local[..count];
    let mass: f64 = local.iter().map(|c| c.0).sum();
    let com = local.iter().map(|c| c.0 * c.1).sum::<DVec3>() / mass;
    let mut q = [0.0; 6];
    for (m, c, child_q) in local {
        for (qk, ck) in q.iter_mut().zip(child_q) {
            *qk += ck;
        }
        add_point_quadrupole(&mut q, *m, *c - com);
    }
    Moments { mass, centre_of_mass: com, quadrupole: q, ..Default::default() }
}

/// Slot positions as three coordinate columns.
pub(crate) fn slot_columns(positions: &[DVec3]) -> [Vec<f64>; 3] {
    let mut columns = Default::default();
    update_slot_columns(&mut columns, positions);
    columns
}

/// Refills the coordinate columns from `positions`, reusing their storage.
pub(crate) fn update_slot_columns(columns: &mut [Vec<f64>; 3], positions: &[DVec3]) {
    for (axis, column) in columns.iter_mut().enumerate() {
        column.clear();
        column.extend(positions.iter().map(|p| p[axis]));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lattice(n: usize) -> Vec<DVec3> {
        let mut v = Vec::new();
        for i in 0..n {
            for j in 0..n {
                for k in 0..n {
                    v.push(DVec3::new(i as f64, j as f64 * 1.1, k as f64 * 0.9));
                }
            }
        }
        v
    }

    #[test]
    fn every_particle_is_in_exactly_one_leaf_and_nodes_nest() {
        let pos = lattice(12);
        let masses = vec![1.0; pos.len()];
        let tree = Octree::build(&pos, Some(&masses), TreeConfig { leaf_size: 5, multipoles: true }).unwrap();
        let mut seen = vec![0u32; pos.len()];
        for node in tree.nodes.iter().filter(|n| n.leaf) {
            assert!(node.count as usize <= 5);
            for s in node.first..node.first + node.count {
                seen[tree.order[s as usize] as usize] += 1;
                let p = tree.positions[s as usize];
                let lo = node.box_centre - node.box_half;
                let hi = node.box_centre + node.box_half;
                assert!(p.cmpge(lo - 1e-12).all() && p.cmple(hi + 1e-12).all());
            }
        }
        assert!(seen.iter().all(|&c| c == 1));
        assert_eq!(tree.nodes[0].next as usize, tree.nodes.len());
        // Root moments equal the totals.
        let root = tree.moments[0];
        assert!((root.mass - pos.len() as f64).abs() < 1e-9);
        let com = pos.iter().copied().sum::<DVec3>() / pos.len() as f64;
        assert!((root.centre_of_mass - com).length() < 1e-9);
        // Combined quadrupole equals the direct sum about the global centre of mass.
        let mut q = [0.0; 6];
        for p in &pos {
            add_point_quadrupole(&mut q, 1.0, *p - com);
        }
        for k in 0..6 {
            assert!((q[k] - root.quadrupole[k]).abs() < 1e-8 * q[0].abs().max(1.0), "Q[{k}]");
        }
    }

    #[test]
    fn degenerate_inputs_build() {
        let t = Octree::build(&[], Some(&[]), TreeConfig::default()).unwrap();
        assert!(t.is_empty() && t.node_count() == 0);
        let t = Octree::build(&[DVec3::ONE], Some(&[1.0]), TreeConfig::default()).unwrap();
        assert_eq!(t.node_count(), 1);
        // 100 particles at one point: they end in one leaf at maximum depth.
        let p = vec![DVec3::new(0.3, -2.0, 7.0); 100];
        let t = Octree::build(&p, Some(&vec![0.01; 100]), TreeConfig::default()).unwrap();
        assert_eq!(t.nodes.iter().filter(|n| n.leaf).map(|n| n.count).sum::<u32>(), 100);
    }

    #[test]
    fn non_finite_coordinates_name_the_particle() {
        let mut p = lattice(3);
        p[17].y = f64::INFINITY;
        let err = Octree::build(&p, None, TreeConfig { leaf_size: 8, multipoles: false }).unwrap_err();
        assert_eq!(err, CoreError::NonFinite { field: "position", particle: 17 });
        let err = Octree::build(&lattice(2), Some(&[1.0, 1.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0]), TreeConfig::default())
            .unwrap_err();
        assert!(matches!(err, CoreError::NotPositive { field: "mass", particle: 2, .. }));
    }

    /// Moments of slots `range` summed directly (the truth a refit node must equal).
    fn direct_moments(tree: &Octree, range: std::ops::Range<usize>) -> (f64, DVec3, [f64; 6]) {
        let mass: f64 = tree.masses[range.clone()].iter().sum();
        let com = range.clone().map(|s| tree.masses[s] * tree.positions[s]).sum::<DVec3>() / mass;
        let mut q = [0.0; 6];
        for s in range {
            add_point_quadrupole(&mut q, tree.masses[s], tree.positions[s] - com);
        }
        (mass, com, q)
    }

    /// Random points in a unit cube with random masses, and the same points moved by up to
    /// `step` along each axis.
    fn cloud_and_moved(n: usize, step: f64, seed: u64) -> (Vec<DVec3>, Vec<f64>, Vec<DVec3>) {
        use rand::{rngs::StdRng, Rng, SeedableRng};
        let mut rng = StdRng::seed_from_u64(seed);
        let mut point = |scale: f64| DVec3::new(rng.gen(), rng.gen(), rng.gen()) * scale;
        let positions: Vec<DVec3> = (0..n).map(|_| point(1.0)).collect();
        let moved = positions.iter().map(|p| *p + (point(2.0) - DVec3::ONE) * step).collect();
        let masses = (0..n).map(|i| 0.5 + (i % 7) as f64 * 0.1).collect();
        (positions, masses, moved)
    }

    #[test]
    fn the_parallel_build_equals_the_one_thread_recursion() {
        // 100,000 points, a third of them in a dense clump: subtrees above
        // `PARALLEL_BUILD_THRESHOLD` particles on several levels, so runs of nodes built on separate tasks are joined from several depths.
        // The joined array must be the one-thread depth-first build, bit for bit (the same
        // operations on the same values), with every `next` pointing past its subtree.
        let (mut positions, masses, _) = cloud_and_moved(100_000, 0.0, 11);
        for p in positions.iter_mut().step_by(3) {
            *p = DVec3::splat(0.5) + (*p - DVec3::splat(0.5)) * 0.01;
        }
        let config = TreeConfig::default();
        let tree = Octree::build(&positions, Some(&masses), config).unwrap();
        let (corner, size) = bounding_cube(&positions);
        let sorted = sort_slots(&positions, Some(&masses), corner, size);
        let builder = Builder { keys: &sorted.keys, positions: &sorted.positions, masses: &sorted.masses, config };
        let (mut nodes, mut moments) = (Vec::new(), Vec::new());
        let half = 0.5 * size;
        let root =
            Cell { first: 0, end: positions.len(), level: 0, centre: corner + DVec3::splat(half), half_size: half };
        builder.build_node(&mut nodes, &mut moments, root);
        // Nodes built on their own tasks, and the deepest of them.
        let split = tree.nodes.iter().filter(|n| n.count as usize > PARALLEL_BUILD_THRESHOLD);
        let (count, depth) = split.fold((0, 0), |(c, d), n| (c + 1, d.max(n.level)));
        assert!(count >= 10 && depth >= 2, "the parallel branches are exercised: {count} nodes, depth {depth}");
        assert_eq!(tree.nodes, nodes);
        assert_eq!(tree.moments, moments);
    }

    #[test]
    fn a_refit_tree_has_the_boxes_and_moments_of_its_particles_new_positions() {
        // 20,000 points (large enough for the parallel branches) moved by up to 0.01 per
        // axis, a quarter of the mean spacing 0.037 and up to the edge of the smallest leaves'
        // cubes: many particles leave their cubes.
        let (positions, masses, moved) = cloud_and_moved(20_000, 0.01, 7);
        let config = TreeConfig { leaf_size: 4, multipoles: true };
        let mut tree = Octree::build(&positions, Some(&masses), config).unwrap();
        let built = tree.clone();
        assert!(tree.refit(&moved, Some(&masses)).unwrap(), "a small drift keeps the partition usable");
        assert_eq!(tree.order, built.order);
        for (n, node) in tree.nodes.iter().enumerate() {
            let built_node = built.nodes[n];
            assert_eq!(
                (node.first, node.count, node.next, node.leaf),
                (built_node.first, built_node.count, built_node.next, built_node.leaf)
            );
            let range = node.first as usize..(node.first + node.count) as usize;
            for s in range.clone() {
                assert_eq!(tree.positions[s], moved[tree.order[s] as usize]);
            }
            // The box is the tight box of the new positions (exact for a leaf; an internal
            // node's, from its children's centres and half extents, to round-off in coordinates
            // of order 1).
            let (centre, half) = points_box(&tree.positions[range.clone()]);
            if node.leaf {
                assert_eq!((node.box_centre, node.box_half), (centre, half), "leaf {n}");
            }
            let off = (node.box_centre - centre).abs().max(DVec3::splat(0.0)) + (node.box_half - half).abs();
            assert!(off.max_element() < 1e-15, "node {n}: box off by {off}");
            let (mass, com, q) = direct_moments(&tree, range);
            let m = tree.moments[n];
            // Sums of up to 20,000 terms in another order: a relative 1e-12 is round-off.
            assert!((m.mass - mass).abs() <= 1e-12 * mass, "node {n} mass");
            assert!((m.centre_of_mass - com).length() <= 1e-12, "node {n} centre of mass");
            let scale = q.iter().map(|x| x.abs()).fold(mass * 1e-12, f64::max);
            for (k, (refit, direct)) in m.quadrupole.iter().zip(q).enumerate() {
                assert!((refit - direct).abs() <= 1e-11 * scale, "node {n} Q[{k}]: {refit} vs {direct}");
            }
            // The cube keeps its centre and holds the box.
            assert_eq!(m.cube_centre, built.moments[n].cube_centre);
            let reach = ((node.box_centre - m.cube_centre).abs() + node.box_half).max_element();
            assert!(
                reach <= 0.5 * m.cube_side * (1.0 + 1e-15),
                "node {n}: box reaches {reach}, cube half {}",
                0.5 * m.cube_side
            );
        }
    }

    #[test]
    fn neighbour_queries_on_a_refit_tree_equal_all_pairs() {
        let (positions, _, moved) = cloud_and_moved(3_000, 0.05, 11);
        let mut tree = Octree::build(&positions, None, TreeConfig { leaf_size: 8, multipoles: false }).unwrap();
        assert!(tree.refit(&moved, None).unwrap());
        let domain = treesph_core::Domain::open();
        let radii: Vec<f64> = (0..moved.len()).map(|i| 0.1 + 0.05 * ((i % 5) as f64 / 4.0)).collect();
        let symmetric = tree.neighbour_lists(&domain, &radii, crate::NeighbourMode::Symmetric);
        let gather = tree.neighbour_lists(&domain, &radii, crate::NeighbourMode::Gather);
        let mut pairs = 0;
        for i in 0..moved.len() {
            let all_pairs = |symmetric: bool| -> Vec<u32> {
                (0..moved.len() as u32)
                    .filter(|&j| {
                        let r = (moved[i] - moved[j as usize]).length();
                        r < if symmetric { radii[i].max(radii[j as usize]) } else { radii[i] }
                    })
                    .collect()
            };
            assert_eq!(gather[i], all_pairs(false), "gather list of {i}");
            assert_eq!(symmetric[i], all_pairs(true), "symmetric list of {i}");
            pairs += symmetric[i].len();
        }
        assert!(pairs > 20 * moved.len(), "the test must have neighbours to find: {pairs}");
    }

    #[test]
    fn a_refit_says_when_the_partition_has_aged_and_checks_its_input() {
        let (positions, masses, mut moved) = cloud_and_moved(2_000, 0.0, 3);
        let config = TreeConfig { leaf_size: 4, multipoles: true };
        let mut tree = Octree::build(&positions, Some(&masses), config).unwrap();
        assert!(tree.refit(&moved, Some(&masses)).unwrap(), "unmoved particles fit");
        // One particle across the cube (a periodic wrap does this): still correct, but aged.
        moved[100].x += 0.9 * if moved[100].x > 0.5 { -1.0 } else { 1.0 };
        assert!(!tree.refit(&moved, Some(&masses)).unwrap());
        let root = tree.moments[0];
        let (mass, com, _) = direct_moments(&tree, 0..moved.len());
        assert!((root.mass - mass).abs() < 1e-12 * mass && (root.centre_of_mass - com).length() < 1e-12);
        assert!(tree.refit(&moved[1..], Some(&masses[1..])).is_err(), "another particle count");
        moved[5].z = f64::NAN;
        assert_eq!(
            tree.refit(&moved, Some(&masses)).unwrap_err(),
            CoreError::NonFinite { field: "position", particle: 5 }
        );
        assert!(tree.refit(&positions, None).is_err(), "a tree with multipoles needs masses");
    }

    #[test]
    fn a_tree_that_drops_particles_serves_the_rest_exactly() {
        // 5,000 points; a clump of 400 (the 400 nearest to one point, within about 0.27: whole
        // leaves and subtrees empty, as when a sink swallows a clump) and every 13th particle
        // elsewhere are removed, and the rest renumbered in order.
        let (positions, masses, moved) = cloud_and_moved(5_000, 0.003, 5);
        let config = TreeConfig { leaf_size: 6, multipoles: true };
        let clump = DVec3::new(0.2, 0.3, 0.25);
        let mut by_distance: Vec<usize> = (0..positions.len()).collect();
        by_distance.sort_by(|&a, &b| (positions[a] - clump).length().total_cmp(&(positions[b] - clump).length()));
        let mut gone = vec![false; positions.len()];
        by_distance[..400].iter().for_each(|&i| gone[i] = true);
        (0..positions.len()).step_by(13).for_each(|i| gone[i] = true);
        let mut new_index = vec![REMOVED; positions.len()];
        let mut kept = Vec::new();
        for i in (0..positions.len()).filter(|&i| !gone[i]) {
            new_index[i] = kept.len() as u32;
            kept.push(i);
        }
        let kept_moved: Vec<DVec3> = kept.iter().map(|&i| moved[i]).collect();
        let kept_masses: Vec<f64> = kept.iter().map(|&i| masses[i]).collect();
        let mut tree = Octree::build(&positions, Some(&masses), config).unwrap();
        let nodes_before = tree.node_count();
        // Bad maps leave the tree as it was.
        assert!(tree.remove_particles(&new_index[1..]).is_err(), "one entry per particle");
        let mut twice = new_index.clone();
        twice[1] = twice[2];
        assert!(tree.remove_particles(&twice).is_err(), "an index given twice");
        assert_eq!(tree.len(), positions.len());
        tree.remove_particles(&new_index).unwrap();
        assert_eq!(tree.len(), kept.len());
        assert!(tree.node_count() < nodes_before, "the clump's nodes are gone");
        assert!(tree.nodes.iter().all(|n| n.count > 0));
        assert_eq!(tree.nodes[0].next as usize, tree.node_count());
        // Before a refit the boxes are those of a superset: neighbour queries are already exact.
        let domain = treesph_core::Domain::open();
        let kept_positions: Vec<DVec3> = kept.iter().map(|&i| positions[i]).collect();
        let radii = vec![0.12; kept.len()];
        let all_pairs = |points: &[DVec3], i: usize| -> Vec<u32> {
            (0..points.len() as u32).filter(|&j| (points[i] - points[j as usize]).length() < radii[i]).collect()
        };
        let gather = tree.neighbour_lists(&domain, &radii, crate::NeighbourMode::Gather);
        for i in (0..kept.len()).step_by(7) {
            assert_eq!(gather[i], all_pairs(&kept_positions, i), "gather list of {i} before the refit");
        }
        // After the refit to moved positions: every node's moments are its particles' own, and
        // the queries equal all pairs.
        assert!(tree.refit(&kept_moved, Some(&kept_masses)).unwrap());
        for (n, node) in tree.nodes.iter().enumerate() {
            let range = node.first as usize..(node.first + node.count) as usize;
            for s in range.clone() {
                assert_eq!(tree.positions[s], kept_moved[tree.order[s] as usize]);
            }
            let (mass, com, _) = direct_moments(&tree, range);
            assert!((tree.moments[n].mass - mass).abs() <= 1e-12 * mass, "node {n} mass");
            assert!((tree.moments[n].centre_of_mass - com).length() <= 1e-12, "node {n} centre of mass");
        }
        let total: f64 = kept_masses.iter().sum();
        assert!((tree.moments[0].mass - total).abs() <= 1e-12 * total);
        let gather = tree.neighbour_lists(&domain, &radii, crate::NeighbourMode::Gather);
        let mut pairs = 0;
        for (i, list) in gather.iter().enumerate() {
            assert_eq!(*list, all_pairs(&kept_moved, i), "gather list of {i} after the refit");
            pairs += list.len();
        }
        assert!(pairs > 10 * kept.len(), "the test must have neighbours to find: {pairs}");
    }

    #[test]
    fn hydro_only_tree_has_no_moments() {
        let t = Octree::build(&lattice(5), None, TreeConfig { leaf_size: 8, multipoles: false }).unwrap();
        assert!(t.moments.is_empty() && t.masses.is_empty());
    }
}
