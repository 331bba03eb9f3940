//! # treesph-validation
//!
//! Owns the long checks that are not unit tests: the test problems as runs ([`problems`]: one
//! function per problem that runs its scene at one resolution and measures it against the
//! truth), the validation suite behind `treesph validate` ([`suite`]: resolution ladders,
//! convergence orders, figures and the summary) and the accuracy/cost study behind
//! `treesph cost` ([`cost`]). The CI bars in `tests/` call [`problems`] at their smallest
//! resolution.
//!
//! It drives simulations through treesph-driver and measures them with treesph-analysis; no
//! physics crate depends on it.
#![warn(missing_docs)]

pub mod cost;
pub mod problems;
pub mod suite;
