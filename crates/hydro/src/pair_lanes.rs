//! The pair-once force loop of the grad-h scheme with AVX-512: a row's partners are taken eight
//! slots at a time straight from slot-ordered columns of the force inputs, the pair terms of
//! the eight formed on whole registers, and the partners' sums updated by masked stores.
//!
//! The scalar loop (`crate::pairs`) first selects each row's partners (`0 < r < max(h_i, h_j)`)
//! into a list and then forms each pair's terms one at a time from the partner's packed
//! [`ForceInput`]; gathering those inputs eight at a time was measured no faster than the
//! scalar terms. Here nothing is gathered: a row runs over its partner cell's slots in order,
//! the selection is a mask, and a slot outside it costs only the lanes it occupies (about half
//! the candidates fail the test). The pair terms are [`crate::GradH::pair_both`]'s IEEE
//! operations in its order (no fused multiply–add), so each pair's terms are the scalar bits;
//! the sums take them in another order (a row's eight lanes are added once at the end of the
//! row), so the results differ from the scalar loop's by the rounding of that order, which the
//! test of the pair-once loop against the gather loop bounds. The order is fixed by the tree
//! and the round schedule, so the results stay the same on any number of threads.
//!
//! Open space only (a periodic box needs the minimum image per lane; it takes the scalar loop).

use crate::pairs::{CellPairs, SlotSums};
use crate::scheme::{ForceInput, ForceOutput};
use crate::{ConductionSignal, Viscosity};
use glam::DVec3;
use rayon::prelude::*;
use std::arch::x86_64::*;
use treesph_kernels::Kernel;
use treesph_octree::Octree;

/// The force inputs in slot order, one column per quantity.
struct InputColumns {
    x: Vec<f64>,
    y: Vec<f64>,
    z: Vec<f64>,
    vx: Vec<f64>,
    vy: Vec<f64>,
    vz: Vec<f64>,
    mass: Vec<f64>,
    smoothing_length: Vec<f64>,
    inv_smoothing_length: Vec<f64>,
    density: Vec<f64>,
    pressure_term: Vec<f64>,
    sound_speed: Vec<f64>,
    viscosity_multiplier: Vec<f64>,
    internal_energy: Vec<f64>,
    pressure: Vec<f64>,
    /// `f P/ρ² + ζ`, the weight of each side's kernel gradient in the acceleration's bracket.
    bracket_weight: Vec<f64>,
    timestep: Vec<f64>,
}

impl InputColumns {
    fn new(tree: &Octree, inputs: &[ForceInput]) -> Self {
        let order = tree.order();
        let column = |f: &(dyn Fn(&ForceInput) -> f64 + Sync)| -> Vec<f64> {
            order.par_iter().map(|&i| f(&inputs[i as usize])).collect()
        };
        let positions = tree.slot_positions();
        let axis = |a: usize| -> Vec<f64> { positions.par_iter().map(|p| p[a]).collect() };
        InputColumns {
            x: axis(0),
            y: axis(1),
            z: axis(2),
            vx: column(&|p| p.velocity.x),
            vy: column(&|p| p.velocity.y),
            vz: column(&|p| p.velocity.z),
            mass: column(&|p| p.mass),
            smoothing_length: tree.slot_smoothing_lengths().to_vec(),
            inv_smoothing_length: column(&|p| p.inv_smoothing_length),
            density: column(&|p| p.density),
            pressure_term: column(&|p| p.pressure_term),
            sound_speed: column(&|p| p.sound_speed),
            viscosity_multiplier: column(&|p| p.viscosity_multiplier),
            internal_energy: column(&|p| p.internal_energy),
            pressure: column(&|p| p.pressure),
            bracket_weight: column(&|p| p.pressure_term + p.softening_correction),
            timestep: column(&|p| p.timestep),
        }
    }
}

/// Every slot's running sums, one column per quantity (the scalar loop's `SlotSums`).
struct SumColumns {
    ax: Vec<f64>,
    ay: Vec<f64>,
    az: Vec<f64>,
    energy_rate: Vec<f64>,
    signal_velocity: Vec<f64>,
    shortest: Vec<f64>,
    longest: Vec<f64>,
    pairs: Vec<u64>,
}

/// Raw pointers to the sum columns for the tasks of a round, each of which owns the slots of
/// its two cells (the colouring's guarantee, `crate::pairs`).
#[derive(Clone, Copy)]
struct SharedSums {
    ax: *mut f64,
    ay: *mut f64,
    az: *mut f64,
    energy_rate: *mut f64,
    signal_velocity: *mut f64,
    shortest: *mut f64,
    longest: *mut f64,
    pairs: *mut u64,
}
// SAFETY: tasks of one round write disjoint slots; rounds are separated by the end of a
// parallel loop.
unsafe impl Sync for SharedSums {}
unsafe impl Send for SharedSums {}

/// The constants of the pair terms.
#[derive(Clone, Copy)]
struct PairConstants {
    normalisation: f64,
    dimensions: i32,
    alpha: f64,
    beta: f64,
    conduction: f64,
    pressure_signal: bool,
}

/// [`crate::pairs::force_sums`] in open space on a CPU with AVX-512 (module documentation).
pub(crate) fn force_sums<K: Kernel>(
    kernel: &K,
    viscosity: &Viscosity,
    tree: &Octree,
    pairs: &CellPairs,
    inputs: &[ForceInput],
) -> Vec<ForceOutput> {
    let n = tree.len();
    let columns = InputColumns::new(tree, inputs);
    let mut sums = SumColumns {
        ax: vec![0.0; n],
        ay: vec![0.0; n],
        az: vec![0.0; n],
        energy_rate: vec![0.0; n],
        // A particle alone still has its own signal velocity 2c for the Courant step.
        signal_velocity: columns.sound_speed.iter().map(|c| 2.0 * c).collect(),
        shortest: vec![f64::INFINITY; n],
        longest: vec![0.0; n],
        pairs: vec![0; n],
    };
    let shared = SharedSums {
        ax: sums.ax.as_mut_ptr(),
        ay: sums.ay.as_mut_ptr(),
        az: sums.az.as_mut_ptr(),
        energy_rate: sums.energy_rate.as_mut_ptr(),
        signal_velocity: sums.signal_velocity.as_mut_ptr(),
        shortest: sums.shortest.as_mut_ptr(),
        longest: sums.longest.as_mut_ptr(),
        pairs: sums.pairs.as_mut_ptr(),
    };
    let constants = PairConstants {
        normalisation: kernel.normalisation(),
        dimensions: kernel.dimensions(),
        alpha: viscosity.alpha,
        beta: viscosity.signal_velocity_beta,
        conduction: viscosity.conduction,
        pressure_signal: viscosity.conduction_signal == ConductionSignal::Pressure,
    };
    let nodes = tree.nodes();
    let largest_h = tree.node_max_smoothing_lengths();
    let columns = &columns;
    for round in pairs.rounds() {
        round.par_iter().with_min_len(2).for_each_init(Vec::new, |own, &(a, b)| {
            let cell_a = &nodes[pairs.cell_node(a)];
            let cell_b = &nodes[pairs.cell_node(b)];
            let reach_b = largest_h[pairs.cell_node(b)];
            let rows = cell_a.first as usize..(cell_a.first + cell_a.count) as usize;
            let partners = cell_b.first as usize..(cell_b.first + cell_b.count) as usize;
            // SAFETY: the caller checked AVX-512F (`cpu::avx512`); this task owns the slots of
            // cells a and b in this round; both ranges lie within the columns.
            unsafe {
                cell_pair(
                    kernel,
                    &constants,
                    columns,
                    shared,
                    rows,
                    partners,
                    a == b,
                    cell_b.box_centre,
                    cell_b.box_half,
                    reach_b,
                    own,
                )
            };
        });
    }
    let order = tree.order();
    let mut results = vec![ForceOutput::default(); n];
    for (s, &i) in order.iter().enumerate() {
        results[i as usize] = (
            DVec3::new(sums.ax[s], sums.ay[s], sums.az[s]),
            sums.energy_rate[s],
            sums.signal_velocity[s],
            (sums.shortest[s], sums.longest[s]),
            sums.pairs[s],
        );
    }
    results
}

/// `Kernel::gradient_factor_inv` on eight lanes: `C h⁻ᵈ h⁻¹ w′(r/h) / r`, the scalar
/// operations in their order.
#[inline(always)]
unsafe fn gradient_factor<K: Kernel>(
    kernel: &K,
    constants: &PairConstants,
    r: __m512d,
    inv_r: __m512d,
    inv_h: __m512d,
) -> __m512d {
    let (_, dw) = kernel.shape_and_derivative_avx512(_mm512_mul_pd(r, inv_h));
    let volume = match constants.dimensions {
        3 => _mm512_mul_pd(_mm512_mul_pd(inv_h, inv_h), inv_h),
        2 => _mm512_mul_pd(inv_h, inv_h),
        _ => inv_h,
    };
    let factor = _mm512_mul_pd(_mm512_mul_pd(_mm512_set1_pd(constants.normalisation), volume), inv_h);
    _mm512_mul_pd(_mm512_mul_pd(factor, dw), inv_r)
}

/// `−v` lane by lane (the sign flipped, as the scalar unary minus).
#[inline(always)]
unsafe fn negate(v: __m512d) -> __m512d {
    _mm512_castsi512_pd(_mm512_xor_si512(_mm512_castpd_si512(v), _mm512_set1_epi64(i64::MIN)))
}

/// Loads eight slots of `column` from `t` on (lanes outside `mask` read nothing and are 0).
#[inline(always)]
unsafe fn load(mask: __mmask8, column: &[f64], t: usize) -> __m512d {
    _mm512_maskz_loadu_pd(mask, column.as_ptr().add(t))
}

/// Adds `value` to the lanes `mask` of the eight slots of `column` from `t` on.
#[inline(always)]
unsafe fn add_to(mask: __mmask8, column: *mut f64, t: usize, value: __m512d) {
    let old = _mm512_maskz_loadu_pd(mask, column.add(t));
    _mm512_mask_storeu_pd(column.add(t), mask, _mm512_add_pd(old, value));
}

/// The rows of cell a against the slots of cell b (each pair once when a is b): one function
/// for the whole cell pair, so that a row costs no call and the columns are looked up once.
///
/// # Safety
/// The CPU has AVX-512F and POPCNT; both ranges lie within the columns; no other task writes
/// their slots meanwhile.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f,avx2,popcnt")]
unsafe fn cell_pair<K: Kernel>(
    kernel: &K,
    constants: &PairConstants,
    c: &InputColumns,
    sums: SharedSums,
    rows: std::ops::Range<usize>,
    partners: std::ops::Range<usize>,
    same_cell: bool,
    box_centre: DVec3,
    box_half: DVec3,
    reach_b: f64,
    own: &mut Vec<(usize, SlotSums)>,
) {
    for s in rows {
        let point = DVec3::new(c.x[s], c.y[s], c.z[s]);
        let h = c.smoothing_length[s];
        // Cell b's box out of reach of this particle (its h and b's largest): no pair.
        let gap = ((point - box_centre).abs() - box_half).max(DVec3::ZERO);
        let reach = h.max(reach_b);
        if gap.length_squared() >= reach * reach {
            continue;
        }
        // Within one cell each pair once: the slots after this one.
        let start = if same_cell { s + 1 } else { partners.start };
        own.push((s, row(kernel, constants, c, sums, s, start..partners.end)));
    }
    // The rows' own sums are added after all rows: a row's slot may have just been written by
    // an earlier row's masked vector store (as its partner), and a scalar read of it right
    // after such a store waits for the store to complete instead of taking the value from it.
    for &(s, mine) in own.iter() {
        *sums.ax.add(s) += mine.acceleration.x;
        *sums.ay.add(s) += mine.acceleration.y;
        *sums.az.add(s) += mine.acceleration.z;
        *sums.energy_rate.add(s) += mine.energy_rate;
        let v = &mut *sums.signal_velocity.add(s);
        *v = v.max(mine.signal_velocity);
        let v = &mut *sums.shortest.add(s);
        *v = v.min(mine.shortest);
        let v = &mut *sums.longest.add(s);
        *v = v.max(mine.longest);
        *sums.pairs.add(s) += mine.pairs;
    }
    own.clear();
}

/// Row `s` against the slots `run`: the pairs `0 < r < max(h_s, h_t)`, their terms added to
/// both particles' sums.
///
/// # Safety
/// As [`cell_pair`]; `row` is inlined into it.
#[inline(always)]
unsafe fn row<K: Kernel>(
    kernel: &K,
    constants: &PairConstants,
    c: &InputColumns,
    sums: SharedSums,
    s: usize,
    run: std::ops::Range<usize>,
) -> SlotSums {
    let (px, py, pz) = (_mm512_set1_pd(c.x[s]), _mm512_set1_pd(c.y[s]), _mm512_set1_pd(c.z[s]));
    let h_i = c.smoothing_length[s];
    let limit_i = _mm512_set1_pd(h_i * h_i);
    let (vx_i, vy_i, vz_i) = (_mm512_set1_pd(c.vx[s]), _mm512_set1_pd(c.vy[s]), _mm512_set1_pd(c.vz[s]));
    let (m_i, inv_h_i, rho_i) =
        (_mm512_set1_pd(c.mass[s]), _mm512_set1_pd(c.inv_smoothing_length[s]), _mm512_set1_pd(c.density[s]));
    let (pressure_term_i, sound_speed_i) = (_mm512_set1_pd(c.pressure_term[s]), _mm512_set1_pd(c.sound_speed[s]));
    let (multiplier_i, u_i, p_i) = (
        _mm512_set1_pd(c.viscosity_multiplier[s]),
        _mm512_set1_pd(c.internal_energy[s]),
        _mm512_set1_pd(c.pressure[s]),
    );
    let bracket_weight_i = _mm512_set1_pd(c.bracket_weight[s]);
    let timestep_i = _mm512_set1_pd(c.timestep[s]);
    let minus_m_i = negate(m_i);
    let zero = _mm512_setzero_pd();
    let half = _mm512_set1_pd(0.5);
    let viscosity_factor = _mm512_set1_pd(-0.5 * constants.alpha);
    let beta = _mm512_set1_pd(constants.beta);
    // This row's sums, lane by lane, added to the slot's once at the end.
    let (mut ax, mut ay, mut az, mut du) = (zero, zero, zero, zero);
    let mut signal = zero;
    let mut shortest = _mm512_set1_pd(f64::INFINITY);
    let mut longest = zero;
    let mut count = 0u64;
    let mut t = run.start;
    while t < run.end {
        let valid = (0xffu16 >> (8 - (run.end - t).min(8))) as u8;
        // `keep_symmetric_in_run`'s test with its operations: r² = (dx² + dy²) + dz².
        let dx = _mm512_sub_pd(px, load(valid, &c.x, t));
        let dy = _mm512_sub_pd(py, load(valid, &c.y, t));
        let dz = _mm512_sub_pd(pz, load(valid, &c.z, t));
        let r2 = _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(dx, dx), _mm512_mul_pd(dy, dy)), _mm512_mul_pd(dz, dz));
        let h_j = load(valid, &c.smoothing_length, t);
        let mut keep = _mm512_mask_cmp_pd_mask::<_CMP_LT_OQ>(valid, r2, limit_i);
        keep |= _mm512_mask_cmp_pd_mask::<_CMP_LT_OQ>(valid, r2, _mm512_mul_pd(h_j, h_j));
        keep &= _mm512_cmp_pd_mask::<_CMP_NEQ_UQ>(r2, zero);
        if keep == 0 {
            t += 8;
            continue;
        }
        let r = _mm512_sqrt_pd(r2);
        let inv_r = _mm512_div_pd(_mm512_set1_pd(1.0), r);
        let inv_h_j = load(keep, &c.inv_smoothing_length, t);
        let g_i = gradient_factor(kernel, constants, r, inv_r, inv_h_i);
        let g_j = gradient_factor(kernel, constants, r, inv_r, inv_h_j);
        // `approach`: v_ij, w = v_ij·dx / r, the viscosity of the pair.
        let wx = _mm512_sub_pd(vx_i, load(keep, &c.vx, t));
        let wy = _mm512_sub_pd(vy_i, load(keep, &c.vy, t));
        let wz = _mm512_sub_pd(vz_i, load(keep, &c.vz, t));
        let vdx = _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(wx, dx), _mm512_mul_pd(wy, dy)), _mm512_mul_pd(wz, dz));
        let w = _mm512_mul_pd(vdx, inv_r);
        let multiplier = _mm512_mul_pd(half, _mm512_add_pd(multiplier_i, load(keep, &c.viscosity_multiplier, t)));
        // `Viscosity::pair`: f64::min(w, 0) gives 0 for a NaN w, as vminpd's second operand.
        let w_neg = _mm512_min_pd(w, zero);
        let sound_speed_j = load(keep, &c.sound_speed, t);
        let v_sig = _mm512_sub_pd(_mm512_add_pd(sound_speed_i, sound_speed_j), _mm512_mul_pd(beta, w_neg));
        let rho_j = load(keep, &c.density, t);
        let rho_mean = _mm512_mul_pd(half, _mm512_add_pd(rho_i, rho_j));
        let pi_ij = _mm512_mul_pd(
            _mm512_div_pd(_mm512_mul_pd(_mm512_mul_pd(viscosity_factor, v_sig), w_neg), rho_mean),
            multiplier,
        );
        let receding = _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(w_neg, zero) | if constants.alpha == 0.0 { 0xff } else { 0 };
        let pi_ij = _mm512_mask_mov_pd(pi_ij, receding, zero);
        // `GradHTerms::of`.
        let g_mean = _mm512_mul_pd(half, _mm512_add_pd(g_i, g_j));
        let pressure_term_j = load(keep, &c.pressure_term, t);
        let bracket_weight_j = load(keep, &c.bracket_weight, t);
        let bracket = _mm512_add_pd(
            _mm512_add_pd(_mm512_mul_pd(bracket_weight_i, g_i), _mm512_mul_pd(bracket_weight_j, g_j)),
            _mm512_mul_pd(pi_ij, g_mean),
        );
        let conduction = if constants.conduction == 0.0 {
            zero
        } else {
            // `Viscosity::conduction_factor`.
            let inv_rho_mean = _mm512_div_pd(_mm512_set1_pd(2.0), _mm512_add_pd(rho_i, rho_j));
            let v_u = if constants.pressure_signal {
                let dp = _mm512_abs_pd(_mm512_sub_pd(p_i, load(keep, &c.pressure, t)));
                _mm512_sqrt_pd(_mm512_mul_pd(dp, inv_rho_mean))
            } else {
                _mm512_abs_pd(_mm512_mul_pd(vdx, inv_r))
            };
            let du_ij = _mm512_sub_pd(u_i, load(keep, &c.internal_energy, t));
            _mm512_mul_pd(_mm512_mul_pd(_mm512_mul_pd(_mm512_set1_pd(constants.conduction), v_u), du_ij), inv_rho_mean)
        };
        // `GradH::pair_both`.
        let m_j = load(keep, &c.mass, t);
        let scale_i = _mm512_mul_pd(negate(m_j), bracket);
        let scale_j = _mm512_mul_pd(minus_m_i, bracket);
        let half_pi_g = _mm512_mul_pd(_mm512_mul_pd(half, pi_ij), g_mean);
        let du_i = _mm512_mul_pd(
            m_j,
            _mm512_add_pd(
                _mm512_mul_pd(_mm512_add_pd(_mm512_mul_pd(pressure_term_i, g_i), half_pi_g), vdx),
                _mm512_mul_pd(_mm512_mul_pd(conduction, g_mean), r),
            ),
        );
        let conduction_j = _mm512_sub_pd(zero, conduction);
        let du_j = _mm512_mul_pd(
            m_i,
            _mm512_add_pd(
                _mm512_mul_pd(_mm512_add_pd(_mm512_mul_pd(pressure_term_j, g_j), half_pi_g), vdx),
                _mm512_mul_pd(_mm512_mul_pd(conduction_j, g_mean), r),
            ),
        );
        let (ax_i, ay_i, az_i) = (_mm512_mul_pd(scale_i, dx), _mm512_mul_pd(scale_i, dy), _mm512_mul_pd(scale_i, dz));
        let (ax_j, ay_j, az_j) = (
            _mm512_mul_pd(scale_j, negate(dx)),
            _mm512_mul_pd(scale_j, negate(dy)),
            _mm512_mul_pd(scale_j, negate(dz)),
        );
        // This row's lanes.
        ax = _mm512_mask_add_pd(ax, keep, ax, ax_i);
        ay = _mm512_mask_add_pd(ay, keep, ay, ay_i);
        az = _mm512_mask_add_pd(az, keep, az, az_i);
        du = _mm512_mask_add_pd(du, keep, du, du_i);
        // f64::max/min skip a NaN operand; vmaxpd/vminpd return their second.
        signal = _mm512_mask_max_pd(signal, keep, v_sig, signal);
        let timestep_j = load(keep, &c.timestep, t);
        shortest = _mm512_mask_min_pd(shortest, keep, timestep_j, shortest);
        longest = _mm512_mask_max_pd(longest, keep, timestep_j, longest);
        count += u64::from(keep.count_ones());
        // The partners' sums.
        add_to(keep, sums.ax, t, ax_j);
        add_to(keep, sums.ay, t, ay_j);
        add_to(keep, sums.az, t, az_j);
        add_to(keep, sums.energy_rate, t, du_j);
        let old = _mm512_maskz_loadu_pd(keep, sums.signal_velocity.add(t));
        _mm512_mask_storeu_pd(sums.signal_velocity.add(t), keep, _mm512_max_pd(v_sig, old));
        let old = _mm512_maskz_loadu_pd(keep, sums.shortest.add(t));
        _mm512_mask_storeu_pd(sums.shortest.add(t), keep, _mm512_min_pd(timestep_i, old));
        let old = _mm512_maskz_loadu_pd(keep, sums.longest.add(t));
        _mm512_mask_storeu_pd(sums.longest.add(t), keep, _mm512_max_pd(timestep_i, old));
        let pairs = sums.pairs.add(t) as *mut i64;
        let old = _mm512_maskz_loadu_epi64(keep, pairs);
        _mm512_mask_storeu_epi64(pairs, keep, _mm512_add_epi64(old, _mm512_set1_epi64(1)));
        t += 8;
    }
    SlotSums {
        acceleration: DVec3::new(_mm512_reduce_add_pd(ax), _mm512_reduce_add_pd(ay), _mm512_reduce_add_pd(az)),
        energy_rate: _mm512_reduce_add_pd(du),
        signal_velocity: _mm512_reduce_max_pd(signal),
        shortest: _mm512_reduce_min_pd(shortest),
        longest: _mm512_reduce_max_pd(longest),
        pairs: count,
    }
}
