//! `treesph run` across ranks (`treesph::ranks`), here with ranks as threads; `.ci/run` also
//! runs the same scene under `mpirun`.

use treesph::core::comm::run_on_threads;
use treesph::Scene;

const SCENE: &str = include_str!("../scenes/evrard_ranks.json");

#[test]
fn a_scene_runs_across_ranks_with_the_serial_drivers_energies_and_one_snapshot_file_per_rank() {
    // The Evrard lattice (1472) to t = 0.1 on 1 and 3 ranks: the same energy curve to 1e-10
    // (the order of sums differs), energy conserved as on one rank, and a snapshot set of one
    // file per rank that reads back whole. Against the serial driver (`Simulation`), which
    // takes the same steps with the same operations: the final total energy within 1e-12
    // (measured 8e-16: only the order of sums differs).
    let dir = std::env::temp_dir().join(format!("treesph-ranks-{}", std::process::id()));
    let scene = Scene::from_json(SCENE, "evrard_ranks.json").unwrap();
    let one = treesph::ranks::run_on_ranks(&treesph::core::comm::SingleRank, scene.clone(), &dir.join("one")).unwrap();
    let three =
        run_on_threads(3, |comm| treesph::ranks::run_on_ranks(comm, scene.clone(), &dir.join("three")).unwrap());
    let read = |name: &str| std::fs::read_to_string(dir.join(name).join("energy.csv")).unwrap();
    let rows = |text: &str| -> Vec<Vec<f64>> {
        text.lines().skip(1).map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect()
    };
    let (a, b) = (rows(&read("one")), rows(&read("three")));
    assert_eq!(a.len(), b.len());
    let worst = a.iter().zip(&b).map(|(x, y)| ((x[4] - y[4]) / y[4]).abs()).fold(0.0, f64::max);
    eprintln!(
        "1 vs 3 ranks: {} rows, total energies differ by {worst:.1e}; max |dE/E0| {:.2e}",
        a.len(),
        one.max_energy_error
    );
    assert!(worst < 1e-10, "total energies differ by {worst:e}");
    assert!(three.iter().all(|s| s.steps == one.steps && s.particles == 1472));
    assert!(one.max_energy_error < 1e-3, "max |dE/E0| = {}", one.max_energy_error);
    // One file per rank, read whole from any of them.
    assert_eq!(three[1].snapshots.len(), 1);
    let snapshot = treesph::io::read(&three[1].snapshots[0]).unwrap();
    assert_eq!(snapshot.ids.len(), 1472);
    // The serial driver on the same scene.
    let mut sim = treesph::Simulation::from_scene(scene).unwrap();
    sim.run(&dir.join("serial"), &mut |_| {}).unwrap();
    let serial_total = sim.diagnostics.last().unwrap().total;
    let distributed_total = a.last().unwrap()[4];
    eprintln!(
        "serial driver: {} steps, total {serial_total}; distributed {} steps, total {distributed_total}",
        sim.step, one.steps
    );
    assert!(((serial_total - distributed_total) / serial_total).abs() < 1e-12);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_scene_the_distributed_run_cannot_run_is_a_clear_error() {
    let mut scene = Scene::from_json(SCENE, "evrard_ranks.json").unwrap();
    scene.integrator.timesteps = treesph::integrators::TimestepMode::Individual;
    let e = treesph::ranks::check_supported(&scene).unwrap_err().to_string();
    assert!(e.contains("integrator.timesteps") && e.contains("not supported across ranks"), "{e}");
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
    let read = |d: &std::path::Path| std::fs::read_to_string(d.join("energy.csv")).unwrap();
    let straight = read(&dir.join("straight"));
    assert_eq!(read(&same), straight, "resumed on 2 ranks: energy.csv bit for bit");
    let rows = |text: &str| -> Vec<Vec<f64>> {
        text.lines().skip(1).map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect()
    };
    let (a, b) = (rows(&straight), rows(&read(&other)));
    assert_eq!(a.len(), b.len());
    let worst = a.iter().zip(&b).map(|(x, y)| ((x[4] - y[4]) / y[4]).abs()).fold(0.0, f64::max);
    eprintln!("resumed on 3 ranks: {} rows, totals within {worst:.1e}", a.len());
    assert!(worst < 1e-10);
    std::fs::remove_dir_all(&dir).ok();
}
