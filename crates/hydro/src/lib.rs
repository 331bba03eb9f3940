//! # treesph-hydro
//!
//! Owns the SPH equations: the joint density/smoothing-length solve, the EOS, the momentum and
//! internal-energy equations and artificial viscosity. It knows kernels (treesph-kernels) and
//! neighbour search (treesph-octree's walks), and must not know about gravity, integrators or
//! scenes: it implements [`treesph_core::HydroScheme`] and nothing more.
//!
//! ## Shape (after SWIFT's one-folder-per-scheme)
//! Every scheme answers the same questions through one generic solver, [`Sph`]:
//! * the **density loop** ([`density`]) is shared: gather sums with `h_i`, Newton–Raphson on
//!   `h` with a bracketing fallback, grad-h factor, `∇·v`, `|∇×v|`;
//! * the **force loop** is written once ([`Sph`], through `HydroScheme::compute`); a scheme is a [`PairForce`]
//!   (the pair formula of its momentum and energy equations): [`GradH`] or [`Classic`]. With
//!   every particle a target it visits each pair once, in cells scheduled in a fixed order
//!   (`pairs`); for a subset it gathers each target's neighbours.
//!
//! ## Conventions
//! `h` is the kernel support radius; `N_ngb = (4π/3) h³ ρ / m_i` (mass-weighted with the
//! particle's own mass, which is what makes `h_i` a function of `ρ_i` alone, as the grad-h
//! derivation assumes; Price 2012 §2.4). With [`SphParams::dimensions`] = 1 or 2 (planar test
//! problems) the kernel is normalised in that dimension ([`treesph_kernels::InDimensions`]),
//! `N_ngb = V_d h^d ρ / m` and the grad-h factor uses `d`; nothing else changes.
//!
//! ## Dissipation
//! Monaghan (1997) viscosity with constant α, optionally limited by the Balsara switch, or a
//! per-particle α from the Cullen & Dehnen (2010) switch ([`ViscositySwitch`]); Price (2008)
//! conduction. Every dissipative pair term is symmetric, so energy and momentum stay
//! conserved to round-off in the pair sums.
#![warn(missing_docs)]

pub mod density;
mod eos;
#[cfg(target_arch = "x86_64")]
mod pair_lanes;
mod pairs;
mod scheme;
mod viscosity;

pub use eos::Eos;
pub use scheme::{make_scheme, Classic, GradH, HydroTimestep, PairForce, SchemeKind, Sph, SphParams};
pub use viscosity::{AlphaStart, ConductionSignal, Viscosity, ViscositySwitch};

#[cfg(test)]
mod tests;
