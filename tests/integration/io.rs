//! Scenes, snapshots and bad input.

use treesph::snapshot::{self, Precision};
use treesph::{Error, Scene, Simulation};

fn scene_error(json: &str) -> String {
    match Scene::from_json(json, "test.json") {
        Err(e) => e.to_string(),
        Ok(_) => panic!("scene was accepted: {json}"),
    }
}

fn evrard_json_with(from: &str, to: &str) -> String {
    let text = treesph::scene::EVRARD_SCENE_JSON;
    assert!(text.contains(from), "fixture: `{from}` not in the embedded scene");
    text.replacen(from, to, 1)
}

#[test]
fn bad_scenes_are_rejected_with_the_offending_field_named() {
    let e = scene_error(&evrard_json_with("\"softening\": 0.01", "\"softening\": 0.01, \"thta\": 0.4"));
    assert!(e.contains("thta"), "{e}");
    let e = scene_error(&evrard_json_with("\"softening\": 0.01", "\"softening\": -1"));
    assert!(e.contains("gravity.softening"), "{e}");
    let e = scene_error(&evrard_json_with("\"particles\": 10000", "\"particles\": 0"));
    assert!(e.contains("initial_conditions.particles"), "{e}");
    let e = scene_error(&evrard_json_with("\"kernel\": \"cubic_spline\"", "\"kernel\": \"gaussian\""));
    assert!(e.contains("hydro.kernel"), "{e}");
    let e = scene_error(&evrard_json_with("\"end_time\": 3.0", "\"end_time\": 3.0e400"));
    assert!(e.contains("end_time") || e.contains("number"), "{e}");
    let e = scene_error(&evrard_json_with("\"courant\": 0.15", "\"courant\": 0"));
    assert!(e.contains("hydro.courant"), "{e}");
    // A mistyped choice names the field and the accepted values (every choice is an enum).
    let e = scene_error(&evrard_json_with("\"kernel\": \"cubic_spline\"", "\"kernel\": \"cubic\""));
    assert!(e.contains("hydro.kernel") && e.contains("wendland_c4"), "{e}");
    let e = scene_error(&evrard_json_with("\"criterion\": \"relative\"", "\"criterion\": \"relativ\""));
    assert!(e.contains("gravity.opening") && e.contains("geometric"), "{e}");
    let e = scene_error(&evrard_json_with("\"snapshot_times\": [0.8]", "\"snapshot_times\": [4.0]"));
    assert!(e.contains("output.snapshot_times[0]"), "{e}");
    let e = scene_error(&evrard_json_with("\"balsara\": true", "\"balsara\": true, \"switch\": \"morris\""));
    assert!(e.contains("hydro.viscosity.switch") && e.contains("cullen_dehnen"), "{e}");
    let e = scene_error(&evrard_json_with(
        "\"balsara\": true",
        "\"balsara\": true, \"switch\": \"cullen_dehnen\", \"decay_length\": 0",
    ));
    assert!(e.contains("hydro.viscosity.decay_length"), "{e}");
    let e = scene_error("{ \"name\": \"x\", ");
    assert!(e.contains("test.json"), "{e}");
}

#[test]
fn scene_explain_is_generated_from_the_types_and_covers_every_block() {
    // `treesph scene --explain` renders the scene types' JSON Schema: every field of every
    // block appears with its default, and each choice lists its accepted values.
    let text = treesph::scene::explain();
    for needle in [
        "gravity.opening",
        "criterion",
        "relative",
        "gravity.timestep_eta",
        "hydro.viscosity.switch",
        "cullen_dehnen",
        "hydro.kernel",
        "wendland_c6",
        "hydro.courant",
        "hydro.eos",
        "barotropic",
        "integrator.max_step",
        "external_potential",
        "output.snapshot_precision",
        "float64",
        "initial_conditions",
        "noh_implosion",
    ] {
        assert!(text.contains(needle), "explain lacks `{needle}`:\n{text}");
    }
    // Defaults come from the serde defaults: the Courant factor's is 0.15.
    let courant = text.lines().find(|l| l.trim_start().starts_with("hydro.courant")).unwrap();
    assert!(courant.contains("0.15"), "{courant}");
}

#[test]
fn non_finite_particles_are_an_error_naming_the_particle() {
    let mut scene = Scene::evrard();
    scene.initial_conditions =
        treesph::scene::InitialConditionsSpec::EvrardLattice(treesph::problems::evrard::EvrardLattice {
            particles: 500,
        });
    let mut ic = treesph::simulation::initial_conditions(&scene).unwrap();
    ic.positions[42].x = f64::NAN;
    let err = Simulation::with_initial_conditions(scene, ic).err().expect("NaN must be rejected");
    let text = err.to_string();
    assert!(
        matches!(err, Error::Physics { .. }) && text.contains("particle 42") && text.contains("position"),
        "{text}"
    );
}

#[test]
fn gadget_snapshots_round_trip_in_single_and_double_precision() {
    let mut scene = Scene::evrard();
    scene.initial_conditions =
        treesph::scene::InitialConditionsSpec::EvrardLattice(treesph::problems::evrard::EvrardLattice {
            particles: 800,
        });
    let mut sim = Simulation::from_scene(scene).unwrap();
    sim.start().unwrap();
    let dir = std::env::temp_dir().join(format!("treesph-snap-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (precision, tol) in [(Precision::Single, 1e-6), (Precision::Double, 0.0)] {
        let path = dir.join("snap.gadget");
        snapshot::write(&path, &sim.particles, 0.25, "cubic_spline", precision).unwrap();
        let snap = snapshot::read(&path).unwrap();
        let p = &sim.particles;
        assert_eq!(snap.counts[0] as usize, p.len());
        assert_eq!(snap.ids, p.ids);
        assert_eq!(snap.time, 0.25);
        assert!(snap.note.contains("h=support") && snap.note.contains("cubic_spline"));
        let (u, rho, hsml) = snap.gas.clone().unwrap();
        let gas = p.gas.as_ref().unwrap();
        for i in 0..p.len() {
            assert!((snap.positions[i] - p.positions[i]).length() <= tol * 2.0);
            assert!((snap.masses[i] - p.masses[i]).abs() <= tol * p.masses[i]);
            assert!((rho[i] - gas.density[i]).abs() <= tol * gas.density[i]);
            assert!((hsml[i] - gas.smoothing_length[i]).abs() <= tol * gas.smoothing_length[i]);
            assert!((u[i] - gas.internal_energy[i]).abs() <= tol * gas.internal_energy[i]);
        }
        // File size: header and 7 blocks with their 8-byte markers.
        let w = if precision == Precision::Single { 4 } else { 8 };
        let n = p.len() as u64;
        let expected = 264 + 8 * 7 + n * (3 * w + 3 * w + 4 + w + 3 * w);
        assert_eq!(std::fs::metadata(&path).unwrap().len(), expected);
    }
    // A truncated file is a clear error with a byte offset, not a panic.
    let path = dir.join("snap.gadget");
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let err = snapshot::read(&path).unwrap_err().to_string();
    assert!(err.contains("byte"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_scene_can_start_from_a_gadget_snapshot() {
    // Write the t = 0 Evrard particles, then run a scene whose initial conditions are that
    // file: the loaded particles must be the written ones (f64 snapshot: exactly).
    let mut scene = Scene::evrard();
    scene.initial_conditions =
        treesph::scene::InitialConditionsSpec::EvrardLattice(treesph::problems::evrard::EvrardLattice {
            particles: 600,
        });
    let mut sim = Simulation::from_scene(scene.clone()).unwrap();
    sim.start().unwrap();
    let dir = std::env::temp_dir().join(format!("treesph-load-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("ic.gadget");
    snapshot::write(&path, &sim.particles, 0.0, "cubic_spline", Precision::Double).unwrap();
    scene.initial_conditions =
        treesph::scene::InitialConditionsSpec::GadgetFile(treesph::problems::snapshot_file::GadgetFile {
            path: path.clone(),
        });
    scene.end_time = 0.02;
    scene.output.snapshot_times.clear();
    scene.output.profile_time = None;
    let loaded = Simulation::from_scene(scene.clone()).unwrap();
    assert_eq!(loaded.particles.len(), sim.particles.len());
    let mut a: Vec<_> = sim.particles.positions.iter().map(|p| (p.x, p.y, p.z)).collect();
    let mut b: Vec<_> = loaded.particles.positions.iter().map(|p| (p.x, p.y, p.z)).collect();
    a.sort_by(|x, y| x.partial_cmp(y).unwrap());
    b.sort_by(|x, y| x.partial_cmp(y).unwrap());
    assert_eq!(a, b);
    // A gas snapshot with the hydro block removed is a contradiction, named as such.
    scene.hydro = None;
    let err = Simulation::from_scene(scene).err().unwrap().to_string();
    assert!(err.contains("hydro"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_lower_dimensional_run_rejects_scenes_it_cannot_represent() {
    // Bad dimension counts are a scene error naming the field.
    let e = scene_error(&evrard_json_with(
        "\"kernel\": \"cubic_spline\"",
        "\"kernel\": \"cubic_spline\", \"dimensions\": 4",
    ));
    assert!(e.contains("hydro.dimensions"), "{e}");
    // A 1D Evrard sphere: particles off the x axis, and self-gravity, have no 1D meaning.
    let mut scene = Scene::evrard();
    scene.initial_conditions =
        treesph::scene::InitialConditionsSpec::EvrardLattice(treesph::problems::evrard::EvrardLattice {
            particles: 500,
        });
    scene.hydro.as_mut().unwrap().dimensions = 1;
    let e = Simulation::from_scene(scene.clone()).err().expect("3D particles in a 1D run").to_string();
    assert!(e.contains("hydro.dimensions") && e.contains("y = z = 0"), "{e}");
    let mut ic = treesph::simulation::initial_conditions(&scene).unwrap();
    ic.positions.iter_mut().for_each(|p| *p = glam::DVec3::new(p.x, 0.0, 0.0));
    let e = Simulation::with_initial_conditions(scene, ic).err().expect("gravity in a 1D run").to_string();
    assert!(e.contains("self-gravity is three-dimensional"), "{e}");
}

/// The Sedov scene (periodic box [-1/2, 1/2)³) at spacing 0.1.
fn small_sedov_scene() -> Scene {
    let mut scene = Scene::from_json(include_str!("../../problems/sedov/scene.json"), "sedov.json").unwrap();
    scene.initial_conditions =
        treesph::scene::InitialConditionsSpec::SedovBlast(treesph::problems::sedov::SedovBlast {
            spacing: 0.1,
            energy: 1.0,
            background_pressure: 1e-6,
            injection_neighbours: 8,
            lattice: Default::default(),
        });
    scene
}

#[test]
fn self_gravity_in_a_periodic_box_is_refused_naming_both_fields() {
    // The tree and direct solvers are open-space sums: in the Sedov scene's periodic box they
    // would give forces that jump at the faces. The combination is an error that names the
    // gravity block and the initial conditions that make the box.
    let mut scene = small_sedov_scene();
    scene.gravity = Some(treesph::gravity::GravityParams { softening: 0.01, ..Default::default() });
    let e = Simulation::from_scene(scene).err().expect("periodic self-gravity must be refused").to_string();
    assert!(e.contains("gravity") && e.contains("initial_conditions") && e.contains("periodic"), "{e}");
}

#[test]
fn hdf5_snapshots_state_a_non_cubic_box_per_axis_and_read_back_as_initial_conditions() {
    // The Sod tube's box is 2 × w × w, periodic along every axis, which format 1 cannot say
    // (its one BoxSize is a cube). HDF5 writes BoxSize per axis with PeriodicAxes; read back,
    // the domain is the same, and positions come back to within the round-off of the shift
    // into [0, L) and back (|Δx| ≤ 1e-15 of the box), every other field exactly (float64).
    let mut scene = Scene::from_json(include_str!("../../problems/sod/scene.json"), "sod.json").unwrap();
    scene.initial_conditions = treesph::scene::InitialConditionsSpec::SodTube(treesph::problems::sod::SodTube {
        spacing: 0.04,
        width: 0.8,
        lattice: Default::default(),
    });
    scene.output.snapshot_precision = Precision::Double;
    let mut sim = Simulation::from_scene(scene.clone()).unwrap();
    sim.start().unwrap();
    let domain = sim.particles.domain;
    assert_eq!(domain.periodic, [true; 3]);
    assert!(domain.length.x > domain.length.y, "{domain:?}");
    let dir = std::env::temp_dir().join(format!("treesph-slab-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("sod.hdf5");
    sim.write_snapshot(&path, treesph::io::SnapshotFormat::Hdf5).unwrap();
    let snap = treesph::io::read(&path).unwrap();
    assert_eq!(snap.domain(), domain);
    assert_eq!(snap.periodic, [true; 3]);
    assert_eq!(snap.box_edges, domain.length);
    for (a, b) in snap.positions.iter().zip(&sim.particles.positions) {
        assert!((*a - *b).abs().max_element() <= 1e-15 * domain.length.max_element(), "{a} vs {b}");
    }
    assert_eq!(snap.velocities, sim.particles.velocities);
    assert_eq!(snap.gas.as_ref().unwrap().0, sim.particles.gas.as_ref().unwrap().internal_energy);
    // Format 1 refuses the same box, naming the field to change.
    scene.output.snapshot_times = vec![0.0];
    scene.output.snapshot_format = treesph::io::SnapshotFormat::Gadget;
    let e = Simulation::from_scene(scene.clone()).unwrap().run(&dir.join("gadget-run"), &mut |_| {}).err().unwrap();
    assert!(e.to_string().contains("output.snapshot_format"), "{e}");
    // As initial conditions the slab runs with the same box.
    scene.initial_conditions =
        treesph::scene::InitialConditionsSpec::GadgetFile(treesph::problems::snapshot_file::GadgetFile {
            path: path.clone(),
        });
    scene.output.snapshot_times.clear();
    let loaded = Simulation::from_scene(scene).unwrap();
    assert_eq!(loaded.particles.domain, domain);
    assert_eq!(loaded.particles.len(), sim.particles.len());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn newtonian_self_gravity_with_collisionless_particles_is_refused_naming_the_softening() {
    // √(2ηε/|a|) gives collisionless particles no step at ε = 0 (gas has its smoothing
    // length); the old criterion silently skipped the limit and left them on max_step.
    let mut scene: treesph::Scene = serde_json::from_str(treesph::problems::plummer::SCENE).unwrap();
    scene.gravity.as_mut().unwrap().softening = 0.0;
    let e =
        Simulation::from_scene(scene).err().expect("ε = 0 with collisionless particles must be refused").to_string();
    assert!(e.contains("gravity.softening") && e.contains("collisionless"), "{e}");
}

#[test]
fn gadget_files_keep_a_cubic_periodic_box_and_refuse_one_they_cannot_express() {
    // The Sedov scene's box [-1/2, 1/2)³ is written as BoxSize = 1 with positions shifted into
    // [0, 1) (what other codes expect) and treesph's origin in the header note; read back as
    // initial conditions, the run has the same periodic box and the same positions.
    let mut scene = small_sedov_scene();
    scene.output.snapshot_times.clear();
    let mut sim = Simulation::from_scene(scene.clone()).unwrap();
    sim.start().unwrap();
    let dir = std::env::temp_dir().join(format!("treesph-box-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("sedov.gadget");
    snapshot::write(&path, &sim.particles, 0.0, "wendland_c4", Precision::Double).unwrap();
    let snap = snapshot::read(&path).unwrap();
    assert_eq!(snap.box_size, 1.0);
    assert_eq!(snap.domain(), sim.particles.domain);
    // On disk the positions lie in [0, BoxSize).
    let raw = std::fs::read(&path).unwrap();
    let first_x = f64::from_le_bytes(raw[268..276].try_into().unwrap());
    assert!((0.0..1.0).contains(&first_x), "x on disk = {first_x}");
    scene.initial_conditions =
        treesph::scene::InitialConditionsSpec::GadgetFile(treesph::problems::snapshot_file::GadgetFile {
            path: path.clone(),
        });
    let loaded = Simulation::from_scene(scene).unwrap();
    assert_eq!(loaded.particles.domain, sim.particles.domain);
    for (a, b) in loaded.particles.positions.iter().zip(&sim.particles.positions) {
        assert!((*a - *b).length() < 1e-12, "{a} vs {b}");
    }
    // A file from another code with BoxSize > 0 and no treesph note is the cube [0, L)³.
    let mut foreign = raw.clone();
    let note_start = 4 + 196;
    foreign[note_start..4 + 256].iter_mut().for_each(|b| *b = 0);
    std::fs::write(&path, &foreign).unwrap();
    let d = snapshot::read(&path).unwrap().domain();
    assert_eq!(d, treesph::core::Domain::periodic_box(glam::DVec3::ZERO, glam::DVec3::ONE, [true; 3]));
    // The Sod slab (2 × w × w, periodic on all axes) cannot be written in format 1: a clear
    // error naming the box, and a run asking for snapshots of it stops before it starts.
    let mut sod = Scene::from_json(include_str!("../../problems/sod/scene.json"), "sod.json").unwrap();
    sod.initial_conditions = treesph::scene::InitialConditionsSpec::SodTube(treesph::problems::sod::SodTube {
        spacing: 0.04,
        width: 0.8,
        lattice: Default::default(),
    });
    sod.output.snapshot_times = vec![0.1];
    sod.output.snapshot_format = treesph::io::SnapshotFormat::Gadget;
    let mut run = Simulation::from_scene(sod).unwrap();
    let e = run.run(&dir.join("sod"), &mut |_| {}).expect_err("an inexpressible box").to_string();
    assert!(e.contains("output.snapshot_format") && e.contains("BoxSize") && e.contains("periodic"), "{e}");
    assert_eq!(run.step, 0, "the run stopped before its first step");
    std::fs::remove_dir_all(&dir).ok();
}
