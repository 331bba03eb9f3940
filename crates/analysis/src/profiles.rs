//! Radial profiles of a gas sphere, and the Evrard PPM reference solution.

use treesph_core::Particles;

/// Binned radial profiles about the origin (logarithmic bins).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RadialProfiles {
    /// Bin centres (geometric mean of the edges).
    pub radius: Vec<f64>,
    /// Mean SPH density.
    pub density: Vec<f64>,
    /// Mean radial velocity v·r̂.
    pub radial_velocity: Vec<f64>,
    /// Mean entropic function A = P/ρ^γ = (γ − 1) u / ρ^{γ−1}.
    pub entropy: Vec<f64>,
    /// Particles per bin.
    pub count: Vec<usize>,
}

impl RadialProfiles {
    /// CSV with header `radius,density,radial_velocity,entropy,count`.
    pub fn to_csv(&self) -> String {
        let mut s = String::from("radius,density,radial_velocity,entropy,count\n");
        for k in 0..self.radius.len() {
            s.push_str(&format!(
                "{:.6e},{:.6e},{:.6e},{:.6e},{}\n",
                self.radius[k], self.density[k], self.radial_velocity[k], self.entropy[k], self.count[k]
            ));
        }
        s
    }

    /// Linear interpolation of a profile column at radius `r` (None outside the bins).
    pub fn interpolate(radius: &[f64], values: &[f64], r: f64) -> Option<f64> {
        let k = radius.partition_point(|&x| x < r);
        if k == 0 || k >= radius.len() {
            return None;
        }
        let t = (r.ln() - radius[k - 1].ln()) / (radius[k].ln() - radius[k - 1].ln());
        Some(values[k - 1] + t * (values[k] - values[k - 1]))
    }
}

/// Profiles of the gas particles in `bins` logarithmic shells from r = 0.005 to r = 2; empty
/// shells are left out. Without gas fields, an empty profile.
pub fn radial_profiles(particles: &Particles, gamma: f64, bins: usize) -> RadialProfiles {
    let Some(gas) = &particles.gas else {
        return RadialProfiles::default();
    };
    let (r_min, r_max) = (0.005f64, 2.0f64);
    let width = (r_max / r_min).ln() / bins as f64;
    let mut sums = vec![(0.0, 0.0, 0.0, 0usize); bins];
    for i in 0..gas.len() {
        let x = particles.positions[i];
        let r = x.length();
        if !(r > r_min && r < r_max) {
            continue;
        }
        let k = (((r / r_min).ln() / width) as usize).min(bins - 1);
        let rho = gas.density[i];
        let s = &mut sums[k];
        s.0 += rho;
        s.1 += particles.velocities[i].dot(x) / r;
        s.2 += (gamma - 1.0) * gas.internal_energy[i] / rho.powf(gamma - 1.0);
        s.3 += 1;
    }
    let mut p = RadialProfiles::default();
    for (k, s) in sums.iter().enumerate() {
        if s.3 == 0 {
            continue;
        }
        let n = s.3 as f64;
        p.radius.push(r_min * (width * (k as f64 + 0.5)).exp());
        p.density.push(s.0 / n);
        p.radial_velocity.push(s.1 / n);
        p.entropy.push(s.2 / n);
        p.count.push(s.3);
    }
    p
}

/// The Steinmetz & Müller (1993) 1D PPM Evrard solution at t = 0.8 (as shipped with GADGET-4),
/// in code units (M = R = G = 1), converted as GADGET-4's `analyze_snapshots.py` for its gas-sphere example does.
pub fn evrard_ppm_reference(gamma: f64) -> RadialProfiles {
    const TEXT: &str = include_str!("../../../validation/evrard/ppm_t0.8.txt");
    let rho_st = 3.0 / (4.0 * std::f64::consts::PI);
    let e_st = 1.054811e-1 / 1.05;
    let mut p = RadialProfiles::default();
    for line in TEXT.lines().skip(1) {
        let f: Vec<f64> = line.split_whitespace().filter_map(|t| t.parse().ok()).collect();
        if f.len() < 5 {
            continue;
        }
        let r = f[1] / 1.257607e11;
        let rho = f[2] / rho_st * rho_st;
        let pressure = f[3] / (rho_st * e_st) * 1e-16 * rho_st;
        let v = f[4] / e_st.sqrt() * 1e-8;
        if r > 1.2 || rho < 1e-6 {
            // Beyond the sphere the file holds a vacuum floor (ρ = 1e-13 g/cm³).
            continue;
        }
        p.radius.push(r);
        p.density.push(rho);
        p.radial_velocity.push(v);
        p.entropy.push(pressure / rho.powf(gamma));
        p.count.push(1);
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ppm_reference_is_a_collapsed_sphere_with_an_outward_shock() {
        let p = evrard_ppm_reference(5.0 / 3.0);
        assert!(p.radius.len() > 300);
        assert!(p.radius.windows(2).all(|w| w[1] > w[0]));
        // Central density of hundreds, outer infall at a fraction of the virial speed.
        assert!(p.density[0] > 100.0 && p.density[0] < 2000.0, "ρ(0) = {}", p.density[0]);
        let v_outer = RadialProfiles::interpolate(&p.radius, &p.radial_velocity, 0.8).unwrap();
        assert!(v_outer < -0.5 && v_outer > -2.0, "v(0.8) = {v_outer}");
    }
}

/// How far binned profiles are from a reference solution over a radial range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProfileDeviation {
    /// Median |log₁₀(ρ / ρ_ref)| over the bins.
    pub density_log_ratio: f64,
    /// Median |v_r − v_r,ref| over the bins.
    pub radial_velocity: f64,
    /// Median |log₁₀(A / A_ref)| of the entropic function.
    pub entropy_log_ratio: f64,
    /// Bins compared.
    pub bins: usize,
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Compares the bins of `profiles` with radius in `[r_min, r_max]` against `reference`
/// (interpolated in log r).
pub fn deviation_from_reference(
    profiles: &RadialProfiles,
    reference: &RadialProfiles,
    r_min: f64,
    r_max: f64,
) -> ProfileDeviation {
    let (mut d, mut v, mut a) = (Vec::new(), Vec::new(), Vec::new());
    for k in 0..profiles.radius.len() {
        let r = profiles.radius[k];
        if r < r_min || r > r_max {
            continue;
        }
        let at = |col: &Vec<f64>| RadialProfiles::interpolate(&reference.radius, col, r);
        if let (Some(rho), Some(vr), Some(ent)) =
            (at(&reference.density), at(&reference.radial_velocity), at(&reference.entropy))
        {
            d.push((profiles.density[k] / rho).log10().abs());
            v.push((profiles.radial_velocity[k] - vr).abs());
            a.push((profiles.entropy[k] / ent).log10().abs());
        }
    }
    ProfileDeviation {
        bins: d.len(),
        density_log_ratio: median(d),
        radial_velocity: median(v),
        entropy_log_ratio: median(a),
    }
}
