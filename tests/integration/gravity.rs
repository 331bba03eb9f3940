//! Tree gravity against direct summation at N ≥ 10⁴.

use treesph::analysis::errors::{relative_force_errors, ErrorPercentiles};
use treesph::core::DVec3;
use treesph::gravity::{DirectSummation, GravityParams, MultipoleOrder, Opening, Precision, TreeGravity};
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

/// What the tree-option checks share: direct summation's accelerations (softening 0.01), a
/// θ = 0.5 tree evaluation standing in for the previous step's `|a|` of the relative criterion,
/// that criterion at α = 0.005, and the tree (leaves of 4).
struct TreeOptionCase {
    softening: f64,
    exact: Vec<DVec3>,
    first: Vec<DVec3>,
    relative: GravityParams,
    tree: Octree,
}

impl TreeOptionCase {
    fn new(ic: &InitialConditions) -> Self {
        let softening = 0.01;
        let (exact, _) = DirectSummation::new(1.0, softening).evaluate(&ic.positions, &ic.masses);
        let first = tree_accelerations(ic, &geometric(0.5, MultipoleOrder::Quadrupole, softening), None);
        let relative = GravityParams { opening: Opening::relative(0.005, 0.5), softening, ..Default::default() };
        let tree =
            Octree::build(&ic.positions, Some(&ic.masses), TreeConfig { leaf_size: 4, multipoles: true }).unwrap();
        Self { softening, exact, first, relative, tree }
    }

    /// Accelerations and potentials of every particle with `params` (the relative criterion
    /// fed the θ = 0.5 evaluation).
    fn evaluate(&self, params: &GravityParams) -> (Vec<DVec3>, Vec<f64>) {
        let n = self.tree.len();
        let (mut acc, mut pot) = (vec![DVec3::ZERO; n], vec![0.0; n]);
        let previous = matches!(params.opening, Opening::Relative { .. }).then_some(&self.first[..]);
        self.tree.add_gravity(params, treesph::core::Targets::All, previous, &mut acc, &mut pot);
        (acc, pot)
    }
}

/// Mixed precision (each interaction in f32) against the f64 walk on the same tree, both
/// against direct summation: the f32 round-off (relative ~1e-6 per force) is two to three
/// orders below the tree's truncation error, so the errors' percentiles may move by at most
/// 1 % and must stay under the same bars as f64's (`check_table`, `check_relative`). The
/// forces themselves must differ (else f32 is not in use) by at most 1e-5 relative at the 99th
/// percentile, and the potentials likewise.
fn check_mixed(ic: &InitialConditions, label: &str) {
    let case = TreeOptionCase::new(ic);
    let (softening, exact, relative) = (case.softening, &case.exact, case.relative);
    let bars = [
        (geometric(0.5, MultipoleOrder::Quadrupole, softening), 1e-3, 4e-3),
        (geometric(0.7, MultipoleOrder::Quadrupole, softening), 1.0, 1.5e-2),
        (geometric(0.5, MultipoleOrder::Monopole, softening), 1.0, 1.0),
        (relative, 1.0, 4e-3),
    ];
    for (double, p50_bar, p99_bar) in bars {
        let mixed = GravityParams { precision: Precision::Mixed, ..double };
        let ((acc_double, pot_double), (acc_mixed, pot_mixed)) = (case.evaluate(&double), case.evaluate(&mixed));
        let (e_double, e_mixed) = (relative_force_errors(&acc_double, exact), relative_force_errors(&acc_mixed, exact));
        let rounding = relative_force_errors(&acc_mixed, &acc_double);
        let potential = pot_mixed.iter().zip(&pot_double).map(|(m, d)| (m - d).abs() / d.abs()).fold(0.0, f64::max);
        eprintln!(
            "{label} {:?} {:?}: f64 p50 {:.3e} p99 {:.3e}; mixed p50 {:.3e} p99 {:.3e}; mixed vs f64 p99 {:.1e} max {:.1e}, potential max {:.1e}",
            double.opening, double.order, e_double.p50, e_double.p99, e_mixed.p50, e_mixed.p99, rounding.p99, rounding.max, potential
        );
        assert!(rounding.max > 0.0, "{label}: mixed precision gave the f64 forces: is f32 in use?");
        assert!(
            rounding.p99 < 1e-5 && potential < 1e-5,
            "{label}: f32 round-off {rounding:?}, potential {potential:e}"
        );
        assert!(
            e_mixed.p50 <= 1.01 * e_double.p50 && e_mixed.p99 <= 1.01 * e_double.p99,
            "{label}: {e_mixed:?} against {e_double:?}"
        );
        assert!(e_mixed.p50 < p50_bar && e_mixed.p99 < p99_bar, "{label}: mixed errors {e_mixed:?} above the f64 bars");
    }
}

#[test]
fn mixed_precision_keeps_the_tree_error_bars_on_plummer_and_evrard_spheres() {
    check_mixed(&plummer_sphere(12_000, 1.0, 1.0, 11), "Plummer N=12000");
    check_mixed(&evrard_random(12_000, 5), "Evrard N=12000");
}

/// Far nodes through each group's local expansion (`local_expansion`) against the plain walk on
/// the same tree, both against direct summation. A node is expanded only when it is at least
/// four times the group's half-diagonal, where the expansion's remainder is a small part of the
/// node's own truncation error, so the percentiles may grow by at most 5 % (1–2 % measured at
/// 10⁶) and must stay under the plain walk's bars; the forces must differ (else nothing was
/// expanded), and the result must not depend on the thread count.
fn check_local(ic: &InitialConditions, label: &str) {
    let case = TreeOptionCase::new(ic);
    let (softening, exact, relative) = (case.softening, &case.exact, case.relative);
    let bars = [
        (geometric(0.5, MultipoleOrder::Quadrupole, softening), 1e-3, 4e-3),
        (geometric(0.5, MultipoleOrder::Monopole, softening), 1.0, 1.0),
        (relative, 1.0, 4e-3),
        (GravityParams { precision: Precision::Mixed, ..relative }, 1.0, 4e-3),
    ];
    let evaluate = |params: &GravityParams| case.evaluate(params).0;
    for (plain, p50_bar, p99_bar) in bars {
        let local = GravityParams { local_expansion: true, ..plain };
        let (acc_plain, acc_local) = (evaluate(&plain), evaluate(&local));
        let (e_plain, e_local) = (relative_force_errors(&acc_plain, exact), relative_force_errors(&acc_local, exact));
        eprintln!(
            "{label} {:?} {:?} {:?}: plain p50 {:.3e} p99 {:.3e}; local p50 {:.3e} p99 {:.3e}",
            plain.opening, plain.order, plain.precision, e_plain.p50, e_plain.p99, e_local.p50, e_local.p99
        );
        assert!(acc_local != acc_plain, "{label}: no node was expanded");
        assert!(
            e_local.p50 <= 1.05 * e_plain.p50 && e_local.p99 <= 1.05 * e_plain.p99,
            "{label}: {e_local:?} against {e_plain:?}"
        );
        assert!(e_local.p50 < p50_bar && e_local.p99 < p99_bar, "{label}: errors {e_local:?} above the bars");
        let one_thread = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap().install(|| evaluate(&local));
        assert!(one_thread == acc_local, "{label}: local expansions depend on the thread count");
    }
}

#[test]
fn local_expansions_keep_the_tree_error_bars_on_plummer_and_evrard_spheres() {
    check_local(&plummer_sphere(12_000, 1.0, 1.0, 11), "Plummer N=12000");
    check_local(&evrard_random(12_000, 5), "Evrard N=12000");
}

#[test]
fn mixed_precision_is_refused_where_it_does_not_apply() {
    let mixed = GravityParams { precision: Precision::Mixed, softening: 0.01, ..Default::default() };
    assert!(mixed.validate().is_ok());
    let adaptive = GravityParams { adaptive_softening: true, ..mixed };
    assert!(adaptive.validate().unwrap_err().to_string().contains("precision"));
    let direct = GravityParams { solver: treesph::gravity::SolverKind::Direct, ..mixed };
    assert!(direct.validate().unwrap_err().to_string().contains("precision"));
    let local = GravityParams {
        solver: treesph::gravity::SolverKind::Direct,
        local_expansion: true,
        softening: 0.01,
        ..Default::default()
    };
    assert!(local.validate().unwrap_err().to_string().contains("local_expansion"));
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

/// Adaptive softening (Price & Monaghan 2007): every particle with its own spline support
/// (here the Evrard sphere's h ∝ ρ^{-1/3} ∝ r^{1/3}, from 0.02 to 0.15, most pairs inside
/// someone's kernel), each pair the mean of its two softened forces. Against direct summation
/// with the same supports the tree must meet the fixed-softening bars of `check_table`
/// (quadrupole θ = 0.5: p50 < 1e-3, p99 < 4e-3); a walk that used nodes inside a source's
/// support, or took one side's softening for both, is off by far more. Direct summation of
/// symmetrised pairs conserves momentum to round-off (Σ m a below 1e-13 of Σ m |a|).
#[test]
fn adaptive_softening_tree_matches_direct_summation_and_pairs_stay_symmetric() {
    use treesph::core::{GravitySolver, Targets, WorkLog};
    let ic = evrard_random(12_000, 5);
    let supports: Vec<f64> = ic.positions.iter().map(|p| 0.02 + 0.13 * p.length().cbrt()).collect();
    let n = ic.positions.len();
    let solve = |solver: &mut dyn GravitySolver| {
        solver.set_softening_supports(Some(&supports)).unwrap();
        let (mut acc, mut pot) = (vec![DVec3::ZERO; n], vec![0.0; n]);
        let mut work = WorkLog::new();
        solver.accumulate(&ic.positions, &ic.masses, Targets::All, None, &mut acc, &mut pot, &mut work).unwrap();
        (acc, pot)
    };
    let (exact, exact_potential) = solve(&mut DirectSummation::new(1.0, 0.0));
    let params = geometric(0.5, MultipoleOrder::Quadrupole, 0.0);
    let (tree, tree_potential) = solve(&mut treesph::gravity::BarnesHut::new(params));
    let e = relative_force_errors(&tree, &exact);
    let potential_error =
        tree_potential.iter().zip(&exact_potential).map(|(a, b)| ((a - b) / b).abs()).fold(0.0, f64::max);
    let net: DVec3 = exact.iter().zip(&ic.masses).map(|(a, m)| *m * *a).sum();
    let scale: f64 = exact.iter().zip(&ic.masses).map(|(a, m)| m * a.length()).sum();
    eprintln!(
        "adaptive softening: tree p50 {:.2e} p99 {:.2e} max {:.2e}, potential within {potential_error:.1e}; direct |Σ m a| / Σ m|a| = {:.1e}",
        e.p50,
        e.p99,
        e.max,
        net.length() / scale
    );
    assert!(e.p50 < 1e-3 && e.p99 < 4e-3, "tree with adaptive softening: {e:?}");
    assert!(net.length() < 1e-13 * scale, "direct sum momentum {:e}", net.length() / scale);
    // The fixed-softening tree on the same particles is far from this truth: the test sees
    // the supports.
    let (fixed, _) = tree_with_count(&ic, &geometric(0.5, MultipoleOrder::Quadrupole, 0.01), None);
    let off = relative_force_errors(&fixed, &exact);
    assert!(off.p50 > 10.0 * e.p50, "fixed softening is as close as adaptive: {off:?}");
    // One pair with different supports: equal and opposite forces, the mean of the two
    // softened pulls.
    let pair = [DVec3::ZERO, DVec3::new(0.05, 0.0, 0.0)];
    let mut direct = DirectSummation::new(1.0, 0.0);
    direct.set_softening_supports(Some(&[0.2, 0.01])).unwrap();
    let (a, _) = direct.evaluate(&pair, &[1.0, 1.0]);
    let expected = 0.5
        * (treesph::gravity::softened_interaction(1.0, 0.0025, 0.2).0
            + treesph::gravity::softened_interaction(1.0, 0.0025, 0.01).0)
        * 0.05;
    assert!((a[0].x - expected).abs() < 1e-12 * expected && (a[0] + a[1]).length() < 1e-12 * expected);
}

/// Gravity softened by each particle's own smoothing length is conservative only with Price &
/// Monaghan's (2007) correction: the force on a particle must be minus the gradient of the
/// potential energy W = ½ Σ m φ, where moving a particle changes the densities, hence every
/// h near it, hence the softened potential. Checked by central differences of W (each
/// displaced configuration with its densities and smoothing lengths solved again, to 1e-12)
/// on 400 clustered gas particles, at eight particles: the gravity solver's force plus the SPH
/// loop's correction matches −∇W/m to 1e-6 of |a| (measured 2.5e-9 to 1.7e-8, the central
/// differences' truncation and round-off at a step of 1e-5 of the sphere's radius); the
/// gravity force alone misses it by 2.4e-2 to 1.5e-1 (bar: more than 1e-2), so the correction
/// is what makes the force conservative.
#[test]
fn adaptive_softening_forces_are_minus_the_gradient_of_the_potential_energy() {
    use rand::{rngs::StdRng, Rng, SeedableRng};
    use treesph::core::{Domain, GasFields, GravitySolver, HydroInput, Targets, WorkLog};
    use treesph::hydro::{make_scheme, SphParams};
    let n = 400;
    let mut rng = StdRng::seed_from_u64(3);
    let positions: Vec<DVec3> = (0..n)
        .map(|_| loop {
            let p = DVec3::new(rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0));
            if p.length_squared() < 1.0 {
                break p * p.length();
            }
        })
        .collect();
    let masses = vec![1.0 / n as f64; n];
    let mut params = SphParams::for_kernel(treesph::kernels::KernelKind::CubicSpline);
    params.h_tolerance = 1e-12;
    params.neighbours = Some(40.0);
    params.adaptive_softening_gravity = Some(1.0);
    // Returns (W, gravity acceleration, SPH acceleration) of a configuration: the SPH loop
    // with zero velocities and a vanishing internal energy gives the correction alone.
    let evaluate = |x: &[DVec3]| -> (f64, Vec<DVec3>, Vec<DVec3>) {
        let mut gas = GasFields::new(vec![1e-12; n], vec![0.3; n]);
        let velocities = vec![DVec3::ZERO; n];
        let domain = Domain::open();
        let input =
            HydroInput { positions: x, velocities: &velocities, masses: &masses, domain: &domain, timesteps: &[] };
        let mut scheme = make_scheme(params);
        let mut work = WorkLog::new();
        scheme.compute(input, &mut gas, Targets::All, &mut work).unwrap();
        let mut direct = DirectSummation::new(1.0, 0.0);
        direct.set_softening_supports(Some(&gas.smoothing_length)).unwrap();
        let (acc, pot) = direct.evaluate(x, &masses);
        let w = 0.5 * pot.iter().zip(&masses).map(|(p, m)| p * m).sum::<f64>();
        (w, acc, gas.acceleration.clone())
    };
    let (_, gravity, correction) = evaluate(&positions);
    let step = 1e-5;
    let (mut worst, mut worst_without) = (0.0f64, f64::INFINITY);
    for a in (0..n).step_by(50) {
        let mut gradient = DVec3::ZERO;
        for axis in 0..3 {
            let mut moved = positions.clone();
            moved[a][axis] += step;
            let up = evaluate(&moved).0;
            moved[a][axis] -= 2.0 * step;
            let down = evaluate(&moved).0;
            gradient[axis] = (up - down) / (2.0 * step);
        }
        let expected = -gradient / masses[a];
        let scale = expected.length();
        let with = (gravity[a] + correction[a] - expected).length() / scale;
        let without = (gravity[a] - expected).length() / scale;
        eprintln!("particle {a}: |a| {scale:.3e}, with the correction {with:.1e}, without {without:.1e}");
        worst = worst.max(with);
        worst_without = worst_without.min(without);
    }
    assert!(worst < 1e-6, "force with the correction is {worst:e} from -grad W");
    assert!(worst_without > 1e-2, "the correction made no measurable difference: {worst_without:e}");
}
