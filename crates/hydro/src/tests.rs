//! Unit tests of the SPH equations against exact properties.

use crate::viscosity::AlphaStart;
use crate::{make_scheme, Eos, SchemeKind, SphParams, Viscosity, ViscositySwitch};
use glam::DVec3;
use rand::{rngs::StdRng, Rng, SeedableRng};
use treesph_core::{Domain, GasFields, HydroInput, Targets, WorkLog};
use treesph_kernels::KernelKind;

struct Setup {
    positions: Vec<DVec3>,
    velocities: Vec<DVec3>,
    masses: Vec<f64>,
    gas: GasFields,
    domain: Domain,
}

impl Setup {
    /// One evaluation with a fresh scheme; returns its work log.
    fn run(&mut self, kind: SchemeKind, params: SphParams) -> WorkLog {
        let mut scheme = make_scheme(SphParams { scheme: kind, ..params });
        let input = HydroInput {
            positions: &self.positions,
            velocities: &self.velocities,
            masses: &self.masses,
            domain: &self.domain,
            timesteps: &[],
        };
        let mut work = WorkLog::new();
        scheme.compute(input, &mut self.gas, Targets::All, &mut work).unwrap();
        work
    }
}

/// A cubic lattice of `g³` unit-mass particles with spacing 1/g in a periodic unit box:
/// density exactly g³.
fn periodic_lattice(g: usize, u: f64) -> Setup {
    let d = 1.0 / g as f64;
    let mut positions = Vec::new();
    for i in 0..g {
        for j in 0..g {
            for k in 0..g {
                positions.push(DVec3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * d);
            }
        }
    }
    let n = positions.len();
    Setup {
        velocities: vec![DVec3::ZERO; n],
        masses: vec![1.0; n],
        gas: GasFields::new(vec![u; n], vec![2.5 * d; n]),
        positions,
        domain: Domain::periodic_box(DVec3::ZERO, DVec3::ONE, [true; 3]),
    }
}

fn random_gas(n: usize, seed: u64) -> Setup {
    let mut rng = StdRng::seed_from_u64(seed);
    let positions: Vec<DVec3> = (0..n).map(|_| DVec3::new(rng.gen(), rng.gen(), rng.gen())).collect();
    let velocities: Vec<DVec3> = (0..n).map(|_| DVec3::new(rng.gen(), rng.gen(), rng.gen()) - 0.5).collect();
    let masses: Vec<f64> = (0..n).map(|_| rng.gen_range(0.5..1.5) / n as f64).collect();
    let u: Vec<f64> = (0..n).map(|_| rng.gen_range(0.5..2.0)).collect();
    Setup {
        positions,
        velocities,
        masses,
        gas: GasFields::new(u, vec![0.1; n]),
        domain: Domain::periodic_box(DVec3::ZERO, DVec3::ONE, [true; 3]),
    }
}

/// The work table's pair count is what the two loops do, counted against all pairs: the density
/// loop's neighbours inside `h_i` (self included) plus the force loop's `j ≠ i` inside
/// `max(h_i, h_j)`. Exact integers, so the bar is equality (the table once counted the density
/// loop's pairs twice: 53,308 here).
#[test]
fn the_pair_counter_counts_each_loops_pairs_once() {
    let mut s = random_gas(300, 11);
    let work = s.run(SchemeKind::GradH, SphParams::for_kernel(KernelKind::CubicSpline));
    let h = &s.gas.smoothing_length;
    let n = s.positions.len();
    let mut expected = 0u64;
    for i in 0..n {
        for j in 0..n {
            let r = s.domain.separation(s.positions[i], s.positions[j]).length();
            expected += u64::from(r < h[i]) + u64::from(j != i && r < h[i].max(h[j]));
        }
    }
    assert_eq!(work.get(treesph_core::Counter::HydroPairs), expected);
}

#[test]
fn density_of_a_uniform_lattice_equals_the_lattice_density() {
    // SPH density on a cubic lattice differs from the continuum value by the kernel's
    // discretisation error, which for design neighbour numbers is below 0.5 % for every kernel
    // here (measured: cubic 1.1e-3, quintic 1.1e-4, C2 3.7e-3, C4 6.1e-4, C6 1.5e-4; Wendland
    // kernels are known to overestimate density, Dehnen & Aly 2012 §5); a wrong
    // normalisation or a missing self-term is ≥ 2 % off.
    for kernel in KernelKind::ALL {
        let g = 16;
        let mut s = periodic_lattice(g, 1.0);
        s.run(SchemeKind::GradH, SphParams::for_kernel(kernel));
        let exact = (g * g * g) as f64;
        eprintln!("{}: lattice density error {:.2e}", kernel.name(), (s.gas.density[0] / exact - 1.0).abs());
        for (i, rho) in s.gas.density.iter().enumerate() {
            let err = (rho / exact - 1.0).abs();
            assert!(err < 5e-3, "{}: particle {i} density error {err:.2e}", kernel.name());
        }
        // Lattice symmetry: every particle gets the same h, and N_ngb is met.
        let h0 = s.gas.smoothing_length[0];
        assert!(s.gas.smoothing_length.iter().all(|h| (h / h0 - 1.0).abs() < 1e-9));
        let n_ngb = 4.0 / 3.0 * std::f64::consts::PI * h0.powi(3) * s.gas.density[0];
        assert!((n_ngb / kernel.default_neighbours() - 1.0).abs() < 1e-5, "{}: N_ngb = {n_ngb}", kernel.name());
    }
}

#[test]
fn forces_on_a_uniform_periodic_lattice_vanish() {
    // Uniform pressure on a symmetric lattice: every pair force has an opposite partner, so the
    // sum cancels to round-off. Scale: P/(ρ h) per particle; bar 1e-10 of it.
    for kind in [SchemeKind::GradH, SchemeKind::Classic] {
        let mut s = periodic_lattice(12, 1.5);
        s.run(kind, SphParams::for_kernel(KernelKind::CubicSpline));
        let scale = s.gas.pressure[0] / (s.gas.density[0] * s.gas.smoothing_length[0]);
        let worst = s.gas.acceleration.iter().map(|a| a.length()).fold(0.0, f64::max);
        assert!(worst < 1e-10 * scale, "{kind:?}: |a| = {worst:e} vs scale {scale:e}");
        assert!(s.gas.internal_energy_rate.iter().all(|du| du.abs() < 1e-10 * scale));
    }
}

/// dE/dt = Σ m (v·a + du/dt) and its scale Σ m (|v·a| + |du/dt|).
fn energy_rate(s: &Setup) -> (f64, f64) {
    let (mut total, mut scale) = (0.0, 0.0);
    for i in 0..s.masses.len() {
        let kinetic = s.masses[i] * s.velocities[i].dot(s.gas.acceleration[i]);
        let thermal = s.masses[i] * s.gas.internal_energy_rate[i];
        total += kinetic + thermal;
        scale += kinetic.abs() + thermal.abs();
    }
    (total, scale)
}

#[test]
fn grad_h_scheme_conserves_energy_to_round_off_without_viscosity() {
    // Σ m (v·dv/dt + du/dt) = 0 is an algebraic identity of the grad-h equations (Price 2012 §3.2);
    // Phantom checks it to 5e-12. Bar: 1e-10 of Σ m (|v·a| + |du/dt|).
    for kernel in [KernelKind::CubicSpline, KernelKind::WendlandC2] {
        let mut s = random_gas(2000, 9);
        let mut params = SphParams::for_kernel(kernel);
        params.viscosity.alpha = 0.0;
        params.viscosity.conduction = 0.0;
        s.run(SchemeKind::GradH, params);
        let (total, scale) = energy_rate(&s);
        assert!(total.abs() < 1e-10 * scale, "{}: dE/dt = {total:e}, scale {scale:e}", kernel.name());
    }
}

#[test]
fn grad_h_scheme_conserves_energy_to_round_off_with_dissipation() {
    // Viscosity (with the Balsara switch) and conduction are pairwise symmetric, so the
    // identity Σ m (v·a + du/dt) = 0 must survive them at the same round-off bar.
    let mut s = random_gas(2000, 12);
    let mut params = SphParams::for_kernel(KernelKind::CubicSpline);
    params.viscosity = Viscosity { alpha: 1.0, balsara: true, conduction: 1.0, ..Default::default() };
    s.run(SchemeKind::GradH, params);
    let (total, scale) = energy_rate(&s);
    assert!(total.abs() < 1e-10 * scale, "dE/dt = {total:e}, scale {scale:e}");
}

#[test]
fn hydro_forces_conserve_momentum_to_round_off() {
    // Every pair term is antisymmetric in i ↔ j (both schemes, with viscosity): Σ m a = 0.
    for kind in [SchemeKind::GradH, SchemeKind::Classic] {
        let mut s = random_gas(2000, 10);
        s.run(kind, SphParams::for_kernel(KernelKind::CubicSpline));
        let total: DVec3 = (0..s.masses.len()).map(|i| s.masses[i] * s.gas.acceleration[i]).sum();
        let scale: f64 = (0..s.masses.len()).map(|i| s.masses[i] * s.gas.acceleration[i].length()).sum();
        assert!(total.length() < 1e-12 * scale, "{kind:?}: |Σ m a| = {:e} vs {scale:e}", total.length());
    }
}

#[test]
fn viscosity_only_heats() {
    // Π_ij > 0 only for approaching pairs, where v_ij·∇W̄ > 0: the viscous du/dt of every
    // particle is ≥ 0. Compare each particle's du/dt with and without viscosity.
    let mut params = SphParams::for_kernel(KernelKind::CubicSpline);
    params.viscosity = Viscosity { alpha: 1.0, balsara: false, ..Default::default() };
    let mut with = random_gas(1500, 11);
    with.run(SchemeKind::GradH, params);
    params.viscosity.alpha = 0.0;
    let mut without = random_gas(1500, 11);
    without.run(SchemeKind::GradH, params);
    let mut heated = 0;
    for i in 0..1500 {
        let viscous = with.gas.internal_energy_rate[i] - without.gas.internal_energy_rate[i];
        assert!(
            viscous >= -1e-12 * without.gas.internal_energy_rate[i].abs().max(1.0),
            "particle {i} cooled by viscosity: {viscous:e}"
        );
        heated += (viscous > 0.0) as usize;
    }
    assert!(heated > 100, "a random velocity field must have approaching pairs");
}

#[test]
fn isothermal_gas_has_no_energy_equation() {
    let mut s = random_gas(500, 12);
    let mut params = SphParams::for_kernel(KernelKind::CubicSpline);
    params.eos = Eos::Isothermal { sound_speed: 0.7 };
    s.run(SchemeKind::GradH, params);
    assert!(s.gas.internal_energy_rate.iter().all(|&du| du == 0.0));
    assert!((s.gas.pressure[3] - 0.49 * s.gas.density[3]).abs() < 1e-12 * s.gas.pressure[3]);
}

#[test]
fn conduction_conserves_energy_and_flows_from_hot_to_cold() {
    // Conduction terms are antisymmetric in i ↔ j: Σ m du/dt from conduction alone is zero to
    // round-off, and a hot particle among cold neighbours cools.
    let mut params = SphParams::for_kernel(KernelKind::CubicSpline);
    params.viscosity.alpha = 0.0;
    params.viscosity.conduction = 1.0;
    let mut with = random_gas(1500, 13);
    let mut without = random_gas(1500, 13);
    with.velocities.iter_mut().for_each(|v| *v = DVec3::ZERO);
    without.velocities.iter_mut().for_each(|v| *v = DVec3::ZERO);
    with.gas.internal_energy[7] = 50.0;
    without.gas.internal_energy[7] = 50.0;
    with.run(SchemeKind::GradH, params);
    params.viscosity.conduction = 0.0;
    without.run(SchemeKind::GradH, params);
    let (mut total, mut scale) = (0.0, 0.0);
    for i in 0..1500 {
        let c = with.masses[i] * (with.gas.internal_energy_rate[i] - without.gas.internal_energy_rate[i]);
        total += c;
        scale += c.abs();
    }
    assert!(scale > 0.0 && total.abs() < 1e-12 * scale, "Σ m du_cond = {total:e} vs {scale:e}");
    assert!(with.gas.internal_energy_rate[7] < without.gas.internal_energy_rate[7], "the hot particle must cool");
}

#[test]
fn grad_h_energy_identity_holds_with_per_particle_alpha_from_the_switch() {
    // With the Cullen–Dehnen switch α_i differs per particle, but Π_ij uses ½(α_i + α_j), so
    // the pair term stays symmetric and Σ m (v·a + du/dt) = 0 to round-off as before. A
    // second evaluation after the velocities change by a random field gives each particle its
    // own compression rate, hence its own α_i.
    let mut s = random_gas(2000, 14);
    let mut params = SphParams::for_kernel(KernelKind::CubicSpline);
    params.viscosity = Viscosity {
        alpha: 1.0,
        balsara: true,
        conduction: 1.0,
        switch: ViscositySwitch::CullenDehnen,
        alpha_min: 0.0,
        ..Default::default()
    };
    let mut scheme = make_scheme(params);
    let mut rng = StdRng::seed_from_u64(15);
    for step in 0..2 {
        s.gas.evaluation_interval.fill(if step == 0 { 0.0 } else { 1e-3 });
        if step == 1 {
            s.velocities.iter_mut().for_each(|v| *v += 0.3 * (DVec3::new(rng.gen(), rng.gen(), rng.gen()) - 0.5));
        }
        let input = HydroInput {
            positions: &s.positions,
            velocities: &s.velocities,
            masses: &s.masses,
            domain: &s.domain,
            timesteps: &[],
        };
        scheme.compute(input, &mut s.gas, Targets::All, &mut WorkLog::new()).unwrap();
    }
    let alphas = &s.gas.viscosity_alpha;
    let (lo, hi) = alphas.iter().fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
    assert!(lo >= 0.0 && hi <= 1.0 && hi - lo > 0.5, "alpha spans [{lo}, {hi}]");
    let (total, scale) = energy_rate(&s);
    assert!(total.abs() < 1e-10 * scale, "dE/dt = {total:e}, scale {scale:e}");
}

#[test]
fn cullen_dehnen_alpha_rises_at_once_and_decays_on_its_timescale() {
    let v = Viscosity { alpha: 1.5, switch: ViscositySwitch::CullenDehnen, alpha_min: 0.05, ..Default::default() };
    // First evaluation: no previous ∇·v; start at the floor (or, if asked, at the maximum).
    assert_eq!(v.particle_alpha(0.0, -3.0, 0.0, 0.0, 0.1, 1.0, 2.0), 0.05);
    let from_top = Viscosity { alpha_start: AlphaStart::Maximum, ..v };
    assert_eq!(from_top.particle_alpha(0.0, -3.0, 0.0, 0.0, 0.1, 1.0, 2.0), 1.5);
    // Compression rate 100 with h = 0.1: h²A = 1; v = max(½ · 2, 1) = 1 → α_loc = 1.5 / 2.
    let risen = v.particle_alpha(0.05, -1.0, 0.0, 0.01, 0.1, 1.0, 2.0);
    assert!((risen - 0.75).abs() < 1e-12, "{risen}");
    // A divergence falling but still positive (an expansion slowing down) is no shock: no
    // source, as SPHENIX counts compression only where ∇·v < 0 (main raised α to 0.75 here).
    let expanding = v.particle_alpha(0.05, 0.5, 1.5, 0.01, 0.1, 1.0, 2.0);
    assert_eq!(expanding, 0.05, "expanding flow raised α to {expanding}");
    // No compression: τ = h / (2ℓ v) = 0.1 / (2 · 2 · 1) = 0.025; after one τ the excess over
    // α_loc = 0 falls by e. With CD10's ℓ = 0.05, τ = 1 and the same interval removes 2.5 %.
    let decayed = v.particle_alpha(0.75, 0.0, 0.0, 0.025, 0.1, 1.0, 2.0);
    assert!((decayed - 0.75 / std::f64::consts::E).abs() < 1e-12, "{decayed}");
    let published = Viscosity { decay_length: 0.05, ..v };
    let slow = published.particle_alpha(0.75, 0.0, 0.0, 0.025, 0.1, 1.0, 2.0);
    assert!((slow - 0.75 * (-0.025f64).exp()).abs() < 1e-12, "{slow}");
}

#[test]
fn velocity_signal_conduction_ignores_pressure_jumps_at_rest() {
    // The pressure signal conducts wherever pressure differs, as across a hydrostatic pressure
    // gradient; the velocity signal |v_ij · r̂_ij| only where particles approach or recede.
    use crate::ConductionSignal;
    let pressure = Viscosity { conduction: 1.0, ..Default::default() };
    let velocity = Viscosity { conduction_signal: ConductionSignal::Velocity, ..pressure };
    // u_i = 2, u_j = 1, P_i = 4, P_j = 1, ρ = 1: v_u = √3 for the pressure signal.
    let at_rest = |v: &Viscosity| v.conduction_factor(2.0, 1.0, 4.0, 1.0, 1.0, 1.0, 0.0);
    assert!((at_rest(&pressure) - 3f64.sqrt()).abs() < 1e-15);
    assert_eq!(at_rest(&velocity), 0.0);
    // Approaching at w = −0.5: v_u = 0.5, antisymmetric under i ↔ j.
    let moving = velocity.conduction_factor(2.0, 1.0, 4.0, 1.0, 1.0, 1.0, -0.5);
    assert_eq!(moving, 0.5);
    assert_eq!(velocity.conduction_factor(1.0, 2.0, 1.0, 4.0, 1.0, 1.0, -0.5), -moving);
}

#[test]
fn the_density_prediction_of_a_drift_is_second_order_accurate() {
    // An inactive particle's density and smoothing length are predicted by the drift from its
    // ∇·v (dρ/dt = −ρ ∇·v, dh/dt = (h/3) ∇·v). The density sum with h following ρ changes
    // at the rate (1/Ω) Σ m_j v_ij·∇W_ij (Price 2012 eq. 101): only with the 1/Ω in ∇·v is
    // the prediction exact to first order, so that its error against the density summed at
    // the drifted positions falls 4× when the drift is halved. Without it the error is first
    // order and falls 2× (measured: mean density error 9.3e-4 → 4.6e-4 without, 2.4e-5 →
    // 5.9e-6 with). Random particles (so Ω varies) in a smooth, compressive velocity field.
    use std::f64::consts::TAU;
    let mut s = random_gas(3000, 21);
    for (v, x) in s.velocities.iter_mut().zip(&s.positions) {
        *v = DVec3::new(0.3 * (TAU * x.x).sin(), 0.2 * (TAU * x.y).cos(), 0.1 * (TAU * (x.z + x.x)).sin());
    }
    let params = SphParams { h_tolerance: 1e-12, ..SphParams::for_kernel(KernelKind::CubicSpline) };
    s.run(SchemeKind::GradH, params);
    let scheme = make_scheme(SphParams { scheme: SchemeKind::GradH, ..params });
    let errors = |dt: f64| {
        let mut predicted = s.gas.clone();
        scheme.drift(&mut predicted, dt);
        let mut moved = Setup {
            positions: s
                .positions
                .iter()
                .zip(&s.velocities)
                .map(|(x, v)| (*x + *v * dt).rem_euclid(DVec3::ONE))
                .collect(),
            velocities: s.velocities.clone(),
            masses: s.masses.clone(),
            gas: s.gas.clone(),
            domain: s.domain,
        };
        moved.run(SchemeKind::GradH, params);
        let n = s.masses.len() as f64;
        let density = (0..s.masses.len())
            .map(|i| ((predicted.density[i] - moved.gas.density[i]) / moved.gas.density[i]).abs())
            .sum::<f64>()
            / n;
        let smoothing = (0..s.masses.len())
            .map(|i| {
                ((predicted.smoothing_length[i] - moved.gas.smoothing_length[i]) / moved.gas.smoothing_length[i]).abs()
            })
            .sum::<f64>()
            / n;
        (density, smoothing)
    };
    let (rho_1, h_1) = errors(0.004);
    let (rho_2, h_2) = errors(0.002);
    eprintln!(
        "mean error of the prediction: ρ {rho_1:.3e} → {rho_2:.3e} (×{:.2}), h {h_1:.3e} → {h_2:.3e} (×{:.2})",
        rho_1 / rho_2,
        h_1 / h_2
    );
    // Second order gives 4, first order 2; 3 separates them with room for the O(dt³) terms.
    assert!(rho_1 / rho_2 > 3.0, "density prediction is not second order: ×{:.2}", rho_1 / rho_2);
    assert!(h_1 / h_2 > 3.0, "smoothing-length prediction is not second order: ×{:.2}", h_1 / h_2);
}

#[test]
fn the_heating_step_bounds_the_growth_of_u_and_leaves_cooling_gas_alone() {
    // u = 2 heating at du/dt = 4 with C_u = 0.1: Δt = 0.1 × 2 / 4 = 0.05 exactly; the same gas
    // cooling at du/dt = −4, or without the criterion, keeps its other limits (here 1, with no
    // signal velocity and no acceleration set).
    let mut gas = treesph_core::GasFields::new(vec![2.0; 3], vec![0.1; 3]);
    gas.internal_energy_rate = vec![4.0, -4.0, 0.0];
    let with = crate::HydroTimestep { heating_factor: Some(0.1), ..Default::default() };
    let steps: Vec<f64> = (0..3).map(|i| with.particle_timestep(&gas, glam::DVec3::ZERO, i, 1.0)).collect();
    assert_eq!(steps, [0.1 * 2.0 / 4.0, 1.0, 1.0]);
    let without = crate::HydroTimestep::default();
    assert_eq!(without.particle_timestep(&gas, glam::DVec3::ZERO, 0, 1.0), 1.0);
    // The scene option: positive, and only for an equation of state that evolves u.
    let mut params = crate::SphParams::for_kernel(treesph_kernels::KernelKind::CubicSpline);
    params.heating_factor = Some(0.1);
    assert!(params.validate().is_ok());
    params.heating_factor = Some(0.0);
    assert!(params.validate().unwrap_err().to_string().contains("heating_factor"));
    params.heating_factor = Some(0.1);
    params.eos = crate::Eos::Isothermal { sound_speed: 1.0 };
    assert!(params.validate().unwrap_err().to_string().contains("heating_factor"));
}

#[test]
fn a_pair_evaluated_once_gives_the_bits_of_both_sides() {
    // `pair_both` shares the terms of `pair(i, j, dx)` and `pair(j, i, −dx)`: every shared
    // operation is symmetric or an exact negation, so the bar is bit equality, with viscosity,
    // both conduction signals and adaptive-softening corrections acting.
    use crate::scheme::ForceInput;
    use crate::{ConductionSignal, GradH, PairForce};
    use treesph_kernels::CubicSpline;
    let mut rng = StdRng::seed_from_u64(23);
    let input = |rng: &mut StdRng| {
        let h: f64 = rng.gen_range(0.5..1.5);
        ForceInput {
            velocity: DVec3::new(rng.gen(), rng.gen(), rng.gen()) - 0.5,
            mass: rng.gen_range(0.5..1.5),
            smoothing_length: h,
            inv_smoothing_length: 1.0 / h,
            density: rng.gen_range(0.5..2.0),
            pressure_term: rng.gen_range(0.1..1.0),
            sound_speed: rng.gen_range(0.5..1.5),
            viscosity_multiplier: rng.gen_range(0.0..1.0),
            internal_energy: rng.gen_range(0.5..2.0),
            pressure: rng.gen_range(0.5..2.0),
            softening_correction: rng.gen_range(-0.1..0.1),
            timestep: rng.gen_range(0.1..1.0),
        }
    };
    let bits = |v: DVec3| v.to_array().map(f64::to_bits);
    let mut checked = 0;
    for conduction in [0.0, 1.0] {
        for signal in [ConductionSignal::Pressure, ConductionSignal::Velocity] {
            let viscosity = Viscosity { alpha: 1.0, conduction, conduction_signal: signal, ..Default::default() };
            for _ in 0..2000 {
                let (i, j) = (input(&mut rng), input(&mut rng));
                let dx = (DVec3::new(rng.gen(), rng.gen(), rng.gen()) - 0.5) * 1.5;
                let r = dx.length();
                let (a_i, du_i, a_j, du_j, v_sig) = GradH::pair_both(&CubicSpline, &viscosity, &i, &j, dx, r, 1.0 / r);
                let (b_i, dv_i, w_i) = GradH::pair(&CubicSpline, &viscosity, &i, &j, dx, r, 1.0 / r);
                let (b_j, dv_j, w_j) = GradH::pair(&CubicSpline, &viscosity, &j, &i, -dx, r, 1.0 / r);
                assert_eq!((bits(a_i), du_i.to_bits(), v_sig.to_bits()), (bits(b_i), dv_i.to_bits(), w_i.to_bits()));
                assert_eq!((bits(a_j), du_j.to_bits(), v_sig.to_bits()), (bits(b_j), dv_j.to_bits(), w_j.to_bits()));
                checked += usize::from(a_i != DVec3::ZERO);
            }
        }
    }
    assert!(checked > 1000, "too few pairs inside a kernel: {checked}");
}

#[test]
fn the_force_loop_over_pairs_once_equals_the_gather_loop_to_the_rounding_of_its_order() {
    // A clumpy gas with smoothing lengths that differ threefold, in open space and in a periodic
    // box, with viscosity and conduction: the loop that visits each pair once against the gather
    // loop. The pair terms are the same bits and the neighbour sets the same, so the pair
    // counts, signal velocities and neighbour steps agree exactly, and the sums differ only by
    // the order of their n_i terms: at most 2 (n_i − 1) ε Σ_j |term_ij| (Higham 2002, eq. 4.4,
    // for each order), with Σ_j |term_ij| summed here over all pairs by brute force. Then the
    // pair-once loop is run on one thread and on two: bit-identical.
    use crate::scheme::ForceInput;
    use crate::{ConductionSignal, GradH, PairForce, Sph};
    use treesph_core::{HydroScheme, Module};
    use treesph_kernels::CubicSpline;
    let mut params = SphParams::for_kernel(KernelKind::CubicSpline);
    params.viscosity = Viscosity { alpha: 1.0, balsara: true, conduction: 1.0, ..Default::default() };
    // Open space takes the vector pair terms where the CPU has AVX-512 (`pair_lanes`): there
    // both conduction signals are checked.
    for (periodic, signal) in
        [(false, ConductionSignal::Pressure), (false, ConductionSignal::Velocity), (true, ConductionSignal::Pressure)]
    {
        params.viscosity.conduction_signal = signal;
        let mut s = random_gas(1200, 31);
        if !periodic {
            s.domain = Domain::open();
            // Half the particles squeezed towards a corner: a threefold spread of h.
            for (k, p) in s.positions.iter_mut().enumerate() {
                if k % 2 == 0 {
                    *p *= *p;
                }
            }
        }
        let timesteps: Vec<f64> = (0..s.positions.len()).map(|k| 1.0 / (1 + k % 5) as f64).collect();
        let input = HydroInput {
            positions: &s.positions,
            velocities: &s.velocities,
            masses: &s.masses,
            domain: &s.domain,
            timesteps: &timesteps,
        };
        let run = |s: &Setup, pairs_once: bool, threads: usize| {
            let mut gas = s.gas.clone();
            let mut scheme = Sph::<CubicSpline, GradH>::new(CubicSpline, SphParams { pairs_once, ..params });
            let mut work = WorkLog::new();
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                // Twice: the second evaluation starts from converged smoothing lengths.
                scheme.compute(input, &mut gas, Targets::All, &mut work).unwrap();
                let mut work = WorkLog::new();
                scheme.compute(input, &mut gas, Targets::All, &mut work).unwrap();
                (gas, work)
            })
        };
        let (gather, gather_work) = run(&s, false, 2);
        let (once, once_work) = run(&s, true, 2);
        let (once_serial, _) = run(&s, true, 1);
        assert!(once_work.elapsed(Module::HydroForces) > std::time::Duration::ZERO);
        assert_eq!(
            once_work.get(treesph_core::Counter::HydroForcePairs),
            gather_work.get(treesph_core::Counter::HydroForcePairs)
        );
        // The density loop is the same code: the force loop's inputs are the same bits.
        assert_eq!(gather.smoothing_length, once.smoothing_length);
        assert_eq!(gather.max_signal_velocity, once.max_signal_velocity);
        assert_eq!(gather.neighbour_timesteps, once.neighbour_timesteps);
        assert_eq!(once.acceleration, once_serial.acceleration, "pairs once, 1 and 2 threads");
        assert_eq!(once.internal_energy_rate, once_serial.internal_energy_rate);
        // Brute-force term magnitudes and counts.
        let inputs: Vec<ForceInput> = (0..s.positions.len())
            .map(|i| Sph::<CubicSpline, GradH>::force_input(&input, &gather, params.viscosity, i))
            .collect();
        let h = &gather.smoothing_length;
        let mut differing = 0;
        for i in 0..s.positions.len() {
            let (mut count, mut acc_scale, mut du_scale) = (0usize, 0.0, 0.0);
            for j in 0..s.positions.len() {
                let dx = s.domain.separation(s.positions[i], s.positions[j]);
                let r2 = dx.length_squared();
                if j == i || r2 == 0.0 || !(r2 < h[i] * h[i] || r2 < h[j] * h[j]) {
                    continue;
                }
                let r = r2.sqrt();
                let (a, du, _) = GradH::pair(&CubicSpline, &params.viscosity, &inputs[i], &inputs[j], dx, r, 1.0 / r);
                count += 1;
                acc_scale += a.abs().max_element();
                du_scale += du.abs();
            }
            let bound = 2.0 * count.saturating_sub(1) as f64 * f64::EPSILON;
            let acc_difference = (once.acceleration[i] - gather.acceleration[i]).abs().max_element();
            let du_difference = (once.internal_energy_rate[i] - gather.internal_energy_rate[i]).abs();
            assert!(
                acc_difference <= bound * acc_scale,
                "particle {i}: |Δa| {acc_difference:e}, bound {:e}",
                bound * acc_scale
            );
            assert!(
                du_difference <= bound * du_scale,
                "particle {i}: |Δu̇| {du_difference:e}, bound {:e}",
                bound * du_scale
            );
            differing += usize::from(acc_difference > 0.0);
        }
        // The two orders do differ (or the comparison would show nothing).
        assert!(differing > 0, "periodic {periodic}: the two loops gave the same bits everywhere");
    }
}
