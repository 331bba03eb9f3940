//! The Plummer sphere of the `plummer` scene (16,384 particles rescaled to virial equilibrium,
//! geometric θ = 0.8 with quadrupoles, ε = 0.01, Δt ≤ 0.02) over ten crossing times on any
//! number of MPI ranks, against the serial suite's bars on its Lagrangian radii: the
//! least-squares trend of r10 and r50 within 1 %, of r90 within 2 %
//! (`plummer_lagrangian_radii_show_no_secular_drift_over_ten_crossing_times`).
//!
//! ```text
//! cargo build --release -p treesph-distributed --features mpi --example plummer_ranks
//! RAYON_NUM_THREADS=1 mpirun -n 2 target/release/examples/plummer_ranks [particles]
//! ```

use std::time::Instant;
use treesph_core::comm::{Collectives, Communicator};
use treesph_core::{DVec3, Particles};
use treesph_distributed::mpi::MpiCommunicator;
use treesph_distributed::DistributedRun;
use treesph_gravity::{GravityParams, Opening};

fn main() {
    let comm = MpiCommunicator::initialize().expect("MPI initialises once");
    let n: usize = std::env::args().nth(1).map_or(16_384, |a| a.parse().expect("particles: an integer"));
    // The scene's sample: N-body units (M = G = 1, E = −1/4, a = 3π/16), rescaled so that
    // W = −3π/32 M²/a and 2K = |W| exactly.
    let scale = 3.0 * std::f64::consts::PI / 16.0;
    let mut ic = treesph_ics::plummer_sphere(n, 1.0, scale, 1);
    let potential = treesph_ics::plummer::pairwise_potential_energy(&ic.positions, &ic.masses);
    treesph_ics::plummer::scale_to_virial_equilibrium(&mut ic, potential, -3.0 * std::f64::consts::PI / 32.0 / scale);
    let mine: Vec<usize> = (comm.rank()..n).step_by(comm.size()).collect();
    let mut share = Particles::new(
        mine.iter().map(|&i| ic.positions[i]).collect(),
        mine.iter().map(|&i| ic.velocities[i]).collect(),
        mine.iter().map(|&i| ic.masses[i]).collect(),
    );
    share.ids = mine.iter().map(|&i| i as u64).collect();
    let params = GravityParams {
        opening: Opening::Geometric { theta: 0.8 },
        softening: 0.01,
        timestep_eta: 0.025,
        ..Default::default()
    };
    let start = Instant::now();
    let (mut run, _) = DistributedRun::new(&comm, share, Some(params), None, 0.02).expect("a valid run");
    let radii_now = |run: &DistributedRun<'_, MpiCommunicator>| {
        let flat: Vec<f64> =
            run.particles.positions.iter().zip(&run.particles.masses).flat_map(|(x, m)| [x.x, x.y, x.z, *m]).collect();
        let all = comm.all_gather_f64(&flat).concat();
        let positions: Vec<DVec3> = all.chunks_exact(4).map(|c| DVec3::new(c[0], c[1], c[2])).collect();
        let masses: Vec<f64> = all.chunks_exact(4).map(|c| c[3]).collect();
        treesph_analysis::measures::lagrangian_radii_of(&positions, &masses, &[0.1, 0.5, 0.9])
    };
    let energy = |run: &DistributedRun<'_, MpiCommunicator>| {
        let t = run.totals();
        t.kinetic + t.potential
    };
    let e0 = energy(&run);
    let mut radii = vec![(0.0, radii_now(&run))];
    let end = 10.0 * 2.0 * std::f64::consts::SQRT_2;
    let (mut steps, mut worst_energy, mut bytes) = (0, 0.0f64, 0u64);
    while run.time < end * (1.0 - 1e-12) {
        let dt = run.timestep().min(end - run.time);
        bytes += run.step(dt).expect("a step").bytes_sent;
        steps += 1;
        radii.push((run.time, radii_now(&run)));
        worst_energy = worst_energy.max(((energy(&run) - e0) / e0).abs());
    }
    let wall = start.elapsed().as_secs_f64();
    if comm.rank() == 0 {
        let (max_drift, trend) = treesph_problems::plummer::radius_drift(&radii);
        println!(
            "Plummer, {n} particles, {} ranks × {} threads: {steps} steps to t = {:.3} in {wall:.1} s; max |ΔE/E0| {worst_energy:.2e}; {:.2} MB sent per step by rank 0",
            comm.size(),
            rayon::current_num_threads(),
            run.time,
            bytes as f64 / steps as f64 / 1e6
        );
        println!(
            "Lagrangian radii r10 / r50 / r90: max deviation {:.2} / {:.2} / {:.2} %, trend {:+.2} / {:+.2} / {:+.2} % (bars 1 / 1 / 2 %): {}",
            100.0 * max_drift[0],
            100.0 * max_drift[1],
            100.0 * max_drift[2],
            100.0 * trend[0],
            100.0 * trend[1],
            100.0 * trend[2],
            if trend[0].abs() < 0.01 && trend[1].abs() < 0.01 && trend[2].abs() < 0.02 { "met" } else { "MISSED" }
        );
    }
}
