//! Particle lattices: cubic (cell-centred) and relaxed glass, filling boxes at a given spacing.

use glam::DVec3;

/// How particles are laid out where a problem needs a uniform medium.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, schemars::JsonSchema, Default)]
#[serde(rename_all = "snake_case")]
pub enum LatticeKind {
    /// Cell-centred cubic lattice: exact symmetry, but a preferred direction for shocks.
    #[default]
    Cubic,
    /// Face-centred cubic (close-packed) lattice: four points per cubic cell of side
    /// 4^{1/3} × spacing, so the number density is 1/spacing³ as for the others. Each point
    /// has 12 nearest neighbours at 0.89 × spacing; its lattice planes normal to an axis are
    /// 0.79 × spacing apart (cubic: 1.0), so a kernel sees 26 % more planes across its support
    /// and a flow that stretches the lattice along one axis biases the density sum less.
    ClosePacked,
    /// A relaxed "glass" (random start relaxed with repulsive SPH forces in a periodic cube,
    /// then tiled): isotropic, low noise. See [`super::glass::glass_tile`].
    Glass,
}

/// Number of cells along an axis of length `length` at `spacing` (at least 1).
pub fn cells(length: f64, spacing: f64) -> usize {
    (length / spacing).round().max(1.0) as usize
}

/// Cell-centred cubic lattice filling `[min, min + length)` with `n[k]` points per axis.
pub fn cubic_lattice(min: DVec3, length: DVec3, n: [usize; 3]) -> Vec<DVec3> {
    let d = DVec3::new(length.x / n[0] as f64, length.y / n[1] as f64, length.z / n[2] as f64);
    let mut points = Vec::with_capacity(n[0] * n[1] * n[2]);
    for i in 0..n[0] {
        for j in 0..n[1] {
            for k in 0..n[2] {
                points.push(min + DVec3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * d);
            }
        }
    }
    points
}

/// Fills the box `[min, min + length)` with mean interparticle spacing ≈ `spacing`, choosing
/// the number of points per axis so that the box is covered exactly (periodic-compatible).
/// A glass tile (unit cube, `tile.len()` points) is repeated and scaled per axis.
pub fn fill_box(min: DVec3, length: DVec3, spacing: f64, kind: LatticeKind, tile: &[DVec3]) -> Vec<DVec3> {
    match kind {
        LatticeKind::Cubic => {
            cubic_lattice(min, length, [cells(length.x, spacing), cells(length.y, spacing), cells(length.z, spacing)])
        }
        LatticeKind::ClosePacked => {
            let side = spacing * 4f64.cbrt();
            let n = [cells(length.x, side), cells(length.y, side), cells(length.z, side)];
            let cell = DVec3::new(length.x / n[0] as f64, length.y / n[1] as f64, length.z / n[2] as f64);
            let basis = [DVec3::ZERO, DVec3::new(0.5, 0.5, 0.0), DVec3::new(0.5, 0.0, 0.5), DVec3::new(0.0, 0.5, 0.5)];
            let mut points = Vec::with_capacity(4 * n[0] * n[1] * n[2]);
            for corner in cubic_lattice(DVec3::ZERO, DVec3::new(n[0] as f64, n[1] as f64, n[2] as f64), n) {
                // `cubic_lattice` gives cell centres; shift to the cell's lower corner + ¼ so the
                // basis stays strictly inside the box and the pattern is periodic.
                for b in basis {
                    points.push(min + (corner - DVec3::splat(0.25) + b) * cell);
                }
            }
            points
        }
        LatticeKind::Glass => {
            // Tiles of `tile.len()` points at the requested spacing cover the box and are
            // cropped to it, so the number density is exactly 1/spacing³ on average whatever
            // the box shape (no anisotropic stretching). Where a periodic box is not a whole
            // number of tiles, the crop leaves a seam at the box edge: a small local density
            // irregularity, like the glass's own disorder.
            let side = spacing * (tile.len() as f64).cbrt();
            let counts = [length.x, length.y, length.z].map(|l| (l / side).ceil().max(1.0) as usize);
            let mut points = Vec::with_capacity(tile.len() * counts.iter().product::<usize>());
            for i in 0..counts[0] {
                for j in 0..counts[1] {
                    for k in 0..counts[2] {
                        let offset = DVec3::new(i as f64, j as f64, k as f64);
                        points.extend(
                            tile.iter().map(|p| min + (offset + *p) * side).filter(|p| (*p - min).cmplt(length).all()),
                        );
                    }
                }
            }
            points
        }
    }
}

/// Points of a filled cube `[-radius, radius)³` (as [`fill_box`]) that lie inside the sphere.
pub fn fill_sphere(radius: f64, spacing: f64, kind: LatticeKind, tile: &[DVec3]) -> Vec<DVec3> {
    fill_box(DVec3::splat(-radius), DVec3::splat(2.0 * radius), spacing, kind, tile)
        .into_iter()
        .filter(|p| p.length() < radius)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cubic_lattice_fills_the_box_exactly() {
        let p = fill_box(DVec3::ZERO, DVec3::new(1.0, 0.5, 0.25), 0.05, LatticeKind::Cubic, &[]);
        assert_eq!(p.len(), 20 * 10 * 5);
        assert!(p.iter().all(|x| x.cmpge(DVec3::ZERO).all() && x.cmplt(DVec3::new(1.0, 0.5, 0.25)).all()));
    }

    #[test]
    fn close_packed_lattice_has_the_requested_density_and_twelve_nearest_neighbours() {
        // Side 1 at spacing 1/16: cells of 4^{1/3}/16 → 10 per axis, 4000 points (16³ = 4096
        // for the exact spacing; the whole-cell rounding changes the density by 2.4 %).
        let length = DVec3::ONE;
        let p = fill_box(DVec3::ZERO, length, 1.0 / 16.0, LatticeKind::ClosePacked, &[]);
        assert_eq!(p.len(), 4000);
        assert!(p.iter().all(|x| x.cmpge(DVec3::ZERO).all() && x.cmplt(length).all()));
        // Periodic nearest-neighbour distances of an interior point: 12 at a/√2 (a = 0.1).
        let centre = p[p.len() / 2 + 2];
        let periodic = |d: DVec3| d - (d + 0.5).floor();
        let mut d: Vec<f64> = p.iter().map(|x| periodic(*x - centre).length()).filter(|d| *d > 0.0).collect();
        d.sort_by(f64::total_cmp);
        let nearest = 0.1 / 2f64.sqrt();
        assert!(d[..12].iter().all(|x| (x - nearest).abs() < 1e-12), "{:?}", &d[..13]);
        assert!(d[12] > nearest * 1.3);
    }
}
