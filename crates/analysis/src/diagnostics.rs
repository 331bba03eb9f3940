//! Conserved quantities and energies.

use glam::DVec3;
use treesph_core::Particles;

/// One row of `energy.csv`.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Diagnostics {
    /// Simulated time.
    pub time: f64,
    /// Step number.
    pub step: u64,
    /// Last step size (with individual steps: the shortest step of the last macro step).
    pub dt: f64,
    /// Particle-updates (force evaluations of single particles) since the start: particles ×
    /// steps with a global step, the active particles summed over sync points with individual
    /// steps. The difference between rows is the work between them.
    pub updates: u64,
    /// K = Σ ½ m v².
    pub kinetic: f64,
    /// U = Σ m u; for gas without an energy equation (isothermal, barotropic) the driver
    /// replaces it by the compression energy Σ m ∫ P/ρ² dρ, so that E stays the conserved sum.
    pub thermal: f64,
    /// W = ½ Σ m φ_self + Σ m φ_ext.
    pub potential: f64,
    /// E = K + U + W.
    pub total: f64,
    /// Energy taken out of the particles so far by source terms that change the particle set
    /// (sink creation and accretion: the kinetic energy of the swallowed gas's motion relative
    /// to the sink, its thermal energy and the binding energy it had within the sink's radius).
    /// `total + removed_energy` is what stays conserved.
    pub removed_energy: f64,
    /// Σ m v.
    pub momentum: DVec3,
    /// Σ m x × v, plus the sinks' spins (the angular momentum accreted gas had about them).
    pub angular_momentum: DVec3,
    /// Wall time since the start of the run, seconds.
    pub wall_time: f64,
}

/// Column header of `energy.csv`.
pub const CSV_HEADER: &str =
    "time,step,dt,updates,kinetic,thermal,potential,total,removed_energy,px,py,pz,lx,ly,lz,wall_seconds";

impl Diagnostics {
    /// Measures the particles (velocities and potentials must be synchronised, as after a
    /// full KDK step).
    pub fn measure(particles: &Particles, time: f64, step: u64, dt: f64, wall_time: f64) -> Self {
        let mut d = Diagnostics { time, step, dt, wall_time, ..Default::default() };
        for i in 0..particles.len() {
            let m = particles.masses[i];
            let v = particles.velocities[i];
            d.kinetic += 0.5 * m * v.length_squared();
            d.momentum += m * v;
            d.angular_momentum += m * particles.positions[i].cross(v);
        }
        if let Some(sinks) = &particles.sinks {
            d.angular_momentum += sinks.spin.iter().sum::<DVec3>();
        }
        if let Some(gas) = &particles.gas {
            d.thermal = gas.internal_energy.iter().zip(&particles.masses).map(|(u, m)| u * m).sum();
        }
        if let Some(g) = &particles.gravity {
            d.potential = particles
                .masses
                .iter()
                .zip(&g.potential)
                .zip(&g.external_potential)
                .map(|((m, p), e)| m * (0.5 * p + e))
                .sum();
        }
        d.total = d.kinetic + d.thermal + d.potential;
        d
    }

    /// The energy that is conserved: `total + removed_energy` (the total itself when no source
    /// term changed the particle set).
    pub fn conserved(&self) -> f64 {
        self.total + self.removed_energy
    }

    /// The row as CSV (matching [`CSV_HEADER`]).
    pub fn csv_row(&self) -> String {
        format!(
            "{:.9e},{},{:.6e},{},{:.12e},{:.12e},{:.12e},{:.12e},{:.12e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.3}",
            self.time,
            self.step,
            self.dt,
            self.updates,
            self.kinetic,
            self.thermal,
            self.potential,
            self.total,
            self.removed_energy,
            self.momentum.x,
            self.momentum.y,
            self.momentum.z,
            self.angular_momentum.x,
            self.angular_momentum.y,
            self.angular_momentum.z,
            self.wall_time
        )
    }
}

/// The whole CSV file for a list of rows.
pub fn csv(rows: &[Diagnostics]) -> String {
    let mut s = String::with_capacity(200 * (rows.len() + 1));
    s.push_str(CSV_HEADER);
    s.push('\n');
    for r in rows {
        s.push_str(&r.csv_row());
        s.push('\n');
    }
    s
}

/// Parses an `energy.csv` written by [`csv`] (or any CSV whose header names at least
/// `time,kinetic,thermal,potential,total`). Returns `(time, kinetic, thermal, potential, total)`.
pub fn parse_energy_csv(text: &str) -> Result<Vec<[f64; 5]>, String> {
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().ok_or("empty file")?.split(',').map(str::trim).collect();
    let col = |name: &str| header.iter().position(|h| *h == name).ok_or(format!("no `{name}` column"));
    let idx = [col("time")?, col("kinetic")?, col("thermal")?, col("potential")?, col("total")?];
    let mut rows = Vec::new();
    for (k, line) in lines.enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').collect();
        let mut row = [0.0; 5];
        for (r, &c) in row.iter_mut().zip(&idx) {
            *r = fields
                .get(c)
                .ok_or(format!("line {}: too few columns", k + 2))?
                .trim()
                .parse()
                .map_err(|e| format!("line {}: {e}", k + 2))?;
        }
        rows.push(row);
    }
    Ok(rows)
}
