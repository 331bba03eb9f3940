//! Radial profiles of a gas sphere, and the Evrard PPM reference solution.

use treesph_core::Particles;

/// Binned radial profiles about the origin (logarithmic bins).
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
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
    RadialProfiles::from_sums(&ProfileSums::of(particles, gamma, bins))
}

/// The sums behind [`RadialProfiles`], per bin: Σ ρ, Σ v·r̂, Σ A and the particle count. Sums
/// over disjoint sets of particles add ([`ProfileSums::add`]), so a run whose particles are
/// spread over ranks bins each rank's share and adds the ranks' sums.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ProfileSums {
    /// Σ ρ per bin.
    pub density: Vec<f64>,
    /// Σ v·r̂ per bin.
    pub radial_velocity: Vec<f64>,
    /// Σ (γ − 1) u / ρ^{γ−1} per bin.
    pub entropy: Vec<f64>,
    /// Particles per bin.
    pub count: Vec<u64>,
}

/// The bins: `bins` logarithmic bins from r = 0.005 to 2.
const PROFILE_RANGE: (f64, f64) = (0.005, 2.0);

/// The number of bins the run outputs use (`profiles.csv` of a run, on one rank or many).
pub const PROFILE_BINS: usize = 40;

impl ProfileSums {
    /// The gas particles' sums (all empty bins without gas).
    pub fn of(particles: &Particles, gamma: f64, bins: usize) -> Self {
        let mut sums = ProfileSums {
            density: vec![0.0; bins],
            radial_velocity: vec![0.0; bins],
            entropy: vec![0.0; bins],
            count: vec![0; bins],
        };
        let Some(gas) = &particles.gas else {
            return sums;
        };
        let (r_min, r_max) = PROFILE_RANGE;
        let width = (r_max / r_min).ln() / bins as f64;
        let offset = particles.range(treesph_core::Kind::Gas).start;
        for k in 0..gas.len() {
            let x = particles.positions[offset + k];
            let r = x.length();
            if !(r > r_min && r < r_max) {
                continue;
            }
            let b = (((r / r_min).ln() / width) as usize).min(bins - 1);
            let rho = gas.density[k];
            sums.density[b] += rho;
            sums.radial_velocity[b] += particles.velocities[offset + k].dot(x) / r;
            sums.entropy[b] += (gamma - 1.0) * gas.internal_energy[k] / rho.powf(gamma - 1.0);
            sums.count[b] += 1;
        }
        sums
    }

    /// Adds the sums of another set of particles (the same bins).
    pub fn add(&mut self, other: &ProfileSums) {
        let add = |a: &mut Vec<f64>, b: &[f64]| a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
        add(&mut self.density, &other.density);
        add(&mut self.radial_velocity, &other.radial_velocity);
        add(&mut self.entropy, &other.entropy);
        self.count.iter_mut().zip(&other.count).for_each(|(x, y)| *x += y);
    }
}

impl RadialProfiles {
    /// The bin means of `sums`, empty bins left out.
    pub fn from_sums(sums: &ProfileSums) -> Self {
        let bins = sums.count.len();
        let (r_min, r_max) = PROFILE_RANGE;
        let width = (r_max / r_min).ln() / bins as f64;
        let mut p = RadialProfiles::default();
        for k in 0..bins {
            if sums.count[k] == 0 {
                continue;
            }
            let n = sums.count[k] as f64;
            p.radius.push(r_min * (width * (k as f64 + 0.5)).exp());
            p.density.push(sums.density[k] / n);
            p.radial_velocity.push(sums.radial_velocity[k] / n);
            p.entropy.push(sums.entropy[k] / n);
            p.count.push(sums.count[k] as usize);
        }
        p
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
