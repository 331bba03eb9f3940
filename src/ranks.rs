//! `treesph run` across ranks: a scene run by `treesph_distributed::DistributedRun`.
//!
//! What a distributed run supports today, and the scene is checked for: Barnes–Hut self-gravity
//! and/or SPH on the global step (`integrator.timesteps = "global"`), no sinks, no external
//! potential. Every rank builds the scene's initial conditions (they are deterministic), keeps a
//! strided share, and the first evaluation moves the particles to their owners. Rank 0 writes
//! `energy.csv`; every rank writes its file of each snapshot (`snapshot_t<time>.<rank>.hdf5`,
//! one set per snapshot time, readable whole from any of its files).

use crate::{Error, Result, Scene};
use std::path::Path;
use std::time::Instant;
use treesph_core::comm::{Collectives, Communicator};
use treesph_core::Kind;
use treesph_distributed::{write_snapshot, DistributedRun};
use treesph_gravity::SolverKind;
use treesph_integrators::TimestepMode;

/// What a distributed run reports at its end (the same on every rank).
#[derive(Debug, Clone, PartialEq)]
pub struct RanksSummary {
    /// Global steps taken.
    pub steps: u64,
    /// Final time.
    pub time: f64,
    /// Particles over all ranks.
    pub particles: u64,
    /// Largest |ΔE/E₀| of the total energy over the run.
    pub max_energy_error: f64,
    /// Snapshot files this rank wrote.
    pub snapshots: Vec<std::path::PathBuf>,
}

fn unsupported(field: &str, what: &str) -> Error {
    Error::field(field, format!("{what} is not supported across ranks yet: run it on one rank"))
}

/// Checks that a distributed run can run `scene`.
pub fn check_supported(scene: &Scene) -> Result<()> {
    scene.validate()?;
    if scene.integrator.timesteps != TimestepMode::Global {
        return Err(unsupported("integrator.timesteps", "individual time steps"));
    }
    if scene.sinks.is_some() {
        return Err(unsupported("sinks", "sink particles"));
    }
    if scene.external_potential.is_some() {
        return Err(unsupported("external_potential", "an external potential"));
    }
    if scene.gravity.is_some_and(|g| g.solver != SolverKind::BarnesHut) {
        return Err(unsupported("gravity.solver", "direct summation"));
    }
    if scene.gravity.is_none() && scene.hydro.is_none() {
        return Err(Error::field("gravity", "a scene without gravity or hydro has nothing to compute"));
    }
    Ok(())
}

/// Where a run across ranks is, beside its checkpoint files: what `treesph resume` needs that
/// the ranks' states do not hold. Written by rank 0 with every checkpoint.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Progress {
    steps: u64,
    e0: f64,
    max_energy_error: f64,
    last_row: f64,
    next_snapshot: usize,
    rows: Vec<String>,
}

/// The checkpoint files' base name in a run directory (`checkpoint.<rank>.ckpt`).
const CHECKPOINT: &str = "checkpoint";

/// Runs `scene` on `comm`'s ranks into `out_dir`. Collective.
pub fn run_on_ranks<C: Communicator + ?Sized>(comm: &C, scene: Scene, out_dir: &Path) -> Result<RanksSummary> {
    check_supported(&scene)?;
    let physics = |source| Error::Physics { time: 0.0, step: 0, source };
    let ic = treesph_driver::simulation::initial_conditions(&scene)?;
    let all = treesph_driver::simulation::particles_from(ic, &scene, &mut treesph_core::WorkLog::new())?;
    if all.count(Kind::Sink) > 0 {
        return Err(unsupported("initial_conditions", "sink particles"));
    }
    let (rank, ranks) = (comm.rank(), comm.size());
    let mut keep = vec![false; all.len()];
    for kind in Kind::ALL {
        for (k, i) in all.range(kind).enumerate() {
            keep[i] = k % ranks == rank;
        }
    }
    let share = all.select(&keep);
    drop(all);
    std::fs::create_dir_all(out_dir).map_err(|e| Error::File(treesph_io::IoError::os(out_dir, e)))?;
    if rank == 0 {
        let json = serde_json::to_string_pretty(&scene).unwrap_or_default();
        treesph_io::write_atomically(&out_dir.join("scene.json"), json.as_bytes())?;
    }
    let hydro = scene.hydro.map(treesph_hydro::make_scheme);
    let (run, _) = DistributedRun::with_decomposition(
        comm,
        share,
        scene.gravity,
        hydro,
        scene.integrator.max_step,
        scene.distributed.top_leaves_per_rank,
        scene.distributed.repartition_threshold,
    )
    .map_err(physics)?;
    let (first, e0) = row(&run);
    let progress = Progress { steps: 0, e0, max_energy_error: 0.0, last_row: 0.0, next_snapshot: 0, rows: vec![first] };
    continue_run(comm, &scene, out_dir, run, progress)
}

/// Resumes the run across ranks in `dir` (its `scene.json`, `progress.json` and checkpoint
/// files) on `comm`'s ranks, of any count, writing into `dir`. Collective.
pub fn resume_on_ranks<C: Communicator + ?Sized>(comm: &C, dir: &Path) -> Result<RanksSummary> {
    let scene = Scene::from_file(&dir.join("scene.json"))?;
    check_supported(&scene)?;
    let path = dir.join("progress.json");
    let text = std::fs::read_to_string(&path).map_err(|e| Error::File(treesph_io::IoError::os(&path, e)))?;
    let progress: Progress = serde_json::from_str(&text).map_err(|e| Error::field("progress.json", e.to_string()))?;
    let hydro = scene.hydro.map(treesph_hydro::make_scheme);
    let run = DistributedRun::resume(
        comm,
        &dir.join(CHECKPOINT),
        scene.gravity,
        hydro,
        scene.integrator.max_step,
        scene.distributed.top_leaves_per_rank,
        scene.distributed.repartition_threshold,
    )
    .map_err(|source| Error::Physics { time: 0.0, step: progress.steps, source })?;
    continue_run(comm, &scene, dir, run, progress)
}

/// One row of `energy.csv`, and its total energy. Collective.
fn row<C: Communicator + ?Sized>(run: &DistributedRun<'_, C>) -> (String, f64) {
    let t = run.totals();
    let total = t.kinetic + t.potential + t.thermal;
    (format!("{},{},{},{},{total},{},{}", run.time, t.kinetic, t.potential, t.thermal, t.mass, t.count), total)
}

/// The run loop from `progress` on: steps to the scene's end, rows of `energy.csv`, snapshots,
/// checkpoints every `output.checkpoint_minutes` of wall time (0: after every step).
fn continue_run<C: Communicator + ?Sized>(
    comm: &C,
    scene: &Scene,
    out_dir: &Path,
    mut run: DistributedRun<'_, C>,
    mut progress: Progress,
) -> Result<RanksSummary> {
    let (rank, ranks) = (comm.rank(), comm.size());
    let physics = |time: f64, step: u64| move |source| Error::Physics { time, step, source };
    let start = Instant::now();
    let mut snapshot_times: Vec<f64> =
        scene.output.snapshot_times.iter().copied().filter(|t| *t <= scene.end_time).collect();
    snapshot_times.sort_by(f64::total_cmp);
    let mut snapshots = Vec::new();
    let meta = |time: f64| treesph_io::hdf5::Metadata {
        time,
        kernel: scene.hydro.as_ref().map_or("none", |h| h.kernel.name()).to_string(),
        dimension: scene.hydro.as_ref().map_or(3, |h| h.dimensions.max(1) as usize),
        units: scene.output.units,
        parameters_json: serde_json::to_string(scene).unwrap_or_default(),
        precision: scene.output.snapshot_precision,
        policy: vec![("hydro".into(), scene.hydro.is_some()), ("self gravity".into(), scene.gravity.is_some())],
        file_set: None,
    };
    let write = |run: &DistributedRun<'_, C>, snapshots: &mut Vec<std::path::PathBuf>| -> Result<()> {
        let base = out_dir.join(format!("snapshot_t{:.3}", run.time));
        snapshots.push(write_snapshot(comm, &base, &run.particles, &meta(run.time)).map_err(physics(run.time, 0))?);
        Ok(())
    };
    let energy_csv = |rows: &[String]| -> Result<()> {
        let csv = format!("time,kinetic,potential,thermal,total,mass,particles\n{}\n", rows.join("\n"));
        Ok(treesph_io::write_atomically(&out_dir.join("energy.csv"), csv.as_bytes())?)
    };
    while progress.next_snapshot < snapshot_times.len() && snapshot_times[progress.next_snapshot] <= run.time {
        write(&run, &mut snapshots)?;
        progress.next_snapshot += 1;
    }
    let checkpoint_every = 60.0 * scene.output.checkpoint_minutes;
    let mut last_checkpoint = Instant::now();
    while run.time < scene.end_time * (1.0 - 1e-12) {
        let mut until = scene.end_time;
        if let Some(&t) = snapshot_times.get(progress.next_snapshot) {
            until = until.min(t);
        }
        let dt = run.timestep().min(until - run.time);
        run.step(dt).map_err(physics(run.time, progress.steps))?;
        progress.steps += 1;
        if run.time - progress.last_row >= scene.output.diagnostics_interval {
            let (r, total) = row(&run);
            progress.max_energy_error = progress.max_energy_error.max(((total - progress.e0) / progress.e0).abs());
            progress.rows.push(r);
            progress.last_row = run.time;
        }
        while progress.next_snapshot < snapshot_times.len()
            && snapshot_times[progress.next_snapshot] <= run.time * (1.0 + 1e-12)
        {
            write(&run, &mut snapshots)?;
            progress.next_snapshot += 1;
        }
        // Every rank checkpoints on the same step: rank 0's clock decides.
        let due = rank == 0 && last_checkpoint.elapsed().as_secs_f64() >= checkpoint_every;
        if comm.max_f64(&[if due { 1.0 } else { 0.0 }])[0] > 0.0 {
            run.write_checkpoint(&out_dir.join(CHECKPOINT)).map_err(physics(run.time, progress.steps))?;
            if rank == 0 {
                let json = serde_json::to_string(&progress).unwrap_or_default();
                treesph_io::write_atomically(&out_dir.join("progress.json"), json.as_bytes())?;
                energy_csv(&progress.rows)?;
            }
            last_checkpoint = Instant::now();
        }
    }
    if progress.last_row < run.time {
        let (r, total) = row(&run);
        progress.max_energy_error = progress.max_energy_error.max(((total - progress.e0) / progress.e0).abs());
        progress.rows.push(r);
        progress.last_row = run.time;
    }
    let particles = run.totals().count;
    if rank == 0 {
        energy_csv(&progress.rows)?;
        eprintln!(
            "treesph: `{}` on {ranks} ranks: {} steps to t = {:.4} in {:.1} s, {particles} particles, max |dE/E0| = {:.2e}; energy.csv and {} snapshot sets in {}",
            scene.name,
            progress.steps,
            run.time,
            start.elapsed().as_secs_f64(),
            progress.max_energy_error,
            snapshots.len(),
            out_dir.display()
        );
    }
    Ok(RanksSummary {
        steps: progress.steps,
        time: run.time,
        particles,
        max_energy_error: progress.max_energy_error,
        snapshots,
    })
}
