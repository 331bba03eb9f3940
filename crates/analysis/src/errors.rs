//! Error measures shared by the tests, the validation suite and the accuracy/cost study.

use glam::DVec3;

/// Percentiles of a set of relative errors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErrorPercentiles {
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Maximum.
    pub max: f64,
}

impl ErrorPercentiles {
    /// Percentiles (nearest rank) of `errors`; all zero for an empty set.
    pub fn of(mut errors: Vec<f64>) -> Self {
        if errors.is_empty() {
            return Self { p50: 0.0, p90: 0.0, p99: 0.0, max: 0.0 };
        }
        errors.sort_by(f64::total_cmp);
        let at = |q: f64| errors[((q * errors.len() as f64).ceil() as usize).clamp(1, errors.len()) - 1];
        Self { p50: at(0.5), p90: at(0.9), p99: at(0.99), max: *errors.last().unwrap() }
    }
}

/// Relative force errors `|a − a_exact| / |a_exact|` per particle, as percentiles.
pub fn relative_force_errors(approx: &[DVec3], exact: &[DVec3]) -> ErrorPercentiles {
    assert_eq!(approx.len(), exact.len());
    ErrorPercentiles::of(
        approx.iter().zip(exact).map(|(a, e)| (*a - *e).length() / e.length().max(f64::MIN_POSITIVE)).collect(),
    )
}
