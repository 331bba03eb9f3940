//! Stationary states whose truth is their own initial condition: the Gresho–Chan vortex, the
//! McNally et al. (2012) shear layer and the n = 1 polytrope. The initial-condition generators
//! build them from these functions and the validation measures compare against them.

use std::f64::consts::PI;

/// Azimuthal velocity of the Gresho vortex.
pub fn gresho_velocity(r: f64) -> f64 {
    if r < 0.2 {
        5.0 * r
    } else if r < 0.4 {
        2.0 - 5.0 * r
    } else {
        0.0
    }
}

/// Pressure of the Gresho vortex (ρ = 1).
pub fn gresho_pressure(r: f64) -> f64 {
    if r < 0.2 {
        5.0 + 12.5 * r * r
    } else if r < 0.4 {
        9.0 + 12.5 * r * r - 20.0 * r + 4.0 * (5.0 * r).ln()
    } else {
        3.0 + 4.0 * 2f64.ln()
    }
}

/// McNally, Lyra & Passy (2012) smooth-interface density ρ(y) (ρ₁ = 1, ρ₂ = 2, Δ = 0.025) and
/// velocity v_x(y) (U₁ = ½, U₂ = −½), their eqs. 1–4.
pub fn mcnally_profile(y: f64) -> (f64, f64) {
    let (rho1, rho2, u1, u2, delta) = (1.0, 2.0, 0.5, -0.5, 0.025);
    let (rho_m, u_m) = (0.5 * (rho1 - rho2), 0.5 * (u1 - u2));
    let y = y.rem_euclid(1.0);
    if y < 0.25 {
        (rho1 - rho_m * ((y - 0.25) / delta).exp(), u1 - u_m * ((y - 0.25) / delta).exp())
    } else if y < 0.5 {
        (rho2 + rho_m * ((0.25 - y) / delta).exp(), u2 + u_m * ((0.25 - y) / delta).exp())
    } else if y < 0.75 {
        (rho2 + rho_m * ((y - 0.75) / delta).exp(), u2 + u_m * ((y - 0.75) / delta).exp())
    } else {
        (rho1 - rho_m * ((0.75 - y) / delta).exp(), u1 - u_m * ((0.75 - y) / delta).exp())
    }
}

/// ρ(r) of the n = 1 polytrope (Lane–Emden: ρ = ρ_c sin ξ / ξ, ξ = π r / R) with central density `rho_c`.
pub fn polytrope_density(r: f64, radius: f64, rho_c: f64) -> f64 {
    let xi = PI * r / radius;
    if xi < 1e-8 {
        rho_c
    } else if r >= radius {
        0.0
    } else {
        rho_c * xi.sin() / xi
    }
}
