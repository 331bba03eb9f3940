//! Strong scaling of the Evrard collapse over MPI ranks: wall time, communication volume,
//! ghosts and load balance per step.
//!
//! ```text
//! cargo build --release -p treesph-distributed --features mpi --example evrard_scaling
//! RAYON_NUM_THREADS=1 mpirun -n 2 target/release/examples/evrard_scaling [grid] [steps]
//! ```
//! `grid` is the stretched lattice's cells per axis (58: 102,000 particles), `steps` the global
//! steps timed after the two initial evaluations.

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
    let grid: usize = args.next().map_or(58, |a| a.parse().expect("grid: an integer"));
    let steps: usize = args.next().map_or(5, |a| a.parse().expect("steps: an integer"));
    let share = evrard_share(grid, comm.rank(), comm.size());
    let start = Instant::now();
    let (mut run, first) =
        DistributedRun::new(&comm, share, Some(evrard_gravity()), Some(evrard_hydro()), 0.01).expect("a valid run");
    let setup = start.elapsed().as_secs_f64();
    let (mut wall, mut bytes, mut ghosts, mut imbalance, mut measured) = (0.0, 0u64, 0usize, 0.0f64, 0.0f64);
    let mut particles = first.particles;
    for _ in 0..steps {
        let dt = run.timestep();
        let t0 = Instant::now();
        let report = run.step(dt).expect("a step");
        wall += t0.elapsed().as_secs_f64();
        bytes += report.bytes_sent;
        ghosts = ghosts.max(report.ghosts);
        imbalance = imbalance.max(report.imbalance);
        measured = measured.max(report.measured_imbalance);
        particles = report.particles;
    }
    let per_rank =
        comm.all_gather_f64(&[wall / steps as f64, bytes as f64 / steps as f64, ghosts as f64, particles as f64]);
    let totals = run.totals();
    if comm.rank() == 0 {
        println!(
            "Evrard, {} particles, {} ranks × {} threads, {steps} steps after t = 0 (to t = {:.4}); set-up (two evaluations) {setup:.2} s",
            totals.count,
            comm.size(),
            rayon::current_num_threads(),
            run.time
        );
        println!("rank | s per step | MB sent per step | ghosts | particles");
        for (r, v) in per_rank.iter().enumerate() {
            println!("{r:4} | {:10.3} | {:16.3} | {:6} | {:9}", v[0], v[1] / 1e6, v[2], v[3]);
        }
        println!("imbalance aimed at {imbalance:.3}, measured {measured:.3}");
    }
}
