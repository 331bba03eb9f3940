//! Cost of one tree-gravity evaluation (tree build included) of a Plummer sphere against N, in
//! f64 and in mixed precision: the cost study's resolution case, per particle and per
//! interaction, for the growth from 10⁵ to 10⁶ (best of three repetitions per size), and the
//! work counted: node visits of the walks and the multipole and particle terms summed.
//!
//! `cargo run --release --example gravity_scaling -- 100000 1000000` (`TREESPH_GROUP_SIZE=32` in the
//! environment sets the targets per shared walk, default the solver's).
use std::time::Instant;
use treesph::core::{DVec3, Targets};
use treesph::gravity::{walk_statistics, GravityParams, Precision, TreeGravity};
use treesph::ics::plummer_sphere;
use treesph::octree::{Octree, TreeConfig};

fn main() {
    // As the command line does (`treesph::memory`).
    treesph::memory::retain_freed_memory();
    let sizes: Vec<usize> = std::env::args().skip(1).map(|a| a.parse().expect("particle counts")).collect();
    let threads = rayon::current_num_threads() as f64;
    let group_size = std::env::var("TREESPH_GROUP_SIZE").ok().map(|g| g.parse::<usize>().expect("a group size"));
    for n in sizes {
        let ic = plummer_sphere(n, 1.0, 1.0, 5);
        for precision in [Precision::Double, Precision::Mixed] {
            let mut params = GravityParams { softening: 0.01, precision, ..Default::default() };
            params.group_size = group_size.unwrap_or(params.group_size);
            // (build seconds, walk-and-sum seconds, interactions) of the fastest repetition.
            let mut best = (f64::INFINITY, f64::INFINITY, 0);
            for _ in 0..3 {
                let start = Instant::now();
                let config = TreeConfig { leaf_size: params.leaf_size, multipoles: true };
                let tree = Octree::build(&ic.positions, Some(&ic.masses), config).expect("finite positions");
                let built = Instant::now();
                let mut acc = vec![DVec3::ZERO; n];
                let mut pot = vec![0.0; n];
                let count = tree.add_gravity(&params, Targets::All, None, &mut acc, &mut pot);
                let (build, walk) = ((built - start).as_secs_f64(), built.elapsed().as_secs_f64());
                if build + walk < best.0 + best.1 {
                    best = (build, walk, count);
                }
            }
            let (build, walk, count) = best;
            // The work itself, counted: visits per particle, and the terms each target sums.
            let config = TreeConfig { leaf_size: params.leaf_size, multipoles: true };
            let tree = Octree::build(&ic.positions, Some(&ic.masses), config).expect("finite positions");
            let counted = walk_statistics(&tree, &params);
            assert_eq!(counted.node_terms + counted.particle_terms, count, "the counted terms are the interactions");
            println!(
                "N = {n} {precision:?}, groups of {}: build {build:.3} s, walks and sums {walk:.3} s, {:.3} µs per particle, \
                 {:.0} interactions per particle, {:.2} ns of core time per interaction; {:.1} particles per group, \
                 {:.1} node visits, {:.0} multipole and {:.0} particle terms per particle",
                params.group_size,
                1e6 * (build + walk) / n as f64,
                count as f64 / n as f64,
                1e9 * threads * walk / count as f64,
                counted.targets as f64 / counted.groups as f64,
                counted.visits as f64 / n as f64,
                counted.node_terms as f64 / n as f64,
                counted.particle_terms as f64 / n as f64,
            );
        }
    }
}
