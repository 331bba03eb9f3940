//! Local (Taylor) expansions of the far field about a group's centre: the cell–group half of a
//! fast multipole method.
//!
//! A group walk ([`crate::TreeGravity`]) lists the nodes its targets may use whole, and each
//! target then sums every node of the list. For a node far from the group compared with the
//! group's size, its field varies little across the group, and one Taylor expansion of its
//! potential about the group's centre `c` serves every target: with `δ = x − c`,
//!
//! `φ(c + δ) ≈ φ₀ + gᵢ δᵢ + ½ Hᵢⱼ δᵢ δⱼ + ⅙ Tᵢⱼₖ δᵢ δⱼ δₖ`, `a = −∇φ ≈ −(gᵢ + Hᵢⱼ δⱼ + ½ Tᵢⱼₖ δⱼ δₖ)`,
//!
//! the potential to third and the acceleration to second order in `δ` (the local expansion of
//! GADGET-4's and SWIFT's FMM, here without the downward pass: each group gathers its own far
//! nodes). The nodes' monopoles enter every order (`φ = −M/|x − s|`, its derivatives up to the
//! third at `c`); their quadrupoles enter `φ₀`, `g` and `H`.
//!
//! Error: the acceleration's second-order remainder is about `4 M b³/r⁵` for a group of
//! half-diagonal `b` at distance `r` (the next term of `1/(r − b)² = Σ (n + 1) bⁿ/r^(n+2)`), and
//! the quadrupole's omitted third derivative about `M l² b²/r⁶` for a node of cube side `l`.
//! That is larger than a node's own truncation error (its octupole, a small fraction of
//! `M l³/r⁵`) unless the group is small against the node: a node goes into the expansion only
//! when it passed the group's opening criterion and its side is at least
//! [`EXPANSION_SIDE_RATIO`] times the group's half-diagonal.
//!
//! The coefficients are summed over a group's far nodes once, eight nodes per step with one
//! accumulator per lane ([`LocalExpansion::add_nodes`], vectorised within
//! `treesph_core::cpu::widest`), and evaluated once per target ([`LocalExpansion::evaluate`]).

use crate::interactions::NodeList;
use glam::DVec3;

/// One group's local expansion: the centre and the Taylor coefficients of the potential
/// (without G), in the group walk's scratch.
#[derive(Debug, Clone, Default)]
pub struct LocalExpansion {
    centre: DVec3,
    /// φ₀.
    potential: f64,
    /// gᵢ = ∂ᵢφ(c).
    gradient: [f64; 3],
    /// Hᵢⱼ = ∂ᵢ∂ⱼφ(c): xx, yy, zz, xy, xz, yz.
    hessian: [f64; 6],
    /// Tᵢⱼₖ = ∂ᵢ∂ⱼ∂ₖφ(c): xxx, yyy, zzz, xxy, xxz, xyy, yyz, xzz, yzz, xyz.
    third: [f64; 10],
    /// Nodes added.
    count: usize,
}

impl LocalExpansion {
    /// An empty expansion about `centre`.
    pub fn new(centre: DVec3) -> Self {
        Self { centre, ..Self::default() }
    }

    /// Empties the expansion and moves it to `centre`.
    pub fn reset(&mut self, centre: DVec3) {
        *self = Self::new(centre);
    }

    /// The expansion's centre.
    pub fn centre(&self) -> DVec3 {
        self.centre
    }

    /// Nodes added since the last reset.
    pub fn len(&self) -> usize {
        self.count
    }

    /// Whether no node has been added.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Adds a node of mass `mass` at `centre_of_mass` with traceless quadrupole `quadrupole`
    /// (xx, yy, zz, xy, xz, yz; used when `with_quadrupole`): [`LocalExpansion::add_nodes`] on a
    /// list of one.
    pub fn add_node(&mut self, centre_of_mass: DVec3, mass: f64, quadrupole: &[f64; 6], with_quadrupole: bool) {
        let mut list = NodeList::default();
        list.push(centre_of_mass, mass, quadrupole);
        self.add_nodes(&list, with_quadrupole);
    }

    /// Adds every node of `nodes` (in list order), eight at a time with one accumulator per
    /// lane (the lanes then added in order, as the interaction lists' sums are); call it within
    /// `treesph_core::cpu::widest` for vector registers. The same IEEE operations in the same
    /// order on every instruction set, so the same bits.
    #[inline(always)]
    pub fn add_nodes(&mut self, nodes: &NodeList, with_quadrupole: bool) {
        const L: usize = 8;
        let c = &nodes.monopoles;
        let n = c.len();
        // One row of lane sums per coefficient, so that a coefficient's eight lanes are
        // contiguous.
        let mut sums = [[0.0f64; L]; TERMS];
        let centre = self.centre.to_array();
        /// Eight nodes' terms added to the lane sums: `x`, `y`, `z`, `m` their centres of mass
        /// and masses, `q` their quadrupoles (module documentation for the formulas).
        #[inline(always)]
        fn chunk(
            centre: [f64; 3],
            [x, y, z, m]: [[f64; L]; 4],
            q: [[f64; L]; 6],
            with_quadrupole: bool,
            sums: &mut [[f64; L]; TERMS],
        ) {
            // Each quantity for the eight lanes in its own short loop, so that every loop
            // vectorises (one loop over the whole per-node formula stayed scalar: 42 against
            // 15–25 ns per node).
            #[inline(always)]
            fn lanes(f: impl Fn(usize) -> f64) -> [f64; L] {
                std::array::from_fn(f)
            }
            #[inline(always)]
            fn add(row: &mut [f64; L], f: impl Fn(usize) -> f64) {
                for (l, sum) in row.iter_mut().enumerate() {
                    *sum += f(l);
                }
            }
            #[inline(always)]
            fn sub(row: &mut [f64; L], f: impl Fn(usize) -> f64) {
                for (l, sum) in row.iter_mut().enumerate() {
                    *sum -= f(l);
                }
            }
            let sx = lanes(|l| centre[0] - x[l]);
            let sy = lanes(|l| centre[1] - y[l]);
            let sz = lanes(|l| centre[2] - z[l]);
            let inv_r = lanes(|l| 1.0 / (sx[l] * sx[l] + sy[l] * sy[l] + sz[l] * sz[l]).sqrt());
            let inv_r2 = lanes(|l| inv_r[l] * inv_r[l]);
            let m3 = lanes(|l| m[l] * inv_r[l] * inv_r2[l]);
            let m5 = lanes(|l| m3[l] * inv_r2[l]);
            let m7 = lanes(|l| m5[l] * inv_r2[l]);
            let three = lanes(|l| 3.0 * m5[l]);
            let a = lanes(|l| 15.0 * m7[l]);
            add(&mut sums[0], |l| -m[l] * inv_r[l]);
            add(&mut sums[1], |l| m3[l] * sx[l]);
            add(&mut sums[2], |l| m3[l] * sy[l]);
            add(&mut sums[3], |l| m3[l] * sz[l]);
            add(&mut sums[4], |l| m3[l] - three[l] * sx[l] * sx[l]);
            add(&mut sums[5], |l| m3[l] - three[l] * sy[l] * sy[l]);
            add(&mut sums[6], |l| m3[l] - three[l] * sz[l] * sz[l]);
            add(&mut sums[7], |l| -three[l] * sx[l] * sy[l]);
            add(&mut sums[8], |l| -three[l] * sx[l] * sz[l]);
            add(&mut sums[9], |l| -three[l] * sy[l] * sz[l]);
            add(&mut sums[10], |l| a[l] * sx[l] * sx[l] * sx[l] - 3.0 * three[l] * sx[l]);
            add(&mut sums[11], |l| a[l] * sy[l] * sy[l] * sy[l] - 3.0 * three[l] * sy[l]);
            add(&mut sums[12], |l| a[l] * sz[l] * sz[l] * sz[l] - 3.0 * three[l] * sz[l]);
            add(&mut sums[13], |l| a[l] * sx[l] * sx[l] * sy[l] - three[l] * sy[l]);
            add(&mut sums[14], |l| a[l] * sx[l] * sx[l] * sz[l] - three[l] * sz[l]);
            add(&mut sums[15], |l| a[l] * sx[l] * sy[l] * sy[l] - three[l] * sx[l]);
            add(&mut sums[16], |l| a[l] * sy[l] * sy[l] * sz[l] - three[l] * sz[l]);
            add(&mut sums[17], |l| a[l] * sx[l] * sz[l] * sz[l] - three[l] * sx[l]);
            add(&mut sums[18], |l| a[l] * sy[l] * sz[l] * sz[l] - three[l] * sy[l]);
            add(&mut sums[19], |l| a[l] * sx[l] * sy[l] * sz[l]);
            if !with_quadrupole {
                return;
            }
            let qx = lanes(|l| q[0][l] * sx[l] + q[3][l] * sy[l] + q[4][l] * sz[l]);
            let qy = lanes(|l| q[3][l] * sx[l] + q[1][l] * sy[l] + q[5][l] * sz[l]);
            let qz = lanes(|l| q[4][l] * sx[l] + q[5][l] * sy[l] + q[2][l] * sz[l]);
            let s = lanes(|l| sx[l] * qx[l] + sy[l] * qy[l] + sz[l] * qz[l]);
            let inv_r5 = lanes(|l| inv_r2[l] * inv_r2[l] * inv_r[l]);
            let inv_r7 = lanes(|l| inv_r5[l] * inv_r2[l]);
            let radial = lanes(|l| 2.5 * s[l] * inv_r7[l]);
            let c105 = lanes(|l| 105.0 * s[l] * inv_r7[l] * inv_r2[l]);
            let c15 = lanes(|l| 15.0 * inv_r7[l]);
            let sixth = 1.0 / 6.0;
            // The quadrupole (Springel, Yoshida & White 2001 eq. 3 without the monopole):
            // φ_Q = −s/(2r⁵) and ∇φ_Q = −(q/r⁵ − (5/2) s X/r⁷), with s = XᵀQX and q = QX; and as
            // φ_Q = −⅙ Q_kl ∂_k∂_l(1/r), ∂ᵢ∂ⱼφ_Q = −⅙ Q_kl ∂ᵢ∂ⱼ∂_k∂_l(1/r), which for a
            // traceless Q is −⅙ [105 XᵢXⱼ s/r⁹ − 15 (δᵢⱼ s + 2 Xᵢ qⱼ + 2 Xⱼ qᵢ)/r⁷ + 6 Qᵢⱼ/r⁵].
            sub(&mut sums[0], |l| 0.5 * s[l] * inv_r5[l]);
            sub(&mut sums[1], |l| inv_r5[l] * qx[l] - radial[l] * sx[l]);
            sub(&mut sums[2], |l| inv_r5[l] * qy[l] - radial[l] * sy[l]);
            sub(&mut sums[3], |l| inv_r5[l] * qz[l] - radial[l] * sz[l]);
            sub(&mut sums[4], |l| {
                sixth * (c105[l] * sx[l] * sx[l] - c15[l] * (s[l] + 4.0 * sx[l] * qx[l]) + 6.0 * q[0][l] * inv_r5[l])
            });
            sub(&mut sums[5], |l| {
                sixth * (c105[l] * sy[l] * sy[l] - c15[l] * (s[l] + 4.0 * sy[l] * qy[l]) + 6.0 * q[1][l] * inv_r5[l])
            });
            sub(&mut sums[6], |l| {
                sixth * (c105[l] * sz[l] * sz[l] - c15[l] * (s[l] + 4.0 * sz[l] * qz[l]) + 6.0 * q[2][l] * inv_r5[l])
            });
            sub(&mut sums[7], |l| {
                sixth
                    * (c105[l] * sx[l] * sy[l] - c15[l] * (2.0 * sx[l] * qy[l] + 2.0 * sy[l] * qx[l])
                        + 6.0 * q[3][l] * inv_r5[l])
            });
            sub(&mut sums[8], |l| {
                sixth
                    * (c105[l] * sx[l] * sz[l] - c15[l] * (2.0 * sx[l] * qz[l] + 2.0 * sz[l] * qx[l])
                        + 6.0 * q[4][l] * inv_r5[l])
            });
            sub(&mut sums[9], |l| {
                sixth
                    * (c105[l] * sy[l] * sz[l] - c15[l] * (2.0 * sy[l] * qz[l] + 2.0 * sz[l] * qy[l])
                        + 6.0 * q[5][l] * inv_r5[l])
            });
        }
        let take = |k: usize| -> ([[f64; L]; 4], [[f64; L]; 6]) {
            // Past the list's end a lane holds a massless node one unit from the centre, which
            // adds exact zeros.
            let at = |v: &Vec<f64>, l: usize, pad: f64| v.get(k + l).copied().unwrap_or(pad);
            let monopole = [
                std::array::from_fn(|l| at(&c.x, l, centre[0] + 1.0)),
                std::array::from_fn(|l| at(&c.y, l, centre[1])),
                std::array::from_fn(|l| at(&c.z, l, centre[2])),
                std::array::from_fn(|l| at(&c.mass, l, 0.0)),
            ];
            (monopole, std::array::from_fn(|i| std::array::from_fn(|l| at(&nodes.quadrupole[i], l, 0.0))))
        };
        let full = n - n % L;
        for k in (0..full).step_by(L) {
            let whole = |v: &Vec<f64>| -> [f64; L] { v[k..k + L].try_into().expect("a whole chunk") };
            let monopole = [whole(&c.x), whole(&c.y), whole(&c.z), whole(&c.mass)];
            chunk(centre, monopole, std::array::from_fn(|i| whole(&nodes.quadrupole[i])), with_quadrupole, &mut sums);
        }
        if full < n {
            let (monopole, quadrupoles) = take(full);
            chunk(centre, monopole, quadrupoles, with_quadrupole, &mut sums);
        }
        // The lanes in order.
        (0..L).for_each(|lane| self.add_terms(&std::array::from_fn(|t| sums[t][lane])));
        self.count += n;
    }

    /// Adds one set of coefficients (φ₀, g, H, T in order).
    fn add_terms(&mut self, terms: &[f64; TERMS]) {
        self.potential += terms[0];
        let rest = self.gradient.iter_mut().chain(&mut self.hessian).chain(&mut self.third);
        for (sum, term) in rest.zip(&terms[1..]) {
            *sum += term;
        }
    }

    /// The expansion's acceleration and potential (without G) at `point`.
    #[inline]
    pub fn evaluate(&self, point: DVec3) -> (DVec3, f64) {
        if self.count == 0 {
            return (DVec3::ZERO, 0.0);
        }
        let [dx, dy, dz] = (point - self.centre).to_array();
        let h = &self.hessian;
        let t = &self.third;
        // ½ Tᵢⱼₖ δⱼ δₖ per component.
        let tx = 0.5
            * (t[0] * dx * dx
                + t[5] * dy * dy
                + t[7] * dz * dz
                + 2.0 * (t[3] * dx * dy + t[4] * dx * dz + t[9] * dy * dz));
        let ty = 0.5
            * (t[3] * dx * dx
                + t[1] * dy * dy
                + t[8] * dz * dz
                + 2.0 * (t[5] * dx * dy + t[9] * dx * dz + t[6] * dy * dz));
        let tz = 0.5
            * (t[4] * dx * dx
                + t[6] * dy * dy
                + t[2] * dz * dz
                + 2.0 * (t[9] * dx * dy + t[7] * dx * dz + t[8] * dy * dz));
        let hx = h[0] * dx + h[3] * dy + h[4] * dz;
        let hy = h[3] * dx + h[1] * dy + h[5] * dz;
        let hz = h[4] * dx + h[5] * dy + h[2] * dz;
        let g = self.gradient;
        let acceleration = -DVec3::new(g[0] + hx + tx, g[1] + hy + ty, g[2] + hz + tz);
        // φ₀ + g·δ + ½ δ·Hδ + ⅙ T[δδδ] (the last as ⅓ δ·(½ T[δδ])).
        let potential = self.potential
            + (g[0] * dx + g[1] * dy + g[2] * dz)
            + 0.5 * (hx * dx + hy * dy + hz * dz)
            + (tx * dx + ty * dy + tz * dz) / 3.0;
        (acceleration, potential)
    }
}

/// Coefficients per node: φ₀, g (3), H (6), T (10).
const TERMS: usize = 20;

/// A node enters a group's local expansion when its cube side is at least this many times the
/// half-diagonal of the group's box (module documentation). Measured on a Plummer sphere of
/// 10⁶ particles (geometric θ = 0.5, quadrupoles, groups of 96) against direct summation at 2,000
/// particles: p99 force error 5.835×10⁻⁴ without expansions, 5.902×10⁻⁴ with 4 (57 % of the node
/// interactions expanded), 6.357×10⁻⁴ with 1/0.35, 1.672×10⁻³ with 2 and more with 1.
pub const EXPANSION_SIDE_RATIO: f64 = 4.0;

#[cfg(test)]
mod tests {
    use super::*;

    /// The exact monopole-plus-quadrupole field of one node at `point`.
    fn exact(point: DVec3, com: DVec3, mass: f64, q: &[f64; 6]) -> (DVec3, f64) {
        let d = point - com;
        let r2 = d.length_squared();
        let inv_r = 1.0 / r2.sqrt();
        let inv_r3 = inv_r / r2;
        let inv_r5 = inv_r3 / r2;
        let qd = DVec3::new(
            q[0] * d.x + q[3] * d.y + q[4] * d.z,
            q[3] * d.x + q[1] * d.y + q[5] * d.z,
            q[4] * d.x + q[5] * d.y + q[2] * d.z,
        );
        let dqd = d.dot(qd);
        let acc = -mass * inv_r3 * d + inv_r5 * qd - 2.5 * dqd * inv_r5 / r2 * d;
        (acc, -mass * inv_r - 0.5 * dqd * inv_r5)
    }

    #[test]
    fn the_expansion_of_a_point_mass_converges_at_third_order_in_the_offset() {
        // A point mass at distance 1 from the centre, targets at |δ| = ε in 26 directions: the
        // acceleration's error must scale as ε³ (the first omitted order), so halving ε cuts it
        // by 8 (asserted between 6 and 10: 8.3 measured), and at ε = 0.1 it must stay below
        // 4 M ε³/r² (the next term of 1/(r − ε)² = Σ (n + 1) εⁿ/r², along the axis) with a margin
        // of 2 for the higher orders (3.4 ε³ measured).
        let com = DVec3::new(0.3, -0.8, 0.52);
        let com = com / com.length();
        let mut local = LocalExpansion::new(DVec3::ZERO);
        local.add_node(com, 2.0, &[0.0; 6], true);
        let worst = |eps: f64| {
            let mut worst: f64 = 0.0;
            for ix in -1..=1 {
                for iy in -1..=1 {
                    for iz in -1..=1 {
                        let dir = DVec3::new(ix as f64, iy as f64, iz as f64);
                        if dir == DVec3::ZERO {
                            continue;
                        }
                        let p = eps * dir / dir.length();
                        let (a, _) = local.evaluate(p);
                        let (e, _) = exact(p, com, 2.0, &[0.0; 6]);
                        worst = worst.max((a - e).length() / e.length());
                    }
                }
            }
            worst
        };
        let (coarse, fine) = (worst(0.1), worst(0.05));
        assert!(coarse < 2.0 * 4.0 * 0.1f64.powi(3) && coarse > 0.1 * 0.1f64.powi(3), "error {coarse:e} at ε = 0.1");
        let ratio = coarse / fine;
        assert!((6.0..10.0).contains(&ratio), "error ratio {ratio} on halving ε (third order: 8)");
    }

    #[test]
    fn a_quadrupole_node_at_the_centre_offset_is_exact_to_the_stated_orders() {
        // At the expansion's centre the potential and field are the node's exact ones (the
        // quadrupole included), to round-off; away from it the error is bounded by the
        // monopole's remainder, 4 M ε³/r² (with a margin of 2), plus the quadrupole's omitted
        // third order, about 3 |Q| ε²/r⁶ for |Q| ≈ 0.03 here: asserted below 8 ε³ + 0.1 ε²
        // relative (ε = 0.05), 1.25e-3.
        let com = DVec3::new(-0.6, 0.64, 0.48);
        let com = com / com.length();
        let q = [0.02, -0.015, -0.005, 0.01, -0.004, 0.006];
        let mut local = LocalExpansion::new(DVec3::ZERO);
        local.add_node(com, 1.0, &q, true);
        let (a0, p0) = local.evaluate(DVec3::ZERO);
        let mut worst: f64 = 0.0;
        let (e0, f0) = exact(DVec3::ZERO, com, 1.0, &q);
        assert!((a0 - e0).length() <= 1e-14 * e0.length(), "{a0} against {e0}");
        assert!((p0 - f0).abs() <= 1e-14 * f0.abs(), "{p0} against {f0}");
        let eps = 0.05;
        let bound = 8.0 * eps * eps * eps + 0.1 * eps * eps;
        for p in [DVec3::X, DVec3::Y, DVec3::Z, DVec3::ONE.normalize(), DVec3::new(1.0, -1.0, 0.5).normalize()] {
            let (a, phi) = local.evaluate(eps * p);
            let (e, f) = exact(eps * p, com, 1.0, &q);
            worst = worst.max((a - e).length() / e.length());
            assert!((a - e).length() < bound * e.length(), "{a} against {e}");
            assert!((phi - f).abs() < bound * f.abs(), "{phi} against {f}");
        }
        // 3.9e-4 measured; without the quadrupole's second derivatives in H the error is
        // about 5 |Q| ε/r⁴ ≈ 7e-3, which the bound catches.
        assert!(worst > 0.0);
    }

    #[test]
    fn nodes_summed_in_chunks_give_the_expansion_of_each_node_added_alone() {
        // 21 nodes (two whole chunks of eight and a padded one) against the same nodes added
        // one by one (each a padded chunk of one): the same expansion to round-off, so the
        // whole-chunk and padded paths compute the same terms.
        let mut list = NodeList::default();
        let mut one_by_one = LocalExpansion::new(DVec3::new(0.02, -0.01, 0.03));
        for k in 0..21 {
            let t = k as f64;
            let com = DVec3::new(2.0 + (0.7 * t).sin(), -1.5 + (1.3 * t).cos(), 1.0 + 0.1 * t);
            let q = [0.01 * (t - 10.0), -0.02, 0.02 - 0.01 * (t - 10.0), 0.003 * t, -0.001, 0.002];
            list.push(com, 0.5 + 0.1 * t, &q);
            one_by_one.add_node(com, 0.5 + 0.1 * t, &q, true);
        }
        let mut chunked = LocalExpansion::new(one_by_one.centre());
        chunked.add_nodes(&list, true);
        assert_eq!(chunked.len(), 21);
        for p in [DVec3::ZERO, DVec3::new(0.05, 0.02, -0.04), DVec3::new(-0.03, 0.06, 0.01)] {
            let ((a, phi), (b, psi)) = (chunked.evaluate(p), one_by_one.evaluate(p));
            assert!((a - b).length() <= 1e-13 * b.length(), "{a} against {b}");
            assert!((phi - psi).abs() <= 1e-13 * psi.abs(), "{phi} against {psi}");
        }
    }

    #[test]
    fn an_empty_expansion_adds_nothing() {
        let local = LocalExpansion::new(DVec3::ONE);
        assert_eq!(local.evaluate(DVec3::new(3.0, 2.0, 1.0)), (DVec3::ZERO, 0.0));
        assert!(local.is_empty());
    }
}
