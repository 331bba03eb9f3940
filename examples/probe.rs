use treesph::analytic::riemann::{Riemann, State};
use treesph::ics::lattice::fill_box;
use treesph::ics::InitialConditions;
use treesph::core::{DVec3, Domain};
fn main() {
    let d = 0.02; let w = 0.24;
    let positions = fill_box(DVec3::new(-0.5, 0.0, 0.0), DVec3::new(2.0, w, w), d, Default::default(), &[]);
    let n = positions.len();
    let u: Vec<f64> = positions.iter().map(|p| if p.x < 0.5 { 1.0 / 0.4 } else { 0.1 / 0.4 }).collect();
    let ic = InitialConditions { velocities: vec![DVec3::ZERO; n], masses: vec![d * d * d; n], internal_energy: Some(u), positions, domain: Domain::periodic_box(DVec3::new(-0.5, 0.0, 0.0), DVec3::new(2.0, w, w), [true; 3]) };
    let scene = treesph::Scene::from_json(treesph::validation::scenes::SOD, "sod").unwrap();
    let mut sim = treesph::Simulation::with_initial_conditions(scene, ic).unwrap();
    sim.advance_to(0.2, &mut |_| {}).unwrap();
    let gas = sim.particles.gas.as_ref().unwrap();
    let exact = Riemann::solve(State { density: 1.0, velocity: 0.0, pressure: 1.0 }, State { density: 1.0, velocity: 0.0, pressure: 0.1 }, 1.4);
    let (dl, dr) = exact.star_densities();
    println!("exact p* {:.4} u* {:.4} rhoL* {:.4} rhoR* {:.4}", exact.star_pressure, exact.star_velocity, dl, dr);
    for k in 0..25 {
        let lo = 0.3 + k as f64 * 0.02; let hi = lo + 0.02;
        let (mut r, mut v, mut p, mut c) = (0.0, 0.0, 0.0, 0.0);
        for i in 0..sim.particles.len() { let x = sim.particles.positions[i].x; if x > lo && x < hi { r += gas.density[i]; v += sim.particles.velocities[i].x; p += gas.pressure[i]; c += 1.0; } }
        let e = exact.sample((lo + 0.01 - 0.5) / 0.2);
        println!("{:.2} rho {:.4} ({:.4}) v {:.4} ({:.4}) P {:.4} ({:.4})", lo + 0.01, r / c, e.density, v / c, e.velocity, p / c, e.pressure);
    }
}
