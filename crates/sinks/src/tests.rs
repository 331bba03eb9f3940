//! Unit tests: Phantom's accretion and creation tests as truths (conservation to round-off),
//! and one refusal per creation test.

use crate::*;
use glam::DVec3;
use treesph_core::{
    Domain, GasFields, GravityFields, HydroInput, Kind, Particles, SourceTerms, SyncPoint, Targets, WorkLog,
};
use treesph_hydro::{make_scheme, SphParams};
use treesph_kernels::KernelKind;

/// Mass, momentum and angular momentum about the origin of everything, sink spins included.
fn totals(p: &Particles) -> (f64, DVec3, DVec3) {
    let mut mass = 0.0;
    let mut momentum = DVec3::ZERO;
    let mut angular = DVec3::ZERO;
    for i in 0..p.len() {
        mass += p.masses[i];
        momentum += p.masses[i] * p.velocities[i];
        angular += p.masses[i] * p.positions[i].cross(p.velocities[i]);
    }
    if let Some(s) = &p.sinks {
        angular += s.spin.iter().copied().sum::<DVec3>();
    }
    (mass, momentum, angular)
}

/// The scale of the angular momentum sum, `Σ m |r × v|`, for relative round-off bounds.
fn angular_scale(p: &Particles) -> f64 {
    (0..p.len()).map(|i| p.masses[i] * p.positions[i].cross(p.velocities[i]).length()).sum()
}

fn params(accretion_radius: f64) -> SinkParams {
    SinkParams {
        density_threshold: 1.0,
        accretion_radius,
        exclusion_radius: None,
        inner_fraction: 0.8,
        timestep_factor: 0.0125,
        create: true,
        softening_gas: None,
        softening_sinks: 0.0,
        merge_radius: 0.0,
        merge_radius_bound: 0.0,
        unconditional_factor: 0.0,
        at_sync_points: true,
    }
}

const NEWTONIAN: SinkPhysics = SinkPhysics {
    gravitational_constant: 1.0,
    softening: 0.0,
    adaptive_softening: false,
    thermal: ThermalEnergy::Specific,
};

/// Phantom's `test_accretion` case 1: a sink of mass 10 at (1, 1, 1) moving at −40 in each
/// component swallows two gas particles of mass 5 at (5, 5, 5) with velocities (40, 40, −10)
/// and (120, 120, −30) (f_acc = 1): the sink ends at (3, 3, 3) with velocity (20, 20, −30).
#[test]
fn accretion_takes_the_centre_of_mass_and_momentum_of_what_it_swallows() {
    let mut p = Particles::with_kinds(
        vec![DVec3::splat(5.0), DVec3::splat(5.0), DVec3::ONE],
        vec![DVec3::new(40.0, 40.0, -10.0), DVec3::new(120.0, 120.0, -30.0), DVec3::splat(-40.0)],
        vec![5.0, 5.0, 10.0],
        [2, 0, 1],
    );
    p.gas = Some(GasFields::new(vec![0.0; 2], vec![0.1; 2]));
    p.sinks = Some(treesph_core::SinkFields::new(vec![20.0]));
    let before = totals(&p);
    let mut sinks = SinkParticles::new(SinkParams { inner_fraction: 1.0, ..params(20.0) }, NEWTONIAN);
    assert_eq!(sinks.accrete(&mut p, 0.0), 2);
    assert_eq!(p.counts(), [0, 0, 1]);
    // 10·1 + 5·5 + 5·5 = 60 over 20, exactly representable: bar is exact equality.
    assert_eq!(p.positions[0], DVec3::splat(3.0));
    assert_eq!(p.velocities[0], DVec3::new(20.0, 20.0, -30.0));
    assert_eq!(p.masses[0], 20.0);
    assert_eq!(p.sinks.as_ref().unwrap().accreted_mass[0], 10.0);
    let after = totals(&p);
    assert_eq!(after.0, before.0);
    assert!((after.1 - before.1).length() <= 1e-15 * 1200.0, "momentum {:?} -> {:?}", before.1, after.1);
    // Phantom's bar for angular momentum: 1e-14 relative.
    assert!((after.2 - before.2).length() <= 1e-14 * 4000.0, "angular momentum {:?} -> {:?}", before.2, after.2);
}

/// A sink in a random cloud (Phantom's cases 2 and 3 eat part of a disc): mass, momentum and
/// angular momentum (orbital plus spin) are conserved to round-off (1e-14 of Σ m|r × v|, the
/// bar Phantom sets), and each particle in the outer shell is accreted only if bound with low
/// enough angular momentum.
#[test]
fn partial_accretion_conserves_angular_momentum_to_round_off() {
    use rand::{rngs::StdRng, Rng, SeedableRng};
    let mut rng = StdRng::seed_from_u64(3);
    let n = 1000;
    let h_acc = 0.3;
    let sink_position = DVec3::new(0.2, -0.1, 0.05);
    let sink_velocity = DVec3::new(0.1, 0.3, -0.2);
    let mut positions: Vec<DVec3> = (0..n)
        .map(|_| {
            sink_position + DVec3::new(rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0))
        })
        .collect();
    let mut velocities: Vec<DVec3> = (0..n)
        .map(|_| {
            sink_velocity + DVec3::new(rng.gen_range(-2.0..2.0), rng.gen_range(-2.0..2.0), rng.gen_range(-2.0..2.0))
        })
        .collect();
    let mut masses: Vec<f64> = (0..n).map(|_| rng.gen_range(0.5..1.5) * 1e-3).collect();
    positions.push(sink_position);
    velocities.push(sink_velocity);
    masses.push(1.0);
    let mut p = Particles::with_kinds(positions, velocities, masses, [n, 0, 1]);
    p.gas = Some(GasFields::new(vec![0.0; n], vec![0.05; n]));
    p.sinks = Some(treesph_core::SinkFields::new(vec![h_acc]));
    p.sinks.as_mut().unwrap().spin[0] = DVec3::new(1e-3, -2e-3, 5e-4);
    // The expected verdict for each gas particle, from the criteria written out directly.
    let expected: Vec<bool> = (0..n)
        .map(|j| {
            let d = p.positions[j] - sink_position;
            let u = p.velocities[j] - sink_velocity;
            let r = d.length();
            r < 0.8 * h_acc || (r < h_acc && 0.5 * u.length_squared() < 1.0 / r && d.cross(u).length_squared() < h_acc)
        })
        .collect();
    let accreted = expected.iter().filter(|&&a| a).count();
    let in_shell = |j: usize| {
        let r = (p.positions[j] - sink_position).length();
        r >= 0.8 * h_acc && r < h_acc
    };
    let shell = (0..n).filter(|&j| in_shell(j)).count();
    let shell_accreted = (0..n).filter(|&j| in_shell(j) && expected[j]).count();
    // The cloud must exercise both outcomes in the outer shell, or the test proves nothing.
    assert!(shell_accreted > 0 && shell_accreted < shell, "shell: {shell}, accreted {shell_accreted}");
    let targets = accretion_targets(&p, 0.8, 1.0);
    assert_eq!(targets.iter().map(|t| t.is_some()).collect::<Vec<_>>(), expected);
    let before = totals(&p);
    let scale = angular_scale(&p);
    let momentum_scale: f64 = (0..p.len()).map(|i| p.masses[i] * p.velocities[i].length()).sum();
    let mut sinks = SinkParticles::new(params(h_acc), NEWTONIAN);
    assert_eq!(sinks.accrete(&mut p, 0.0), accreted);
    assert_eq!(p.count(Kind::Gas), n - accreted);
    let after = totals(&p);
    assert!((after.0 - before.0).abs() <= 1e-15 * before.0);
    assert!((after.1 - before.1).length() <= 2e-15 * momentum_scale, "momentum {:?} -> {:?}", before.1, after.1);
    assert!((after.2 - before.2).length() <= 1e-14 * scale, "angular momentum {:?} -> {:?}", before.2, after.2);
}

/// A gas sphere for the creation tests: a cubic lattice of spacing 0.05 inside radius 0.2
/// (Phantom's `test_createsink` set-up, mass 1, G = 1), squeezed radially (r → 0.2 (r/0.2)^1.5)
/// so that the central particle is the densest, moving with `velocity(r)` and with specific
/// internal energy `u`. Density, h and ∇·v come from the SPH density loop; the potential from a
/// direct sum (ε = 0).
fn sphere(velocity: impl Fn(DVec3) -> DVec3, u: f64) -> Particles {
    let spacing = 0.05;
    let radius = 0.2;
    let mut positions = Vec::new();
    for i in -4..=4 {
        for j in -4..=4 {
            for k in -4..=4 {
                let x = DVec3::new(i as f64, j as f64, k as f64) * spacing;
                if x.length() <= radius + 1e-12 {
                    positions.push(x * (x.length() / radius).sqrt());
                }
            }
        }
    }
    let n = positions.len();
    let velocities: Vec<DVec3> = positions.iter().map(|&x| velocity(x)).collect();
    let masses = vec![1.0 / n as f64; n];
    let mut p = Particles::with_kinds(positions, velocities, masses, [n, 0, 0]);
    let mut gas = GasFields::new(vec![u; n], vec![0.1; n]);
    let mut scheme = make_scheme(SphParams::for_kernel(KernelKind::CubicSpline));
    let input = HydroInput {
        positions: &p.positions,
        velocities: &p.velocities,
        masses: &p.masses,
        domain: &Domain::open(),
        timesteps: &[],
    };
    scheme.compute(input, &mut gas, Targets::All, &mut WorkLog::new()).unwrap();
    p.gas = Some(gas);
    let mut gravity = GravityFields::new(n);
    for i in 0..n {
        gravity.potential[i] =
            (0..n).filter(|&j| j != i).map(|j| -p.masses[j] / (p.positions[i] - p.positions[j]).length()).sum();
    }
    p.gravity = Some(gravity);
    p
}

/// The collapsing, slowly rotating sphere every creation test starts from: infall at 0.1 r and
/// rotation Ω = 0.2 about z (so the conservation checks below are not of zeros).
fn collapsing(x: DVec3) -> DVec3 {
    -0.1 * x + DVec3::new(0.0, 0.0, 0.2).cross(x)
}

fn centre(p: &Particles) -> usize {
    (0..p.len()).min_by(|&a, &b| p.positions[a].length().total_cmp(&p.positions[b].length())).unwrap()
}

/// Phantom's `test_createsink`: exactly one sink forms, at the densest particle, and mass,
/// momentum and angular momentum are conserved by the creation to round-off (Phantom's bar for
/// angular momentum is 1e-10; ours is 1e-14 of Σ m|r × v|, what the update's arithmetic gives).
#[test]
fn one_sink_forms_in_a_collapsing_sphere_and_conserves_what_it_absorbs() {
    let mut p = sphere(collapsing, 0.0);
    let n = p.len();
    let densest = (0..n)
        .max_by(|&a, &b| p.gas.as_ref().unwrap().density[a].total_cmp(&p.gas.as_ref().unwrap().density[b]))
        .unwrap();
    assert_eq!(densest, centre(&p), "the squeezed lattice has its densest particle at the centre");
    let h = p.gas.as_ref().unwrap().smoothing_length[densest];
    let within = (0..n).filter(|&j| (p.positions[j] - p.positions[densest]).length() < h).count();
    let before = totals(&p);
    let scale = angular_scale(&p);
    let momentum_scale: f64 = (0..n).map(|i| p.masses[i] * p.velocities[i].length()).sum();
    let mut sinks = SinkParticles::new(params(0.15), NEWTONIAN);
    assert!(h <= 0.15, "h = {h}");
    assert!(sinks.create(&mut p, 0.0, None), "refusals: {:?}", sinks.refusals);
    assert_eq!(p.count(Kind::Sink), 1);
    assert_eq!(p.count(Kind::Gas), n - within);
    // A second call finds the next densest particle within r_crit = 0.3 of the sink: no second sink.
    assert!(!sinks.create(&mut p, 0.0, None));
    assert_eq!(p.count(Kind::Sink), 1);
    assert!(sinks.excluded > 0);
    let after = totals(&p);
    assert!((after.0 - before.0).abs() <= 1e-15, "mass {} -> {}", before.0, after.0);
    assert!((after.1 - before.1).length() <= 1e-15 * momentum_scale, "momentum {:?} -> {:?}", before.1, after.1);
    assert!((after.2 - before.2).length() <= 1e-14 * scale, "angular momentum {:?} -> {:?}", before.2, after.2);
    // The spin holds the absorbed gas's angular momentum about its centre of mass: the
    // rotation about z, so the spin points along +z.
    let spin = p.sinks.as_ref().unwrap().spin[0];
    assert!(spin.z > 0.0 && spin.x.abs() < 1e-12 * spin.z && spin.y.abs() < 1e-12 * spin.z, "spin {spin:?}");
}

fn refusal(p: &Particles, candidate: usize, params: &SinkParams, active: Option<&[bool]>) -> Option<Refusal> {
    examine(p, candidate, params, &NEWTONIAN, active).err()
}

#[test]
fn an_expanding_clump_is_refused() {
    let p = sphere(|x| 0.1 * x, 0.0);
    assert_eq!(refusal(&p, centre(&p), &params(0.15), None), Some(Refusal::Expanding));
}

#[test]
fn a_clump_wider_than_the_accretion_radius_is_refused() {
    let p = sphere(collapsing, 0.0);
    assert_eq!(refusal(&p, centre(&p), &params(0.15), None), None, "the reference clump passes");
    assert_eq!(refusal(&p, centre(&p), &params(0.05), None), Some(Refusal::WideKernel));
}

#[test]
fn a_clump_with_an_inactive_neighbour_is_refused() {
    let p = sphere(collapsing, 0.0);
    let c = centre(&p);
    let mut active = vec![true; p.len()];
    let neighbour = (0..p.len()).find(|&j| j != c && (p.positions[j] - p.positions[c]).length() < 0.05).unwrap();
    active[neighbour] = false;
    assert_eq!(refusal(&p, c, &params(0.15), Some(&active)), Some(Refusal::InactiveNeighbours));
}

#[test]
fn a_hot_clump_is_refused() {
    // u = 5 puts E_th far above |E_pot| of the clump (see the energies printed on failure).
    let p = sphere(collapsing, 5.0);
    assert_eq!(refusal(&p, centre(&p), &params(0.15), None), Some(Refusal::Hot));
}

/// Phantom's `f_crit_override`: the hot clump above becomes a sink when its density exceeds
/// `unconditional_factor × density_threshold`, and is refused as hot when it does not.
#[test]
fn a_hot_clump_denser_than_the_unconditional_density_becomes_a_sink() {
    let density = {
        let p = sphere(collapsing, 5.0);
        p.gas.as_ref().unwrap().density[centre(&p)]
    };
    for (factor, forms) in [(0.9 * density, true), (1.1 * density, false)] {
        let mut p = sphere(collapsing, 5.0);
        let mut sinks = SinkParticles::new(SinkParams { unconditional_factor: factor, ..params(0.15) }, NEWTONIAN);
        assert_eq!(sinks.create(&mut p, 0.0, None), forms, "factor {factor}, density {density}");
        assert_eq!((sinks.forced, sinks.refusals[Refusal::Hot as usize]), if forms { (1, 0) } else { (0, 1) });
    }
}

#[test]
fn a_rotationally_supported_clump_is_refused() {
    let p = sphere(|x| -0.1 * x + DVec3::new(0.0, 0.0, 60.0).cross(x), 0.0);
    assert_eq!(refusal(&p, centre(&p), &params(0.15), None), Some(Refusal::Rotating));
}

#[test]
fn a_candidate_off_the_potential_minimum_is_refused() {
    let p = sphere(collapsing, 0.0);
    let c = centre(&p);
    let off = (0..p.len())
        .filter(|&j| j != c)
        .min_by(|&a, &b| p.positions[a].length().total_cmp(&p.positions[b].length()))
        .unwrap();
    assert_eq!(refusal(&p, off, &params(0.15), None), Some(Refusal::NotPotentialMinimum));
}

#[test]
fn an_unbound_clump_is_refused() {
    // Fast infall: converging (∇·v < 0), no rotation, cold, but E_kin > |E_pot|.
    let p = sphere(|x| -60.0 * x, 0.0);
    assert_eq!(refusal(&p, centre(&p), &params(0.15), None), Some(Refusal::Unbound));
}

#[test]
fn sink_parameters_are_checked_by_field() {
    let bad = SinkParams { inner_fraction: 1.5, ..params(0.1) };
    assert_eq!(bad.validate().unwrap_err().field, "inner_fraction");
    let bad = SinkParams { accretion_radius: -1.0, ..params(0.1) };
    assert_eq!(bad.validate().unwrap_err().field, "accretion_radius");
    assert_eq!(params(0.1).exclusion_radius(), 0.2);
}

/// Three sinks: a bound pair 0.01 apart (masses 1 and 2, relative speed 1, spins set), and a
/// third sink 0.05 from the pair, flying past at speed 30 (unbound to either and to the merged
/// pair: ½ μ u² ≥ 270 against G m m′ / r ≤ 95). With `merge_radius_bound` = 0.1 only the bound pair merges, into the heavier
/// sink; with `merge_radius` = 0.1 as well, everything merges. Mass, momentum and angular
/// momentum (orbital plus spins) are conserved to round-off (1e-14 relative, as for accretion),
/// the merged sink keeps the larger accretion radius, and the events name what merged.
#[test]
fn sinks_merge_when_close_and_bound_conserving_mass_momentum_and_angular_momentum() {
    let make = || {
        let mut p = Particles::with_kinds(
            vec![DVec3::new(0.3, 0.1, 0.0), DVec3::new(0.31, 0.1, 0.0), DVec3::new(0.33, 0.14, 0.0)],
            vec![DVec3::new(0.0, 0.5, 0.1), DVec3::new(0.0, -0.5, 0.0), DVec3::new(-30.0, 0.0, 0.0)],
            vec![1.0, 2.0, 1.5],
            [0, 0, 3],
        );
        let mut fields = treesph_core::SinkFields::new(vec![0.02, 0.01, 0.01]);
        fields.spin = vec![DVec3::new(0.0, 0.0, 1e-3), DVec3::new(1e-4, 0.0, 0.0), DVec3::ZERO];
        p.sinks = Some(fields);
        p
    };
    let check = |before: (f64, DVec3, DVec3), p: &Particles| {
        let after = totals(p);
        assert!((after.0 - before.0).abs() <= 1e-15 * before.0);
        assert!((after.1 - before.1).length() <= 1e-14 * 50.0, "momentum {:?} -> {:?}", before.1, after.1);
        assert!((after.2 - before.2).length() <= 1e-14 * 20.0, "angular momentum {:?} -> {:?}", before.2, after.2);
    };
    let mut p = make();
    let before = totals(&p);
    let bound_only = SinkParams { merge_radius_bound: 0.1, ..params(0.01) };
    let mut sinks = SinkParticles::new(bound_only, NEWTONIAN);
    assert_eq!(sinks.merge(&mut p, 1.0), 1);
    assert_eq!(p.counts(), [0, 0, 2]);
    check(before, &p);
    // The heavier sink (id 1) absorbed the lighter (id 0), at their centre of mass, with the
    // larger radius.
    let k = p.ids.iter().position(|&id| id == 1).unwrap();
    assert_eq!(sinks.events[0].kind, EventKind::Merged(0));
    assert_eq!(p.masses[k], 3.0);
    assert!((p.positions[k] - DVec3::new((0.3 + 2.0 * 0.31) / 3.0, 0.1, 0.0)).length() < 1e-15);
    assert_eq!(p.sinks.as_ref().unwrap().accretion_radius[k], 0.02);
    let mut p = make();
    let mut sinks = SinkParticles::new(SinkParams { merge_radius: 0.1, ..bound_only }, NEWTONIAN);
    assert_eq!(sinks.merge(&mut p, 1.0), 2);
    assert_eq!(p.counts(), [0, 0, 1]);
    check(before, &p);
    // Off by default.
    let mut p = make();
    assert_eq!(SinkParticles::new(params(0.01), NEWTONIAN).merge(&mut p, 1.0), 0);
}

/// With adaptive softening the clump's binding energy is measured with the potentials the
/// clump feels: each pair's mean of the two potentials softened by the members' smoothing
/// lengths. Against direct summation with those supports over the clump alone (the
/// gravity crate's reference): equal to 1e-12; the fixed-softening measure differs by more
/// than 1 % here, so the test sees the option.
#[test]
fn clump_energy_with_adaptive_softening_uses_the_members_smoothing_lengths() {
    use rand::{rngs::StdRng, Rng, SeedableRng};
    let mut rng = StdRng::seed_from_u64(8);
    let n = 30;
    let positions: Vec<DVec3> = (0..n)
        .map(|k| if k == 0 { DVec3::ZERO } else { 0.05 * DVec3::new(rng.gen(), rng.gen(), rng.gen()) - 0.025 })
        .collect();
    let masses: Vec<f64> = (0..n).map(|_| rng.gen_range(0.5..1.5) / n as f64).collect();
    let h: Vec<f64> = (0..n).map(|k| if k == 0 { 0.2 } else { rng.gen_range(0.02..0.08) }).collect();
    let mut particles = Particles::with_kinds(positions.clone(), vec![DVec3::ZERO; n], masses.clone(), [n, 0, 0]);
    particles.gas = Some(treesph_core::GasFields::new(vec![1.0; n], h.clone()));
    let adaptive = SinkPhysics { adaptive_softening: true, softening: 0.001, ..NEWTONIAN };
    let clump = crate::creation::measure_clump(&particles, 0, &adaptive);
    assert_eq!(clump.members.len(), n);
    let mut direct = treesph_gravity::DirectSummation::new(1.0, 0.0);
    treesph_core::GravitySolver::set_softening_supports(&mut direct, Some(&h)).unwrap();
    let (_, phi) = direct.evaluate(&positions, &masses);
    let expected = 0.5 * phi.iter().zip(&masses).map(|(p, m)| p * m).sum::<f64>();
    let got = clump.energies.potential;
    assert!(((got - expected) / expected).abs() < 1e-12, "{got} against {expected}");
    let fixed = crate::creation::measure_clump(&particles, 0, &SinkPhysics { adaptive_softening: false, ..adaptive });
    let differs = ((fixed.energies.potential - got) / got).abs();
    assert!(differs > 0.01, "fixed and adaptive softening measure the same energy ({differs:e})");
}

/// `K + W` of every particle by direct summation (G = 1, Newtonian, as [`NEWTONIAN`]): the
/// brute-force truth for the energy an absorption takes out.
fn kinetic_and_potential(p: &Particles) -> f64 {
    let kinetic: f64 = (0..p.len()).map(|i| 0.5 * p.masses[i] * p.velocities[i].length_squared()).sum();
    let mut potential = 0.0;
    for i in 0..p.len() {
        for j in i + 1..p.len() {
            potential -= p.masses[i] * p.masses[j] / (p.positions[i] - p.positions[j]).length();
        }
    }
    kinetic + potential
}

/// A sync point at tick `now` of a timeline of `tick`-long ticks, the active set read from the
/// state.
fn sync_at(p: &Particles, now: u64, active: &mut Vec<u32>) {
    let state = p.step_state.as_ref().unwrap();
    active.clear();
    active.extend((0..p.len() as u32).filter(|&i| state.end[i as usize] == now));
}

/// At a sync point inside a macro step a clump whose members are all active becomes a sink
/// there: the sink joins the active set (its step state ends now), takes the mass-weighted
/// acceleration of its members (the total force on them; bar 1e-15 relative, round-off) and
/// their last step, and the energy the module reports removed equals the jump of `K + W`
/// summed directly over all particles before and after (bar 1e-12 of `|K + W|`: round-off of
/// two O(N²) sums), then is handed over once.
#[test]
fn at_a_sync_point_an_active_clump_forms_a_sink_that_joins_the_active_set() {
    let mut p = sphere(collapsing, 0.0);
    let n = p.len();
    p.accelerations = p.positions.iter().map(|&x| -3.0 * x + DVec3::new(0.0, 0.1, 0.0)).collect();
    p.timesteps = (0..n).map(|i| 0.01 + 1e-4 * i as f64).collect();
    let mut state = treesph_core::StepState::new(n);
    let c = centre(&p);
    let h = p.gas.as_ref().unwrap().smoothing_length[c];
    let members: Vec<usize> = (0..n).filter(|&j| (p.positions[j] - p.positions[c]).length() < h).collect();
    // Everyone ends a step at tick 8, except one particle outside the clump (tick 16).
    state.end = vec![8; n];
    let outsider = (0..n).find(|j| !members.contains(j)).unwrap();
    state.end[outsider] = 16;
    p.step_state = Some(state);
    let mass: f64 = members.iter().map(|&j| p.masses[j]).sum();
    let expected_acceleration = members.iter().map(|&j| p.masses[j] * p.accelerations[j]).sum::<DVec3>() / mass;
    let expected_step = members.iter().map(|&j| p.timesteps[j]).fold(f64::INFINITY, f64::min);
    let energy_before = kinetic_and_potential(&p);
    let mut sinks = SinkParticles::new(params(0.15), NEWTONIAN);
    let mut active = Vec::new();
    sync_at(&p, 8, &mut active);
    let sync = SyncPoint { active: &active, time: 0.3, now: 8, tick: 1e-3 };
    let mut reevaluate = Vec::new();
    assert!(
        sinks.at_sync(&mut p, &sync, &mut reevaluate, &mut WorkLog::new()).unwrap(),
        "refusals: {:?}",
        sinks.refusals
    );
    assert_eq!(p.count(Kind::Sink), 1);
    assert_eq!(p.count(Kind::Gas), n - members.len());
    let s = p.range(Kind::Sink).start;
    let state = p.step_state.as_ref().unwrap();
    assert_eq!((state.begin[s], state.end[s]), (8, 8), "the new sink's step ends now");
    assert_eq!(state.len(), p.len());
    let outsider_now = (0..p.len()).filter(|&i| state.end[i] == 16).count();
    assert_eq!(outsider_now, 1, "the inactive particle keeps its step");
    assert!((p.accelerations[s] - expected_acceleration).length() <= 1e-15 * expected_acceleration.length() * 10.0);
    assert_eq!(p.timesteps[s], expected_step);
    // To be evaluated again: the new sink and the active gas within a kernel support of a
    // member (the remaining gas within 2h of the centre at least), nothing inactive.
    assert!(reevaluate.contains(&(s as u32)));
    assert!(reevaluate.iter().all(|&i| state.end[i as usize] == 8));
    let near = (0..p.count(Kind::Gas)).filter(|&i| p.positions[i].length() < 1.5 * h && state.end[i] == 8).count();
    assert!(near > 0 && reevaluate.len() > near, "{} listed, {near} active gas within 1.5 h", reevaluate.len());
    assert_eq!(sinks.events[0].time, 0.3);
    let jump = energy_before - kinetic_and_potential(&p);
    let removed = sinks.take_removed_energy();
    assert!((removed - jump).abs() <= 1e-12 * energy_before.abs(), "removed {removed:e}, K + W jumped by {jump:e}");
    assert_eq!(sinks.take_removed_energy(), 0.0, "handed over once");
}

/// A sink in the middle of its step (ticks 0–16, now 12) accretes a gas particle that is
/// active now: mass, momentum and angular momentum are conserved as by any accretion, the sink
/// keeps its acceleration less the absorbed particle's pull on it, and its opening velocity is
/// the one from which the integrator predicts its new velocity (`v_½ + a (t − t_mid) = V`,
/// round-off); an inactive gas particle inside h_acc waits; the energy reported removed is the
/// direct-summation jump of `K + W` (bar 1e-12 of `|K + W|`).
#[test]
fn a_sink_in_the_middle_of_its_step_accretes_active_gas_and_keeps_its_prediction() {
    let mut p = Particles::with_kinds(
        vec![DVec3::new(0.1, 0.0, 0.0), DVec3::new(0.0, -0.12, 0.0), DVec3::new(1.0, 1.0, 0.0), DVec3::ZERO],
        vec![
            DVec3::new(0.0, 1.0, 0.0),
            DVec3::new(0.5, 0.0, 0.0),
            DVec3::new(0.0, 0.0, 0.1),
            DVec3::new(0.01, 0.0, 0.0),
        ],
        vec![0.01, 0.01, 0.01, 1.0],
        [3, 0, 1],
    );
    p.gas = Some(GasFields::new(vec![0.0; 3], vec![0.05; 3]));
    p.sinks = Some(treesph_core::SinkFields::new(vec![0.2]));
    p.gravity = Some(GravityFields::new(4));
    let sink_acceleration = DVec3::new(0.02, -0.01, 0.0);
    p.accelerations = vec![DVec3::new(-100.0, 0.0, 0.0), DVec3::new(0.0, 69.0, 0.0), DVec3::ZERO, sink_acceleration];
    p.timesteps = vec![0.001; 4];
    let mut state = treesph_core::StepState::new(4);
    // Gas 0 and the far gas 2 end their steps now (tick 12); gas 1 (inside h_acc) and the
    // sink are mid-step.
    state.begin = vec![8, 8, 8, 0];
    state.end = vec![12, 16, 12, 16];
    p.step_state = Some(state);
    let before = totals(&p);
    let energy_before = kinetic_and_potential(&p);
    let pull = 0.01 * DVec3::new(0.1, 0.0, 0.0) / 0.1f64.powi(3);
    let mut sinks = SinkParticles::new(SinkParams { create: false, ..params(0.2) }, NEWTONIAN);
    let mut active = Vec::new();
    sync_at(&p, 12, &mut active);
    assert_eq!(active, [0, 2]);
    let tick = 1e-3;
    let sync = SyncPoint { active: &active, time: 0.5, now: 12, tick };
    let mut reevaluate = Vec::new();
    assert!(sinks.at_sync(&mut p, &sync, &mut reevaluate, &mut WorkLog::new()).unwrap());
    assert!(reevaluate.is_empty(), "nothing active is within a kernel support of gas 0: {reevaluate:?}");
    assert_eq!(p.counts(), [2, 0, 1], "gas 0 accreted, gas 1 waits for its own sync point");
    let s = 2;
    let after = totals(&p);
    assert!((after.0 - before.0).abs() <= 1e-15);
    assert!((after.1 - before.1).length() <= 1e-15, "momentum {:?} -> {:?}", before.1, after.1);
    assert!((after.2 - before.2).length() <= 1e-15, "angular momentum {:?} -> {:?}", before.2, after.2);
    assert!((p.accelerations[s] - (sink_acceleration - pull)).length() <= 1e-13, "{:?}", p.accelerations[s]);
    let state = p.step_state.as_ref().unwrap();
    // t − t_mid = (12 − 0 − 8) ticks.
    let predicted = state.half_velocity[s] + 4.0 * tick * p.accelerations[s];
    assert!((predicted - p.velocities[s]).length() <= 1e-15, "{predicted:?} against {:?}", p.velocities[s]);
    let jump = energy_before - kinetic_and_potential(&p);
    let removed = sinks.take_removed_energy();
    assert!((removed - jump).abs() <= 1e-12 * energy_before.abs(), "removed {removed:e}, K + W jumped by {jump:e}");
}
