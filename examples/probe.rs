use treesph::validation::*;
fn main() {
    for (kernel, n) in [("wendland_c2", 100.0), ("wendland_c4", 200.0), ("quintic_spline", 128.0)] {
        for d in [0.02, 0.01] {
            let t = std::time::Instant::now();
            let sim = run_scene(scenes::SOD, "sod.json", |s| {
                s.initial_conditions = treesph::scene::InitialConditionsSpec::SodTube {
                    spacing: d,
                    width: (12.0 * d).max(0.1),
                    lattice: Default::default(),
                };
                s.output.snapshot_times.clear();
                let h = s.hydro.as_mut().unwrap();
                h.kernel = kernel.into();
                h.neighbours = Some(n);
            })
            .unwrap();
            let e = sod_errors(&sim.particles, sim.time, 1.4);
            println!(
                "{kernel} {n} spacing {d}: N {} L1 rho {:.3e} v {:.3e} P {:.3e} ({:.1} s)",
                sim.particles.len(),
                e.density,
                e.velocity,
                e.pressure,
                t.elapsed().as_secs_f64()
            );
        }
    }
}
