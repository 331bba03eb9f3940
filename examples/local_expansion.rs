//! Gravity with and without local expansions of the far nodes (`gravity.local_expansion`): the
//! cost of adding one node to an expansion (4,096 nodes, 1,000 times), then one tree-gravity
//! evaluation of a Plummer sphere (default opening, softening 0.01) per setting, f64 and mixed
//! precision, two rounds, with the force error against direct summation at 2,000 particles.
//!
//! `cargo run --release --example local_expansion -- 1000000`
use std::time::Instant;
use treesph::core::{DVec3, Targets};
use treesph::gravity::{DirectSummation, GravityParams, Precision, TreeGravity};
use treesph::ics::plummer_sphere;
use treesph::octree::{Octree, TreeConfig};
fn main() {
    let n: usize = std::env::args().nth(1).map(|a| a.parse().unwrap()).unwrap_or(1000000);
    let ic = plummer_sphere(n, 1.0, 1.0, 5);
    let sample: Vec<usize> = (0..n).step_by((n / 2000).max(1)).collect();
    let exact: Vec<DVec3> = {
        let d = DirectSummation::new(1.0, 0.01);
        let u32s: Vec<u32> = sample.iter().map(|&i| i as u32).collect();
        d.evaluate_targets(&ic.positions, &ic.masses, Targets::Only(&u32s)).0
    };
    {
        let mut list = treesph::gravity::interactions::NodeList::default();
        for k in 0..4096 {
            let p = DVec3::new(1.0 + (k % 7) as f64, 2.0 + (k % 11) as f64 * 0.3, 3.0 - (k % 5) as f64 * 0.2);
            list.push(p, 1.0 + k as f64 * 1e-3, &[0.01, -0.02, 0.01, 0.003, 0.001, -0.002]);
        }
        let mut local = treesph::gravity::local::LocalExpansion::new(DVec3::ZERO);
        let start = Instant::now();
        for _ in 0..1000 {
            local.reset(DVec3::new(0.01, 0.0, 0.0));
            treesph::core::cpu::widest(
                #[inline(always)]
                || local.add_nodes(std::hint::black_box(&list), true),
            );
        }
        let t = start.elapsed().as_secs_f64();
        println!(
            "adding a node to an expansion: {:.2} ns (potential {:e})",
            t / 4096e3 * 1e9,
            local.evaluate(DVec3::ZERO).1
        );
    }
    for round in 0..2 {
        for precision in [Precision::Double, Precision::Mixed] {
            for local_expansion in [false, true] {
                let params = GravityParams { softening: 0.01, precision, local_expansion, ..Default::default() };
                let config = TreeConfig { leaf_size: params.leaf_size, multipoles: true };
                let tree = Octree::build(&ic.positions, Some(&ic.masses), config).unwrap();
                let mut acc = vec![DVec3::ZERO; n];
                let mut pot = vec![0.0; n];
                let start = Instant::now();
                tree.add_gravity(&params, Targets::All, None, &mut acc, &mut pot);
                let t = start.elapsed().as_secs_f64();
                let mut errs: Vec<f64> =
                    sample.iter().zip(&exact).map(|(&i, e)| (acc[i] - *e).length() / e.length()).collect();
                errs.sort_by(f64::total_cmp);
                println!(
                    "round {round} {precision:?} local {local_expansion}: {t:.3} s, p50 {:.3e} p99 {:.3e}",
                    errs[errs.len() / 2],
                    errs[errs.len() * 99 / 100]
                );
            }
        }
    }
}
