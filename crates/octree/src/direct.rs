//! Direct summation: the exact O(N²) reference for tree gravity, and the right choice for
//! small N.

use crate::softening::{softened_interaction, SPLINE_SOFTENING_FACTOR};
use glam::DVec3;
use rayon::prelude::*;
use treesph_core::{CoreError, Counter, GravitySolver, Module, WorkLog};

/// Direct-summation self-gravity with the same GADGET-2 spline softening as the tree.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DirectSummation {
    /// Gravitational constant.
    pub gravitational_constant: f64,
    /// Plummer-equivalent softening ε.
    pub softening: f64,
}

impl DirectSummation {
    /// A solver with constant `g` and softening `softening`.
    pub fn new(gravitational_constant: f64, softening: f64) -> Self {
        Self { gravitational_constant, softening }
    }

    /// Acceleration and potential at every particle (no accumulation), for tests.
    pub fn evaluate(&self, positions: &[DVec3], masses: &[f64]) -> (Vec<DVec3>, Vec<f64>) {
        let support = SPLINE_SOFTENING_FACTOR * self.softening;
        let g = self.gravitational_constant;
        positions
            .par_iter()
            .enumerate()
            .with_min_len(8)
            .map(|(i, &xi)| {
                let mut acc = DVec3::ZERO;
                let mut pot = 0.0;
                for (j, (&xj, &mj)) in positions.iter().zip(masses).enumerate() {
                    let dx = xi - xj;
                    let r2 = dx.length_squared();
                    if j == i || (r2 == 0.0 && support == 0.0) {
                        continue;
                    }
                    let (gf, phi) = softened_interaction(mj, r2, support);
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
        let (acc, pot) = work.time(Module::Gravity, |_| self.evaluate(positions, masses));
        for i in 0..positions.len() {
            acceleration[i] += acc[i];
            potential[i] += pot[i];
        }
        let n = positions.len() as u64;
        work.count(Counter::GravityInteractions, n * n.saturating_sub(1));
        Ok(())
    }

    fn softening_length(&self) -> f64 {
        self.softening
    }
}
