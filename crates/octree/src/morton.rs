//! Morton (Z-order) keys: 21 bits per axis interleaved into a 63-bit key.

use glam::DVec3;
use rayon::prelude::*;

/// Bits per axis in a key.
pub const BITS_PER_AXIS: u32 = 21;
const CELLS: f64 = (1u64 << BITS_PER_AXIS) as f64;

/// Spreads the low 21 bits of `v` so that bit `b` lands at bit `3b`.
#[inline(always)]
fn spread(v: u64) -> u64 {
    let mut x = v & 0x1f_ffff;
    x = (x | (x << 32)) & 0x001f_0000_0000_ffff;
    x = (x | (x << 16)) & 0x001f_0000_ff00_00ff;
    x = (x | (x << 8)) & 0x100f_00f0_0f00_f00f;
    x = (x | (x << 4)) & 0x10c3_0c30_c30c_30c3;
    x = (x | (x << 2)) & 0x1249_2492_4924_9249;
    x
}

/// Morton key of `p` in the cube `[corner, corner + size)³`; points outside are clamped.
/// Bit layout per level: x in the highest of each bit triple, then y, then z.
#[inline(always)]
pub fn morton_key(p: DVec3, corner: DVec3, size: f64) -> u64 {
    let scale = CELLS / size;
    let cell = |x: f64| -> u64 { ((x * scale).floor().max(0.0) as u64).min((1 << BITS_PER_AXIS) - 1) };
    let d = p - corner;
    (spread(cell(d.x)) << 2) | (spread(cell(d.y)) << 1) | spread(cell(d.z))
}

/// Bounding cube `(corner, size)` of a set of finite points, padded so every point is strictly
/// inside. A degenerate set (one point, or all coincident) gets a small non-zero cube.
pub fn bounding_cube(points: &[DVec3]) -> (DVec3, f64) {
    if points.is_empty() {
        return (DVec3::ZERO, 1.0);
    }
    let (lo, hi) = points
        .par_iter()
        .fold(|| (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)), |(lo, hi), p| (lo.min(*p), hi.max(*p)))
        .reduce(|| (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)), |a, b| (a.0.min(b.0), a.1.max(b.1)));
    cube_around(lo, hi)
}

/// The padded cube `(corner, size)` around the box `[lo, hi]` of a non-empty set of finite
/// points (what [`bounding_cube`] returns for them; a distributed run reduces `lo` and `hi` over
/// its ranks first, so that every rank gets the same cube).
pub fn cube_around(lo: DVec3, hi: DVec3) -> (DVec3, f64) {
    let centre = 0.5 * (lo + hi);
    let extent = (hi - lo).max_element();
    // Pad by a relative 1e-9 so that the largest coordinate maps below the last cell edge;
    // for a degenerate set, use a cube relative to the coordinate scale (or 1 at the origin).
    let scale = centre.abs().max_element().max(extent);
    let size = if extent > 0.0 {
        extent * (1.0 + 1e-9) + 1e-300
    } else if scale > 0.0 {
        scale * 1e-6
    } else {
        1.0
    };
    (centre - DVec3::splat(0.5 * size), size)
}

/// The permutation that sorts `points` into Morton order: `order[k]` is the index of the
/// point that goes to slot `k`. Ties (coincident points) keep index order, so the result is
/// deterministic. Positions must be finite.
pub fn morton_order(points: &[DVec3]) -> Vec<u32> {
    let (corner, size) = bounding_cube(points);
    let mut keyed: Vec<(u64, u32)> =
        points.par_iter().enumerate().map(|(i, p)| (morton_key(*p, corner, size), i as u32)).collect();
    keyed.par_sort_unstable();
    keyed.into_iter().map(|(_, i)| i).collect()
}

/// The permutation that sorts each of the consecutive blocks of `points` (of lengths
/// `blocks`, summing to the point count) into Morton order on its own, every block staying in
/// place: how a particle store's kind blocks are sorted.
pub fn morton_order_in_blocks(points: &[DVec3], blocks: &[usize]) -> Vec<u32> {
    assert_eq!(blocks.iter().sum::<usize>(), points.len(), "blocks cover the points");
    let mut order = Vec::with_capacity(points.len());
    let mut start = 0;
    for &len in blocks {
        order.extend(morton_order(&points[start..start + len]).into_iter().map(|k| k + start as u32));
        start += len;
    }
    order
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_interleave_bits_in_xyz_order() {
        let size = 1.0;
        let half = DVec3::splat(0.5);
        // The first octant split is the top bit triple: x=1 → bit 62, y=1 → bit 61, z=1 → bit 60.
        assert_eq!(morton_key(DVec3::new(0.75, 0.25, 0.25), DVec3::ZERO, size) >> 60, 0b100);
        assert_eq!(morton_key(DVec3::new(0.25, 0.75, 0.25), DVec3::ZERO, size) >> 60, 0b010);
        assert_eq!(morton_key(DVec3::new(0.25, 0.25, 0.75), DVec3::ZERO, size) >> 60, 0b001);
        assert_eq!(morton_key(half + 0.1, DVec3::ZERO, size) >> 60, 0b111);
        // Clamping: outside points map to the edge cells instead of overflowing.
        assert_eq!(morton_key(DVec3::splat(-5.0), DVec3::ZERO, size), 0);
        assert_eq!(morton_key(DVec3::splat(5.0), DVec3::ZERO, size), (1u64 << 63) - 1);
    }

    #[test]
    fn degenerate_sets_get_a_valid_cube() {
        let (_, s) = bounding_cube(&[DVec3::new(3.0, 3.0, 3.0); 4]);
        assert!(s > 0.0 && s.is_finite());
        let (_, s) = bounding_cube(&[DVec3::ZERO]);
        assert_eq!(s, 1.0);
    }
}
