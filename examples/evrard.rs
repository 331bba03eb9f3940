//! The headline problem: `cargo run --release --example evrard` runs the embedded Evrard
//! scene (N ≈ 10⁴ to t = 3) into `runs/evrard/` and prints where its plots are.
//!
//! Optional arguments: an output directory, then an end time (for a quick look).

use std::path::PathBuf;
use std::process::ExitCode;

fn main() -> ExitCode {
    let mut args = std::env::args().skip(1);
    let out = args.next().map(PathBuf::from).unwrap_or_else(|| PathBuf::from("runs/evrard"));
    let mut scene = treesph::Scene::evrard();
    if let Some(t) = args.next().and_then(|t| t.parse::<f64>().ok()) {
        scene.end_time = t;
        scene.output.snapshot_times.retain(|&s| s <= t);
        scene.output.profile_time = scene.output.profile_time.filter(|&p| p <= t);
    }
    match treesph::cli::run_with_progress(scene, &out) {
        Ok(summary) => {
            report(&summary);
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("evrard: error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// Prints the physics bars of issue 3: W₀, energy conservation, kinetic-energy peak, and the
/// t = 0.8 profiles against the PPM solution outside the shock (which sits at r ≈ 0.13–0.25).
fn report(summary: &treesph::RunSummary) {
    use treesph::problems::evrard::ppm_reference;
    use treesph::profiles::deviation_from_reference;
    println!("W0 = {:.5} (continuum -2/3); E0 = {:.5}", summary.first.potential, summary.first.total);
    println!(
        "max |dE/E0| = {:.3e}; at the end |dE/E0| = {:.3e}",
        summary.max_energy_error,
        ((summary.last.total - summary.first.total) / summary.first.total).abs()
    );
    if let Some(p) = &summary.profiles {
        let reference = ppm_reference(5.0 / 3.0);
        for (lo, hi, what) in [(0.02, 0.08, "post-shock core"), (0.35, 0.9, "pre-shock infall")] {
            let d = deviation_from_reference(p, &reference, lo, hi);
            println!(
                "profiles vs PPM, {what} ({lo} < r < {hi}, {} bins): median |log10 rho/rho_ppm| = {:.3}, |v - v_ppm| = {:.3}, |log10 A/A_ppm| = {:.3}",
                d.bins, d.density_log_ratio, d.radial_velocity, d.entropy_log_ratio
            );
        }
    }
}
