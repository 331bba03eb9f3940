//! Compares a run's `profiles.csv` (Evrard, t = 0.8) with the PPM solution:
//! `cargo run --release --example ppm_compare -- runs/evrard/profiles.csv`.

use treesph::problems::evrard::ppm_reference;
use treesph::profiles::{deviation_from_reference, RadialProfiles};

fn main() {
    let path = std::env::args().nth(1).unwrap_or_else(|| "runs/evrard/profiles.csv".into());
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("ppm_compare: {path}: {e}");
            std::process::exit(1);
        }
    };
    let mut p = RadialProfiles::default();
    for (k, line) in text.lines().skip(1).enumerate() {
        let f: Vec<f64> = line.split(',').filter_map(|x| x.trim().parse().ok()).collect();
        if f.len() < 5 {
            eprintln!("ppm_compare: {path}: line {} has {} numbers, expected 5", k + 2, f.len());
            std::process::exit(1);
        }
        p.radius.push(f[0]);
        p.density.push(f[1]);
        p.radial_velocity.push(f[2]);
        p.entropy.push(f[3]);
        p.count.push(f[4] as usize);
    }
    let reference = ppm_reference(5.0 / 3.0);
    for (lo, hi, what) in [(0.02, 0.08, "post-shock core"), (0.35, 0.9, "pre-shock infall")] {
        let d = deviation_from_reference(&p, &reference, lo, hi);
        println!(
            "{what} ({lo} < r < {hi}, {} bins): median |log10 rho/rho_ppm| = {:.3}, |v - v_ppm| = {:.3}, |log10 A/A_ppm| = {:.3}",
            d.bins, d.density_log_ratio, d.radial_velocity, d.entropy_log_ratio
        );
    }
}
