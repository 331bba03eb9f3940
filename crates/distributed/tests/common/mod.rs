//! What the thread-rank and MPI tests share: a Plummer sphere split between ranks, and the
//! comparison of a distributed run with the serial one.

#![allow(dead_code)]

use treesph_core::comm::{Communicator, SingleRank};
use treesph_core::{DVec3, Particles};
use treesph_distributed::GravityRun;
use treesph_gravity::GravityParams;

/// The gravity of the tests: softened, geometric θ = 0.5, quadrupoles (the defaults).
pub fn params() -> GravityParams {
    GravityParams { softening: 0.02, ..Default::default() }
}

/// A Plummer sphere of `n` particles (G = M = a = 1, in virial equilibrium), identifiers
/// 0..n; rank `rank` of `ranks` starts with every `ranks`-th particle, as if it had read a
/// strided share of an initial-conditions file.
pub fn plummer_share(n: usize, rank: usize, ranks: usize) -> Particles {
    let ic = treesph_ics::plummer_sphere(n, 1.0, 1.0, 11);
    let mine: Vec<usize> = (rank..n).step_by(ranks).collect();
    let mut p = Particles::new(
        mine.iter().map(|&i| ic.positions[i]).collect(),
        mine.iter().map(|&i| ic.velocities[i]).collect(),
        mine.iter().map(|&i| ic.masses[i]).collect(),
    );
    p.ids = mine.iter().map(|&i| i as u64).collect();
    p
}

/// Per step: kinetic, potential, |momentum|, particle count.
pub type Curve = Vec<(f64, f64, f64, u64)>;

/// A run of `steps` steps of `dt` on `comm`'s ranks: the energy curve, and the
/// accelerations of the first evaluation keyed by particle identifier.
pub fn run<C: Communicator + ?Sized>(comm: &C, n: usize, steps: usize, dt: f64) -> (Curve, Vec<(u64, DVec3)>, f64) {
    let share = plummer_share(n, comm.rank(), comm.size());
    let (mut run, report) = GravityRun::new(comm, share, params()).expect("a valid run");
    let first: Vec<(u64, DVec3)> = run.particles.ids.iter().copied().zip(run.particles.accelerations.iter().copied()).collect();
    let mut curve = Vec::new();
    let mut worst_imbalance = report.imbalance;
    for _ in 0..steps {
        let (k, w, p, count) = run.totals();
        curve.push((k, w, p.length(), count));
        let report = run.step(dt).expect("a step");
        worst_imbalance = worst_imbalance.max(report.imbalance);
    }
    let (k, w, p, count) = run.totals();
    curve.push((k, w, p.length(), count));
    (curve, first, worst_imbalance)
}

/// The same run on one rank.
pub fn serial(n: usize, steps: usize, dt: f64) -> (Curve, Vec<(u64, DVec3)>, f64) {
    run(&SingleRank, n, steps, dt)
}

/// Largest relative difference of the energies (kinetic, potential and total) of two curves,
/// and whether the particle counts agree at every step.
pub fn compare_curves(a: &Curve, b: &Curve) -> (f64, bool) {
    let mut worst: f64 = 0.0;
    let mut counts = true;
    for (x, y) in a.iter().zip(b) {
        worst = worst.max(((x.0 - y.0) / y.0).abs()).max(((x.1 - y.1) / y.1).abs());
        worst = worst.max(((x.0 + x.1) - (y.0 + y.1)).abs() / (y.0 + y.1).abs());
        counts &= x.3 == y.3;
    }
    (worst, counts && a.len() == b.len())
}

/// Largest relative difference of accelerations, matched by identifier.
pub fn compare_forces(mut a: Vec<(u64, DVec3)>, b: &[(u64, DVec3)]) -> f64 {
    a.sort_by_key(|x| x.0);
    let mut b = b.to_vec();
    b.sort_by_key(|x| x.0);
    assert_eq!(a.len(), b.len(), "the same particles");
    a.iter().zip(&b).map(|(x, y)| {
        assert_eq!(x.0, y.0, "the same identifiers");
        (x.1 - y.1).length() / y.1.length()
    }).fold(0.0, f64::max)
}
