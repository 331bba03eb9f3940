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

/// One neighbour of the cache, as the scalar loops read it: index, separation `r_i − r_j`,
/// `|r_ij|²`, `|r_ij|`, mass.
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

/// Neighbours per [`NeighbourChunk`]: eight f64 fill one AVX-512 register.
pub const CHUNK: usize = 8;

/// Eight consecutive neighbours of the cache, each quantity in a column of its own, so that the
/// AVX-512 loops load a quantity of eight neighbours with one instruction (an array of
/// [`CachedNeighbour`] records puts them 56 bytes apart; the compiler did not vectorise the
/// lane loops over these columns by itself, so the vector loops are written out). Lanes past the cache's length are padding: `|r_ij|² = |r_ij| = ∞` (beyond every
/// `h`, so every sum selects zero for them), zero mass and separation, and index 0.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
pub struct NeighbourChunk {
    /// `x` components of `r_i − r_j`.
    pub dx: [f64; CHUNK],
    /// `y` components of `r_i − r_j`.
    pub dy: [f64; CHUNK],
    /// `z` components of `r_i − r_j`.
    pub dz: [f64; CHUNK],
    /// `|r_ij|²`.
    pub distance2: [f64; CHUNK],
    /// `|r_ij|`.
    pub distance: [f64; CHUNK],
    /// `m_j`.
    pub mass: [f64; CHUNK],
    /// Caller's indices of the neighbours.
    pub index: [u32; CHUNK],
}

impl NeighbourChunk {
    const PADDING: Self = Self {
        dx: [0.0; CHUNK],
        dy: [0.0; CHUNK],
        dz: [0.0; CHUNK],
        distance2: [f64::INFINITY; CHUNK],
        distance: [f64::INFINITY; CHUNK],
        mass: [0.0; CHUNK],
        index: [0; CHUNK],
    };
}

/// The neighbours a solve gathered, in gather order, in chunks of [`CHUNK`].
#[derive(Debug, Default)]
pub struct NeighbourCache {
    chunks: Vec<NeighbourChunk>,
    len: usize,
}

impl NeighbourCache {
    /// Number of neighbours (padding excluded).
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the cache holds no neighbour.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The chunks holding the neighbours; lanes past [`NeighbourCache::len`] are padding.
    pub fn chunks(&self) -> &[NeighbourChunk] {
        &self.chunks[..self.len.div_ceil(CHUNK)]
    }

    /// The neighbours one by one, for scalar loops.
    pub fn iter(&self) -> impl Iterator<Item = CachedNeighbour> + '_ {
        (0..self.len).map(|k| {
            let (c, l) = (&self.chunks[k / CHUNK], k % CHUNK);
            CachedNeighbour {
                index: c.index[l],
                separation: DVec3::new(c.dx[l], c.dy[l], c.dz[l]),
                distance2: c.distance2[l],
                distance: c.distance[l],
                mass: c.mass[l],
            }
        })
    }

    fn clear(&mut self) {
        self.len = 0;
    }

    /// Appends neighbour `j` at separation `dx` with `|dx|² = r2`; its distance is taken by
    /// [`NeighbourCache::finish`].
    #[inline(always)]
    fn push(&mut self, j: usize, dx: DVec3, r2: f64, mass: f64) {
        let (c, l) = (self.len / CHUNK, self.len % CHUNK);
        if c == self.chunks.len() {
            self.chunks.push(NeighbourChunk::PADDING);
        }
        let chunk = &mut self.chunks[c];
        chunk.dx[l] = dx.x;
        chunk.dy[l] = dx.y;
        chunk.dz[l] = dx.z;
        chunk.distance2[l] = r2;
        chunk.mass[l] = mass;
        chunk.index[l] = j as u32;
        self.len += 1;
    }

    /// Pads the last chunk and takes every distance, eight square roots per instruction (the
    /// square root is correctly rounded, so the same bits as one at a time).
    #[inline(always)]
    fn finish(&mut self) {
        let used = self.len.div_ceil(CHUNK);
        if let Some(last) = self.chunks[..used].last_mut() {
            for l in self.len - (used - 1) * CHUNK..CHUNK {
                last.dx[l] = 0.0;
                last.dy[l] = 0.0;
                last.dz[l] = 0.0;
                last.distance2[l] = f64::INFINITY;
                last.mass[l] = 0.0;
                last.index[l] = 0;
            }
        }
        for chunk in &mut self.chunks[..used] {
            for l in 0..CHUNK {
                chunk.distance[l] = chunk.distance2[l].sqrt();
            }
        }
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

/// Interleaved partial sums of the density loop (the final reduction in [`sums`] is written for
/// four; a [`NeighbourChunk`] adds two rounds of them).
const LANES: usize = 4;
const _: () = assert!(LANES == 4 && CHUNK == 2 * LANES);

/// The neighbour cache reaches `CACHE_MARGIN · h`: enough for the few per cent h changes per
/// step once the integrator predicts h, at a 33 % larger volume than h itself.
const CACHE_MARGIN: f64 = 1.1;

/// A solve's scratch: the neighbour cache, and the leaves a group of nearby particles shares
/// with the slot buffer their scan writes (see [`Octree::for_each_within_shared_scan`]).
#[derive(Debug, Default)]
pub struct SolveScratch {
    /// On return from [`solve`], every neighbour within the final `h` (and possibly a few
    /// beyond), for the caller's velocity-derivative sums.
    pub cache: NeighbourCache,
    /// The group's leaves; the gathers they cover scan them instead of walking the tree.
    pub shared: SharedCandidates,
    slots: Vec<u32>,
}

impl SolveScratch {
    /// Empty scratch, covering no query (every gather walks the tree).
    pub fn new() -> Self {
        Self { cache: NeighbourCache { chunks: Vec::with_capacity(32), len: 0 }, ..Default::default() }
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
        cache.push(j, dx, r2, masses[j])
    });
    if !covered {
        // Branch-free compaction: every candidate is written, and the length then stays
        // advanced only for those inside the radius.
        tree.for_each_candidate_within(domain, point, radius, |j, dx, r2, inside| {
            cache.push(j, dx, r2, masses[j]);
            cache.len -= usize::from(!inside);
        });
    }
    cache.finish();
    !covered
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
/// predictable pattern) and four independent chains of additions instead of one. Each term is
/// the term of [`sums_reference`], the plain sequential loop, so the two differ only by the
/// order of the additions (bounded by the test below). On the Evrard sphere to t = 1 (10⁴
/// particles, two threads) the four interleaved sums took the density loop from 2.74 s to
/// 2.17 s. [`sums_avx512`] forms the same terms eight at a time and adds them in this order.
#[inline(always)]
fn sums<K: Kernel>(kernel: &K, cache: &NeighbourCache, h: f64) -> (f64, f64, u32) {
    let h2 = h * h;
    let inv_h = 1.0 / h;
    let d = kernel.dimensions() as f64;
    let mut shape_sum = [0.0; LANES];
    let mut derivative_sum = [0.0; LANES];
    let mut count = [0u32; LANES];
    for chunk in cache.chunks() {
        for l in 0..CHUNK {
            let inside = chunk.distance2[l] < h2;
            let q = chunk.distance[l] * inv_h;
            let (w, dw) = kernel.shape_and_derivative_selected(q);
            let m = chunk.mass[l];
            let (shape_term, derivative_term) = (m * w, m * (d * w + q * dw));
            shape_sum[l % LANES] += if inside { shape_term } else { 0.0 };
            derivative_sum[l % LANES] += if inside { derivative_term } else { 0.0 };
            count[l % LANES] += u32::from(inside);
        }
    }
    let shape_sum = (shape_sum[0] + shape_sum[1]) + (shape_sum[2] + shape_sum[3]);
    let derivative_sum = (derivative_sum[0] + derivative_sum[1]) + (derivative_sum[2] + derivative_sum[3]);
    let scale = kernel.normalisation() * kernel.inverse_volume_scale(inv_h);
    (scale * shape_sum, -scale * inv_h * derivative_sum, count.iter().sum())
}

/// [`sums`] with AVX-512, bit for bit: a chunk's eight terms are formed in one register each
/// (the kernel's [`Kernel::shape_and_derivative_avx512`], the products in the scalar order,
/// those beyond `h` zeroed by a mask), and its first four then its last four are added to the
/// four partial sums held in one AVX2 register, which is the order of [`sums`].
///
/// # Safety
/// The CPU must have AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,popcnt")]
#[inline]
unsafe fn sums_avx512<K: Kernel>(kernel: &K, cache: &NeighbourCache, h: f64) -> (f64, f64, u32) {
    use std::arch::x86_64::*;
    let inv_h = 1.0 / h;
    let (h2, inv_hv) = (_mm512_set1_pd(h * h), _mm512_set1_pd(inv_h));
    let d = _mm512_set1_pd(kernel.dimensions() as f64);
    let (mut shape_sum, mut derivative_sum, mut count) = (_mm256_setzero_pd(), _mm256_setzero_pd(), 0u32);
    for chunk in cache.chunks() {
        let inside = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(_mm512_loadu_pd(chunk.distance2.as_ptr()), h2);
        let q = _mm512_mul_pd(_mm512_loadu_pd(chunk.distance.as_ptr()), inv_hv);
        let (w, dw) = kernel.shape_and_derivative_avx512(q);
        let m = _mm512_loadu_pd(chunk.mass.as_ptr());
        let shape_term = _mm512_maskz_mul_pd(inside, m, w);
        let derivative_term = _mm512_maskz_mul_pd(inside, m, _mm512_add_pd(_mm512_mul_pd(d, w), _mm512_mul_pd(q, dw)));
        shape_sum = _mm256_add_pd(shape_sum, _mm512_castpd512_pd256(shape_term));
        shape_sum = _mm256_add_pd(shape_sum, _mm512_extractf64x4_pd::<1>(shape_term));
        derivative_sum = _mm256_add_pd(derivative_sum, _mm512_castpd512_pd256(derivative_term));
        derivative_sum = _mm256_add_pd(derivative_sum, _mm512_extractf64x4_pd::<1>(derivative_term));
        count += inside.count_ones();
    }
    let (mut s, mut ds) = ([0.0; LANES], [0.0; LANES]);
    _mm256_storeu_pd(s.as_mut_ptr(), shape_sum);
    _mm256_storeu_pd(ds.as_mut_ptr(), derivative_sum);
    let shape_sum = (s[0] + s[1]) + (s[2] + s[3]);
    let derivative_sum = (ds[0] + ds[1]) + (ds[2] + ds[3]);
    let scale = kernel.normalisation() * kernel.inverse_volume_scale(inv_h);
    (scale * shape_sum, -scale * inv_h * derivative_sum, count)
}

/// [`sums`] as one sequential loop with the kernel's branches: the reference the lane sums
/// are tested against, and the path `TREESPH_SIMD=reference` selects.
#[inline(always)]
fn sums_reference<K: Kernel>(kernel: &K, cache: &NeighbourCache, h: f64) -> (f64, f64, u32) {
    let h2 = h * h;
    let inv_h = 1.0 / h;
    let d = kernel.dimensions() as f64;
    let mut shape_sum = 0.0;
    let mut derivative_sum = 0.0;
    let mut count = 0;
    for nb in cache.iter() {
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
fn sums_on_path<K: Kernel>(kernel: &K, cache: &NeighbourCache, h: f64) -> (f64, f64, u32) {
    if treesph_core::cpu::reference() {
        return sums_reference(kernel, cache, h);
    }
    #[cfg(target_arch = "x86_64")]
    if treesph_core::cpu::avx512() {
        // SAFETY: `avx512()` holds only when the CPU has AVX-512F.
        return unsafe { sums_avx512(kernel, cache, h) };
    }
    sums(kernel, cache, h)
}

/// The pairwise velocity derivatives of the particle with velocity `v_i` over the cached
/// neighbours inside `h`, before the `1/(Ω_i ρ_i)` factor (Price 2012 eqs. 79 and 101):
/// `(−Σ m_j v_ij·∇W_ij, Σ m_j v_ij×∇W_ij)`, summed in neighbour order. With AVX-512 the terms
/// of a chunk are formed eight at a time and then added in the same order, so every path
/// gives the same bits.
#[inline(always)]
pub fn velocity_derivatives<K: Kernel>(
    kernel: &K,
    cache: &NeighbourCache,
    h: f64,
    v_i: DVec3,
    velocities: &[DVec3],
) -> (f64, DVec3) {
    #[cfg(target_arch = "x86_64")]
    if treesph_core::cpu::avx512() && !treesph_core::cpu::reference() {
        // SAFETY: `avx512()` holds only when the CPU has AVX-512F.
        return unsafe { velocity_derivatives_avx512(kernel, cache, h, v_i, velocities) };
    }
    velocity_derivatives_scalar(kernel, cache, h, v_i, velocities)
}

/// [`velocity_derivatives`] one neighbour at a time.
#[inline(always)]
fn velocity_derivatives_scalar<K: Kernel>(
    kernel: &K,
    cache: &NeighbourCache,
    h: f64,
    v_i: DVec3,
    velocities: &[DVec3],
) -> (f64, DVec3) {
    let (mut div, mut curl) = (0.0, DVec3::ZERO);
    let h2 = h * h;
    let inv_h = 1.0 / h;
    for chunk in cache.chunks() {
        for l in 0..CHUNK {
            let r2 = chunk.distance2[l];
            if r2 < h2 && r2 > 0.0 {
                let r = chunk.distance[l];
                let separation = DVec3::new(chunk.dx[l], chunk.dy[l], chunk.dz[l]);
                let grad = kernel.gradient_factor_inv(r, 1.0 / r, inv_h) * separation;
                let v_ij = v_i - velocities[chunk.index[l] as usize];
                div -= chunk.mass[l] * v_ij.dot(grad);
                curl += chunk.mass[l] * v_ij.cross(grad);
            }
        }
    }
    (div, curl)
}

/// [`velocity_derivatives`] with a chunk's terms formed eight at a time
/// ([`velocity_terms_avx512`]) and added in neighbour order: the scalar loop's bits, since a
/// zero term (outside `0 < r < h`) changes no sum.
///
/// # Safety
/// The CPU must have AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,popcnt")]
#[inline]
unsafe fn velocity_derivatives_avx512<K: Kernel>(
    kernel: &K,
    cache: &NeighbourCache,
    h: f64,
    v_i: DVec3,
    velocities: &[DVec3],
) -> (f64, DVec3) {
    let (mut div, mut curl) = (0.0, DVec3::ZERO);
    let mut terms = [[0.0; CHUNK]; 4];
    for chunk in cache.chunks() {
        velocity_terms_avx512(kernel, chunk, h, v_i, velocities, &mut terms);
        let [dot, cx, cy, cz] = &terms;
        for l in 0..CHUNK {
            div -= dot[l];
            curl += DVec3::new(cx[l], cy[l], cz[l]);
        }
    }
    (div, curl)
}

/// A chunk's terms of [`velocity_derivatives`] (`m_j v_ij·∇W_ij` and the three components of
/// `m_j v_ij×∇W_ij`) with the scalar loop's operations in its order
/// ([`Kernel::gradient_factor_inv`], glam's dot and cross products), zero for the lanes outside
/// `0 < r < h`; the neighbours' velocities are gathered by index.
///
/// # Safety
/// The CPU must have AVX-512F. (An index of `chunk` beyond `velocities` panics.)
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,popcnt")]
#[inline]
unsafe fn velocity_terms_avx512<K: Kernel>(
    kernel: &K,
    chunk: &NeighbourChunk,
    h: f64,
    v_i: DVec3,
    velocities: &[DVec3],
    terms: &mut [[f64; CHUNK]; 4],
) {
    use std::arch::x86_64::*;
    let inv_h = 1.0 / h;
    // `gradient_factor_inv` is `(((C h^{-d}) h^{-1}) w'(q)) r^{-1}`, left to right.
    let factor = _mm512_set1_pd(kernel.normalisation() * kernel.inverse_volume_scale(inv_h) * inv_h);
    let r2 = _mm512_loadu_pd(chunk.distance2.as_ptr());
    let inside = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(r2, _mm512_set1_pd(h * h))
        & _mm512_cmp_pd_mask::<_CMP_GT_OQ>(r2, _mm512_setzero_pd());
    let r = _mm512_loadu_pd(chunk.distance.as_ptr());
    let inv_r = _mm512_div_pd(_mm512_set1_pd(1.0), r);
    let (_, dw) = kernel.shape_and_derivative_avx512(_mm512_mul_pd(r, _mm512_set1_pd(inv_h)));
    let g = _mm512_mul_pd(_mm512_mul_pd(factor, dw), inv_r);
    let gx = _mm512_mul_pd(g, _mm512_loadu_pd(chunk.dx.as_ptr()));
    let gy = _mm512_mul_pd(g, _mm512_loadu_pd(chunk.dy.as_ptr()));
    let gz = _mm512_mul_pd(g, _mm512_loadu_pd(chunk.dz.as_ptr()));
    // Velocities are stored x, y, z, 24 bytes apart: gather at 3·index (+1, +2) doubles.
    let index = _mm512_cvtepu32_epi64(_mm256_loadu_si256(chunk.index.as_ptr() as *const __m256i));
    let in_range = _mm512_cmplt_epu64_mask(index, _mm512_set1_epi64(velocities.len() as i64));
    assert!(in_range == 0xff, "a cached neighbour's index lies beyond the velocities");
    let offset = _mm512_add_epi64(index, _mm512_slli_epi64::<1>(index));
    let base = velocities.as_ptr() as *const f64;
    let vx = _mm512_sub_pd(_mm512_set1_pd(v_i.x), _mm512_i64gather_pd::<8>(offset, base));
    let vy = _mm512_sub_pd(_mm512_set1_pd(v_i.y), _mm512_i64gather_pd::<8>(offset, base.add(1)));
    let vz = _mm512_sub_pd(_mm512_set1_pd(v_i.z), _mm512_i64gather_pd::<8>(offset, base.add(2)));
    let m = _mm512_loadu_pd(chunk.mass.as_ptr());
    let dot = _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(vx, gx), _mm512_mul_pd(vy, gy)), _mm512_mul_pd(vz, gz));
    let cx = _mm512_sub_pd(_mm512_mul_pd(vy, gz), _mm512_mul_pd(gy, vz));
    let cy = _mm512_sub_pd(_mm512_mul_pd(vz, gx), _mm512_mul_pd(gz, vx));
    let cz = _mm512_sub_pd(_mm512_mul_pd(vx, gy), _mm512_mul_pd(gx, vy));
    for (term, value) in terms.iter_mut().zip([dot, cx, cy, cz]) {
        _mm512_storeu_pd(term.as_mut_ptr(), _mm512_maskz_mul_pd(inside, m, value));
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
                    let mut cache = NeighbourCache::default();
                    for j in 0..n {
                        let distance: f64 = rng.gen_range(0.0..1.3);
                        cache.push(j, DVec3::new(distance, 0.0, 0.0), distance * distance, rng.gen_range(0.5..1.5));
                    }
                    cache.finish();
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

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx512_sums_and_velocity_derivatives_are_the_scalar_ones_bit_for_bit() {
        // Random caches of 0 to 100 neighbours (ragged last chunks, one at r = 0 as the particle
        // itself is, some beyond h) for every kernel in three and two dimensions: the vector
        // paths must give the scalar paths' bits, or a run's results would depend on the CPU.
        // Skipped without AVX-512 (the vector paths then never run).
        if !std::arch::is_x86_feature_detected!("avx512f") {
            eprintln!("no AVX-512F: nothing to check");
            return;
        }
        use rand::{rngs::StdRng, Rng, SeedableRng};
        use treesph_kernels::{InDimensions, KernelKind};
        let mut rng = StdRng::seed_from_u64(29);
        let velocities: Vec<DVec3> = (0..200)
            .map(|_| DVec3::new(rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)))
            .collect();
        let mut checked = 0;
        for kind in KernelKind::ALL {
            treesph_kernels::with_kernel!(kind, |k| {
                for n in (0..=100).step_by(9).chain([1, 7, 8, 9, 16]) {
                    let mut cache = NeighbourCache::default();
                    for j in 0..n {
                        let dx = if j == 0 {
                            DVec3::ZERO
                        } else {
                            DVec3::new(rng.gen_range(-0.8..0.8), rng.gen_range(-0.8..0.8), rng.gen_range(-0.8..0.8))
                        };
                        cache.push(
                            rng.gen_range(0..velocities.len()),
                            dx,
                            dx.length_squared(),
                            rng.gen_range(0.5..1.5),
                        );
                    }
                    cache.finish();
                    for h in [0.3, 0.77, 1.0, 1.25] {
                        for dimensions in [3, 2] {
                            let kd = InDimensions::new(k, dimensions);
                            // SAFETY: the CPU has AVX-512F (checked above).
                            let (vector, vector_velocity) = unsafe {
                                (
                                    sums_avx512(&kd, &cache, h),
                                    velocity_derivatives_avx512(&kd, &cache, h, velocities[3], &velocities),
                                )
                            };
                            let scalar = sums(&kd, &cache, h);
                            let scalar_velocity =
                                velocity_derivatives_scalar(&kd, &cache, h, velocities[3], &velocities);
                            assert_eq!(vector.0.to_bits(), scalar.0.to_bits(), "ρ, n = {n}, h = {h}");
                            assert_eq!(vector.1.to_bits(), scalar.1.to_bits(), "∂ρ/∂h, n = {n}, h = {h}");
                            assert_eq!(vector.2, scalar.2, "count, n = {n}, h = {h}");
                            assert_eq!(vector_velocity.0.to_bits(), scalar_velocity.0.to_bits(), "∇·v, n = {n}");
                            for c in 0..3 {
                                assert_eq!(
                                    (vector_velocity.1[c] + 0.0).to_bits(),
                                    (scalar_velocity.1[c] + 0.0).to_bits(),
                                    "∇×v, n = {n}"
                                );
                            }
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
