//! Boss & Bodenheimer (1979) rotating, perturbed cloud as set up by Bate & Burkert (1997): it
//! collapses into a bar that fragments into two at its ends near 1.26 t_ff. A set-up without
//! a ladder (the fragments are measured by `examples/fragments.rs`; the runs are in
//! `validation/boss_bodenheimer/`). Scenes: `scene.json` (a cubic lattice) and
//! `scene_80k_glass.json` (Bate & Burkert's 80,000 particles on a glass).

use crate::{Context, Error, InitialConditionsType};
use glam::DVec3;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use treesph_core::FieldError;
use treesph_ics::{uniform_sphere, InitialConditions, LatticeKind};

/// Boss & Bodenheimer (1979) rotating cloud with an m = 2 perturbation (Bate & Burkert
/// 1997), code units M = R = G = 1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct BossBodenheimer {
    /// Approximate particle count.
    pub particles: usize,
    /// Solid-body angular velocity (0.6987 = 7.2e-13 s⁻¹ for M☉ and 5e16 cm).
    #[serde(default = "default_omega")]
    pub omega: f64,
    /// Amplitude of the cos 2φ density perturbation.
    #[serde(default = "default_amplitude")]
    pub amplitude: f64,
    /// Isothermal sound speed (0.3222 = 1.66e4 cm/s).
    #[serde(default = "default_sound_speed")]
    pub sound_speed: f64,
    /// Lattice.
    #[serde(default)]
    pub lattice: LatticeKind,
}

fn default_omega() -> f64 {
    0.6987
}
fn default_amplitude() -> f64 {
    0.1
}
fn default_sound_speed() -> f64 {
    0.3222
}

impl InitialConditionsType for BossBodenheimer {
    fn validate(&self, context: &Context) -> Result<(), FieldError> {
        context.gas_needed("Boss–Bodenheimer")?;
        treesph_core::non_negative("initial_conditions.omega", self.omega)?;
        if !(self.amplitude.is_finite() && (0.0..1.0).contains(&self.amplitude)) {
            return Err(FieldError::new(
                "initial_conditions.amplitude",
                format!("must be in [0, 1), got {}", self.amplitude),
            ));
        }
        treesph_core::positive("initial_conditions.sound_speed", self.sound_speed)?;
        crate::count("initial_conditions.particles", self.particles)
    }

    fn estimated_particles(&self, _: &Context) -> Result<(f64, f64), Error> {
        Ok((self.particles as f64, 0.0))
    }

    fn generate(&self, _: &Context) -> Result<InitialConditions, Error> {
        Ok(boss_bodenheimer(self.particles, self.omega, self.amplitude, self.sound_speed, self.lattice))
    }
}

/// Boss & Bodenheimer (1979) rotating cloud as set up by Bate & Burkert (1997), in code units
/// M = R = G = 1: a uniform sphere in solid-body rotation `omega` about z with the m = 2
/// perturbation ρ = ρ₀[1 + `amplitude` cos 2φ], made by remapping azimuths of a uniform lattice
/// through the inverse of φ + (A/2) sin 2φ. `u` is set to `(3/2) c_s²`, so that Σ m u is the
/// thermal energy of an isothermal gas with sound speed `sound_speed`.
pub fn boss_bodenheimer(
    particles: usize,
    omega: f64,
    amplitude: f64,
    sound_speed: f64,
    kind: LatticeKind,
) -> InitialConditions {
    let mut ic = uniform_sphere(particles, 1.0, 1.0, 1.5 * sound_speed * sound_speed, kind);
    for p in &mut ic.positions {
        let r_cyl = (p.x * p.x + p.y * p.y).sqrt();
        if r_cyl == 0.0 {
            continue;
        }
        let phi0 = p.y.atan2(p.x).rem_euclid(2.0 * PI);
        // Solve φ + (A/2) sin 2φ = φ₀ by Newton (the map is monotonic for A < 1).
        let mut phi = phi0;
        for _ in 0..30 {
            let f = phi + 0.5 * amplitude * (2.0 * phi).sin() - phi0;
            phi -= f / (1.0 + amplitude * (2.0 * phi).cos());
        }
        p.x = r_cyl * phi.cos();
        p.y = r_cyl * phi.sin();
    }
    ic.velocities = ic.positions.iter().map(|p| omega * DVec3::new(-p.y, p.x, 0.0)).collect();
    ic
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boss_bodenheimer_cloud_has_the_published_energy_ratios() {
        // Bate & Burkert (1997): E_th/|W| = 0.26, E_rot/|W| = 0.16, with c_s = 0.3222 and
        // Ω = 0.6987 in code units (1.66e4 cm/s and 7.2e-13 /s for M = 1 M☉, R = 5e16 cm).
        // Uniform sphere: W = −3/5; lattice discreteness and the perturbation move the ratios
        // by < 1 %.
        let ic = boss_bodenheimer(20_000, 0.6987, 0.1, 0.3222, LatticeKind::Cubic);
        let w = 0.6;
        let e_th: f64 = ic.internal_energy.as_ref().unwrap().iter().zip(&ic.masses).map(|(u, m)| u * m).sum();
        let e_rot: f64 = ic.velocities.iter().zip(&ic.masses).map(|(v, m)| 0.5 * m * v.length_squared()).sum();
        assert!((e_th / w - 0.26).abs() < 0.005, "E_th/|W| = {}", e_th / w);
        assert!((e_rot / w - 0.16).abs() < 0.005, "E_rot/|W| = {}", e_rot / w);
        // The m = 2 mode: ⟨cos 2φ⟩ = A/2 for ρ ∝ 1 + A cos 2φ.
        let mode: f64 = ic.positions.iter().map(|p| (2.0 * p.y.atan2(p.x)).cos()).sum::<f64>() / ic.len() as f64;
        assert!((mode - 0.05).abs() < 0.005, "⟨cos 2φ⟩ = {mode}");
    }
}
