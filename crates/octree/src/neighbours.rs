//! Neighbour queries over the tree.
//!
//! Two questions, both answered by stackless walks that prune nodes by their tight bounding
//! box (wrapped to the minimum image along periodic axes):
//!
//! * **gather**: all `j` with `|r_ij| < h_i` (density loop);
//! * **symmetric**: all `j` with `|r_ij| < max(h_i, h_j)` (force loop, where `j`'s own kernel
//!   may reach `i` even if `i`'s does not reach `j`). Needs [`Octree::set_smoothing_lengths`].
//!
//! The per-particle callbacks receive the caller's index `j`, the separation
//! `r_i − r_j` (minimum image) and `|r_ij|²`; the particle itself (r = 0) is included, so that
//! the density sum's self-term comes out of the same loop. Coincident particles appear as
//! separate neighbours at r = 0.
//!
//! Periodic queries assume `h < L/2` along each periodic axis (each pair is found once, at its
//! minimum image), which every SPH problem in a periodic box satisfies.

use crate::tree::Octree;
use glam::DVec3;
use rayon::prelude::*;
use treesph_core::Domain;

/// Which neighbour relation a batch query computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NeighbourMode {
    /// `|r_ij| < h_i`.
    Gather,
    /// `|r_ij| < max(h_i, h_j)`.
    Symmetric,
}

impl Octree {
    /// Calls `f(j, r_i − r_j, |r_ij|²)` for every particle `j` with `|r_ij| < radius`.
    #[inline(always)]
    pub fn for_each_within(&self, domain: &Domain, point: DVec3, radius: f64, mut f: impl FnMut(usize, DVec3, f64)) {
        self.for_each_candidate_within(domain, point, radius, |j, dx, r2, inside| {
            if inside {
                f(j, dx, r2)
            }
        })
    }

    /// Calls `f(j, r_i − r_j, |r_ij|², inside)` for every particle of every leaf whose box comes
    /// within `radius` of `point`, with `inside = |r_ij| < radius`: the particles of
    /// [`Octree::for_each_within`] in the same order, interleaved with rejected candidates, for
    /// callers that keep the accepted ones without a branch (about half the candidates fail in
    /// no predictable pattern, and a mispredicted branch costs more than the few operations a
    /// rejected candidate takes).
    #[inline(always)]
    pub fn for_each_candidate_within(
        &self,
        domain: &Domain,
        point: DVec3,
        radius: f64,
        f: impl FnMut(usize, DVec3, f64, bool),
    ) {
        self.walk_in(domain, point, |_| radius, |_, r2| r2 < radius * radius, f)
    }

    /// Calls `f(j, r_i − r_j, |r_ij|²)` for every `j` with `|r_ij| < max(h_i, h_j)`, where
    /// `h_i = smoothing_length` is the querying particle's and `h_j` were given to
    /// [`Octree::set_smoothing_lengths`].
    #[inline(always)]
    pub fn for_each_symmetric(
        &self,
        domain: &Domain,
        point: DVec3,
        smoothing_length: f64,
        mut f: impl FnMut(usize, DVec3, f64),
    ) {
        self.for_each_symmetric_candidate(domain, point, smoothing_length, |j, dx, r2, inside| {
            if inside {
                f(j, dx, r2)
            }
        })
    }

    /// [`Octree::for_each_symmetric`] with the rejected candidates of the visited leaves
    /// included and flagged, as [`Octree::for_each_candidate_within`] does for gathers.
    #[inline(always)]
    pub fn for_each_symmetric_candidate(
        &self,
        domain: &Domain,
        point: DVec3,
        smoothing_length: f64,
        f: impl FnMut(usize, DVec3, f64, bool),
    ) {
        assert_eq!(
            self.smoothing_lengths.len(),
            self.len(),
            "set_smoothing_lengths must be called before symmetric queries"
        );
        let hi2 = smoothing_length * smoothing_length;
        let hmax = &self.max_smoothing_length;
        let hs = &self.smoothing_lengths;
        let reach = |n: usize| smoothing_length.max(hmax[n]);
        // `|` rather than `||`: both sides are cheap, and a short circuit would be a branch.
        let accept = |s: usize, r2: f64| (r2 < hi2) | (r2 < hs[s] * hs[s]);
        self.walk_in(domain, point, reach, accept, f)
    }

    /// [`Octree::walk`] with the separation of `domain`: open space skips the minimum-image
    /// arithmetic entirely (one branch per query).
    #[inline(always)]
    fn walk_in(
        &self,
        domain: &Domain,
        point: DVec3,
        reach: impl Fn(usize) -> f64,
        accept: impl Fn(usize, f64) -> bool,
        f: impl FnMut(usize, DVec3, f64, bool),
    ) {
        if domain.is_periodic() {
            self.walk(point, |a, b| domain.separation(a, b), reach, accept, f)
        } else {
            self.walk(point, |a, b| a - b, reach, accept, f)
        }
    }

    /// The one neighbour walk: prunes node `n` when its box is at least `reach(n)` away, and
    /// calls `f` for each particle (slot `s`) of the leaves it reaches, with `accept(s, r²)`.
    #[inline(always)]
    fn walk(
        &self,
        point: DVec3,
        separation: impl Fn(DVec3, DVec3) -> DVec3,
        reach: impl Fn(usize) -> f64,
        accept: impl Fn(usize, f64) -> bool,
        mut f: impl FnMut(usize, DVec3, f64, bool),
    ) {
        let mut n = 0;
        let end = self.nodes.len();
        while n < end {
            let node = &self.nodes[n];
            let d = (separation(point, node.box_centre).abs() - node.box_half).max(DVec3::ZERO);
            let r = reach(n);
            if d.length_squared() >= r * r {
                n = node.next as usize;
                continue;
            }
            if node.leaf {
                for s in node.first as usize..(node.first + node.count) as usize {
                    let dx = separation(point, self.positions[s]);
                    let r2 = dx.length_squared();
                    f(self.order[s] as usize, dx, r2, accept(s, r2));
                }
                n = node.next as usize;
            } else {
                n += 1;
            }
        }
    }

    /// Neighbour lists of every tree particle (indexed and filled with the caller's indices,
    /// sorted ascending), computed in parallel. For tests and analysis; the SPH loops use the
    /// callback walks, which allocate nothing.
    ///
    /// `radii` are the smoothing lengths `h` in the caller's order. In
    /// [`NeighbourMode::Symmetric`] they are also recorded as with
    /// [`Octree::set_smoothing_lengths`].
    pub fn neighbour_lists(&mut self, domain: &Domain, radii: &[f64], mode: NeighbourMode) -> Vec<Vec<u32>> {
        assert_eq!(radii.len(), self.len(), "one radius per particle");
        if mode == NeighbourMode::Symmetric {
            self.set_smoothing_lengths(radii);
        }
        let this = &*self;
        let by_slot: Vec<Vec<u32>> = (0..this.len())
            .into_par_iter()
            .map(|s| {
                let i = this.order[s] as usize;
                let mut list = Vec::new();
                let push = |j: usize, _: DVec3, _: f64| list.push(j as u32);
                match mode {
                    NeighbourMode::Gather => this.for_each_within(domain, this.positions[s], radii[i], push),
                    NeighbourMode::Symmetric => this.for_each_symmetric(domain, this.positions[s], radii[i], push),
                }
                list.sort_unstable();
                list
            })
            .collect();
        let mut lists = vec![Vec::new(); this.len()];
        for (s, list) in by_slot.into_iter().enumerate() {
            lists[this.order[s] as usize] = list;
        }
        lists
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::TreeConfig;

    #[test]
    fn empty_and_single_particle_queries() {
        let t = Octree::build(&[], None, TreeConfig { leaf_size: 8, multipoles: false }).unwrap();
        let mut hits = 0;
        t.for_each_within(&Domain::open(), DVec3::ZERO, 1.0, |_, _, _| hits += 1);
        assert_eq!(hits, 0);
        let mut t = Octree::build(&[DVec3::ONE], None, TreeConfig { leaf_size: 8, multipoles: false }).unwrap();
        let lists = t.neighbour_lists(&Domain::open(), &[0.5], NeighbourMode::Symmetric);
        assert_eq!(lists, vec![vec![0]]);
    }
}
