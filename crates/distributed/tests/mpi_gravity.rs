//! Under `mpirun -n R`: a distributed gravity run equals the serial one, which each rank also
//! computes for itself. A binary of its own without the test harness, since MPI initialises
//! once per process; it prints the plain `N passed, N failed` line from rank 0 and exits
//! non-zero on any rank's failure.
//!
//! `cargo test -p treesph-distributed --features mpi --test mpi_gravity` with cargo's runner
//! set to `mpirun -n 2` (`.ci/run` shows how).

mod common;

use common::*;
use treesph_core::comm::{Collectives, Communicator};
use treesph_distributed::mpi::MpiCommunicator;

fn main() {
    let comm = MpiCommunicator::initialize().expect("MPI initialises once");
    let (n, steps, dt) = (2000, 20, 0.0025);
    let (serial_curve, serial_forces, _) = serial(n, steps, dt);
    let (curve, forces, imbalance) = run(&comm, n, steps, dt);
    // Every rank checks the forces of all particles: gather them by identifier.
    let mine: Vec<f64> = forces.iter().flat_map(|(id, a)| [*id as f64, a.x, a.y, a.z]).collect();
    let all: Vec<(u64, treesph_core::DVec3)> = comm
        .all_gather_f64(&mine)
        .iter()
        .flat_map(|r| {
            r.chunks_exact(4).map(|c| (c[0] as u64, treesph_core::DVec3::new(c[1], c[2], c[3]))).collect::<Vec<_>>()
        })
        .collect();
    let force_difference = compare_forces(all, &serial_forces);
    let (energy_difference, counts) = compare_curves(&curve, &serial_curve);
    let checks = [
        ("forces equal the serial ones to 1e-12 relative", force_difference < 1e-12),
        ("energies equal the serial curve to 1e-10 relative", energy_difference < 1e-10),
        ("the particle count is conserved at every step", counts),
        ("the decomposition is balanced (max/mean cost < 1.3)", imbalance < 1.3),
    ];
    let failed = comm.sum_u64(&[checks.iter().filter(|c| !c.1).count() as u64])[0];
    if comm.rank() == 0 {
        println!(
            "mpi_gravity on {} ranks: forces differ by {force_difference:.1e}, energies by {energy_difference:.1e}, imbalance {imbalance:.3}, {} bytes sent by rank 0",
            comm.size(),
            comm.bytes_sent()
        );
        for (name, ok) in &checks {
            println!("{} {name}", if *ok { "ok  " } else { "FAIL" });
        }
        let total = checks.len() as u64 * comm.size() as u64;
        println!("{} passed, {failed} failed", total - failed);
    }
    if failed > 0 {
        std::process::exit(1);
    }
}
