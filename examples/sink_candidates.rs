//! Why no sink forms: the densest gas of a snapshot put through the sink creation tests.
//!
//! `cargo run --release --example sink_candidates -- <snapshot> <scene.json> [count]`
//!
//! The scene (with a `sinks` block) supplies the physics; its initial conditions are replaced
//! by the snapshot, whose forces, densities and velocity divergences are evaluated once. For the
//! `count` (default 10) densest gas particles above the threshold it prints the density, h,
//! ∇·v, the clump's α = E_th/|E_pot| and β = E_rot/|E_pot|, its total energy, and the first test
//! it fails in Phantom's order (every particle is active here).

use std::process::ExitCode;
use treesph::core::Kind;
use treesph::sinks::{examine, measure_clump, SinkPhysics, ThermalEnergy};
use treesph::{Scene, Simulation};

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (Some(snapshot), Some(scene)) = (args.first(), args.get(1)) else {
        eprintln!("usage: sink_candidates <snapshot> <scene.json> [count]");
        return ExitCode::FAILURE;
    };
    let count: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(10);
    match report(snapshot, scene, count) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("sink_candidates: {message}");
            ExitCode::FAILURE
        }
    }
}

fn report(snapshot: &str, scene_path: &str, count: usize) -> Result<(), String> {
    let text = std::fs::read_to_string(scene_path).map_err(|e| format!("{scene_path}: {e}"))?;
    let mut json: serde_json::Value = serde_json::from_str(&text).map_err(|e| format!("{scene_path}: {e}"))?;
    json["initial_conditions"] = serde_json::json!({ "type": "gadget_file", "path": snapshot });
    let scene = Scene::from_json(&json.to_string(), scene_path).map_err(|e| e.to_string())?;
    let params = scene.sinks.ok_or("the scene has no sinks block")?;
    let gravity = scene.gravity.ok_or("the scene has no gravity block")?;
    let evolves_u = scene.hydro.is_some_and(|h| h.eos.evolves_internal_energy());
    let physics = SinkPhysics {
        gravitational_constant: gravity.gravitational_constant,
        softening: gravity.softening,
        adaptive_softening: gravity.adaptive_softening,
        thermal: if evolves_u { ThermalEnergy::Specific } else { ThermalEnergy::FromPressure },
    };
    let mut sim = Simulation::from_scene(scene).map_err(|e| e.to_string())?;
    sim.start().map_err(|e| e.to_string())?;
    let p = &sim.particles;
    let gas = p.gas.as_ref().ok_or("no gas")?;
    let mut order: Vec<usize> = p.range(Kind::Gas).filter(|&i| gas.density[i] > params.density_threshold).collect();
    order.sort_by(|&a, &b| gas.density[b].total_cmp(&gas.density[a]));
    println!(
        "{} gas particles above {}; the densest {}:",
        order.len(),
        params.density_threshold,
        count.min(order.len())
    );
    println!(
        "{:>8} {:>10} {:>9} {:>10} {:>6} {:>7} {:>7} {:>11}  first failed test",
        "particle", "density", "h", "div v", "N", "alpha", "beta", "E_tot"
    );
    for &c in order.iter().take(count) {
        let clump = measure_clump(p, c, &physics);
        let e = clump.energies;
        let outcome = match examine(p, c, &params, &physics, None) {
            Ok(_) => "passes every test".to_string(),
            Err(refusal) => refusal.describe().to_string(),
        };
        println!(
            "{c:>8} {:>10.4e} {:>9.3e} {:>10.3e} {:>6} {:>7.3} {:>7.3} {:>11.3e}  {outcome}",
            gas.density[c],
            gas.smoothing_length[c],
            gas.velocity_divergence[c],
            clump.members.len(),
            e.thermal / e.potential.abs(),
            e.rotational / e.potential.abs(),
            e.kinetic + e.thermal + e.potential,
        );
    }
    Ok(())
}
