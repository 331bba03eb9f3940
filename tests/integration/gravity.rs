//! Tree gravity against direct summation at N ≥ 10⁴.

use treesph::analysis::errors::{relative_force_errors, ErrorPercentiles};
use treesph::core::DVec3;
use treesph::gravity::{DirectSummation, GravityParams, MultipoleOrder, Opening, TreeGravity};
use treesph::ics::{plummer_sphere, InitialConditions};
use treesph::octree::{Octree, TreeConfig};
use treesph::problems::evrard::evrard_random;

fn tree_accelerations(ic: &InitialConditions, params: &GravityParams, previous: Option<&[DVec3]>) -> Vec<DVec3> {
    tree_with_count(ic, params, previous).0
}

fn geometric(theta: f64, order: MultipoleOrder, softening: f64) -> GravityParams {
    GravityParams { opening: Opening::Geometric { theta }, order, softening, ..Default::default() }
}

/// Percentile table for θ ∈ {0.3, 0.5, 0.7} × {monopole, quadrupole}.
fn table(ic: &InitialConditions, softening: f64) -> Vec<(f64, MultipoleOrder, ErrorPercentiles)> {
    let (exact, _) = DirectSummation::new(1.0, softening).evaluate(&ic.positions, &ic.masses);
    let mut rows = Vec::new();
    for order in [MultipoleOrder::Monopole, MultipoleOrder::Quadrupole] {
        for theta in [0.3, 0.5, 0.7] {
            let acc = tree_accelerations(ic, &geometric(theta, order, softening), None);
            rows.push((theta, order, relative_force_errors(&acc, &exact)));
        }
    }
    rows
}

/// Bars: the literature (Hernquist 1987; Springel 2005) expects quadrupole θ = 0.5 near 1e-3 median and ~1e-2 at 99 %; this code
/// measures 4–5e-4 and 1.5–1.7e-3 (crates/octree/README.md), so the bars sit at about twice the
/// measured values. A broken quadrupole or opening test moves errors by an order of magnitude
/// (monopole alone is 3–4× worse), so they bite.
fn check_table(rows: &[(f64, MultipoleOrder, ErrorPercentiles)], label: &str) {
    for (theta, order, e) in rows {
        eprintln!("{label}: θ = {theta}, {order:?}: p50 {:.2e} p99 {:.2e} max {:.2e}", e.p50, e.p99, e.max);
        assert!(e.p50.is_finite() && e.max.is_finite());
    }
    let get = |theta: f64, order: MultipoleOrder| rows.iter().find(|r| r.0 == theta && r.1 == order).unwrap().2;
    for order in [MultipoleOrder::Monopole, MultipoleOrder::Quadrupole] {
        let (a, b, c) = (get(0.3, order), get(0.5, order), get(0.7, order));
        assert!(a.p50 < b.p50 && b.p50 < c.p50, "{label} {order:?}: median error must fall as θ falls");
        assert!(a.p99 < b.p99 && b.p99 < c.p99, "{label} {order:?}: 99 % error must fall as θ falls");
    }
    for theta in [0.3, 0.5, 0.7] {
        let (m, q) = (get(theta, MultipoleOrder::Monopole), get(theta, MultipoleOrder::Quadrupole));
        assert!(q.p50 < m.p50 && q.p99 < m.p99, "{label} θ = {theta}: quadrupole must beat monopole");
    }
    let q5 = get(0.5, MultipoleOrder::Quadrupole);
    assert!(q5.p50 < 1e-3 && q5.p99 < 4e-3, "{label}: quadrupole θ = 0.5 errors {q5:?} above the literature's anchors");
    let q7 = get(0.7, MultipoleOrder::Quadrupole);
    assert!(q7.p99 < 1.5e-2, "{label}: quadrupole θ = 0.7 99 % error {:.2e}", q7.p99);
}

/// GADGET's relative criterion with α = 0.005, seeded by a θ = 0.5 first evaluation as in a
/// run, must keep the 99th-percentile error ≤ 1 % (issue bar); measured 3.0–3.2e-3 with
/// GADGET-4's quadrupole scaling M l³/r⁵ (1.5–2.1e-3 with the monopole scaling, at 1.3–1.5×
/// the interactions), so a tighter guard of 4e-3 is asserted as well.
fn check_relative(ic: &InitialConditions, softening: f64, label: &str) {
    let (exact, _) = DirectSummation::new(1.0, softening).evaluate(&ic.positions, &ic.masses);
    let first = tree_accelerations(ic, &geometric(0.5, MultipoleOrder::Quadrupole, softening), None);
    let params = GravityParams {
        opening: Opening::relative(0.005, 0.5),
        order: MultipoleOrder::Quadrupole,
        softening,
        ..Default::default()
    };
    let acc = tree_accelerations(ic, &params, Some(&first));
    let e = relative_force_errors(&acc, &exact);
    eprintln!("{label}: relative α = 0.005: p50 {:.2e} p99 {:.2e} max {:.2e}", e.p50, e.p99, e.max);
    assert!(e.p99 <= 0.01, "{label}: relative criterion 99 % error {:.2e} > 1 %", e.p99);
    assert!(e.p99 <= 4e-3, "{label}: relative criterion 99 % error {:.2e} regressed", e.p99);
}

#[test]
fn tree_gravity_matches_direct_summation_on_a_plummer_sphere() {
    let ic = plummer_sphere(12_000, 1.0, 1.0, 11);
    check_table(&table(&ic, 0.01), "Plummer N=12000");
    check_relative(&ic, 0.01, "Plummer N=12000");
}

#[test]
fn tree_gravity_matches_direct_summation_on_evrard_initial_conditions() {
    let ic = evrard_random(12_000, 5);
    check_table(&table(&ic, 0.01), "Evrard N=12000");
    check_relative(&ic, 0.01, "Evrard N=12000");
}

#[test]
fn degenerate_gravity_inputs_give_finite_results() {
    // All particles at one point with softening: zero force, finite potential −(N−1) m/ε.
    let positions = vec![DVec3::new(1.0, 2.0, 3.0); 50];
    let masses = vec![0.02; 50];
    let ic = InitialConditions { positions, velocities: vec![DVec3::ZERO; 50], masses, ..Default::default() };
    let acc = tree_accelerations(&ic, &geometric(0.5, MultipoleOrder::Quadrupole, 0.1), None);
    assert!(acc.iter().all(|a| a.length() == 0.0));
    // A single particle feels nothing.
    let one = InitialConditions {
        positions: vec![DVec3::ONE],
        velocities: vec![DVec3::ZERO],
        masses: vec![1.0],
        ..Default::default()
    };
    assert_eq!(tree_accelerations(&one, &GravityParams::default(), None), vec![DVec3::ZERO]);
}

#[test]
fn the_first_evaluation_with_the_relative_criterion_carries_its_accuracy() {
    // A relative opening criterion (GADGET's α|a_old|) has no |a_old| at the first evaluation.
    // With only the geometric fallback (θ = 1, loose on purpose) the initial potential energy
    // and the first kick would carry the fallback's error; as in GADGET-4 the first evaluation
    // is made twice, the second with the relative criterion on the first's result, so its
    // error must match a later evaluation's. Evrard random IC, N = 10⁴, α = 0.0025.
    let ic = evrard_random(10_000, 3);
    let params = GravityParams {
        opening: Opening::relative(0.0025, 1.0),
        order: MultipoleOrder::Quadrupole,
        softening: 0.01,
        ..Default::default()
    };
    let (exact, _) = DirectSummation::new(1.0, 0.01).evaluate(&ic.positions, &ic.masses);
    let fallback_only = relative_force_errors(
        &tree_accelerations(&ic, &geometric(1.0, MultipoleOrder::Quadrupole, 0.01), None),
        &exact,
    );
    let mut particles = treesph::core::Particles::new(ic.positions.clone(), ic.velocities.clone(), ic.masses.clone());
    let mut physics = treesph::physics::Physics::new(vec![params.build()], None);
    let mut work = treesph::core::WorkLog::new();
    use treesph::core::ForceModel;
    physics.evaluate(&mut particles, treesph::core::Targets::All, &mut work).unwrap();
    let first = relative_force_errors(&particles.gravity.as_ref().unwrap().acceleration, &exact);
    physics.evaluate(&mut particles, treesph::core::Targets::All, &mut work).unwrap();
    let second = relative_force_errors(&particles.gravity.as_ref().unwrap().acceleration, &exact);
    eprintln!(
        "p99 force error: fallback θ = 1 alone {:.2e}, first evaluation {:.2e}, second {:.2e}",
        fallback_only.p99, first.p99, second.p99
    );
    assert!(first.p99 <= 1.2 * second.p99, "first evaluation p99 {:.2e} against {:.2e} later", first.p99, second.p99);
    assert!(fallback_only.p99 > 2.0 * second.p99, "the fallback must be looser for this test to mean anything");
}

/// Tree accelerations and the interaction count.
fn tree_with_count(ic: &InitialConditions, params: &GravityParams, previous: Option<&[DVec3]>) -> (Vec<DVec3>, u64) {
    let tree =
        Octree::build(&ic.positions, Some(&ic.masses), TreeConfig { leaf_size: params.leaf_size, multipoles: true })
            .unwrap();
    let mut acc = vec![DVec3::ZERO; ic.len()];
    let mut pot = vec![0.0; ic.len()];
    let count = tree.add_gravity(params, treesph::core::Targets::All, previous, &mut acc, &mut pot);
    (acc, count)
}

#[test]
fn the_relative_criterion_bounds_each_nodes_first_neglected_term() {
    // GADGET's relative criterion accepts a node when its first neglected multipole term is
    // below α|a_old|: M l²/r⁴ for a monopole node, M l³/r⁵ for a quadrupole node (GADGET-4's
    // tree walk). At one α a quadrupole tree may therefore accept nodes at larger angles: it
    // must need fewer interactions than the monopole tree and still be more accurate. (With
    // the monopole scaling for both, as before, the counts were equal: 642 per particle on
    // this set.) Measured: monopole 642 per particle, p99 7.2e-3; quadrupole 489, p99 3.2e-3.
    let ic = evrard_random(12_000, 5);
    let (exact, _) = DirectSummation::new(1.0, 0.01).evaluate(&ic.positions, &ic.masses);
    let run = |order| {
        let params =
            GravityParams { opening: Opening::relative(0.005, 0.5), order, softening: 0.01, ..Default::default() };
        let (acc, count) = tree_with_count(&ic, &params, Some(&exact));
        (relative_force_errors(&acc, &exact), count as f64 / ic.len() as f64)
    };
    let (monopole, monopole_count) = run(MultipoleOrder::Monopole);
    let (quadrupole, quadrupole_count) = run(MultipoleOrder::Quadrupole);
    eprintln!(
        "α = 0.005: monopole {monopole_count:.0} interactions/particle p99 {:.2e}; quadrupole {quadrupole_count:.0} p99 {:.2e}",
        monopole.p99, quadrupole.p99
    );
    assert!(
        quadrupole_count < 0.85 * monopole_count,
        "the quadrupole scaling must accept nodes the monopole one opens"
    );
    assert!(quadrupole.p99 < monopole.p99, "and still beat the monopole tree's accuracy");

    // GADGET-4's θ_max guard: a previous acceleration that overstates the force 1000-fold (a
    // stale one, say) loosens α|a_old| without limit, but no node beyond l/r = θ_max = 1 may
    // be accepted, so the errors stay those of the geometric criterion at θ = 1. Without the
    // guard (main) every node outside its 1.2× cube was accepted: p99 0.62, max 1.18.
    let stale: Vec<DVec3> = exact.iter().map(|a| 1000.0 * *a).collect();
    let params = GravityParams { opening: Opening::relative(0.005, 0.5), softening: 0.01, ..Default::default() };
    let guarded = relative_force_errors(&tree_with_count(&ic, &params, Some(&stale)).0, &exact);
    let theta_one = relative_force_errors(
        &tree_accelerations(&ic, &geometric(1.0, MultipoleOrder::Quadrupole, 0.01), None),
        &exact,
    );
    eprintln!("stale a_old ×1000: p99 {:.2e}; geometric θ = 1: p99 {:.2e}", guarded.p99, theta_one.p99);
    assert!(guarded.p99 <= 1.001 * theta_one.p99 && guarded.max <= 1.001 * theta_one.max);
}

#[test]
fn an_external_field_does_not_loosen_the_relative_criterion() {
    // The relative criterion bounds the tree error by α|a_old| with a_old the self-gravity
    // acceleration: an external field is exact, and a uniform field 100× the sphere's own
    // gravity must leave the self-gravity accelerations exactly as without it (on main, where
    // |a_old| included the field, p99 was 0.28 against 2.0e-3 without it).
    use treesph::core::ForceModel;
    let ic = evrard_random(10_000, 3);
    let params = GravityParams { opening: Opening::relative(0.005, 0.5), softening: 0.01, ..Default::default() };
    let (exact, _) = DirectSummation::new(1.0, 0.01).evaluate(&ic.positions, &ic.masses);
    let self_gravity = |field: Option<[f64; 3]>| {
        let mut solvers = vec![params.build()];
        if let Some(acceleration) = field {
            let potential = treesph::gravity::ExternalPotential::UniformField { acceleration, timestep_eta: 0.025 };
            solvers.insert(
                0,
                Box::new(treesph::gravity::ExternalField { potential }) as Box<dyn treesph::core::GravitySolver>,
            );
        }
        let mut particles =
            treesph::core::Particles::new(ic.positions.clone(), ic.velocities.clone(), ic.masses.clone());
        let mut physics = treesph::physics::Physics::new(solvers, None);
        let mut work = treesph::core::WorkLog::new();
        for _ in 0..2 {
            physics.evaluate(&mut particles, treesph::core::Targets::All, &mut work).unwrap();
        }
        // The total is the self-gravity plus the field, to round-off.
        let field = DVec3::from_array(field.unwrap_or([0.0; 3]));
        let self_gravity = particles.gravity.as_ref().unwrap().acceleration.clone();
        for (total, a) in particles.accelerations.iter().zip(&self_gravity) {
            assert!((*total - (*a + field)).length() <= 1e-12 * field.length().max(a.length()));
        }
        self_gravity
    };
    let without = self_gravity(None);
    let strong = 100.0 * exact.iter().map(|a| a.length()).sum::<f64>() / exact.len() as f64;
    let with = self_gravity(Some([strong, 0.0, 0.0]));
    let (e_without, e_with) = (relative_force_errors(&without, &exact), relative_force_errors(&with, &exact));
    eprintln!("self-gravity p99 error: without the field {:.2e}, with it {:.2e}", e_without.p99, e_with.p99);
    assert_eq!(with, without, "the field changed the self-gravity walk");
    assert!(e_with.p99 <= 4e-3, "self-gravity p99 {:.2e} above the relative criterion's bar", e_with.p99);
}

#[test]
fn a_refit_tree_gives_forces_as_accurate_as_a_new_build() {
    // Between rebuilds (individual steps) the gravity tree keeps its structure and is refit to
    // the drifted particles (`Octree::refit`): its moments are exact for the new positions and
    // each node's cube grows to hold its particles, so the opening criteria stay conservative.
    // Here the Evrard sphere's particles move by a homologous infall of 20 % of their radius
    // plus a random displacement of up to 0.02 per axis (half the mean spacing near the
    // centre), far more than a tree sees between rebuilds; the refit tree's forces must stay
    // within the bars of the tree-accuracy tests above and within 1.5× a fresh build's error
    // at the same positions (measured: see the printed percentiles).
    use rand::{rngs::StdRng, Rng, SeedableRng};
    let ic = evrard_random(10_000, 9);
    let mut rng = StdRng::seed_from_u64(4);
    let moved: Vec<DVec3> = ic
        .positions
        .iter()
        .map(|p| 0.8 * *p + DVec3::new(rng.gen(), rng.gen(), rng.gen()) * 0.04 - DVec3::splat(0.02))
        .collect();
    let config = TreeConfig { leaf_size: GravityParams::default().leaf_size, multipoles: true };
    let mut refit = Octree::build(&ic.positions, Some(&ic.masses), config).unwrap();
    assert!(refit.refit(&moved, Some(&ic.masses)).unwrap());
    let fresh = Octree::build(&moved, Some(&ic.masses), config).unwrap();
    assert_ne!(
        refit.order(),
        fresh.order(),
        "the refit tree must differ from a new build for the test to mean anything"
    );
    let (exact, _) = DirectSummation::new(1.0, 0.01).evaluate(&moved, &ic.masses);
    let errors = |tree: &Octree, params: &GravityParams, previous: Option<&[DVec3]>| {
        let mut acc = vec![DVec3::ZERO; moved.len()];
        let mut pot = vec![0.0; moved.len()];
        tree.add_gravity(params, treesph::core::Targets::All, previous, &mut acc, &mut pot);
        relative_force_errors(&acc, &exact)
    };
    let geometric = geometric(0.5, MultipoleOrder::Quadrupole, 0.01);
    let relative = GravityParams {
        opening: Opening::relative(0.005, 0.5),
        order: MultipoleOrder::Quadrupole,
        softening: 0.01,
        ..Default::default()
    };
    for (label, params, previous) in [("θ = 0.5", &geometric, None), ("α = 0.005", &relative, Some(&exact[..]))] {
        let (r, f) = (errors(&refit, params, previous), errors(&fresh, params, previous));
        eprintln!("{label}: refit p50 {:.2e} p99 {:.2e}; new build p50 {:.2e} p99 {:.2e}", r.p50, r.p99, f.p50, f.p99);
        assert!(r.p50 < 1e-3 && r.p99 < 4e-3, "{label}: refit tree errors {r:?}");
        assert!(r.p99 <= 1.5 * f.p99, "{label}: refit p99 {:.2e} against a new build's {:.2e}", r.p99, f.p99);
    }
}
