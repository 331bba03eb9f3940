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
