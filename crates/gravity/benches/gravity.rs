//! Tree and gravity benchmarks: `cargo bench -p treesph-gravity --features bench` (tree build and neighbour search
//! of treesph-octree, and Barnes–Hut gravity). Throughput is reported as particles
//! (elements) per second. Positions are uniform in a unit sphere with a 1/r² density cusp
//! mixed in (half the particles), a clustered distribution in the spirit of collapse problems.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use glam::DVec3;
use rand::{rngs::StdRng, Rng, SeedableRng};
use std::time::Duration;
use treesph_core::Domain;
use treesph_gravity::{GravityParams, MultipoleOrder, Opening, TreeGravity};
use treesph_octree::{Octree, TreeConfig};

fn positions(n: usize) -> Vec<DVec3> {
    let mut rng = StdRng::seed_from_u64(42);
    (0..n)
        .map(|k| loop {
            let p = DVec3::new(rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0));
            if p.length_squared() < 1.0 {
                // Every other particle moved to radius r^2 (ρ ∝ r^{-3/2} cusp).
                break if k % 2 == 0 { p * p.length() } else { p };
            }
        })
        .collect()
}

const SIZES: [usize; 3] = [10_000, 100_000, 1_000_000];

fn bench_build(c: &mut Criterion) {
    let mut group = c.benchmark_group("tree_build");
    group.sample_size(10).measurement_time(Duration::from_secs(5));
    for n in SIZES {
        let pos = positions(n);
        let masses = vec![1.0 / n as f64; n];
        group.throughput(Throughput::Elements(n as u64));
        // Gravity trees use leaf 4 (the GravityParams default), neighbour trees leaf 16 (the hydro default).
        group.bench_with_input(BenchmarkId::new("with_multipoles", n), &n, |b, _| {
            b.iter(|| Octree::build(&pos, Some(&masses), TreeConfig { leaf_size: 4, multipoles: true }).unwrap())
        });
        group.bench_with_input(BenchmarkId::new("neighbour_only", n), &n, |b, _| {
            b.iter(|| Octree::build(&pos, None, TreeConfig { leaf_size: 16, multipoles: false }).unwrap())
        });
        // A refit (individual steps between rebuilds): the same trees moved to positions
        // drifted by a small homologous contraction, boxes and moments recomputed, no sort.
        let moved: Vec<DVec3> = pos.iter().map(|p| 0.999 * *p).collect();
        for (name, config, m) in [
            ("refit_with_multipoles", TreeConfig { leaf_size: 4, multipoles: true }, Some(&masses[..])),
            ("refit_neighbour_only", TreeConfig { leaf_size: 16, multipoles: false }, None),
        ] {
            let mut tree = Octree::build(&pos, m, config).unwrap();
            let mut flip = false;
            group.bench_with_input(BenchmarkId::new(name, n), &n, |b, _| {
                b.iter(|| {
                    flip = !flip;
                    tree.refit(if flip { &moved } else { &pos }, m).unwrap()
                })
            });
        }
    }
    group.finish();
}

/// Gather search with h chosen for ~50 neighbours from the exact local count: each particle's
/// h is the distance to its 50th neighbour found by growing h on the tree once up front.
fn bench_neighbours(c: &mut Criterion) {
    let mut group = c.benchmark_group("neighbour_search");
    group.sample_size(10).measurement_time(Duration::from_secs(5));
    for n in SIZES {
        let pos = positions(n);
        let tree = Octree::build(&pos, None, TreeConfig { leaf_size: 16, multipoles: false }).unwrap();
        let domain = Domain::open();
        // h for ~50 neighbours from the mean density of each particle's radius shell.
        let radii: Vec<f64> = pos
            .iter()
            .map(|p| {
                let r = p.length().max(1e-3);
                // Mixture density: uniform part (n/2)/(4π/3) plus cusp part 3(n/2)/(8π) r^{-3/2}
                // (a uniform sphere mapped r → r² has M(<s) ∝ s^{3/2}).
                let density = (n as f64 / 2.0) / (4.0 / 3.0 * std::f64::consts::PI)
                    + 3.0 * (n as f64 / 2.0) / (8.0 * std::f64::consts::PI) * r.powf(-1.5);
                (3.0 * 50.0 / (4.0 * std::f64::consts::PI * density)).cbrt()
            })
            .collect();
        let mut total = 0usize;
        for (i, p) in pos.iter().enumerate().step_by((n / 1000).max(1)) {
            tree.for_each_within(&domain, *p, radii[i], |_, _, _| total += 1);
        }
        eprintln!("N = {n}: mean neighbour count {:.1}", total as f64 / (n as f64 / (n / 1000).max(1) as f64));
        group.throughput(Throughput::Elements(n as u64));
        // The same queries in input (random) order and in the tree's (Morton) slot order, the
        // order in which the SPH loops see them (the driver keeps particles Morton-sorted):
        // consecutive queries then walk the same nodes and leaves, which stay in cache.
        let slot_radii: Vec<f64> = tree.order().iter().map(|&i| radii[i as usize]).collect();
        for (name, points, radii) in
            [("gather_50", &pos[..], &radii[..]), ("gather_50_morton_order", tree.slot_positions(), &slot_radii[..])]
        {
            group.bench_with_input(BenchmarkId::new(name, n), &n, |b, _| {
                use rayon::prelude::*;
                b.iter(|| {
                    points
                        .par_iter()
                        .zip(radii.par_iter())
                        .map(|(p, h)| {
                            let mut count = 0u32;
                            tree.for_each_within(&domain, *p, *h, |_, _, r2| count += (r2 >= 0.0) as u32);
                            count as u64
                        })
                        .sum::<u64>()
                })
            });
        }
        // The same queries in groups, one shared walk per tree node of at most `group_size`
        // particles (`SharedCandidates`; the SPH loops group up to 16 consecutive targets).
        // TREESPH_BENCH_GROUP sets another size.
        let group_size: usize = std::env::var("TREESPH_BENCH_GROUP").ok().and_then(|g| g.parse().ok()).unwrap_or(16);
        let node_groups: Vec<(usize, usize)> = tree
            .groups(group_size)
            .iter()
            .map(|&g| {
                let node = &tree.nodes()[g as usize];
                (node.first as usize, (node.first + node.count) as usize)
            })
            .collect();
        group.bench_with_input(BenchmarkId::new("gather_50_shared_walks", n), &n, |b, _| {
            use rayon::prelude::*;
            let points = tree.slot_positions();
            b.iter(|| {
                node_groups
                    .par_iter()
                    .map_init(treesph_octree::SharedCandidates::new, |shared, &(first, end)| {
                        let (points, radii) = (&points[first..end], &slot_radii[first..end]);
                        let lower = points.iter().fold(DVec3::INFINITY, |a, p| a.min(*p));
                        let upper = points.iter().fold(DVec3::NEG_INFINITY, |a, p| a.max(*p));
                        let reach = radii.iter().fold(0.0, |a: f64, h| a.max(*h));
                        tree.collect_shared_gather(&domain, lower, upper, reach, shared);
                        let mut count = 0u64;
                        for (p, h) in points.iter().zip(radii) {
                            tree.for_each_candidate_within_shared(shared, &domain, *p, *h, |_, _, _, inside| {
                                count += inside as u64
                            });
                        }
                        count
                    })
                    .sum::<u64>()
            })
        });
    }
    group.finish();
}

/// The interaction sums alone, on lists that stay in cache (one target against 4,096 entries):
/// the hot loop's cost per entry without the walk, for the README's table of hot loops.
fn bench_interaction_lists(c: &mut Criterion) {
    use treesph_gravity::interactions::{evaluate, evaluate_mixed, MixedLists, NodeList, ParticleList, SimdLevel};
    let mut group = c.benchmark_group("interaction_lists");
    group.sample_size(20).measurement_time(Duration::from_secs(3));
    let n = 4096;
    let mut rng = StdRng::seed_from_u64(5);
    let mut particles = ParticleList::default();
    let mut nodes = NodeList::default();
    for _ in 0..n {
        let p = DVec3::new(rng.gen_range(1.0..2.0), rng.gen_range(1.0..2.0), rng.gen_range(1.0..2.0));
        particles.push(p, 1.0 / n as f64);
        let q: [f64; 6] = std::array::from_fn(|_| rng.gen_range(-1e-6..1e-6));
        nodes.push(p, 1.0 / n as f64, &q);
    }
    let empty_particles = ParticleList::default();
    let empty_nodes = NodeList::default();
    group.throughput(Throughput::Elements(n as u64));
    let point = DVec3::ZERO;
    for level in [SimdLevel::Reference, SimdLevel::detected()] {
        // Sources outside the softening support (the common case; the spline only runs in
        // chunks with a lane inside it).
        group.bench_function(BenchmarkId::new(format!("particles_{level:?}"), n), |b| {
            b.iter(|| evaluate(level, point, None, 1e-3, &particles, &empty_nodes, true))
        });
        group.bench_function(BenchmarkId::new(format!("quadrupole_nodes_{level:?}"), n), |b| {
            b.iter(|| evaluate(level, point, None, 1e-3, &empty_particles, &nodes, true))
        });
    }
    // The same sums in mixed precision (lists rounded to f32 once, as a group walk does).
    let (mut mixed_particles, mut mixed_nodes) = (MixedLists::default(), MixedLists::default());
    mixed_particles.set(&particles, &empty_nodes, DVec3::ZERO, 4.0, 1.0);
    mixed_nodes.set(&empty_particles, &nodes, DVec3::ZERO, 4.0, 1.0);
    let level = SimdLevel::detected();
    let unused = || unreachable!("finite sums");
    group.bench_function(BenchmarkId::new(format!("particles_mixed_{level:?}"), n), |b| {
        b.iter(|| evaluate_mixed(level, point, None, 1e-3, &mixed_particles, true, unused))
    });
    group.bench_function(BenchmarkId::new(format!("quadrupole_nodes_mixed_{level:?}"), n), |b| {
        b.iter(|| evaluate_mixed(level, point, None, 1e-3, &mixed_nodes, true, unused))
    });
    group.finish();
}

fn bench_gravity(c: &mut Criterion) {
    let mut group = c.benchmark_group("gravity_quadrupole");
    group.sample_size(10).measurement_time(Duration::from_secs(10));
    for n in SIZES {
        let pos = positions(n);
        let masses = vec![1.0 / n as f64; n];
        let tree = Octree::build(&pos, Some(&masses), TreeConfig { leaf_size: 4, multipoles: true }).unwrap();
        let mut acc = vec![DVec3::ZERO; n];
        let mut pot = vec![0.0; n];
        group.throughput(Throughput::Elements(n as u64));
        for theta in [0.5, 0.7] {
            let params = GravityParams {
                opening: Opening::Geometric { theta },
                order: MultipoleOrder::Quadrupole,
                softening: 1e-3,
                ..Default::default()
            };
            group.bench_with_input(BenchmarkId::new(format!("theta_{theta}"), n), &n, |b, _| {
                b.iter(|| tree.add_gravity(&params, treesph_core::Targets::All, None, &mut acc, &mut pot))
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench_build, bench_neighbours, bench_interaction_lists, bench_gravity);
criterion_main!(benches);
