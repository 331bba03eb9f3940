//! Checkpoints and restarts: a resumed run is the uninterrupted run, bit for bit; a run killed
//! while writing a checkpoint keeps the previous one.

use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use treesph::integrators::TimestepMode;
use treesph::{Scene, Simulation};

/// GADGET's 1472-particle Evrard sphere (self-gravity with the relative opening criterion,
/// grad-h SPH with viscosity), run to t = 0.3.
fn scene(mode: TimestepMode) -> Scene {
    let mut scene =
        Scene::from_json(include_str!("../../problems/evrard/scene_gadget_1472.json"), "evrard_gadget_1472.json")
            .unwrap();
    scene.end_time = 0.3;
    scene.integrator.timesteps = mode;
    scene.output.diagnostics_interval = 0.0;
    scene.output.snapshot_times = vec![0.1, 0.3];
    scene.output.plots = false;
    scene
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("treesph-restart-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// energy.csv without its wall-time column.
fn energy_without_wall_time(dir: &Path) -> String {
    let text = std::fs::read_to_string(dir.join("energy.csv")).unwrap();
    text.lines().map(|l| l.rsplit_once(',').map_or(l, |(rest, _)| rest)).collect::<Vec<_>>().join("\n")
}

fn check_bit_identical_restart(mode: TimestepMode, name: &str) {
    let whole = scratch(&format!("{name}-whole"));
    let mut uninterrupted = Simulation::from_scene(scene(mode)).unwrap();
    uninterrupted.run(&whole, &mut |_| {}).unwrap();

    // The same run, asked to stop once it has passed t₀ = 0.15: it checkpoints and stops
    // between steps; resumed, it runs on to t₁ = 0.3.
    let parts = scratch(&format!("{name}-parts"));
    let mut first = Simulation::from_scene(scene(mode)).unwrap();
    let e = first
        .run(&parts, &mut |s| {
            if s.time >= 0.15 {
                s.stop.store(true, Ordering::Relaxed);
            }
        })
        .expect_err("the run must stop when asked");
    assert!(e.to_string().contains("treesph resume"), "{e}");
    let stopped_at = first.time;
    assert!((0.15..0.3).contains(&stopped_at), "stopped at {stopped_at}");
    // A stopped run keeps its histories (self-gravitating gas: the Jeans monitor's).
    assert!(parts.join("jeans.csv").exists(), "{name}: the stopped run did not write jeans.csv");
    let mut resumed = Simulation::resume(&parts.join(treesph::checkpoint::FILE_NAME)).unwrap();
    assert_eq!(resumed.time, stopped_at);
    resumed.run(&parts, &mut |_| {}).unwrap();

    assert_eq!(resumed.step, uninterrupted.step);
    assert_eq!(resumed.time, uninterrupted.time);
    // Every field of every particle: positions, velocities, accelerations, steps, gas and
    // gravity fields, in the same (Morton) order.
    assert!(resumed.particles == uninterrupted.particles, "{name}: particle state differs after the restart");
    assert_eq!(energy_without_wall_time(&parts), energy_without_wall_time(&whole), "{name}: energy.csv differs");
    for snapshot in ["snapshot_t0.100.hdf5", "snapshot_t0.300.hdf5", "jeans.csv"] {
        assert_eq!(
            std::fs::read(parts.join(snapshot)).unwrap(),
            std::fs::read(whole.join(snapshot)).unwrap(),
            "{name}: {snapshot} differs"
        );
    }
    std::fs::remove_dir_all(&whole).ok();
    std::fs::remove_dir_all(&parts).ok();
}

#[test]
fn a_resumed_run_is_bit_identical_to_an_uninterrupted_one_with_a_global_step() {
    check_bit_identical_restart(TimestepMode::Global, "global");
}

#[test]
fn a_resumed_run_is_bit_identical_to_an_uninterrupted_one_with_individual_steps() {
    check_bit_identical_restart(TimestepMode::Individual, "individual");
}

#[test]
fn checkpoints_of_another_format_or_truncated_are_refused_clearly() {
    let dir = scratch("formats");
    let mut sim = Simulation::from_scene(scene(TimestepMode::Global)).unwrap();
    sim.start().unwrap();
    let path = dir.join(treesph::checkpoint::FILE_NAME);
    sim.write_checkpoint(&path).unwrap();
    let good = std::fs::read(&path).unwrap();
    let refused = |bytes: &[u8]| {
        std::fs::write(&path, bytes).unwrap();
        Simulation::resume(&path).err().expect("must be refused").to_string()
    };
    let mut newer = good.clone();
    newer[8] = 99;
    let e = refused(&newer);
    assert!(
        e.contains("format version 99")
            && e.contains(&format!("reads version {}", treesph::checkpoint::FORMAT_VERSION)),
        "{e}"
    );
    let e = refused(b"not a checkpoint at all");
    assert!(e.contains("not a treesph checkpoint"), "{e}");
    let e = refused(&good[..good.len() / 2]);
    assert!(e.contains("truncated"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_run_killed_while_writing_a_checkpoint_keeps_the_previous_one() {
    // The binary runs with a checkpoint after every step, each written in two halves with a
    // pause between (a test hook): once one checkpoint is complete and the next is half
    // written, the process is killed (SIGKILL, no chance to clean up). The complete one must
    // still load; the half-written temporary file must be refused, not read.
    let dir = scratch("kill");
    let mut s = scene(TimestepMode::Global);
    s.output.checkpoint_minutes = 0.0;
    s.output.snapshot_times.clear();
    let scene_path = dir.join("scene.json");
    std::fs::write(&scene_path, serde_json::to_string(&s).unwrap()).unwrap();
    let out = dir.join("run");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_treesph"))
        .args(["run", scene_path.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .env("TREESPH_CHECKPOINT_WRITE_PAUSE_MS", "1500")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let checkpoint = out.join(treesph::checkpoint::FILE_NAME);
    let partial = out.join("checkpoint.treesph.tmp");
    let started = std::time::Instant::now();
    loop {
        if checkpoint.exists() && partial.exists() {
            break;
        }
        assert!(started.elapsed().as_secs() < 120, "no second checkpoint write began");
        assert!(child.try_wait().unwrap().is_none(), "the run ended before the test could kill it");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let complete = std::fs::metadata(&checkpoint).unwrap().len();
    let half = std::fs::metadata(&partial).unwrap().len();
    assert!(half < complete, "the temporary file should be half written: {half} of {complete} bytes");
    let resumed = Simulation::resume(&checkpoint).expect("the previous checkpoint must be intact");
    assert!(resumed.step >= 1);
    let e = Simulation::resume(&partial).err().expect("a half-written checkpoint must be refused").to_string();
    assert!(e.contains("truncated"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn with_individual_steps_a_step_below_min_step_checkpoints_the_start_of_its_macro_step() {
    // Inside a macro step the state is not whole (particles sit at different times), so the
    // checkpoint written is the one of the macro step's start, which the driver keeps: it
    // resumes, and resumed with the same min_step it fails at the same point.
    let dir = scratch("min-step-individual");
    let mut s = scene(TimestepMode::Individual);
    s.end_time = 2.0;
    s.integrator.min_step = 8e-3;
    s.output.snapshot_times.clear();
    let mut sim = Simulation::from_scene(s).unwrap();
    let e = sim.run(&dir, &mut |_| {}).expect_err("a step falls below min_step");
    let message = e.to_string();
    let treesph::Error::BelowMinimumStep { snapshot, checkpoint, .. } = e else { panic!("{message}") };
    assert!(message.contains("needs a timestep"), "{message}");
    assert!(treesph::io::read(&snapshot).is_ok());
    let checkpoint = checkpoint.expect("the macro step's start is checkpointed");
    let mut resumed = Simulation::resume(&checkpoint).unwrap();
    assert!(resumed.time < sim.time + 1e-12 && resumed.time > 0.0, "{} vs {}", resumed.time, sim.time);
    let again = resumed.run(&dir.join("again"), &mut |_| {}).expect_err("the same failure");
    assert_eq!(again.to_string().split("; final").next(), message.split("; final").next());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_step_below_min_step_leaves_a_final_snapshot_and_a_checkpoint() {
    // The Evrard sphere's steps shrink as it collapses (from max_step = 0.01); with
    // min_step = 8e-3 the run stops when its step first falls below it, after t = 0.1. It must not lose what
    // it reached: a final snapshot at that time and (global step: the check precedes the
    // step, so the state is whole) a checkpoint that resumes.
    let dir = scratch("min-step");
    let mut s = scene(TimestepMode::Global);
    s.end_time = 2.0;
    s.integrator.min_step = 8e-3;
    s.output.snapshot_times.clear();
    let mut sim = Simulation::from_scene(s).unwrap();
    let e = sim.run(&dir, &mut |_| {}).expect_err("the step falls below min_step");
    let message = e.to_string();
    assert!(message.contains("below integrator.min_step") && message.contains("final snapshot"), "{message}");
    let treesph::Error::BelowMinimumStep { snapshot, checkpoint, time, .. } = e else { panic!("{message}") };
    assert!(time > 0.1, "stopped at t = {time}");
    let snap = treesph::io::read(&snapshot).unwrap();
    assert_eq!(snap.time, sim.time);
    assert_eq!(snap.positions.len(), 1472);
    let resumed = Simulation::resume(&checkpoint.expect("a global-step run checkpoints")).unwrap();
    assert_eq!(resumed.time, sim.time);
    assert!(resumed.particles == sim.particles);
    std::fs::remove_dir_all(&dir).ok();
}
