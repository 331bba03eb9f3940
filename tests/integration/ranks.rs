//! `treesph run` across ranks (`treesph::ranks`), here with ranks as threads; `.ci/run` also
//! runs the same scene under `mpirun`.

use treesph::core::comm::run_on_threads;
use treesph::Scene;

const SCENE: &str = include_str!("../scenes/evrard_ranks.json");
const INDIVIDUAL: &str = include_str!("../scenes/evrard_ranks_individual.json");
const SEDOV: &str = include_str!("../scenes/sedov_16_ranks.json");
const SINKS: &str = include_str!("../scenes/sink_collapse_ranks.json");

type Rows = [treesph::diagnostics::Diagnostics];

/// The largest relative difference of the kinetic, thermal, potential and total energies over
/// two runs' rows, which must have the same steps (or sync points) and particle-updates row by
/// row (integers: compared exactly).
fn worst_energy_difference(a: &Rows, b: &Rows) -> f64 {
    assert_eq!(a.len(), b.len(), "row counts");
    let energies = |d: &treesph::diagnostics::Diagnostics| [d.kinetic, d.thermal, d.potential, d.total];
    let mut worst = 0.0f64;
    for (x, y) in a.iter().zip(b) {
        assert_eq!((x.step, x.updates), (y.step, y.updates), "steps and particle-updates at t = {}", x.time);
        for (p, q) in energies(x).into_iter().zip(energies(y)) {
            worst = worst.max(((p - q) / q).abs());
        }
    }
    worst
}

/// `json` as a scene (named `name`) run on three thread ranks and by the serial driver, into
/// `dir/<label>-three` and `dir/<label>-serial`: the ranks' summaries, the serial simulation,
/// and the largest energy difference of their rows ([`worst_energy_difference`]).
fn on_three_ranks_and_serially(
    json: &serde_json::Value,
    name: &str,
    dir: &std::path::Path,
    label: &str,
) -> (Vec<treesph::ranks::RanksSummary>, treesph::Simulation, f64) {
    let scene = Scene::from_json(&json.to_string(), name).unwrap();
    let three = run_on_threads(3, |comm| {
        treesph::ranks::run_on_ranks(comm, scene.clone(), &dir.join(format!("{label}-three"))).unwrap()
    });
    let mut sim = treesph::Simulation::from_scene(scene).unwrap();
    sim.run(&dir.join(format!("{label}-serial")), &mut |_| {}).unwrap();
    let worst = worst_energy_difference(&sim.diagnostics, &three[0].rows);
    (three, sim, worst)
}

/// A counter's value in a run's `work.txt`.
fn work_counter(file: &std::path::Path, name: &str) -> u64 {
    let text = std::fs::read_to_string(file).unwrap();
    let line = text.lines().find(|l| l.starts_with(name)).unwrap_or_else(|| panic!("no `{name}` in {text}"));
    line.split_whitespace().last().unwrap().parse().unwrap()
}

#[test]
fn a_scene_runs_across_ranks_with_the_serial_drivers_energies_outputs_and_one_snapshot_file_per_rank() {
    // The Evrard lattice (1472) to t = 0.1 on 1 and 3 ranks: the same energy curve to 1e-10
    // (the order of sums differs), energy conserved as on one rank, and a snapshot set of one
    // file per rank that reads back whole. Against the serial driver (`Simulation`), which
    // takes the same steps with the same operations: every row's energies within 1e-12
    // (measured 8e-16 for the final total: only the order of sums differs) and the same
    // particle-updates; the radial profiles at t = 0.05 within 1e-10 (bin means of the same
    // particles, summed per rank); the serial driver's files, with its energy.csv columns and
    // its work table's counters, and its column-density image at t = 0.05 (each rank's
    // projection, summed: the same picture, byte for byte).
    let dir = std::env::temp_dir().join(format!("treesph-ranks-{}", std::process::id()));
    let mut scene = Scene::from_json(SCENE, "evrard_ranks.json").unwrap();
    scene.output.column_density = Some(serde_json::from_str(r#"{"times": [0.05], "extent": 1.0}"#).unwrap());
    let one = treesph::ranks::run_on_ranks(&treesph::core::comm::SingleRank, scene.clone(), &dir.join("one")).unwrap();
    let three =
        run_on_threads(3, |comm| treesph::ranks::run_on_ranks(comm, scene.clone(), &dir.join("three")).unwrap());
    let across = worst_energy_difference(&one.rows, &three[0].rows);
    eprintln!(
        "1 vs 3 ranks: {} rows, energies differ by {across:.1e}; max |dE/E0| {:.2e}",
        one.rows.len(),
        one.max_energy_error
    );
    assert!(across < 1e-10, "energies differ by {across:e}");
    assert!(three.iter().all(|s| s.steps == one.steps && s.particles == 1472 && s.rows == three[0].rows));
    assert!(one.max_energy_error < 1e-3, "max |dE/E0| = {}", one.max_energy_error);
    // One file per rank, read whole from any of them.
    assert_eq!(three[1].snapshots.len(), 1);
    let snapshot = treesph::io::read(&three[1].snapshots[0]).unwrap();
    assert_eq!(snapshot.ids.len(), 1472);
    // The serial driver on the same scene.
    let mut sim = treesph::Simulation::from_scene(scene).unwrap();
    let summary = sim.run(&dir.join("serial"), &mut |_| {}).unwrap();
    let serial = worst_energy_difference(&sim.diagnostics, &one.rows);
    eprintln!("serial driver: {} steps; one rank {} steps; energies differ by {serial:.1e}", sim.step, one.steps);
    assert!(serial < 1e-12, "serial and distributed energies differ by {serial:e}");
    let (a, b) = (summary.profiles.unwrap(), three[2].profiles.clone().unwrap());
    assert_eq!((&a.radius, &a.count), (&b.radius, &b.count), "profile bins");
    let profile = [(&a.density, &b.density), (&a.radial_velocity, &b.radial_velocity), (&a.entropy, &b.entropy)]
        .iter()
        .flat_map(|(x, y)| x.iter().zip(y.iter()).map(|(p, q)| (p - q).abs() / q.abs().max(1e-300)))
        .fold(0.0, f64::max);
    eprintln!("profiles at t = 0.05: {} bins, serial and 3 ranks within {profile:.1e}", a.radius.len());
    assert!(profile < 1e-10, "profiles differ by {profile:e}");
    // The serial driver's files, energy.csv with its columns, work.txt with its counters.
    for file in ["energy.csv", "energy.png", "energy_error.png", "profiles.csv", "profiles_t0.05.png", "work.txt"] {
        assert!(dir.join("three").join(file).is_file(), "{file} missing");
    }
    let image = |d: &str| std::fs::read(dir.join(d).join("column_density_t0.050.png")).unwrap();
    assert!(image("serial") == image("three"), "the column-density images differ");
    let csv = std::fs::read_to_string(dir.join("three/energy.csv")).unwrap();
    assert_eq!(csv.lines().next(), Some(treesph::diagnostics::CSV_HEADER));
    for name in ["particle-updates", "hydro pair interactions"] {
        let (s, d) =
            (work_counter(&dir.join("serial/work.txt"), name), work_counter(&dir.join("three/work.txt"), name));
        eprintln!("{name}: serial {s}, 3 ranks {d}");
        if name == "particle-updates" {
            assert_eq!(s, d);
        } else {
            // The distributed run makes its first evaluation twice, SPH included (the relative
            // opening criterion needs a previous acceleration; the serial driver repeats only
            // the gravity), so it counts one evaluation's pairs more (187,272 here).
            assert!(d >= s, "{name}: serial {s}, 3 ranks {d}");
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_scene_the_distributed_run_cannot_run_is_a_clear_error() {
    let mut scene = Scene::from_json(SCENE, "evrard_ranks.json").unwrap();
    let gravity = scene.gravity.as_mut().unwrap();
    gravity.solver = treesph::gravity::SolverKind::Direct;
    gravity.opening = Default::default();
    let e = treesph::ranks::check_supported(&scene).unwrap_err().to_string();
    assert!(e.contains("gravity.solver") && e.contains("not supported across ranks"), "{e}");
}

#[test]
fn a_run_across_ranks_resumes_from_its_checkpoint_bit_for_bit_and_on_another_rank_count() {
    // The CI scene on 2 ranks, checkpointing after every step, stopped at t = 0.05 (its end
    // time in the run directory's scene.json then raised to 0.1, as if it had been
    // interrupted there), resumed on 2 ranks: energy.csv equals the uninterrupted run's to the
    // bit. Resumed on 3 ranks instead: the same rows within 1e-10.
    let dir = std::env::temp_dir().join(format!("treesph-ranks-resume-{}", std::process::id()));
    let scene = Scene::from_json(SCENE, "evrard_ranks.json").unwrap();
    run_on_threads(2, |comm| treesph::ranks::run_on_ranks(comm, scene.clone(), &dir.join("straight")).unwrap());
    let interrupted = |name: &str| {
        let mut short = scene.clone();
        short.end_time = 0.05;
        short.output.snapshot_times.clear();
        short.output.checkpoint_minutes = 0.0;
        let out = dir.join(name);
        run_on_threads(2, |comm| treesph::ranks::run_on_ranks(comm, short.clone(), &out).unwrap());
        // Raise the end time where the resumed run reads it.
        let mut written = Scene::from_file(&out.join("scene.json")).unwrap();
        written.end_time = 0.1;
        written.output.snapshot_times = scene.output.snapshot_times.clone();
        std::fs::write(out.join("scene.json"), serde_json::to_string(&written).unwrap()).unwrap();
        out
    };
    let same = interrupted("same");
    run_on_threads(2, |comm| treesph::ranks::resume_on_ranks(comm, &same).unwrap());
    let other = interrupted("other");
    run_on_threads(3, |comm| treesph::ranks::resume_on_ranks(comm, &other).unwrap());
    // energy.csv without its last column, the wall time.
    let read = |d: &std::path::Path| -> Vec<String> {
        let text = std::fs::read_to_string(d.join("energy.csv")).unwrap();
        text.lines().map(|l| l.rsplit_once(',').unwrap().0.to_string()).collect()
    };
    let straight = read(&dir.join("straight"));
    assert_eq!(read(&same), straight, "resumed on 2 ranks: energy.csv bit for bit but for the wall time");
    let rows = |lines: &[String]| -> Vec<Vec<f64>> {
        lines.iter().skip(1).map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect()
    };
    let (a, b) = (rows(&straight), rows(&read(&other)));
    assert_eq!(a.len(), b.len());
    // Column 7 is the total energy.
    let worst = a.iter().zip(&b).map(|(x, y)| ((x[7] - y[7]) / y[7]).abs()).fold(0.0, f64::max);
    eprintln!("resumed on 3 ranks: {} rows, totals within {worst:.1e}", a.len());
    assert!(worst < 1e-10);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn individual_time_steps_across_ranks_give_the_serial_drivers_steps_and_energies() {
    // The Evrard lattice (1472) to t = 0.8 on individual steps of at most 0.1 without the
    // limiter, trees built at every sync point: the serial driver, one rank and three ranks take the same sync
    // points and particle-updates (integers: any difference in a particle's bin shows), and
    // every row's energies agree within 1e-12 (only the order of sums differs between the
    // runs, which leaves a relative 1e-15 per evaluation; 1e-12 leaves room for its growth
    // over 60 sync points, while a particle on a wrong bin or a ghost wrongly re-solved
    // moves the energies by far more). The bins spread: more sync points than macro steps, and
    // fewer updates than a global step would take. Particles, identifiers and mass conserved.
    let dir = std::env::temp_dir().join(format!("treesph-ranks-individual-{}", std::process::id()));
    let scene = Scene::from_json(INDIVIDUAL, "evrard_ranks_individual.json").unwrap();
    let one = treesph::ranks::run_on_ranks(&treesph::core::comm::SingleRank, scene.clone(), &dir.join("one")).unwrap();
    let three =
        run_on_threads(3, |comm| treesph::ranks::run_on_ranks(comm, scene.clone(), &dir.join("three")).unwrap());
    let mut sim = treesph::Simulation::from_scene(scene).unwrap();
    sim.run(&dir.join("serial"), &mut |_| {}).unwrap();
    let serial = worst_energy_difference(&sim.diagnostics, &one.rows);
    let across = worst_energy_difference(&one.rows, &three[0].rows);
    let last = one.rows.last().unwrap();
    eprintln!(
        "individual steps: {} sync points in {} macro steps, {} particle-updates (a global step would take {}); \
         serial vs 1 rank {serial:.1e}, 1 vs 3 ranks {across:.1e}; max |dE/E0| {:.2e}",
        last.step,
        one.rows.len() - 1,
        last.updates,
        1472 * (last.step + 1),
        one.max_energy_error
    );
    assert!(serial < 1e-12, "serial and distributed energies differ by {serial:e}");
    assert!(across < 1e-12, "1 and 3 ranks differ by {across:e}");
    assert!(three.iter().all(|s| s.rows == three[0].rows && s.particles == 1472));
    assert!(last.step > one.rows.len() as u64, "the bins did not spread: {} sync points", last.step);
    assert!(last.updates < 1472 * last.step, "every particle active at every sync point");
    // Conservation is the serial driver's (this coarse lattice through t = 0.8 on individual
    // steps drifts by a few 1e-3): the same figure to round-off.
    let e0 = sim.diagnostics[0].total;
    let serial_max = sim.diagnostics.iter().map(|d| ((d.total - e0) / e0).abs()).fold(0.0, f64::max);
    assert!((one.max_energy_error - serial_max).abs() < 1e-9 * serial_max, "{} vs {serial_max}", one.max_energy_error);
    let snapshot = treesph::io::read(&three[1].snapshots[0]).unwrap();
    let mut ids = snapshot.ids.clone();
    ids.sort_unstable();
    assert_eq!(ids, (0..1472).collect::<Vec<u64>>(), "identifiers after the exchanges");
    let mass: f64 = snapshot.masses.iter().sum();
    assert!((mass - 1.0).abs() < 1e-12, "mass {mass}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_timestep_limiter_across_ranks_wakes_the_same_particles_as_on_one_rank() {
    // Phantom's Sedov test on individual steps with the limiter (4,096 particles to t = 0.1),
    // where the limiter is what holds energy (without it the error is 0.63): on three ranks
    // the particles woken, the sync points and the particle-updates are the serial driver's
    // (integers: one wake-up missed across a rank boundary, or one made twice, changes them),
    // and the energies agree within 1e-12 at every row (only the order of sums differs); the
    // energy error meets the serial test's bar as on one rank.
    let dir = std::env::temp_dir().join(format!("treesph-ranks-limiter-{}", std::process::id()));
    let scene = Scene::from_json(SEDOV, "sedov_16_ranks.json").unwrap();
    let three =
        run_on_threads(3, |comm| treesph::ranks::run_on_ranks(comm, scene.clone(), &dir.join("three")).unwrap());
    let mut sim = treesph::Simulation::from_scene(scene).unwrap();
    sim.run(&dir.join("serial"), &mut |_| {}).unwrap();
    let worst = worst_energy_difference(&sim.diagnostics, &three[0].rows);
    let woken = |d: &str| work_counter(&dir.join(d).join("work.txt"), "timestep-limiter wake-ups");
    let (serial_woken, ranks_woken) = (woken("serial"), woken("three"));
    let last = three[0].rows.last().unwrap();
    eprintln!(
        "Sedov 16^3 with the limiter on 3 ranks: {} sync points, {} updates, {ranks_woken} wake-ups (serial {serial_woken}); \
         energies within {worst:.1e} of the serial driver; max |dE/E0| {:.2e}",
        last.step, last.updates, three[0].max_energy_error
    );
    assert!(serial_woken > 1000, "the limiter must act here: {serial_woken} wake-ups");
    assert_eq!(ranks_woken, serial_woken, "wake-ups");
    assert!(worst < 1e-12, "energies differ by {worst:e}");
    // The serial test's bar (`timesteps::sedov_with_individual_steps_...`): within 1.25 times
    // the global step's error, 1.80e-4 on this scene (validation/timesteps/README.md).
    assert!(three[0].max_energy_error <= 1.25 * 1.80e-4, "max |dE/E0| = {}", three[0].max_energy_error);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn gas_in_an_external_potential_across_ranks_follows_the_serial_run() {
    // The isothermal gas sphere settling in a fixed Plummer potential (hydro, no self-gravity),
    // 1,500 particles, on the global step to t = 0.2 and on individual steps (largest 0.2,
    // with the limiter) to t = 1: three ranks
    // take the serial driver's steps and particle-updates, and every row's energies agree
    // within 1e-12 (only the order of sums differs). The potential energy is all external
    // here, and the isothermal gas counts its compression energy as the thermal energy, as
    // the serial driver does: a run that dropped either would differ at once.
    let mut json: serde_json::Value =
        serde_json::from_str(include_str!("../../scenes/gas_in_external_potential.json")).unwrap();
    json["initial_conditions"]["particles"] = 1500.into();
    json["end_time"] = 0.2.into();
    json["output"] = serde_json::json!({ "diagnostics_interval": 0.0 });
    let dir = std::env::temp_dir().join(format!("treesph-ranks-external-{}", std::process::id()));
    for mode in ["global", "individual"] {
        json["integrator"]["timesteps"] = mode.into();
        // Individual steps of up to 0.2 to t = 1, so that the bins spread as the gas falls in.
        json["integrator"]["max_step"] = if mode == "global" { 0.01 } else { 0.2 }.into();
        json["end_time"] = if mode == "global" { 0.2 } else { 1.0 }.into();
        let (three, _, worst) = on_three_ranks_and_serially(&json, "gas_in_external_potential.json", &dir, mode);
        let last = three[0].rows.last().unwrap();
        eprintln!(
            "gas in an external potential, {mode} steps, 3 ranks: {} steps, {} updates, W = {:.6}; energies within {worst:.1e} of the serial driver",
            last.step, last.updates, last.potential
        );
        assert!(last.potential < 0.0, "{mode}: the external potential's energy is missing");
        assert!(worst < 1e-12, "{mode}: energies differ by {worst:e}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn adaptive_softening_across_ranks_follows_the_serial_run() {
    // Gas softened by its smoothing length (Price & Monaghan 2007) on the Evrard lattice
    // (1472), on the global step to t = 0.3 and on individual steps (largest 0.1, no limiter)
    // to t = 0.8: three ranks take the serial driver's steps and particle-updates, and every
    // row's energies agree within 1e-12 (only the order of sums differs). The ranks must solve
    // h before gravity, give every placeholder of the gravity tree its owner's largest
    // support, export each target with its own, and carry the softening's correction factor
    // with the ghosts' density fields. Measured when written (global step): gravity before the
    // SPH loops (last evaluation's h) gave 1.3e-5, ghosts without their correction factor 3.5e-3.
    let mut json: serde_json::Value = serde_json::from_str(INDIVIDUAL).unwrap();
    json["gravity"]["adaptive_softening"] = true.into();
    json["output"] = serde_json::json!({ "diagnostics_interval": 0.0 });
    let dir = std::env::temp_dir().join(format!("treesph-ranks-adaptive-{}", std::process::id()));
    for mode in ["global", "individual"] {
        json["integrator"]["timesteps"] = mode.into();
        json["integrator"]["max_step"] = if mode == "global" { 0.01 } else { 0.1 }.into();
        json["end_time"] = if mode == "global" { 0.3 } else { 0.8 }.into();
        let (three, _, worst) = on_three_ranks_and_serially(&json, "evrard_ranks_adaptive.json", &dir, mode);
        let last = three[0].rows.last().unwrap();
        eprintln!(
            "adaptive softening, {mode} steps, 3 ranks: {} steps, {} updates, W = {:.6}; energies within {worst:.1e} \
             of the serial driver; max |dE/E0| {:.2e}",
            last.step, last.updates, last.potential, three[0].max_energy_error
        );
        assert!(worst < 1e-12, "{mode}: energies differ by {worst:e}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn sinks_form_and_accrete_across_ranks_as_on_one_rank() {
    // The collapsing cold isothermal sphere of the serial sink test (2,000 particles on a glass,
    // so that no two candidates tie to round-off as on a symmetric lattice; threshold 20,
    // h_acc 0.1) to t = 1.09, through the first sink's creation (t = 1.06) and its first
    // accretions, on the global step and on individual steps: three ranks form the serial
    // driver's sinks at the same times with the same identifiers and absorb the same gas
    // (integers: the steps, particle-updates and sink rows), and the sinks' masses and
    // positions, the energies and the removed energy agree within 1e-9 (only the order of the
    // force sums differs; a clump or an accretion decided on one rank's gas alone changes a
    // mass by whole particles, 5e-4 each). Trees are built at every sync point (the serial
    // driver would refit them between builds, and open other nodes).
    let mut json: serde_json::Value = serde_json::from_str(SINKS).unwrap();
    let dir = std::env::temp_dir().join(format!("treesph-ranks-sinks-{}", std::process::id()));
    for mode in ["global", "individual"] {
        json["integrator"]["timesteps"] = mode.into();
        // Across ranks sinks act at the macro steps' ends only.
        json["sinks"]["at_sync_points"] = false.into();
        let (three, sim, worst) = on_three_ranks_and_serially(&json, "sink_collapse_ranks.json", &dir, mode);
        let removed = |rows: &Rows| rows.last().unwrap().removed_energy;
        let (serial_rows, rank_rows) = (&sim.sink_history, &three[0].sink_rows);
        let sinks = sim.particles.count(treesph::core::Kind::Sink);
        eprintln!(
            "sinks, {mode} steps, 3 ranks: {sinks} sinks, {} gas particles left, {} sink rows (serial {}); energies \
             within {worst:.1e}; removed energy {:.6e} (serial {:.6e})",
            sim.particles.count(treesph::core::Kind::Gas),
            rank_rows.len(),
            serial_rows.len(),
            removed(&three[0].rows),
            removed(&sim.diagnostics),
        );
        assert!(sinks >= 1, "{mode}: no sink formed");
        assert!(removed(&sim.diagnostics) != 0.0, "{mode}: nothing accreted");
        assert_eq!(three[0].particles, sim.particles.len() as u64, "{mode}: particles");
        assert_eq!(rank_rows.len(), serial_rows.len(), "{mode}: sink rows");
        for (a, b) in rank_rows.iter().zip(serial_rows) {
            assert_eq!((a.time, a.id), (b.time, b.id), "{mode}: the same sinks at the same times");
            assert!((a.mass - b.mass).abs() < 1e-9 * b.mass, "{mode}: sink {} at t = {}", a.id, a.time);
            assert!((a.position - b.position).length() < 1e-9, "{mode}: sink {} at t = {}", a.id, a.time);
        }
        assert!(worst < 1e-9, "{mode}: energies differ by {worst:e}");
        let scale = sim.diagnostics[0].total.abs();
        assert!((removed(&three[0].rows) - removed(&sim.diagnostics)).abs() < 1e-9 * scale, "{mode}: removed energy");
        assert!(three.iter().all(|s| s.rows == three[0].rows), "{mode}: every rank holds the same rows");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_run_with_sinks_resumes_across_ranks_with_its_sinks_and_their_bookkeeping() {
    // The sink scene on 2 ranks, checkpointing after every step, stopped at t = 1.075 (after
    // the first sink formed at 1.06 and accreted at 1.07) and resumed on 2 ranks: sinks.csv and
    // energy.csv (the removed energy included) equal the uninterrupted run's to the bit before
    // the stop and at the end (the rows between follow the stopped run's last row, at the
    // stop, instead of the straight run's), so the checkpoint and progress.json hold
    // everything the sinks need (the sink list every rank steps its gas by, the rows of
    // sinks.csv, the energy removed so far). Resumed on 3 ranks instead: the same sinks at the
    // same times, masses within 1e-9. A snapshot at t = 1.075 makes every run end a step there.
    let dir = std::env::temp_dir().join(format!("treesph-ranks-sink-resume-{}", std::process::id()));
    let mut scene = Scene::from_json(SINKS, "sink_collapse_ranks.json").unwrap();
    scene.output.snapshot_times = vec![1.075];
    run_on_threads(2, |comm| treesph::ranks::run_on_ranks(comm, scene.clone(), &dir.join("straight")).unwrap());
    let interrupted = |name: &str| {
        let mut short = scene.clone();
        short.end_time = 1.075;
        short.output.checkpoint_minutes = 0.0;
        let out = dir.join(name);
        run_on_threads(2, |comm| treesph::ranks::run_on_ranks(comm, short.clone(), &out).unwrap());
        let mut written = Scene::from_file(&out.join("scene.json")).unwrap();
        written.end_time = scene.end_time;
        std::fs::write(out.join("scene.json"), serde_json::to_string(&written).unwrap()).unwrap();
        out
    };
    let same = interrupted("same");
    run_on_threads(2, |comm| treesph::ranks::resume_on_ranks(comm, &same).unwrap());
    let other = interrupted("other");
    run_on_threads(3, |comm| treesph::ranks::resume_on_ranks(comm, &other).unwrap());
    // A file's header, rows before the stop and rows at the end (t = 1.09).
    let text = |d: &std::path::Path, f: &str| -> String {
        let all = std::fs::read_to_string(d.join(f)).unwrap();
        let mut lines = all.lines();
        let header = lines.next().unwrap();
        let time = |l: &&str| l.split(',').next().unwrap().parse::<f64>().unwrap();
        let rows = lines.filter(|l| !(1.075..1.09).contains(&time(l)));
        std::iter::once(header).chain(rows).map(|l| format!("{l}\n")).collect()
    };
    let without_wall =
        |t: String| -> Vec<String> { t.lines().map(|l| l.rsplit_once(',').unwrap().0.to_string()).collect() };
    let straight = dir.join("straight");
    assert!(text(&straight, "sinks.csv").lines().count() > 2, "a sink formed and was followed");
    assert_eq!(text(&same, "sinks.csv"), text(&straight, "sinks.csv"), "resumed on 2 ranks: sinks.csv");
    assert_eq!(
        without_wall(text(&same, "energy.csv")),
        without_wall(text(&straight, "energy.csv")),
        "resumed on 2 ranks: energy.csv but for the wall time"
    );
    let columns = |t: String| -> Vec<Vec<f64>> {
        t.lines().skip(1).map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect()
    };
    let (a, b) = (columns(text(&straight, "sinks.csv")), columns(text(&other, "sinks.csv")));
    assert_eq!(a.len(), b.len(), "resumed on 3 ranks: sink rows");
    for (x, y) in a.iter().zip(&b) {
        assert_eq!((x[0], x[1]), (y[0], y[1]), "resumed on 3 ranks: time and identifier");
        assert!((x[2] - y[2]).abs() < 1e-9 * x[2], "resumed on 3 ranks: mass {} vs {}", x[2], y[2]);
    }
    eprintln!("sinks resumed: {} rows of sinks.csv equal on 2 ranks, within 1e-9 on 3", a.len());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn sinks_alone_are_refused_across_ranks_with_the_reason() {
    // Two sinks and nothing else (a GADGET file of type-5 particles): the decomposition divides
    // gas and collisionless particles and sinks stay on rank 0, so there is nothing to divide;
    // the run says so instead of failing inside the decomposition.
    let dir = std::env::temp_dir().join(format!("treesph-ranks-sinks-alone-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let json = r#"{
        "name": "sinks_alone",
        "initial_conditions": { "type": "plummer", "particles": 2, "scale_radius": 1.0, "seed": 1 },
        "gravity": { "softening": 0.01 },
        "sinks": { "density_threshold": 1e30, "accretion_radius": 0.1, "create": false },
        "end_time": 0.1,
        "output": { "plots": false }
    }"#;
    let mut scene = Scene::from_json(json, "sinks_alone.json").unwrap();
    let ic = treesph::ics::InitialConditions {
        positions: vec![glam::DVec3::new(-0.5, 0.0, 0.0), glam::DVec3::new(0.5, 0.0, 0.0)],
        velocities: vec![glam::DVec3::ZERO; 2],
        masses: vec![1.0, 1.0],
        internal_energy: None,
        sink_accretion_radius: vec![0.1, 0.1],
        domain: treesph::core::Domain::open(),
    };
    let sim = treesph::Simulation::with_initial_conditions(scene.clone(), ic).unwrap();
    let path = dir.join("sinks.gadget");
    treesph::snapshot::write(&path, &sim.particles, 0.0, "cubic_spline", treesph::snapshot::Precision::Double).unwrap();
    scene.initial_conditions =
        treesph::scene::InitialConditionsSpec::GadgetFile(treesph::problems::snapshot_file::GadgetFile { path });
    let e = treesph::ranks::run_on_ranks(&treesph::core::comm::SingleRank, scene, &dir.join("run")).unwrap_err();
    let e = e.to_string();
    assert!(e.contains("initial_conditions") && e.contains("sink particles alone"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}
