//! Under `mpirun -n R`: the Evrard collapse on R ranks equals the single-rank run, which rank 0
//! also computes. One step of the 10⁴-particle lattice (per-particle density and acceleration
//! within 1e-10), and 100 steps of the 1472-particle lattice (energies within 1e-8; count,
//! identifiers and mass conserved), and four macro steps of individual time steps on the 1472
//! lattice (the same sync points and particle-updates, energies within 1e-10). A binary of its own without the test harness (MPI
//! initialises once per process); prints the plain `N passed, N failed` line from rank 0.

mod common;

use common::*;
use treesph_core::comm::{Collectives, Communicator, SingleRank};
use treesph_core::DVec3;
use treesph_distributed::mpi::MpiCommunicator;

/// Every rank's (id, density, acceleration), gathered.
fn gather(comm: &MpiCommunicator, mine: &PerParticle) -> PerParticle {
    let flat: Vec<f64> = mine.iter().flat_map(|(id, rho, a)| [*id as f64, *rho, a.x, a.y, a.z]).collect();
    comm.all_gather_f64(&flat)
        .iter()
        .flat_map(|r| r.chunks_exact(5).map(|c| (c[0] as u64, c[1], DVec3::new(c[2], c[3], c[4]))).collect::<Vec<_>>())
        .collect()
}

fn main() {
    let comm = MpiCommunicator::initialize().expect("MPI initialises once");
    let ranks = comm.size();
    // One step, 10^4 particles (GADGET's lattice of 27³ cells: 10,306).
    let one = evrard_run(&comm, 27, 1);
    let all = gather(&comm, &one.first);
    // A hundred steps, 1472 particles.
    let hundred = evrard_run(&comm, 14, 100);
    let ids: Vec<f64> = hundred.ids.iter().map(|&i| i as f64).collect();
    let all_ids: Vec<u64> = comm.all_gather_f64(&ids).concat().into_iter().map(|i| i as u64).collect();
    // Individual time steps: four macro steps of 0.1, 1472 particles.
    let individual = evrard_individual_run(&comm, 14, 4, 0.1);
    let individual_ids: Vec<f64> = individual.ids.iter().map(|&i| i as f64).collect();
    let individual_ids: Vec<u64> =
        comm.all_gather_f64(&individual_ids).concat().into_iter().map(|i| i as u64).collect();
    let mut failed = 0;
    if comm.rank() == 0 {
        let serial_individual = evrard_individual_run(&SingleRank, 14, 4, 0.1);
        let (individual_energy, individual_same) = compare_energy_curves(&individual.curve, &serial_individual.curve);
        println!(
            "individual steps to t = 0.4: {} sync points, {} particle-updates on {ranks} ranks ({} and {} on one); energies {individual_energy:.1e}",
            individual.syncs, individual.updates, serial_individual.syncs, serial_individual.updates
        );
        let serial_one = evrard_run(&SingleRank, 27, 1);
        let serial_hundred = evrard_run(&SingleRank, 14, 100);
        let (density, acceleration) = compare_particles(all, &serial_one.first);
        let (energy, same) = compare_energy_curves(&hundred.curve, &serial_hundred.curve);
        println!(
            "mpi_evrard on {ranks} ranks: one step of {} particles: density {density:.1e}, acceleration {acceleration:.1e}; \
             100 steps (to t = {:.3}): energies {energy:.1e}; ghosts up to {} (10^4, rank 0); {} bytes sent by rank 0",
            serial_one.ids.len(),
            serial_hundred.curve[100].0,
            one.ghosts,
            comm.bytes_sent()
        );
        let checks = [
            (
                "one step: per-particle density and acceleration within 1e-10 of one rank",
                density < 1e-10 && acceleration < 1e-10,
            ),
            ("100 steps: energies within 1e-8 of one rank, times, masses and counts agree", energy < 1e-8 && same),
            ("identifiers conserved across every exchange", ids_complete(all_ids, serial_hundred.ids.len())),
            (
                "individual steps: the same sync points and particle-updates as one rank, energies within 1e-10",
                individual.syncs == serial_individual.syncs
                    && individual.updates == serial_individual.updates
                    && individual_energy < 1e-10
                    && individual_same
                    && ids_complete(individual_ids, serial_individual.ids.len()),
            ),
        ];
        for (name, ok) in &checks {
            println!("{} {name}", if *ok { "ok  " } else { "FAIL" });
        }
        failed = checks.iter().filter(|c| !c.1).count() as u64;
        println!("{} passed, {failed} failed", checks.len() as u64 - failed);
    }
    let failed = comm.sum_u64(&[failed])[0];
    drop(comm);
    if failed > 0 {
        std::process::exit(1);
    }
}
