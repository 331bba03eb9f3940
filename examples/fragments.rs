//! Finds the two fragments of a Boss–Bodenheimer snapshot and prints their masses, peak
//! densities, separation and relative motion.
//!
//! `cargo run --release --example fragments -- <snapshot (.hdf5 or .gadget)> [critical density] [scene.json]`
//!
//! With the scene that started the run, it also gives each fragment's angular-momentum budget:
//! the specific angular momentum j_z about the cloud's centre of its gas now, that of the same
//! particles (by id) in the initial conditions, and the circular-orbit value √(G M(<r) r) at the
//! fragment's radius: a fragment with j_z ≪ √(G M r) falls in rather than orbits, and
//! j_z(now)/j_z(0) < 1 measures what the gas lost to torques (viscous or gravitational) on the
//! way.
//!
//! Method: the gas above the critical density (default 628.5 code units = 10⁻¹⁴ g cm⁻³, where
//! the barotropic EOS stiffens) is split in two by the principal axis of its mass distribution
//! in the rotation (x–y) plane; on each side, the fragment is the gas above the critical density
//! within 0.01 R (500 AU) of the densest particle.

use glam::DVec3;
use std::process::ExitCode;

/// Radius of a fragment about its densest particle (code units; R = 5×10¹⁶ cm).
const FRAGMENT_RADIUS: f64 = 0.01;
/// AU per code length unit.
const AU_PER_R: f64 = 5e16 / 1.496e13;

struct Fragment {
    mass: f64,
    particles: usize,
    peak_density: f64,
    centre: DVec3,
    velocity: DVec3,
    members: Vec<usize>,
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(path) = args.first() else {
        eprintln!("usage: fragments <snapshot (.hdf5 or .gadget)> [critical density] [scene.json]");
        return ExitCode::FAILURE;
    };
    let critical: f64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(628.5);
    let snap = match treesph::io::read(std::path::Path::new(path)) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("fragments: {e}");
            return ExitCode::FAILURE;
        }
    };
    let Some((_, density, _)) = &snap.gas else {
        eprintln!("fragments: {path} holds no gas");
        return ExitCode::FAILURE;
    };
    let dense: Vec<usize> = (0..density.len()).filter(|&i| density[i] > critical).collect();
    if dense.len() < 2 {
        println!("t = {}: {} particles above rho = {critical}: no fragments", snap.time, dense.len());
        return ExitCode::SUCCESS;
    }
    // Principal axis of the dense gas in the x–y plane (2×2 inertia tensor about its centre).
    let mass: f64 = dense.iter().map(|&i| snap.masses[i]).sum();
    let centre = dense.iter().map(|&i| snap.masses[i] * snap.positions[i]).sum::<DVec3>() / mass;
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for &i in &dense {
        let d = snap.positions[i] - centre;
        sxx += snap.masses[i] * d.x * d.x;
        sxy += snap.masses[i] * d.x * d.y;
        syy += snap.masses[i] * d.y * d.y;
    }
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let axis = DVec3::new(angle.cos(), angle.sin(), 0.0);
    let fragments: Vec<Fragment> = [1.0, -1.0]
        .iter()
        .filter_map(|&side| {
            let peak = dense
                .iter()
                .copied()
                .filter(|&i| (snap.positions[i] - centre).dot(axis) * side > 0.0)
                .max_by(|&a, &b| density[a].total_cmp(&density[b]))?;
            let members: Vec<usize> = dense
                .iter()
                .copied()
                .filter(|&i| (snap.positions[i] - snap.positions[peak]).length() < FRAGMENT_RADIUS)
                .collect();
            let m: f64 = members.iter().map(|&i| snap.masses[i]).sum();
            Some(Fragment {
                mass: m,
                particles: members.len(),
                peak_density: density[peak],
                centre: members.iter().map(|&i| snap.masses[i] * snap.positions[i]).sum::<DVec3>() / m,
                velocity: members.iter().map(|&i| snap.masses[i] * snap.velocities[i]).sum::<DVec3>() / m,
                members,
            })
        })
        .collect();
    println!("t = {}: {} particles above rho = {critical} (mass {mass:.4})", snap.time, dense.len());
    for (k, f) in fragments.iter().enumerate() {
        println!(
            "fragment {}: mass {:.4} ({} particles), peak density {:.3e}, centre ({:.4}, {:.4}, {:.4})",
            k + 1,
            f.mass,
            f.particles,
            f.peak_density,
            f.centre.x,
            f.centre.y,
            f.centre.z
        );
    }
    if let [a, b] = fragments.as_slice() {
        let r = a.centre - b.centre;
        let v = a.velocity - b.velocity;
        let d = r.length();
        println!(
            "separation {d:.4} R = {:.0} AU; relative speed {:.3}, of which radial {:.3} (negative: approaching)",
            d * AU_PER_R,
            v.length(),
            r.dot(v) / d
        );
    }
    if let Some(scene) = args.get(2) {
        match initial_particles(scene) {
            Ok(initial) => angular_budget(&snap, &fragments, &initial),
            Err(e) => {
                eprintln!("fragments: {scene}: {e}");
                return ExitCode::FAILURE;
            }
        }
    }
    ExitCode::SUCCESS
}

/// The initial particles of a scene (its initial conditions, no step taken).
fn initial_particles(scene: &str) -> Result<treesph::core::Particles, String> {
    let text = std::fs::read_to_string(scene).map_err(|e| e.to_string())?;
    let scene = treesph::Scene::from_json(&text, scene).map_err(|e| e.to_string())?;
    Ok(treesph::Simulation::from_scene(scene).map_err(|e| e.to_string())?.particles)
}

/// Specific angular momentum about the origin along z of `members`, and their mass.
fn specific_jz(positions: &[DVec3], velocities: &[DVec3], masses: &[f64], members: impl Iterator<Item = usize>) -> f64 {
    let (mut l, mut m) = (0.0, 0.0);
    for i in members {
        l += masses[i] * positions[i].cross(velocities[i]).z;
        m += masses[i];
    }
    l / m
}

fn angular_budget(snap: &treesph::io::Snapshot, fragments: &[Fragment], initial: &treesph::core::Particles) {
    let index: std::collections::HashMap<u64, usize> = initial.ids.iter().enumerate().map(|(k, &id)| (id, k)).collect();
    for (k, f) in fragments.iter().enumerate() {
        let now = specific_jz(&snap.positions, &snap.velocities, &snap.masses, f.members.iter().copied());
        let start = specific_jz(
            &initial.positions,
            &initial.velocities,
            &initial.masses,
            f.members.iter().filter_map(|&i| index.get(&snap.ids[i]).copied()),
        );
        let r = f.centre.length();
        let enclosed: f64 =
            (0..snap.masses.len()).filter(|&i| snap.positions[i].length() < r).map(|i| snap.masses[i]).sum();
        let circular = (enclosed * r).sqrt();
        println!(
            "fragment {}: j_z = {now:.4e} now, {start:.4e} initially (kept {:.2}); circular at r = {r:.4}: {circular:.4e} (j_z / j_circ = {:.2})",
            k + 1,
            now / start,
            now / circular
        );
    }
}
