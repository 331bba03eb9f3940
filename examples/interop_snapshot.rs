//! Runs a scene and writes, next to its HDF5 snapshot, the ranges of density, smoothing length
//! and internal energy that treesph itself holds at the end (`treesph_ranges.json`), for
//! `validation/interop/check.py` to set beside what h5py, yt, pynbody and swiftsimio read:
//! `cargo run --release --example interop_snapshot -- validation/interop/scene.json runs/interop`.

use std::path::PathBuf;
use std::process::ExitCode;

fn main() -> ExitCode {
    let mut args = std::env::args().skip(1);
    let (Some(scene), Some(out)) = (args.next(), args.next().map(PathBuf::from)) else {
        eprintln!("usage: interop_snapshot <scene.json> <output directory>");
        return ExitCode::FAILURE;
    };
    let run = || -> treesph::Result<()> {
        let scene = treesph::Scene::from_file(std::path::Path::new(&scene))?;
        let mut sim = treesph::Simulation::from_scene(scene)?;
        sim.run(&out, &mut |_| {})?;
        let gas = sim.particles.gas.as_ref().expect("the interop scene is gas");
        let range = |v: &[f64]| {
            let (lo, hi) = v.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
            serde_json::json!([lo, hi])
        };
        let ranges = serde_json::json!({
            "time": sim.time,
            "particles": gas.len(),
            "density": range(&gas.density),
            "smoothing_length": range(&gas.smoothing_length),
            "internal_energy": range(&gas.internal_energy),
        });
        treesph::error::write_atomically(&out.join("treesph_ranges.json"), ranges.to_string().as_bytes())
    };
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("interop_snapshot: error: {e}");
            ExitCode::FAILURE
        }
    }
}
