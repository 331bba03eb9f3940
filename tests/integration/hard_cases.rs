//! Hard cases that must stay numerically stable (issue 5, first part): every field finite
//! and positive where it must be, conserved quantities within tolerance, no endless h
//! iteration, and a clear error where the input is truly invalid.

use treesph::core::DVec3;
use treesph::ics::{uniform_sphere, LatticeKind};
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
    let mut ic = uniform_sphere(2000, 1.0, 1.0, 1.0, LatticeKind::Cubic);
    let p0 = ic.positions[100];
    ic.positions[101] = p0;
    for k in 0..20 {
        ic.positions[200 + k] = ic.positions[300] + DVec3::splat(1e-9 * k as f64);
    }
    let mut scene = hydro_scene(include_str!("../../problems/sod/scene.json"));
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
    let mut scene = hydro_scene(include_str!("../../problems/cold_collapse/scene.json"));
    scene.initial_conditions = Ic::UniformSphere(treesph::problems::cold_collapse::UniformSphere {
        particles: 1500,
        mass: 1.0,
        radius: 1.0,
        internal_energy: 0.0,
        lattice: LatticeKind::Cubic,
    });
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
    let mut ic = uniform_sphere(500, 1.0, 0.1, 1e-3, LatticeKind::Cubic);
    ic.positions[0] = DVec3::new(50.0, 0.0, 0.0);
    let mut scene = hydro_scene(include_str!("../../problems/sod/scene.json"));
    scene.hydro.as_mut().unwrap().max_smoothing_length = Some(1.0);
    scene.end_time = 0.01;
    scene.output.snapshot_times.clear();
    let mut sim = Simulation::with_initial_conditions(scene, ic).unwrap();
    sim.start().unwrap();
    let gas = sim.particles.gas.as_ref().unwrap();
    let far = sim.particles.positions.iter().position(|p| p.x > 10.0).unwrap();
    assert_eq!(gas.smoothing_length[far], 1.0);
    assert!(gas.density[far] > 0.0 && gas.neighbour_count[far] == 1);
    // Its h no longer follows its density, so there is no grad-h correction: f = 1 (GADGET-4
    // sets the same; the full formula gives Ω → 0 for a lone particle, floored to f = 5).
    assert_eq!(gas.grad_h_factor[far], 1.0);
    sim.advance_to(0.01, &mut |_| {}).unwrap();
    assert_healthy(&sim, "isolated");
}

#[test]
fn without_a_cap_an_unreachable_neighbour_number_is_a_clear_error() {
    // Five particles cannot supply the Sod scene's 200 neighbours: the run refuses to start,
    // naming the field, before any h iteration (which could not converge: the Wendland C4
    // kernel sum saturates at (4π/3) C ≈ 20.6 particle masses per particle).
    let mut ic = uniform_sphere(200, 1.0, 1.0, 1.0, LatticeKind::Cubic);
    for v in [&mut ic.positions, &mut ic.velocities] {
        v.truncate(5);
    }
    ic.masses.truncate(5);
    ic.internal_energy.as_mut().unwrap().truncate(5);
    let mut scene = hydro_scene(include_str!("../../problems/sod/scene.json"));
    scene.output.snapshot_times.clear();
    let err = Simulation::with_initial_conditions(scene, ic).err().expect("200 neighbours of 5").to_string();
    assert!(err.contains("hydro.neighbours") && err.contains("5 gas particles"), "{err}");
}

#[test]
fn impossible_scenes_fail_in_under_a_second_naming_the_field() {
    // 10¹² particles would need ~10¹⁵ bytes: refused from the parameters, before anything is
    // allocated, with the estimate in the message. 100,000 neighbours among the embedded
    // Evrard scene's 10,395 particles: refused before the first density loop. Both within a
    // second (the bar of the issue; the checks are O(1) and O(N)).
    let mut scene = Scene::evrard();
    scene.initial_conditions =
        Ic::EvrardLattice(treesph::problems::evrard::EvrardLattice { particles: 1_000_000_000_000 });
    let start = std::time::Instant::now();
    let err = Simulation::from_scene(scene).err().expect("10^12 particles").to_string();
    eprintln!("{err} ({:.3} s)", start.elapsed().as_secs_f64());
    assert!(err.contains("initial_conditions") && err.contains("GiB") && err.contains("1.000e12"), "{err}");
    let mut scene = Scene::evrard();
    scene.hydro.as_mut().unwrap().neighbours = Some(100_000.0);
    let start = std::time::Instant::now();
    let err = Simulation::from_scene(scene).err().expect("100,000 neighbours").to_string();
    eprintln!("{err} ({:.3} s)", start.elapsed().as_secs_f64());
    assert!(err.contains("hydro.neighbours") && err.contains("10395"), "{err}");
    // Fewer neighbours than particles but still a kernel as wide as the gas: 6,000 of 10,395
    // at the mean density of the bounding box need a support radius of 0.99 across a cloud
    // 1.9 wide. Refused naming the field, before the first density loop.
    let mut scene = Scene::evrard();
    scene.hydro.as_mut().unwrap().neighbours = Some(6_000.0);
    let start = std::time::Instant::now();
    let err = Simulation::from_scene(scene).err().expect("a kernel spanning the gas").to_string();
    eprintln!("{err} ({:.3} s)", start.elapsed().as_secs_f64());
    assert!(err.contains("hydro.neighbours") && err.contains("spans the whole gas"), "{err}");
    assert!(start.elapsed().as_secs_f64() < 1.0);
}

#[test]
fn mach_1000_blast_into_cold_gas_stays_finite_and_conserves_energy() {
    // Sedov blast with a background pressure giving a Mach number ~1000 at t = 0.01
    // (shock speed ~ 2/5 R_s/t ≈ 8.6; background c = √(γ P/ρ) ≈ 0.009 for P = 5e-5).
    let mut scene = hydro_scene(include_str!("../../problems/sedov/scene.json"));
    scene.initial_conditions = Ic::SedovBlast(treesph::problems::sedov::SedovBlast {
        spacing: 1.0 / 16.0,
        energy: 1.0,
        background_pressure: 5e-5,
        injection_neighbours: 32,
        lattice: LatticeKind::Cubic,
    });
    scene.end_time = 0.01;
    scene.output.snapshot_times.clear();
    let mut sim = Simulation::from_scene(scene).unwrap();
    sim.advance_to(0.01, &mut |_| {}).unwrap();
    assert_healthy(&sim, "blast");
    let drift = energy_drift(&sim);
    eprintln!("Mach-1000 blast: {} steps, |ΔE/E| = {drift:.2e}", sim.step);
    assert!(drift < 5e-3, "energy drift {drift}");
}

#[test]
fn gas_sphere_expanding_into_vacuum_keeps_a_finite_free_surface() {
    // A hot uniform sphere (u = 1, no gravity) with nothing around it: the surface particles
    // lose neighbours as it expands and their h grows; density, u and h must stay finite and
    // positive, momentum stay zero, energy be conserved and the expansion be real.
    let ic = uniform_sphere(1500, 1.0, 1.0, 1.0, LatticeKind::Cubic);
    let mut scene = hydro_scene(include_str!("../../problems/sod/scene.json"));
    scene.end_time = 0.6;
    scene.output.snapshot_times.clear();
    let mut sim = Simulation::with_initial_conditions(scene, ic).unwrap();
    sim.advance_to(0.6, &mut |_| {}).unwrap();
    assert_healthy(&sim, "vacuum");
    let r_max = sim.particles.positions.iter().map(|x| x.length()).fold(0.0, f64::max);
    // The front of a free expansion runs at up to 2c/(γ−1) ≈ 3.7 (c = 0.75 for u = 1, γ = 1.4).
    assert!(r_max > 1.3, "outer radius {r_max} after t = 0.6");
    let momentum: DVec3 = (0..sim.particles.len()).map(|i| sim.particles.masses[i] * sim.particles.velocities[i]).sum();
    assert!(momentum.length() < 1e-12, "momentum {momentum}");
    let drift = energy_drift(&sim);
    eprintln!("expansion into vacuum: {} steps, r_max = {r_max:.2}, |ΔE/E| = {drift:.2e}", sim.step);
    assert!(drift < 2e-3, "energy drift {drift}");
}

#[test]
fn a_million_to_one_density_contrast_stays_finite_and_in_pressure_balance() {
    // A cube of 10³ particles at spacing 0.002 inside a background lattice at spacing 0.2:
    // equal masses, so the density contrast is (0.2/0.002)³ = 10⁶; u is 10⁶ times lower in
    // the cube so the pressure is continuous. The background's h is ~250 times the cube's,
    // and background particles next to the cube have hundreds of cube particles in their
    // kernel: the h solve must converge on both sides, nothing may go negative, and the
    // cube must neither explode nor be crushed (its density stays within 2× of 10⁶ × ρ_bg).
    let mut positions = Vec::new();
    let mut internal_energy = Vec::new();
    for i in 0..10 {
        for j in 0..10 {
            for k in 0..10 {
                positions.push((DVec3::new(i as f64, j as f64, k as f64) - 4.5) * 0.002);
                internal_energy.push(1e-6);
            }
        }
    }
    for i in 0..10 {
        for j in 0..10 {
            for k in 0..10 {
                let x = (DVec3::new(i as f64, j as f64, k as f64) - 4.5) * 0.2;
                if x.abs().max_element() > 0.15 {
                    positions.push(x);
                    internal_energy.push(1.0);
                }
            }
        }
    }
    let n = positions.len();
    let mass = 1.0 / n as f64;
    let ic = treesph::ics::InitialConditions {
        velocities: vec![DVec3::ZERO; n],
        masses: vec![mass; n],
        internal_energy: Some(internal_energy),
        positions,
        domain: treesph::core::Domain::open(),
        ..Default::default()
    };
    let mut scene = hydro_scene(include_str!("../../problems/sedov/scene.json"));
    scene.end_time = 0.02;
    scene.output.snapshot_times.clear();
    let mut sim = Simulation::with_initial_conditions(scene, ic).unwrap();
    sim.advance_to(0.02, &mut |_| {}).unwrap();
    assert_healthy(&sim, "contrast");
    let gas = sim.particles.gas.as_ref().unwrap();
    let rho_background = mass / 0.2f64.powi(3);
    let (lo, hi) = gas.density.iter().fold((f64::MAX, 0.0f64), |(lo, hi), r| (lo.min(*r), hi.max(*r)));
    eprintln!(
        "density contrast: {} steps, max/min = {:.2e}, max/rho_bg = {:.2e}",
        sim.step,
        hi / lo,
        hi / rho_background
    );
    assert!(
        hi / rho_background > 0.5e6 && hi / rho_background < 2e6,
        "cube density {:.3e} x background",
        hi / rho_background
    );
    assert!(energy_drift(&sim) < 1e-3, "energy drift {}", energy_drift(&sim));
}

/// Max |ΔE/E₀| of a 64-body softened Plummer sphere (direct summation) integrated to t = 100
/// at the fixed step `dt` (max_step binds; the η criterion is off through a huge η), and the
/// step count.
fn plummer_64_energy_error(dt: f64) -> (f64, u64) {
    let mut scene = Scene::from_json(include_str!("../../problems/plummer/scene.json"), "plummer.json").unwrap();
    scene.initial_conditions = Ic::Plummer(treesph::problems::plummer::Plummer {
        particles: 64,
        mass: 1.0,
        scale_radius: 0.589_048_622_548_086_2,
        seed: 7,
        virial_scaling: false,
    });
    scene.gravity = Some(treesph::gravity::GravityParams {
        solver: treesph::gravity::SolverKind::Direct,
        softening: 0.1,
        opening: Default::default(),
        timestep_eta: 1e6,
        ..scene.gravity.unwrap()
    });
    scene.integrator.max_step = dt;
    scene.end_time = 100.0;
    scene.output.diagnostics_interval = 0.1;
    let mut sim = Simulation::from_scene(scene).unwrap();
    sim.advance_to(100.0, &mut |_| {}).unwrap();
    let e0 = sim.diagnostics[0].total;
    (sim.diagnostics.iter().map(|d| ((d.total - e0) / e0).abs()).fold(0.0, f64::max), sim.step)
}

#[test]
fn a_hundred_thousand_steps_stay_at_the_schemes_second_order_error() {
    // 10⁵ steps of Δt = 1e-3 (≈ 35 crossing times) against 5×10⁴ of 2e-3 over the same time.
    // A second-order scheme with no drift of its own (round-off, non-reversible updates,
    // inconsistent kicks would all add an error that does not shrink with Δt) must show the
    // worst energy error fall by 2² = 4 when Δt halves; bar: a ratio in [2.5, 6] (the range of
    // a chaotic 64-body system's encounter-dominated error, measured in the printed line).
    let (fine, steps) = plummer_64_energy_error(1e-3);
    let (coarse, _) = plummer_64_energy_error(2e-3);
    eprintln!("10^5 steps: max |dE/E0| = {fine:.3e} (dt 1e-3), {coarse:.3e} (dt 2e-3), ratio {:.2}", coarse / fine);
    assert!(steps >= 100_000, "{steps} steps");
    assert!(coarse / fine > 2.5 && coarse / fine < 6.0, "ratio {}", coarse / fine);
    assert!(fine < 1e-4, "energy error {fine:.2e}");
}

#[test]
fn a_self_gravitating_sphere_compressed_a_thousandfold_stays_finite() {
    // A cold uniform sphere (6,000 particles, u = 1e-6, softening 0.003) collapses through
    // t_ff = 1.1107 to a bounce: its peak density grows by more than 10³ (measured ×1472; with
    // 2,000 particles the bounce comes at ×400, set by the resolution) while the timestep
    // falls by orders of magnitude. Measured energy error 3.6e-3 |W₀|. Everything must stay finite and positive, and the
    // total energy (gravity + kinetic + thermal, with viscous heating at the bounce) must be
    // conserved to 1 % of |W₀| through the bounce.
    let mut scene = hydro_scene(include_str!("../../problems/cold_collapse/scene.json"));
    scene.initial_conditions = Ic::UniformSphere(treesph::problems::cold_collapse::UniformSphere {
        particles: 6000,
        mass: 1.0,
        radius: 1.0,
        internal_energy: 1e-6,
        lattice: LatticeKind::Cubic,
    });
    if let Some(g) = scene.gravity.as_mut() {
        g.softening = 0.003;
    }
    scene.end_time = 1.25;
    let mut sim = Simulation::from_scene(scene).unwrap();
    sim.start().unwrap();
    let peak = |sim: &Simulation| sim.particles.gas.as_ref().unwrap().density.iter().copied().fold(0.0, f64::max);
    let initial_peak = peak(&sim);
    let mut highest = initial_peak;
    sim.advance_to(1.25, &mut |s| highest = highest.max(peak(s))).unwrap();
    assert_healthy(&sim, "compression");
    let w0 = sim.diagnostics[0].potential.abs();
    let e0 = sim.diagnostics[0].total;
    let worst = sim.diagnostics.iter().map(|d| (d.total - e0).abs() / w0).fold(0.0, f64::max);
    eprintln!(
        "compression: {} steps, peak density x{:.0}, max |dE|/|W0| = {worst:.2e}",
        sim.step,
        highest / initial_peak
    );
    assert!(highest / initial_peak > 1e3, "peak density grew only {:.0}x", highest / initial_peak);
    assert!(worst < 1e-2, "energy error {worst:.2e} of |W0|");
}

#[test]
fn a_periodic_box_thinner_than_two_kernel_supports_is_a_clear_error() {
    // Pairs are taken once, at their minimum image: a support reaching half the periodic box
    // would silently miss the second image. The density solve refuses and says what to change.
    let mut scene = hydro_scene(include_str!("../../problems/sod/scene.json"));
    scene.initial_conditions =
        Ic::SodTube(treesph::problems::sod::SodTube { spacing: 0.02, width: 0.08, lattice: LatticeKind::Cubic });
    let mut sim = Simulation::from_scene(scene).unwrap();
    let err = sim.start().unwrap_err().to_string();
    assert!(err.contains("half the periodic box") && err.contains("hydro.neighbours"), "{err}");
}
