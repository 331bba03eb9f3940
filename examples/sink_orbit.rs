//! The orbit of the two most massive sinks of a run, from its `sinks.csv`.
//!
//! `cargo run --release --example sink_orbit -- <sinks.csv> [G]`
//!
//! At every time both sinks exist it prints their masses, separation, and the two-body orbit
//! their relative position and velocity define with their own masses (G = 1 by default):
//! specific energy ε = ½|Δv|² − G(m₁+m₂)/r, semi-major axis a = −G(m₁+m₂)/(2ε), eccentricity
//! e = √(1 + 2ε|Δr×Δv|²/(G(m₁+m₂))²) and period 2π√(a³/(G(m₁+m₂))) when bound. The gas around
//! them adds mass the two-body orbit leaves out, so a bound pair is bound at least this much.
//! At the end it reports the pericentre and apocentre passages seen in the separation.

use glam::DVec3;
use std::collections::BTreeMap;
use std::process::ExitCode;

struct Row {
    id: u64,
    mass: f64,
    position: DVec3,
    velocity: DVec3,
}

fn parse(text: &str) -> Result<BTreeMap<u64, Vec<Row>>, String> {
    // Keyed by the time's bit pattern (times are positive, so the order is the time order).
    let mut by_time: BTreeMap<u64, Vec<Row>> = BTreeMap::new();
    for (k, line) in text.lines().enumerate().skip(1) {
        let f: Vec<f64> = line
            .split(',')
            .map(|s| s.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| format!("line {}: {e}", k + 1))?;
        if f.len() < 9 {
            return Err(format!("line {}: {} columns, expected 13", k + 1, f.len()));
        }
        let row = Row {
            id: f[1] as u64,
            mass: f[2],
            position: DVec3::new(f[3], f[4], f[5]),
            velocity: DVec3::new(f[6], f[7], f[8]),
        };
        by_time.entry(f[0].to_bits()).or_default().push(row);
    }
    Ok(by_time)
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(path) = args.first() else {
        eprintln!("usage: sink_orbit <sinks.csv> [G]");
        return ExitCode::FAILURE;
    };
    let g: f64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1.0);
    let by_time = match std::fs::read_to_string(path).map_err(|e| e.to_string()).and_then(|t| parse(&t)) {
        Ok(rows) => rows,
        Err(e) => {
            eprintln!("sink_orbit: {path}: {e}");
            return ExitCode::FAILURE;
        }
    };
    println!(
        "{:>8} {:>5} {:>9} {:>9} {:>10} {:>10} {:>10} {:>7} {:>9}",
        "time", "sinks", "m1", "m2", "separation", "energy", "a", "e", "period"
    );
    let mut separations: Vec<(f64, f64)> = Vec::new();
    for (bits, rows) in &by_time {
        let time = f64::from_bits(*bits);
        let mut rows: Vec<&Row> = rows.iter().collect();
        rows.sort_by(|a, b| b.mass.total_cmp(&a.mass).then(a.id.cmp(&b.id)));
        if rows.len() < 2 {
            continue;
        }
        let (s1, s2) = (rows[0], rows[1]);
        let d = s2.position - s1.position;
        let u = s2.velocity - s1.velocity;
        let gm = g * (s1.mass + s2.mass);
        let r = d.length();
        let energy = 0.5 * u.length_squared() - gm / r;
        let h2 = d.cross(u).length_squared();
        let (a, e, period) = if energy < 0.0 {
            let a = -gm / (2.0 * energy);
            let e = (1.0 + 2.0 * energy * h2 / (gm * gm)).max(0.0).sqrt();
            (a, e, 2.0 * std::f64::consts::PI * (a * a * a / gm).sqrt())
        } else {
            (f64::INFINITY, f64::NAN, f64::INFINITY)
        };
        println!(
            "{time:>8.4} {:>5} {:>9.5} {:>9.5} {r:>10.5} {energy:>10.3e} {a:>10.5} {e:>7.3} {period:>9.4}",
            rows.len(),
            s1.mass,
            s2.mass
        );
        separations.push((time, r));
    }
    // Local minima and maxima of the separation: pericentre and apocentre passages.
    for w in separations.windows(3) {
        let (t, r) = w[1];
        if r < w[0].1 && r < w[2].1 {
            println!("pericentre near t = {t:.4}: separation {r:.5}");
        } else if r > w[0].1 && r > w[2].1 {
            println!("apocentre near t = {t:.4}: separation {r:.5}");
        }
    }
    ExitCode::SUCCESS
}
