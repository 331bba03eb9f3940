//! The cubic spline's softened gravity: the potential of a point mass spread over the cubic
//! spline density with support `h` (GADGET-2's spline softening, Springel 2005 eq. 4, with
//! `h = 2.8 ε`), and its derivative with respect to `h`, which the energy-conserving adaptive
//! softening of Price & Monaghan (2007) needs. It lives with the kernels because the SPH
//! force loop (that correction) and the gravity solvers both use it.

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

/// `∂φ/∂h` at fixed `r` of [`softened_interaction`]'s potential (without `G`): from
/// `φ(r, h) = m φ̃(r/h)/h`, `∂φ/∂h = −(φ + g r²)/h`, which is positive (a wider softening makes
/// the well shallower) and vanishes for `r ≥ h`.
#[inline(always)]
pub fn potential_derivative_wrt_support(m: f64, r2: f64, softening_support: f64) -> f64 {
    if r2 >= softening_support * softening_support {
        return 0.0;
    }
    let (g, phi) = softened_interaction(m, r2, softening_support);
    -(phi + g * r2) / softening_support
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_support_derivative_is_the_finite_difference_of_the_potential() {
        // Central differences in h at fixed r, across both spline pieces and the support's
        // edge: agreement to 1e-7 of the derivative's scale m/h² (the difference's truncation
        // error at a step of 1e-5 h).
        let h = 0.3;
        for k in 0..60 {
            let r = k as f64 / 50.0 * h;
            let d = 1e-5 * h;
            let (_, up) = softened_interaction(2.0, r * r, h + d);
            let (_, down) = softened_interaction(2.0, r * r, h - d);
            let expected = (up - down) / (2.0 * d);
            let got = potential_derivative_wrt_support(2.0, r * r, h);
            assert!((got - expected).abs() < 1e-7 * 2.0 / (h * h), "r/h = {}: {got} against {expected}", r / h);
            assert!(got >= 0.0);
        }
    }
}
