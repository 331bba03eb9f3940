//! The CI bars of the validation suite (issue 5), at the smallest resolution that resolves each
//! measure. Each states its tolerance and why; `treesph validate` runs the same measurements
//! at more resolutions and draws them.

use treesph::problems::{cold_collapse, gas_in_live_halo, noh, plummer, sedov, sedov_2d, sod, sod_1d};
use treesph::validation::DriverRunner;

/// The driver, running each problem's scene as the problem asks.
fn runner() -> DriverRunner {
    DriverRunner::new()
}

#[test]
fn sod_velocity_l1_against_the_exact_riemann_solution() {
    // The 3D tube at dense-side spacing 0.01 (28,800 particles, Wendland C4 / 200): L1(v_x) =
    // 1.61e-2 (1.17e-2 at 0.005 in `treesph validate`; order 0.5). GANDALF's 9e-3 is a 1D bar,
    // met in 1D by `sod_in_one_dimension_meets_gandalfs_bar`; in 3D the cubic lattice stretched
    // 2.35x along x by the rarefaction biases the kernel density by ~4 %, which leaves the left
    // star state 1.3 % slow at every resolution (see validation/README). This 3D run is a
    // regression guard: 10 % above the measured value; the star velocity to 2 % of u* = 0.92745.
    // The truth it heads for is the exact Riemann solution (L1 → 0 at order 0.46 between
    // spacings 0.01 and 0.005); what limits it is the smoothing of the rarefaction's ends and
    // of the shock (~75 % of the L1 at 0.005) and that star-state bias of the stretched lattice.
    let (sim, e) = sod::run(&runner(), 0.01).unwrap();
    assert!(e.velocity < 1.8e-2, "L1(v_x) = {:.3e}", e.velocity);
    assert!(e.density < 2.5e-2 && e.pressure < 2.5e-2, "{e:?}");
    let plateau: Vec<f64> = (0..sim.particles.len())
        .filter(|&i| (0.55..0.65).contains(&sim.particles.positions[i].x))
        .map(|i| sim.particles.velocities[i].x)
        .collect();
    let mean = plateau.iter().sum::<f64>() / plateau.len() as f64;
    assert!((mean / 0.92745 - 1.0).abs() < 0.02, "star velocity {mean}");
}

#[test]
fn sod_in_one_dimension_meets_gandalfs_bar() {
    // GANDALF's bar (L1(v_x) < 9e-3, tests/hydro_tests/test_adsod.py) is for a 1D tube, so it
    // is checked in 1D (problems/sod_1d/scene.json: Sod's (1978) states, cubic spline with the 3D
    // default's support in spacings, N_ngb = 2hρ/m = 4.96, α = 1, conduction 1). Dense spacing
    // 1/800: 450 particles in 0 ≤ x < 1, the light side 8× coarser. Measured L1(v_x) = 6.1e-3
    // (2.19e-2, 1.09e-2, 6.1e-3, 2.6e-3 at spacings 1/200 ... 1/1600: first order, as a
    // shock-capturing scheme should be); max |ΔE/E₀| = 4.7e-6 (bar 1e-4).
    let (sim, e) = sod_1d::run(&runner(), 0.00125).unwrap();
    let e0 = sim.diagnostics[0].total;
    let drift = sim.diagnostics.iter().map(|d| ((d.total - e0) / e0).abs()).fold(0.0, f64::max);
    eprintln!("sod 1D spacing 1/800: {e:?}, max |dE/E0| = {drift:.2e}");
    assert!(e.particles == 450, "{e:?}");
    assert!(e.velocity < 9e-3, "L1(v_x) = {:.3e}", e.velocity);
    assert!(e.density < 6e-3 && e.pressure < 6e-3, "{e:?}");
    assert!(drift < 1e-4, "max |dE/E0| = {drift:.2e}");
}

#[test]
fn sedov_shock_radius_and_pressure_against_the_similarity_solution() {
    // 16³ at t = 0.05 (R_s = 0.3475, h ≈ 0.16). Measured: R_s off by 0.85 % (the binned
    // density peak; bins are 2 % of R_s wide), L1(P)/P_s = 0.234 over 0.4 < r/R_s < 1 (0.153 at
    // 32³, order 0.6). Bars: R_s within 3 % (the 5 %, tightened); L1(P) guarded 10 %
    // above the measured value (a regression guard, not a truth). The truth it heads for is
    // the similarity solution itself (L1 → 0): what limits it at this size is the shock, smeared
    // over ~2h with only 17 spacings across R_s even at 48³, and the injection region, which
    // keeps too much entropy (central pressure 2.7 against 1.75 at 48³), so L1(P) falls only as
    // order 0.1–0.6 (0.234, 0.153, 0.146 at 16³, 32³, 48³; `treesph validate`). GANDALF's 4e-2
    // is a 2D bar, met in 2D by `sedov_in_two_dimensions_meets_gandalfs_pressure_bar`, where
    // the same scheme converges at order ~0.9.
    let (_, m) = sedov::run(&runner(), 1.0 / 16.0).unwrap();
    let off = m.shock_radius / m.exact_shock_radius - 1.0;
    assert!(off.abs() < 0.03, "R_s = {} vs {} ({off:+.3})", m.shock_radius, m.exact_shock_radius);
    assert!(m.errors.pressure < 0.26, "L1(P)/P_s = {:.3}", m.errors.pressure);
}

#[test]
fn sedov_in_two_dimensions_meets_gandalfs_pressure_bar() {
    // GANDALF's bar (tests/hydro_tests/test_sedov.py: L1(P) < 4e-2) is for its 2D test:
    // 128 × 128 hexagonal lattice, E = 1, t = 0.5, and its norm is the mean |P − P_exact| over
    // the particles with 0.4 < r < 1 in absolute radius (R_s = 0.816 here, so the window also
    // holds undisturbed gas). problems/sedov_2d/scene.json reproduces that setup against our own
    // cylindrical similarity solution (problems/sedov/similarity.rs, ν = 2), with conduction.
    // Measured (GANDALF's norm; the stricter mean |P − P_exact|/P_s over 0.4 < r/R_s < 1):
    // 64²: 5.6e-2, 8.8e-2; 128²: 3.1e-2, 4.5e-2; 192²: 2.45e-2, 3.22e-2; 256²: 1.9e-2, 2.4e-2.
    // At 192² (36,864 particles) both are below 4e-2, so both are asserted here.
    let run = sedov_2d::run(&runner(), 192).unwrap();
    let m = run.measurement;
    let sim = &run.run;
    let e0 = sim.diagnostics[0].total;
    let drift = sim.diagnostics.iter().map(|d| ((d.total - e0) / e0).abs()).fold(0.0, f64::max);
    eprintln!(
        "sedov 2D 192²: GANDALF L1(P) = {:.3e}; R_s {:.4} vs {:.4}; normalised over 0.4 < r/R_s < 1: {:?}; max |dE/E0| = {drift:.2e}",
        run.gandalf_pressure_l1, m.shock_radius, m.exact_shock_radius, m.errors
    );
    assert!(run.gandalf_pressure_l1 < 4e-2, "GANDALF L1(P) = {:.3e}", run.gandalf_pressure_l1);
    assert!(m.errors.pressure < 4e-2, "L1(P)/P_s on 0.4 < r/R_s < 1 = {:.3e}", m.errors.pressure);
    assert!((m.shock_radius / m.exact_shock_radius - 1.0).abs() < 0.03, "{m:?}");
    // Energy with the 2D kernel and grad-h terms: 3e-3 bounds the drift (printed above).
    assert!(drift < 3e-3, "max |dE/E0| = {drift:.2e}");
}

#[test]
fn noh_post_shock_density_within_ten_per_cent_of_64() {
    // t = 0.6, shock at r = 0.2 = 5 lattice spacings (spacing 0.04, ~65,000 particles): mean ρ
    // over t/6 < r < 0.8 t/3, inside the shock and away from the wall-heated centre and the
    // smoothed front. problems/noh/scene.json runs the Cullen–Dehnen switch (source only where
    // ∇·v < 0, decay length 2): measured 62.4 (−2.6 %; 59.0 before the ∇·v < 0 condition),
    // |ΔE/E₀| ≤ 2.6e-4. With constant α = 1 the converging pre-shock gas is viscously heated
    // (u = 0.045 at r = 0.3 instead of ~0) and the plateau reaches 27.6 at spacing 0.05 (the
    // switch: 54.8 there; 41.3 with CD10's published decay length 0.05). Bar: 64 ± 10 %.
    let (sim, m) = noh::run(&runner(), 0.04).unwrap();
    let e0 = sim.diagnostics[0].total;
    let drift = sim.diagnostics.iter().map(|d| ((d.total - e0) / e0).abs()).fold(0.0, f64::max);
    eprintln!("noh spacing 0.04: {m:?}, max |dE/E0| = {drift:.2e}");
    assert!(m.post_shock_particles > 1000, "{m:?}");
    assert!((m.post_shock_density / 64.0 - 1.0).abs() < 0.10, "post-shock rho = {:.2}", m.post_shock_density);
    // Energy: the switch keeps Π_ij symmetric; 1e-3 is 4x the measured drift.
    assert!(drift < 1e-3, "max |dE/E0| = {drift:.2e}");
}

#[test]
fn cold_uniform_sphere_reaches_half_its_radius_at_the_free_fall_time() {
    // Pressure-free collapse: every shell reaches r0/2 at t = 0.9089 (M = R = G = 1). The gas
    // has u = 1e-4 (E_th/|W| = 1.7e-4) and softening 0.01; the delay is numerical and falls
    // with N (measured by `treesph validate`: 1.99 % at N = 2,176, 0.57 % at 10,395, order 2.3).
    // Bar: 2 % (issue) at N ≈ 5,000, printed.
    let run = cold_collapse::run(&runner(), 5000).unwrap();
    let off = run.half_radius_time / cold_collapse::COLD_COLLAPSE_HALF_TIME - 1.0;
    eprintln!("cold collapse: {} particles, t_half = {:.5} ({off:+.4})", run.particles, run.half_radius_time);
    assert!(off.abs() < 0.02, "t_half = {} ({off:+.4})", run.half_radius_time);
}

#[test]
fn plummer_lagrangian_radii_show_no_secular_drift_over_ten_crossing_times() {
    // Gravity only, N = 16,384 (problems/plummer/scene.json: the sample rescaled to exact virial
    // equilibrium, geometric θ = 0.8 with quadrupoles, Δt ≤ 0.02), 10 crossing times (2√2
    // each). The instantaneous radii carry the sample's Poisson noise (max deviation 3.5 / 1.3 /
    // 1.7 % for r10 / r50 / r90 here, ∝ N^{-1/2}: `treesph validate`), so the bar is on the
    // secular trend, the least-squares line's change over the run. What trend is left is the
    // sphere's own two-body relaxation (t_rh ≈ 0.138 N r_h^{3/2} / ln(0.11 N) ≈ 72 crossing
    // times at this N): at N = 4,096 it gives r90 +3.4 to +4.7 % (θ = 0.5 or 0.8, Δt 0.01 or
    // 0.02), at 16,384 +1.3 % (seed 1) and −0.1 % (seed 2). Measured here (seed 1): −0.1 %,
    // +0.2 %, +1.3 % with per-particle walks; −0.5 %, +0.5 %, +1.9 % with the group walks,
    // whose more accurate forces change the realisation of the relaxation (the r90 trend moves
    // by about 1 % between realisations, as the two seeds show). Bar: 2 % on all three (issue),
    // tightened to 1 % for r10 and r50, which beat it by a wide margin (seed 2 gives −0.8 % and
    // −0.5 % there).
    let run = plummer::run(&runner(), 16_384).unwrap();
    eprintln!("plummer N = 16384: max dev {:?}, trend {:?}", run.max_drift, run.trend);
    assert!(run.trend[0].abs() < 0.01 && run.trend[1].abs() < 0.01, "trends {:?}", run.trend);
    assert!(run.trend[2].abs() < 0.02, "r90 trend {:?}", run.trend[2]);
}

#[test]
fn gas_in_a_live_halo_stays_in_equilibrium_for_five_crossing_times() {
    // A gas sphere in a live collisionless halo of nine times its mass, both on one Plummer
    // profile (M = a = G = 1 in total; halo crossing time 2√2 (a/a_NB)^{3/2} = 6.26 with
    // a_NB = 3π/16), the gas hydrostatic in the total potential, 4,000 gas and 8,000 halo
    // particles, softening 0.05 a. Equilibrium is the truth: the halo's Lagrangian radii and
    // the gas's central density must stay at their initial values over five crossing times
    // (t = 31.3). Bars (issue: 5 %, aim 2 %): the halo radii's maximum deviation 5 % (measured
    // 4.1 / 1.7 / 3.2 % for r10 / r50 / r90; it includes the sample's Poisson noise and the
    // wandering of the halo core about its centre of mass) and their least-squares trends 2 %
    // (measured −0.1 / +0.4 / +1.5 %); the central gas density's trend 5 % (measured −4.0 %).
    // The density's instantaneous value follows the halo core's particle noise: dips of up to
    // 9 % coincide with the r10 excursions. They are not viscous heating (the Cullen–Dehnen
    // switch gives the same), not the gas's start (u set from the SPH density instead of the
    // analytic one: 9.8 %), not a sampling artefact of the halo (stratified, mirrored halo
    // sample: 10.6 %) and not the sharp 0.5 a window (a kernel-weighted density of the same
    // width: 9.4 %); they fall with N: 9.2 % (4,000 gas + 8,000 halo), 7.3 % (4k + 16k),
    // 7.6 % (8k + 8k), 5.8 % (8k + 16k), 3.8 % (16k + 32k, with the halo radii within 1.8 %,
    // the density trend 0.3 % and energy to 6.3e-5: `treesph validate --only gas_in_live_halo`,
    // validation/gas_in_live_halo/results.md). The 5 % on it is met there, at four
    // times this test's cost; here it is a regression guard 20 % above the measured 9.2 %. Total energy to 1e-3 (issue; measured 1.5e-4).
    let run = gas_in_live_halo::run(&runner(), 4000, 8000, gas_in_live_halo::END_TIME).unwrap();
    let drift = run.energy_error;
    // The gas holds 10 % of the Plummer mass M(<0.5 a) = 0.5³/1.25^{3/2} = 0.0894 M.
    let analytic = 0.1 * 0.125 / 1.25f64.powf(1.5) / (4.0 * std::f64::consts::PI / 3.0 * 0.125);
    eprintln!(
        "gas in live halo: initial central gas density {:.4e} (analytic {analytic:.4e}); halo radii (r10, r50, \
         r90) max deviation {:?}, trend {:?}; central gas density max deviation {:.3e}, trend {:+.3e}; max \
         |dE/E0| = {drift:.2e}, {} steps",
        run.initial_density,
        run.radii_max_deviation,
        run.radii_trend,
        run.density_max_deviation,
        run.density_trend,
        run.run.steps
    );
    assert!(
        run.radii_max_deviation.iter().all(|&d| d < 0.05),
        "halo Lagrangian radii moved: {:?}",
        run.radii_max_deviation
    );
    assert!(run.radii_trend.iter().all(|&d| d.abs() < 0.02), "halo radii trends {:?}", run.radii_trend);
    assert!(run.density_trend.abs() < 0.05, "central gas density trend {:+.3e}", run.density_trend);
    assert!(run.density_max_deviation < 0.11, "central gas density max deviation {:.3e}", run.density_max_deviation);
    assert!(drift < 1e-3, "max |dE/E0| = {drift:.2e}");
}
