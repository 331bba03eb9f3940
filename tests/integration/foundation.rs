//! The foundation the time-bin, sink and distributed-run work stands on: particle kinds in one
//! store, solvers that compute for a given set of targets, module-owned timesteps.

use glam::DVec3;
use rand::{rngs::StdRng, seq::SliceRandom, SeedableRng};
use treesph::core::{ForceModel, Kind, Particles, Targets};
use treesph::ics::plummer_sphere;
use treesph::problems::evrard::evrard_lattice;
use treesph::snapshot::{self, Precision};
use treesph::{Scene, Simulation};

/// GADGET's 1472-particle Evrard gas sphere inside 2000 collisionless particles (a Plummer
/// sphere of 0.5 the gas mass): every kind of work at once.
fn mixed_simulation() -> Simulation {
    mixed_simulation_with(|_| {})
}

/// [`mixed_simulation`] with the scene changed by `change` first.
fn mixed_simulation_with(change: impl FnOnce(&mut Scene)) -> Simulation {
    let mut scene =
        Scene::from_json(include_str!("../../problems/evrard/scene_gadget_1472.json"), "evrard_gadget_1472.json")
            .unwrap();
    change(&mut scene);
    let halo = plummer_sphere(2000, 0.5, 0.5, 7);
    let ic = evrard_lattice(14).with_collisionless(halo);
    let mut sim = Simulation::with_initial_conditions(scene, ic).unwrap();
    sim.start().unwrap();
    sim
}

#[test]
fn forces_for_a_random_half_are_bit_identical_to_the_full_evaluation_and_the_rest_untouched() {
    // A target's result may depend only on the sources, never on which other particles are
    // targets: this is what lets individual time steps evaluate the active particles alone.
    // Sources are every particle's position and mass (gravity) and the gas neighbours' fields
    // as they stand (hydro: non-target neighbours are not re-solved, as in GADGET and SWIFT,
    // where inactive neighbours are drifted, not recomputed). So the half evaluation starts
    // from the pre-evaluation state with the non-targets' fields set to what the full
    // evaluation gives them; then every target must come out bit for bit as in the full
    // evaluation, and every non-target exactly as it went in.
    //
    // That holds when both evaluations take the same force loop: the full one would otherwise
    // visit each pair once (`hydro.pairs_once`), whose sums differ from the gather loop's in
    // the rounding of their order (bounded in treesph-hydro's tests), so it is switched off.
    let mut sim = mixed_simulation_with(|scene| scene.hydro.as_mut().unwrap().pairs_once = false);
    let before = sim.particles.clone();
    let n = before.len();
    assert_eq!(before.counts(), [1472, 2000, 0]);

    let mut full = before.clone();
    sim.physics.evaluate(&mut full, Targets::All, &mut sim.work).unwrap();

    let mut all: Vec<u32> = (0..n as u32).collect();
    all.shuffle(&mut StdRng::seed_from_u64(11));
    let mut half: Vec<u32> = all[..n / 2].to_vec();
    half.sort_unstable();
    let is_target = |i: usize| half.binary_search(&(i as u32)).is_ok();
    assert!(half.iter().any(|&i| (i as usize) < 1472) && half.iter().any(|&i| (i as usize) >= 1472));

    // Pre-evaluation state for the targets; the full evaluation's fields for the others, plus
    // a sentinel in their outputs that an evaluation touching them would overwrite.
    let mut partial = before.clone();
    let sentinel = DVec3::splat(12345.0);
    {
        let (pg, fg) = (partial.gas.as_mut().unwrap(), full.gas.as_ref().unwrap());
        for j in (0..1472).filter(|&j| !is_target(j)) {
            copy_gas(pg, fg, j);
            pg.acceleration[j] = sentinel;
        }
        let g = partial.gravity.as_mut().unwrap();
        for j in (0..n).filter(|&j| !is_target(j)) {
            partial.accelerations[j] = sentinel;
            g.potential[j] = 12345.0;
        }
    }
    sim.physics.evaluate(&mut partial, Targets::Only(&half), &mut sim.work).unwrap();

    let (pg, fg) = (partial.gas.as_ref().unwrap(), full.gas.as_ref().unwrap());
    let (pgrav, fgrav) = (partial.gravity.as_ref().unwrap(), full.gravity.as_ref().unwrap());
    for i in 0..n {
        if is_target(i) {
            assert_eq!(partial.accelerations[i], full.accelerations[i], "target {i}: total acceleration");
            assert_eq!(pgrav.acceleration[i], fgrav.acceleration[i], "target {i}: gravity");
            assert_eq!(pgrav.potential[i], fgrav.potential[i], "target {i}: potential");
            if i < 1472 {
                assert_eq!(pg.density[i], fg.density[i], "target {i}: density");
                assert_eq!(pg.smoothing_length[i], fg.smoothing_length[i], "target {i}: h");
                assert_eq!(pg.acceleration[i], fg.acceleration[i], "target {i}: hydro acceleration");
                assert_eq!(pg.internal_energy_rate[i], fg.internal_energy_rate[i], "target {i}: du/dt");
                assert_eq!(pg.max_signal_velocity[i], fg.max_signal_velocity[i], "target {i}: v_sig");
            }
        } else {
            assert_eq!(partial.accelerations[i], sentinel, "non-target {i} was written");
            assert_eq!(pgrav.potential[i], 12345.0, "non-target {i}: potential was written");
            if i < 1472 {
                assert_eq!(pg.acceleration[i], sentinel, "non-target {i}: hydro acceleration was written");
                assert_eq!(pg.density[i], fg.density[i]);
            }
        }
    }
    // The half evaluation did about half the hydro and gravity work (a real saving, not a
    // filter applied after a full evaluation).
}

fn copy_gas(to: &mut treesph::core::GasFields, from: &treesph::core::GasFields, j: usize) {
    to.density[j] = from.density[j];
    to.smoothing_length[j] = from.smoothing_length[j];
    to.pressure[j] = from.pressure[j];
    to.sound_speed[j] = from.sound_speed[j];
    to.grad_h_factor[j] = from.grad_h_factor[j];
    to.velocity_divergence[j] = from.velocity_divergence[j];
    to.velocity_curl[j] = from.velocity_curl[j];
    to.balsara[j] = from.balsara[j];
    to.viscosity_alpha[j] = from.viscosity_alpha[j];
    to.max_signal_velocity[j] = from.max_signal_velocity[j];
    to.internal_energy_rate[j] = from.internal_energy_rate[j];
    to.neighbour_count[j] = from.neighbour_count[j];
}

#[test]
fn a_half_evaluation_does_half_the_work() {
    // Work counters are exact: targets-only evaluation must not compute the others and throw
    // the result away.
    let mut sim = mixed_simulation();
    let n = sim.particles.len();
    let half: Vec<u32> = (0..n as u32).step_by(2).collect();
    let mut full = sim.particles.clone();
    let mut work_full = treesph::core::WorkLog::new();
    sim.physics.evaluate(&mut full, Targets::All, &mut work_full).unwrap();
    let mut partial = sim.particles.clone();
    let mut work_half = treesph::core::WorkLog::new();
    sim.physics.evaluate(&mut partial, Targets::Only(&half), &mut work_half).unwrap();
    use treesph::core::Counter::*;
    for counter in [GravityInteractions, HydroPairs] {
        let (f, h) = (work_full.get(counter) as f64, work_half.get(counter) as f64);
        eprintln!("{}: full {f}, half {h}", counter.name());
        assert!((0.4..0.6).contains(&(h / f)), "{}: half {h} vs full {f}", counter.name());
    }
    // Neighbour searches count tree walks: one per group of nearby targets (shared walks) in
    // the density loop and in the force loop (per cell when every particle is a target), and
    // every group keeps a target when every other particle is one, so they do not halve. Every
    // other particle spreads a group of 16 targets over twice the space, so the rule that ends a
    // group where its box outgrows its reach cuts a few more groups (190 against 184 here);
    // walks per target would far exceed the bound.
    let (f, h) = (work_full.get(NeighbourSearches), work_half.get(NeighbourSearches));
    assert!(h > 0 && (h as f64) <= 1.1 * f as f64, "neighbour searches: half {h} vs full {f}");
}

#[test]
fn hydro_acts_on_gas_only_and_gravity_on_every_kind() {
    let sim = mixed_simulation();
    let p = &sim.particles;
    let gas = p.gas.as_ref().unwrap();
    assert_eq!(gas.len(), p.count(Kind::Gas));
    // Collisionless particles feel gravity only: total = gravitational acceleration, exactly.
    let g = p.gravity.as_ref().unwrap();
    for i in p.range(Kind::Collisionless) {
        assert_eq!(p.accelerations[i], g.acceleration[i]);
        assert!(g.acceleration[i].length() > 0.0);
    }
    // Gas feels both, and the halo's gravity reaches it: the gas acceleration differs from a
    // gas-only run's.
    let gas_only = {
        let scene =
            Scene::from_json(include_str!("../../problems/evrard/scene_gadget_1472.json"), "evrard_gadget_1472.json")
                .unwrap();
        let mut s = Simulation::with_initial_conditions(scene, evrard_lattice(14)).unwrap();
        s.start().unwrap();
        s.particles
    };
    let mean_g = |q: &Particles| {
        q.range(Kind::Gas).map(|i| q.gravity.as_ref().unwrap().acceleration[i].length()).sum::<f64>() / 1472.0
    };
    assert!(mean_g(p) > 1.05 * mean_g(&gas_only), "{} vs {}", mean_g(p), mean_g(&gas_only));
    // Kinds stay in their blocks through steps (Morton reordering each step) and the ids of
    // each kind are the ones it started with.
    let mut sim = sim;
    sim.advance_to(0.02, &mut |_| {}).unwrap();
    let p = &sim.particles;
    assert_eq!(p.counts(), [1472, 2000, 0]);
    let mut gas_ids: Vec<u64> = p.ids[p.range(Kind::Gas)].to_vec();
    gas_ids.sort_unstable();
    assert_eq!(gas_ids, (0..1472).collect::<Vec<u64>>());
}

/// The mixed store with its last three collisionless particles made sinks of the given
/// accretion radii (rebuilt with kinds [gas, collisionless − 3, 3]).
fn with_three_sinks(p: &Particles, accretion_radius: Vec<f64>) -> Particles {
    let counts = p.counts();
    let mut q = Particles::with_kinds(
        p.positions.clone(),
        p.velocities.clone(),
        p.masses.clone(),
        [counts[0], counts[1] - 3, 3],
    );
    q.ids = p.ids.clone();
    q.gas = p.gas.clone();
    q.sinks = Some(treesph::core::SinkFields::new(accretion_radius));
    q
}

#[test]
fn gadget_files_with_gas_collisionless_and_sink_particles_round_trip() {
    // Types 0, 1 and 5 are written in one file, read back as initial conditions with the same
    // kinds, and every field survives (float64 snapshot: exactly).
    let mut sim = mixed_simulation();
    let q = with_three_sinks(&sim.particles, vec![0.01; 3]);
    let dir = std::env::temp_dir().join(format!("treesph-mixed-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("mixed.gadget");
    snapshot::write(&path, &q, 0.5, "cubic_spline", Precision::Double).unwrap();
    let snap = snapshot::read(&path).unwrap();
    assert_eq!(snap.counts, [1472, 1997, 0, 0, 0, 3]);
    assert_eq!(snap.kind_counts(), [1472, 1997, 3]);
    assert_eq!(snap.ids, q.ids);
    assert_eq!(snap.positions, q.positions);
    assert_eq!(snap.masses, q.masses);
    let (u, _, hsml) = snap.gas.clone().unwrap();
    assert_eq!(u, q.gas.as_ref().unwrap().internal_energy);
    assert_eq!(hsml, q.gas.as_ref().unwrap().smoothing_length);

    let mut scene = sim.scene.clone();
    scene.initial_conditions =
        treesph::scene::InitialConditionsSpec::GadgetFile(treesph::problems::snapshot_file::GadgetFile {
            path: path.clone(),
        });
    scene.end_time = 0.01;
    let loaded = Simulation::from_scene(scene).unwrap();
    assert_eq!(loaded.particles.counts(), [1472, 1997, 3]);
    assert_eq!(loaded.particles.sinks.as_ref().unwrap().len(), 3);
    let mut masses: Vec<u64> = loaded.particles.masses.iter().map(|m| m.to_bits()).collect();
    let mut expected: Vec<u64> = q.masses.iter().map(|m| m.to_bits()).collect();
    masses.sort_unstable();
    expected.sort_unstable();
    assert_eq!(masses, expected);
    // And back out again: the same counts per type.
    sim.particles = loaded.particles;
    let again = dir.join("again.gadget");
    snapshot::write(&again, &sim.particles, 0.5, "cubic_spline", Precision::Double).unwrap();
    assert_eq!(snapshot::read(&again).unwrap().counts, [1472, 1997, 0, 0, 0, 3]);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn hdf5_files_with_gas_collisionless_and_sink_particles_read_back_bit_for_bit() {
    // The HDF5 snapshot (GADGET-4 / SWIFT layout) at float64 holds every particle of every
    // kind exactly: PartType0 gas, PartType1 the halo, PartType5 sinks with their accretion
    // radii, accreted mass and spin. Read back, each field is bit-identical; loaded as initial
    // conditions, the run has the same kinds and masses.
    let mut sim = mixed_simulation();
    let q = with_three_sinks(&sim.particles, vec![0.01, 0.02, 0.03]);
    sim.particles = q.clone();
    sim.scene.output.snapshot_precision = Precision::Double;
    let dir = std::env::temp_dir().join(format!("treesph-mixed-hdf5-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("mixed.hdf5");
    sim.write_snapshot(&path, treesph::io::SnapshotFormat::Hdf5).unwrap();
    let snap = treesph::io::read(&path).unwrap();
    assert_eq!(snap.counts, [1472, 1997, 0, 0, 0, 3]);
    assert_eq!(snap.time, sim.time);
    assert_eq!(snap.ids, q.ids);
    assert_eq!(snap.positions, q.positions);
    assert_eq!(snap.velocities, q.velocities);
    assert_eq!(snap.masses, q.masses);
    let gas = q.gas.as_ref().unwrap();
    let (u, rho, h) = snap.gas.clone().unwrap();
    assert_eq!((u, rho, h), (gas.internal_energy.clone(), gas.density.clone(), gas.smoothing_length.clone()));
    assert_eq!(snap.sink_accretion_radius, vec![0.01, 0.02, 0.03]);
    assert_eq!(snap.domain(), q.domain);
    assert_eq!(treesph::io::read_counts(&path).unwrap(), [1472, 1997, 3]);

    let mut scene = sim.scene.clone();
    scene.initial_conditions =
        treesph::scene::InitialConditionsSpec::GadgetFile(treesph::problems::snapshot_file::GadgetFile {
            path: path.clone(),
        });
    let loaded = Simulation::from_scene(scene).unwrap();
    assert_eq!(loaded.particles.counts(), [1472, 1997, 3]);
    assert_eq!(loaded.particles.sinks.as_ref().unwrap().accretion_radius.len(), 3);
    let mut radii = loaded.particles.sinks.as_ref().unwrap().accretion_radius.clone();
    radii.sort_by(f64::total_cmp);
    assert_eq!(radii, vec![0.01, 0.02, 0.03]);
    std::fs::remove_dir_all(&dir).ok();
}
