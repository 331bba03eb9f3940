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
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("evrard: error: {e}");
            ExitCode::FAILURE
        }
    }
}
