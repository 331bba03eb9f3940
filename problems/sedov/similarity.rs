//! Sedov–Taylor point explosion in a uniform cold medium, from the self-similar ODEs
//! integrated numerically: spherical (ν = 3, the default) or cylindrical (ν = 2, a line
//! explosion, i.e. the 2D problem). Below, the spherical case; for ν dimensions 2/5 → 2/(ν+2),
//! the continuity term 2RU/λ → (ν−1)RU/λ and 4πλ² → S_ν λ^{ν−1} (S₂ = 2π).
//!
//! With r_s = ξ₀ (E t²/ρ₀)^{1/5} (so ṙ_s = α r_s/t, α = 2/5) and λ = r/r_s, write
//! v = ṙ_s U(λ), ρ = ρ₀ R(λ), p = ρ₀ ṙ_s² P(λ). Mass, momentum and entropy conservation
//! become (derived from the Euler equations; cf. Sedov 1959, Landau & Lifshitz §106):
//!
//! * (U − λ) R′ + R U′ + 2RU/λ = 0
//! * (U − λ) U′ + P′/R = (1 − α) U / α
//! * (U − λ) (P′/P − γ R′/R) = 2 (1 − α) / α
//!
//! with the strong-shock jump conditions at λ = 1: U = 2/(γ+1), R = (γ+1)/(γ−1),
//! P = 2/(γ+1). Integrating inwards (RK4) gives the profiles; energy conservation,
//! E = 4π ρ₀ ṙ_s² r_s³ ∫ (½ R U² + P/(γ−1)) λ² dλ, fixes ξ₀ = (4π α² I)^{−1/5}.

/// The tabulated similarity solution for one γ.
#[derive(Debug, Clone)]
pub struct Sedov {
    /// Adiabatic index.
    pub gamma: f64,
    /// ξ₀ in r_s = ξ₀ (E t²/ρ₀)^{1/(ν+2)}.
    pub xi0: f64,
    /// Geometry ν: 3 spherical, 2 cylindrical.
    pub dimensions: i32,
    /// α = 2/(ν+2) in ṙ_s = α r_s / t.
    alpha: f64,
    /// λ grid, ascending, ending at 1.
    lambda: Vec<f64>,
    /// (R, U, P) on the grid.
    values: Vec<[f64; 3]>,
}

fn derivatives(gamma: f64, alpha: f64, nu: f64, lambda: f64, y: [f64; 3]) -> [f64; 3] {
    let [r, u, p] = y;
    let w = u - lambda;
    // Unknowns R', U', P'. From the entropy equation: P' = P (γ R'/R + k/w), k = 2(1−α)/α.
    // Substituting into momentum and continuity leaves a 2×2 system in R', U':
    //   w R' + R U' = −(ν−1)RU/λ
    //   (γP/R) R'/R + w U' = (1−α)U/α − (P/R) k/w
    let k = 2.0 * (1.0 - alpha) / alpha;
    let a11 = w;
    let a12 = r;
    let b1 = -(nu - 1.0) * r * u / lambda;
    let a21 = gamma * p / (r * r);
    let a22 = w;
    let b2 = (1.0 - alpha) * u / alpha - p / r * k / w;
    let det = a11 * a22 - a12 * a21;
    let dr = (b1 * a22 - a12 * b2) / det;
    let du = (a11 * b2 - a21 * b1) / det;
    let dp = p * (gamma * dr / r + k / w);
    [dr, du, dp]
}

impl Sedov {
    /// Integrates the similarity ODEs for adiabatic index `gamma` (spherical, uniform medium).
    pub fn new(gamma: f64) -> Self {
        Self::with_dimensions(gamma, 3)
    }

    /// The same in `dimensions` = 2 (cylindrical) or 3 (spherical).
    pub fn with_dimensions(gamma: f64, dimensions: i32) -> Self {
        let dimensions = dimensions.clamp(2, 3);
        let nu = dimensions as f64;
        let alpha = 2.0 / (nu + 2.0);
        let g = gamma;
        let mut y = [(g + 1.0) / (g - 1.0), 2.0 / (g + 1.0), 2.0 / (g + 1.0)];
        let steps = 20_000;
        let lambda_min: f64 = 1e-3;
        // Uniform steps in ln λ resolve the steep inner profiles.
        let h = lambda_min.ln() / steps as f64;
        let mut lambda_grid = vec![1.0];
        let mut values = vec![y];
        let mut s = 0.0f64; // s = ln λ
        for _ in 0..steps {
            // d/ds = λ d/dλ.
            let f = |s: f64, y: [f64; 3]| {
                let l = s.exp();
                let d = derivatives(g, alpha, nu, l, y);
                [l * d[0], l * d[1], l * d[2]]
            };
            let k1 = f(s, y);
            let y2 = [y[0] + 0.5 * h * k1[0], y[1] + 0.5 * h * k1[1], y[2] + 0.5 * h * k1[2]];
            let k2 = f(s + 0.5 * h, y2);
            let y3 = [y[0] + 0.5 * h * k2[0], y[1] + 0.5 * h * k2[1], y[2] + 0.5 * h * k2[2]];
            let k3 = f(s + 0.5 * h, y3);
            let y4 = [y[0] + h * k3[0], y[1] + h * k3[1], y[2] + h * k3[2]];
            let k4 = f(s + h, y4);
            for c in 0..3 {
                y[c] += h / 6.0 * (k1[c] + 2.0 * k2[c] + 2.0 * k3[c] + k4[c]);
            }
            s += h;
            if !(y.iter().all(|v| v.is_finite()) && y[0] > 0.0) {
                break;
            }
            lambda_grid.push(s.exp());
            values.push(y);
        }
        lambda_grid.reverse();
        values.reverse();
        // Energy integral by the trapezoidal rule on the (non-uniform) grid.
        let mut integral = 0.0;
        for k in 1..lambda_grid.len() {
            let e = |j: usize| {
                let [r, u, p] = values[j];
                (0.5 * r * u * u + p / (g - 1.0)) * lambda_grid[j].powi(dimensions - 1)
            };
            integral += 0.5 * (e(k) + e(k - 1)) * (lambda_grid[k] - lambda_grid[k - 1]);
        }
        let surface = if dimensions == 3 { 4.0 * std::f64::consts::PI } else { 2.0 * std::f64::consts::PI };
        let xi0 = (1.0 / (surface * alpha * alpha * integral)).powf(1.0 / (nu + 2.0));
        Sedov { gamma, xi0, dimensions, alpha, lambda: lambda_grid, values }
    }

    /// Shock radius at time `t` for blast energy `energy` in density `density`.
    pub fn shock_radius(&self, energy: f64, density: f64, t: f64) -> f64 {
        self.xi0 * (energy * t * t / density).powf(1.0 / (self.dimensions as f64 + 2.0))
    }

    /// `(ρ, v_r, P)` at radius `r` and time `t` (the undisturbed cold medium beyond the shock).
    pub fn state(&self, energy: f64, density: f64, t: f64, r: f64) -> (f64, f64, f64) {
        let rs = self.shock_radius(energy, density, t);
        let lambda = r / rs;
        if lambda >= 1.0 {
            return (density, 0.0, 0.0);
        }
        let shock_speed = self.alpha * rs / t;
        let k = self.lambda.partition_point(|&l| l < lambda).clamp(1, self.lambda.len() - 1);
        let (l0, l1) = (self.lambda[k - 1], self.lambda[k]);
        let f = if l1 > l0 { ((lambda - l0) / (l1 - l0)).clamp(0.0, 1.0) } else { 0.0 };
        let v = |c: usize| self.values[k - 1][c] + f * (self.values[k][c] - self.values[k - 1][c]);
        let (r_, u_, p_) = if lambda < self.lambda[0] {
            (self.values[0][0], self.values[0][1] * lambda / self.lambda[0], self.values[0][2])
        } else {
            (v(0), v(1), v(2))
        };
        (density * r_, shock_speed * u_, density * shock_speed * shock_speed * p_)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn similarity_constant_matches_the_literature() {
        // ξ₀ = 1.15167 for γ = 5/3 (Kamm & Timmes 2007) and 1.0328 for γ = 1.4 (E = 0.851 ρ r⁵/t²,
        // Taylor 1950 / Sedov 1959). The ODE integration is converged to ~1e-5.
        let s = Sedov::new(5.0 / 3.0);
        eprintln!("ξ₀(5/3) = {}", s.xi0);
        assert!((s.xi0 - 1.15167).abs() < 2e-4, "ξ₀(5/3) = {}", s.xi0);
        let s = Sedov::new(1.4);
        assert!((s.xi0 - 1.0328).abs() < 1e-3, "ξ₀(1.4) = {}", s.xi0);
        // Cylindrical, γ = 1.4: E = 0.9840 ρ r⁴/t² per unit length (Kamm & Timmes 2007), so
        // ξ₀ = 0.9840^{−1/4} = 1.00404.
        let s = Sedov::with_dimensions(1.4, 2);
        assert!((s.xi0 - 1.00404).abs() < 1e-3, "ξ₀(1.4, 2D) = {}", s.xi0);
        eprintln!("ξ₀(5/3, 2D) = {}", Sedov::with_dimensions(5.0 / 3.0, 2).xi0);
    }

    #[test]
    fn profiles_have_the_strong_shock_jump_and_an_evacuated_centre() {
        let s = Sedov::new(5.0 / 3.0);
        let rs = s.shock_radius(1.0, 1.0, 0.05);
        let (rho_post, _, _) = s.state(1.0, 1.0, 0.05, rs * 0.9999);
        assert!((rho_post - 4.0).abs() < 0.01, "post-shock ρ = {rho_post}");
        let (rho_in, _, p_in) = s.state(1.0, 1.0, 0.05, 0.1 * rs);
        assert!(rho_in < 0.01, "centre ρ = {rho_in}");
        assert!(p_in > 0.0);
        assert_eq!(s.state(1.0, 1.0, 0.05, 1.01 * rs), (1.0, 0.0, 0.0));
        // Total energy of the tabulated profile integrates back to E = 1 (self-consistency).
        let n = 4000;
        let mut e = 0.0;
        for k in 0..n {
            let r = (k as f64 + 0.5) / n as f64 * rs;
            let (rho, v, p) = s.state(1.0, 1.0, 0.05, r);
            e += (0.5 * rho * v * v + 1.5 * p) * 4.0 * std::f64::consts::PI * r * r * rs / n as f64;
        }
        assert!((e - 1.0).abs() < 2e-3, "E = {e}");
    }
}
