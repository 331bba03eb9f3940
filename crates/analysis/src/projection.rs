//! Projections of the gas onto images.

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
    for i in 0..gas.len() {
        let p = particles.positions[i];
        let h = gas.smoothing_length[i].max(0.5 * cell);
        // The whole footprint is visited so that the normalisation sees the whole kernel;
        // only the pixels inside the image receive mass.
        let lo_x = ((p.x - h + extent) / cell).floor() as i64;
        let hi_x = ((p.x + h + extent) / cell).ceil() as i64;
        let lo_y = ((p.y - h + extent) / cell).floor() as i64;
        let hi_y = ((p.y + h + extent) / cell).ceil() as i64;
        if hi_x < 0 || hi_y < 0 || lo_x > pixels as i64 || lo_y > pixels as i64 {
            continue;
        }
        let norm = particles.masses[i] / (h * h);
        deposited.clear();
        let mut total = 0.0;
        for iy in lo_y..hi_y {
            for ix in lo_x..hi_x {
                let cx = -extent + (ix as f64 + 0.5) * cell;
                let cy = -extent + (iy as f64 + 0.5) * cell;
                let q = ((cx - p.x).powi(2) + (cy - p.y).powi(2)).sqrt() / h;
                if q < 1.0 {
                    let w = norm * table[(q * TABLE as f64) as usize];
                    total += w * cell * cell;
                    if (0..pixels as i64).contains(&ix) && (0..pixels as i64).contains(&iy) {
                        deposited.push((iy as usize * pixels + ix as usize, w));
                    }
                }
            }
        }
        // Renormalise so each particle's whole footprint holds exactly its mass (matters when
        // h ~ a pixel).
        if total > 0.0 {
            let scale = particles.masses[i] / total;
            for &(k, w) in &deposited {
                grid[k] += w * scale;
            }
        }
    }
    grid
}
