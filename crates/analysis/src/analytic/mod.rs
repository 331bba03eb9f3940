//! Analytic truths for the validation suite, written from the equations (each with its own
//! tests against published numbers).

pub mod equilibria;
pub mod riemann;
pub mod sedov;
