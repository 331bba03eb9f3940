//! Individual (hierarchical) time steps against conservation laws, with and without the
//! Saitoh & Makino (2009) limiter.

use treesph::core::DVec3;
use treesph::integrators::TimestepMode;
use treesph::problems::{plummer, sedov};
use treesph::scene::InitialConditionsSpec;
use treesph::validation as v;
use treesph::{Scene, Simulation};

/// Largest |E − E₀|/|E₀| and |Σ m v| over the recorded (synchronised) rows.
fn conservation(sim: &Simulation) -> (f64, f64) {
    let e0 = sim.diagnostics[0].total;
    let energy = sim.diagnostics.iter().map(|d| ((d.total - e0) / e0).abs()).fold(0.0, f64::max);
    let momentum = sim.diagnostics.iter().map(|d| d.momentum.length()).fold(0.0, f64::max);
    (energy, momentum)
}

/// Phantom's Sedov test (`test_sedov.F90`): 16³ cubic lattice, E = 1, t = 0.1, the largest
/// step the whole run (its `dtmax = tmax`). Courant 0.025 in our support-radius units is half
/// the step of Phantom's C_cour = 0.1 (its h is half the support, and its signal speed at rest
/// is c where ours is 2c), as in the global-step test.
fn sedov_with(mode: TimestepMode, limiter: bool) -> Simulation {
    sedov_with_rebuilds(mode, limiter, treesph::integrators::TimestepCriteria::default().tree_rebuild_fraction)
}

/// The same, with a given `integrator.tree_rebuild_fraction`.
fn sedov_with_rebuilds(mode: TimestepMode, limiter: bool, tree_rebuild_fraction: f64) -> Simulation {
    v::run_scene(sedov::SCENE, "sedov/scene.json", |s| {
        s.initial_conditions = InitialConditionsSpec::SedovBlast(sedov::SedovBlast {
            spacing: 1.0 / 16.0,
            energy: 1.0,
            background_pressure: 1e-6,
            injection_neighbours: 32,
            lattice: Default::default(),
        });
        s.hydro.as_mut().unwrap().courant = 0.025;
        s.integrator.timesteps = mode;
        s.integrator.max_step = if mode == TimestepMode::Individual { 0.1 } else { 0.01 };
        s.integrator.limiter = limiter;
        s.integrator.tree_rebuild_fraction = tree_rebuild_fraction;
        s.end_time = 0.1;
        s.output.snapshot_times.clear();
    })
    .unwrap()
}

#[test]
fn sedov_with_individual_steps_conserves_energy_like_global_steps_only_with_the_limiter() {
    // Phantom requires |ΔE/E| ≤ 2e-4 of this test at its step with either stepping (its
    // comment: 1.3e-4 needed with individual steps). At its step (our Courant 0.05) our global
    // step measures 6.1e-4, at 0.15 2.1e-3; at half its step, here, 1.80e-4, which must meet
    // Phantom's bar (from 0.05 to 0.025 the error falls 3.4×, the leapfrog's Δt²). Individual
    // steps may not lose more than a quarter of that accuracy: measured 2.13e-4,
    // 1.18× the global run's, in 196 sync points and 3.2e5 particle-updates against 140 steps
    // and 5.8e5; halving the Courant number to 0.0125 gives 5.8e-5 (3.7×, the leapfrog's
    // second order). Without the limiter the error is 0.63: cold particles on steps of up to
    // 0.1 sit unaware in front of the blast. Momentum stays zero by the blast's symmetry, to
    // round-off (1e-12).
    let global = sedov_with(TimestepMode::Global, true);
    let (global_energy, _) = conservation(&global);
    let with = sedov_with(TimestepMode::Individual, true);
    let (energy, momentum) = conservation(&with);
    let updates = with.work.get(treesph::core::Counter::ParticleUpdates);
    let wake_ups = with.work.get(treesph::core::Counter::LimiterWakeUps);
    eprintln!(
        "limiter on: max |dE/E0| = {energy:.3e} (global {global_energy:.3e}), |p| = {momentum:.1e}, {} syncs, {updates} updates, {wake_ups} wake-ups",
        with.step
    );
    assert!(global_energy <= 2e-4, "global step: max |dE/E0| = {global_energy:.3e}");
    assert!(energy <= 1.25 * global_energy, "max |dE/E0| = {energy:.3e} with the limiter");
    assert!(momentum < 1e-12, "|Σ m v| = {momentum:e}");
    assert!(wake_ups > 0, "the limiter never woke a particle");
    assert!(
        updates < global.work.get(treesph::core::Counter::ParticleUpdates) * 2 / 3,
        "individual steps did not save work: {updates} updates in {} syncs",
        with.step
    );
    let (unlimited, _) = conservation(&sedov_with(TimestepMode::Individual, false));
    eprintln!("limiter off: max |dE/E0| = {unlimited:.3e}");
    assert!(
        unlimited > 10.0 * 2e-4,
        "without the limiter the energy error should be far above the bar: {unlimited:.3e}"
    );
}

#[test]
fn a_neighbour_tree_refit_between_rebuilds_gives_the_physics_of_rebuilding_at_every_sync_point() {
    // A refit tree holds exactly the particles' new boxes (`Octree::refit`), so every density
    // and force sum sees the same neighbours as on a new tree, summed in another order: the
    // Sedov run above (hydro only), with the neighbour tree kept until a quarter of the
    // particles were updated, must give the energy of rebuilding at every sync point to
    // round-off amplified over the run (measured: 2.2e-16 of E₀ at most, with 129 builds and 68
    // refits against 197 builds). A wrong box (a lost neighbour) changes the blast's energy by
    // far more than the bar, 1e-12 of E₀ at every row.
    let rebuilt = sedov_with_rebuilds(TimestepMode::Individual, true, 0.0);
    let kept = sedov_with_rebuilds(TimestepMode::Individual, true, 0.25);
    use treesph::core::Counter::{TreeBuilds, TreeRefits};
    let (builds, refits) = (kept.work.get(TreeBuilds), kept.work.get(TreeRefits));
    assert_eq!(rebuilt.work.get(TreeRefits), 0);
    assert!(3 * refits > builds, "the test needs refits to mean anything: {builds} builds, {refits} refits");
    let e0 = rebuilt.diagnostics[0].total.abs();
    assert_eq!(rebuilt.diagnostics.len(), kept.diagnostics.len());
    let largest = rebuilt
        .diagnostics
        .iter()
        .zip(&kept.diagnostics)
        .map(|(a, b)| {
            assert_eq!((a.time, a.updates), (b.time, b.updates), "the two runs must step alike");
            (a.total - b.total).abs() / e0
        })
        .fold(0.0, f64::max);
    eprintln!(
        "{builds} builds and {refits} refits against {} builds: largest |ΔE|/E₀ between the runs {largest:.1e}",
        rebuilt.work.get(TreeBuilds)
    );
    assert!(largest <= 1e-12, "kept trees change the energy by {largest:.1e} of E₀");
}

#[test]
fn individual_steps_do_not_depend_on_the_thread_count() {
    // Active sets are built in particle order, wake-ups are applied in index order, and every
    // parallel loop is gather-only: 1 and 2 threads must agree bit for bit.
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(|| {
            let sim = v::run_scene(sedov::SCENE, "sedov/scene.json", |s| {
                s.initial_conditions = InitialConditionsSpec::SedovBlast(sedov::SedovBlast {
                    spacing: 1.0 / 12.0,
                    energy: 1.0,
                    background_pressure: 1e-6,
                    injection_neighbours: 32,
                    lattice: Default::default(),
                });
                s.integrator.max_step = 0.01;
                s.integrator.timesteps = TimestepMode::Individual;
                // Trees kept and refit between rebuilds, so that refits are covered too.
                s.integrator.tree_rebuild_fraction = 0.25;
                s.end_time = 0.02;
                s.output.snapshot_times.clear();
            })
            .unwrap();
            (
                sim.diagnostics.iter().map(|d| (d.total, d.momentum, d.updates)).collect::<Vec<_>>(),
                sim.particles.positions,
            )
        })
    };
    assert_eq!(run(1), run(2));
}

/// A Plummer sphere of 2,000 particles in N-body units, gravity only (the Plummer scene's tree),
/// softening 0.05, steps up to 0.16.
fn plummer(mode: TimestepMode) -> Simulation {
    v::run_scene(plummer::SCENE, "plummer/scene.json", |s: &mut Scene| {
        if let InitialConditionsSpec::Plummer(plummer::Plummer { particles, .. }) = &mut s.initial_conditions {
            *particles = 2000;
        }
        s.gravity.as_mut().unwrap().softening = 0.05;
        s.integrator.max_step = 0.32;
        s.integrator.timesteps = mode;
        s.output.diagnostics_interval = 0.0;
    })
    .unwrap()
}

#[test]
fn a_plummer_sphere_on_individual_steps_keeps_its_energy_over_ten_crossing_times() {
    // Four bins are occupied (below 0.32 in the outskirts, shortest near the half-mass radius,
    // where |a| peaks; with the per-particle walks, whose forces were less accurate, a largest
    // step of 0.16 gave four, now three). A leapfrog whose steps change with the particle's own
    // acceleration is no longer symplectic: choosing each step from the acceleration at its
    // start makes the error grow slowly (measured 1.04e-3 after ten crossing times; 1.4e-3 with
    // the per-particle walks and a largest step of 0.16; the global step, the minimum over all
    // particles, gives 5.5e-4 with no growth; with fixed per-particle steps the hierarchical
    // scheme's error lies between the two global steps', as it should). The bar, 3e-3, is
    // about three times the measured value: it fails if the drift triples.
    let sim = plummer(TimestepMode::Individual);
    let (energy, _) = conservation(&sim);
    let occupied = sim.timestep_bins.iter().map(|(_, c)| c.iter().filter(|&&n| n > 0).count()).max().unwrap_or(0);
    eprintln!(
        "plummer individual: max |dE/E0| = {energy:.2e}, up to {occupied} bins occupied, {} syncs, {} updates",
        sim.step,
        sim.work.get(treesph::core::Counter::ParticleUpdates)
    );
    assert!(occupied >= 4, "only {occupied} bins occupied: the test needs a spread of steps");
    assert!(energy < 3e-3, "max |dE/E0| = {energy:.2e}");
}

#[test]
fn isothermal_gas_conserves_kinetic_plus_compression_energy() {
    // Gas without an energy equation keeps u fixed, so K + Σ m u is not conserved: a sound
    // wave trades K against compression energy Σ m ∫P/ρ² dρ = Σ m c² ln ρ, which the
    // diagnostics now report as the thermal energy. An isothermal standing wave (c = 1,
    // velocity amplitude 0.05 along x, 16³ lattice in a periodic unit box, no viscosity) over
    // one sound-crossing time: K swings between ~0 and its maximum, while E = K + U must stay
    // flat to the leapfrog's Δt² error. Measured: see the eprintln; the bar, 2 % of K's swing,
    // fails if U were still Σ m u (then E swings by all of K's).
    use treesph::ics::lattice::cubic_lattice;
    use treesph::ics::InitialConditions;
    let n = 16;
    let positions = cubic_lattice(DVec3::splat(-0.5), DVec3::ONE, [n, n, n]);
    let velocities =
        positions.iter().map(|x| DVec3::new(0.05 * (std::f64::consts::TAU * x.x).sin(), 0.0, 0.0)).collect();
    let count = positions.len();
    let ic = InitialConditions {
        masses: vec![1.0 / count as f64; count],
        positions,
        velocities,
        internal_energy: Some(vec![1.5; count]),
        sink_accretion_radius: Vec::new(),
        domain: treesph::core::Domain::periodic_box(DVec3::splat(-0.5), DVec3::ONE, [true; 3]),
    };
    let mut scene = Scene::from_json(sedov::SCENE, "sedov/scene.json").unwrap();
    let hydro = scene.hydro.as_mut().unwrap();
    hydro.eos = treesph::hydro::Eos::Isothermal { sound_speed: 1.0 };
    hydro.viscosity.alpha = 0.0;
    hydro.viscosity.conduction = 0.0;
    scene.integrator.max_step = 0.005;
    scene.end_time = 1.0;
    scene.output.snapshot_times.clear();
    scene.output.diagnostics_interval = 0.0;
    let mut sim = Simulation::with_initial_conditions(scene, ic).unwrap();
    sim.advance_to(1.0, &mut |_| {}).unwrap();
    let k = sim.diagnostics.iter().map(|d| d.kinetic);
    let (k_min, k_max) = k.fold((f64::MAX, f64::MIN), |(a, b), x| (a.min(x), b.max(x)));
    let e0 = sim.diagnostics[0].total;
    let swing = sim.diagnostics.iter().map(|d| (d.total - e0).abs()).fold(0.0, f64::max);
    eprintln!(
        "isothermal wave: K in [{k_min:.3e}, {k_max:.3e}], max |E - E0| = {swing:.3e} ({:.2e} of K's swing)",
        swing / (k_max - k_min)
    );
    assert!(k_max - k_min > 0.5 * k_max, "the wave must trade K for compression energy: K in [{k_min}, {k_max}]");
    assert!(swing < 0.02 * (k_max - k_min), "max |E - E0| = {swing:e} against K's swing {:e}", k_max - k_min);
}

/// Adaptive softening with individual steps (the Evrard lattice, gas softened by h, to
/// t = 0.2): the SPH loops before gravity, the per-particle supports in the tree walk and the
/// correction term keep results bit-identical on 1 and 2 threads.
#[test]
fn adaptive_softening_with_individual_steps_does_not_depend_on_the_thread_count() {
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(|| {
            let mut scene = treesph::Scene::from_json(
                include_str!("../scenes/evrard_adaptive_softening.json"),
                "evrard_adaptive_softening.json",
            )
            .unwrap();
            scene.integrator.timesteps = TimestepMode::Individual;
            scene.end_time = 0.2;
            let mut sim = treesph::Simulation::from_scene(scene).unwrap();
            let dir = std::env::temp_dir().join(format!("treesph-adaptive-threads-{}-{threads}", std::process::id()));
            let summary = sim.run(&dir, &mut |_| {}).unwrap();
            std::fs::remove_dir_all(&dir).ok();
            eprintln!("{threads} threads: max |dE/E0| = {:.2e}", summary.max_energy_error);
            (
                sim.diagnostics.iter().map(|d| (d.total, d.momentum, d.updates)).collect::<Vec<_>>(),
                sim.particles.positions,
            )
        })
    };
    assert_eq!(run(1), run(2));
}
