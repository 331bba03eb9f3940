//! Hard cases that must stay numerically stable (issue 5, first part): every field finite
//! and positive where it must be, conserved quantities within tolerance, no endless h
//! iteration, and a clear error where the input is truly invalid.

use treesph::core::DVec3;
use treesph::ics::{problems, LatticeKind};
use treesph::scene::InitialConditionsSpec as Ic;
use treesph::{Scene, Simulation};

fn hydro_scene(json: &str) -> Scene {
    Scene::from_json(json, "scene").unwrap()
}

fn assert_healthy(sim: &Simulation, label: &str) {
    let gas = sim.particles.gas.as_ref().unwrap();
    for i in 0..sim.particles.len() {
        assert!(
            sim.particles.positions[i].is_finite() && sim.particles.velocities[i].is_finite(),
            "{label}: particle {i} kinematics"
        );
        assert!(gas.density[i].is_finite() && gas.density[i] > 0.0, "{label}: particle {i} density {}", gas.density[i]);
        assert!(gas.smoothing_length[i].is_finite() && gas.smoothing_length[i] > 0.0, "{label}: particle {i} h");
        assert!(gas.internal_energy[i].is_finite() && gas.internal_energy[i] >= 0.0, "{label}: particle {i} u");
    }
}

fn energy_drift(sim: &Simulation) -> f64 {
    let (a, b) = (sim.diagnostics[0].total, sim.diagnostics.last().unwrap().total);
    ((b - a) / a).abs()
}

#[test]
fn coincident_and_near_coincident_particles_stay_finite() {
    // A hot uniform sphere expanding into vacuum with two particles at exactly the same
    // position and a cluster of 20 within 1e-9 of each other.
    let mut ic = problems::uniform_sphere(2000, 1.0, 1.0, 1.0, LatticeKind::Cubic);
    let p0 = ic.positions[100];
    ic.positions[101] = p0;
    for k in 0..20 {
        ic.positions[200 + k] = ic.positions[300] + DVec3::splat(1e-9 * k as f64);
    }
    let mut scene = hydro_scene(include_str!("../../scenes/sod.json"));
    scene.end_time = 0.05;
    scene.output.snapshot_times.clear();
    let mut sim = Simulation::with_initial_conditions(scene, ic).unwrap();
    sim.advance_to(0.05, &mut |_| {}).unwrap();
    assert!(sim.step > 3);
    assert_healthy(&sim, "coincident");
    // Free expansion of an isolated gas sphere conserves energy (global step KDK: 1e-3 here).
    assert!(energy_drift(&sim) < 1e-3, "energy drift {}", energy_drift(&sim));
}

#[test]
fn zero_internal_energy_cold_collapse_stays_finite() {
    // u = 0 everywhere: P = 0 and c = 0; only gravity moves the gas, and the viscosity's signal
    // velocity −3w takes over once particles converge.
    let mut scene = hydro_scene(include_str!("../../scenes/cold_collapse.json"));
    scene.initial_conditions = Ic::UniformSphere {
        particles: 1500,
        mass: 1.0,
        radius: 1.0,
        internal_energy: 0.0,
        lattice: LatticeKind::Cubic,
    };
    scene.end_time = 0.5;
    let mut sim = Simulation::from_scene(scene).unwrap();
    sim.advance_to(0.5, &mut |_| {}).unwrap();
    assert_healthy(&sim, "cold");
    assert!(energy_drift(&sim) < 1e-3, "energy drift {}", energy_drift(&sim));
}

#[test]
fn an_isolated_particle_takes_the_smoothing_length_cap() {
    // One particle far from a small gas cloud cannot gather 64 neighbours' mass within the cap:
    // it takes h = max_smoothing_length and a finite density instead of iterating forever.
    let mut ic = problems::uniform_sphere(500, 1.0, 0.1, 1e-3, LatticeKind::Cubic);
    ic.positions[0] = DVec3::new(50.0, 0.0, 0.0);
    let mut scene = hydro_scene(include_str!("../../scenes/sod.json"));
    scene.hydro.as_mut().unwrap().max_smoothing_length = Some(1.0);
    scene.end_time = 0.01;
    scene.output.snapshot_times.clear();
    let mut sim = Simulation::with_initial_conditions(scene, ic).unwrap();
    sim.start().unwrap();
    let gas = sim.particles.gas.as_ref().unwrap();
    let far = sim.particles.positions.iter().position(|p| p.x > 10.0).unwrap();
    assert_eq!(gas.smoothing_length[far], 1.0);
    assert!(gas.density[far] > 0.0 && gas.neighbour_count[far] == 1);
    sim.advance_to(0.01, &mut |_| {}).unwrap();
    assert_healthy(&sim, "isolated");
}

#[test]
fn without_a_cap_an_unreachable_neighbour_number_is_a_clear_error() {
    // Five particles cannot supply the Sod scene's 200 neighbours' mass anywhere (the
    // Wendland C4 kernel sum saturates at (4π/3) C ≈ 20.6 particle masses per particle): the
    // h solve must stop with an error naming the particle, not hang or return NaN.
    let mut ic = problems::uniform_sphere(200, 1.0, 1.0, 1.0, LatticeKind::Cubic);
    for v in [&mut ic.positions, &mut ic.velocities] {
        v.truncate(5);
    }
    ic.masses.truncate(5);
    ic.internal_energy.as_mut().unwrap().truncate(5);
    let mut scene = hydro_scene(include_str!("../../scenes/sod.json"));
    scene.output.snapshot_times.clear();
    let mut sim = Simulation::with_initial_conditions(scene, ic).unwrap();
    let err = sim.start().unwrap_err().to_string();
    assert!(err.contains("particle") && err.contains("smoothing length"), "{err}");
}

#[test]
fn mach_1000_blast_into_cold_gas_stays_finite_and_conserves_energy() {
    // Sedov blast with a background pressure giving a Mach number ~1000 at t = 0.01
    // (shock speed ~ 2/5 R_s/t ≈ 8.6; background c = √(γ P/ρ) ≈ 0.009 for P = 5e-5).
    let mut scene = hydro_scene(include_str!("../../scenes/sedov.json"));
    scene.initial_conditions = Ic::SedovBlast {
        spacing: 1.0 / 16.0,
        energy: 1.0,
        background_pressure: 5e-5,
        injection_neighbours: 32,
        lattice: LatticeKind::Cubic,
    };
    scene.end_time = 0.01;
    scene.output.snapshot_times.clear();
    let mut sim = Simulation::from_scene(scene).unwrap();
    sim.advance_to(0.01, &mut |_| {}).unwrap();
    assert_healthy(&sim, "blast");
    let drift = energy_drift(&sim);
    eprintln!("Mach-1000 blast: {} steps, |ΔE/E| = {drift:.2e}", sim.step);
    assert!(drift < 5e-3, "energy drift {drift}");
}
