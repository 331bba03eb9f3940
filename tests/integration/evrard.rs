//! The Evrard collapse: initial energies against the literature, the stored regression curve,
//! determinism.

use treesph::diagnostics::parse_energy_csv;
use treesph::gravity::DirectSummation;
use treesph::problems::evrard::evrard_lattice;
use treesph::{Scene, Simulation};

fn potential_energy(softening: f64) -> f64 {
    let ic = evrard_lattice(14);
    let (_, phi) = DirectSummation::new(1.0, softening).evaluate(&ic.positions, &ic.masses);
    0.5 * ic.masses.iter().zip(&phi).map(|(m, p)| m * p).sum::<f64>()
}

/// W = −Σ_{i<j} m_i m_j / √(r² + ε²): Plummer softening, for comparison with published values.
fn plummer_softened_potential_energy(softening: f64) -> f64 {
    let ic = evrard_lattice(14);
    let mut w = 0.0;
    for i in 0..ic.len() {
        for j in i + 1..ic.len() {
            let r2 = (ic.positions[i] - ic.positions[j]).length_squared();
            w -= ic.masses[i] * ic.masses[j] / (r2 + softening * softening).sqrt();
        }
    }
    w
}

#[test]
fn gadget_lattice_has_the_published_initial_potential_energy() {
    // GADGET's 1472-particle lattice: W₀ = −0.652 unsoftened and −0.649 with Plummer softening
    // ε = 0.04 (issue 3). Published to 3 digits, so the bar is ±1e-3; the continuum value −2/3
    // is 0.015 away, so the check is sharp. The run itself uses GADGET-2 spline softening, which
    // is exactly Newtonian beyond 2.8 ε = 0.112, so its W₀ (measured −0.65199) lies between the
    // Newtonian and the Plummer value, much closer to the former.
    let w_newton = potential_energy(0.0);
    let w_plummer = plummer_softened_potential_energy(0.04);
    let w_spline = potential_energy(0.04);
    assert!((w_newton + 0.652).abs() < 1e-3, "W₀ = {w_newton}");
    assert!((w_plummer + 0.649).abs() < 1e-3, "W₀(Plummer ε = 0.04) = {w_plummer}");
    assert!(w_spline > w_newton && w_spline < w_plummer, "spline-softened W₀ = {w_spline}");
    assert!(w_spline - w_newton < 1e-3, "spline softening changes W₀ by {}", w_spline - w_newton);
}

pub fn gadget_scene() -> Scene {
    Scene::from_json(include_str!("../../problems/evrard/scene_gadget_1472.json"), "evrard_gadget_1472.json").unwrap()
}

/// Runs the GADGET 1472 scene to `t_end` with an optional tweak, returning the energy rows.
pub fn run_1472(t_end: f64, tweak: impl FnOnce(&mut Scene)) -> Vec<[f64; 5]> {
    let mut scene = gadget_scene();
    scene.end_time = t_end;
    tweak(&mut scene);
    let mut sim = Simulation::from_scene(scene).unwrap();
    sim.advance_to(t_end, &mut |_| {}).unwrap();
    sim.diagnostics.iter().map(|d| [d.time, d.kinetic, d.thermal, d.potential, d.total]).collect()
}

/// Largest deviation of each energy (K, U, W, E) from the stored curve over `rows`, by linear
/// interpolation of the stored curve (one row per step, so interpolation error ≲ 1e-4).
fn deviation_from_stored(rows: &[[f64; 5]]) -> [f64; 4] {
    let stored = parse_energy_csv(include_str!("../../validation/evrard/regression_1472.csv")).unwrap();
    let mut worst = [0.0f64; 4];
    for row in rows {
        let k = stored.partition_point(|s| s[0] < row[0]).clamp(1, stored.len() - 1);
        let (a, b) = (stored[k - 1], stored[k]);
        let t = if b[0] > a[0] { (row[0] - a[0]) / (b[0] - a[0]) } else { 0.0 };
        for c in 0..4 {
            let reference = a[c + 1] + t * (b[c + 1] - a[c + 1]);
            worst[c] = worst[c].max((row[c + 1] - reference).abs());
        }
    }
    worst
}

/// Absolute tolerance on each energy (|E₀| = 0.61). The run is deterministic for one binary, but
/// the stored curve comes from the release build and the test runs the dev build, whose
/// round-off differs; amplified through the collapse it reaches 9e-5 (measured). The
/// bar 3e-3 sits 10× below the smallest physics change the next test must catch (softening
/// 0.04 → 0.02 moves U and W by 0.036; viscosity off moves K by 0.56).
const REGRESSION_TOLERANCE: f64 = 3e-3;
const REGRESSION_END: f64 = 1.2;

#[test]
fn evrard_1472_energy_curves_match_the_stored_reference() {
    let rows = run_1472(REGRESSION_END, |_| {});
    let dev = deviation_from_stored(&rows);
    eprintln!("deviation from stored curve (K, U, W, E): {dev:?}");
    assert!(dev.iter().all(|&d| d < REGRESSION_TOLERANCE), "energies left the stored curve: {dev:?}");
}

/// Mixed-precision gravity (each interaction in f32, `gravity.precision = "mixed"`) keeps the
/// f64 run's bars on the same scene: its energies stay within the stored curve's tolerance,
/// its energy error within 10 % (or 1e-5) of the f64 run's, and it is bit-identical on 1 and
/// 2 threads. Its energies must differ from the f64 run's, or f32 is not in use.
#[test]
fn mixed_precision_gravity_keeps_the_energy_bars() {
    let mixed = |s: &mut Scene| s.gravity.as_mut().unwrap().precision = treesph::gravity::Precision::Mixed;
    let rows = run_1472(REGRESSION_END, mixed);
    let double = run_1472(REGRESSION_END, |_| {});
    let dev = deviation_from_stored(&rows);
    let energy_error =
        |rows: &[[f64; 5]]| rows.iter().map(|r| ((r[4] - rows[0][4]) / rows[0][4]).abs()).fold(0.0, f64::max);
    let (e_mixed, e_double) = (energy_error(&rows), energy_error(&double));
    eprintln!("mixed precision: deviation from stored curve {dev:?}, max |dE/E0| {e_mixed:.3e} (f64 {e_double:.3e})");
    assert!(dev.iter().all(|&d| d < REGRESSION_TOLERANCE), "energies left the stored curve: {dev:?}");
    assert!(e_mixed <= (1.1 * e_double).max(e_double + 1e-5), "max |dE/E0| {e_mixed:e} against f64's {e_double:e}");
    assert_ne!(rows, double, "mixed precision gave the f64 energies");
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(|| run_1472(0.1, mixed))
    };
    assert_eq!(run(1), run(2));
}

#[test]
fn regression_check_fails_without_viscosity_or_with_other_softening() {
    // The regression test must be able to fail: switching viscosity off or changing the
    // softening moves the curves by more than the tolerance.
    let no_viscosity =
        deviation_from_stored(&run_1472(REGRESSION_END, |s| s.hydro.as_mut().unwrap().viscosity.alpha = 0.0));
    eprintln!("no viscosity: {no_viscosity:?}");
    assert!(
        no_viscosity.iter().any(|&d| d > 2.0 * REGRESSION_TOLERANCE),
        "viscosity off went unnoticed: {no_viscosity:?}"
    );
    let softer = deviation_from_stored(&run_1472(REGRESSION_END, |s| s.gravity.as_mut().unwrap().softening = 0.02));
    eprintln!("softening 0.02: {softer:?}");
    assert!(softer.iter().any(|&d| d > 2.0 * REGRESSION_TOLERANCE), "softening change went unnoticed: {softer:?}");
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    // Every parallel loop is gather-only with per-particle sums in a fixed order, and the only
    // reductions are min/max, so 1 and 2 threads must give bit-identical energies.
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(|| run_1472(0.1, |_| {}))
    };
    assert_eq!(run(1), run(2));
}

#[test]
fn the_avx2_and_baseline_builds_of_the_hot_loops_give_the_same_bits() {
    // The density, force and gravity-walk loops are compiled for the x86-64 baseline and for
    // AVX2 and chosen at start-up (`treesph_core::cpu`; the gravity list sums likewise); with no
    // fused multiply-adds both do the same operations in the same order. The binary run on the
    // 1,472-particle Evrard sphere forced to AVX2 (`TREESPH_SIMD=avx2`) and to the baseline
    // must write the same energy.csv but for its wall-time column. The explicit AVX-512 loops
    // (density sums, candidate scans, gravity lists) keep the scalar order too, so the widest
    // path must match the baseline as well with the pair-once force loop off: that loop's
    // AVX-512 form (`pair_lanes`) adds its terms in another order and is bounded against the
    // scalar sums by the hydro test of the pair-once loop instead. (On a CPU without AVX2 or
    // AVX-512 the runs take the baseline, and the test says so.)
    let dir = std::env::temp_dir().join(format!("treesph-simd-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut scene =
        Scene::from_json(include_str!("../../problems/evrard/scene_gadget_1472.json"), "evrard/scene_gadget_1472.json")
            .unwrap();
    scene.end_time = 0.1;
    scene.output.plots = false;
    scene.output.snapshot_times.clear();
    scene.output.profile_time = None;
    let scene_path = dir.join("scene.json");
    std::fs::write(&scene_path, serde_json::to_string(&scene).unwrap()).unwrap();
    scene.hydro.as_mut().expect("Evrard has hydro").pairs_once = false;
    let gather_path = dir.join("scene_gather.json");
    std::fs::write(&gather_path, serde_json::to_string(&scene).unwrap()).unwrap();
    let run = |name: &str, scene: &std::path::Path, simd: Option<&str>| {
        let out = dir.join(name);
        let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_treesph"));
        command.args(["run", scene.to_str().unwrap(), "--out", out.to_str().unwrap()]);
        command.stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null());
        match simd {
            Some(level) => command.env("TREESPH_SIMD", level),
            None => command.env_remove("TREESPH_SIMD"),
        };
        assert!(command.status().unwrap().success(), "{name} run failed");
        let text = std::fs::read_to_string(out.join("energy.csv")).unwrap();
        // Every column but the last (wall seconds).
        text.lines().map(|l| l.rsplit_once(',').map_or(l, |(physics, _)| physics).to_string()).collect::<Vec<_>>()
    };
    let avx2 = run("avx2", &scene_path, Some("avx2"));
    let baseline = run("baseline", &scene_path, Some("baseline"));
    eprintln!(
        "AVX2 path available: {}, AVX-512 path taken by the widest run: {}",
        treesph::core::cpu::avx2(),
        treesph::core::cpu::avx512()
    );
    assert!(avx2.len() > 10, "the run must take steps for the comparison to mean anything");
    assert_eq!(avx2, baseline);
    let widest_gather = run("widest_gather", &gather_path, None);
    let baseline_gather = run("baseline_gather", &gather_path, Some("baseline"));
    assert_eq!(widest_gather, baseline_gather);
    std::fs::remove_dir_all(&dir).ok();
}

/// Gas softened by its own smoothing length (`gravity.adaptive_softening`, Price & Monaghan
/// 2007) through the collapse and bounce (1472 lattice to t = 1.2, 142 steps): energy is
/// conserved as with the fixed softening ε = 0.01, max |ΔE/E₀| ≤ 2e-3 (measured 6.0e-4; the
/// fixed-softening scene 6.1e-4). Without the correction term in the SPH force loop the same
/// run loses 3.45e-2 (measured with a build that dropped it), so the bar is the correction's.
/// Across ranks the option is refused, and with the classic SPH scheme (no grad-h factors) it
/// is an error naming the field.
#[test]
fn adaptive_softening_conserves_energy_through_the_bounce() {
    let text = include_str!("../scenes/evrard_adaptive_softening.json");
    let scene = Scene::from_json(text, "evrard_adaptive_softening.json").unwrap();
    let dir = std::env::temp_dir().join(format!("treesph-adaptive-softening-{}", std::process::id()));
    let mut sim = Simulation::from_scene(scene.clone()).unwrap();
    let summary = sim.run(&dir, &mut |_| {}).unwrap();
    eprintln!("adaptive softening: {} steps, max |dE/E0| = {:.2e}", summary.steps, summary.max_energy_error);
    assert!(summary.max_energy_error <= 2e-3, "max |dE/E0| = {:e}", summary.max_energy_error);
    std::fs::remove_dir_all(&dir).ok();
    treesph::ranks::check_supported(&scene).expect("adaptive softening runs across ranks");
    let mut classic = scene;
    classic.hydro.as_mut().unwrap().scheme = treesph::hydro::SchemeKind::Classic;
    let e = classic.validate().unwrap_err().to_string();
    assert!(e.contains("gravity.adaptive_softening") && e.contains("grad-h"), "{e}");
}
