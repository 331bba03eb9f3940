//! SPH loop benchmarks: `cargo bench -p treesph-hydro --features bench`.
//!
//! One `compute` (density solve with its velocity derivatives, then the force loop) over every
//! particle of a clustered sphere, the same distribution as the gravity benchmarks (uniform in
//! a unit sphere with half the particles moved to radius r², a ρ ∝ r^{-3/2} cusp), in Morton
//! order as the driver keeps its particles, with the smoothing lengths converged by two
//! evaluations first (as after a step, the solve then takes one or two Newton iterations).
//! Criterion times the density loop and the force loop separately, from the work log of the
//! same `compute` calls; throughput is particles per second, and the pairs per particle are
//! printed once so that ns per pair can be read off.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use glam::DVec3;
use rand::{rngs::StdRng, Rng, SeedableRng};
use std::time::Duration;
use treesph_core::{Counter, Domain, GasFields, HydroInput, HydroScheme, Module, Targets, WorkLog};
use treesph_hydro::{make_scheme, SphParams};
use treesph_kernels::KernelKind;
use treesph_octree::morton_order;

struct Gas {
    positions: Vec<DVec3>,
    velocities: Vec<DVec3>,
    masses: Vec<f64>,
    gas: GasFields,
    domain: Domain,
}

fn gas(n: usize) -> Gas {
    let mut rng = StdRng::seed_from_u64(42);
    let points: Vec<DVec3> = (0..n)
        .map(|k| loop {
            let p = DVec3::new(rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0));
            if p.length_squared() < 1.0 {
                break if k % 2 == 0 { p * p.length() } else { p };
            }
        })
        .collect();
    let order = morton_order(&points);
    let positions: Vec<DVec3> = order.iter().map(|&i| points[i as usize]).collect();
    // An infall with noise, so that the viscosity and the energy equation act.
    let velocities: Vec<DVec3> =
        positions.iter().map(|p| -0.3 * *p + 0.05 * DVec3::new(rng.gen(), rng.gen(), rng.gen())).collect();
    let h = 2.0 * (64.0 / n as f64).cbrt();
    Gas {
        velocities,
        masses: vec![1.0 / n as f64; n],
        gas: GasFields::new(vec![0.05; n], vec![h; n]),
        positions,
        domain: Domain::open(),
    }
}

fn compute(scheme: &mut dyn HydroScheme, g: &mut Gas) -> WorkLog {
    let input = HydroInput {
        positions: &g.positions,
        velocities: &g.velocities,
        masses: &g.masses,
        domain: &g.domain,
        timesteps: &[],
    };
    let mut work = WorkLog::new();
    scheme.compute(input, &mut g.gas, Targets::All, &mut work).unwrap();
    work
}

fn bench_loops(c: &mut Criterion) {
    let mut group = c.benchmark_group("sph_loops");
    group.sample_size(10).measurement_time(Duration::from_secs(8));
    for n in [10_000, 100_000] {
        let mut g = gas(n);
        let mut scheme = make_scheme(SphParams::for_kernel(KernelKind::CubicSpline));
        compute(scheme.as_mut(), &mut g);
        let work = compute(scheme.as_mut(), &mut g);
        let force_pairs = work.get(Counter::HydroForcePairs);
        let density_pairs = work.get(Counter::HydroPairs) - force_pairs;
        eprintln!(
            "N = {n}: {:.1} density neighbours and {:.1} force pairs per particle",
            density_pairs as f64 / n as f64,
            force_pairs as f64 / n as f64
        );
        group.throughput(Throughput::Elements(n as u64));
        for (name, module) in [("density", Module::Density), ("forces", Module::HydroForces)] {
            group.bench_with_input(BenchmarkId::new(name, n), &n, |b, _| {
                b.iter_custom(|iterations| {
                    (0..iterations).map(|_| compute(scheme.as_mut(), &mut g).elapsed(module)).sum()
                })
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench_loops);
criterion_main!(benches);
