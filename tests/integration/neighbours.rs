//! Tree neighbour search against all-pairs brute force.

use rand::{rngs::StdRng, Rng, SeedableRng};
use treesph::core::{DVec3, Domain};
use treesph::ics::plummer_sphere;
use treesph::octree::{NeighbourMode, Octree, TreeConfig};

fn brute_force(positions: &[DVec3], radii: &[f64], domain: &Domain, mode: NeighbourMode) -> Vec<Vec<u32>> {
    (0..positions.len())
        .map(|i| {
            (0..positions.len())
                .filter(|&j| {
                    let r = domain.separation(positions[i], positions[j]).length();
                    match mode {
                        NeighbourMode::Gather => r < radii[i],
                        NeighbourMode::Symmetric => r < radii[i].max(radii[j]),
                    }
                })
                .map(|j| j as u32)
                .collect()
        })
        .collect()
}

/// The tree must return exactly the brute-force sets: there is no tolerance in a set.
fn assert_identical_neighbour_sets(positions: &[DVec3], radii: &[f64], domain: Domain, leaf_size: usize) {
    let mut tree = Octree::build(positions, None, TreeConfig { leaf_size, multipoles: false }).unwrap();
    for mode in [NeighbourMode::Gather, NeighbourMode::Symmetric] {
        let from_tree = tree.neighbour_lists(&domain, radii, mode);
        let truth = brute_force(positions, radii, &domain, mode);
        for i in 0..positions.len() {
            assert_eq!(from_tree[i], truth[i], "{mode:?}: neighbours of particle {i} differ");
        }
        let mean = truth.iter().map(Vec::len).sum::<usize>() as f64 / truth.len() as f64;
        assert!(mean > 20.0, "test must probe many neighbours, got {mean}");
    }
}

/// ~50 neighbours at uniform density n: h = (3·50 / 4πn)^{1/3}; random ±30 % per particle so the
/// gather and symmetric relations differ.
fn jittered_radii(base: &[f64], rng: &mut StdRng) -> Vec<f64> {
    base.iter().map(|h| h * rng.gen_range(0.7..1.3)).collect()
}

#[test]
fn neighbour_sets_match_brute_force_in_a_uniform_cube_with_coincident_points() {
    let mut rng = StdRng::seed_from_u64(1);
    let n = 4000;
    let mut positions: Vec<DVec3> = (0..n).map(|_| DVec3::new(rng.gen(), rng.gen(), rng.gen())).collect();
    // 40 exact duplicates and a cluster of 30 coincident points.
    for k in 0..40 {
        positions.push(positions[k * 7]);
    }
    positions.extend(std::iter::repeat_n(DVec3::new(0.5, 0.5, 0.5), 30));
    let h = (3.0 * 50.0 / (4.0 * std::f64::consts::PI * n as f64)).cbrt();
    let radii = jittered_radii(&vec![h; positions.len()], &mut rng);
    assert_identical_neighbour_sets(&positions, &radii, Domain::open(), 8);
    assert_identical_neighbour_sets(&positions, &radii, Domain::open(), 1);
}

#[test]
fn neighbour_sets_match_brute_force_in_a_clustered_plummer_sphere() {
    let ic = plummer_sphere(4000, 1.0, 1.0, 2);
    let mut rng = StdRng::seed_from_u64(3);
    // Adaptive h from the analytic density: n(r) = (3N/4π)(1 + r²)^{-5/2}.
    let base: Vec<f64> = ic
        .positions
        .iter()
        .map(|p| {
            let n_local = 3.0 * 4000.0 / (4.0 * std::f64::consts::PI) * (1.0 + p.length_squared()).powf(-2.5);
            (3.0 * 50.0 / (4.0 * std::f64::consts::PI * n_local)).cbrt()
        })
        .collect();
    let radii = jittered_radii(&base, &mut rng);
    assert_identical_neighbour_sets(&ic.positions, &radii, Domain::open(), 8);
}

#[test]
fn neighbour_sets_match_brute_force_in_a_periodic_box_including_faces() {
    let mut rng = StdRng::seed_from_u64(4);
    let length = DVec3::new(1.0, 0.5, 0.5);
    let n = 3000;
    let mut positions: Vec<DVec3> =
        (0..n).map(|_| DVec3::new(rng.gen::<f64>(), 0.5 * rng.gen::<f64>(), 0.5 * rng.gen::<f64>())).collect();
    // Particles exactly on the lower faces and corners.
    positions.push(DVec3::ZERO);
    positions.push(DVec3::new(0.0, 0.25, 0.0));
    positions.push(DVec3::new(0.999_999_999, 0.0, 0.499_999_999));
    positions.push(positions[0]);
    let h = (3.0 * 50.0 / (4.0 * std::f64::consts::PI * n as f64 / 0.25)).cbrt();
    let radii = jittered_radii(&vec![h; positions.len()], &mut rng);
    for periodic in [[true, true, true], [false, true, true]] {
        let domain = Domain::periodic_box(DVec3::ZERO, length, periodic);
        assert_identical_neighbour_sets(&positions, &radii, domain, 8);
    }
}
