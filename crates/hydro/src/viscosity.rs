//! Artificial dissipation: Monaghan (1997) signal-velocity viscosity as in GADGET-2 (Springel
//! 2005, eq. 14) with the Balsara (1995) switch, and Price (2008) artificial conduction of
//! internal energy.

/// Viscosity parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Viscosity {
    /// Strength α (GADGET's `ArtBulkViscConst`; 1 is the usual choice, 0 switches it off).
    pub alpha: f64,
    /// Coefficient of `w_ij` in the signal velocity `v_sig = c_i + c_j − β w_ij` (3 in
    /// GADGET-2, i.e. Monaghan's β = 3/2 ⋅ 2).
    pub signal_velocity_beta: f64,
    /// Multiply Π_ij by the Balsara factor `½(B_i + B_j)`, which suppresses viscosity in shear.
    pub balsara: bool,
    /// Strength α_u of artificial conduction (Price 2008, eq. 28; 0 = off). With the signal
    /// speed `v_u = √(|P_i − P_j| / ρ̄_ij)` it acts only where pressure jumps (shocks, and
    /// contacts out of equilibrium), smoothing the internal energy so that contact
    /// discontinuities come to pressure balance instead of keeping a "pressure wall".
    /// Off by default: in self-gravitating gas the pressure gradient of hydrostatic balance
    /// drives spurious conduction (Price 2012 §3.4; measured here: it doubles the central
    /// entropy of the Evrard collapse at t = 0.8 against the PPM solution).
    pub conduction: f64,
}

impl Default for Viscosity {
    fn default() -> Self {
        Self { alpha: 1.0, signal_velocity_beta: 3.0, balsara: true, conduction: 0.0 }
    }
}

impl Viscosity {
    /// `(Π_ij, v_sig,ij)` for a pair approaching or receding with `w = v_ij·r̂_ij`.
    ///
    /// Π_ij = −(α/2) v_sig w / ρ̄_ij for w < 0 (approaching), 0 otherwise; the signal velocity
    /// `c_i + c_j − β min(w, 0)` is returned either way for the Courant criterion.
    #[inline(always)]
    pub fn pair(&self, w: f64, c_i: f64, c_j: f64, rho_i: f64, rho_j: f64, balsara_ij: f64) -> (f64, f64) {
        let w_neg = w.min(0.0);
        let v_sig = c_i + c_j - self.signal_velocity_beta * w_neg;
        if w_neg == 0.0 || self.alpha == 0.0 {
            return (0.0, v_sig);
        }
        let rho_mean = 0.5 * (rho_i + rho_j);
        (-0.5 * self.alpha * v_sig * w_neg / rho_mean * balsara_ij, v_sig)
    }

    /// Conductive `du_i/dt` contribution per unit `m_j · dW̄/dr` (Price 2008, eq. 28):
    /// `α_u v_u (u_i − u_j) / ρ̄_ij` with `v_u = √(|P_i − P_j| / ρ̄_ij)`. Antisymmetric in
    /// i ↔ j, so total energy is conserved exactly; `dW̄/dr ≤ 0` makes heat flow from hot to cold.
    #[inline(always)]
    pub fn conduction_factor(&self, u_i: f64, u_j: f64, p_i: f64, p_j: f64, rho_i: f64, rho_j: f64) -> f64 {
        if self.conduction == 0.0 {
            return 0.0;
        }
        let rho_mean = 0.5 * (rho_i + rho_j);
        let v_u = ((p_i - p_j).abs() / rho_mean).sqrt();
        self.conduction * v_u * (u_i - u_j) / rho_mean
    }

    /// Balsara (1995) factor `|∇·v| / (|∇·v| + |∇×v| + 10⁻⁴ c/h)` (GADGET-2's form), or 1 when the
    /// switch is off.
    #[inline(always)]
    pub fn balsara_factor(&self, div_v: f64, curl_v: f64, sound_speed: f64, smoothing_length: f64) -> f64 {
        if !self.balsara {
            return 1.0;
        }
        let a = div_v.abs();
        let denom = a + curl_v + 1e-4 * sound_speed / smoothing_length;
        if denom > 0.0 {
            a / denom
        } else {
            1.0
        }
    }
}
