//! Limits that fail fast: before a scene allocates its particles, estimate what they will cost
//! and refuse a run the machine cannot hold, with the estimate in the message; and refuse
//! settings the particles cannot satisfy (more neighbours than gas particles) before any solver
//! spends time on them.

use crate::error::{Error, Result};
use crate::scene::Scene;

/// Bytes per particle held at the peak of a step, by what the scene turns on. Counted from the
/// stored fields (f64 scalars, 24-byte vectors), the solvers' scratch and the trees:
///
/// * every particle: id, position, velocity, mass, acceleration and the integrator's copy of
///   it (112 B), the Morton sort's keys and a field being permuted (44 B), the generator's
///   arrays while the initial conditions are handed over (100 B);
/// * with gravity: potentials, accelerations, the previous acceleration (64 B) and the tree:
///   slot positions, masses, order, sort keys, nodes and moments at leaf size 4 (110 B);
/// * for a gas particle: the 14 gas fields (132 B), the force loop's packed inputs (96 B),
///   the neighbour tree (80 B), the density and force loops' outputs (96 B), the integrator's
///   energy scratch (24 B).
pub const BYTES_PER_PARTICLE: u64 = 112 + 44 + 100;
/// Bytes a run holds whatever its size: the scene, kernel tables, per-thread scratch, the
/// relaxed glass tile (the fuzz test measured at most 0.36 MiB above the per-particle
/// estimate on its 209 started scenes; 4 MiB leaves room).
pub const FIXED_BYTES: u64 = 4 << 20;
/// Extra bytes per particle with gravity on.
pub const GRAVITY_BYTES_PER_PARTICLE: u64 = 64 + 110;
/// Extra bytes per gas particle.
pub const GAS_BYTES_PER_PARTICLE: u64 = 132 + 96 + 80 + 96 + 24;
/// With individual time steps the driver keeps the encoded state at the start of each macro
/// step (written as the checkpoint if a step inside it falls below `min_step`): the stored
/// fields of every particle (id, position, velocity, mass, acceleration, step: 96 B), with
/// gravity its fields (40 B), and of a gas particle its 17 fields (172 B).
pub const INDIVIDUAL_STEP_BYTES: (u64, u64, u64) = (96, 40, 172);

/// The particles (gas, other) a scene's initial conditions will make, from their parameters
/// alone (lattice counts are the volume over the spacing cubed; a snapshot's header).
pub fn estimated_particles(scene: &Scene) -> Result<(f64, f64)> {
    let unused = |_: &treesph_ics::InitialConditions| Ok(0.0);
    let context = scene.initial_conditions_context(&unused);
    Ok(scene.initial_conditions.as_type().estimated_particles(&context)?)
}

/// Estimated peak memory of a scene in bytes.
pub fn estimated_bytes(scene: &Scene) -> Result<f64> {
    let (gas, other) = estimated_particles(scene)?;
    let n = gas + other;
    let gravity = if scene.gravity.is_some() || scene.external_potential.is_some() {
        GRAVITY_BYTES_PER_PARTICLE as f64
    } else {
        0.0
    };
    let gas_bytes = if scene.hydro.is_some() { GAS_BYTES_PER_PARTICLE as f64 * gas } else { 0.0 };
    let kept = if scene.integrator.timesteps == treesph_integrators::TimestepMode::Individual {
        let (all, with_gravity, per_gas) = INDIVIDUAL_STEP_BYTES;
        let g = if gravity > 0.0 { with_gravity } else { 0 };
        n * (all + g) as f64 + if scene.hydro.is_some() { per_gas as f64 * gas } else { 0.0 }
    } else {
        0.0
    };
    Ok(FIXED_BYTES as f64 + n * (BYTES_PER_PARTICLE as f64 + gravity) + gas_bytes + kept)
}

/// The memory the kernel says is available to a new process (`MemAvailable` in
/// `/proc/meminfo`), or `None` where it cannot be read.
pub fn available_memory() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024.0)
}

fn gib(bytes: f64) -> String {
    format!("{:.3} GiB", bytes / (1u64 << 30) as f64)
}

/// Refuses a scene whose estimated peak memory exceeds what the machine has available, before
/// anything is allocated; the error names the initial conditions and prints the estimate.
pub fn check_memory(scene: &Scene) -> Result<()> {
    let need = estimated_bytes(scene)?;
    if !need.is_finite() || need > 1e30 {
        return Err(Error::field(
            "initial_conditions",
            format!("asks for an unbounded number of particles ({need:e} bytes)"),
        ));
    }
    if let Some(have) = available_memory() {
        if need > have {
            let (gas, other) = estimated_particles(scene)?;
            return Err(Error::field(
                "initial_conditions",
                format!(
                    "{:.3e} particles ({gas:.3e} gas) need an estimated {} but this machine has {} available",
                    gas + other,
                    gib(need),
                    gib(have)
                ),
            ));
        }
    }
    Ok(())
}

/// Refuses a neighbour number the gas particles cannot supply: with `N_ngb` above the number of
/// gas particles every smoothing length would have to span the whole gas.
pub fn check_neighbours(scene: &Scene, gas_particles: usize) -> Result<()> {
    if let Some(h) = &scene.hydro {
        let n_ngb = h.neighbour_number();
        if gas_particles > 0 && n_ngb > gas_particles as f64 {
            return Err(Error::field(
                "hydro.neighbours",
                format!(
                    "{n_ngb} neighbours exceed the {gas_particles} gas particles: every smoothing length would \
                     span the whole gas"
                ),
            ));
        }
    }
    Ok(())
}
