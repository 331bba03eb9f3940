//! Tree-gravity force errors against direct summation, as a markdown table:
//! `cargo run --release --example gravity_accuracy [N]` (default N = 12000, as in the tests).
//!
//! Rows: Plummer sphere (a = 1) and random Evrard sphere, softening ε = 0.01; geometric θ ∈
//! {0.3, 0.5, 0.7} for monopole and quadrupole, and GADGET's relative criterion α ∈ {0.0025,
//! 0.005, 0.01} seeded by a θ = 0.5 evaluation; the last column is the number of interactions
//! (nodes and particles) per particle, the cost.

use treesph::analysis::errors::relative_force_errors;
use treesph::core::DVec3;
use treesph::gravity::{DirectSummation, GravityParams, MultipoleOrder, Opening, TreeGravity};
use treesph::ics::{plummer_sphere, InitialConditions};
use treesph::octree::{Octree, TreeConfig};
use treesph::problems::evrard::evrard_random;

fn tree(ic: &InitialConditions, params: &GravityParams, previous: Option<&[DVec3]>) -> (Vec<DVec3>, f64) {
    let t =
        Octree::build(&ic.positions, Some(&ic.masses), TreeConfig { leaf_size: params.leaf_size, multipoles: true })
            .unwrap();
    let mut acc = vec![DVec3::ZERO; ic.len()];
    let mut pot = vec![0.0; ic.len()];
    let interactions = t.add_gravity(params, treesph::core::Targets::All, previous, &mut acc, &mut pot);
    (acc, interactions as f64 / ic.len() as f64)
}

fn main() {
    let n: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(12_000);
    let softening = 0.01;
    println!("| distribution | criterion | multipole | p50 | p90 | p99 | max | interactions |");
    println!("|---|---|---|---|---|---|---|---|");
    for (name, ic) in [("Plummer", plummer_sphere(n, 1.0, 1.0, 11)), ("Evrard", evrard_random(n, 5))] {
        let (exact, _) = DirectSummation::new(1.0, softening).evaluate(&ic.positions, &ic.masses);
        for order in [MultipoleOrder::Monopole, MultipoleOrder::Quadrupole] {
            for theta in [0.3, 0.5, 0.7] {
                let params =
                    GravityParams { opening: Opening::Geometric { theta }, order, softening, ..Default::default() };
                let (acc, cost) = tree(&ic, &params, None);
                let e = relative_force_errors(&acc, &exact);
                println!(
                    "| {name} N={n} | θ = {theta} | {order:?} | {:.1e} | {:.1e} | {:.1e} | {:.1e} | {cost:.0} |",
                    e.p50, e.p90, e.p99, e.max
                );
            }
        }
        let (first, _) = tree(&ic, &GravityParams { softening, ..Default::default() }, None);
        for order in [MultipoleOrder::Monopole, MultipoleOrder::Quadrupole] {
            for alpha in [0.0025, 0.005, 0.01] {
                let params =
                    GravityParams { opening: Opening::relative(alpha, 0.5), order, softening, ..Default::default() };
                let (acc, cost) = tree(&ic, &params, Some(&first));
                let e = relative_force_errors(&acc, &exact);
                println!(
                    "| {name} N={n} | relative α = {alpha} | {order:?} | {:.1e} | {:.1e} | {:.1e} | {:.1e} | {cost:.0} |",
                    e.p50, e.p90, e.p99, e.max
                );
            }
        }
    }
}
