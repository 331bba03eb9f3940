//! # treesph-validation
//!
//! Owns the long checks that are not unit tests, run with the driver: the test problems'
//! runs through [`problems::DriverRunner`] (the problems themselves, with their truths,
//! measures and ladders, are the folders of treesph-problems), the validation suite behind
//! `treesph validate` ([`suite`]) and the accuracy/cost study behind `treesph cost`
//! ([`cost`]). The CI bars in `tests/` run the problems through the same runner at their
//! smallest resolution.
//!
//! No physics crate depends on it.
#![warn(missing_docs)]

pub mod cost;
pub mod problems;

/// `treesph validate`: every registered problem's ladder, run with the driver.
pub mod suite {
    use treesph_driver::Result;
    pub use treesph_problems::suite::{default_out_dir, runs_per_problem, ProblemResult, Row, ValidateOptions};
    pub use treesph_problems::PROBLEMS;

    /// Runs the whole suite (or `options.only`); `progress` receives a message before each
    /// run. Writes each problem's results and the summary.
    pub fn run(options: &ValidateOptions, progress: &mut dyn FnMut(&str)) -> Result<Vec<ProblemResult>> {
        Ok(treesph_problems::suite::run(options, &crate::problems::DriverRunner::new(), progress)?)
    }
}
