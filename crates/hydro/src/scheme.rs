//! The SPH solver, generic over the kernel and the pair formula of the scheme.

use crate::density::{self, DensityParams};
use crate::pairs::CellPairs;
use crate::{Eos, Viscosity};
use glam::DVec3;
use rayon::prelude::*;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use treesph_core::{
    positive, CoreError, Counter, Domain, FieldError, GasFields, HydroInput, HydroScheme, Module, Targets, WorkLog,
};
use treesph_kernels::softening::potential_derivative_wrt_support;
use treesph_kernels::{with_kernel, InDimensions, Kernel, KernelKind};
use treesph_octree::{Octree, ReusedTree, SharedCandidates, TreeConfig, TreeUpdate};

/// Which SPH scheme.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
pub enum SchemeKind {
    /// Grad-h density–energy SPH (Springel & Hernquist 2002; Price 2012 eqs. 35–36), derived from
    /// the discrete Lagrangian: conserves energy exactly with a global step.
    #[default]
    #[serde(rename = "grad-h")]
    GradH,
    /// The seed's classic TreeSPH (Hernquist & Katz 1989): symmetric `h_ij = (h_i + h_j)/2`, no
    /// grad-h terms. Conserves momentum exactly, energy only to the accuracy of `h` variations.
    #[serde(rename = "classic")]
    Classic,
}

impl SchemeKind {
    /// Scene-file name.
    pub fn name(self) -> &'static str {
        match self {
            SchemeKind::GradH => "grad-h",
            SchemeKind::Classic => "classic",
        }
    }
}

/// Everything an SPH scheme needs to know: the scene's `hydro` block, defined once here.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SphParams {
    /// SPH flavour: grad-h (derived from the discrete Lagrangian) or classic TreeSPH.
    #[serde(default)]
    pub scheme: SchemeKind,
    /// Smoothing kernel (h is its support radius).
    #[serde(default)]
    pub kernel: KernelKind,
    /// Neighbour number N_ngb = V_d h^d rho / m (V_3 = 4 pi/3); absent: the kernel's design
    /// value (cubic 64, quintic 128, Wendland C2 100, C4 200, C6 300), in 1D and 2D the same
    /// support in particle spacings.
    #[serde(default)]
    pub neighbours: Option<f64>,
    /// Equation of state.
    pub eos: Eos,
    /// Artificial viscosity and conduction.
    #[serde(default)]
    pub viscosity: Viscosity,
    /// Upper bound on h (a length); a particle that cannot reach N_ngb within it takes the cap.
    /// Absent: no bound.
    #[serde(default)]
    pub max_smoothing_length: Option<f64>,
    /// Relative tolerance |dh|/h of the smoothing-length iteration.
    #[serde(default = "default_h_tolerance")]
    pub h_tolerance: f64,
    /// Space dimensions (3; 1 or 2 for planar test problems, whose particles must then have
    /// y = z = 0, or z = 0).
    #[serde(default = "default_dimensions")]
    pub dimensions: i32,
    /// Leaf size of the neighbour tree.
    #[serde(default = "default_leaf_size")]
    pub leaf_size: usize,
    /// Courant factor C in dt = 2 C h / v_sig (GADGET-2 CourantFac with h the support radius).
    #[serde(default = "default_courant")]
    pub courant: f64,
    /// C_a in the acceleration step dt = C_a sqrt(h / (2 |a|)) (Phantom's C_force).
    #[serde(default = "default_acceleration_factor")]
    pub acceleration_factor: f64,
    /// C_u in the heating step dt = C_u u / (du/dt) for gas whose internal energy grows: no
    /// step may raise u by more than about this fraction. Absent: no such step. It matters with
    /// individual time steps, where gas about to be shocked otherwise heats over a long step of
    /// its own (the Evrard collapse: 0.1 brings the energy error of individual steps to the
    /// global step's). Gas starting cold (u ≈ 0) that is shocked would get very short steps.
    #[serde(default)]
    pub heating_factor: Option<f64>,
    /// Whether a force loop with every particle a target (each step of a global-step run, and
    /// the sync points where every bin closes) visits each pair once, in cells whose pairs run
    /// in a fixed order (bit-identical on any number of threads), instead of gathering from
    /// both sides: 0.8–0.9× the force loop's time on the 10⁴ Evrard sphere, 0.98× on SWIFT's
    /// random 10⁵ one (README, "Pairs once"). The two differ in the
    /// rounding of the sums' order; off, a target's forces are the same bits whichever other
    /// particles are targets.
    #[serde(default = "default_pairs_once")]
    pub pairs_once: bool,
    /// The gravitational constant G when self-gravity softens gas by its smoothing length
    /// (the gravity block's `adaptive_softening`, which the driver copies here; not a field of
    /// the hydro block): the force loop then adds Price & Monaghan's (2007) correction for the
    /// softening's change with h. `None`: no correction.
    #[serde(skip)]
    pub adaptive_softening_gravity: Option<f64>,
}

fn default_pairs_once() -> bool {
    true
}
fn default_h_tolerance() -> f64 {
    1e-6
}
fn default_dimensions() -> i32 {
    3
}
/// 16: the SPH loops scan a leaf's particles without a branch and test each node's box with
/// one, so larger leaves than a branching scan would want pay; the walks enumerate candidates
/// in slot (Morton) order whatever the leaf size, so results do not depend on it. Measured on
/// the Evrard sphere to t = 1 (10⁴ particles, 2 threads; density / force loop): leaves of 4
/// 2.02 / 1.92 s, 8 1.71 / 1.69 s, 16 1.49 / 1.56 s, 24 1.42 / 1.56 s, 32 1.41 / 1.60 s, 48
/// 1.40 / 1.72 s; on 10⁵ particles to t = 0.1, 8: 1.74 / 1.46 s, 16: 1.56 / 1.35 s.
fn default_leaf_size() -> usize {
    16
}
fn default_courant() -> f64 {
    HydroTimestep::default().courant
}
fn default_acceleration_factor() -> f64 {
    HydroTimestep::default().acceleration_factor
}

impl SphParams {
    /// Defaults for a kernel: its design neighbour number, γ = 5/3, α = 1 with Balsara.
    pub fn for_kernel(kernel: KernelKind) -> Self {
        Self {
            scheme: SchemeKind::GradH,
            kernel,
            neighbours: None,
            eos: Eos::IdealGas { gamma: 5.0 / 3.0 },
            viscosity: Viscosity::default(),
            max_smoothing_length: None,
            h_tolerance: default_h_tolerance(),
            dimensions: 3,
            leaf_size: default_leaf_size(),
            courant: default_courant(),
            acceleration_factor: default_acceleration_factor(),
            heating_factor: None,
            pairs_once: default_pairs_once(),
            adaptive_softening_gravity: None,
        }
    }

    /// The neighbour number: as given, or the kernel's design value in these dimensions.
    pub fn neighbour_number(&self) -> f64 {
        self.neighbours.unwrap_or_else(|| {
            // The 3D default's support in particle spacings, in `dimensions` dimensions.
            treesph_kernels::equivalent_neighbours(self.kernel.default_neighbours(), self.dimensions)
        })
    }

    /// Controls of the smoothing-length iteration.
    pub fn density(&self) -> DensityParams {
        DensityParams {
            neighbours: self.neighbour_number(),
            tolerance: self.h_tolerance,
            max_smoothing_length: self.max_smoothing_length.unwrap_or(f64::INFINITY),
            ..Default::default()
        }
    }

    /// The timestep criteria.
    pub fn timestep(&self) -> HydroTimestep {
        HydroTimestep {
            courant: self.courant,
            acceleration_factor: self.acceleration_factor,
            heating_factor: self.heating_factor,
        }
    }

    /// Checks every parameter; the error names the field (relative to the hydro block).
    pub fn validate(&self) -> Result<(), FieldError> {
        if let Some(n) = self.neighbours {
            if !(n.is_finite() && n >= 1.0) {
                return Err(FieldError::new("neighbours", format!("must be at least 1, got {n}")));
            }
        }
        if !(self.h_tolerance.is_finite() && self.h_tolerance > 0.0 && self.h_tolerance < 0.1) {
            return Err(FieldError::new("h_tolerance", format!("must be in (0, 0.1), got {}", self.h_tolerance)));
        }
        if let Some(m) = self.max_smoothing_length {
            positive("max_smoothing_length", m)?;
        }
        self.eos.validate().map_err(|e| e.within("eos"))?;
        self.viscosity.validate().map_err(|e| e.within("viscosity"))?;
        if !(1..=3).contains(&self.dimensions) {
            return Err(FieldError::new("dimensions", format!("must be 1, 2 or 3, got {}", self.dimensions)));
        }
        if self.leaf_size == 0 {
            return Err(FieldError::new("leaf_size", "must be at least 1"));
        }
        positive("courant", self.courant)?;
        if self.adaptive_softening_gravity.is_some() && (self.scheme != SchemeKind::GradH || self.dimensions != 3) {
            return Err(FieldError::new(
                "scheme",
                "adaptive gravitational softening (its correction term needs the grad-h factors) needs the grad-h scheme in three dimensions",
            ));
        }
        if let Some(c) = self.heating_factor {
            positive("heating_factor", c)?;
            if !self.eos.evolves_internal_energy() {
                return Err(FieldError::new(
                    "heating_factor",
                    "limits the growth of the internal energy, which this equation of state does not evolve",
                ));
            }
        }
        positive("acceleration_factor", self.acceleration_factor)
    }
}

/// The hydro timestep criteria, per gas particle `i`:
///
/// * Courant: `Δt = 2 C h_i / v_sig,i` with `v_sig,i = max_j (c_i + c_j − 3 w_ij)` (GADGET-2's
///   `CourantFac` form with `h` the support radius; for gas at rest `Δt = C h / c`);
/// * acceleration: `Δt = C_a √(h_i / (2|a_i|))` with the total acceleration (Phantom's force
///   criterion, Price et al. 2018 eq. 72, whose smoothing length is `h/2`). It binds where a
///   strong pressure gradient acts on cold gas that the Courant step alone lets move too far,
///   as ahead of a blast wave;
/// * heating (optional): `Δt = C_u u_i / (du_i/dt)` where `du_i/dt > 0`, the fractional
///   change of the internal energy per step that codes with radiative cooling bound for their
///   cooling (here the adiabatic heating: compression and viscosity). Cooling by expansion is
///   left to the Courant step (bounding it too changed nothing measurable on the Evrard
///   collapse, `validation/timesteps/README.md`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HydroTimestep {
    /// Courant factor `C` (GADGET-2 `CourantFac`; 0.15 typical).
    pub courant: f64,
    /// `C_a` (Phantom `C_force`; 0.25).
    pub acceleration_factor: f64,
    /// `C_u` of the heating step, if any.
    pub heating_factor: Option<f64>,
}

impl Default for HydroTimestep {
    fn default() -> Self {
        Self { courant: 0.15, acceleration_factor: 0.25, heating_factor: None }
    }
}

impl HydroTimestep {
    /// The step gas particle `i` may take.
    #[inline]
    pub fn particle_timestep(&self, gas: &GasFields, acceleration: DVec3, i: usize, mut dt: f64) -> f64 {
        let h = gas.smoothing_length[i];
        let v_sig = gas.max_signal_velocity[i];
        if v_sig > 0.0 {
            dt = dt.min(2.0 * self.courant * h / v_sig);
        }
        let a = acceleration.length();
        if a > 0.0 {
            dt = dt.min(self.acceleration_factor * (0.5 * h / a).sqrt());
        }
        if let Some(c) = self.heating_factor {
            let rate = gas.internal_energy_rate[i];
            if rate > 0.0 {
                dt = dt.min(c * gas.internal_energy[i] / rate);
            }
        }
        dt
    }
}

/// Per-particle inputs of the force loop, packed so a neighbour costs one or two cache lines.
#[derive(Debug, Clone, Copy, Default)]
pub struct ForceInput {
    /// Velocity.
    pub velocity: DVec3,
    /// Mass.
    pub mass: f64,
    /// Smoothing length.
    pub smoothing_length: f64,
    /// `1 / smoothing_length`.
    pub inv_smoothing_length: f64,
    /// Density.
    pub density: f64,
    /// `f P / ρ²` for grad-h, `P / ρ²` for classic.
    pub pressure_term: f64,
    /// Sound speed.
    pub sound_speed: f64,
    /// Π multiplier: the Balsara factor times α_i / α (1 with constant α and no Balsara).
    pub viscosity_multiplier: f64,
    /// Specific internal energy (for conduction).
    pub internal_energy: f64,
    /// Pressure (for the conduction signal speed).
    pub pressure: f64,
    /// `½ G ζ / Ω` of adaptive softening (0 without it): the correction force enters like the
    /// grad-h pressure term, with the opposite sign of a pressure (Price & Monaghan 2007).
    pub softening_correction: f64,
    /// Current time step (individual steps; ∞ when steps are global), for the limiter.
    pub timestep: f64,
}

/// The pair formula of a scheme's momentum and energy equations.
///
/// `pair` returns the contribution of neighbour `j` to `dv_i/dt` and `du_i/dt`, and the pair's
/// signal velocity. `dx = r_i − r_j`, `r = |dx| > 0`.
pub trait PairForce: Copy + Send + Sync + 'static {
    /// Scheme name.
    const NAME: &'static str;
    /// Whether the scheme uses the grad-h factor `f_i` in its pressure term.
    const GRAD_H: bool;
    /// Contribution of `j` to particle `i`.
    fn pair<K: Kernel>(
        kernel: &K,
        viscosity: &Viscosity,
        i: &ForceInput,
        j: &ForceInput,
        dx: DVec3,
        r: f64,
        inv_r: f64,
    ) -> (DVec3, f64, f64);

    /// The pair's contributions to both particles, `(dv_i/dt, du_i/dt, dv_j/dt, du_j/dt,
    /// v_sig)`: bit for bit `pair(i, j, dx)` and `pair(j, i, −dx)`, for the loop that visits
    /// each pair once. A scheme may compute the terms the two share once (every IEEE operation
    /// they share is symmetric in i and j, or an exact negation).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn pair_both<K: Kernel>(
        kernel: &K,
        viscosity: &Viscosity,
        i: &ForceInput,
        j: &ForceInput,
        dx: DVec3,
        r: f64,
        inv_r: f64,
    ) -> (DVec3, f64, DVec3, f64, f64) {
        let (a_i, du_i, v_sig) = Self::pair(kernel, viscosity, i, j, dx, r, inv_r);
        let (a_j, du_j, _) = Self::pair(kernel, viscosity, j, i, -dx, r, inv_r);
        (a_i, du_i, a_j, du_j, v_sig)
    }
}

/// `w_ij = v_ij · r̂_ij` and the viscosity of the pair.
#[inline(always)]
fn approach<'a>(
    viscosity: &Viscosity,
    i: &'a ForceInput,
    j: &'a ForceInput,
    dx: DVec3,
    inv_r: f64,
) -> (DVec3, f64, f64) {
    let v_ij = i.velocity - j.velocity;
    let w = v_ij.dot(dx) * inv_r;
    let multiplier = 0.5 * (i.viscosity_multiplier + j.viscosity_multiplier);
    let (pi_ij, v_sig) = viscosity.pair(w, i.sound_speed, j.sound_speed, i.density, j.density, multiplier);
    (v_ij, pi_ij, v_sig)
}

/// Grad-h SPH pair terms (Springel & Hernquist 2002 eqs. 7, 9; Springel 2005 eq. 14):
///
/// `dv_i/dt = −Σ_j m_j [f_i P_i/ρ_i² ∇_i W_ij(h_i) + f_j P_j/ρ_j² ∇_i W_ij(h_j) + Π_ij ∇_i W̄_ij]`
///
/// `du_i/dt = f_i P_i/ρ_i² Σ_j m_j v_ij·∇_i W_ij(h_i) + ½ Σ_j m_j Π_ij v_ij·∇_i W̄_ij`
/// `+ Σ_j m_j α_u v_u (u_i − u_j)/ρ̄_ij dW̄_ij/dr` (conduction, Price 2008 eq. 28)
#[derive(Debug, Clone, Copy, Default)]
pub struct GradH;

impl PairForce for GradH {
    const NAME: &'static str = "grad-h";
    const GRAD_H: bool = true;
    #[inline(always)]
    fn pair<K: Kernel>(
        kernel: &K,
        viscosity: &Viscosity,
        i: &ForceInput,
        j: &ForceInput,
        dx: DVec3,
        r: f64,
        inv_r: f64,
    ) -> (DVec3, f64, f64) {
        let t = GradHTerms::of(kernel, viscosity, i, j, dx, r, inv_r);
        let acc = -j.mass * t.bracket * dx;
        let du = j.mass * ((i.pressure_term * t.g_i + 0.5 * t.pi_ij * t.g_mean) * t.vdx + t.conduction * t.g_mean * r);
        (acc, du, t.v_sig)
    }

    #[inline(always)]
    fn pair_both<K: Kernel>(
        kernel: &K,
        viscosity: &Viscosity,
        i: &ForceInput,
        j: &ForceInput,
        dx: DVec3,
        r: f64,
        inv_r: f64,
    ) -> (DVec3, f64, DVec3, f64, f64) {
        // `pair` from both sides with what they share computed once. Seen from j, v_ji = −v_ij
        // and −dx make the same w and v·dx (products of two negations), the viscosity and
        // signal speed take their arguments in sums that commute, the bracket of the
        // acceleration is the same two-term sum, and the conduction factor is exactly negated:
        // the results are `pair(j, i, −dx)`'s bits (checked by a test).
        let t = GradHTerms::of(kernel, viscosity, i, j, dx, r, inv_r);
        let acc_i = -j.mass * t.bracket * dx;
        let acc_j = -i.mass * t.bracket * -dx;
        let du_i =
            j.mass * ((i.pressure_term * t.g_i + 0.5 * t.pi_ij * t.g_mean) * t.vdx + t.conduction * t.g_mean * r);
        // `pair(j, i, −dx)`'s conduction factor is −conduction; 0 − x rather than −x gives +0
        // where conduction is off, as that call returns.
        let conduction_j = 0.0 - t.conduction;
        let du_j =
            i.mass * ((j.pressure_term * t.g_j + 0.5 * t.pi_ij * t.g_mean) * t.vdx + conduction_j * t.g_mean * r);
        (acc_i, du_i, acc_j, du_j, t.v_sig)
    }
}

/// What the grad-h pair terms of i and of j share, computed once per pair.
struct GradHTerms {
    g_i: f64,
    g_j: f64,
    g_mean: f64,
    pi_ij: f64,
    v_sig: f64,
    /// `v_ij · dx`.
    vdx: f64,
    /// `(f_i P_i/ρ_i² + ζ_i) g_i + (f_j P_j/ρ_j² + ζ_j) g_j + Π_ij ḡ`: the acceleration's bracket.
    bracket: f64,
    /// The conduction factor seen from i.
    conduction: f64,
}

impl GradHTerms {
    #[inline(always)]
    fn of<K: Kernel>(
        kernel: &K,
        viscosity: &Viscosity,
        i: &ForceInput,
        j: &ForceInput,
        dx: DVec3,
        r: f64,
        inv_r: f64,
    ) -> Self {
        let g_i = kernel.gradient_factor_inv(r, inv_r, i.inv_smoothing_length);
        let g_j = kernel.gradient_factor_inv(r, inv_r, j.inv_smoothing_length);
        let (v_ij, pi_ij, v_sig) = approach(viscosity, i, j, dx, inv_r);
        let g_mean = 0.5 * (g_i + g_j);
        let vdx = v_ij.dot(dx);
        // Adaptive softening's correction force (Price & Monaghan 2007) has the form of the
        // grad-h pressure term and does no thermal work, so it enters the acceleration only.
        let bracket = (i.pressure_term + i.softening_correction) * g_i
            + (j.pressure_term + j.softening_correction) * g_j
            + pi_ij * g_mean;
        let conduction = viscosity.conduction_factor(
            i.internal_energy,
            j.internal_energy,
            i.pressure,
            j.pressure,
            i.density,
            j.density,
            vdx * inv_r,
        );
        Self { g_i, g_j, g_mean, pi_ij, v_sig, vdx, bracket, conduction }
    }
}

/// Classic TreeSPH pair terms (Hernquist & Katz 1989, eqs. 2.18 and 2.22 with h_ij = ½(h_i + h_j)):
///
/// `dv_i/dt = −Σ_j m_j (P_i/ρ_i² + P_j/ρ_j² + Π_ij) ∇_i W(r_ij, h_ij)`
///
/// `du_i/dt = Σ_j m_j (P_i/ρ_i² + ½ Π_ij) v_ij·∇_i W(r_ij, h_ij)` (+ conduction as [`GradH`])
#[derive(Debug, Clone, Copy, Default)]
pub struct Classic;

impl PairForce for Classic {
    const NAME: &'static str = "classic";
    const GRAD_H: bool = false;
    #[inline(always)]
    fn pair<K: Kernel>(
        kernel: &K,
        viscosity: &Viscosity,
        i: &ForceInput,
        j: &ForceInput,
        dx: DVec3,
        r: f64,
        inv_r: f64,
    ) -> (DVec3, f64, f64) {
        let h_ij = 0.5 * (i.smoothing_length + j.smoothing_length);
        let g = kernel.gradient_factor_inv(r, inv_r, 1.0 / h_ij);
        let (v_ij, pi_ij, v_sig) = approach(viscosity, i, j, dx, inv_r);
        let acc = -j.mass * (i.pressure_term + j.pressure_term + pi_ij) * g * dx;
        let conduction = viscosity.conduction_factor(
            i.internal_energy,
            j.internal_energy,
            i.pressure,
            j.pressure,
            i.density,
            j.density,
            v_ij.dot(dx) * inv_r,
        );
        let du = j.mass * ((i.pressure_term + 0.5 * pi_ij) * v_ij.dot(dx) + conduction * g * r);
        (acc, du, v_sig)
    }
}

/// An SPH scheme: kernel `K`, pair formula `F`. Implements [`HydroScheme`].
#[derive(Debug, Clone)]
pub struct Sph<K: Kernel, F: PairForce> {
    /// Parameters.
    pub params: SphParams,
    kernel: K,
    _formula: F,
    force_inputs: Vec<ForceInput>,
    /// The neighbour tree of the last `compute` (with its smoothing lengths): reused by the
    /// timestep limiter at the same sync point, and refit at the next `compute` until the
    /// rebuild fraction is reached ([`HydroScheme::set_tree_rebuild_fraction`]).
    tree: ReusedTree,
}

impl<K: Kernel, F: PairForce + Default> Sph<K, F> {
    /// A solver with kernel `kernel` (whose kind must match `params.kernel`).
    pub fn new(kernel: K, params: SphParams) -> Self {
        Self { params, kernel, _formula: F::default(), force_inputs: Vec::new(), tree: ReusedTree::new(0.0) }
    }
}

/// Builds the scheme and kernel named in `params` (one generic instantiation per kernel,
/// chosen here, once).
pub fn make_scheme(params: SphParams) -> Box<dyn HydroScheme> {
    with_kernel!(params.kernel, |k| match (params.scheme, params.dimensions) {
        (SchemeKind::GradH, 3) => Box::new(Sph::<_, GradH>::new(k, params)) as Box<dyn HydroScheme>,
        (SchemeKind::Classic, 3) => Box::new(Sph::<_, Classic>::new(k, params)) as Box<dyn HydroScheme>,
        (SchemeKind::GradH, d) => Box::new(Sph::<_, GradH>::new(InDimensions::new(k, d), params)),
        (SchemeKind::Classic, d) => Box::new(Sph::<_, Classic>::new(InDimensions::new(k, d), params)),
    })
}

/// Per-target output of the force loop: acceleration, du/dt, the largest signal velocity, the
/// shortest and longest neighbour step, and the pair count.
pub(crate) type ForceOutput = (DVec3, f64, f64, (f64, f64), u64);

/// Per-particle output of the density loop.
#[derive(Debug, Clone, Copy)]
struct DensityOutput {
    smoothing_length: f64,
    density: f64,
    grad_h_factor: f64,
    divergence: f64,
    curl: f64,
    neighbour_count: u32,
    walks: u32,
    /// `Σ_j m_j ∂φ(r_ij, h_i)/∂h_i` (without G) for adaptive softening's ζ_i; 0 without it.
    softening_sum: f64,
}

/// Most targets per shared neighbour walk of the force loop: consecutive targets (the driver
/// keeps particles in Morton order, so these are neighbours in space) walk the internal nodes
/// once and each tests the collected leaves (GADGET-4 and SWIFT walk per group as well). 16
/// with the box rule of [`WalkGroups`] was the fastest of 8, 16, 32 and 64 on the Evrard run.
/// The density loop groups its targets the same way since its gathers scan the group's
/// leaves with vector instructions (`Octree::for_each_within_shared_scan`); before that, with
/// each target testing the collected leaves one by one, the shared walk measured neutral to
/// 7 % slower there (README, hot loops). On the SPH loops' benchmark at 10⁵ the box rule ends
/// most groups before 16 (8.5 targets per group on average), and 8 or 32 measured the same
/// within its noise (69–79 ms).
const SHARED_WALK_GROUP: usize = 16;

/// The targets cut into groups for shared walks, each with its first target's position in the
/// target list, the box of its points and its largest smoothing length. A group takes up to
/// [`SHARED_WALK_GROUP`] consecutive targets and ends early where the next target would stretch
/// its box beyond its reach (a jump along the Morton curve, or a sparse active set): a wider
/// group makes each target test more leaves than its own walk would save. O(targets), so that
/// a sync point with few active particles pays for those only. Every target lies in its group's
/// box with a smoothing length within its reach, so the group's shared walk answers all of them.
struct WalkGroups {
    groups: Vec<WalkGroup>,
}

#[derive(Debug, Clone, Copy)]
struct WalkGroup {
    first: usize,
    lower: DVec3,
    upper: DVec3,
    reach: f64,
}

impl WalkGroups {
    fn new(count: usize, query: impl Fn(usize) -> (DVec3, f64)) -> Self {
        let mut groups: Vec<WalkGroup> = Vec::new();
        for k in 0..count {
            let (point, radius) = query(k);
            if let Some(g) = groups.last_mut() {
                let (lower, upper, reach) = (g.lower.min(point), g.upper.max(point), g.reach.max(radius));
                if k - g.first < SHARED_WALK_GROUP && (upper - lower).max_element() <= reach {
                    (g.lower, g.upper, g.reach) = (lower, upper, reach);
                    continue;
                }
            }
            groups.push(WalkGroup { first: k, lower: point, upper: point, reach: radius });
        }
        Self { groups }
    }

    /// `outputs` (one per target) cut into one slice per group.
    fn split<'a, T>(&self, mut outputs: &'a mut [T]) -> Vec<(WalkGroup, &'a mut [T])> {
        let mut slices = Vec::with_capacity(self.groups.len());
        for (k, g) in self.groups.iter().enumerate() {
            let end = self.groups.get(k + 1).map_or(g.first + outputs.len(), |next| next.first);
            let (group, rest) = std::mem::take(&mut outputs).split_at_mut(end - g.first);
            slices.push((*g, group));
            outputs = rest;
        }
        slices
    }
}

impl<K: Kernel, F: PairForce> Sph<K, F> {
    fn density_loop(
        &self,
        tree: &Octree,
        input: &HydroInput<'_>,
        gas: &GasFields,
        targets: Targets<'_>,
    ) -> Result<(Vec<DensityOutput>, usize), CoreError> {
        let kernel = self.kernel;
        let params = self.params.density();
        let softening_correction = self.params.adaptive_softening_gravity.is_some();
        // One walk per group of nearby targets: its leaves cover each target's first gather,
        // which scans them (`density::solve`); a gather that outgrows them walks on its own.
        let count = targets.len(input.positions.len());
        let groups = WalkGroups::new(count, |k| {
            let i = targets.get(k);
            (input.positions[i], density::first_gather_radius(&params, gas.smoothing_length[i]))
        });
        let mut results: Vec<Option<Result<DensityOutput, CoreError>>> = vec![None; count];
        groups.split(&mut results).into_par_iter().for_each_init(
            density::SolveScratch::new,
            |scratch, (group, outs)| {
                tree.collect_shared_gather(input.domain, group.lower, group.upper, group.reach, &mut scratch.shared);
                for (out, k) in outs.iter_mut().zip(group.first..) {
                    *out = Some(treesph_core::cpu::widest(
                        #[inline(always)]
                        || {
                            let i = targets.get(k);
                            let sol = density::solve(
                                &kernel,
                                &params,
                                tree,
                                input.domain,
                                input.masses,
                                i,
                                input.positions[i],
                                gas.smoothing_length[i],
                                scratch,
                            )?;
                            let cache = &scratch.cache;
                            let h = sol.smoothing_length;
                            let rho = sol.density;
                            // Pairwise velocity derivatives (Price 2012 eqs. 79 and 101):
                            // ∇·v_i = −(1/Ω_i ρ_i) Σ m_j v_ij·∇W_ij,  ∇×v_i = (1/Ω_i ρ_i) Σ m_j v_ij×∇W_ij.
                            let (div, curl) =
                                density::velocity_derivatives(&kernel, cache, h, input.velocities[i], input.velocities);
                            let h2 = h * h;
                            // f_i = [1 + (h/dρ) ∂ρ/∂h]⁻¹ (Springel & Hernquist 2002 eq. 8; d = 3). The
                            // grad-h term exists because h follows ρ; where it does not, f = 1, as
                            // GADGET-4's density loop sets it: when h is held at the cap, and when the
                            // bracket falls below 0.2 (a particle nearly alone in its kernel, where
                            // ∂ρ/∂h ≈ −dρ/h and the factor would blow up). The same f_i enters the
                            // momentum and energy equations, so the energy identity holds either way.
                            // Adaptive softening: Σ_j m_j ∂φ(r_ij, h_i)/∂h_i over the particles inside
                            // h_i (beyond it φ does not depend on h_i), self excluded as in the
                            // potential energy (Price & Monaghan 2007, ζ_i without ∂h/∂ρ).
                            let mut softening_sum = 0.0;
                            if softening_correction {
                                for nb in cache.iter().filter(|nb| nb.distance2 < h2 && nb.distance2 > 0.0) {
                                    softening_sum += potential_derivative_wrt_support(nb.mass, nb.distance2, h);
                                }
                            }
                            let d = kernel.dimensions() as f64;
                            let bracket = 1.0 + h / (d * rho) * sol.density_derivative;
                            let omega = if F::GRAD_H && !sol.capped && bracket >= 0.2 { bracket } else { 1.0 };
                            Ok(DensityOutput {
                                smoothing_length: h,
                                density: rho,
                                grad_h_factor: 1.0 / omega,
                                // The same Ω corrects the velocity derivatives (Price 2012 eq. 101):
                                // with it ∇·v is the continuity equation's −(1/ρ) dρ/dt of the density
                                // sum with h following ρ, which the drift predicts ρ and h with.
                                divergence: div / (omega * rho),
                                curl: curl.length() / (omega * rho),
                                neighbour_count: sol.neighbour_count,
                                walks: sol.walks,
                                softening_sum,
                            })
                        },
                    ));
                }
            },
        );
        // The first failure in target order (whatever the thread count).
        let outputs = results
            .into_iter()
            .map(|r| r.expect("every target of every group is solved"))
            .collect::<Result<Vec<_>, _>>()?;
        Ok((outputs, groups.groups.len()))
    }
}

impl<K: Kernel, F: PairForce> Sph<K, F> {
    /// The density loop for `density_targets`, the force loop for `targets` (a subset), with
    /// `between` called once between the loops, whatever happens (it may be a collective over
    /// ranks).
    fn compute_split_between(
        &mut self,
        input: HydroInput<'_>,
        gas: &mut GasFields,
        density_targets: Targets<'_>,
        targets: Targets<'_>,
        work: &mut WorkLog,
        between: &mut dyn FnMut(&mut GasFields) -> Result<(), CoreError>,
    ) -> Result<(), CoreError> {
        let mut called = false;
        let result = self.split_loops(input, gas, density_targets, targets, work, &mut |gas| {
            called = true;
            between(gas)
        });
        if !called {
            between(gas)?;
        }
        result
    }

    /// The loops of [`Sph::compute_split_between`]; returns early (without calling
    /// `between`) when there is nothing to compute or the density loop fails.
    fn split_loops(
        &mut self,
        input: HydroInput<'_>,
        gas: &mut GasFields,
        density_targets: Targets<'_>,
        targets: Targets<'_>,
        work: &mut WorkLog,
        between: &mut dyn FnMut(&mut GasFields) -> Result<(), CoreError>,
    ) -> Result<(), CoreError> {
        self.params.validate().map_err(|e| CoreError::from(e.within("hydro")))?;
        let n = input.positions.len();
        if gas.len() != n || input.velocities.len() != n || input.masses.len() != n {
            return Err(CoreError::InvalidInput(format!(
                "hydro input lengths differ: {} positions, {} velocities, {} masses, {} gas particles",
                n,
                input.velocities.len(),
                input.masses.len(),
                gas.len()
            )));
        }
        targets.validate(n)?;
        density_targets.validate(n)?;
        if n == 0 || density_targets.is_empty(n) {
            return Ok(());
        }
        if gas.softening_correction.len() != n {
            // Gas fields from a checkpoint of an older format.
            gas.softening_correction.resize(n, 0.0);
        }
        let config = TreeConfig { leaf_size: self.params.leaf_size, multipoles: false };
        let target_count = density_targets.len(n);
        let (mut tree, update) =
            work.time(Module::TreeBuild, |_| self.tree.acquire(input.positions, None, config, target_count))?;
        work.count(if update == TreeUpdate::Built { Counter::TreeBuilds } else { Counter::TreeRefits }, 1);

        // Density loop.
        let start = std::time::Instant::now();
        let (dens, group_walks) = self.density_loop(&tree, &input, gas, density_targets)?;
        let eos = self.params.eos;
        let viscosity = self.params.viscosity;
        // A walk per group, and the walks of solves whose cache outgrew the group's leaves.
        let mut walks = group_walks as u64;
        let mut pairs = 0u64;
        for (k, d) in dens.iter().enumerate() {
            let i = density_targets.get(k);
            gas.smoothing_length[i] = d.smoothing_length;
            gas.density[i] = d.density;
            gas.grad_h_factor[i] = d.grad_h_factor;
            // The last evaluation's ∇·v, for the viscosity switch's d(∇·v)/dt.
            let previous_divergence = std::mem::replace(&mut gas.velocity_divergence[i], d.divergence);
            gas.velocity_curl[i] = d.curl;
            gas.neighbour_count[i] = d.neighbour_count;
            let (p, c) = eos.pressure_and_sound_speed(d.density, gas.internal_energy[i]);
            gas.pressure[i] = p;
            gas.sound_speed[i] = c;
            gas.balsara[i] = viscosity.balsara_factor(d.divergence, d.curl, c, d.smoothing_length);
            gas.viscosity_alpha[i] = viscosity.particle_alpha(
                gas.viscosity_alpha[i],
                d.divergence,
                previous_divergence,
                gas.evaluation_interval[i],
                d.smoothing_length,
                c,
                gas.max_signal_velocity[i],
            );
            // ½ G ζ_i / Ω_i with ζ_i = (∂h/∂ρ) Σ_j m_j ∂φ_ij/∂h_i and ∂h/∂ρ = −h/(dρ) (h ∝ ρ^{−1/d}).
            gas.softening_correction[i] = self.params.adaptive_softening_gravity.map_or(0.0, |g| {
                let zeta = -d.smoothing_length / (self.kernel.dimensions() as f64 * d.density) * d.softening_sum;
                0.5 * g * zeta * d.grad_h_factor
            });
            walks += d.walks as u64;
            pairs += d.neighbour_count as u64;
        }
        work.add_time(Module::Density, start.elapsed());

        work.count(Counter::NeighbourSearches, walks);
        work.count(Counter::HydroPairs, pairs);
        between(gas)?;

        // Force loop: gather over the symmetric neighbour set r < max(h_i, h_j).
        let start = std::time::Instant::now();
        tree.set_smoothing_lengths(&gas.smoothing_length);
        self.force_inputs.clear();
        self.force_inputs.extend((0..n).map(|i| Self::force_input(&input, gas, viscosity, i)));
        let kernel = self.kernel;
        let inputs = &self.force_inputs;
        let domain: &Domain = input.domain;
        let query = |k: usize| {
            let i = targets.get(k);
            (input.positions[i], inputs[i].smoothing_length)
        };
        // Every particle a target (Targets are ascending and unique): each pair once.
        let (results, walks) = if self.params.pairs_once && targets.len(n) == n {
            let pairs = CellPairs::new(&tree, domain);
            let results = crate::pairs::force_sums::<K, F>(&kernel, &viscosity, &tree, domain, &pairs, inputs);
            // One walk per cell.
            (results, pairs.cell_count())
        } else {
            self.gather_force_loop(&tree, domain, input.positions, inputs, targets, query)
        };
        let evolve = eos.evolves_internal_energy();
        // The force loop's pairs alone (the density loop's were counted above).
        let mut pairs = 0u64;
        for (k, (a, du, v_sig, steps, count)) in results.into_iter().enumerate() {
            let i = targets.get(k);
            gas.acceleration[i] = a;
            gas.internal_energy_rate[i] = if evolve { du } else { 0.0 };
            gas.max_signal_velocity[i] = v_sig;
            gas.neighbour_timesteps[i] = steps;
            pairs += count;
        }
        work.add_time(Module::HydroForces, start.elapsed());
        // One walk per group (or per leaf): every target lies in its group's box within its reach.
        work.count(Counter::NeighbourSearches, walks as u64);
        work.count(Counter::HydroPairs, pairs);
        work.count(Counter::HydroForcePairs, pairs);
        self.tree.keep(tree);
        if let Some(k) = (0..targets.len(n)).position(|k| !gas.acceleration[targets.get(k)].is_finite()) {
            return Err(CoreError::NonFinite { field: "hydro acceleration", particle: targets.get(k) });
        }
        Ok(())
    }
}

impl<K: Kernel, F: PairForce> Sph<K, F> {
    /// Particle `i`'s inputs to the force loop, from the density loop's fields.
    pub(crate) fn force_input(input: &HydroInput<'_>, gas: &GasFields, viscosity: Viscosity, i: usize) -> ForceInput {
        ForceInput {
            velocity: input.velocities[i],
            mass: input.masses[i],
            smoothing_length: gas.smoothing_length[i],
            inv_smoothing_length: 1.0 / gas.smoothing_length[i],
            density: gas.density[i],
            pressure_term: if F::GRAD_H { gas.grad_h_factor[i] } else { 1.0 } * gas.pressure[i]
                / (gas.density[i] * gas.density[i]),
            sound_speed: gas.sound_speed[i],
            viscosity_multiplier: gas.balsara[i]
                * if viscosity.alpha > 0.0 { gas.viscosity_alpha[i] / viscosity.alpha } else { 0.0 },
            internal_energy: gas.internal_energy[i],
            pressure: gas.pressure[i],
            softening_correction: gas.softening_correction[i],
            timestep: input.timesteps.get(i).copied().unwrap_or(f64::INFINITY),
        }
    }
}

impl<K: Kernel, F: PairForce> Sph<K, F> {
    /// The gather force loop over `targets`: shared neighbour walks per group of consecutive
    /// targets, every pair evaluated from the target's side. Returns the outputs (in target
    /// order) and the number of walks.
    fn gather_force_loop(
        &self,
        tree: &Octree,
        domain: &Domain,
        positions: &[DVec3],
        inputs: &[ForceInput],
        targets: Targets<'_>,
        query: impl Fn(usize) -> (DVec3, f64),
    ) -> (Vec<ForceOutput>, usize) {
        let kernel = self.kernel;
        let viscosity = self.params.viscosity;
        let groups = WalkGroups::new(targets.len(positions.len()), query);
        let mut results = vec![ForceOutput::default(); targets.len(positions.len())];
        groups.split(&mut results).into_par_iter().for_each_init(
            || (Vec::<(u32, DVec3, f64)>::with_capacity(256), SharedCandidates::new(), Vec::<u32>::new()),
            |(neighbours, shared, slots), (group, results)| {
                treesph_core::cpu::widest(
                    #[inline(always)]
                    || {
                        tree.collect_shared_symmetric(domain, group.lower, group.upper, group.reach, shared);
                        for (out, k) in results.iter_mut().zip(group.first..) {
                            let i = targets.get(k);
                            let me = &inputs[i];
                            // The neighbours first, selected without a branch from the group's
                            // leaves (as the density gather does), then the pair sums over them in
                            // the walk's order.
                            neighbours.clear();
                            let (point, h) = (positions[i], me.smoothing_length);
                            let covered =
                                tree.for_each_symmetric_shared_scan(shared, domain, point, h, slots, |j, dx, r2| {
                                    neighbours.push((j as u32, dx, r2))
                                });
                            if !covered {
                                tree.for_each_symmetric(domain, point, h, |j, dx, r2| {
                                    if r2 > 0.0 {
                                        neighbours.push((j as u32, dx, r2))
                                    }
                                });
                            }
                            let mut acc = DVec3::ZERO;
                            let mut du = 0.0;
                            // A particle alone still has its own signal velocity 2c for the Courant step.
                            let mut v_sig_max = 2.0 * me.sound_speed;
                            let mut steps = (f64::INFINITY, 0.0f64);
                            for &(j, dx, r2) in neighbours.iter() {
                                let other = &inputs[j as usize];
                                // One square root and one division per pair; the kernel gradients take the
                                // reciprocals of r and of both smoothing lengths.
                                let r = r2.sqrt();
                                let (a, d, v_sig) = F::pair(&kernel, &viscosity, me, other, dx, r, 1.0 / r);
                                acc += a;
                                du += d;
                                v_sig_max = v_sig_max.max(v_sig);
                                steps = (steps.0.min(other.timestep), steps.1.max(other.timestep));
                            }
                            *out = (acc, du, v_sig_max, steps, neighbours.len() as u64);
                        }
                    },
                )
            },
        );

        (results, groups.groups.len())
    }
}

impl<K: Kernel, F: PairForce> HydroScheme for Sph<K, F> {
    fn name(&self) -> &str {
        F::NAME
    }

    fn evolves_internal_energy(&self) -> bool {
        self.params.eos.evolves_internal_energy()
    }

    fn set_tree_rebuild_fraction(&mut self, fraction: f64) {
        self.tree = ReusedTree::new(fraction);
    }

    fn particles_rearranged(&mut self) {
        self.tree.forget();
    }

    fn particles_removed(&mut self, new_index: &[u32]) {
        self.tree.remove_particles(new_index);
    }

    fn limit_timesteps(&self, gas: &GasFields, accelerations: &[DVec3], limits: &mut [f64]) {
        let criteria = self.params.timestep();
        for (i, (dt, a)) in limits.iter_mut().zip(accelerations).take(gas.len()).enumerate() {
            *dt = criteria.particle_timestep(gas, *a, i, *dt);
        }
    }

    fn compute(
        &mut self,
        input: HydroInput<'_>,
        gas: &mut GasFields,
        targets: Targets<'_>,
        work: &mut WorkLog,
    ) -> Result<(), CoreError> {
        self.compute_split_between(input, gas, targets, targets, work, &mut |_| Ok(()))
    }

    fn compute_with_density_targets(
        &mut self,
        input: HydroInput<'_>,
        gas: &mut GasFields,
        density_targets: Targets<'_>,
        targets: Targets<'_>,
        work: &mut WorkLog,
    ) -> Result<(), CoreError> {
        self.compute_split_between(input, gas, density_targets, targets, work, &mut |_| Ok(()))
    }

    fn compute_with_exchange(
        &mut self,
        input: HydroInput<'_>,
        gas: &mut GasFields,
        targets: Targets<'_>,
        work: &mut WorkLog,
        between: &mut dyn FnMut(&mut GasFields) -> Result<(), CoreError>,
    ) -> Result<(), CoreError> {
        self.compute_split_between(input, gas, targets, targets, work, between)
    }

    fn splits_loops(&self) -> bool {
        true
    }

    fn thermal_energy(&self, gas: &GasFields, masses: &[f64]) -> Option<f64> {
        let eos = self.params.eos;
        eos.compression_energy(1.0)?;
        Some(gas.density.iter().zip(masses).map(|(&rho, m)| m * eos.compression_energy(rho).unwrap_or(0.0)).sum())
    }

    fn drift(&self, gas: &mut GasFields, dt: f64) {
        // Continuity: dρ/dt = −ρ ∇·v, and h ∝ ρ^(−1/d) at fixed neighbour mass, so
        // dh/dt = (h/d) ∇·v (GADGET-4 `drift_particle` predicts both the same way). The
        // exponent is clamped at ±1 so that one long drift cannot change h or ρ by more than e.
        let d = self.kernel.dimensions() as f64;
        let eos = self.params.eos;
        let fields = gas
            .smoothing_length
            .par_iter_mut()
            .zip(gas.density.par_iter_mut())
            .zip(gas.pressure.par_iter_mut().zip(gas.sound_speed.par_iter_mut()))
            .zip(gas.velocity_divergence.par_iter().zip(gas.internal_energy.par_iter()));
        fields.for_each(|(((h, rho), (p, c)), (div, u))| {
            *h *= (div * dt / d).clamp(-1.0, 1.0).exp();
            if *rho > 0.0 {
                *rho *= (-div * dt).clamp(-1.0, 1.0).exp();
                (*p, *c) = eos.pressure_and_sound_speed(*rho, *u);
            }
        });
    }

    fn limit_neighbour_timesteps(
        &mut self,
        input: HydroInput<'_>,
        gas: &GasFields,
        active: Targets<'_>,
        steps: &mut [f64],
        requests: &mut Vec<(u32, f64)>,
    ) {
        let n = input.positions.len();
        if n == 0 || active.is_empty(n) {
            return;
        }
        // The last force loop saw the neighbours' steps (an active neighbour's before its new
        // one, which is at most twice as long): a particle needs a walk only where that cannot
        // settle both directions of the bound.
        let bounded = |i: usize, steps: &[f64]| {
            let (shortest_seen, longest_seen) = gas.neighbour_timesteps[i];
            let step = steps[i].min(4.0 * shortest_seen);
            (step, 4.0 * step < 2.0 * longest_seen)
        };
        // Every active particle's step bounded by what the force loop saw.
        let take_bounds = |steps: &mut [f64]| {
            for k in 0..active.len(n) {
                let i = active.get(k);
                steps[i] = bounded(i, steps).0;
            }
        };
        if !(0..active.len(n)).any(|k| bounded(active.get(k), steps).1) {
            take_bounds(steps);
            return;
        }
        // The last force loop's tree serves if the particles have not moved or been reordered
        // since (the limiter runs at the sync point of that force loop); otherwise rebuild.
        let current = self.tree.get().is_some_and(|tree| {
            tree.len() == n
                && tree.order().iter().zip(tree.slot_positions()).all(|(&k, x)| input.positions[k as usize] == *x)
        });
        if !current {
            let config = TreeConfig { leaf_size: self.params.leaf_size, multipoles: false };
            let Ok(mut tree) = Octree::build(input.positions, None, config) else {
                return;
            };
            tree.set_smoothing_lengths(&gas.smoothing_length);
            self.tree.replace(tree);
        }
        let Some(tree) = self.tree.get() else {
            return;
        };
        let before: &[f64] = steps;
        let domain = input.domain;
        // The particles that need a walk (in Morton order, as the active set is), walked in
        // groups of consecutive ones sharing the descent through the internal nodes, as the
        // force loop does: each makes exactly its own walk's calls, so the bounds are the same.
        // Each walker with its position in the active list and its bound before the walk.
        let walkers: Vec<(usize, f64)> = (0..active.len(n))
            .filter_map(|k| {
                let (step, walk) = bounded(active.get(k), before);
                walk.then_some((k, step))
            })
            .collect();
        let query = |w: usize| {
            let i = active.get(walkers[w].0);
            (input.positions[i], gas.smoothing_length[i])
        };
        let groups = WalkGroups::new(walkers.len(), query);
        let mut walked: Vec<(f64, Vec<(u32, f64)>)> = vec![(0.0, Vec::new()); walkers.len()];
        groups.split(&mut walked).into_par_iter().for_each_init(
            || (Vec::<u32>::with_capacity(256), SharedCandidates::new()),
            |(neighbours, shared), (group, results)| {
                treesph_core::cpu::widest(
                    #[inline(always)]
                    || {
                        tree.collect_shared_symmetric(domain, group.lower, group.upper, group.reach, shared);
                        for (out, w) in results.iter_mut().zip(group.first..) {
                            let (k, step) = walkers[w];
                            let i = active.get(k);
                            neighbours.clear();
                            let mut shortest = f64::INFINITY;
                            tree.for_each_symmetric_candidate_shared(
                                shared,
                                domain,
                                input.positions[i],
                                gas.smoothing_length[i],
                                |j, _, _, inside| {
                                    if inside && j != i {
                                        shortest = shortest.min(before[j]);
                                        neighbours.push(j as u32);
                                    }
                                },
                            );
                            let step = step.min(4.0 * shortest);
                            let bound = 4.0 * step;
                            let wake = neighbours
                                .iter()
                                .filter(|&&j| before[j as usize] > bound)
                                .map(|&j| (j, bound))
                                .collect();
                            *out = (step, wake);
                        }
                    },
                )
            },
        );
        // The particles that needed no walk take their bound; the walkers' results follow, in
        // active-list order as before.
        take_bounds(steps);
        for ((step, wake), &(k, _)) in walked.into_iter().zip(&walkers) {
            steps[active.get(k)] = step;
            requests.extend(wake);
        }
    }
}
