//! Artificial viscosity: Monaghan (1997) signal-velocity form as in GADGET-2 (Springel 2005,
//! eq. 14), with the Balsara (1995) switch.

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
}

impl Default for Viscosity {
    fn default() -> Self {
        Self { alpha: 1.0, signal_velocity_beta: 3.0, balsara: true }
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
