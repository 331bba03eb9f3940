//! Equations of state.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use treesph_core::{positive, FieldError};

/// Equation of state: pressure and sound speed from density and specific internal energy.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Eos {
    /// `P = (γ − 1) ρ u`, `c = √(γ (γ − 1) u)`.
    IdealGas {
        /// Adiabatic index γ > 1.
        gamma: f64,
    },
    /// `P = c_s² ρ`; internal energy is not evolved.
    Isothermal {
        /// Sound speed.
        sound_speed: f64,
    },
    /// Barotropic star-formation EOS (Boss et al. 2000; Bate & Burkert 1997):
    /// `P = c_s² ρ [1 + (ρ/ρ_c)^{4/3}]^{1/2}`: isothermal below `ρ_c`, `P ∝ ρ^{5/3}` above.
    /// Internal energy is not evolved.
    Barotropic {
        /// Isothermal sound speed at low density.
        sound_speed: f64,
        /// Critical density where the gas stiffens.
        critical_density: f64,
    },
}

impl Eos {
    /// `(P, c)` at density `rho` and specific internal energy `u` (negative `u` is read as 0).
    #[inline(always)]
    pub fn pressure_and_sound_speed(&self, rho: f64, u: f64) -> (f64, f64) {
        match *self {
            Eos::IdealGas { gamma } => {
                let u = u.max(0.0);
                ((gamma - 1.0) * rho * u, (gamma * (gamma - 1.0) * u).sqrt())
            }
            Eos::Isothermal { sound_speed } => (sound_speed * sound_speed * rho, sound_speed),
            Eos::Barotropic { sound_speed, critical_density } => {
                let x43 = (rho / critical_density).powf(4.0 / 3.0);
                let s = 1.0 + x43;
                let c2 = sound_speed * sound_speed;
                // dP/dρ = c_s² [s^{1/2} + (2/3) x^{4/3} s^{-1/2}].
                let dp_drho = c2 * (s.sqrt() + 2.0 / 3.0 * x43 / s.sqrt());
                (c2 * rho * s.sqrt(), dp_drho.sqrt())
            }
        }
    }

    /// For an EOS without an energy equation, the specific compression energy
    /// `e(ρ) = ∫ P/ρ'² dρ'` from a reference density (1 for isothermal gas, `ρ_c` for the
    /// barotropic EOS) to `ρ`: `Σ m e(ρ)` is the gas's share of the conserved energy
    /// `K + W + Σ m e(ρ)` (its reference only adds a constant). `None` for an ideal gas, whose
    /// energy is `Σ m u`.
    ///
    /// Isothermal: `e = c² ln ρ`. Barotropic, with `y = (ρ/ρ_c)^{2/3}`:
    /// `e = (3/2) c² [√(1 + y²) − asinh(1/y) − 1 + ln 2]`, which tends to `c² ln(ρ/ρ_c)` for
    /// `ρ ≪ ρ_c` (d e/dρ = P/ρ² is checked by a test).
    pub fn compression_energy(&self, rho: f64) -> Option<f64> {
        match *self {
            Eos::IdealGas { .. } => None,
            Eos::Isothermal { sound_speed } => Some(sound_speed * sound_speed * rho.ln()),
            Eos::Barotropic { sound_speed, critical_density } => {
                let y = (rho / critical_density).powf(2.0 / 3.0);
                let c2 = sound_speed * sound_speed;
                Some(1.5 * c2 * ((1.0 + y * y).sqrt() - (1.0 / y).asinh() - 1.0 + std::f64::consts::LN_2))
            }
        }
    }

    /// True if the EOS uses the specific internal energy (so `du/dt` must be integrated).
    pub fn evolves_internal_energy(&self) -> bool {
        matches!(self, Eos::IdealGas { .. })
    }

    /// Checks parameters; errors name the field.
    pub fn validate(&self) -> Result<(), FieldError> {
        match *self {
            Eos::IdealGas { gamma } if !(gamma.is_finite() && gamma > 1.0) => {
                Err(FieldError::new("gamma", format!("must be > 1, got {gamma}")))
            }
            Eos::IdealGas { .. } => Ok(()),
            Eos::Isothermal { sound_speed } => positive("sound_speed", sound_speed),
            Eos::Barotropic { sound_speed, critical_density } => {
                positive("sound_speed", sound_speed)?;
                positive("critical_density", critical_density)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn barotropic_sound_speed_is_the_pressure_derivative() {
        let eos = Eos::Barotropic { sound_speed: 0.3, critical_density: 2.0 };
        for rho in [0.01, 1.0, 2.0, 50.0] {
            let d = 1e-6 * rho;
            let dp = (eos.pressure_and_sound_speed(rho + d, 0.0).0 - eos.pressure_and_sound_speed(rho - d, 0.0).0)
                / (2.0 * d);
            let c = eos.pressure_and_sound_speed(rho, 0.0).1;
            assert!((c * c - dp).abs() < 1e-7 * dp, "ρ = {rho}");
        }
        // The compression energy's derivative is P/ρ², and at low density it is isothermal.
        for rho in [1e-4, 0.01, 1.0, 2.0, 50.0, 1e4] {
            let d = 1e-6 * rho;
            let de = (eos.compression_energy(rho + d).unwrap() - eos.compression_energy(rho - d).unwrap()) / (2.0 * d);
            let p = eos.pressure_and_sound_speed(rho, 0.0).0;
            assert!((de - p / (rho * rho)).abs() < 1e-6 * p / (rho * rho), "ρ = {rho}: {de} vs {}", p / (rho * rho));
        }
        let low = eos.compression_energy(1e-6).unwrap();
        assert!((low - 0.09 * (1e-6f64 / 2.0).ln()).abs() < 1e-6, "{low}");
        let iso = Eos::Isothermal { sound_speed: 0.3 };
        assert!((iso.compression_energy(std::f64::consts::E).unwrap() - 0.09).abs() < 1e-15);
        let ideal = Eos::IdealGas { gamma: 5.0 / 3.0 };
        assert_eq!(ideal.compression_energy(1.0), None);
        let (p, c) = ideal.pressure_and_sound_speed(2.0, 0.3);
        assert!((p - 0.4).abs() < 1e-15 && (c * c - 5.0 / 3.0 * p / 2.0).abs() < 1e-15);
    }
}
