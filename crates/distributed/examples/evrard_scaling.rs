//! Strong scaling of the Evrard collapse over MPI ranks: wall time, communication volume,
//! ghosts and load balance per step.
//!
//! ```text
//! cargo build --release -p treesph-distributed --features mpi --example evrard_scaling
//! RAYON_NUM_THREADS=1 mpirun -n 2 target/release/examples/evrard_scaling [particles] [steps]
//! ```
//! `particles` sample the Evrard sphere at random (default 10⁵), `steps` are the global steps
//! timed after the two initial evaluations (default 5).

#[path = "../tests/common/mod.rs"]
mod common;

use common::*;
use std::time::Instant;
use treesph_core::comm::{Collectives, Communicator};
use treesph_distributed::mpi::MpiCommunicator;
use treesph_distributed::DistributedRun;

fn main() {
    let comm = MpiCommunicator::initialize().expect("MPI initialises once");
    let mut args = std::env::args().skip(1);
    let particles: usize = args.next().map_or(100_000, |a| a.parse().expect("particles: an integer"));
    let steps: usize = args.next().map_or(5, |a| a.parse().expect("steps: an integer"));
    let share = evrard_random_share(particles, comm.rank(), comm.size());
    let start = Instant::now();
    let (mut run, first) =
        DistributedRun::new(&comm, share, Some(evrard_gravity()), Some(evrard_hydro()), 0.01).expect("a valid run");
    let setup = start.elapsed().as_secs_f64();
    let (mut wall, mut bytes, mut ghosts, mut imbalance, mut measured) = (0.0, 0u64, 0usize, 0.0f64, 0.0f64);
    let (mut gravity_bytes, mut hydro_bytes) = (0u64, 0u64);
    let mut particles = first.particles;
    for _ in 0..steps {
        let dt = run.timestep();
        let t0 = Instant::now();
        let report = run.step(dt).expect("a step");
        wall += t0.elapsed().as_secs_f64();
        bytes += report.bytes_sent;
        gravity_bytes += report.bytes_gravity;
        hydro_bytes += report.bytes_hydro;
        ghosts = ghosts.max(report.ghosts);
        imbalance = imbalance.max(report.imbalance);
        measured = measured.max(report.measured_imbalance);
        particles = report.particles;
    }
    let per_step = |b: u64| b as f64 / steps as f64 / 1e6;
    let per_rank = comm.all_gather_f64(&[
        wall / steps as f64,
        per_step(bytes),
        per_step(bytes - gravity_bytes - hydro_bytes),
        per_step(gravity_bytes),
        per_step(hydro_bytes),
        ghosts as f64,
        particles as f64,
    ]);
    let totals = run.totals();
    if comm.rank() == 0 {
        println!(
            "Evrard, {} particles, {} ranks × {} threads, {steps} steps after t = 0 (to t = {:.4}); set-up (two evaluations) {setup:.2} s",
            totals.count,
            comm.size(),
            rayon::current_num_threads(),
            run.time
        );
        println!("rank | s per step | MB sent per step: all, decomposition, gravity, hydro | ghosts | particles");
        for (r, v) in per_rank.iter().enumerate() {
            println!(
                "{r:4} | {:10.3} | {:8.3} {:8.3} {:8.3} {:8.3} | {:6} | {:9}",
                v[0], v[1], v[2], v[3], v[4], v[5], v[6]
            );
        }
        println!("imbalance aimed at {imbalance:.3}, measured {measured:.3}");
    }
}
