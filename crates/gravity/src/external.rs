//! Fixed external potentials as [`GravitySolver`]s: a scene with an external potential and
//! hydro builds no gravity tree at all.

use glam::DVec3;
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use treesph_core::{
    limit_by_softening, non_negative, positive, CoreError, Counter, FieldError, GravitySolver, Module, Particles,
    Targets, WorkLog,
};

/// An analytic potential φ(x) with its acceleration −∇φ (G = 1 folded into the parameters).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ExternalPotential {
    /// φ = −G M / √(|x − c|² + ε²) (a softened point mass).
    PointMass {
        /// G M.
        mass: f64,
        /// Centre c.
        #[serde(default)]
        centre: [f64; 3],
        /// Plummer softening ε (0 = Newtonian).
        #[serde(default)]
        softening: f64,
        /// η of the timestep criterion `dt = sqrt(2 η ℓ / |a|)`, ℓ the potential's length scale.
        #[serde(default = "default_eta")]
        timestep_eta: f64,
    },
    /// Plummer (1911) sphere: φ = −G M / √(r² + a²).
    Plummer {
        /// G M.
        mass: f64,
        /// Scale radius a.
        scale_radius: f64,
        /// Centre.
        #[serde(default)]
        centre: [f64; 3],
        /// η of the timestep criterion `dt = sqrt(2 η ℓ / |a|)`, ℓ the potential's length scale.
        #[serde(default = "default_eta")]
        timestep_eta: f64,
    },
    /// Cored logarithmic (isothermal) halo: φ = ½ v_c² ln(r² + r_c²), flat rotation curve v_c
    /// beyond the core radius r_c (Binney & Tremaine 2008, eq. 2.71 spherical case).
    Isothermal {
        /// Asymptotic circular velocity v_c.
        circular_velocity: f64,
        /// Core radius r_c.
        core_radius: f64,
        /// Centre.
        #[serde(default)]
        centre: [f64; 3],
        /// η of the timestep criterion `dt = sqrt(2 η ℓ / |a|)`, ℓ the potential's length scale.
        #[serde(default = "default_eta")]
        timestep_eta: f64,
    },
    /// Uniform field: φ = −g·x, acceleration g.
    UniformField {
        /// The acceleration g.
        acceleration: [f64; 3],
        /// η of the timestep criterion `dt = sqrt(2 η ℓ / |a|)`, ℓ the potential's length scale.
        #[serde(default = "default_eta")]
        timestep_eta: f64,
    },
}

impl ExternalPotential {
    /// Checks the parameters; the error names the field.
    pub fn validate(&self) -> Result<(), FieldError> {
        let finite = |name: &str, v: &[f64; 3]| {
            if v.iter().all(|x| x.is_finite()) {
                Ok(())
            } else {
                Err(FieldError::new(name, "must be finite"))
            }
        };
        positive("timestep_eta", self.timestep_eta())?;
        match self {
            ExternalPotential::PointMass { mass, centre, softening, .. } => {
                positive("mass", *mass)?;
                finite("centre", centre)?;
                non_negative("softening", *softening)
            }
            ExternalPotential::Plummer { mass, scale_radius, centre, .. } => {
                positive("mass", *mass)?;
                positive("scale_radius", *scale_radius)?;
                finite("centre", centre)
            }
            ExternalPotential::Isothermal { circular_velocity, core_radius, centre, .. } => {
                positive("circular_velocity", *circular_velocity)?;
                positive("core_radius", *core_radius)?;
                finite("centre", centre)
            }
            ExternalPotential::UniformField { acceleration, .. } => finite("acceleration", acceleration),
        }
    }

    /// η of the potential's timestep criterion.
    pub fn timestep_eta(&self) -> f64 {
        match *self {
            ExternalPotential::PointMass { timestep_eta, .. }
            | ExternalPotential::Plummer { timestep_eta, .. }
            | ExternalPotential::Isothermal { timestep_eta, .. }
            | ExternalPotential::UniformField { timestep_eta, .. } => timestep_eta,
        }
    }

    /// `(acceleration, potential)` at `x`.
    #[inline]
    pub fn field(&self, x: DVec3) -> (DVec3, f64) {
        match *self {
            ExternalPotential::PointMass { mass, centre, softening, .. } => {
                let d = x - DVec3::from(centre);
                let s2 = d.length_squared() + softening * softening;
                if s2 == 0.0 {
                    return (DVec3::ZERO, f64::NEG_INFINITY);
                }
                let inv = 1.0 / s2.sqrt();
                (-mass * inv * inv * inv * d, -mass * inv)
            }
            ExternalPotential::Plummer { mass, scale_radius, centre, .. } => {
                let d = x - DVec3::from(centre);
                let inv = 1.0 / (d.length_squared() + scale_radius * scale_radius).sqrt();
                (-mass * inv * inv * inv * d, -mass * inv)
            }
            ExternalPotential::Isothermal { circular_velocity, core_radius, centre, .. } => {
                let d = x - DVec3::from(centre);
                let s2 = d.length_squared() + core_radius * core_radius;
                let v2 = circular_velocity * circular_velocity;
                (-v2 / s2 * d, 0.5 * v2 * s2.ln())
            }
            ExternalPotential::UniformField { acceleration, .. } => {
                let g = DVec3::from(acceleration);
                (g, -g.dot(x))
            }
        }
    }
}

fn default_eta() -> f64 {
    0.025
}

/// An external potential as a gravity source.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExternalField {
    /// The potential.
    pub potential: ExternalPotential,
}

impl ExternalPotential {
    /// The potential's length scale for the timestep criterion (softening, scale or core
    /// radius; none for a uniform field).
    pub fn length_scale(&self) -> f64 {
        match *self {
            ExternalPotential::PointMass { softening, .. } => softening,
            ExternalPotential::Plummer { scale_radius, .. } => scale_radius,
            ExternalPotential::Isothermal { core_radius, .. } => core_radius,
            ExternalPotential::UniformField { .. } => 0.0,
        }
    }
}

impl GravitySolver for ExternalField {
    fn name(&self) -> &str {
        match self.potential {
            ExternalPotential::PointMass { .. } => "point-mass-potential",
            ExternalPotential::Plummer { .. } => "plummer-potential",
            ExternalPotential::Isothermal { .. } => "isothermal-potential",
            ExternalPotential::UniformField { .. } => "uniform-field",
        }
    }

    fn accumulate(
        &mut self,
        positions: &[DVec3],
        _masses: &[f64],
        targets: Targets<'_>,
        _previous: Option<&[DVec3]>,
        acceleration: &mut [DVec3],
        potential: &mut [f64],
        work: &mut WorkLog,
    ) -> Result<(), CoreError> {
        let field = self.potential;
        let n = targets.len(positions.len());
        work.time(Module::Gravity, |_| match targets {
            Targets::All => {
                acceleration.par_iter_mut().zip(potential.par_iter_mut()).zip(positions.par_iter()).for_each(
                    |((a, p), x)| {
                        let (da, dp) = field.field(*x);
                        *a += da;
                        *p += dp;
                    },
                )
            }
            Targets::Only(list) => {
                for &i in list {
                    let (da, dp) = field.field(positions[i as usize]);
                    acceleration[i as usize] += da;
                    potential[i as usize] += dp;
                }
            }
        });
        work.count(Counter::ExternalPotentialEvaluations, n as u64);
        if let Some(k) = (0..n).position(|k| !acceleration[targets.get(k)].is_finite()) {
            return Err(CoreError::NonFinite { field: "external acceleration", particle: targets.get(k) });
        }
        Ok(())
    }

    fn limit_timesteps(&self, particles: &Particles, limits: &mut [f64]) {
        limit_by_softening(particles, self.potential.timestep_eta(), self.potential.length_scale(), limits);
    }

    fn is_external(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accelerations_are_minus_the_potential_gradient() {
        let potentials = [
            ExternalPotential::PointMass { mass: 2.0, centre: [0.1, 0.0, -0.2], softening: 0.05, timestep_eta: 0.025 },
            ExternalPotential::Plummer { mass: 1.5, scale_radius: 0.3, centre: [0.0; 3], timestep_eta: 0.025 },
            ExternalPotential::Isothermal {
                circular_velocity: 0.7,
                core_radius: 0.2,
                centre: [0.0, 0.3, 0.0],
                timestep_eta: 0.025,
            },
            ExternalPotential::UniformField { acceleration: [0.0, 0.0, -9.8], timestep_eta: 0.025 },
        ];
        let x = DVec3::new(0.4, -0.3, 0.5);
        for p in potentials {
            let (a, _) = p.field(x);
            let d = 1e-6;
            for k in 0..3 {
                let mut e = DVec3::ZERO;
                e[k] = d;
                let numeric = -(p.field(x + e).1 - p.field(x - e).1) / (2.0 * d);
                assert!((numeric - a[k]).abs() < 1e-7 * a.length().max(1.0), "{p:?} axis {k}");
            }
        }
    }
}
