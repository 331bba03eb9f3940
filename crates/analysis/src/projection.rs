//! Projections of the gas onto images.

/// Footprints wider than this many pixels are not visited beyond the image (their deposit is
/// not renormalised; [`column_density`]).
const LARGE_FOOTPRINT: i64 = 64;

/// Column-density map Σ(x, y) = Σ_j m_j W₂(|R − R_j|, h_j) of gas particles projected along
/// z, on a `pixels` × `pixels` grid covering `[−extent, extent]²`, where W₂ is the kernel
/// integrated through z (tabulated once by quadrature). Returns the grid, row-major from
/// y = −extent.
pub fn column_density(
    particles: &treesph_core::Particles,
    kernel: treesph_kernels::KernelKind,
    extent: f64,
    pixels: usize,
) -> Vec<f64> {
    // W₂(q) h² for q ∈ [0, 1]: ∫ W(√(R² + z²), h) dz with h = 1, 1024 samples, 512 z steps.
    const TABLE: usize = 1024;
    let table: Vec<f64> = (0..=TABLE)
        .map(|k| {
            let q = k as f64 / TABLE as f64;
            let zmax = (1.0 - q * q).max(0.0).sqrt();
            let steps = 512;
            let dz = zmax / steps as f64;
            2.0 * (0..steps)
                .map(|s| kernel.value((q * q + ((s as f64 + 0.5) * dz).powi(2)).sqrt(), 1.0) * dz)
                .sum::<f64>()
        })
        .collect();
    let mut grid = vec![0.0; pixels * pixels];
    let Some(gas) = &particles.gas else { return grid };
    let cell = 2.0 * extent / pixels as f64;
    let mut deposited = Vec::new();
    let image = 0..pixels as i64;
    for i in 0..gas.len() {
        let p = particles.positions[i];
        let h = gas.smoothing_length[i].max(0.5 * cell);
        let lo_x = ((p.x - h + extent) / cell).floor() as i64;
        let hi_x = ((p.x + h + extent) / cell).ceil() as i64;
        let lo_y = ((p.y - h + extent) / cell).floor() as i64;
        let hi_y = ((p.y + h + extent) / cell).ceil() as i64;
        if hi_x < 0 || hi_y < 0 || lo_x > pixels as i64 || lo_y > pixels as i64 {
            continue;
        }
        let norm = particles.masses[i] / (h * h);
        let weight = |ix: i64, iy: i64| {
            let cx = -extent + (ix as f64 + 0.5) * cell;
            let cy = -extent + (iy as f64 + 0.5) * cell;
            let q = ((cx - p.x).powi(2) + (cy - p.y).powi(2)).sqrt() / h;
            // Linear interpolation in the table: a lookup of the sample below biased the sum
            // of a wide footprint by 2×10⁻³ (the test), which renormalisation alone hid.
            (q < 1.0).then(|| {
                let x = q * TABLE as f64;
                let k = x as usize;
                norm * (table[k] + (table[k + 1] - table[k]) * (x - k as f64))
            })
        };
        // Each particle's deposit is renormalised so that its whole footprint holds exactly its
        // mass (this matters when h is about a pixel). The pixels inside the image are
        // visited and, when the footprint reaches beyond the image, the rest only if the
        // footprint is small: a footprint of more than LARGE_FOOTPRINT pixels across samples
        // the kernel finely enough that its sum is the mass to within 10⁻⁴ (the test below),
        // and visiting it whole made an image of a cloud's centre, whose envelope particles
        // span hundreds of pixels each, cost seconds.
        let inside = lo_x >= 0 && lo_y >= 0 && hi_x <= pixels as i64 && hi_y <= pixels as i64;
        let small = (hi_x - lo_x).max(hi_y - lo_y) <= LARGE_FOOTPRINT;
        deposited.clear();
        let mut total = 0.0;
        for iy in lo_y.max(0)..hi_y.min(pixels as i64) {
            for ix in lo_x.max(0)..hi_x.min(pixels as i64) {
                if let Some(w) = weight(ix, iy) {
                    total += w * cell * cell;
                    deposited.push((iy as usize * pixels + ix as usize, w));
                }
            }
        }
        if !inside && small {
            for iy in lo_y..hi_y {
                for ix in lo_x..hi_x {
                    if !(image.contains(&ix) && image.contains(&iy)) {
                        if let Some(w) = weight(ix, iy) {
                            total += w * cell * cell;
                        }
                    }
                }
            }
        }
        // (A footprint with no weight has deposited only zeros, whatever the scale.)
        let scale = if (inside || small) && total > 0.0 { particles.masses[i] / total } else { 1.0 };
        for &(k, w) in &deposited {
            grid[k] += w * scale;
        }
    }
    grid
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;
    use treesph_core::{GasFields, Particles};
    use treesph_kernels::KernelKind;

    fn one_particle(x: f64, y: f64, h: f64) -> Particles {
        let mut particles = Particles::with_kinds(vec![DVec3::new(x, y, 0.0)], vec![DVec3::ZERO], vec![2.0], [1, 0, 0]);
        particles.gas = Some(GasFields::new(vec![1.0], vec![h]));
        particles
    }

    #[test]
    fn a_particle_deposits_its_mass_and_a_wide_one_cut_by_the_edge_its_share() {
        // A particle inside the image deposits exactly its mass (renormalised), whatever its
        // footprint. A footprint wider than LARGE_FOOTPRINT pixels is not renormalised: its
        // midpoint sum over the pixels is the mass to the sampling error of the kernel (at h = 40
        // pixels half a particle centred on the edge came out 1 + 9.4×10⁻⁷ and 1 + 1.1×10⁻⁶ of
        // half its mass, cubic spline and Wendland C2), so such a particle cut by the image's
        // edge deposits its share: here to 10⁻⁴ at the smallest h not renormalised. Renormalising by the pixels
        // inside the image would give the whole mass (a factor of 2 here).
        let (extent, pixels) = (1.0, 128);
        let cell = 2.0 * extent / pixels as f64;
        for kernel in [KernelKind::CubicSpline, KernelKind::WendlandC2] {
            for h in [0.3 * cell, 1.7 * cell, 40.0 * cell] {
                let grid = column_density(&one_particle(0.013, -0.021, h), kernel, extent, pixels);
                let mass: f64 = grid.iter().sum::<f64>() * cell * cell;
                assert!((mass - 2.0).abs() < 1e-12, "{kernel:?}, h = {h}: {mass}");
            }
            // A footprint just over LARGE_FOOTPRINT pixels across (h of 32.5 pixels).
            let h = 32.5 * cell;
            let grid = column_density(&one_particle(0.0, 0.0, h), kernel, extent, pixels);
            let renormalised: f64 = grid.iter().sum::<f64>() * cell * cell;
            assert!((renormalised - 2.0).abs() < 1e-12);
            let half = column_density(&one_particle(extent, 0.0, h), kernel, extent, pixels);
            let share: f64 = half.iter().sum::<f64>() * cell * cell;
            assert!((share - 1.0).abs() < 1e-4, "{kernel:?}: half a wide particle holds {share}");
        }
    }
}
