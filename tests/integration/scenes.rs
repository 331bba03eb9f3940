//! Scenes simulate only what they call for; solvers swap behind the traits; every scene runs.

use treesph::core::{Counter, Module};
use treesph::scene::InitialConditionsSpec as Ic;
use treesph::{Scene, Simulation};

/// A problem folder's scene (`problems/<name>/scene.json`), or an example scene
/// (`scenes/<name>.json`).
fn scene_file(name: &str) -> Scene {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let folder = root.join("problems").join(name).join("scene.json");
    let path = if folder.exists() { folder } else { root.join("scenes").join(format!("{name}.json")) };
    Scene::from_file(&path).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// Shrinks a scene for a quick test: fewer particles (or coarser spacing) and a short run.
fn shrink(mut scene: Scene, end_time: f64) -> Scene {
    match &mut scene.initial_conditions {
        Ic::EvrardLattice(treesph::problems::evrard::EvrardLattice { particles })
        | Ic::EvrardRandom(treesph::problems::evrard::EvrardRandom { particles, .. })
        | Ic::Plummer(treesph::problems::plummer::Plummer { particles, .. })
        | Ic::UniformSphere(treesph::problems::cold_collapse::UniformSphere { particles, .. })
        | Ic::PolytropeN1(treesph::problems::polytrope::PolytropeN1 { particles, .. })
        | Ic::BossBodenheimer(treesph::problems::boss_bodenheimer::BossBodenheimer { particles, .. }) => {
            *particles = (*particles).min(1500)
        }
        // Coarser spacing means larger kernels: periodic widths grow with it so that every
        // support stays below half the box (the density solve errors otherwise).
        Ic::SodTube(treesph::problems::sod::SodTube { spacing, width, .. }) => {
            *spacing = spacing.max(0.02);
            *width = width.max(20.0 * *spacing);
        }
        Ic::SedovBlast(treesph::problems::sedov::SedovBlast { spacing, .. }) => *spacing = spacing.max(1.0 / 20.0),
        Ic::GreshoVortex(treesph::problems::gresho::GreshoVortex { spacing, depth, .. })
        | Ic::KelvinHelmholtz(treesph::problems::kelvin_helmholtz::KelvinHelmholtz { spacing, depth, .. }) => {
            *spacing = spacing.max(1.0 / 20.0);
            *depth = depth.max(10.0 * *spacing);
        }
        Ic::NohImplosion(treesph::problems::noh::NohImplosion { spacing, radius, .. }) => {
            *spacing = spacing.max(*radius / 10.0)
        }
        Ic::GasInPlummerHalo(treesph::problems::gas_in_live_halo::GasInPlummerHalo {
            gas_particles,
            halo_particles,
            ..
        }) => {
            *gas_particles = (*gas_particles).min(500);
            *halo_particles = (*halo_particles).min(1000);
        }
        Ic::GadgetFile(treesph::problems::snapshot_file::GadgetFile { .. }) => {}
    }
    scene.end_time = end_time;
    scene.output.snapshot_times.clear();
    scene.output.profile_time = None;
    scene.output.column_density = None;
    scene
}

fn run(scene: Scene) -> Simulation {
    let t = scene.end_time;
    let mut sim = Simulation::from_scene(scene).unwrap();
    sim.advance_to(t, &mut |_| {}).unwrap();
    sim
}

#[test]
fn every_scene_file_parses_and_runs() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let files = treesph::problems::scene_files(root).unwrap();
    assert!(files.len() >= 19, "shipped scenes: {files:?}");
    for path in files {
        let name = path.strip_prefix(root).unwrap().display().to_string();
        let scene = Scene::from_file(&path).unwrap_or_else(|e| panic!("{name}: {e}"));
        let sim = run(shrink(scene, 0.003));
        assert!(sim.step >= 1, "{name}: no step taken");
        let d = sim.diagnostics.last().unwrap();
        assert!(d.total.is_finite() && d.kinetic >= 0.0, "{name}: diagnostics {d:?}");
    }
}

/// The committed runs' scenes under `validation/` (too large to run here) must stay readable by
/// the current scene format, so that each run can be repeated with the command its README gives.
#[test]
fn every_validation_scene_still_parses() {
    fn walk(dir: &std::path::Path, files: &mut Vec<std::path::PathBuf>) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                walk(&path, files);
            } else if path.extension().is_some_and(|e| e == "json") {
                files.push(path);
            }
        }
    }
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    walk(&root.join("validation"), &mut files);
    assert!(files.len() >= 15, "validation scenes: {files:?}");
    for path in files {
        let scene = Scene::from_file(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        scene.validate().unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    }
}

#[test]
fn gravity_only_scene_allocates_no_gas_and_searches_no_neighbours() {
    let sim = run(shrink(scene_file("plummer"), 0.05));
    assert!(sim.particles.gas.is_none());
    assert_eq!(sim.work.get(Counter::GasAllocations), 0);
    assert_eq!(sim.work.get(Counter::NeighbourSearches), 0);
    assert_eq!(sim.work.get(Counter::HydroPairs), 0);
    assert_eq!(sim.work.elapsed(Module::Density), std::time::Duration::ZERO);
    assert!(sim.work.get(Counter::MultipoleNodes) > 0 && sim.work.get(Counter::GravityInteractions) > 0);
}

#[test]
fn hydro_only_scene_computes_no_multipoles() {
    let sim = run(shrink(scene_file("sod"), 0.01));
    assert!(sim.particles.gravity.is_none());
    assert_eq!(sim.work.get(Counter::MultipoleNodes), 0);
    assert_eq!(sim.work.get(Counter::GravityInteractions), 0);
    assert_eq!(sim.work.elapsed(Module::Gravity), std::time::Duration::ZERO);
    assert!(sim.work.get(Counter::NeighbourSearches) > 0 && sim.work.get(Counter::HydroPairs) > 0);
}

#[test]
fn external_potential_with_hydro_builds_no_gravity_tree() {
    let sim = run(shrink(scene_file("gas_in_external_potential"), 0.05));
    assert_eq!(sim.work.get(Counter::MultipoleNodes), 0);
    assert_eq!(sim.work.get(Counter::GravityInteractions), 0);
    // One (neighbour-only) tree per force evaluation: the hydro's, none for gravity.
    let evaluations = sim.step + 1;
    assert_eq!(sim.work.get(Counter::TreeBuilds), evaluations);
    assert_eq!(sim.work.get(Counter::ExternalPotentialEvaluations), evaluations * sim.particles.len() as u64);
}

#[test]
fn barnes_hut_and_direct_summation_agree_to_the_tree_accuracy() {
    // Quadrupole BH at θ = 0.5 has force errors ~5e-4 (median): over a short collapse the
    // energies of the two runs differ by about that fraction of |W| (measured 1.5e-4 |E₀|).
    // Bar: 6e-4 |E₀| (4× margin); the energies themselves change by > 10 % of |E₀| over the
    // run (asserted), so agreement is not trivial.
    let mut scene = shrink(scene_file("cold_collapse"), 0.6);
    scene.gravity.as_mut().unwrap().opening = treesph::gravity::Opening::Geometric { theta: 0.5 };
    let tree = run(scene.clone());
    let mut direct_scene = scene;
    let g = direct_scene.gravity.as_mut().unwrap();
    g.solver = treesph::gravity::SolverKind::Direct;
    g.opening = Default::default();
    let direct = run(direct_scene);
    let (a, b) = (tree.diagnostics.last().unwrap(), direct.diagnostics.last().unwrap());
    let e0 = tree.diagnostics[0].total.abs();
    assert!((a.kinetic - tree.diagnostics[0].kinetic).abs() > 0.1 * e0, "the sphere must have collapsed noticeably");
    for (x, y, what) in [(a.kinetic, b.kinetic, "K"), (a.potential, b.potential, "W"), (a.thermal, b.thermal, "U")] {
        eprintln!("{what}: tree {x} direct {y} difference / E0 = {:.2e}", (x - y).abs() / e0);
        assert!((x - y).abs() < 6e-4 * e0, "{what}: tree {x} vs direct {y}");
    }
}

#[test]
fn grad_h_and_classic_schemes_agree_on_the_sod_tube() {
    // Both discretise the same equations; at this resolution their density profiles differ by
    // about 1 % of the mean density (measured 0.78 %; classic SPH differs mostly at the
    // contact), far less than the factor-8 jump they resolve. Bar: mean |Δρ| over 40 bins
    // < 2.5 % of mean ρ.
    let mut scene = shrink(scene_file("sod"), 0.1);
    // Cubic spline / 50: support 2.3 light spacings = 0.092, below half the 0.2 width.
    scene.initial_conditions =
        Ic::SodTube(treesph::problems::sod::SodTube { spacing: 0.02, width: 0.2, lattice: Default::default() });
    let hydro = scene.hydro.as_mut().unwrap();
    hydro.kernel = treesph::kernels::KernelKind::CubicSpline;
    hydro.neighbours = Some(50.0);
    let profile = |scheme: treesph::hydro::SchemeKind| {
        let mut s = scene.clone();
        s.hydro.as_mut().unwrap().scheme = scheme;
        let sim = run(s);
        let gas = sim.particles.gas.as_ref().unwrap();
        let mut bins = vec![(0.0, 0usize); 40];
        for (p, rho) in sim.particles.positions.iter().zip(&gas.density) {
            let k = (((p.x + 0.5) / 2.0 * 40.0) as usize).min(39);
            bins[k].0 += rho;
            bins[k].1 += 1;
        }
        bins.iter().map(|(s, n)| s / (*n).max(1) as f64).collect::<Vec<_>>()
    };
    let (a, b) = (profile(treesph::hydro::SchemeKind::GradH), profile(treesph::hydro::SchemeKind::Classic));
    let mean = a.iter().sum::<f64>() / a.len() as f64;
    let diff = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).sum::<f64>() / a.len() as f64;
    eprintln!("grad-h vs classic: mean |Δρ| / mean ρ = {:.3e}", diff / mean);
    assert!(diff < 0.025 * mean, "mean |Δρ| = {diff} vs mean ρ = {mean}");
}
