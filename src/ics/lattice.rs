//! Particle lattices: cubic (cell-centred) and relaxed glass, filling boxes at a given spacing.

use glam::DVec3;

/// How particles are laid out where a problem needs a uniform medium.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LatticeKind {
    /// Cell-centred cubic lattice: exact symmetry, but a preferred direction for shocks.
    #[default]
    Cubic,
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
}
