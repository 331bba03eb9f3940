//! Finds the two fragments of a Boss–Bodenheimer snapshot and prints their masses, peak
//! densities, separation and relative motion.
//!
//! `cargo run --release --example fragments -- <snapshot (.hdf5 or .gadget)> [critical density]`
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
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(path) = args.first() else {
        eprintln!("usage: fragments <snapshot (.hdf5 or .gadget)> [critical density]");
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
    ExitCode::SUCCESS
}
