//! Direct summation: the exact O(N²) reference for tree gravity, and the right choice for
//! small N.

use crate::softening::{adaptive_interaction, softened_interaction, SPLINE_SOFTENING_FACTOR};
use glam::DVec3;
use rayon::prelude::*;
use treesph_core::{CoreError, Counter, GravitySolver, Module, Particles, Targets, WorkLog};

/// Direct-summation self-gravity with the same GADGET-2 spline softening as the tree.
#[derive(Debug, Clone, PartialEq)]
pub struct DirectSummation {
    /// Gravitational constant.
    pub gravitational_constant: f64,
    /// Plummer-equivalent softening ε.
    pub softening: f64,
    /// η in the gravity timestep `Δt = √(2 η ε / |a|)`.
    pub timestep_eta: f64,
    /// Per-particle spline supports (adaptive softening), replacing `2.8 ε` when set.
    supports: Option<Vec<f64>>,
}

impl DirectSummation {
    /// A solver with constant `g` and softening `softening` (timestep η = 0.025).
    pub fn new(gravitational_constant: f64, softening: f64) -> Self {
        Self { gravitational_constant, softening, timestep_eta: 0.025, supports: None }
    }

    /// Acceleration and potential at every particle (no accumulation), for tests.
    pub fn evaluate(&self, positions: &[DVec3], masses: &[f64]) -> (Vec<DVec3>, Vec<f64>) {
        self.evaluate_targets(positions, masses, Targets::All)
    }

    /// Acceleration and potential at the targets (in target order), all particles as sources.
    pub fn evaluate_targets(
        &self,
        positions: &[DVec3],
        masses: &[f64],
        targets: Targets<'_>,
    ) -> (Vec<DVec3>, Vec<f64>) {
        let support = SPLINE_SOFTENING_FACTOR * self.softening;
        let g = self.gravitational_constant;
        (0..targets.len(positions.len()))
            .into_par_iter()
            .with_min_len(8)
            .map(|k| {
                let i = targets.get(k);
                let xi = positions[i];
                let mut acc = DVec3::ZERO;
                let mut pot = 0.0;
                for (j, (&xj, &mj)) in positions.iter().zip(masses).enumerate() {
                    let dx = xi - xj;
                    let r2 = dx.length_squared();
                    let (s_i, s_j) = self.supports.as_ref().map_or((support, support), |s| (s[i], s[j]));
                    if j == i || (r2 == 0.0 && s_i.min(s_j) == 0.0) {
                        continue;
                    }
                    let (gf, phi) = if self.supports.is_some() {
                        adaptive_interaction(mj, r2, s_i, s_j)
                    } else {
                        softened_interaction(mj, r2, support)
                    };
                    acc -= gf * dx;
                    pot += phi;
                }
                (g * acc, g * pot)
            })
            .unzip()
    }
}

impl GravitySolver for DirectSummation {
    fn name(&self) -> &str {
        "direct"
    }

    fn accumulate(
        &mut self,
        positions: &[DVec3],
        masses: &[f64],
        targets: Targets<'_>,
        _previous_acceleration: Option<&[DVec3]>,
        acceleration: &mut [DVec3],
        potential: &mut [f64],
        work: &mut WorkLog,
    ) -> Result<(), CoreError> {
        if !(self.softening.is_finite() && self.softening >= 0.0) {
            return Err(CoreError::InvalidInput(format!("gravity softening = {} is out of range", self.softening)));
        }
        if let Some(i) = positions.iter().position(|p| !p.is_finite()) {
            return Err(CoreError::NonFinite { field: "position", particle: i });
        }
        if self.supports.as_ref().is_some_and(|s| s.len() != positions.len()) {
            return Err(CoreError::InvalidInput("one softening support per particle is needed".into()));
        }
        let (acc, pot) = work.time(Module::Gravity, |_| self.evaluate_targets(positions, masses, targets));
        for (k, (a, p)) in acc.into_iter().zip(pot).enumerate() {
            let i = targets.get(k);
            acceleration[i] += a;
            potential[i] += p;
        }
        let n = positions.len() as u64;
        work.count(Counter::GravityInteractions, targets.len(positions.len()) as u64 * n.saturating_sub(1));
        Ok(())
    }

    fn limit_timesteps(&self, particles: &Particles, limits: &mut [f64]) {
        let adaptive = self.supports.is_some();
        crate::softening::limit_timesteps_on_lengths(particles, self.timestep_eta, self.softening, adaptive, limits);
    }

    fn set_softening_supports(&mut self, supports: Option<&[f64]>) -> Result<(), CoreError> {
        store_supports(&mut self.supports, supports)
    }
}

/// Copies `supports` into `stored` (reusing its allocation: the driver sets them at every
/// evaluation), after checking each is finite and non-negative; `None` clears it.
pub(crate) fn store_supports(stored: &mut Option<Vec<f64>>, supports: Option<&[f64]>) -> Result<(), CoreError> {
    let Some(s) = supports else {
        *stored = None;
        return Ok(());
    };
    if let Some(i) = s.iter().position(|h| !(h.is_finite() && *h >= 0.0)) {
        return Err(CoreError::InvalidInput(format!("softening support {} of particle {i} is out of range", s[i])));
    }
    let buffer = stored.get_or_insert_with(Vec::new);
    buffer.clear();
    buffer.extend_from_slice(s);
    Ok(())
}
