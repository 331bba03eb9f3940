//! # treesph-kernels
//!
//! Owns the SPH smoothing kernels and nothing else: no particles, no vectors, no neighbour
//! search. Every function is a scalar function of the separation `r` and the smoothing length
//! `h` (one, [`Kernel::shape_and_derivative_avx512`], takes eight of them in a vector register
//! for the AVX-512 loops, with the scalar bits), so this crate depends on nothing and can be
//! tested in isolation.
//!
//! ## The one convention: `h` is the kernel support radius
//!
//! Throughout treesph, `h` (called `smoothing_length` in particle data) is the radius beyond
//! which the kernel vanishes: `W(r, h) = 0` for `r ≥ h`. This is the convention of GADGET and of
//! the lecture notes treesph grew from. SWIFT stores `h / γ_K` and Phantom stores `support / 2`;
//! convert before comparing numbers with those codes.
//!
//! In 3D every kernel has the form `W(r, h) = (C / h³) w(q)`, `q = r / h ∈ [0, 1]`, where `C`
//! is the normalisation that makes `∫ W dV = 1`. The neighbour number a kernel is meant for is
//! `N_ngb = (4π/3) h³ n` (Price 2012 §2.4; Dehnen & Aly 2012 §4 for the Wendland values).
//!
//! Kernels (Dehnen & Aly 2012 for the Wendland functions; Price 2012 for the splines):
//!
//! | kernel | `C` | `w(q)` | default `N_ngb` |
//! |---|---|---|---|
//! | cubic spline (M4) | 8/π | 1 − 6q² + 6q³ (q ≤ ½), 2(1 − q)³ (½ < q ≤ 1) | 64 |
//! | quintic spline (M6) | 9/(40π) | see [`QuinticSpline`] | 128 |
//! | Wendland C2 | 21/(2π) | (1 − q)⁴(1 + 4q) | 100 |
//! | Wendland C4 | 495/(32π) | (1 − q)⁶(1 + 6q + 35q²/3) | 200 |
//! | Wendland C6 | 1365/(64π) | (1 − q)⁸(1 + 8q + 25q² + 32q³) | 300 |
//!
//! Hot loops are generic over [`Kernel`] (monomorphised, so `w` inlines); [`KernelKind`] is the
//! run-time name used by scene files and dispatches once, at solver construction.
//!
//! ## One and two dimensions
//! Test problems that are 1D or 2D by nature (a shock tube, a cylindrical blast) can be run in
//! their own dimension, as GANDALF, Phantom and SWIFT allow: [`InDimensions`] wraps any kernel
//! with the normalisation of the same shape in `d` dimensions, `W = (C_d / h^d) w(q)`, where
//! `C_d = 1 / (S_d ∫₀¹ w(q) q^{d−1} dq)` (S₁ = 2, S₂ = 2π) is computed once by quadrature.
//! The neighbour number becomes `N_ngb = V_d h^d n` (V₁ = 2, V₂ = π, V₃ = 4π/3).
#![warn(missing_docs)]

pub mod softening;
use std::f64::consts::PI;

/// A 3D SPH smoothing kernel with compact support `h` (the support radius).
///
/// Implementors give the dimensionless shape `w(q)` and its derivative; the dimensional
/// functions have default implementations shared by all kernels.
pub trait Kernel: Copy + Send + Sync + 'static {
    /// Human-readable name written into output files.
    fn name(&self) -> &'static str;
    /// 3D normalisation `C` in `W(r, h) = (C / h³) w(r / h)`.
    fn normalisation(&self) -> f64;
    /// Dimensionless shape `w(q)` for `q ≥ 0`; zero for `q ≥ 1`.
    fn shape(&self, q: f64) -> f64;
    /// `dw/dq`; zero for `q ≥ 1`.
    fn shape_derivative(&self, q: f64) -> f64;
    /// `(w(q), dw/dq)` with every piece evaluated and the result chosen by value, for
    /// vectorised loops (a compare and a blend per lane instead of a jump): bit for bit the
    /// values of [`Kernel::shape`] and [`Kernel::shape_derivative`], for `q ≥ 0`. The default
    /// calls those two; kernels with a few cheap pieces override it.
    #[inline(always)]
    fn shape_and_derivative_selected(&self, q: f64) -> (f64, f64) {
        (self.shape(q), self.shape_derivative(q))
    }
    /// `dw/dq` chosen by value as [`Kernel::shape_and_derivative_selected`] chooses it: bit for
    /// bit [`Kernel::shape_derivative`], without a jump on `q`.
    #[inline(always)]
    fn shape_derivative_selected(&self, q: f64) -> f64 {
        self.shape_and_derivative_selected(q).1
    }
    /// [`Kernel::shape_and_derivative_selected`] in the eight lanes of `q` at once, for the
    /// AVX-512 loops: bit for bit the scalar values, lane by lane. The default goes through the
    /// scalar function one lane at a time; kernels with a few cheap pieces override it with the
    /// same operations in the same order on whole registers.
    ///
    /// # Safety
    /// The CPU must have AVX-512F: callers are compiled for it and check it at run time.
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    unsafe fn shape_and_derivative_avx512(
        &self,
        q: std::arch::x86_64::__m512d,
    ) -> (std::arch::x86_64::__m512d, std::arch::x86_64::__m512d) {
        use std::arch::x86_64::*;
        let mut lanes = [0.0; 8];
        _mm512_storeu_pd(lanes.as_mut_ptr(), q);
        let (mut w, mut dw) = ([0.0; 8], [0.0; 8]);
        for l in 0..8 {
            (w[l], dw[l]) = self.shape_and_derivative_selected(lanes[l]);
        }
        (_mm512_loadu_pd(w.as_ptr()), _mm512_loadu_pd(dw.as_ptr()))
    }
    /// The neighbour number `N_ngb = (4π/3) h³ n` the kernel is designed for.
    fn default_neighbours(&self) -> f64;
    /// Number of space dimensions `d` (3 except for [`InDimensions`]).
    #[inline(always)]
    fn dimensions(&self) -> i32 {
        3
    }

    /// `1 / h^d`.
    #[inline(always)]
    fn inverse_volume_scale(&self, inv_h: f64) -> f64 {
        match self.dimensions() {
            3 => inv_h * inv_h * inv_h,
            2 => inv_h * inv_h,
            _ => inv_h,
        }
    }

    /// `W(r, h)`.
    #[inline(always)]
    fn value(&self, r: f64, h: f64) -> f64 {
        let inv_h = 1.0 / h;
        self.normalisation() * self.inverse_volume_scale(inv_h) * self.shape(r * inv_h)
    }

    /// Radial derivative `∂W/∂r (r, h)` (≤ 0 on `[0, h]`).
    #[inline(always)]
    fn radial_derivative(&self, r: f64, h: f64) -> f64 {
        let inv_h = 1.0 / h;
        self.normalisation() * self.inverse_volume_scale(inv_h) * inv_h * self.shape_derivative(r * inv_h)
    }

    /// `(∂W/∂r) / r`, so that `∇_i W(r_ij, h) = (r_i − r_j) · gradient_factor(r, h)`.
    ///
    /// Returns 0 at `r = 0`, where the gradient of a smooth radial kernel vanishes.
    #[inline(always)]
    fn gradient_factor(&self, r: f64, h: f64) -> f64 {
        if r > 0.0 {
            self.radial_derivative(r, h) / r
        } else {
            0.0
        }
    }

    /// [`Kernel::gradient_factor`] from precomputed `1/r` and `1/h`: no divisions, for the
    /// force loop's hot path. `inv_r` must be finite (callers skip r = 0).
    #[inline(always)]
    fn gradient_factor_inv(&self, r: f64, inv_r: f64, inv_h: f64) -> f64 {
        // The piece chosen by value: in the force loop q = r/h_i and r/h_j fall on either side
        // of the kernel's breaks in no predictable pattern.
        self.normalisation()
            * self.inverse_volume_scale(inv_h)
            * inv_h
            * self.shape_derivative_selected(r * inv_h)
            * inv_r
    }

    /// `∂W/∂h (r, h) = −(C / h^{d+1}) [d w(q) + q w'(q)]`, needed for the grad-h terms
    /// (Springel & Hernquist 2002, eq. 8).
    #[inline(always)]
    fn derivative_wrt_h(&self, r: f64, h: f64) -> f64 {
        let inv_h = 1.0 / h;
        let q = r * inv_h;
        -self.normalisation()
            * self.inverse_volume_scale(inv_h)
            * inv_h
            * (self.dimensions() as f64 * self.shape(q) + q * self.shape_derivative(q))
    }
}

/// Volume of the unit ball in `d` dimensions: 2, π, 4π/3.
pub fn unit_ball_volume(dimensions: i32) -> f64 {
    match dimensions {
        1 => 2.0,
        2 => PI,
        _ => 4.0 / 3.0 * PI,
    }
}

/// The neighbour number in `dimensions` dimensions with the same support, in units of the
/// particle spacing, as `neighbours_3d` in 3D: `V_d (N₃ / V₃)^{d/3}`.
pub fn equivalent_neighbours(neighbours_3d: f64, dimensions: i32) -> f64 {
    let support_in_spacings = (neighbours_3d / unit_ball_volume(3)).cbrt();
    unit_ball_volume(dimensions) * support_in_spacings.powi(dimensions)
}

/// A kernel shape used in `dimensions` = 1 or 2 (or 3, where it equals the kernel itself):
/// the normalisation is recomputed for that dimension and the default neighbour number is the
/// one with the same support in units of the particle spacing as the 3D default.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InDimensions<K: Kernel> {
    kernel: K,
    dimensions: i32,
    normalisation: f64,
}

impl<K: Kernel> InDimensions<K> {
    /// `kernel` in `dimensions` ∈ {1, 2, 3} dimensions (others are clamped into that range).
    pub fn new(kernel: K, dimensions: i32) -> Self {
        let dimensions = dimensions.clamp(1, 3);
        let normalisation = if dimensions == 3 {
            kernel.normalisation()
        } else {
            // Composite Simpson on 6000 intervals: the spline breaks at q = 1/3, 1/2, 2/3 are
            // nodes, so every panel integrates a polynomial of degree ≤ 5 (error ≪ 1e-12).
            let n = 6000;
            let f = |q: f64| kernel.shape(q) * q.powi(dimensions - 1);
            let dq = 1.0 / n as f64;
            let mut sum = f(0.0) + f(1.0);
            for i in 1..n {
                sum += if i % 2 == 1 { 4.0 } else { 2.0 } * f(i as f64 * dq);
            }
            let surface = if dimensions == 1 { 2.0 } else { 2.0 * PI };
            1.0 / (surface * sum * dq / 3.0)
        };
        Self { kernel, dimensions, normalisation }
    }
}

impl<K: Kernel> Kernel for InDimensions<K> {
    fn name(&self) -> &'static str {
        self.kernel.name()
    }
    #[inline(always)]
    fn normalisation(&self) -> f64 {
        self.normalisation
    }
    #[inline(always)]
    fn shape(&self, q: f64) -> f64 {
        self.kernel.shape(q)
    }
    #[inline(always)]
    fn shape_derivative(&self, q: f64) -> f64 {
        self.kernel.shape_derivative(q)
    }
    #[inline(always)]
    fn shape_and_derivative_selected(&self, q: f64) -> (f64, f64) {
        self.kernel.shape_and_derivative_selected(q)
    }
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    unsafe fn shape_and_derivative_avx512(
        &self,
        q: std::arch::x86_64::__m512d,
    ) -> (std::arch::x86_64::__m512d, std::arch::x86_64::__m512d) {
        self.kernel.shape_and_derivative_avx512(q)
    }
    fn default_neighbours(&self) -> f64 {
        equivalent_neighbours(self.kernel.default_neighbours(), self.dimensions)
    }
    #[inline(always)]
    fn dimensions(&self) -> i32 {
        self.dimensions
    }
}

/// The seed's cubic B-spline (Monaghan & Lattanzio 1985), in the support-radius convention.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CubicSpline;

impl Kernel for CubicSpline {
    fn name(&self) -> &'static str {
        "cubic_spline"
    }
    #[inline(always)]
    fn normalisation(&self) -> f64 {
        8.0 / PI
    }
    #[inline(always)]
    fn shape(&self, q: f64) -> f64 {
        if q < 0.5 {
            1.0 - 6.0 * q * q + 6.0 * q * q * q
        } else if q < 1.0 {
            let t = 1.0 - q;
            2.0 * t * t * t
        } else {
            0.0
        }
    }
    #[inline(always)]
    fn shape_derivative(&self, q: f64) -> f64 {
        if q < 0.5 {
            q * (-12.0 + 18.0 * q)
        } else if q < 1.0 {
            let t = 1.0 - q;
            -6.0 * t * t
        } else {
            0.0
        }
    }
    #[inline(always)]
    fn shape_and_derivative_selected(&self, q: f64) -> (f64, f64) {
        // The expressions of `shape` and `shape_derivative`, all evaluated, then chosen.
        let t = 1.0 - q;
        let (inner_w, inner_dw) = (1.0 - 6.0 * q * q + 6.0 * q * q * q, q * (-12.0 + 18.0 * q));
        let (outer_w, outer_dw) = (2.0 * t * t * t, -6.0 * t * t);
        let (outer_w, outer_dw) = if q < 1.0 { (outer_w, outer_dw) } else { (0.0, 0.0) };
        if q < 0.5 {
            (inner_w, inner_dw)
        } else {
            (outer_w, outer_dw)
        }
    }
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    unsafe fn shape_and_derivative_avx512(
        &self,
        q: std::arch::x86_64::__m512d,
    ) -> (std::arch::x86_64::__m512d, std::arch::x86_64::__m512d) {
        // `shape_and_derivative_selected`'s operations in its order (Rust evaluates
        // `1 − 6q² + 6q³` as `(1 − (6q)q) + ((6q)q)q`), so every lane has the scalar bits.
        use std::arch::x86_64::*;
        let one = _mm512_set1_pd(1.0);
        let t = _mm512_sub_pd(one, q);
        let six_q2 = _mm512_mul_pd(_mm512_mul_pd(_mm512_set1_pd(6.0), q), q);
        let inner_w = _mm512_add_pd(_mm512_sub_pd(one, six_q2), _mm512_mul_pd(six_q2, q));
        let inner_dw = _mm512_mul_pd(q, _mm512_add_pd(_mm512_set1_pd(-12.0), _mm512_mul_pd(_mm512_set1_pd(18.0), q)));
        let outer_w = _mm512_mul_pd(_mm512_mul_pd(_mm512_mul_pd(_mm512_set1_pd(2.0), t), t), t);
        let outer_dw = _mm512_mul_pd(_mm512_mul_pd(_mm512_set1_pd(-6.0), t), t);
        let support = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(q, one);
        let inner = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(q, _mm512_set1_pd(0.5));
        (
            _mm512_mask_blend_pd(inner, _mm512_maskz_mov_pd(support, outer_w), inner_w),
            _mm512_mask_blend_pd(inner, _mm512_maskz_mov_pd(support, outer_dw), inner_dw),
        )
    }
    fn default_neighbours(&self) -> f64 {
        64.0
    }
}

/// The quintic B-spline (M6; Price 2012 eq. 6 with support 3 in his units), rescaled so that
/// its support is `h`: `w(q) = (3 − s)⁵₊ − 6(2 − s)⁵₊ + 15(1 − s)⁵₊` with `s = 3q`, and
/// `C = 3³/(120π) = 9/(40π)`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct QuinticSpline;

impl Kernel for QuinticSpline {
    fn name(&self) -> &'static str {
        "quintic_spline"
    }
    #[inline(always)]
    fn normalisation(&self) -> f64 {
        // Price (2012): σ₃ = 1/(120π) for support 3 in units of his h; with support h ours,
        // W = σ₃ (3/h)³ w(3q), so C = 27/(120π) = 9/(40π).
        9.0 / (40.0 * PI)
    }
    #[inline(always)]
    fn shape(&self, q: f64) -> f64 {
        let s = 3.0 * q;
        let p5 = |x: f64| if x > 0.0 { x * x * x * x * x } else { 0.0 };
        p5(3.0 - s) - 6.0 * p5(2.0 - s) + 15.0 * p5(1.0 - s)
    }
    #[inline(always)]
    fn shape_derivative(&self, q: f64) -> f64 {
        let s = 3.0 * q;
        let p4 = |x: f64| if x > 0.0 { x * x * x * x } else { 0.0 };
        // d/dq = 3 d/ds, and d/ds (a − s)⁵ = −5 (a − s)⁴.
        -15.0 * (p4(3.0 - s) - 6.0 * p4(2.0 - s) + 15.0 * p4(1.0 - s))
    }
    fn default_neighbours(&self) -> f64 {
        128.0
    }
}

/// Wendland C2 (Wendland 1995; Dehnen & Aly 2012, Table 1), free of the pairing instability.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct WendlandC2;

impl Kernel for WendlandC2 {
    fn name(&self) -> &'static str {
        "wendland_c2"
    }
    #[inline(always)]
    fn normalisation(&self) -> f64 {
        21.0 / (2.0 * PI)
    }
    #[inline(always)]
    fn shape(&self, q: f64) -> f64 {
        if q >= 1.0 {
            return 0.0;
        }
        let t = 1.0 - q;
        let t2 = t * t;
        t2 * t2 * (1.0 + 4.0 * q)
    }
    #[inline(always)]
    fn shape_derivative(&self, q: f64) -> f64 {
        if q >= 1.0 {
            return 0.0;
        }
        let t = 1.0 - q;
        -20.0 * q * t * t * t
    }
    #[inline(always)]
    fn shape_and_derivative_selected(&self, q: f64) -> (f64, f64) {
        let t = 1.0 - q;
        let t2 = t * t;
        let (w, dw) = (t2 * t2 * (1.0 + 4.0 * q), -20.0 * q * t * t * t);
        if q >= 1.0 {
            (0.0, 0.0)
        } else {
            (w, dw)
        }
    }
    fn default_neighbours(&self) -> f64 {
        100.0
    }
}

/// Wendland C4 (Dehnen & Aly 2012, Table 1).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct WendlandC4;

impl Kernel for WendlandC4 {
    fn name(&self) -> &'static str {
        "wendland_c4"
    }
    #[inline(always)]
    fn normalisation(&self) -> f64 {
        495.0 / (32.0 * PI)
    }
    #[inline(always)]
    fn shape(&self, q: f64) -> f64 {
        if q >= 1.0 {
            return 0.0;
        }
        let t = 1.0 - q;
        let t2 = t * t;
        t2 * t2 * t2 * (1.0 + 6.0 * q + 35.0 / 3.0 * q * q)
    }
    #[inline(always)]
    fn shape_derivative(&self, q: f64) -> f64 {
        if q >= 1.0 {
            return 0.0;
        }
        let t = 1.0 - q;
        let t2 = t * t;
        -56.0 / 3.0 * q * t2 * t2 * t * (1.0 + 5.0 * q)
    }
    fn default_neighbours(&self) -> f64 {
        200.0
    }
}

/// Wendland C6 (Dehnen & Aly 2012, Table 1).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct WendlandC6;

impl Kernel for WendlandC6 {
    fn name(&self) -> &'static str {
        "wendland_c6"
    }
    #[inline(always)]
    fn normalisation(&self) -> f64 {
        1365.0 / (64.0 * PI)
    }
    #[inline(always)]
    fn shape(&self, q: f64) -> f64 {
        if q >= 1.0 {
            return 0.0;
        }
        let t = 1.0 - q;
        let t2 = t * t;
        let t4 = t2 * t2;
        t4 * t4 * (1.0 + 8.0 * q + 25.0 * q * q + 32.0 * q * q * q)
    }
    #[inline(always)]
    fn shape_derivative(&self, q: f64) -> f64 {
        if q >= 1.0 {
            return 0.0;
        }
        let t = 1.0 - q;
        let t2 = t * t;
        let t4 = t2 * t2;
        -22.0 * q * t4 * t2 * t * (1.0 + 7.0 * q + 16.0 * q * q)
    }
    fn default_neighbours(&self) -> f64 {
        300.0
    }
}

/// Run-time kernel choice, as written in scene files (`"cubic_spline"`, `"wendland_c2"`, ...).
///
/// Solvers match on it once and instantiate a generic implementation per kernel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize, schemars::JsonSchema),
    serde(rename_all = "snake_case")
)]
pub enum KernelKind {
    /// [`CubicSpline`]
    #[default]
    CubicSpline,
    /// [`QuinticSpline`]
    QuinticSpline,
    /// [`WendlandC2`]
    WendlandC2,
    /// [`WendlandC4`]
    WendlandC4,
    /// [`WendlandC6`]
    WendlandC6,
}

impl KernelKind {
    /// Every kernel, for sweeps and tests.
    pub const ALL: [KernelKind; 5] = [
        KernelKind::CubicSpline,
        KernelKind::QuinticSpline,
        KernelKind::WendlandC2,
        KernelKind::WendlandC4,
        KernelKind::WendlandC6,
    ];

    /// The name used in scene files and outputs.
    pub fn name(self) -> &'static str {
        match self {
            KernelKind::CubicSpline => CubicSpline.name(),
            KernelKind::QuinticSpline => QuinticSpline.name(),
            KernelKind::WendlandC2 => WendlandC2.name(),
            KernelKind::WendlandC4 => WendlandC4.name(),
            KernelKind::WendlandC6 => WendlandC6.name(),
        }
    }

    /// Parses a scene-file name; `None` if unknown.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The neighbour number the kernel is designed for.
    pub fn default_neighbours(self) -> f64 {
        match self {
            KernelKind::CubicSpline => CubicSpline.default_neighbours(),
            KernelKind::QuinticSpline => QuinticSpline.default_neighbours(),
            KernelKind::WendlandC2 => WendlandC2.default_neighbours(),
            KernelKind::WendlandC4 => WendlandC4.default_neighbours(),
            KernelKind::WendlandC6 => WendlandC6.default_neighbours(),
        }
    }

    /// `W(r, h)` through dynamic dispatch; for diagnostics and plotting, not hot loops.
    pub fn value(self, r: f64, h: f64) -> f64 {
        match self {
            KernelKind::CubicSpline => CubicSpline.value(r, h),
            KernelKind::QuinticSpline => QuinticSpline.value(r, h),
            KernelKind::WendlandC2 => WendlandC2.value(r, h),
            KernelKind::WendlandC4 => WendlandC4.value(r, h),
            KernelKind::WendlandC6 => WendlandC6.value(r, h),
        }
    }
}

/// Calls a generic function with the concrete kernel named by a [`KernelKind`].
///
/// ```
/// use treesph_kernels::{with_kernel, Kernel, KernelKind};
/// let c = with_kernel!(KernelKind::WendlandC2, |k| k.normalisation());
/// assert!((c - 21.0 / (2.0 * std::f64::consts::PI)).abs() < 1e-15);
/// ```
#[macro_export]
macro_rules! with_kernel {
    ($kind:expr, |$k:ident| $body:expr) => {
        match $kind {
            $crate::KernelKind::CubicSpline => {
                let $k = $crate::CubicSpline;
                $body
            }
            $crate::KernelKind::QuinticSpline => {
                let $k = $crate::QuinticSpline;
                $body
            }
            $crate::KernelKind::WendlandC2 => {
                let $k = $crate::WendlandC2;
                $body
            }
            $crate::KernelKind::WendlandC4 => {
                let $k = $crate::WendlandC4;
                $body
            }
            $crate::KernelKind::WendlandC6 => {
                let $k = $crate::WendlandC6;
                $body
            }
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    /// ∫₀^h 4π r² W(r, h) dr by composite Simpson on `n` intervals per smooth piece.
    /// Splines have breaks at q = 1/3, 1/2, 2/3, so integrate piecewise between breaks to keep
    /// Simpson's O(Δ⁴) error; 2000 intervals per piece gives error ≪ 1e-12.
    fn radial_integral<K: Kernel>(k: K, h: f64) -> f64 {
        let breaks = [0.0, 1.0 / 3.0, 0.5, 2.0 / 3.0, 1.0];
        let n = 2000;
        let mut total = 0.0;
        for pair in breaks.windows(2) {
            let (a, b) = (pair[0] * h, pair[1] * h);
            let dr = (b - a) / n as f64;
            let f = |r: f64| 4.0 * PI * r * r * k.value(r, h);
            let mut s = f(a) + f(b);
            for i in 1..n {
                let r = a + i as f64 * dr;
                s += if i % 2 == 1 { 4.0 } else { 2.0 } * f(r);
            }
            total += s * dr / 3.0;
        }
        total
    }

    #[test]
    fn the_selected_shape_is_the_branching_one_bit_for_bit() {
        // Every kernel, on a fine grid of q through each piece and break and past the
        // support, and at the breaks' neighbouring doubles: the vectorisable form must give the
        // same bits, or the density sums of the two paths would differ by more than their order.
        let mut qs: Vec<f64> = (0..=3000).map(|i| i as f64 / 2000.0).collect();
        for b in [1.0_f64 / 3.0, 0.5, 2.0 / 3.0, 1.0] {
            qs.extend([b, f64::from_bits(b.to_bits() - 1), f64::from_bits(b.to_bits() + 1)]);
        }
        for kind in KernelKind::ALL {
            with_kernel!(kind, |k| {
                for &q in &qs {
                    let (w, dw) = k.shape_and_derivative_selected(q);
                    assert_eq!(w.to_bits(), k.shape(q).to_bits(), "{} w({q})", k.name());
                    assert_eq!(dw.to_bits(), k.shape_derivative(q).to_bits(), "{} dw({q})", k.name());
                }
            });
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_eight_lane_shape_is_the_selected_one_bit_for_bit() {
        // The same grid (and the padding lanes' q = ∞) eight at a time, for every kernel in one
        // and three dimensions; fails if an override reorders an operation. Skipped where the
        // CPU has no AVX-512 (the loops then never call it).
        if !std::arch::is_x86_feature_detected!("avx512f") {
            eprintln!("no AVX-512F: nothing to check");
            return;
        }
        let mut qs: Vec<f64> = (0..=3000).map(|i| i as f64 / 2000.0).collect();
        for b in [1.0_f64 / 3.0, 0.5, 2.0 / 3.0, 1.0] {
            qs.extend([b, f64::from_bits(b.to_bits() - 1), f64::from_bits(b.to_bits() + 1)]);
        }
        qs.extend([f64::INFINITY; 9]);
        #[target_feature(enable = "avx512f")]
        unsafe fn check<K: Kernel>(k: &K, qs: &[f64]) -> usize {
            use std::arch::x86_64::*;
            let mut checked = 0;
            for lanes in qs.chunks_exact(8) {
                let (w, dw) = k.shape_and_derivative_avx512(_mm512_loadu_pd(lanes.as_ptr()));
                let (mut ws, mut dws) = ([0.0; 8], [0.0; 8]);
                _mm512_storeu_pd(ws.as_mut_ptr(), w);
                _mm512_storeu_pd(dws.as_mut_ptr(), dw);
                for l in 0..8 {
                    let (sw, sdw) = k.shape_and_derivative_selected(lanes[l]);
                    assert_eq!(ws[l].to_bits(), sw.to_bits(), "{} w({})", k.name(), lanes[l]);
                    assert_eq!(dws[l].to_bits(), sdw.to_bits(), "{} dw({})", k.name(), lanes[l]);
                    checked += 1;
                }
            }
            checked
        }
        let mut checked = 0;
        for kind in KernelKind::ALL {
            with_kernel!(kind, |k| {
                // SAFETY: the CPU has AVX-512F (checked above).
                checked += unsafe { check(&k, &qs) + check(&InDimensions::new(k, 1), &qs) };
            });
        }
        assert!(checked >= 2 * KernelKind::ALL.len() * 3000);
    }

    #[test]
    fn lower_dimensional_normalisations_match_the_published_constants() {
        // Cubic spline in the support convention: 4/3 (1D), 40/(7π) (2D) (Price 2012 eq. 6
        // with h = support/2); Wendland C2 shape in 2D: 7/π (Dehnen & Aly 2012 table 1).
        let c1 = InDimensions::new(CubicSpline, 1).normalisation();
        let c2 = InDimensions::new(CubicSpline, 2).normalisation();
        assert!((c1 - 4.0 / 3.0).abs() < 1e-12, "{c1}");
        assert!((c2 - 40.0 / (7.0 * PI)).abs() < 1e-12, "{c2}");
        let w2 = InDimensions::new(WendlandC2, 2).normalisation();
        assert!((w2 - 7.0 / PI).abs() < 1e-12, "{w2}");
        // In 3D the wrapper is the kernel itself; the support in spacings is kept across d.
        assert_eq!(InDimensions::new(WendlandC4, 3).normalisation(), WendlandC4.normalisation());
        let n1 = InDimensions::new(CubicSpline, 1).default_neighbours();
        assert!((n1 - 2.0 * (64.0 / (4.0 / 3.0 * PI)).cbrt()).abs() < 1e-12, "{n1}");
        // ∫W dx = 1 in 1D and ∫W 2πr dr = 1 in 2D by an independent quadrature of `value`,
        // and ∂W/∂h against finite differences (the d w term).
        for kind in KernelKind::ALL {
            with_kernel!(kind, |k| {
                for d in [1, 2] {
                    let kd = InDimensions::new(k, d);
                    let h = 0.7;
                    let n = 60_000;
                    let dr = h / n as f64;
                    let integral: f64 = (0..n)
                        .map(|i| {
                            let r = (i as f64 + 0.5) * dr;
                            kd.value(r, h) * if d == 1 { 2.0 } else { 2.0 * PI * r } * dr
                        })
                        .sum();
                    assert!((integral - 1.0).abs() < 1e-6, "{} d = {d}: {integral}", kind.name());
                    let (r, eps) = (0.3, 1e-6);
                    let fd = (kd.value(r, h + eps) - kd.value(r, h - eps)) / (2.0 * eps);
                    assert!((fd - kd.derivative_wrt_h(r, h)).abs() < 1e-6 * fd.abs().max(1.0), "{fd}");
                }
            });
        }
    }

    #[test]
    fn every_kernel_is_normalised_to_one_by_quadrature() {
        // Tolerance 1e-8 (the issue's bar); Simpson on smooth pieces reaches ~1e-14.
        for kind in KernelKind::ALL {
            for h in [0.37, 1.0, 2.5] {
                let integral = with_kernel!(kind, |k| radial_integral(k, h));
                assert!((integral - 1.0).abs() < 1e-8, "{}: ∫W dV = {integral} at h = {h}", kind.name());
            }
        }
    }

    #[test]
    fn radial_derivative_matches_central_finite_differences() {
        // Central differences with step δ = 1e-5 h have truncation error O(δ²) ~ 1e-10 relative
        // to W'' h² and round-off ~ 1e-16/δ ~ 1e-11; 2e-6 relative to max|W'| is a safe bar
        // that any wrong coefficient (errors ≥ 1e-3) fails. Phantom tests to 2e-5.
        for kind in KernelKind::ALL {
            with_kernel!(kind, |k| {
                let h = 1.3;
                let scale = (0..=100).map(|i| k.radial_derivative(i as f64 / 100.0 * h, h).abs()).fold(0.0, f64::max);
                let d = 1e-5 * h;
                for i in 1..200 {
                    let r = i as f64 / 200.0 * h;
                    let numeric = (k.value(r + d, h) - k.value(r - d, h)) / (2.0 * d);
                    let err = (numeric - k.radial_derivative(r, h)).abs() / scale;
                    assert!(err < 2e-6, "{}: dW/dr at q = {} off by {err}", k.name(), r / h);
                }
            })
        }
    }

    #[test]
    fn derivative_with_respect_to_h_matches_finite_differences() {
        for kind in KernelKind::ALL {
            with_kernel!(kind, |k| {
                let h = 0.8;
                let d = 1e-6;
                for i in 0..100 {
                    let r = i as f64 / 100.0 * h;
                    let numeric = (k.value(r, h + d) - k.value(r, h - d)) / (2.0 * d);
                    let analytic = k.derivative_wrt_h(r, h);
                    let scale = k.derivative_wrt_h(0.0, h).abs();
                    assert!((numeric - analytic).abs() / scale < 1e-6, "{}: dW/dh at q = {}", k.name(), r / h);
                }
            })
        }
    }

    #[test]
    fn kernels_have_compact_support_are_nonnegative_and_decreasing() {
        for kind in KernelKind::ALL {
            with_kernel!(kind, |k| {
                let h = 0.9;
                let name = k.name();
                for i in 0..=1000 {
                    let r = i as f64 / 1000.0 * h;
                    assert!(k.value(r, h) >= 0.0, "{name}: W < 0 at q = {}", r / h);
                    assert!(k.radial_derivative(r, h) <= 0.0, "{name}: dW/dr > 0 at q = {}", r / h);
                }
                for r in [h, 1.0000001 * h, 2.0 * h, 1e3 * h] {
                    assert_eq!(k.value(r, h), 0.0, "{name}: W ≠ 0 at r = {r} ≥ h");
                    assert_eq!(k.radial_derivative(r, h), 0.0, "{name}: W' ≠ 0 at r = {r} ≥ h");
                }
                // Continuous at the support edge (W → 0 as r → h⁻).
                assert!(k.value(0.999999 * h, h) < 1e-12 * k.value(0.0, h).max(1.0), "{name}: W jumps at r = h");
            })
        }
    }

    #[test]
    fn kernel_names_round_trip() {
        for kind in KernelKind::ALL {
            assert_eq!(KernelKind::from_name(kind.name()), Some(kind));
        }
        assert_eq!(KernelKind::from_name("gaussian"), None);
    }
}
