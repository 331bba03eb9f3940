//! GADGET-2 spline softening (Springel 2005, eq. 4; Springel, Yoshida & White 2001).
//!
//! The point mass is replaced by the cubic-spline density with support `h_s = 2.8 ε`, where
//! `ε` is the Plummer-equivalent softening (the potential at `r = 0` is `−Gm/ε`, as for a
//! Plummer sphere of scale ε). Beyond `h_s` the interaction is exactly Newtonian.

/// Ratio of the spline support to the Plummer-equivalent softening length.
pub const SPLINE_SOFTENING_FACTOR: f64 = 2.8;

/// Softened interaction with a point mass `m` at separation `r`: returns `(g, φ)` such that
/// the acceleration is `−g · (x_target − x_source)` and the potential is `φ`, both without the
/// factor `G`. `softening_support = 2.8 ε`; zero support means pure Newtonian.
///
/// `r = 0` with non-zero support gives the finite central values (`g = 0` direction-wise is
/// handled by the zero separation vector); with zero support the caller must exclude `r = 0`.
#[inline(always)]
pub fn softened_interaction(m: f64, r2: f64, softening_support: f64) -> (f64, f64) {
    let h = softening_support;
    if r2 >= h * h {
        let inv_r = 1.0 / r2.sqrt();
        let inv_r3 = inv_r * inv_r * inv_r;
        return (m * inv_r3, -m * inv_r);
    }
    let inv_h = 1.0 / h;
    let inv_h3 = inv_h * inv_h * inv_h;
    let r = r2.sqrt();
    let u = r * inv_h;
    let u2 = u * u;
    if u < 0.5 {
        let g = m * inv_h3 * (32.0 / 3.0 + u2 * (32.0 * u - 38.4));
        let phi = m * inv_h * (-2.8 + u2 * (16.0 / 3.0 + u2 * (6.4 * u - 9.6)));
        (g, phi)
    } else {
        let g = m * inv_h3 * (64.0 / 3.0 - 48.0 * u + 38.4 * u2 - 32.0 / 3.0 * u2 * u - 1.0 / (15.0 * u2 * u));
        let phi = m * inv_h * (-3.2 + 1.0 / (15.0 * u) + u2 * (32.0 / 3.0 + u * (-16.0 + u * (9.6 - 32.0 / 15.0 * u))));
        (g, phi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spline_softening_is_continuous_and_newtonian_outside_support() {
        let h: f64 = 2.8 * 0.1;
        for u in [0.5f64, 1.0] {
            let r = u * h;
            let (g_in, p_in) = softened_interaction(1.0, (r * (1.0 - 1e-12)).powi(2), h);
            let (g_out, p_out) = softened_interaction(1.0, (r * (1.0 + 1e-12)).powi(2), h);
            assert!((g_in - g_out).abs() < 1e-9 * g_out.abs(), "force jumps at u = {u}");
            assert!((p_in - p_out).abs() < 1e-9 * p_out.abs(), "potential jumps at u = {u}");
        }
        // Plummer-equivalent: φ(0) = −m/ε.
        let (_, p0) = softened_interaction(1.0, 0.0, h);
        assert!((p0 + 1.0 / 0.1).abs() < 1e-12);
        // The force is minus the derivative of the potential: g r = dφ/dr.
        for i in 1..100 {
            let r = i as f64 / 100.0 * 1.2 * h;
            let d = 1e-6 * h;
            let (g, _) = softened_interaction(1.0, r * r, h);
            let (_, pp) = softened_interaction(1.0, (r + d) * (r + d), h);
            let (_, pm) = softened_interaction(1.0, (r - d) * (r - d), h);
            let dphi = (pp - pm) / (2.0 * d);
            assert!((g * r - dphi).abs() < 1e-6 * dphi.abs().max(1.0), "g·r ≠ dφ/dr at r = {r}");
        }
    }
}
