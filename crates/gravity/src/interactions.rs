//! Interaction lists and their vectorised evaluation.
//!
//! A group walk ([`crate::TreeGravity`]) collects, for a group of nearby targets, the source
//! particles they see one by one and the nodes they see as multipoles, in structure-of-arrays
//! lists. Each target then sums over both lists in tight loops without branches on the data.
//!
//! ## Vectorisation and determinism
//! The loops run in chunks of [`LANES`] entries with one accumulator per lane (the sums are not
//! reassociated by the compiler, so the lanes are spelled out), and the lanes are added in a
//! fixed order at the end. The same source is compiled three times: for AVX-512, for AVX2 and
//! for the x86-64 baseline (SSE2), and the widest instruction set the CPU has is chosen once at
//! start-up ([`SimdLevel::detected`]), so one binary runs on any x86-64 machine. Every path does
//! the same IEEE operations in the same order (no fused multiply-adds, whose rounding differs),
//! so all paths give bit-identical results, on any machine and thread count. The plain
//! sequential loop ([`SimdLevel::Reference`]) is the reference the tests compare with; it differs
//! from the others only in the order of the sums.
//!
//! `TREESPH_SIMD=reference|baseline|avx2|avx512` in the environment forces a path (for
//! benchmarks); a path the CPU lacks falls back to the widest it has.
//!
//! ## Mixed precision
//! [`evaluate_mixed`] sums the same interactions in f32 (sixteen lanes per AVX-512 register
//! against eight f64), as SWIFT computes its gravity interactions: the walk, the lists' f64
//! positions and the final sums stay in double precision, and each group's lists are rounded
//! once to f32 relative to the group's centre ([`MixedLists`]), in units of the root cube and
//! the total mass (powers of two, so the scaling is exact and f32's range holds every term of
//! a tree at most 21 levels deep). The lanes' partial sums are widened to f64 before they are
//! added. A target whose f32 sum is not finite is summed again in f64. Each f32 term carries
//! a few f32 round-offs (ε = 6×10⁻⁸), far below the tree's truncation error (≳ 10⁻⁴ at the
//! usual opening angles); the tests bound both.

use crate::softening::{adaptive_interaction, softened_interaction};
use glam::DVec3;
use std::sync::OnceLock;

/// Entries per chunk of the evaluation loops (eight f64 fill one AVX-512 register).
pub const LANES: usize = 8;

/// Entries per chunk of the mixed-precision loops (sixteen f32 fill one AVX-512 register).
pub const MIXED_LANES: usize = 16;

/// Point masses in structure-of-arrays form: positions and masses (the sources seen one by
/// one, and the monopole part of [`NodeList`]).
/// In f32 ([`MixedLists`]) the positions are relative to the group's centre and both are in
/// the mixed units.
#[derive(Debug, Default, Clone)]
pub struct ParticleList<T = f64> {
    pub(crate) x: Vec<T>,
    pub(crate) y: Vec<T>,
    pub(crate) z: Vec<T>,
    pub(crate) mass: Vec<T>,
}

impl ParticleList {
    /// Appends a point mass.
    #[inline]
    pub fn push(&mut self, position: DVec3, mass: f64) {
        self.x.push(position.x);
        self.y.push(position.y);
        self.z.push(position.z);
        self.mass.push(mass);
    }
}

impl ParticleList<f32> {
    /// `source` rounded to f32: positions relative to `origin` times `inverse_length`, masses
    /// times `inverse_mass`.
    fn set_scaled(&mut self, source: &ParticleList, origin: DVec3, inverse_length: f64, inverse_mass: f64) {
        let scaled = |v: &[f64], o: f64, into: &mut Vec<f32>| {
            into.clear();
            into.extend(v.iter().map(|&x| ((x - o) * inverse_length) as f32));
        };
        scaled(&source.x, origin.x, &mut self.x);
        scaled(&source.y, origin.y, &mut self.y);
        scaled(&source.z, origin.z, &mut self.z);
        self.mass.clear();
        self.mass.extend(source.mass.iter().map(|&m| (m * inverse_mass) as f32));
    }
}

impl<T> ParticleList<T> {
    /// Empties the list (keeping its capacity).
    pub fn clear(&mut self) {
        self.x.clear();
        self.y.clear();
        self.z.clear();
        self.mass.clear();
    }

    /// Number of entries.
    pub fn len(&self) -> usize {
        self.mass.len()
    }

    /// Whether the list is empty.
    pub fn is_empty(&self) -> bool {
        self.mass.is_empty()
    }
}

/// Nodes seen as multipoles: centres of mass with masses, and traceless quadrupoles (xx, yy,
/// zz, xy, xz, yz; ignored by monopole walks).
#[derive(Debug, Default, Clone)]
pub struct NodeList<T = f64> {
    pub(crate) monopoles: ParticleList<T>,
    pub(crate) quadrupole: [Vec<T>; 6],
}

impl<T> NodeList<T> {
    /// Empties the list (keeping its capacity).
    pub fn clear(&mut self) {
        self.monopoles.clear();
        self.quadrupole.iter_mut().for_each(Vec::clear);
    }

    /// Number of entries.
    pub fn len(&self) -> usize {
        self.monopoles.len()
    }

    /// Whether the list is empty.
    pub fn is_empty(&self) -> bool {
        self.monopoles.is_empty()
    }
}

impl NodeList {
    /// Appends a node: its centre of mass, mass and traceless quadrupole (xx, yy, zz, xy, xz, yz).
    #[inline(always)]
    pub fn push(&mut self, centre_of_mass: DVec3, mass: f64, quadrupole: &[f64; 6]) {
        self.monopoles.push(centre_of_mass, mass);
        for (list, &q) in self.quadrupole.iter_mut().zip(quadrupole) {
            list.push(q);
        }
    }
}

/// One group's lists in f32 for [`evaluate_mixed`]: positions relative to the group's centre,
/// in units of a length `L` and a mass `M` (powers of two), quadrupoles in `M L²`.
#[derive(Debug, Default, Clone)]
pub struct MixedLists {
    particles: ParticleList<f32>,
    nodes: NodeList<f32>,
    origin: DVec3,
    length_unit: f64,
    mass_unit: f64,
}

impl MixedLists {
    /// Rounds the f64 lists of a group to f32 about `origin` (the group's centre), in units of
    /// the smallest powers of two at least `length_scale` (the root cube's edge) and
    /// `mass_scale` (the total mass); a scale that is not positive and finite counts as 1.
    pub fn set(
        &mut self,
        particles: &ParticleList,
        nodes: &NodeList,
        origin: DVec3,
        length_scale: f64,
        mass_scale: f64,
    ) {
        let unit =
            |scale: f64| if scale > 0.0 && scale.is_finite() { 2f64.powi(scale.log2().ceil() as i32) } else { 1.0 };
        let (length_unit, mass_unit) = (unit(length_scale), unit(mass_scale));
        let (inverse_length, inverse_mass) = (1.0 / length_unit, 1.0 / mass_unit);
        self.particles.set_scaled(particles, origin, inverse_length, inverse_mass);
        self.nodes.monopoles.set_scaled(&nodes.monopoles, origin, inverse_length, inverse_mass);
        let inverse_quadrupole = inverse_mass * inverse_length * inverse_length;
        for (into, from) in self.nodes.quadrupole.iter_mut().zip(&nodes.quadrupole) {
            into.clear();
            into.extend(from.iter().map(|&q| (q * inverse_quadrupole) as f32));
        }
        self.origin = origin;
        self.length_unit = length_unit;
        self.mass_unit = mass_unit;
    }
}

/// Which compiled path evaluates the lists.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SimdLevel {
    /// Plain sequential loops: the reference.
    Reference,
    /// Lane-structured loops for the x86-64 baseline (SSE2; any other architecture).
    Baseline,
    /// The same loops compiled for AVX2.
    Avx2,
    /// The same loops compiled for AVX-512F.
    Avx512,
}

impl SimdLevel {
    /// The widest path this CPU supports, or the one `TREESPH_SIMD` names (if supported).
    pub fn detected() -> Self {
        static LEVEL: OnceLock<SimdLevel> = OnceLock::new();
        *LEVEL.get_or_init(|| {
            let widest = Self::available().last().copied().unwrap_or(SimdLevel::Baseline);
            match std::env::var("TREESPH_SIMD").ok().as_deref() {
                Some("reference") => SimdLevel::Reference,
                Some("baseline") => SimdLevel::Baseline,
                Some("avx2") if Self::available().contains(&SimdLevel::Avx2) => SimdLevel::Avx2,
                _ => widest,
            }
        })
    }

    /// Every path this CPU can run, narrowest first.
    pub fn available() -> Vec<Self> {
        #[allow(unused_mut)]
        let mut levels = vec![SimdLevel::Reference, SimdLevel::Baseline];
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                levels.push(SimdLevel::Avx2);
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                levels.push(SimdLevel::Avx512);
            }
        }
        levels
    }
}

/// One target's sums over both lists: acceleration and potential without the factor G.
///
/// `skip` is the index in `particles` of the target itself (excluded), `support` the spline
/// softening support `2.8 ε` (zero: Newtonian, and coincident sources are skipped, as the
/// pair force is undefined there). Nodes are never softened: a node is accepted only beyond the
/// softening support of every target of the group.
#[inline]
pub fn evaluate(
    level: SimdLevel,
    point: DVec3,
    skip: Option<usize>,
    support: f64,
    particles: &ParticleList,
    nodes: &NodeList,
    quadrupole: bool,
) -> (DVec3, f64) {
    let skip = skip.unwrap_or(usize::MAX);
    match level {
        SimdLevel::Reference => reference(point, skip, support, particles, nodes, quadrupole),
        SimdLevel::Baseline => double::lanes(point.to_array(), skip, support, particles, nodes, quadrupole),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `SimdLevel::Avx2` is only chosen (by `detected` or by a caller iterating
        // `available`) when the CPU reports AVX2.
        SimdLevel::Avx2 => unsafe { lanes_avx2(point, skip, support, particles, nodes, quadrupole) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above, for AVX-512F.
        SimdLevel::Avx512 => unsafe { lanes_avx512(point, skip, support, particles, nodes, quadrupole) },
        #[cfg(not(target_arch = "x86_64"))]
        _ => double::lanes(point.to_array(), skip, support, particles, nodes, quadrupole),
    }
}

/// [`evaluate`] in mixed precision on a group's [`MixedLists`]: the terms and the lanes' sums
/// in f32, the lanes added in f64 (module documentation). `Reference` runs the baseline path
/// (the f64 [`evaluate`] is the reference). A target whose f32 sum is not finite (a term beyond
/// f32's range) is summed again by `fallback`, the f64 lists' [`evaluate`].
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn evaluate_mixed(
    level: SimdLevel,
    point: DVec3,
    skip: Option<usize>,
    support: f64,
    lists: &MixedLists,
    quadrupole: bool,
    fallback: impl FnOnce() -> (DVec3, f64),
) -> (DVec3, f64) {
    let skip_index = skip.unwrap_or(usize::MAX);
    let inverse_length = 1.0 / lists.length_unit;
    let relative = ((point - lists.origin) * inverse_length).to_array().map(|x| x as f32);
    let inputs = (relative, skip_index, (support * inverse_length) as f32, &lists.particles, &lists.nodes, quadrupole);
    let (acc, pot) = match level {
        SimdLevel::Reference | SimdLevel::Baseline => mixed_lanes(inputs),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as in `evaluate`: chosen only when the CPU reports AVX2.
        SimdLevel::Avx2 => unsafe { mixed_lanes_avx2(inputs) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above, for AVX-512F.
        SimdLevel::Avx512 => unsafe { mixed_lanes_avx512(inputs) },
        #[cfg(not(target_arch = "x86_64"))]
        _ => mixed_lanes(inputs),
    };
    if !(acc.is_finite() && pot.is_finite()) {
        return fallback();
    }
    // Back to the caller's units: a ∝ M/L², φ ∝ M/L (powers of two: exact).
    let mass_per_length = lists.mass_unit * inverse_length;
    (acc * (mass_per_length * inverse_length), pot * mass_per_length)
}

/// [`evaluate`] with adaptive softening: source `k` of `particles` has its own spline support
/// `supports[k]` and the target `support`, and each pair is [`adaptive_interaction`] (the
/// mean of the two softened interactions). The same paths as [`evaluate`]: the sequential
/// reference, and lane-structured loops compiled for each instruction set, which agree with
/// each other to the bit and with the reference to round-off.
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn evaluate_adaptive(
    level: SimdLevel,
    point: DVec3,
    skip: Option<usize>,
    support: f64,
    particles: &ParticleList,
    supports: &[f64],
    nodes: &NodeList,
    quadrupole: bool,
) -> (DVec3, f64) {
    assert_eq!(supports.len(), particles.len(), "one support per source particle");
    let skip = skip.unwrap_or(usize::MAX);
    let (particle_acc, particle_pot) = match level {
        SimdLevel::Reference => adaptive_reference(point, skip, support, particles, supports),
        SimdLevel::Baseline => adaptive_lanes(point, skip, support, particles, supports),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as in `evaluate`: chosen only when the CPU reports AVX2.
        SimdLevel::Avx2 => unsafe { adaptive_lanes_avx2(point, skip, support, particles, supports) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above, for AVX-512F.
        SimdLevel::Avx512 => unsafe { adaptive_lanes_avx512(point, skip, support, particles, supports) },
        #[cfg(not(target_arch = "x86_64"))]
        _ => adaptive_lanes(point, skip, support, particles, supports),
    };
    // The nodes lie beyond every support (the walk's acceptance), so they are Newtonian.
    let (node_acc, node_pot) = evaluate(level, point, None, 0.0, &ParticleList::default(), nodes, quadrupole);
    (particle_acc + node_acc, particle_pot + node_pot)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn adaptive_lanes_avx2(p: DVec3, skip: usize, h: f64, s: &ParticleList, sup: &[f64]) -> (DVec3, f64) {
    adaptive_lanes(p, skip, h, s, sup)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn adaptive_lanes_avx512(p: DVec3, skip: usize, h: f64, s: &ParticleList, sup: &[f64]) -> (DVec3, f64) {
    adaptive_lanes(p, skip, h, s, sup)
}

/// The adaptive reference: each source in turn with [`adaptive_interaction`].
fn adaptive_reference(point: DVec3, skip: usize, support: f64, s: &ParticleList, supports: &[f64]) -> (DVec3, f64) {
    let mut acc = DVec3::ZERO;
    let mut pot = 0.0;
    for (k, &source_support) in supports.iter().enumerate() {
        let dx = point - DVec3::new(s.x[k], s.y[k], s.z[k]);
        let r2 = dx.length_squared();
        if k == skip || (r2 == 0.0 && support.min(source_support) == 0.0) {
            continue;
        }
        let (g, phi) = adaptive_interaction(s.mass[k], r2, support, source_support);
        acc -= g * dx;
        pot += phi;
    }
    (acc, pot)
}

/// Lane-structured adaptive sums: chunks of [`LANES`] sources; a chunk with no lane inside
/// either support is summed as Newtonian lanes, any other takes both softened branches per
/// lane and selects (the target's support `h`, the source's `s_j`), as [`particle_chunk`]
/// does for one support.
#[inline(always)]
fn adaptive_lanes(point: DVec3, skip: usize, h: f64, s: &ParticleList, supports: &[f64]) -> (DVec3, f64) {
    let mut acc = [[0.0f64; LANES]; 4];
    let len = s.len();
    let chunks = len.div_ceil(LANES);
    for c in 0..chunks {
        let base = c * LANES;
        let count = (len - base).min(LANES);
        // Missing tail lanes sit at the target with no mass and the target's support: the
        // softened branch gives them exactly zero.
        let fill = |v: &[f64], pad: f64| -> [f64; LANES] {
            let mut out = [pad; LANES];
            out[..count].copy_from_slice(&v[base..base + count]);
            out
        };
        let (x, y, z, m) = (fill(&s.x, point.x), fill(&s.y, point.y), fill(&s.z, point.z), fill(&s.mass, 0.0));
        let sj = fill(supports, h);
        let skip_lane = skip.wrapping_sub(base);
        let mut dx = [0.0; LANES];
        let mut dy = [0.0; LANES];
        let mut dz = [0.0; LANES];
        let mut r2 = [0.0; LANES];
        let mut margin = [0.0; LANES];
        for l in 0..LANES {
            dx[l] = point.x - x[l];
            dy[l] = point.y - y[l];
            dz[l] = point.z - z[l];
            r2[l] = dx[l] * dx[l] + dy[l] * dy[l] + dz[l] * dz[l];
            let reach = h.max(sj[l]);
            margin[l] = r2[l] - reach * reach;
        }
        let nearest = margin.iter().fold(f64::INFINITY, |a, &b| a.min(b));
        let closest = r2.iter().fold(f64::INFINITY, |a, &b| a.min(b));
        if skip_lane < LANES || nearest < 0.0 || closest == 0.0 {
            // Written as passes over lane arrays (each a plain loop the compiler vectorises):
            // through per-lane tuples it ran scalar.
            let mut r = [0.0; LANES];
            let mut inv_r = [0.0; LANES];
            let mut newton = [0.0; LANES];
            let mut newton_phi = [0.0; LANES];
            for l in 0..LANES {
                r[l] = r2[l].sqrt();
                inv_r[l] = 1.0 / r[l];
                newton[l] = m[l] * inv_r[l] * inv_r[l] * inv_r[l];
                newton_phi[l] = -m[l] * inv_r[l];
            }
            // Σ over the two supports (the target's, the source's) of the softened or the
            // Newtonian interaction, halved below: the mean of `adaptive_interaction`.
            let mut g = [0.0; LANES];
            let mut phi = [0.0; LANES];
            for side in [[h; LANES], sj] {
                for l in 0..LANES {
                    let support = side[l];
                    let inv_support = if support > 0.0 { 1.0 / support } else { 0.0 };
                    let (gs, ps) = double::softened_lane(m[l], r[l], inv_r[l], support, inv_support);
                    let inside = r2[l] < support * support;
                    g[l] += if inside { gs } else { newton[l] };
                    phi[l] += if inside { ps } else { newton_phi[l] };
                }
            }
            for l in 0..LANES {
                let excluded = l == skip_lane || (r2[l] == 0.0 && h.min(sj[l]) == 0.0);
                let g = if excluded { 0.0 } else { 0.5 * g[l] };
                let phi = if excluded { 0.0 } else { 0.5 * phi[l] };
                acc[0][l] -= g * dx[l];
                acc[1][l] -= g * dy[l];
                acc[2][l] -= g * dz[l];
                acc[3][l] += phi;
            }
        } else {
            double::newtonian_chunk(&dx, &dy, &dz, &r2, &m, &mut acc);
        }
    }
    let sum = |v: &[f64; LANES]| v.iter().fold(0.0, |t, &x| t + x);
    (DVec3::new(sum(&acc[0]), sum(&acc[1]), sum(&acc[2])), sum(&acc[3]))
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn lanes_avx2(p: DVec3, skip: usize, h: f64, s: &ParticleList, n: &NodeList, q: bool) -> (DVec3, f64) {
    double::lanes(p.to_array(), skip, h, s, n, q)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn lanes_avx512(p: DVec3, skip: usize, h: f64, s: &ParticleList, n: &NodeList, q: bool) -> (DVec3, f64) {
    double::lanes(p.to_array(), skip, h, s, n, q)
}

/// The mixed-precision lanes with the inputs in f32 and mixed units ([`MixedLists`]).
type MixedInputs<'a> = ([f32; 3], usize, f32, &'a ParticleList<f32>, &'a NodeList<f32>, bool);

#[inline(always)]
fn mixed_lanes((p, skip, h, s, n, q): MixedInputs<'_>) -> (DVec3, f64) {
    single::lanes(p, skip, h, s, n, q)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn mixed_lanes_avx2(inputs: MixedInputs<'_>) -> (DVec3, f64) {
    mixed_lanes(inputs)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn mixed_lanes_avx512(inputs: MixedInputs<'_>) -> (DVec3, f64) {
    mixed_lanes(inputs)
}

/// The reference: each entry in turn, with the scalar softened interaction.
fn reference(point: DVec3, skip: usize, support: f64, s: &ParticleList, n: &NodeList, quad: bool) -> (DVec3, f64) {
    let mut acc = DVec3::ZERO;
    let mut pot = 0.0;
    for k in 0..s.len() {
        let dx = point - DVec3::new(s.x[k], s.y[k], s.z[k]);
        let r2 = dx.length_squared();
        if k == skip || (r2 == 0.0 && support == 0.0) {
            continue;
        }
        let (g, phi) = softened_interaction(s.mass[k], r2, support);
        acc -= g * dx;
        pot += phi;
    }
    let mut node_acc = DVec3::ZERO;
    let mut node_pot = 0.0;
    for k in 0..n.len() {
        let c = &n.monopoles;
        let dx = point - DVec3::new(c.x[k], c.y[k], c.z[k]);
        let q = std::array::from_fn(|c| n.quadrupole[c][k]);
        let (ax, ay, az, phi) = double::multipole(dx.x, dx.y, dx.z, c.mass[k], &q, quad);
        node_acc += DVec3::new(ax, ay, az);
        node_pot += phi;
    }
    (acc + node_acc, pot + node_pot)
}

/// The lane loops, written once and instantiated for f64 ([`double`]) and f32 ([`single`]).
///
/// A macro rather than a generic over a float trait: with the arithmetic going through the
/// operator traits of a generic type the node loop did not vectorise (5–8× slower at f64).
macro_rules! lane_loops {
    ($(#[$doc:meta])* $module:ident, $real:ty, $lanes:expr) => {
        $(#[$doc])*
        mod $module {
            use super::{DVec3, NodeList, ParticleList};

            /// The lanes' floating-point type.
            type Real = $real;
            /// Entries per chunk.
            const L: usize = $lanes;

        /// Monopole plus (optionally) quadrupole field `(a_x, a_y, a_z, φ)` of one node at separation
        /// `dx` from its centre of mass, without G: `φ = −M/r − (xᵀQx)/(2r⁵)`,
        /// `a = −M x/r³ + Qx/r⁵ − (5/2)(xᵀQx) x/r⁷` (Springel, Yoshida & White 2001, eq. 3; the Taylor
        /// expansion of −GM/|x|).
        #[inline(always)]
        pub(super) fn multipole(dx: Real, dy: Real, dz: Real, mass: Real, q: &[Real; 6], quad: bool) -> (Real, Real, Real, Real) {
            let r2 = dx * dx + dy * dy + dz * dz;
            let inv_r = 1.0 / r2.sqrt();
            let inv_r2 = inv_r * inv_r;
            let inv_r3 = inv_r * inv_r2;
            let mut ax = -mass * inv_r3 * dx;
            let mut ay = -mass * inv_r3 * dy;
            let mut az = -mass * inv_r3 * dz;
            let mut phi = -mass * inv_r;
            if quad {
                let qx = q[0] * dx + q[3] * dy + q[4] * dz;
                let qy = q[3] * dx + q[1] * dy + q[5] * dz;
                let qz = q[4] * dx + q[5] * dy + q[2] * dz;
                let xqx = dx * qx + dy * qy + dz * qz;
                let inv_r5 = inv_r3 * inv_r2;
                // Left to right, so that no factor beyond r⁻⁵ is formed alone (f32's range).
                let radial = 2.5 * xqx * inv_r5 * inv_r2;
                ax += inv_r5 * qx - radial * dx;
                ay += inv_r5 * qy - radial * dy;
                az += inv_r5 * qz - radial * dz;
                phi -= 0.5 * xqx * inv_r5;
            }
            (ax, ay, az, phi)
        }

        /// The GADGET-2 spline-softened pair interaction without branches on the data (both branches
        /// computed and selected), for lanes that may lie inside the support: `(g, φ)` as
        /// [`super::softened_interaction`], from `r² < h²`, `r = √r²`, `1/r`.
        #[inline(always)]
        pub(super) fn softened_lane(m: Real, r: Real, inv_r: Real, h: Real, inv_h: Real) -> (Real, Real) {
            let inv_h3 = inv_h * inv_h * inv_h;
            let u = r * inv_h;
            let u2 = u * u;
            // 1/u = h/r and 1/u³ from the 1/r already computed (no further division).
            let inv_u = h * inv_r;
            let inv_u3 = inv_u * inv_u * inv_u;
            let g_inner = m * inv_h3 * (32.0 / 3.0 + u2 * (32.0 * u - 38.4));
            let phi_inner = m * inv_h * (-2.8 + u2 * (16.0 / 3.0 + u2 * (6.4 * u - 9.6)));
            let g_outer =
                m * inv_h3 * (64.0 / 3.0 - 48.0 * u + 38.4 * u2 - 32.0 / 3.0 * u2 * u - inv_u3 / 15.0);
            let phi_outer =
                m * inv_h * (-3.2 + inv_u / 15.0 + u2 * (32.0 / 3.0 + u * (-16.0 + u * (9.6 - 32.0 / 15.0 * u))));
            let inner = u < 0.5;
            (if inner { g_inner } else { g_outer }, if inner { phi_inner } else { phi_outer })
        }

        /// One source particle's contribution `(a_x, a_y, a_z, φ)` at separation `(dx, dy, dz)` in a
        /// chunk with a lane inside the softening support: the spline where `r² < h²`, Newtonian
        /// elsewhere, zero for excluded entries (the target itself, coincident without softening).
        #[inline(always)]
        #[allow(clippy::too_many_arguments)]
        fn softened_pair(dx: Real, dy: Real, dz: Real, m: Real, h: Real, inv_h: Real, excluded: bool) -> [Real; 4] {
            let r2 = dx * dx + dy * dy + dz * dz;
            let r = r2.sqrt();
            let inv_r = 1.0 / r;
            let (gs, phis) = softened_lane(m, r, inv_r, h, inv_h);
            let inside = r2 < h * h;
            let mut g = if inside { gs } else { m * inv_r * inv_r * inv_r };
            let mut phi = if inside { phis } else { -m * inv_r };
            let excluded = excluded || (r2 == 0.0 && h == 0.0);
            g = if excluded { 0.0 } else { g };
            phi = if excluded { 0.0 } else { phi };
            [-g * dx, -g * dy, -g * dz, phi]
        }

        /// Sums of one chunk of `L` source particles into the lane accumulators.
        #[inline(always)]
        #[allow(clippy::too_many_arguments)]
        fn particle_chunk(
            point: [Real; 3],
            x: &[Real; L],
            y: &[Real; L],
            z: &[Real; L],
            m: &[Real; L],
            h: Real,
            inv_h: Real,
            skip_lane: usize,
            acc: &mut [[Real; L]; 4],
        ) {
            let mut dx = [0.0; L];
            let mut dy = [0.0; L];
            let mut dz = [0.0; L];
            let mut r2 = [0.0; L];
            for l in 0..L {
                dx[l] = point[0] - x[l];
                dy[l] = point[1] - y[l];
                dz[l] = point[2] - z[l];
                r2[l] = dx[l] * dx[l] + dy[l] * dy[l] + dz[l] * dz[l];
            }
            // The nearest lane decides, found by halving (`a < b ? a : b`, the x86 `min`): it
            // stays in vector registers, where a running `or` of per-lane comparisons went
            // through scalar flags and a fold of `f64::min` (which must order NaNs) ran one
            // scalar `min` per lane. Which path a chunk takes changes no bits of lanes outside
            // the support (both compute them alike), only the time.
            let mut nearest = r2;
            let mut width = L / 2;
            while width > 0 {
                for l in 0..width {
                    nearest[l] = if nearest[l] < nearest[l + width] { nearest[l] } else { nearest[l + width] };
                }
                width /= 2;
            }
            let nearest = nearest[0];
            let near = skip_lane < L || nearest < h * h || nearest == 0.0;
            // The spline only where a lane is inside the support, is the target itself or coincides.
            if near {
                for l in 0..L {
                    let t = softened_pair(dx[l], dy[l], dz[l], m[l], h, inv_h, l == skip_lane);
                    for (a, v) in acc.iter_mut().zip(t) {
                        a[l] += v;
                    }
                }
            } else {
                newtonian_chunk(&dx, &dy, &dz, &r2, m, acc);
            }
        }

        /// Sums of a chunk of `L` sources none of which is softened, excluded or coincident.
        /// Written out per component: through `pair`'s per-lane array the compiler transposed
        /// lanes one by one and the loop ran half scalar (13 cycles per entry on Zen 3). The
        /// same operations in the same order as the softened path's Newtonian branch.
        #[inline(always)]
        pub(super) fn newtonian_chunk(
            dx: &[Real; L],
            dy: &[Real; L],
            dz: &[Real; L],
            r2: &[Real; L],
            m: &[Real; L],
            acc: &mut [[Real; L]; 4],
        ) {
            for l in 0..L {
                let inv_r = 1.0 / r2[l].sqrt();
                let g = m[l] * inv_r * inv_r * inv_r;
                acc[0][l] -= g * dx[l];
                acc[1][l] -= g * dy[l];
                acc[2][l] -= g * dz[l];
                acc[3][l] -= m[l] * inv_r;
            }
        }

        /// Sums of one chunk of `L` nodes into the lane accumulators.
        #[inline(always)]
        fn node_chunk(point: [Real; 3], n: &NodeList<Real>, base: usize, quad: bool, acc: &mut [[Real; L]; 4]) {
            let c = &n.monopoles;
            let x: &[Real; L] = c.x[base..base + L].try_into().unwrap();
            let y: &[Real; L] = c.y[base..base + L].try_into().unwrap();
            let z: &[Real; L] = c.z[base..base + L].try_into().unwrap();
            let m: &[Real; L] = c.mass[base..base + L].try_into().unwrap();
            let q: [&[Real; L]; 6] = std::array::from_fn(|c| n.quadrupole[c][base..base + L].try_into().unwrap());
            let mut dx = [0.0; L];
            let mut dy = [0.0; L];
            let mut dz = [0.0; L];
            for l in 0..L {
                dx[l] = point[0] - x[l];
                dy[l] = point[1] - y[l];
                dz[l] = point[2] - z[l];
            }
            for l in 0..L {
                let quadrupole = [q[0][l], q[1][l], q[2][l], q[3][l], q[4][l], q[5][l]];
                let (ax, ay, az, phi) = multipole(dx[l], dy[l], dz[l], m[l], &quadrupole, quad);
                acc[0][l] += ax;
                acc[1][l] += ay;
                acc[2][l] += az;
                acc[3][l] += phi;
            }
        }

        /// Lane-structured sums (module documentation) in chunks of `L` entries of type `Real`;
        /// compiled once per instruction set. The lanes' sums are widened to f64 and added in lane
        /// order.
        #[inline(always)]
        pub(super) fn lanes(
            point: [Real; 3],
            skip: usize,
            h: Real,
            s: &ParticleList<Real>,
            n: &NodeList<Real>,
            quad: bool,
        ) -> (DVec3, f64) {
            let inv_h = if h > 0.0 { 1.0 / h } else { 0.0 };
            let mut particle_acc = [[0.0; L]; 4];
            let len = s.len();
            let full = len - len % L;
            let mut base = 0;
            while base < full {
                let x: &[Real; L] = s.x[base..base + L].try_into().unwrap();
                let y: &[Real; L] = s.y[base..base + L].try_into().unwrap();
                let z: &[Real; L] = s.z[base..base + L].try_into().unwrap();
                let m: &[Real; L] = s.mass[base..base + L].try_into().unwrap();
                let skip_lane = skip.wrapping_sub(base);
                particle_chunk(point, x, y, z, m, h, inv_h, skip_lane, &mut particle_acc);
                base += L;
            }
            if full < len {
                // The tail as one chunk whose missing lanes sit at the target with no mass: r² = 0
                // sends the chunk through the spline path, which gives them exactly zero (or excludes
                // them as coincident without softening).
                let fill = |v: &[Real], pad: Real| -> [Real; L] {
                    let mut out = [pad; L];
                    out[..len - full].copy_from_slice(&v[full..len]);
                    out
                };
                let (x, y, z, m) = (fill(&s.x, point[0]), fill(&s.y, point[1]), fill(&s.z, point[2]), fill(&s.mass, 0.0));
                particle_chunk(point, &x, &y, &z, &m, h, inv_h, skip.wrapping_sub(full), &mut particle_acc);
            }
            let mut node_acc = [[0.0; L]; 4];
            let len = n.len();
            let full = len - len % L;
            let mut base = 0;
            while base < full {
                node_chunk(point, n, base, quad, &mut node_acc);
                base += L;
            }
            for (l, k) in (full..len).enumerate() {
                let quadrupole = std::array::from_fn(|c| n.quadrupole[c][k]);
                let c = &n.monopoles;
                let (ax, ay, az, phi) =
                    multipole(point[0] - c.x[k], point[1] - c.y[k], point[2] - c.z[k], c.mass[k], &quadrupole, quad);
                node_acc[0][l] += ax;
                node_acc[1][l] += ay;
                node_acc[2][l] += az;
                node_acc[3][l] += phi;
            }
            let sum = |v: &[Real; L]| v.iter().fold(0.0, |t, &x| t + x as f64);
            let particles = DVec3::new(sum(&particle_acc[0]), sum(&particle_acc[1]), sum(&particle_acc[2]));
            let nodes = DVec3::new(sum(&node_acc[0]), sum(&node_acc[1]), sum(&node_acc[2]));
            (particles + nodes, sum(&particle_acc[3]) + sum(&node_acc[3]))
        }
        }
    };
}

lane_loops!(
    /// The f64 lane loops: the default path, and the reference's pair and multipole terms.
    double,
    f64,
    super::LANES
);
lane_loops!(
    /// The f32 lane loops of the mixed-precision path ([`super::evaluate_mixed`]).
    single,
    f32,
    super::MIXED_LANES
);

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{rngs::StdRng, Rng, SeedableRng};

    fn lists(seed: u64, n_particles: usize, n_nodes: usize) -> (ParticleList, NodeList) {
        let mut rng = StdRng::seed_from_u64(seed);
        let mut particles = ParticleList::default();
        for _ in 0..n_particles {
            let x = DVec3::new(rng.gen_range(-0.05..0.05), rng.gen_range(-0.05..0.05), rng.gen_range(-0.05..0.05));
            particles.push(x, rng.gen_range(0.5..1.5));
        }
        let mut nodes = NodeList::default();
        for _ in 0..n_nodes {
            let x = DVec3::new(rng.gen_range(0.5..2.0), rng.gen_range(-2.0..2.0), rng.gen_range(-2.0..2.0));
            let q = [0.0; 6].map(|_: f64| rng.gen_range(-0.1..0.1));
            nodes.push(x, rng.gen_range(1.0..10.0), &q);
        }
        (particles, nodes)
    }

    /// The target: the first source (so that it skips itself), with the third source moved
    /// onto it (a coincident source that is not the target); a point off the sources for an
    /// empty list.
    fn target_with_a_coincident_source(particles: &mut ParticleList) -> DVec3 {
        let n = particles.len();
        let point =
            if n > 0 { DVec3::new(particles.x[0], particles.y[0], particles.z[0]) } else { DVec3::new(0.01, 0.0, 0.0) };
        if n > 2 {
            particles.x[2] = point.x;
            particles.y[2] = point.y;
            particles.z[2] = point.z;
        }
        point
    }

    /// Σ m / max(r, softening)² over the sources (`support(k)`: the larger support of pair k)
    /// and nodes: the scale the round-off bounds are relative to.
    fn magnitude(point: DVec3, particles: &ParticleList, support: impl Fn(usize) -> f64, nodes: &NodeList) -> f64 {
        let mut magnitude = 0.0;
        for k in 0..particles.len() {
            let r = (point - DVec3::new(particles.x[k], particles.y[k], particles.z[k])).length();
            if r > 0.0 {
                magnitude += particles.mass[k] / r.max(support(k) / 2.8).powi(2);
            }
        }
        for k in 0..nodes.len() {
            let c = &nodes.monopoles;
            magnitude += c.mass[k] / (point - DVec3::new(c.x[k], c.y[k], c.z[k])).length_squared();
        }
        magnitude.max(1e-300)
    }

    #[test]
    fn every_simd_path_agrees_with_the_reference_to_round_off_and_with_each_other_exactly() {
        // Lists of every length around the chunk size, with sources inside and outside the
        // softening support, the target itself among them and a coincident source. The
        // vectorised paths sum lane by lane, so they differ from the sequential reference by
        // the reassociation of at most ~100 terms of one sign pattern: a relative difference of
        // a few 1e-16 times the condition of the sum. 1e-13 of the sum of magnitudes bounds it
        // with margin and would catch any wrong term (each is ≳ 1e-3 of that sum here).
        let levels = SimdLevel::available();
        assert!(levels.contains(&SimdLevel::Baseline));
        for (seed, n_particles, n_nodes) in [(1, 0, 0), (2, 1, 3), (3, 7, 8), (4, 8, 9), (5, 17, 31), (6, 64, 100)] {
            let (mut particles, nodes) = lists(seed, n_particles, n_nodes);
            let point = target_with_a_coincident_source(&mut particles);
            for support in [0.0, 0.028, 0.2] {
                for quad in [false, true] {
                    let skip = (n_particles > 0).then_some(0);
                    let (a_ref, p_ref) = evaluate(SimdLevel::Reference, point, skip, support, &particles, &nodes, quad);
                    assert!(a_ref.is_finite() && p_ref.is_finite());
                    let scale = magnitude(point, &particles, |_| support, &nodes);
                    let mut first: Option<(DVec3, f64)> = None;
                    for &level in &levels[1..] {
                        let (a, p) = evaluate(level, point, skip, support, &particles, &nodes, quad);
                        let da = (a - a_ref).length() / scale;
                        assert!(da < 1e-13, "{level:?}, n = {n_particles}/{n_nodes}, support {support}: {da:e}");
                        assert!((p - p_ref).abs() <= 1e-13 * p_ref.abs().max(1e-300), "{level:?}: {p} vs {p_ref}");
                        match first {
                            None => first = Some((a, p)),
                            Some(f) => assert_eq!(f, (a, p), "{level:?} differs from the baseline path"),
                        }
                    }
                }
            }
        }
    }
    #[test]
    fn every_adaptive_simd_path_agrees_with_the_reference_to_round_off_and_with_each_other_exactly() {
        // As the fixed-softening test, with a support per source drawn from 0 (Newtonian) to
        // 0.2 (most of the list inside it) and targets of supports 0, 0.028 and 0.2; the bound
        // is the same 1e-13 of the sum of magnitudes.
        let levels = SimdLevel::available();
        for (seed, n_particles, n_nodes) in [(1, 0, 0), (2, 1, 3), (3, 7, 8), (4, 8, 9), (5, 17, 31), (6, 64, 100)] {
            let (mut particles, nodes) = lists(seed, n_particles, n_nodes);
            let mut rng = StdRng::seed_from_u64(seed + 100);
            let supports: Vec<f64> =
                (0..n_particles).map(|k| if k % 5 == 4 { 0.0 } else { rng.gen_range(0.005..0.2) }).collect();
            let point = target_with_a_coincident_source(&mut particles);
            for support in [0.0, 0.028, 0.2] {
                let skip = (n_particles > 0).then_some(0);
                let (a_ref, p_ref) =
                    evaluate_adaptive(SimdLevel::Reference, point, skip, support, &particles, &supports, &nodes, true);
                assert!(a_ref.is_finite() && p_ref.is_finite());
                let scale = magnitude(point, &particles, |k| support.max(supports[k]), &nodes);
                let mut first: Option<(DVec3, f64)> = None;
                for &level in &levels[1..] {
                    let (a, p) = evaluate_adaptive(level, point, skip, support, &particles, &supports, &nodes, true);
                    let da = (a - a_ref).length() / scale;
                    assert!(da < 1e-13, "{level:?}, n = {n_particles}/{n_nodes}, support {support}: {da:e}");
                    assert!((p - p_ref).abs() <= 1e-13 * p_ref.abs().max(1e-300), "{level:?}: {p} vs {p_ref}");
                    match first {
                        None => first = Some((a, p)),
                        Some(f) => assert_eq!(f, (a, p), "{level:?} differs from the baseline path"),
                    }
                }
            }
        }
    }
    #[test]
    fn every_mixed_precision_path_agrees_with_the_f64_reference_to_f32_round_off_and_with_each_other_exactly() {
        // The lists of the f64 test, rounded to f32 about an origin off the sources (a group's
        // centre is near, not on, its particles) and at a length scale 40× the sources' spread
        // (the root cube of a run). Each f32 term carries ~10 roundings of ε = 6e-8 and at
        // most ~50× more where the outer spline cancels (its terms sum to 1 from 48u at u ≈ 1),
        // and each lane adds at most ~10 terms: a few 1e-6 of the sum of magnitudes at worst.
        // 1e-5 bounds it and is still 10× below the tree's truncation error at θ = 0.5 (the
        // gravity tests' median 1e-3 and below); a wrong term, unit or origin is ≳ 1e-3.
        let levels = SimdLevel::available();
        let mut worst: f64 = 0.0;
        for (seed, n_particles, n_nodes) in [(1, 0, 0), (2, 1, 3), (3, 15, 16), (4, 16, 17), (5, 33, 31), (6, 160, 100)]
        {
            let (mut particles, nodes) = lists(seed, n_particles, n_nodes);
            let point = target_with_a_coincident_source(&mut particles);
            let mut mixed = MixedLists::default();
            mixed.set(&particles, &nodes, DVec3::new(0.013, -0.021, 0.007), 4.0, 0.3 * n_nodes as f64 + 1.0);
            for support in [0.0, 0.028, 0.2] {
                for quad in [false, true] {
                    let skip = (n_particles > 0).then_some(0);
                    let (a_ref, p_ref) = evaluate(SimdLevel::Reference, point, skip, support, &particles, &nodes, quad);
                    let scale = magnitude(point, &particles, |_| support, &nodes);
                    let potential_scale = (0..n_particles)
                        .map(|k| particles.mass[k] / (0.36 * support).max(1e-300))
                        .chain((0..n_nodes).map(|k| nodes.monopoles.mass[k]))
                        .sum::<f64>()
                        .max(1e-300);
                    let mut first: Option<(DVec3, f64)> = None;
                    for &level in &levels {
                        let fallback = || panic!("the f32 sums are finite here");
                        let (a, p) = evaluate_mixed(level, point, skip, support, &mixed, quad, fallback);
                        let da = (a - a_ref).length() / scale;
                        let dp = (p - p_ref).abs() / potential_scale;
                        worst = worst.max(da);
                        assert!(da < 1e-5, "{level:?}, n = {n_particles}/{n_nodes}, support {support}: {da:e}");
                        assert!(dp < 1e-5, "{level:?}, potential {p} against {p_ref}: {dp:e}");
                        match first {
                            None => first = Some((a, p)),
                            Some(f) => assert_eq!(f, (a, p), "{level:?} differs from the baseline path"),
                        }
                    }
                }
            }
        }
        // And f32 is really in use: f64 would agree to ~1e-15.
        assert!(worst > 1e-9, "the mixed sums agree with f64 to {worst:e}: are they f32?");
    }

    #[test]
    fn a_mixed_precision_sum_beyond_f32_range_falls_back_to_f64() {
        // Sources 1e-15 apart in units of the mixed length: 1/r³ overflows f32 (3.4e38).
        let mut particles = ParticleList::default();
        particles.push(DVec3::ZERO, 1.0);
        particles.push(DVec3::new(1e-15, 0.0, 0.0), 1.0);
        let nodes = NodeList::default();
        let mut mixed = MixedLists::default();
        mixed.set(&particles, &nodes, DVec3::ZERO, 1.0, 1.0);
        let exact = evaluate(SimdLevel::Reference, DVec3::ZERO, Some(0), 0.0, &particles, &nodes, true);
        for level in SimdLevel::available() {
            let mut fell_back = false;
            let got = evaluate_mixed(level, DVec3::ZERO, Some(0), 0.0, &mixed, true, || {
                fell_back = true;
                evaluate(level, DVec3::ZERO, Some(0), 0.0, &particles, &nodes, true)
            });
            assert!(fell_back, "{level:?}: an overflowing f32 sum was kept");
            assert!(got.0.is_finite() && (got.0 - exact.0).length() <= 1e-12 * exact.0.length(), "{level:?}");
        }
    }
}
