//! Draws the column-density image of a snapshot the way a run draws it: log₁₀ Σ with a colour
//! bar, axes in AU and Σ in g cm⁻² when the scene declares `output.units`, t / t_ff in the
//! title when its `output.column_density` gives `free_fall_time`, sinks marked.
//!
//! `cargo run --release --example column_density -- <snapshot (.hdf5 or .gadget)> <scene.json> <out.png>`
//!
//! The scene supplies the kernel, the units and the image's extent, pixels and t_ff (its
//! `output.column_density` block); the snapshot supplies the particles and their smoothing
//! lengths. It re-draws a finished run's images without re-running it.

use std::path::Path;
use std::process::ExitCode;
use treesph::core::{GasFields, Particles, SinkFields};
use treesph::Scene;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [snapshot, scene, out] = args.as_slice() else {
        eprintln!("usage: column_density <snapshot (.hdf5 or .gadget)> <scene.json> <out.png>");
        return ExitCode::FAILURE;
    };
    match draw(Path::new(snapshot), Path::new(scene), Path::new(out)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("column_density: {message}");
            ExitCode::FAILURE
        }
    }
}

fn draw(snapshot: &Path, scene: &Path, out: &Path) -> Result<(), String> {
    let text = std::fs::read_to_string(scene).map_err(|e| format!("{}: {e}", scene.display()))?;
    let scene = Scene::from_json(&text, &scene.display().to_string()).map_err(|e| e.to_string())?;
    let spec = scene.output.column_density.clone().ok_or("the scene has no output.column_density block")?;
    let snap = treesph::io::read(snapshot).map_err(|e| e.to_string())?;
    let counts = snap.kind_counts();
    let (internal_energy, _, smoothing_length) = snap.gas.ok_or("the snapshot holds no gas")?;
    let mut particles = Particles::with_kinds(snap.positions, snap.velocities, snap.masses, counts);
    particles.gas = Some(GasFields::new(internal_energy, smoothing_length));
    if !snap.sink_accretion_radius.is_empty() {
        particles.sinks = Some(SinkFields::new(snap.sink_accretion_radius));
    }
    let path = treesph::simulation::column_density_figure(&particles, &scene, &spec, snap.time, out)
        .map_err(|e| e.to_string())?;
    println!("{}", path.display());
    Ok(())
}
