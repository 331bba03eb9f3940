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

/// The leaves a group of nearby queries may need, collected by one walk
/// ([`Octree::collect_shared_gather`] or [`Octree::collect_shared_symmetric`]) for every query
/// of the group to reuse (GADGET-4 and SWIFT walk once per group of targets as well).
///
/// It covers the queries from points inside its box with radii up to its reach: for those,
/// [`Octree::for_each_candidate_within_shared`] and [`Octree::for_each_symmetric_candidate_shared`]
/// test each collected leaf as a walk of their own would and make exactly that walk's calls,
/// in the same order, with the same separations, so the results are bit-identical; the walk
/// through the internal nodes is what the group shares. Any other query walks the tree. A set
/// belongs to the tree state it was collected from: collect again after a refit or after new
/// smoothing lengths.
#[derive(Debug, Clone, Default)]
pub struct SharedCandidates {
    /// The collected leaves (node indices), in walk (slot) order.
    leaves: Vec<u32>,
    /// The particles of those leaves.
    candidates: usize,
    /// The box of the group's query points.
    lower: DVec3,
    upper: DVec3,
    /// The largest radius covered (for gathers) or smoothing length (for symmetric queries).
    reach: f64,
    /// Which relation the leaves were collected for.
    mode: Option<NeighbourMode>,
}

impl SharedCandidates {
    /// An empty set, covering no query.
    pub fn new() -> Self {
        Self::default()
    }

    /// The collected leaves (each query of the group tests these).
    pub fn leaf_count(&self) -> usize {
        self.leaves.len()
    }

    /// The collected leaves' node indices, in walk order.
    pub fn leaves(&self) -> &[u32] {
        &self.leaves
    }

    /// True when a query of `mode` from `point` with `radius` is answered from the set.
    #[inline(always)]
    pub fn covers(&self, mode: NeighbourMode, point: DVec3, radius: f64) -> bool {
        self.mode == Some(mode)
            && radius <= self.reach
            && point.cmpge(self.lower).all()
            && point.cmple(self.upper).all()
    }
}

impl Octree {
    /// Collects the leaves whose boxes come within `reach` of the box `[lower, upper]`: every leaf
    /// a gather from a point in the box with a radius up to `reach` can reach. One walk for a
    /// group of queries instead of one per query.
    pub fn collect_shared_gather(
        &self,
        domain: &Domain,
        lower: DVec3,
        upper: DVec3,
        reach: f64,
        shared: &mut SharedCandidates,
    ) {
        self.collect_shared(domain, lower, upper, |_| reach, shared);
        shared.reach = reach;
        shared.mode = Some(NeighbourMode::Gather);
    }

    /// Collects the leaves every symmetric query from a point in `[lower, upper]` with a
    /// smoothing length up to `smoothing_length` can reach (a node within
    /// `max(smoothing_length, its largest h)` of the box). Needs
    /// [`Octree::set_smoothing_lengths`].
    pub fn collect_shared_symmetric(
        &self,
        domain: &Domain,
        lower: DVec3,
        upper: DVec3,
        smoothing_length: f64,
        shared: &mut SharedCandidates,
    ) {
        assert_eq!(
            self.smoothing_lengths.len(),
            self.len(),
            "set_smoothing_lengths must be called before symmetric queries"
        );
        let (reach, _) = self.symmetric_tests(smoothing_length);
        self.collect_shared(domain, lower, upper, reach, shared);
        shared.reach = smoothing_length;
        shared.mode = Some(NeighbourMode::Symmetric);
    }

    /// [`Octree::for_each_candidate_within`], answered from `shared` when it covers the query
    /// and by a walk of its own otherwise: the same calls in the same order either way.
    #[inline(always)]
    pub fn for_each_candidate_within_shared(
        &self,
        shared: &SharedCandidates,
        domain: &Domain,
        point: DVec3,
        radius: f64,
        f: impl FnMut(usize, DVec3, f64, bool),
    ) {
        if !shared.covers(NeighbourMode::Gather, point, radius) {
            return self.for_each_candidate_within(domain, point, radius, f);
        }
        let radius2 = radius * radius;
        self.scan_in(domain, &shared.leaves, point, |_| radius, |_, r2| r2 < radius2, f)
    }

    /// [`Octree::for_each_within`] answered by a scan of every particle of `shared`'s leaves,
    /// without testing the leaves' boxes: a branch-free pass writes each particle's slot to
    /// `slots` and keeps it there only if it lies within `radius`, then `f` is called for the
    /// kept ones. The same particles in the same (slot) order with the same separations as the
    /// walk, so the same calls; returns false, calling nothing, when `shared` does not cover
    /// the query.
    ///
    /// Why: on a clustered 10⁵-particle sphere (leaves of at most 16) a density gather's own
    /// walk tests about 160 nodes and 200 candidates to keep 74, and writing every candidate
    /// whole cost a third as much again; a group of 8–9 nearby particles shares one walk, and
    /// its leaves' 515 particles are scanned eight at a time with AVX-512 (one compressed store
    /// of slot numbers per eight; a scalar branch-free loop without it or in a periodic box).
    /// The density loop's benchmark took 0.73 of its time with the per-particle walks.
    #[inline(always)]
    pub fn for_each_within_shared_scan(
        &self,
        shared: &SharedCandidates,
        domain: &Domain,
        point: DVec3,
        radius: f64,
        slots: &mut Vec<u32>,
        f: impl FnMut(usize, DVec3, f64),
    ) -> bool {
        self.shared_scan::<false>(shared, domain, point, radius, slots, f)
    }

    /// The shared scans' common part: false when `shared` does not cover the query (of the
    /// mode `SYMMETRIC` says), else the scan with the separation of `domain`.
    #[inline(always)]
    fn shared_scan<const SYMMETRIC: bool>(
        &self,
        shared: &SharedCandidates,
        domain: &Domain,
        point: DVec3,
        radius: f64,
        slots: &mut Vec<u32>,
        f: impl FnMut(usize, DVec3, f64),
    ) -> bool {
        let mode = if SYMMETRIC { NeighbourMode::Symmetric } else { NeighbourMode::Gather };
        if !shared.covers(mode, point, radius) {
            return false;
        }
        let (leaves, candidates) = (&shared.leaves, shared.candidates);
        if domain.is_periodic() {
            self.scan_all::<SYMMETRIC>(
                leaves,
                candidates,
                point,
                radius,
                true,
                |a, b| domain.separation(a, b),
                slots,
                f,
            )
        } else {
            self.scan_all::<SYMMETRIC>(leaves, candidates, point, radius, false, |a, b| a - b, slots, f)
        }
        true
    }

    /// The slots of `leaves` within `radius2` (squared) of `point` (or, when `SYMMETRIC`, the
    /// partners of [`Octree::keep_run_scalar`]), written in slot order to the front of `slots`
    /// without a branch on the data; returns how many.
    #[inline(always)]
    fn keep_within_scalar<const SYMMETRIC: bool>(
        &self,
        leaves: &[u32],
        point: DVec3,
        radius2: f64,
        separation: impl Fn(DVec3, DVec3) -> DVec3,
        slots: &mut [u32],
    ) -> usize {
        let mut kept = 0;
        for &n in leaves {
            let node = &self.nodes[n as usize];
            let run = node.first as usize..(node.first + node.count) as usize;
            kept = self.keep_run_scalar::<SYMMETRIC>(run, point, radius2, &separation, slots, kept);
        }
        kept
    }

    /// [`Octree::keep_within_scalar`] in open space, eight slots per step
    /// ([`Octree::keep_run_avx512`]), over runs of consecutive leaves whose slots are contiguous.
    ///
    /// # Safety
    /// The CPU must have AVX-512F and POPCNT, and `slots` room for 16 entries past the count
    /// of the leaves' slots.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,popcnt")]
    unsafe fn keep_within_avx512<const SYMMETRIC: bool>(
        &self,
        leaves: &[u32],
        point: DVec3,
        radius2: f64,
        slots: &mut [u32],
    ) -> usize {
        let mut kept = 0usize;
        let mut k = 0;
        while k < leaves.len() {
            let node = &self.nodes[leaves[k] as usize];
            let start = node.first as usize;
            let mut end = start + node.count as usize;
            k += 1;
            while k < leaves.len() && self.nodes[leaves[k] as usize].first as usize == end {
                end += self.nodes[leaves[k] as usize].count as usize;
                k += 1;
            }
            kept = self.keep_run_avx512::<SYMMETRIC>(start..end, point, radius2, slots, kept);
        }
        kept
    }

    /// Appends to `slots[kept..]` the slots `s` of `run` with `r² < radius2` (gathers) or, when
    /// `SYMMETRIC`, with `0 < r² < max(radius2, h_s²)` (`h_s` from
    /// [`Octree::set_smoothing_lengths`]), `r` the separation from `point`, in slot order and
    /// without a branch on the data; returns the new count.
    #[inline(always)]
    fn keep_run_scalar<const SYMMETRIC: bool>(
        &self,
        run: std::ops::Range<usize>,
        point: DVec3,
        radius2: f64,
        separation: impl Fn(DVec3, DVec3) -> DVec3,
        slots: &mut [u32],
        mut kept: usize,
    ) -> usize {
        for s in run {
            let r2 = separation(point, self.positions[s]).length_squared();
            slots[kept] = s as u32;
            let keep = if SYMMETRIC {
                let h = self.smoothing_lengths[s];
                ((r2 < radius2) | (r2 < h * h)) & (r2 != 0.0)
            } else {
                r2 < radius2
            };
            kept += usize::from(keep);
        }
        kept
    }

    /// [`Octree::keep_run_scalar`] in open space, eight slots per step: the coordinates are
    /// read from the tree's columns and `r² = (dx² + dy²) + dz²` is formed with the scalar
    /// path's operations in its order (no fused multiply–add), so the same slots are kept; the
    /// kept slot numbers are compressed in a register and stored whole (compressing straight to
    /// memory is slow on AMD's cores).
    ///
    /// # Safety
    /// The CPU must have AVX-512F and POPCNT, and `slots` room for 16 entries past
    /// `kept + run.len()`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,popcnt")]
    #[inline]
    unsafe fn keep_run_avx512<const SYMMETRIC: bool>(
        &self,
        run: std::ops::Range<usize>,
        point: DVec3,
        radius2: f64,
        slots: &mut [u32],
        mut kept: usize,
    ) -> usize {
        use std::arch::x86_64::*;
        let [x, y, z] = &self.columns;
        let (px, py, pz) = (_mm512_set1_pd(point.x), _mm512_set1_pd(point.y), _mm512_set1_pd(point.z));
        let limit = _mm512_set1_pd(radius2);
        let lane = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 0, 0, 0, 0, 0, 0, 0, 0);
        let mut s = run.start;
        while s < run.end {
            let valid = (0xffu16 >> (8 - (run.end - s).min(8))) as u8;
            // Masked loads read only the run's slots.
            let dx = _mm512_sub_pd(px, _mm512_maskz_loadu_pd(valid, x.as_ptr().add(s)));
            let dy = _mm512_sub_pd(py, _mm512_maskz_loadu_pd(valid, y.as_ptr().add(s)));
            let dz = _mm512_sub_pd(pz, _mm512_maskz_loadu_pd(valid, z.as_ptr().add(s)));
            let r2 = _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(dx, dx), _mm512_mul_pd(dy, dy)), _mm512_mul_pd(dz, dz));
            let mut keep = _mm512_mask_cmp_pd_mask::<_CMP_LT_OQ>(valid, r2, limit);
            if SYMMETRIC {
                let h = _mm512_maskz_loadu_pd(valid, self.smoothing_lengths.as_ptr().add(s));
                keep |= _mm512_mask_cmp_pd_mask::<_CMP_LT_OQ>(valid, r2, _mm512_mul_pd(h, h));
                keep &= _mm512_cmp_pd_mask::<_CMP_NEQ_UQ>(r2, _mm512_setzero_pd());
            }
            let numbers = _mm512_add_epi32(_mm512_set1_epi32(s as i32), lane);
            // SAFETY (store): `kept` ≤ the slots scanned so far, so 16 entries fit.
            _mm512_storeu_si512(
                slots.as_mut_ptr().add(kept) as *mut __m512i,
                _mm512_maskz_compress_epi32(u16::from(keep), numbers),
            );
            kept += keep.count_ones() as usize;
            s += 8;
        }
        kept
    }

    /// The slots `t` of `run` (slot numbers, in order) that pair with a particle at `point`
    /// with smoothing length `smoothing_length`: `0 < |r_t − point| < max(h, h_t)` (minimum
    /// image), the pairs of [`Octree::for_each_symmetric`] without the particle itself or one
    /// coincident with it. Written to the front of `slots` (grown as needed) in slot order;
    /// returns how many. Eight slots per step with AVX-512 in open space, a branch-free scalar
    /// loop otherwise; the same slots either way. Needs [`Octree::set_smoothing_lengths`].
    #[inline(always)]
    pub fn keep_symmetric_in_run(
        &self,
        domain: &Domain,
        point: DVec3,
        smoothing_length: f64,
        run: std::ops::Range<usize>,
        slots: &mut Vec<u32>,
    ) -> usize {
        assert_eq!(
            self.smoothing_lengths.len(),
            self.len(),
            "set_smoothing_lengths must be called before symmetric queries"
        );
        assert!(run.end <= self.len());
        if slots.len() < run.len() + 16 {
            slots.resize(run.len() + 16, 0);
        }
        let radius2 = smoothing_length * smoothing_length;
        if domain.is_periodic() {
            return self.keep_run_scalar::<true>(run, point, radius2, |a, b| domain.separation(a, b), slots, 0);
        }
        #[cfg(target_arch = "x86_64")]
        if treesph_core::cpu::avx512() {
            // SAFETY: `avx512()` holds only when the CPU has AVX-512F and POPCNT; `slots` has
            // room for 16 past the run, which ends within the tree.
            return unsafe { self.keep_run_avx512::<true>(run, point, radius2, slots, 0) };
        }
        self.keep_run_scalar::<true>(run, point, radius2, |a, b| a - b, slots, 0)
    }

    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn scan_all<const SYMMETRIC: bool>(
        &self,
        leaves: &[u32],
        candidates: usize,
        point: DVec3,
        radius: f64,
        periodic: bool,
        separation: impl Fn(DVec3, DVec3) -> DVec3,
        slots: &mut Vec<u32>,
        mut f: impl FnMut(usize, DVec3, f64),
    ) {
        let radius2 = radius * radius;
        // Room for a whole vector register stored past the last kept slot.
        if slots.len() < candidates + 16 {
            slots.resize(candidates + 16, 0);
        }
        #[cfg(target_arch = "x86_64")]
        let kept = if periodic || !treesph_core::cpu::avx512() {
            self.keep_within_scalar::<SYMMETRIC>(leaves, point, radius2, &separation, slots)
        } else {
            // SAFETY: `avx512()` holds only when the CPU has AVX-512F and POPCNT, and `slots`
            // has room for `candidates + 16` entries.
            unsafe { self.keep_within_avx512::<SYMMETRIC>(leaves, point, radius2, slots) }
        };
        #[cfg(not(target_arch = "x86_64"))]
        let kept = self.keep_within_scalar::<SYMMETRIC>(leaves, point, radius2, &separation, slots);
        for &s in &slots[..kept] {
            let dx = separation(point, self.positions[s as usize]);
            f(self.order[s as usize] as usize, dx, dx.length_squared());
        }
    }

    /// [`Octree::for_each_symmetric`] without the particle itself and those coincident with it
    /// (`r = 0`), answered by a scan of every particle of `shared`'s leaves as
    /// [`Octree::for_each_within_shared_scan`] answers gathers: the walk's accepted pairs at
    /// `r > 0`, in its order, with its separations. Returns false, calling nothing, when
    /// `shared` (collected for symmetric queries) does not cover the query. Needs
    /// [`Octree::set_smoothing_lengths`].
    #[inline(always)]
    pub fn for_each_symmetric_shared_scan(
        &self,
        shared: &SharedCandidates,
        domain: &Domain,
        point: DVec3,
        smoothing_length: f64,
        slots: &mut Vec<u32>,
        f: impl FnMut(usize, DVec3, f64),
    ) -> bool {
        self.shared_scan::<true>(shared, domain, point, smoothing_length, slots, f)
    }

    /// [`Octree::for_each_symmetric_candidate`], answered from `shared` when it covers the
    /// query and by a walk of its own otherwise: the same calls in the same order either way.
    #[inline(always)]
    pub fn for_each_symmetric_candidate_shared(
        &self,
        shared: &SharedCandidates,
        domain: &Domain,
        point: DVec3,
        smoothing_length: f64,
        f: impl FnMut(usize, DVec3, f64, bool),
    ) {
        if !shared.covers(NeighbourMode::Symmetric, point, smoothing_length) {
            return self.for_each_symmetric_candidate(domain, point, smoothing_length, f);
        }
        let (reach, accept) = self.symmetric_tests(smoothing_length);
        self.scan_in(domain, &shared.leaves, point, reach, accept, f)
    }

    /// The walk of a shared query: a node is skipped when its box is at least `reach(n)` from
    /// the group's box. Per axis the minimum-image distance from a point in the group's box to
    /// the node's box is at least the distance between the boxes, so a node a single query
    /// would open is opened here too.
    fn collect_shared(
        &self,
        domain: &Domain,
        lower: DVec3,
        upper: DVec3,
        reach: impl Fn(usize) -> f64,
        shared: &mut SharedCandidates,
    ) {
        shared.leaves.clear();
        shared.candidates = 0;
        shared.lower = lower;
        shared.upper = upper;
        let centre = 0.5 * (lower + upper);
        let half = 0.5 * (upper - lower);
        let mut n = 0;
        let end = self.nodes.len();
        while n < end {
            let node = &self.nodes[n];
            let d = (domain.separation(centre, node.box_centre).abs() - node.box_half - half).max(DVec3::ZERO);
            let r = reach(n);
            if d.length_squared() >= r * r {
                n = node.next as usize;
                continue;
            }
            if node.leaf {
                if node.count > 0 {
                    shared.leaves.push(n as u32);
                    shared.candidates += node.count as usize;
                }
                n = node.next as usize;
            } else {
                n += 1;
            }
        }
    }

    /// The leaves of a walk's last level with the separation of `domain`: each leaf is tested
    /// and its particles passed to `f` as [`Octree::walk`] does.
    #[inline(always)]
    fn scan_in(
        &self,
        domain: &Domain,
        leaves: &[u32],
        point: DVec3,
        reach: impl Fn(usize) -> f64,
        accept: impl Fn(usize, f64) -> bool,
        f: impl FnMut(usize, DVec3, f64, bool),
    ) {
        if domain.is_periodic() {
            self.scan(leaves, point, |a, b| domain.separation(a, b), reach, accept, f)
        } else {
            self.scan(leaves, point, |a, b| a - b, reach, accept, f)
        }
    }

    #[inline(always)]
    fn scan(
        &self,
        leaves: &[u32],
        point: DVec3,
        separation: impl Fn(DVec3, DVec3) -> DVec3,
        reach: impl Fn(usize) -> f64,
        accept: impl Fn(usize, f64) -> bool,
        mut f: impl FnMut(usize, DVec3, f64, bool),
    ) {
        for &n in leaves {
            let node = &self.nodes[n as usize];
            let d = (separation(point, node.box_centre).abs() - node.box_half).max(DVec3::ZERO);
            let r = reach(n as usize);
            if d.length_squared() >= r * r {
                continue;
            }
            for s in node.first as usize..(node.first + node.count) as usize {
                let dx = separation(point, self.positions[s]);
                let r2 = dx.length_squared();
                f(self.order[s] as usize, dx, r2, accept(s, r2));
            }
        }
    }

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
        let (reach, accept) = self.symmetric_tests(smoothing_length);
        self.walk_in(domain, point, reach, accept, f)
    }

    /// The symmetric relation's tests for a query with `smoothing_length`: a node is reached
    /// within `max(h_i, its largest h_j)`, a particle in slot `s` accepted when
    /// `r² < max(h_i, h_s)²`.
    #[inline(always)]
    fn symmetric_tests(&self, smoothing_length: f64) -> (impl Fn(usize) -> f64 + '_, impl Fn(usize, f64) -> bool + '_) {
        let hi2 = smoothing_length * smoothing_length;
        let hmax = &self.max_smoothing_length;
        let hs = &self.smoothing_lengths;
        // `|` rather than `||`: both sides are cheap, and a short circuit would be a branch.
        (move |n: usize| smoothing_length.max(hmax[n]), move |s: usize, r2: f64| (r2 < hi2) | (r2 < hs[s] * hs[s]))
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

    /// Every call of a shared query, for comparing with the query's own walk.
    fn calls(query: impl FnOnce(&mut dyn FnMut(usize, DVec3, f64, bool))) -> Vec<(usize, [u64; 3], u64, bool)> {
        let mut calls = Vec::new();
        query(&mut |j, dx: DVec3, r2: f64, inside| {
            calls.push((j, dx.to_array().map(f64::to_bits), r2.to_bits(), inside))
        });
        calls
    }

    #[test]
    fn shared_queries_make_the_calls_of_their_own_walks() {
        // Clustered points in an open domain and in a box periodic along x and z, queries from
        // groups of 16 consecutive slots (as the SPH loops make them) and from points the set
        // does not cover (outside its box, or with a larger radius): the same calls, rejected
        // candidates included, bit for bit and in the same order, as each query's own walk.
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let positions: Vec<DVec3> = (0..3000)
            .map(|_| {
                let p = DVec3::new(rng.gen(), rng.gen(), rng.gen());
                // Half of them squeezed towards a corner: leaves of very different sizes.
                if rng.gen::<bool>() {
                    p * p * p
                } else {
                    p
                }
            })
            .collect();
        let radii: Vec<f64> = positions.iter().map(|p| 0.02 + 0.1 * p.length()).collect();
        for domain in [Domain::open(), Domain::periodic_box(DVec3::ZERO, DVec3::ONE, [true, false, true])] {
            let mut tree = Octree::build(&positions, None, TreeConfig { leaf_size: 8, multipoles: false }).unwrap();
            tree.set_smoothing_lengths(&radii);
            let slots: Vec<usize> = tree.order().iter().map(|&i| i as usize).collect();
            let mut shared = SharedCandidates::new();
            let mut collected = 0;
            for group in slots.chunks(16) {
                let lower = group.iter().fold(DVec3::INFINITY, |a, &i| a.min(positions[i]));
                let upper = group.iter().fold(DVec3::NEG_INFINITY, |a, &i| a.max(positions[i]));
                let reach = group.iter().map(|&i| radii[i]).fold(0.0, f64::max);
                for symmetric in [false, true] {
                    if symmetric {
                        tree.collect_shared_symmetric(&domain, lower, upper, reach, &mut shared);
                    } else {
                        tree.collect_shared_gather(&domain, lower, upper, reach, &mut shared);
                    }
                    // The group's own points, one beyond the box, and a radius beyond the reach.
                    let mut queries: Vec<(DVec3, f64)> = group.iter().map(|&i| (positions[i], radii[i])).collect();
                    queries.push((upper + 0.01, reach));
                    queries.push((positions[group[0]], 1.5 * reach));
                    for (k, &(point, radius)) in queries.iter().enumerate() {
                        let (own, from_shared) = if symmetric {
                            (
                                calls(|f| tree.for_each_symmetric_candidate(&domain, point, radius, f)),
                                calls(|f| tree.for_each_symmetric_candidate_shared(&shared, &domain, point, radius, f)),
                            )
                        } else {
                            (
                                calls(|f| tree.for_each_candidate_within(&domain, point, radius, f)),
                                calls(|f| tree.for_each_candidate_within_shared(&shared, &domain, point, radius, f)),
                            )
                        };
                        assert_eq!(own, from_shared, "query {k} of a group, symmetric {symmetric}");
                        let mode = if symmetric { NeighbourMode::Symmetric } else { NeighbourMode::Gather };
                        // The group's own queries are answered from the set (and find their
                        // own particle at least); the two others are not.
                        assert_eq!(shared.covers(mode, point, radius), k < group.len());
                        assert!(k >= group.len() || own.iter().any(|c| c.3 && c.2 == 0));
                        if k < group.len() {
                            collected += shared.leaf_count();
                        }
                    }
                }
            }
            assert!(collected > 0);
        }
    }

    #[test]
    fn the_scan_of_shared_leaves_makes_the_calls_of_the_walk_on_every_path() {
        // Clustered points, open and periodic along x and z; groups of 16 consecutive slots,
        // each point queried with its radius: the scan of the group's leaves calls back with the
        // walk's accepted neighbours, bit for bit and in order (gathers, and symmetric queries
        // without r = 0); the scalar and the AVX-512 slot
        // selections (where the CPU has it) keep the same slots; and after a refit to moved
        // positions and after removing particles the columns follow (the same checks pass).
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let mut positions: Vec<DVec3> = (0..2500)
            .map(|_| {
                let p = DVec3::new(rng.gen(), rng.gen(), rng.gen());
                if rng.gen::<bool>() {
                    p * p * p
                } else {
                    p
                }
            })
            .collect();
        let radii: Vec<f64> = positions.iter().map(|p| 0.03 + 0.1 * p.length()).collect();
        let accepted = |calls: Vec<(usize, [u64; 3], u64, bool)>| -> Vec<(usize, [u64; 3], u64)> {
            calls.into_iter().filter(|c| c.3).map(|c| (c.0, c.1, c.2)).collect()
        };
        for domain in [Domain::open(), Domain::periodic_box(DVec3::ZERO, DVec3::ONE, [true, false, true])] {
            let mut tree = Octree::build(&positions, None, TreeConfig { leaf_size: 8, multipoles: false }).unwrap();
            for stage in 0..3 {
                if stage == 1 {
                    // Moved a little: the refit keeps the slots and rewrites the coordinates.
                    for p in positions.iter_mut() {
                        *p = (*p + 0.003 * DVec3::new(rng.gen(), rng.gen(), rng.gen())).min(DVec3::splat(0.999));
                    }
                    assert!(tree.refit(&positions, None).unwrap());
                } else if stage == 2 {
                    // Every seventh particle removed.
                    let mut next = 0;
                    let new_index: Vec<u32> = (0..positions.len())
                        .map(|i| {
                            if i % 7 == 3 {
                                u32::MAX
                            } else {
                                next += 1;
                                next - 1
                            }
                        })
                        .collect();
                    tree.remove_particles(&new_index).unwrap();
                    positions = (0..positions.len()).filter(|i| i % 7 != 3).map(|i| positions[i]).collect();
                }
                let point_of: Vec<DVec3> = tree.order().iter().map(|&i| positions[i as usize]).collect();
                let radius_of: Vec<f64> = tree.order().iter().map(|&i| radii[i as usize]).collect();
                tree.set_smoothing_lengths(&radii[..positions.len()]);
                let (mut shared, mut slots) = (SharedCandidates::new(), Vec::new());
                let mut scanned = 0;
                for (points, group_radii) in point_of.chunks(16).zip(radius_of.chunks(16)) {
                    let lower = points.iter().fold(DVec3::INFINITY, |a, &p| a.min(p));
                    let upper = points.iter().fold(DVec3::NEG_INFINITY, |a, &p| a.max(p));
                    let reach = group_radii.iter().copied().fold(0.0, f64::max);
                    tree.collect_shared_gather(&domain, lower, upper, reach, &mut shared);
                    for (&point, &radius) in points.iter().zip(group_radii) {
                        let walk = accepted(calls(|f| tree.for_each_candidate_within(&domain, point, radius, f)));
                        let mut scan = Vec::new();
                        let covered = tree.for_each_within_shared_scan(
                            &shared,
                            &domain,
                            point,
                            radius,
                            &mut slots,
                            |j, dx, r2| scan.push((j, dx.to_array().map(f64::to_bits), r2.to_bits())),
                        );
                        assert!(covered);
                        assert_eq!(walk, scan, "stage {stage}");
                        assert!(!scan.is_empty(), "a point finds itself");
                        #[cfg(target_arch = "x86_64")]
                        if !domain.is_periodic() && std::arch::is_x86_feature_detected!("avx512f") {
                            let mut scalar = vec![0; shared.candidates + 16];
                            let mut vector = vec![0; shared.candidates + 16];
                            let n = tree.keep_within_scalar::<false>(
                                &shared.leaves,
                                point,
                                radius * radius,
                                |a, b| a - b,
                                &mut scalar,
                            );
                            // SAFETY: the CPU has AVX-512F (checked above); room for 16 past the candidates.
                            let m = unsafe {
                                tree.keep_within_avx512::<false>(&shared.leaves, point, radius * radius, &mut vector)
                            };
                            assert_eq!(scalar[..n], vector[..m], "stage {stage}");
                            scanned += 1;
                        }
                    }
                    // Symmetric queries: the walk's accepted pairs at r > 0.
                    tree.collect_shared_symmetric(&domain, lower, upper, reach, &mut shared);
                    for (&point, &h) in points.iter().zip(group_radii) {
                        let walk: Vec<_> = accepted(calls(|f| tree.for_each_symmetric_candidate(&domain, point, h, f)))
                            .into_iter()
                            .filter(|c| c.2 != 0)
                            .collect();
                        let mut scan = Vec::new();
                        let covered =
                            tree.for_each_symmetric_shared_scan(&shared, &domain, point, h, &mut slots, |j, dx, r2| {
                                scan.push((j, dx.to_array().map(f64::to_bits), r2.to_bits()))
                            });
                        assert!(covered);
                        assert_eq!(walk, scan, "symmetric, stage {stage}");
                    }
                    tree.collect_shared_gather(&domain, lower, upper, reach, &mut shared);
                    // A radius beyond the reach is not covered and calls nothing.
                    let mut called = false;
                    assert!(!tree.for_each_within_shared_scan(
                        &shared,
                        &domain,
                        points[0],
                        1.5 * reach,
                        &mut slots,
                        |_, _, _| called = true
                    ));
                    assert!(!called);
                }
                #[cfg(target_arch = "x86_64")]
                if !domain.is_periodic() && std::arch::is_x86_feature_detected!("avx512f") {
                    assert!(scanned > 1000);
                }
            }
        }
    }

    #[test]
    fn a_run_keeps_the_symmetric_partners_found_by_brute_force_on_every_path() {
        // Random runs of slots of a uniform set with a threefold spread of h, open and
        // periodic along x and z, with coincident particles: the kept slots are exactly those
        // with 0 < r < max(h, h_t) by brute force over the run, in slot order; the scalar and
        // AVX-512 selections agree (where the CPU has AVX-512).
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let mut positions: Vec<DVec3> = (0..2000).map(|_| DVec3::new(rng.gen(), rng.gen(), rng.gen())).collect();
        for k in 0..20 {
            positions[2 * k + 1] = positions[2 * k];
        }
        let radii: Vec<f64> = (0..positions.len()).map(|_| rng.gen_range(0.05..0.15)).collect();
        for domain in [Domain::open(), Domain::periodic_box(DVec3::ZERO, DVec3::ONE, [true, false, true])] {
            let mut tree = Octree::build(&positions, None, TreeConfig { leaf_size: 8, multipoles: false }).unwrap();
            tree.set_smoothing_lengths(&radii);
            let (slot_positions, slot_h) = (tree.slot_positions().to_vec(), tree.slot_smoothing_lengths().to_vec());
            let mut slots = Vec::new();
            let mut kept_total = 0;
            for _ in 0..400 {
                let s = rng.gen_range(0..tree.len());
                // Runs around the particle's own slot (where its partners are), some far off.
                let start = if rng.gen::<f64>() < 0.8 {
                    s.saturating_sub(rng.gen_range(0..100))
                } else {
                    rng.gen_range(0..tree.len())
                };
                let run = start..(start + rng.gen_range(0..200)).min(tree.len());
                let (point, h) = (slot_positions[s], slot_h[s]);
                let expected: Vec<u32> = run
                    .clone()
                    .filter(|&t| {
                        let r2 = domain.separation(point, slot_positions[t]).length_squared();
                        r2 > 0.0 && (r2 < h * h || r2 < slot_h[t] * slot_h[t])
                    })
                    .map(|t| t as u32)
                    .collect();
                let kept = tree.keep_symmetric_in_run(&domain, point, h, run.clone(), &mut slots);
                assert_eq!(slots[..kept], expected[..]);
                kept_total += kept;
                #[cfg(target_arch = "x86_64")]
                if !domain.is_periodic() && std::arch::is_x86_feature_detected!("avx512f") {
                    let mut scalar = vec![0; run.len() + 16];
                    let n = tree.keep_run_scalar::<true>(run.clone(), point, h * h, |a, b| a - b, &mut scalar, 0);
                    let mut vector = vec![0; run.len() + 16];
                    // SAFETY: the CPU has AVX-512F (checked above); room for 16 past the run.
                    let m = unsafe { tree.keep_run_avx512::<true>(run.clone(), point, h * h, &mut vector, 0) };
                    assert_eq!(scalar[..n], vector[..m]);
                }
            }
            assert!(kept_total > 1000);
        }
    }
}
