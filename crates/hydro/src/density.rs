//! The density loop: ρ_i and h_i solved together (Springel & Hernquist 2002; Price 2012 §2.4).
//!
//! For each particle we seek `h_i` with `F(h) = (4π/3) h³ ρ_i(h) − N_ngb m_i = 0`, where
//! `ρ_i(h) = Σ_j m_j W(r_ij, h)` (self-term included). `F` is non-decreasing in `h` (each
//! `h³ W(r, h) = C w(r/h)` grows with `h`), so a bracket `[lo, hi]` with `F(lo) < 0 < F(hi)`
//! always narrows: Newton–Raphson steps are taken while they stay inside the bracket and
//! bisection otherwise. Neighbours are gathered once into a per-thread cache within
//! `1.1 h` and re-gathered only if `h` outgrows it, so iterations cost no tree walk. The
//! first gather scans the leaves a group of nearby particles collected in one walk
//! ([`SolveScratch::shared`]); only a re-gather walks the tree on its own.

use glam::DVec3;
use treesph_core::{CoreError, Domain};
use treesph_kernels::Kernel;
use treesph_octree::{Octree, SharedCandidates};

/// Controls of the smoothing-length iteration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DensityParams {
    /// `N_ngb` in `(4π/3) h³ ρ = N_ngb m`.
    pub neighbours: f64,
    /// Converged when `|Δh| / h` falls below this.
    pub tolerance: f64,
    /// Iteration limit; past it the particle is reported as not converged.
    pub max_iterations: usize,
    /// Upper bound on `h` (∞ for none). A particle that cannot reach `N_ngb` within it (an
    /// isolated particle at a vacuum edge) takes `h = max_smoothing_length` and the density
    /// that gives, instead of failing.
    pub max_smoothing_length: f64,
}

impl Default for DensityParams {
    fn default() -> Self {
        Self { neighbours: 64.0, tolerance: 1e-6, max_iterations: 100, max_smoothing_length: f64::INFINITY }
    }
}

/// One neighbour in the cache: index, separation `r_i − r_j`, `|r_ij|²`, `|r_ij|`, mass.
#[derive(Debug, Clone, Copy)]
pub struct CachedNeighbour {
    /// Caller's index of the neighbour.
    pub index: u32,
    /// `r_i − r_j` (minimum image).
    pub separation: DVec3,
    /// `|r_ij|²`.
    pub distance2: f64,
    /// `|r_ij|` (taken once here, not in every iteration of the solve).
    pub distance: f64,
    /// `m_j`.
    pub mass: f64,
}

impl CachedNeighbour {
    /// The entry for neighbour `j` at separation `dx` with `|dx|² = r2`.
    #[inline(always)]
    fn new(j: usize, dx: DVec3, r2: f64, masses: &[f64]) -> Self {
        Self { index: j as u32, separation: dx, distance2: r2, distance: r2.sqrt(), mass: masses[j] }
    }
}

/// Result of the solve for one particle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DensitySolution {
    /// Smoothing length (support radius).
    pub smoothing_length: f64,
    /// Density.
    pub density: f64,
    /// `∂ρ/∂h` at fixed positions.
    pub density_derivative: f64,
    /// Neighbours inside `h` (self included).
    pub neighbour_count: u32,
    /// Tree walks spent: 1 for a gather the shared leaves did not cover, plus 1 for each time
    /// the cache had to grow.
    pub walks: u32,
    /// True when `h` was held at `max_smoothing_length` (then `h` does not follow `ρ`).
    pub capped: bool,
}

/// Interleaved partial sums of the density loop (four f64 fill one AVX2 register; the final
/// reduction in [`sums`] is written for four).
const LANES: usize = 4;
const _: () = assert!(LANES == 4);

/// The neighbour cache reaches `CACHE_MARGIN · h`: enough for the few per cent h changes per
/// step once the integrator predicts h, at a 33 % larger volume than h itself.
const CACHE_MARGIN: f64 = 1.1;

/// A solve's scratch: the neighbour cache, and the leaves a group of nearby particles shares
/// with the slot buffer their scan writes (see [`Octree::for_each_within_shared_scan`]).
#[derive(Debug, Default)]
pub struct SolveScratch {
    /// On return from [`solve`], every neighbour within the final `h` (and possibly a few
    /// beyond), for the caller's velocity-derivative sums.
    pub cache: Vec<CachedNeighbour>,
    /// The group's leaves; the gathers they cover scan them instead of walking the tree.
    pub shared: SharedCandidates,
    slots: Vec<u32>,
}

impl SolveScratch {
    /// Empty scratch, covering no query (every gather walks the tree).
    pub fn new() -> Self {
        Self { cache: Vec::with_capacity(256), ..Default::default() }
    }
}

/// The radius of a solve's first gather from the guess `initial_h`: what a group's shared
/// leaves must cover for the solve not to walk the tree.
pub fn first_gather_radius(params: &DensityParams, initial_h: f64) -> f64 {
    (CACHE_MARGIN * initial_h.min(params.max_smoothing_length)).min(params.max_smoothing_length)
}

/// Fills the cache with the neighbours within `radius`; returns whether the tree was walked
/// (false when the shared leaves covered the gather).
#[inline(always)]
fn gather(
    tree: &Octree,
    domain: &Domain,
    point: DVec3,
    radius: f64,
    masses: &[f64],
    scratch: &mut SolveScratch,
) -> bool {
    let SolveScratch { cache, shared, slots } = scratch;
    cache.clear();
    let covered = tree.for_each_within_shared_scan(shared, domain, point, radius, slots, |j, dx, r2| {
        cache.push(CachedNeighbour::new(j, dx, r2, masses))
    });
    if covered {
        return false;
    }
    // Branch-free compaction: every candidate is written, and the length then stays advanced
    // only for those inside the radius (the entries are `Copy`, so `truncate` drops nothing).
    tree.for_each_candidate_within(domain, point, radius, |j, dx, r2, inside| {
        cache.push(CachedNeighbour::new(j, dx, r2, masses));
        cache.truncate(cache.len() - usize::from(!inside));
    });
    true
}

/// `(ρ, ∂ρ/∂h, count)` over the cached neighbours at smoothing length `h`:
/// `ρ = C h^{−d} Σ m_j w(q_j)` and `∂ρ/∂h = −C h^{−(d+1)} Σ m_j [d w(q_j) + q_j w'(q_j)]`
/// (Springel & Hernquist 2002, eq. 8), with the kernel's constant factors taken out of the sum
/// so that the loop over neighbours has no division.
///
/// The sums run in [`LANES`] interleaved partial sums (neighbour `k` goes to lane `k mod
/// LANES`) added in a fixed order at the end, with the kernel's pieces chosen by value
/// ([`Kernel::shape_and_derivative_selected`]): no branch on the data (about a quarter of the
/// cached neighbours lie beyond `h`, and the kernel's piece changes at `q = ½`, in no
/// predictable pattern) and four independent chains of additions instead of one. The caller
/// compiles it for AVX2 where the CPU has it (`treesph_core::cpu::widest`); without fused
/// multiply–adds that gives the same bits as the baseline. Each term is the term of
/// [`sums_reference`], the plain sequential loop, so the two differ only by the order of the
/// additions (bounded by the test below). On the Evrard sphere to t = 1 (10⁴ particles, two
/// threads) this took the density loop from 2.74 s to 2.17 s.
#[inline(always)]
fn sums<K: Kernel>(kernel: &K, cache: &[CachedNeighbour], h: f64) -> (f64, f64, u32) {
    let h2 = h * h;
    let inv_h = 1.0 / h;
    let d = kernel.dimensions() as f64;
    let mut shape_sum = [0.0; LANES];
    let mut derivative_sum = [0.0; LANES];
    let mut count = [0u32; LANES];
    let mut add = |l: usize, nb: &CachedNeighbour| {
        let inside = nb.distance2 < h2;
        let q = nb.distance * inv_h;
        let (w, dw) = kernel.shape_and_derivative_selected(q);
        let (shape_term, derivative_term) = (nb.mass * w, nb.mass * (d * w + q * dw));
        shape_sum[l] += if inside { shape_term } else { 0.0 };
        derivative_sum[l] += if inside { derivative_term } else { 0.0 };
        count[l] += u32::from(inside);
    };
    let chunks = cache.chunks_exact(LANES);
    let rest = chunks.remainder();
    for chunk in chunks {
        for (l, nb) in chunk.iter().enumerate() {
            add(l, nb);
        }
    }
    for (l, nb) in rest.iter().enumerate() {
        add(l, nb);
    }
    let shape_sum = (shape_sum[0] + shape_sum[1]) + (shape_sum[2] + shape_sum[3]);
    let derivative_sum = (derivative_sum[0] + derivative_sum[1]) + (derivative_sum[2] + derivative_sum[3]);
    let scale = kernel.normalisation() * kernel.inverse_volume_scale(inv_h);
    (scale * shape_sum, -scale * inv_h * derivative_sum, count.iter().sum())
}

/// [`sums`] as one sequential loop with the kernel's branches: the reference the lane sums
/// are tested against, and the path `TREESPH_SIMD=reference` selects.
#[inline(always)]
fn sums_reference<K: Kernel>(kernel: &K, cache: &[CachedNeighbour], h: f64) -> (f64, f64, u32) {
    let h2 = h * h;
    let inv_h = 1.0 / h;
    let d = kernel.dimensions() as f64;
    let mut shape_sum = 0.0;
    let mut derivative_sum = 0.0;
    let mut count = 0;
    for nb in cache {
        if nb.distance2 < h2 {
            let q = nb.distance * inv_h;
            let w = kernel.shape(q);
            shape_sum += nb.mass * w;
            derivative_sum += nb.mass * (d * w + q * kernel.shape_derivative(q));
            count += 1;
        }
    }
    let scale = kernel.normalisation() * kernel.inverse_volume_scale(inv_h);
    (scale * shape_sum, -scale * inv_h * derivative_sum, count)
}

/// [`sums`], or [`sums_reference`] when the environment asks for the reference path.
#[inline(always)]
fn sums_on_path<K: Kernel>(kernel: &K, cache: &[CachedNeighbour], h: f64) -> (f64, f64, u32) {
    if treesph_core::cpu::reference() {
        sums_reference(kernel, cache, h)
    } else {
        sums(kernel, cache, h)
    }
}

/// Solves `h_i` and `ρ_i` for the particle at `point` with mass `mass`, starting from
/// `initial_h`. On return `scratch.cache` holds every neighbour within the final `h` (and
/// possibly a few beyond), for the caller's velocity-derivative sums. Gathers that
/// `scratch.shared` covers scan its leaves, the others walk the tree: the same neighbours in
/// the same order either way.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn solve<K: Kernel>(
    kernel: &K,
    params: &DensityParams,
    tree: &Octree,
    domain: &Domain,
    masses: &[f64],
    particle: usize,
    point: DVec3,
    initial_h: f64,
    scratch: &mut SolveScratch,
) -> Result<DensitySolution, CoreError> {
    let mass = masses[particle];
    let target = params.neighbours * mass;
    // N_ngb = V_d h^d ρ / m (V_3 = 4π/3; 2 and π in one and two dimensions).
    let dimensions = kernel.dimensions();
    let ball = treesph_kernels::unit_ball_volume(dimensions);
    let h_cap = params.max_smoothing_length;
    let support_limit = domain.largest_support();
    let mut h = initial_h.min(h_cap);
    let mut radius = CACHE_MARGIN * h;
    let mut walks = u32::from(gather(tree, domain, point, first_gather_radius(params, initial_h), masses, scratch));
    let (mut lo, mut hi) = (0.0f64, f64::INFINITY);
    for _ in 0..params.max_iterations {
        if h > radius {
            radius = CACHE_MARGIN * h;
            walks += u32::from(gather(tree, domain, point, radius.min(h_cap * (1.0 + 1e-12)), masses, scratch));
        }
        let (rho, drho, count) = sums_on_path(kernel, &scratch.cache, h);
        let volume = ball * h.powi(dimensions);
        let f = volume * rho - target;
        if f < 0.0 {
            lo = lo.max(h);
        } else {
            hi = hi.min(h);
        }
        if f < 0.0 && h >= h_cap {
            // Too few neighbours even at the cap: accept the cap (documented floor).
            return Ok(DensitySolution {
                smoothing_length: h,
                density: rho,
                density_derivative: drho,
                neighbour_count: count,
                walks,
                capped: true,
            });
        }
        let df = volume * (dimensions as f64 * rho / h + drho);
        let newton = h - f / df;
        // The bracket is closed: from a guess that is already the root to the last bit the
        // Newton step rounds to `h` itself, which equals the bracket end just set, and must be
        // taken (an open bracket sent such a guess to bisection at h/2, and the solve ended up
        // to the tolerance away from where it started, differently for different round-off).
        let mut next = if df > 0.0 && newton >= lo && newton <= hi && newton.is_finite() {
            newton
        } else if hi.is_finite() {
            0.5 * (lo + hi)
        } else {
            2.0 * h
        };
        next = next.min(h_cap);
        if (next - h).abs() <= params.tolerance * h {
            // Converged: the Newton step says the root lies within the tolerance of h, so h
            // is kept with the sums just taken at it (ρ, ∂ρ/∂h and Ω belong to the h returned,
            // which is all the equations of motion need; GADGET-4 and SWIFT also stop at the
            // h whose residual is within tolerance). Taking the step and summing once more
            // cost a third of the kernel passes of a solve for a change of h below 10⁻⁶ of it.
            if h >= support_limit {
                return Err(CoreError::InvalidInput(format!(
                    "particle {particle} needs a smoothing length {h:.4e} of at least half the periodic box \
                     ({support_limit:.4e}) for {} neighbours: widen the box or lower hydro.neighbours",
                    params.neighbours
                )));
            }
            return Ok(DensitySolution {
                smoothing_length: h,
                density: rho,
                density_derivative: drho,
                neighbour_count: count,
                walks,
                capped: false,
            });
        }
        h = next;
    }
    Err(CoreError::SmoothingLengthNotConverged { particle, smoothing_length: h, iterations: params.max_iterations })
}

#[cfg(test)]
mod tests {
    use super::*;
    use treesph_octree::TreeConfig;

    #[test]
    fn the_lane_sums_equal_the_sequential_reference_to_the_rounding_of_their_order() {
        // Caches of 0 to 120 neighbours (whole lanes and ragged ends) at distances spanning
        // every piece of each kernel, some beyond h, summed at several h. The terms are the same
        // bits in both paths, so they differ only by summation order: at most (n − 1) ε Σ|term|
        // (Higham 2002, eq. 4.4, for any order), and the counts agree exactly.
        use rand::{rngs::StdRng, Rng, SeedableRng};
        use treesph_kernels::{InDimensions, KernelKind};
        let mut rng = StdRng::seed_from_u64(17);
        let mut checked = 0;
        for kind in KernelKind::ALL {
            treesph_kernels::with_kernel!(kind, |k| {
                for n in (0..=120).step_by(7).chain([1, 2, 3, 4, 5]) {
                    let mut cache = Vec::with_capacity(n);
                    for j in 0..n {
                        let distance: f64 = rng.gen_range(0.0..1.3);
                        cache.push(CachedNeighbour {
                            index: j as u32,
                            separation: DVec3::new(distance, 0.0, 0.0),
                            distance2: distance * distance,
                            distance,
                            mass: rng.gen_range(0.5..1.5),
                        });
                    }
                    for h in [0.3, 0.77, 1.0, 1.25] {
                        for dimensions in [3, 2] {
                            let kd = InDimensions::new(k, dimensions);
                            let lanes = sums(&kd, &cache, h);
                            let reference = sums_reference(&kd, &cache, h);
                            assert_eq!(lanes.2, reference.2, "count, n = {n}, h = {h}");
                            let scale = kd.normalisation() * kd.inverse_volume_scale(1.0 / h);
                            let (mut shape_abs, mut derivative_abs) = (0.0, 0.0);
                            for nb in cache.iter().filter(|nb| nb.distance2 < h * h) {
                                let q = nb.distance / h;
                                shape_abs += (nb.mass * kd.shape(q)).abs();
                                derivative_abs +=
                                    (nb.mass * (dimensions as f64 * kd.shape(q) + q * kd.shape_derivative(q))).abs();
                            }
                            let bound = n.max(1) as f64 * f64::EPSILON * scale;
                            assert!((lanes.0 - reference.0).abs() <= bound * shape_abs, "ρ, n = {n}, h = {h}");
                            assert!(
                                (lanes.1 - reference.1).abs() <= bound * derivative_abs / h,
                                "∂ρ/∂h, n = {n}, h = {h}"
                            );
                            checked += 1;
                        }
                    }
                }
            });
        }
        assert!(checked > 300);
    }

    #[test]
    fn a_converged_smoothing_length_is_a_fixed_point_of_the_solve() {
        // GADGET's stretched Evrard lattice (grid 14, 1472 particles): solving again from a
        // solution must return it, to round-off (a few ulps), for every particle. Before the
        // bracket was closed, a guess at the root to the last bit went to bisection, and the
        // second solve moved h by up to the tolerance (2.8e-7 of h here), so the result of a
        // solve depended on the round-off of its guess.
        let grid = 14;
        let spacing = 2.0 / grid as f64;
        let mut positions = Vec::new();
        for i in 0..grid {
            for j in 0..grid {
                for k in 0..grid {
                    let x = DVec3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * spacing - DVec3::ONE;
                    if x.length() < 1.0 {
                        positions.push(x * x.length().sqrt());
                    }
                }
            }
        }
        let masses = vec![1.0 / positions.len() as f64; positions.len()];
        let tree = Octree::build(&positions, None, TreeConfig { leaf_size: 8, multipoles: false }).unwrap();
        let (kernel, params, domain) = (treesph_kernels::CubicSpline, DensityParams::default(), Domain::open());
        let mut cache = SolveScratch::new();
        let mut worst: f64 = 0.0;
        for (i, p) in positions.iter().enumerate() {
            let first = solve(&kernel, &params, &tree, &domain, &masses, i, *p, 0.3, &mut cache).unwrap();
            let again =
                solve(&kernel, &params, &tree, &domain, &masses, i, *p, first.smoothing_length, &mut cache).unwrap();
            worst = worst.max((again.smoothing_length - first.smoothing_length).abs() / first.smoothing_length);
        }
        assert!(worst < 1e-11, "a second solve moved h by {worst:e} of itself");
    }
}
