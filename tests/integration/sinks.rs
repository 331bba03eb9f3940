//! Sink particles in the run loop: Phantom's binary test, and sinks forming in a collapse.

use glam::DVec3;
use treesph::core::{Domain, Kind};
use treesph::ics::InitialConditions;
use treesph::{Scene, Simulation};

/// Phantom's `test_binary`: two sinks of unit mass on a circular orbit of separation 1 (G = 1,
/// no softening), 100 orbits with the leapfrog at Phantom's sink step (dt = 0.0125 √|φ|/|a|, so
/// 355 steps per orbit). Phantom's bar for the leapfrog is max |ΔE/E| < 3×10⁻⁸; momentum and
/// angular momentum are conserved by the leapfrog with pairwise forces up to round-off summed
/// over 35,000 steps (bar 10⁻¹³; Phantom reports 2.5×10⁻¹⁴ for angular momentum).
#[test]
fn a_sink_binary_keeps_its_energy_over_a_hundred_orbits() {
    let period = 2.0 * std::f64::consts::PI / 2f64.sqrt();
    let scene = Scene::from_json(
        &format!(
            r#"{{
            "name": "sink_binary",
            "initial_conditions": {{ "type": "plummer", "particles": 2, "scale_radius": 1.0, "seed": 1 }},
            "gravity": {{ "solver": "direct", "softening": 0.0 }},
            "sinks": {{ "density_threshold": 1e30, "accretion_radius": 0.35, "create": false }},
            "integrator": {{ "max_step": 1.0 }},
            "end_time": {},
            "output": {{ "diagnostics_interval": 0.0, "plots": false }}
        }}"#,
            100.0 * period
        ),
        "sink_binary.json",
    )
    .unwrap();
    let speed = 0.5 * 2f64.sqrt();
    let ic = InitialConditions {
        positions: vec![DVec3::new(-0.5, 0.0, 0.0), DVec3::new(0.5, 0.0, 0.0)],
        velocities: vec![DVec3::new(0.0, -speed, 0.0), DVec3::new(0.0, speed, 0.0)],
        masses: vec![1.0, 1.0],
        internal_energy: None,
        sink_accretion_radius: vec![0.35, 0.35],
        domain: Domain::open(),
    };
    let mut sim = Simulation::with_initial_conditions(scene, ic).unwrap();
    assert_eq!(sim.particles.counts(), [0, 0, 2]);
    sim.start().unwrap();
    // Phantom's initial checks: E_pot = −m₁m₂/a and L = m₁m₂ √(a/(m₁+m₂)).
    let first = sim.diagnostics[0];
    assert!((first.potential + 1.0).abs() < 1e-15, "potential {}", first.potential);
    assert!((first.angular_momentum.z - 0.5f64.sqrt()).abs() < 1e-15, "L_z {}", first.angular_momentum.z);
    sim.advance_to(100.0 * period, &mut |_| {}).unwrap();
    let steps = sim.step;
    assert!((35_000..36_000).contains(&steps), "{steps} steps: the sink step is 0.0125 here");
    let e0 = first.total;
    let max_error = sim.diagnostics.iter().map(|d| ((d.total - e0) / e0).abs()).fold(0.0, f64::max);
    let last = *sim.diagnostics.last().unwrap();
    let momentum = last.momentum.length();
    let angular = (last.angular_momentum - first.angular_momentum).length() / first.angular_momentum.length();
    eprintln!(
        "sink binary, {steps} steps: max |dE/E| = {max_error:.3e}, |P| = {momentum:.3e}, |dLz/Lz| = {angular:.3e}"
    );
    assert!(max_error < 3e-8, "max |dE/E| = {max_error:.3e}");
    assert!(momentum < 1e-13, "|P| = {momentum:.3e}");
    assert!(angular < 1e-13, "|dL/L| = {angular:.3e}");
    // The orbit closes: after 100 periods each sink is back at its start, to the leapfrog's
    // phase error (ω dt = 0.018 per step gives a phase lag of order (ω dt)² per orbit).
    let x = sim.particles.positions[sim.particles.range(Kind::Sink)].to_vec();
    assert!(x.iter().all(|p| (p.length() - 0.5).abs() < 1e-6), "radii {:?}", x);
}

/// Sinks forming in the run loop: a cold isothermal uniform sphere (M = R = G = 1, 2,176
/// particles, c_s = 0.02) collapses in nearly free fall (t_ff = 1.11); above 20 (84× the initial
/// density) the densest gas becomes a sink that then accretes the infall. (With an ideal gas
/// the bounce heats the centre before it reaches the threshold, and every candidate is refused
/// as too hot: α > ½.) Mass must be conserved to 10⁻¹² (round-off
/// over thousands of accretion events: each adds masses once), the sinks' records must be
/// consistent (what `sinks.csv` lists adds up to the mass that left the gas), and the Jeans
/// monitor must run. The refusal counts are printed.
#[test]
fn sinks_form_and_accrete_in_a_collapsing_cold_sphere_conserving_mass() {
    let scene = Scene::from_json(
        r#"{
        "name": "sink_collapse",
        "initial_conditions": { "type": "uniform_sphere", "particles": 2000, "mass": 1.0, "radius": 1.0,
                                "internal_energy": 0.0, "lattice": "cubic" },
        "gravity": { "opening": { "criterion": "relative", "alpha": 0.0025, "theta": 0.5 }, "softening": 0.01 },
        "hydro": { "neighbours": 64, "eos": { "type": "isothermal", "sound_speed": 0.02 }, "courant": 0.15 },
        "sinks": { "density_threshold": 20.0, "accretion_radius": 0.1 },
        "integrator": { "max_step": 0.005 },
        "end_time": 1.15,
        "output": { "diagnostics_interval": 0.01, "plots": false }
    }"#,
        "sink_collapse.json",
    )
    .unwrap();
    let mut sim = Simulation::from_scene(scene).unwrap();
    sim.start().unwrap();
    let mass0 = sim.particles.total_mass();
    sim.advance_to(1.15, &mut |_| {}).unwrap();
    let p = &sim.particles;
    let sinks = p.count(Kind::Sink);
    let sink_mass: f64 = p.masses[p.range(Kind::Sink)].iter().sum();
    let gas_mass: f64 = p.masses[p.range(Kind::Gas)].iter().sum();
    eprintln!(
        "sink collapse: {sinks} sinks holding {sink_mass:.4} of the mass, {} gas particles left; {}",
        p.count(Kind::Gas),
        treesph::core::SourceTerms::summary(&sim.sources).unwrap_or_default()
    );
    assert!(sinks >= 1, "no sink formed");
    assert!(sink_mass > 0.5, "the sinks hold only {sink_mass} of the collapsed sphere");
    assert!(((gas_mass + sink_mass) / mass0 - 1.0).abs() < 1e-12, "mass {mass0} -> {}", gas_mass + sink_mass);
    // Every sink's mass is what it formed with plus what it accreted, and the last sinks.csv
    // rows are the final sinks.
    let last_time = sim.sink_history.last().unwrap().time;
    let last_rows: Vec<_> = sim.sink_history.iter().filter(|r| r.time == last_time).collect();
    assert_eq!(last_rows.len(), sinks);
    assert!((last_rows.iter().map(|r| r.mass).sum::<f64>() - sink_mass).abs() < 1e-12);
    assert!(!sim.jeans_history.is_empty(), "the Jeans monitor runs in self-gravitating gas");
}
