use glam::DVec3;

/// The spatial domain: open space, or a box `[min, min + length)` periodic along the axes
/// whose `periodic` flag is set (hydro test problems such as the Sod tube, periodic across the
/// tube). Separations use the minimum-image convention along periodic axes.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Domain {
    /// Lower corner of the box (ignored for non-periodic axes).
    pub min: DVec3,
    /// Box edge lengths (ignored for non-periodic axes).
    pub length: DVec3,
    /// Which axes wrap around.
    pub periodic: [bool; 3],
}

impl Default for Domain {
    fn default() -> Self {
        Self::open()
    }
}

impl Domain {
    /// Open (non-periodic) space.
    pub const fn open() -> Self {
        Self { min: DVec3::ZERO, length: DVec3::ONE, periodic: [false; 3] }
    }

    /// A box periodic along the flagged axes.
    pub fn periodic_box(min: DVec3, length: DVec3, periodic: [bool; 3]) -> Self {
        Self { min, length, periodic }
    }

    /// Half the shortest periodic edge (∞ in open space): kernel supports must stay below it,
    /// because every pair is taken once, at its minimum image.
    #[inline]
    pub fn largest_support(&self) -> f64 {
        (0..3).filter(|&k| self.periodic[k]).map(|k| 0.5 * self.length[k]).fold(f64::INFINITY, f64::min)
    }

    /// True if any axis is periodic.
    #[inline]
    pub fn is_periodic(&self) -> bool {
        self.periodic.iter().any(|&p| p)
    }

    /// Minimum-image separation vector `a − b`.
    #[inline(always)]
    pub fn separation(&self, a: DVec3, b: DVec3) -> DVec3 {
        let mut d = a - b;
        if self.is_periodic() {
            for k in 0..3 {
                if self.periodic[k] {
                    let l = self.length[k];
                    d[k] -= l * (d[k] / l).round();
                }
            }
        }
        d
    }

    /// Wraps a position back into the box along periodic axes.
    #[inline]
    pub fn wrap(&self, p: DVec3) -> DVec3 {
        let mut q = p;
        for k in 0..3 {
            if self.periodic[k] {
                let l = self.length[k];
                q[k] = self.min[k] + (q[k] - self.min[k]).rem_euclid(l);
                // rem_euclid can return exactly l for tiny negative inputs; keep q < min + l.
                if q[k] >= self.min[k] + l {
                    q[k] = self.min[k];
                }
            }
        }
        q
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimum_image_and_wrap() {
        let d = Domain::periodic_box(DVec3::ZERO, DVec3::new(1.0, 2.0, 1.0), [true, true, false]);
        let s = d.separation(DVec3::new(0.95, 0.1, 0.9), DVec3::new(0.05, 1.9, 0.1));
        assert!((s - DVec3::new(-0.1, 0.2, 0.8)).length() < 1e-12);
        let w = d.wrap(DVec3::new(-0.25, 4.5, 3.0));
        assert!((w - DVec3::new(0.75, 0.5, 3.0)).length() < 1e-12);
    }
}
