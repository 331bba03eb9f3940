//! Gas neighbours from other ranks, imported as ghosts for the SPH loops.
//!
//! The hydro scheme computes for explicit targets with every stored gas particle as a
//! neighbour, so a rank can run it unchanged on a store of its own gas followed by copies of
//! other ranks' gas ("ghosts"). For the local particles' results to be the serial ones, the
//! store needs every remote particle `j` that a local `i` interacts with, `r_ij < max(h_i, h_j)`
//! (the density sum gathers within `h_i`, the force loop pairs within either support: layer 1),
//! and the force loop must read for each ghost the density, pressure and grad-h factor its
//! owner solves. Two ways:
//!
//! * the owner sends them between the density and the force loop
//!   ([`exchange_density_fields`], with a scheme that splits its loops): layer 1 alone
//!   ([`gather_first_layer`]), each density solved once;
//! * the rank solves the ghosts' densities itself (they are targets of the density loop too),
//!   which needs layer 2, every remote particle within `h_j` of a layer-1 ghost `j`
//!   ([`gather_halo`]).
//!
//! Smoothing lengths are only known after the density solve, so the layers are chosen with the
//! first guesses `h⁰` stretched by `κ`: particles are requested within `κ max h⁰` of the boxes
//! of each top leaf's particles, and sent when within `max(κ max h⁰ of the box, κ h⁰_j)`. After
//! the solve every rank checks that no target's `h` grew beyond `κ h⁰`; if one did, the caller
//! repeats with a larger `κ` from the same guesses ([`all_within_guess`]). Layer-2 ghosts are
//! neighbours only: their own fields are their owner's, as they stood. In a periodic box the
//! distances are taken at the nearest image; ghosts keep their wrapped positions, and the hydro
//! scheme's neighbour search pairs them by the minimum-image convention as it does any
//! particle.

use glam::DVec3;
use treesph_core::comm::{bytes_to_f64s, f64s_to_bytes, Collectives, Communicator};
use treesph_core::{CoreError, Domain, GasFields, Kind, Particles};
use treesph_octree::TopTree;

/// A rank's gas with its ghosts: `store` holds this rank's gas particles (`0..local`), then the
/// layer-1 ghosts (`local..targets`), then the layer-2 ghosts. The hydro scheme's targets are
/// `0..targets`.
#[derive(Debug, Clone)]
pub struct Halo {
    /// Gas only: local, then ghosts (every field of their owners' stores).
    pub store: Particles,
    /// Local gas particles.
    pub local: usize,
    /// Local plus layer-1 ghosts: the targets of the density solve.
    pub targets: usize,
    /// For each rank, the local gas indices this rank sent it as ghosts, in the order sent.
    pub exported: Vec<Vec<u32>>,
    /// For each rank, the store indices of the ghosts it sent, in the order it sent them:
    /// `imported[r][k]` on this rank is `exported[this rank][k]` on rank `r`, so that values
    /// per ghost can travel between owner and holder without identifiers.
    pub imported: Vec<Vec<u32>>,
}

/// One request: "send me your gas within `radius` of this box (or whose own `κ h⁰` reaches
/// it)".
const REQUEST_LEN: usize = 7;

/// Boxes (lo, hi) and radii `κ max h` of `positions` grouped by top leaf.
fn requests(top: &TopTree, positions: &[DVec3], smoothing_lengths: &[f64], kappa: f64) -> Vec<f64> {
    let mut boxes: Vec<Option<(DVec3, DVec3, f64)>> = vec![None; top.leaves.len()];
    for (p, h) in positions.iter().zip(smoothing_lengths) {
        // A ghost outside every top leaf (it moved since the decomposition) joins leaf 0's box.
        let leaf = top.leaf_of(*p).unwrap_or(0);
        let b = boxes[leaf].get_or_insert((*p, *p, 0.0));
        b.0 = b.0.min(*p);
        b.1 = b.1.max(*p);
        b.2 = b.2.max(kappa * h);
    }
    boxes.into_iter().flatten().flat_map(|(lo, hi, r)| [lo.x, lo.y, lo.z, hi.x, hi.y, hi.z, r]).collect()
}

/// Distance from `p` to the box `[lo, hi]` (0 inside), at the nearest periodic image along
/// the domain's periodic axes (boxes and points lie inside the periodic box, so the images one
/// box length away either side are the only candidates).
#[inline]
fn box_distance(domain: &Domain, p: DVec3, lo: DVec3, hi: DVec3) -> f64 {
    let gap = |x: f64, k: usize| (lo[k] - x).max(x - hi[k]).max(0.0);
    let mut d = DVec3::ZERO;
    for k in 0..3 {
        d[k] = if domain.periodic[k] {
            let l = domain.length[k];
            gap(p[k], k).min(gap(p[k] + l, k)).min(gap(p[k] - l, k))
        } else {
            gap(p[k], k)
        };
    }
    d.length()
}

/// Sends each other rank the gas particles of `source` that its requests ask for (and that
/// `already[r]` has not sent it), returns what arrived with the rank it came from, marks what
/// was sent, and appends the indices sent to `exported[r]`.
fn answer<C: Communicator + ?Sized>(
    comm: &C,
    source: &Particles,
    reach: &[f64],
    requests: &[Vec<f64>],
    already: &mut [Vec<bool>],
    exported: &mut [Vec<u32>],
) -> Result<Vec<(usize, Particles)>, CoreError> {
    let rank = comm.rank();
    let mut outgoing = vec![Vec::new(); comm.size()];
    for (r, boxes) in requests.iter().enumerate() {
        if r == rank {
            continue;
        }
        let wanted: Vec<bool> = source
            .positions
            .iter()
            .zip(reach)
            .enumerate()
            .map(|(j, (p, &own_reach))| {
                !already[r][j]
                    && boxes.chunks_exact(REQUEST_LEN).any(|b| {
                        let (lo, hi) = (DVec3::new(b[0], b[1], b[2]), DVec3::new(b[3], b[4], b[5]));
                        box_distance(&source.domain, *p, lo, hi) < b[6].max(own_reach)
                    })
            })
            .collect();
        for (j, (sent, w)) in already[r].iter_mut().zip(&wanted).enumerate() {
            *sent |= *w;
            if *w {
                exported[r].push(j as u32);
            }
        }
        outgoing[r] = postcard::to_stdvec(&ghost_payload(source.select(&wanted)))
            .map_err(|e| CoreError::InvalidInput(format!("ghosts could not be serialized: {e}")))?;
    }
    comm.all_to_all(outgoing)
        .into_iter()
        .enumerate()
        .filter(|(from, _)| *from != rank)
        .map(|(from, bytes)| {
            postcard::from_bytes(&bytes)
                .map(|ghosts| (from, ghost_restored(ghosts)))
                .map_err(|e| CoreError::InvalidInput(format!("ghosts from rank {from} could not be read: {e}")))
        })
        .collect()
}

/// A ghost as sent: without what the SPH loops only write at their targets (accelerations,
/// `du/dt`, neighbour counts and steps) or never read (gravity fields, the integrator's state
/// but the tick its step ends), which is about half of a particle's fields.
fn ghost_payload(mut ghosts: Particles) -> Particles {
    ghosts.accelerations = Vec::new();
    ghosts.gravity = None;
    if let Some(gas) = &mut ghosts.gas {
        gas.acceleration = Vec::new();
        gas.internal_energy_rate = Vec::new();
        gas.neighbour_count = Vec::new();
        gas.neighbour_timesteps = Vec::new();
    }
    if let Some(state) = &mut ghosts.step_state {
        state.begin = Vec::new();
        state.half_velocity = Vec::new();
        state.half_energy = Vec::new();
    }
    ghosts
}

/// A received ghost with the fields [`ghost_payload`] left out restored as zeros, so that it
/// joins the store like any particle.
fn ghost_restored(mut ghosts: Particles) -> Particles {
    let n = ghosts.len();
    ghosts.accelerations = vec![DVec3::ZERO; n];
    if let Some(gas) = &mut ghosts.gas {
        gas.acceleration = vec![DVec3::ZERO; n];
        gas.internal_energy_rate = vec![0.0; n];
        gas.neighbour_count = vec![0; n];
        gas.neighbour_timesteps = vec![(f64::INFINITY, 0.0); n];
    }
    if let Some(state) = &mut ghosts.step_state {
        state.begin = vec![0; n];
        state.half_velocity = vec![DVec3::ZERO; n];
        state.half_energy = vec![0.0; n];
    }
    ghosts
}

/// This rank's gas and the two ghost layers for the smoothing-length guesses in `particles`
/// (module documentation), with stretch `kappa` ≥ 1. With individual time steps, `now` is the
/// sync point's tick and the layers serve the particles active at it (those whose
/// `Particles::step_state` step ends then): layer 1 lies around the active local gas, layer 2
/// around the active layer-1 ghosts (the only ghosts whose densities are solved again; the
/// others are neighbours with their owners' fields). `None`: every particle is active.
/// Collective.
pub fn gather_halo<C: Communicator + ?Sized>(
    comm: &C,
    particles: &Particles,
    top: &TopTree,
    kappa: f64,
    now: Option<u64>,
) -> Result<Halo, CoreError> {
    gather_layers(comm, particles, top, kappa, now, true)
}

/// Layer 1 alone (the ghosts a rank's own particles interact with), for a rank that takes its
/// ghosts' densities from their owners ([`exchange_density_fields`]) instead of solving them.
/// Collective.
pub fn gather_first_layer<C: Communicator + ?Sized>(
    comm: &C,
    particles: &Particles,
    top: &TopTree,
    kappa: f64,
    now: Option<u64>,
) -> Result<Halo, CoreError> {
    gather_layers(comm, particles, top, kappa, now, false)
}

/// Whether particle `k` of `store` is active at tick `now`: its step (`Particles::step_state`)
/// ends then; every particle is with a global step (`now` or the state `None`).
pub(crate) fn is_active(store: &Particles, k: usize, now: Option<u64>) -> bool {
    match (now, &store.step_state) {
        (Some(tick), Some(state)) => state.end[k] == tick,
        _ => true,
    }
}

/// The density-loop fields of a gas particle: what an owner sends the ranks holding it as a
/// ghost once it has solved its density.
const DENSITY_FIELDS: usize = 11;

/// Sends the density-loop fields of this rank's active gas (`store[..local]`, their step ending
/// at `now`, or all with `None`) to the ranks holding them as ghosts, and writes the fields
/// received into this rank's active ghosts: afterwards every ghost shows what its owner solved.
/// Collective.
pub fn exchange_density_fields<C: Communicator + ?Sized>(comm: &C, halo: &Halo, gas: &mut GasFields, now: Option<u64>) {
    let active = |k: usize| is_active(&halo.store, k, now);
    let outgoing: Vec<Vec<u8>> = halo
        .exported
        .iter()
        .map(|sent| {
            let mut values = Vec::with_capacity(DENSITY_FIELDS * sent.len());
            for &j in sent.iter().filter(|&&j| active(j as usize)) {
                let j = j as usize;
                values.extend([
                    gas.smoothing_length[j],
                    gas.density[j],
                    gas.grad_h_factor[j],
                    gas.velocity_divergence[j],
                    gas.velocity_curl[j],
                    gas.neighbour_count[j] as f64,
                    gas.pressure[j],
                    gas.sound_speed[j],
                    gas.balsara[j],
                    gas.viscosity_alpha[j],
                    gas.softening_correction[j],
                ]);
            }
            f64s_to_bytes(&values)
        })
        .collect();
    for (from, bytes) in comm.all_to_all(outgoing).into_iter().enumerate() {
        let values = bytes_to_f64s(&bytes);
        let slots = halo.imported[from].iter().map(|&k| k as usize).filter(|&k| active(k));
        for (k, v) in slots.zip(values.chunks_exact(DENSITY_FIELDS)) {
            gas.smoothing_length[k] = v[0];
            gas.density[k] = v[1];
            gas.grad_h_factor[k] = v[2];
            gas.velocity_divergence[k] = v[3];
            gas.velocity_curl[k] = v[4];
            gas.neighbour_count[k] = v[5] as u32;
            gas.pressure[k] = v[6];
            gas.sound_speed[k] = v[7];
            gas.balsara[k] = v[8];
            gas.viscosity_alpha[k] = v[9];
            gas.softening_correction[k] = v[10];
        }
    }
}

fn gather_layers<C: Communicator + ?Sized>(
    comm: &C,
    particles: &Particles,
    top: &TopTree,
    kappa: f64,
    now: Option<u64>,
    second_layer: bool,
) -> Result<Halo, CoreError> {
    let gas_range = particles.range(Kind::Gas);
    let is_gas: Vec<bool> = (0..particles.len()).map(|i| gas_range.contains(&i)).collect();
    let mut source = particles.select(&is_gas);
    // The store serves the SPH loops only.
    source.gravity = None;
    let local = source.len();
    let h = |p: &Particles| p.gas.as_ref().map(|g| g.smoothing_length.clone()).unwrap_or_default();
    let own_h = h(&source);
    let reach: Vec<f64> = own_h.iter().map(|h| kappa * h).collect();
    let mut already = vec![vec![false; local]; comm.size()];
    let mut exported = vec![Vec::new(); comm.size()];
    // The positions and guesses of a store's active particles.
    let active_of = |store: &Particles, h: &[f64]| -> (Vec<DVec3>, Vec<f64>) {
        (0..store.len()).filter(|&k| is_active(store, k, now)).map(|k| (store.positions[k], h[k])).unzip()
    };

    // Layer 1: around this rank's own (active) gas.
    let (positions, guesses) = active_of(&source, &own_h);
    let mine = requests(top, &positions, &guesses, kappa);
    let asked: Vec<Vec<f64>> = comm.all_gather_f64(&mine);
    let first = answer(comm, &source, &reach, &asked, &mut already, &mut exported)?;

    // Layer 2: around the (active) layer-1 ghosts, gathered within their own guesses only.
    let mut second = Vec::new();
    if second_layer {
        let (mut positions, mut guesses) = (Vec::new(), Vec::new());
        for (_, ghosts) in &first {
            let (p, g) = active_of(ghosts, &h(ghosts));
            positions.extend(p);
            guesses.extend(g);
        }
        let mine = requests(top, &positions, &guesses, kappa);
        let asked: Vec<Vec<f64>> = comm.all_gather_f64(&mine);
        let no_reach = vec![0.0; local];
        second = answer(comm, &source, &no_reach, &asked, &mut already, &mut exported)?;
    }

    let mut store = source;
    let mut imported: Vec<Vec<u32>> = vec![Vec::new(); comm.size()];
    let mut targets = 0;
    for (layer, ghosts) in [first, second].into_iter().enumerate() {
        for (from, ghosts) in ghosts {
            imported[from].extend(store.len() as u32..(store.len() + ghosts.len()) as u32);
            store.append(ghosts);
        }
        if layer == 0 {
            targets = store.len();
        }
    }
    Ok(Halo { store, local, targets, exported, imported })
}

/// Whether, on every rank, each target's solved smoothing length stayed within `kappa` times
/// its guess (then the layers held every neighbour). Collective.
pub fn all_within_guess<C: Communicator + ?Sized>(comm: &C, guesses: &[f64], solved: &[f64], kappa: f64) -> bool {
    let grown = guesses.iter().zip(solved).filter(|(g, s)| **s > kappa * **g).count() as u64;
    comm.sum_u64(&[grown])[0] == 0
}
