//! `treesph run` across ranks: a scene run by `treesph_distributed::DistributedRun`.
//!
//! What a distributed run supports today, and the scene is checked for: Barnes–Hut self-gravity
//! (fixed or adaptive softening) and/or SPH on the global step or on individual time steps
//! (with or without the neighbour limiter; the trees are built at every sync point, whatever
//! `integrator.tree_rebuild_fraction` says), with or without an external potential, with or
//! without sinks (rank 0 holds them and writes `sinks.csv`; they form, accrete and merge after
//! each step or macro step, as in the serial driver).
//! Every rank builds the scene's initial conditions (they are deterministic), keeps a
//! strided share, and the first evaluation moves the particles to their owners. Rank 0 writes
//! what the serial driver writes, from values reduced over the ranks: `energy.csv` (the same
//! columns), `energy.png` and `energy_error.png`, `profiles.csv` and its plot at
//! `output.profile_time` (each rank bins its share, the bin sums are added), and `work.txt`
//! (each module's time on the slowest rank, counters summed, then the communication time and
//! volume). Every rank writes its file of each snapshot (`snapshot_t<time>.<rank>.hdf5`, one
//! set per snapshot time, readable whole from any of its files). Column-density images are
//! each rank's projection, summed over the ranks and drawn by rank 0.

use crate::{Error, Result, Scene};
use std::path::Path;
use std::time::Instant;
use treesph_analysis::diagnostics::{csv, Diagnostics};
use treesph_analysis::profiles::{ProfileSums, RadialProfiles};
use treesph_core::comm::{Collectives, Communicator};
use treesph_core::{Counter, Kind, Module, Particles, WorkLog};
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
    /// The radial profiles at `output.profile_time`, if the scene asks for them (the same on
    /// every rank).
    pub profiles: Option<RadialProfiles>,
    /// The rows of `energy.csv`.
    pub rows: Vec<Diagnostics>,
    /// The rows of `sinks.csv` (rank 0's; empty on the other ranks).
    pub sink_rows: Vec<treesph_driver::simulation::SinkRow>,
}

fn unsupported(field: &str, what: &str) -> Error {
    Error::field(field, format!("{what} is not supported across ranks yet: run it on one rank"))
}

/// Checks that a distributed run can run `scene`.
pub fn check_supported(scene: &Scene) -> Result<()> {
    scene.validate()?;
    if scene.gravity.is_some_and(|g| g.solver != SolverKind::BarnesHut) {
        return Err(unsupported("gravity.solver", "direct summation"));
    }
    if scene.sinks.is_some_and(|s| s.at_sync_points) && scene.integrator.timesteps == TimestepMode::Individual {
        return Err(Error::field(
            "sinks.at_sync_points",
            "sinks acting at the sync points inside macro steps are not supported across ranks yet: set it to \
             false (sinks then act at the macro steps' ends, where every particle is synchronised) or run on one rank",
        ));
    }
    if scene.gravity.is_none() && scene.hydro.is_none() && scene.external_potential.is_none() {
        return Err(Error::field(
            "gravity",
            "a scene without gravity, hydro or an external potential has nothing to compute",
        ));
    }
    Ok(())
}

/// The scene's settings a new or resumed [`DistributedRun`] takes after it is made: the
/// timestep limiter, the external potential and the sinks (a new run evaluates its forces
/// again with them: `fresh`).
fn configured<'c, C: Communicator + ?Sized>(
    mut run: DistributedRun<'c, C>,
    scene: &Scene,
    fresh: bool,
) -> std::result::Result<DistributedRun<'c, C>, treesph_core::CoreError> {
    run.set_limiter(scene.integrator.limiter);
    if let Some(potential) = scene.external_potential {
        run.set_external_potential(potential)?;
    }
    if let Some((gravity, sinks)) = treesph_driver::simulation::sink_modules(scene) {
        run.set_sinks(gravity, sinks, fresh)?;
    }
    Ok(run)
}

/// Where a run across ranks is, beside its checkpoint files: what `treesph resume` needs that
/// the ranks' states do not hold. Written by rank 0 with every checkpoint.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Progress {
    steps: u64,
    max_energy_error: f64,
    last_row: f64,
    next_snapshot: usize,
    /// The rows of `energy.csv` so far (the serial driver's columns).
    rows: Vec<Diagnostics>,
    /// The last step's size.
    dt: f64,
    /// The radial profiles at `output.profile_time`, once measured.
    #[serde(default)]
    profiles: Option<RadialProfiles>,
    /// Wall time and particle-updates of the run before this process took it over (resumed
    /// runs; written with each checkpoint).
    wall_before: f64,
    updates_before: u64,
    /// The energy sinks took out of the particles so far (`energy.csv`'s `removed_energy`).
    #[serde(default)]
    removed_energy: f64,
    /// The rows of `sinks.csv` so far (rank 0 holds every sink).
    #[serde(default)]
    sink_rows: Vec<treesph_driver::simulation::SinkRow>,
    /// How many of `output.column_density`'s times have their image.
    #[serde(default)]
    next_image: usize,
}

/// The checkpoint files' base name in a run directory (`checkpoint.<rank>.ckpt`).
const CHECKPOINT: &str = "checkpoint";

/// Runs `scene` on `comm`'s ranks into `out_dir`. Collective.
pub fn run_on_ranks<C: Communicator + ?Sized>(comm: &C, scene: Scene, out_dir: &Path) -> Result<RanksSummary> {
    check_supported(&scene)?;
    let physics = |source| Error::Physics { time: 0.0, step: 0, source };
    let ic = treesph_driver::simulation::initial_conditions(&scene)?;
    let all = treesph_driver::simulation::particles_from(ic, &scene, &mut treesph_core::WorkLog::new())?;
    if all.count(Kind::Sink) > 0 && scene.sinks.is_none() {
        return Err(unsupported("initial_conditions", "sink particles without a sinks block"));
    }
    if all.count(Kind::Gas) + all.count(Kind::Collisionless) == 0 {
        // The decomposition divides the gas and collisionless particles; sinks stay on rank 0.
        return Err(unsupported("initial_conditions", "a run of sink particles alone"));
    }
    let (rank, ranks) = (comm.rank(), comm.size());
    let mut keep = vec![false; all.len()];
    for kind in Kind::ALL {
        for (k, i) in all.range(kind).enumerate() {
            // Sinks live on rank 0 (`DistributedRun::set_sinks`).
            keep[i] = if kind == Kind::Sink { rank == 0 } else { k % ranks == rank };
        }
    }
    let share = all.select(&keep);
    drop(all);
    std::fs::create_dir_all(out_dir).map_err(|e| Error::File(treesph_io::IoError::os(out_dir, e)))?;
    if rank == 0 {
        let json = serde_json::to_string_pretty(&scene).unwrap_or_default();
        treesph_io::write_atomically(&out_dir.join("scene.json"), json.as_bytes())?;
    }
    let hydro = treesph_driver::simulation::hydro_scheme(&scene);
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
    let run = configured(run, &scene, true).map_err(physics)?;
    let mut progress = Progress {
        steps: 0,
        max_energy_error: 0.0,
        last_row: 0.0,
        next_snapshot: 0,
        rows: Vec::new(),
        dt: 0.0,
        wall_before: 0.0,
        updates_before: 0,
        profiles: None,
        removed_energy: 0.0,
        sink_rows: Vec::new(),
        next_image: 0,
    };
    progress.rows.push(row(&run, &progress, 0.0));
    record_sinks(&run, &mut progress);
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
    let hydro = treesph_driver::simulation::hydro_scheme(&scene);
    let run = DistributedRun::resume(
        comm,
        &dir.join(CHECKPOINT),
        scene.gravity,
        hydro,
        scene.integrator.max_step,
        scene.distributed.top_leaves_per_rank,
        scene.distributed.repartition_threshold,
    )
    .and_then(|run| configured(run, &scene, false))
    .map_err(|source| Error::Physics { time: 0.0, step: progress.steps, source })?;
    continue_run(comm, &scene, dir, run, progress)
}

/// One row of `energy.csv` (the serial driver's [`Diagnostics`]), `wall` seconds into this
/// process's part of the run. Collective.
fn row<C: Communicator + ?Sized>(run: &DistributedRun<'_, C>, progress: &Progress, wall: f64) -> Diagnostics {
    let t = run.totals();
    let updates = progress.updates_before + global_updates(run);
    Diagnostics {
        time: run.time,
        step: progress.steps,
        dt: progress.dt,
        updates,
        kinetic: t.kinetic,
        thermal: t.thermal,
        potential: t.potential,
        total: t.kinetic + t.thermal + t.potential,
        removed_energy: progress.removed_energy,
        momentum: t.momentum,
        angular_momentum: t.angular_momentum,
        // The slowest rank's clock, so that every rank holds the same row.
        wall_time: progress.wall_before + run.comm().max_f64(&[wall])[0],
    }
}

/// Rank 0 adds a row of `sinks.csv` for each sink (it holds them all) at the run's time.
fn record_sinks<C: Communicator + ?Sized>(run: &DistributedRun<'_, C>, progress: &mut Progress) {
    if run.comm().rank() == 0 {
        progress.sink_rows.extend(treesph_driver::simulation::sink_rows(&run.particles, run.time));
    }
}

/// Particle-updates over all ranks since this process's part of the run began. Collective.
fn global_updates<C: Communicator + ?Sized>(run: &DistributedRun<'_, C>) -> u64 {
    run.comm().sum_u64(&[run.work().get(Counter::ParticleUpdates)])[0]
}

/// The run loop from `progress` on: steps to the scene's end, rows of `energy.csv`, snapshots,
/// the radial profiles at `output.profile_time`, checkpoints every `output.checkpoint_minutes`
/// of wall time (0: after every step); at the end the plots and `work.txt`.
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
    let images = scene.output.column_density.as_ref();
    let mut image_times: Vec<f64> =
        images.map_or(Vec::new(), |c| c.times.iter().copied().filter(|t| *t <= scene.end_time).collect());
    image_times.sort_by(f64::total_cmp);
    let profile_time = scene.output.profile_time.filter(|t| *t <= scene.end_time);
    let gamma = treesph_driver::simulation::scene_gamma(scene);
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
    let energy_csv = |rows: &[Diagnostics]| -> Result<()> {
        Ok(treesph_io::write_atomically(&out_dir.join("energy.csv"), csv(rows).as_bytes())?)
    };
    // The events due at the run's time (a resumed run has done those before it).
    let events = |run: &DistributedRun<'_, C>, progress: &mut Progress, snapshots: &mut Vec<_>| -> Result<()> {
        while progress.next_snapshot < snapshot_times.len()
            && snapshot_times[progress.next_snapshot] <= run.time * (1.0 + 1e-12)
        {
            write(run, snapshots)?;
            progress.next_snapshot += 1;
        }
        while progress.next_image < image_times.len() && image_times[progress.next_image] <= run.time * (1.0 + 1e-12) {
            // Each rank projects its gas; the grids are summed and rank 0 (which holds every
            // sink) draws them.
            let spec = images.expect("image times come from the spec");
            let local = treesph_driver::simulation::column_density_grid(&run.particles, scene, spec);
            let grid = comm.sum_f64(&local);
            let mass = run.totals().mass;
            if rank == 0 {
                let path = out_dir.join(format!("column_density_t{:.3}.png", run.time));
                treesph_driver::simulation::draw_column_density(
                    &grid,
                    &run.particles,
                    mass,
                    scene,
                    spec,
                    run.time,
                    &path,
                )?;
            }
            progress.next_image += 1;
        }
        if progress.profiles.is_none() && profile_time.is_some_and(|t| t <= run.time * (1.0 + 1e-12)) {
            progress.profiles = Some(radial_profiles(comm, &run.particles, gamma));
        }
        Ok(())
    };
    events(&run, &mut progress, &mut snapshots)?;
    let checkpoint_every = 60.0 * scene.output.checkpoint_minutes;
    let mut last_checkpoint = Instant::now();
    let mut bytes_sent = 0u64;
    let steps_before = progress.steps;
    while run.time < scene.end_time * (1.0 - 1e-12) {
        let mut until = scene.end_time;
        if let Some(&t) = snapshot_times.get(progress.next_snapshot) {
            until = until.min(t);
        }
        if let Some(&t) = image_times.get(progress.next_image) {
            until = until.min(t);
        }
        if let (Some(t), None) = (profile_time, &progress.profiles) {
            until = until.min(t);
        }
        let (syncs, shortest, report) = if scene.integrator.timesteps == TimestepMode::Individual {
            // A macro step of the largest step, as the serial driver takes it.
            let top = treesph_driver::simulation::step_within(scene.integrator.max_step, until - run.time);
            let (steps, report) =
                run.macro_step(top, scene.integrator.min_step).map_err(physics(run.time, progress.steps))?;
            (steps.syncs, steps.shortest_step, report)
        } else {
            let dt = run.timestep().min(until - run.time);
            (1, dt, run.step(dt).map_err(physics(run.time, progress.steps))?)
        };
        bytes_sent += report.bytes_sent;
        progress.steps += syncs;
        progress.dt = shortest;
        // Sinks merge, accrete and form where every particle is synchronised, as in the serial
        // driver (which then evaluates the forces of the changed set again).
        let sinks = run.apply_sinks().map_err(physics(run.time, progress.steps))?;
        progress.removed_energy += sinks.removed_energy;
        // The serial driver's rule, so that both write the same rows.
        let interval = scene.output.diagnostics_interval;
        if interval == 0.0 || run.time >= progress.last_row + interval * (1.0 - 1e-9) || run.time >= scene.end_time {
            let r = row(&run, &progress, start.elapsed().as_secs_f64());
            progress.rows.push(r);
            progress.last_row = run.time;
            record_sinks(&run, &mut progress);
        }
        events(&run, &mut progress, &mut snapshots)?;
        // Every rank checkpoints on the same step: rank 0's clock decides.
        let due = rank == 0 && last_checkpoint.elapsed().as_secs_f64() >= checkpoint_every;
        if comm.max_f64(&[if due { 1.0 } else { 0.0 }])[0] > 0.0 {
            run.write_checkpoint(&out_dir.join(CHECKPOINT)).map_err(physics(run.time, progress.steps))?;
            let saved = Progress {
                wall_before: progress.wall_before + start.elapsed().as_secs_f64(),
                updates_before: progress.updates_before + global_updates(&run),
                ..progress.clone()
            };
            if rank == 0 {
                let json = serde_json::to_string(&saved).unwrap_or_default();
                treesph_io::write_atomically(&out_dir.join("progress.json"), json.as_bytes())?;
                energy_csv(&progress.rows)?;
            }
            last_checkpoint = Instant::now();
        }
    }
    if progress.last_row < run.time {
        let r = row(&run, &progress, start.elapsed().as_secs_f64());
        progress.rows.push(r);
        progress.last_row = run.time;
        record_sinks(&run, &mut progress);
    }
    // Counting the energy sinks removed, as the serial driver does.
    progress.max_energy_error =
        treesph_driver::simulation::max_energy_error(&progress.rows).max(progress.max_energy_error);
    let particles = run.totals().count;
    let work = work_table(comm, &run, progress.steps - steps_before, bytes_sent);
    if rank == 0 {
        let output = Instant::now();
        energy_csv(&progress.rows)?;
        if scene.output.plots {
            treesph_plots::energy_plots(out_dir, &scene.name, &progress.rows)?;
        }
        if let (Some(p), Some(t)) = (&progress.profiles, profile_time) {
            treesph_io::write_atomically(&out_dir.join("profiles.csv"), p.to_csv().as_bytes())?;
            if scene.output.plots {
                let reference = treesph_problems::evrard::reference_for(&scene.name, t, gamma);
                treesph_plots::profile_plot(out_dir, p, t, reference.as_ref())?;
            }
        }
        if !progress.sink_rows.is_empty() {
            let csv = treesph_driver::simulation::sinks_csv(&progress.sink_rows);
            treesph_io::write_atomically(&out_dir.join("sinks.csv"), csv.as_bytes())?;
        }
        if let Some(sinks) = run.sink_particles() {
            eprintln!("{}", treesph_core::SourceTerms::summary(sinks).unwrap_or_default());
        }
        let report = format!("{work}output (rank 0's plots and tables) {:.3} s\n", output.elapsed().as_secs_f64());
        treesph_io::write_atomically(&out_dir.join("work.txt"), report.as_bytes())?;
        eprintln!(
            "treesph: `{}` on {ranks} ranks: {} steps to t = {:.4} in {:.1} s, {particles} particles, max |dE/E0| = {:.2e}; energy.csv, work.txt and {} snapshot sets in {}",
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
        profiles: progress.profiles,
        rows: progress.rows,
        sink_rows: progress.sink_rows,
    })
}

/// The radial profiles of the gas on all ranks: each rank's bin sums, added in rank order.
/// Collective.
fn radial_profiles<C: Communicator + ?Sized>(comm: &C, particles: &Particles, gamma: f64) -> RadialProfiles {
    const BINS: usize = treesph_analysis::profiles::PROFILE_BINS;
    let local = ProfileSums::of(particles, gamma, BINS);
    let sums = comm.sum_f64(&[local.density.as_slice(), &local.radial_velocity, &local.entropy].concat());
    let all = ProfileSums {
        density: sums[..BINS].to_vec(),
        radial_velocity: sums[BINS..2 * BINS].to_vec(),
        entropy: sums[2 * BINS..].to_vec(),
        count: comm.sum_u64(&local.count),
    };
    RadialProfiles::from_sums(&all)
}

/// The serial driver's work table for a run across ranks: each module's time on the slowest
/// rank, each counter summed over the ranks, then the communication time and volume.
/// Collective.
fn work_table<C: Communicator + ?Sized>(comm: &C, run: &DistributedRun<'_, C>, steps: u64, bytes_sent: u64) -> String {
    let work = run.work();
    let times: Vec<f64> = Module::ALL.iter().map(|&m| work.elapsed(m).as_secs_f64()).collect();
    let slowest = comm.max_f64(&times);
    let counts = comm.sum_u64(&Counter::ALL.map(|c| work.get(c)));
    let communication = comm.max_f64(&[run.communication_time().as_secs_f64()])[0];
    let mean_bytes = comm.sum_f64(&[bytes_sent as f64])[0] / (comm.size() as f64 * steps.max(1) as f64);
    let mut merged = WorkLog::new();
    for (&module, t) in Module::ALL.iter().zip(slowest) {
        merged.add_time(module, std::time::Duration::from_secs_f64(t));
    }
    for (&counter, n) in Counter::ALL.iter().zip(counts) {
        merged.count(counter, n);
    }
    format!(
        "{} ranks: module times are the slowest rank's, counters summed over the ranks\n{}\n\
         communication (exchange, decomposition, ghosts; slowest rank) {communication:.3} s\n\
         bytes sent per rank per step (mean over ranks and the {steps} steps) {mean_bytes:.0}\n",
        comm.size(),
        merged.report()
    )
}
