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
use treesph_core::comm::Communicator;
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
    let hydro = scene.hydro.map(treesph_hydro::make_scheme);
    let start = Instant::now();
    let (mut run, _) = DistributedRun::with_decomposition(
        comm,
        share,
        scene.gravity,
        hydro,
        scene.integrator.max_step,
        scene.distributed.top_leaves_per_rank,
        scene.distributed.repartition_threshold,
    )
    .map_err(physics)?;

    let energy = |run: &DistributedRun<'_, C>| {
        let t = run.totals();
        (t.kinetic, t.potential, t.thermal, t.mass, t.count)
    };
    let mut rows = Vec::new();
    let record = |run: &DistributedRun<'_, C>, rows: &mut Vec<String>| {
        let (k, w, u, m, n) = energy(run);
        rows.push(format!("{},{k},{w},{u},{},{m},{n}", run.time, k + w + u));
        k + w + u
    };
    let e0 = record(&run, &mut rows);
    let mut max_energy_error: f64 = 0.0;
    let mut snapshot_times: Vec<f64> =
        scene.output.snapshot_times.iter().copied().filter(|t| *t <= scene.end_time).collect();
    snapshot_times.sort_by(f64::total_cmp);
    let mut next_snapshot = 0;
    let mut snapshots = Vec::new();
    let meta = |time: f64| treesph_io::hdf5::Metadata {
        time,
        kernel: scene.hydro.as_ref().map_or("none", |h| h.kernel.name()).to_string(),
        dimension: scene.hydro.as_ref().map_or(3, |h| h.dimensions.max(1) as usize),
        units: scene.output.units,
        parameters_json: serde_json::to_string(&scene).unwrap_or_default(),
        precision: scene.output.snapshot_precision,
        policy: vec![("hydro".into(), scene.hydro.is_some()), ("self gravity".into(), scene.gravity.is_some())],
        file_set: None,
    };
    let write = |run: &DistributedRun<'_, C>, snapshots: &mut Vec<std::path::PathBuf>| -> Result<()> {
        let base = out_dir.join(format!("snapshot_t{:.3}", run.time));
        snapshots.push(write_snapshot(comm, &base, &run.particles, &meta(run.time)).map_err(physics)?);
        Ok(())
    };
    while next_snapshot < snapshot_times.len() && snapshot_times[next_snapshot] <= run.time {
        write(&run, &mut snapshots)?;
        next_snapshot += 1;
    }
    let mut steps = 0u64;
    let mut last_row = 0.0;
    while run.time < scene.end_time * (1.0 - 1e-12) {
        let mut until = scene.end_time;
        if let Some(&t) = snapshot_times.get(next_snapshot) {
            until = until.min(t);
        }
        let dt = run.timestep().min(until - run.time);
        run.step(dt).map_err(|source| Error::Physics { time: run.time, step: steps, source })?;
        steps += 1;
        if run.time - last_row >= scene.output.diagnostics_interval {
            let e = record(&run, &mut rows);
            max_energy_error = max_energy_error.max(((e - e0) / e0).abs());
            last_row = run.time;
        }
        while next_snapshot < snapshot_times.len() && snapshot_times[next_snapshot] <= run.time * (1.0 + 1e-12) {
            write(&run, &mut snapshots)?;
            next_snapshot += 1;
        }
    }
    if last_row < run.time {
        let e = record(&run, &mut rows);
        max_energy_error = max_energy_error.max(((e - e0) / e0).abs());
    }
    let particles = energy(&run).4;
    if rank == 0 {
        let csv = format!("time,kinetic,potential,thermal,total,mass,particles\n{}\n", rows.join("\n"));
        treesph_io::write_atomically(&out_dir.join("energy.csv"), csv.as_bytes())?;
        eprintln!(
            "treesph: `{}` on {ranks} ranks: {steps} steps to t = {:.4} in {:.1} s, {particles} particles, max |dE/E0| = {max_energy_error:.2e}; energy.csv and {} snapshot sets in {}",
            scene.name,
            run.time,
            start.elapsed().as_secs_f64(),
            snapshots.len(),
            out_dir.display()
        );
    }
    Ok(RanksSummary { steps, time: run.time, particles, max_energy_error, snapshots })
}
