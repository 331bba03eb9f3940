//! # treesph-problems
//!
//! One folder per test problem, each holding everything about it: its initial-condition
//! parameters (the scene's `initial_conditions` of that `type`) and generator, its truth (an
//! analytic solution, a reference profile or an equilibrium), its measure against that truth,
//! its run at one resolution, its resolution ladder for `treesph validate`, and its scene
//! (`problems/<folder>/scene.json`). A few folders are set-ups without a ladder
//! (Boss–Bodenheimer, a snapshot file).
//!
//! Adding a problem touches its folder and its line below, nothing else: the line makes the
//! folder a module, adds its initial-condition types to the scene's [`InitialConditionsSpec`]
//! (so the driver builds them and `treesph scene --explain` lists them) and its ladder to
//! [`PROBLEMS`] (so `treesph validate` runs it).
//!
//! This crate sits below the driver: it must not know about the scene's other blocks, the
//! solvers or the run loop. Runs go through the [`suite::Runner`] trait, which
//! treesph-validation implements with the driver.
#![warn(missing_docs)]

mod registry;
pub mod suite;

pub use registry::{count, Context, InitialConditionsType};
pub use suite::{Finished, ProblemResult, RunRequest, Runner, ValidateOptions};
pub use treesph_ics::{InitialConditions, LatticeKind};

registry::registry! {
    /// Sod shock tube in 3D against the exact Riemann solution.
    sod(SodTube) => ladder,
    /// The Sod tube in one dimension (GANDALF's bar).
    sod_1d() => ladder,
    /// Sedov–Taylor blast against the similarity solution.
    sedov(SedovBlast) => ladder,
    /// The Sedov blast in two dimensions (GANDALF's set-up).
    sedov_2d() => ladder,
    /// Noh implosion against its exact solution.
    noh(NohImplosion) => ladder,
    /// Gresho–Chan vortex: a stationary rotation.
    gresho(GreshoVortex) => ladder,
    /// Kelvin–Helmholtz instability of a smooth shear layer.
    kelvin_helmholtz(KelvinHelmholtz) => ladder,
    /// Pressure-free collapse of a uniform sphere.
    cold_collapse(UniformSphere) => ladder,
    /// Plummer sphere in equilibrium (gravity only).
    plummer(Plummer) => ladder,
    /// n = 1 polytrope in hydrostatic equilibrium.
    polytrope(PolytropeN1) => ladder,
    /// Evrard's adiabatic collapse against the 1D PPM solution.
    evrard(EvrardLattice, EvrardRandom) => ladder,
    /// Gas in hydrostatic equilibrium inside a live collisionless halo.
    gas_in_live_halo(GasInPlummerHalo) => ladder,
    /// Boss & Bodenheimer's rotating, perturbed cloud (fragmentation).
    boss_bodenheimer(BossBodenheimer),
    /// Particles read from a snapshot file.
    snapshot_file(GadgetFile),
}

/// Why a set-up or a validation run could not be made.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A scene field is out of range or contradicts another.
    #[error("scene field {0}")]
    Field(#[from] treesph_core::FieldError),
    /// A file could not be read or written.
    #[error(transparent)]
    File(#[from] treesph_io::IoError),
    /// A figure could not be drawn.
    #[error(transparent)]
    Plot(#[from] treesph_plots::PlotError),
    /// The runner's own error (the driver's, when treesph-validation runs the problem).
    #[error(transparent)]
    Run(Box<dyn std::error::Error + Send + Sync>),
}

/// Defaults shared by the set-ups' serde attributes.
pub(crate) mod defaults {
    pub(crate) fn one() -> f64 {
        1.0
    }
    pub(crate) fn seed() -> u64 {
        1
    }
    pub(crate) fn yes() -> bool {
        true
    }
    pub(crate) fn glass() -> treesph_ics::LatticeKind {
        treesph_ics::LatticeKind::Glass
    }
}

/// Every scene file shipped with the repository under `root` (the workspace root): each
/// problem folder's `problems/<folder>/*.json` and the other example scenes in `scenes/`,
/// sorted by path.
pub fn scene_files(root: &std::path::Path) -> std::io::Result<Vec<std::path::PathBuf>> {
    let mut files = Vec::new();
    let mut folders = vec![root.join("scenes")];
    for entry in std::fs::read_dir(root.join("problems"))? {
        let path = entry?.path();
        if path.is_dir() {
            folders.push(path);
        }
    }
    for folder in folders {
        for entry in std::fs::read_dir(folder)? {
            let path = entry?.path();
            if path.extension().is_some_and(|e| e == "json") {
                files.push(path);
            }
        }
    }
    files.sort();
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_registered_ladder_has_its_folder_and_a_scene_with_initial_conditions() {
        // The registry line names the folder; the ladder runs the folder's scene.json. A line
        // without its folder, or a scene whose set-up no registered type parses, fails here.
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        assert!(PROBLEMS.len() >= 12, "{} ladders", PROBLEMS.len());
        for (name, _) in PROBLEMS {
            let path = root.join(name).join("scene.json");
            let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            let ic = suite::initial_conditions_of(&text);
            let context = Context { hydro: true, dimensions: 3, gamma: 5.0 / 3.0, potential_energy: &|_| Ok(0.0) };
            let (gas, other) = ic.as_type().estimated_particles(&context).unwrap();
            assert!(gas + other >= 1.0, "{name}: its scene makes no particles");
        }
    }
}
