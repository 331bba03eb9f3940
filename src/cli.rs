//! The command-line front end shared by the `treesph` binary and the examples.

use crate::{Result, RunSummary, Scene, Simulation};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::Path;

/// Runs a scene into `out_dir` with a progress bar (simulated time and ETA) on stderr, then
/// prints the work table and where the outputs are.
pub fn run_with_progress(scene: Scene, out_dir: &Path) -> Result<RunSummary> {
    run_simulation(Simulation::from_scene(scene)?, out_dir)
}

/// Runs (or continues) a simulation into `out_dir` with a progress bar: simulated time,
/// particle-updates per second, the ETA, and where the next checkpoint and snapshot go.
/// SIGINT and SIGTERM make it checkpoint and stop between two steps.
pub fn run_simulation(mut sim: Simulation, out_dir: &Path) -> Result<RunSummary> {
    let end = sim.scene.end_time;
    let stop = sim.stop.clone();
    // A second handler cannot be installed in one process (examples may run twice): then the
    // run simply has no signal handling.
    let _ = ctrlc::set_handler(move || stop.store(true, std::sync::atomic::Ordering::Relaxed));
    eprintln!(
        "treesph: scene `{}`: {} particles, gravity {}, hydro {}, to t = {end}",
        sim.scene.name,
        sim.particles.len(),
        sim.physics.gravity.first().map_or("off", |g| g.name()),
        sim.physics.hydro.as_ref().map_or("off", |h| h.name()),
    );
    const TICKS: u64 = 10_000;
    let bar = ProgressBar::new(TICKS);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} t = {msg} [{elapsed_precise} elapsed, ETA {eta}]")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let started = std::time::Instant::now();
    let updates_at_start = sim.work.get(crate::core::Counter::ParticleUpdates);
    let checkpoint_minutes = sim.scene.output.checkpoint_minutes;
    let checkpoint = out_dir.join(crate::checkpoint::FILE_NAME);
    let mut progress = |s: &Simulation| {
        bar.set_position((s.time / end * TICKS as f64) as u64);
        let dt = s.diagnostics.last().map_or(0.0, |d| d.dt);
        let updates = s.work.get(crate::core::Counter::ParticleUpdates);
        let rate = (updates - updates_at_start) as f64 / started.elapsed().as_secs_f64().max(1e-9);
        let next_snapshot = s.scene.output.snapshot_times.iter().copied().find(|&t| t >= s.time);
        let extension = s.scene.output.snapshot_format.extension();
        let snapshot = next_snapshot.map_or("none".to_string(), |t| {
            format!("{} at t = {t}", out_dir.join(format!("snapshot_t{t:.3}.{extension}")).display())
        });
        bar.set_message(format!(
            "{:.4} / {end}, step {}, dt {:.2e}, {rate:.3e} particle-updates/s; next snapshot {snapshot}, \
             checkpoint every {checkpoint_minutes} min to {}",
            s.time,
            s.step,
            dt,
            checkpoint.display()
        ));
    };
    let summary = sim.run(out_dir, &mut progress);
    bar.finish();
    // What the source terms did (sink refusals, say) is reported however the run ended.
    let sources = crate::core::SourceTerms::summary(&sim.sources);
    let summary = summary.inspect_err(|_| {
        if let Some(report) = &sources {
            eprintln!("{report}");
        }
    })?;
    eprintln!("{}", sim.work.report());
    if let Some(report) = sources {
        eprintln!("{report}");
    }
    println!(
        "finished: {} steps, {} particles, {} particle-updates, {:.1} s wall ({:.3e} particle-updates/s); max |ΔE/E0| = {:.3e}",
        summary.steps,
        summary.particles,
        summary.updates,
        summary.wall_seconds,
        summary.updates as f64 / summary.wall_seconds,
        summary.max_energy_error
    );
    println!("outputs in {}:", out_dir.display());
    for f in &summary.files {
        println!("  {}", f.display());
    }
    if let Some(peak) = sim.diagnostics.iter().max_by(|a, b| a.kinetic.total_cmp(&b.kinetic)) {
        println!("kinetic energy peaks at t = {:.3} (K = {:.4})", peak.time, peak.kinetic);
    }
    Ok(summary)
}
