//! Where a grid lies in the world: origin, cell size and extent, and the conversions between
//! cells and world coordinates.

/// The 8 neighbours of a grid cell, as (dx, dy): the 4 sides first, then the diagonals.
pub const NEIGHBOURS_8: [(i64, i64); 8] = [
    (1, 0),
    (-1, 0),
    (0, 1),
    (0, -1),
    (1, 1),
    (1, -1),
    (-1, 1),
    (-1, -1),
];

/// Geometry of an axis-aligned grid of square cells, row-major with x fastest and row 0 at the
/// bottom (smallest global y).
///
/// `origin_x_m`/`origin_y_m` are the global coordinates of the lower-left corner of cell (0, 0).
/// Cell (x, y) covers `[origin_x + x * res, origin_x + (x + 1) * res)` and likewise in y.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GridGeometry {
    /// Global x of the lower-left corner of cell (0, 0), m.
    pub origin_x_m: f64,
    /// Global y of the lower-left corner of cell (0, 0), m.
    pub origin_y_m: f64,
    /// Number of cells along x.
    pub width: usize,
    /// Number of cells along y.
    pub height: usize,
    /// Side of one cell, m.
    pub resolution_m: f64,
}

impl GridGeometry {
    /// A geometry of `width` x `height` cells of `resolution_m` from `(origin_x_m, origin_y_m)`.
    pub fn new(
        origin_x_m: f64,
        origin_y_m: f64,
        width: usize,
        height: usize,
        resolution_m: f64,
    ) -> Self {
        GridGeometry {
            origin_x_m,
            origin_y_m,
            width,
            height,
            resolution_m,
        }
    }

    /// Number of cells, `width * height` (saturating, so that absurd sizes never overflow).
    pub fn cell_count(&self) -> usize {
        self.width.saturating_mul(self.height)
    }

    /// Row-major index of cell (x, y): `y * width + x`. No bounds check.
    pub fn index(&self, x: usize, y: usize) -> usize {
        y * self.width + x
    }

    /// Cell (x, y) of a row-major index (the inverse of [`GridGeometry::index`]).
    pub fn cell_at(&self, index: usize) -> (usize, usize) {
        match self.width {
            0 => (0, 0),
            w => (index % w, index / w),
        }
    }

    /// Whether cell (x, y) lies inside the grid.
    pub fn in_bounds(&self, x: i64, y: i64) -> bool {
        x >= 0 && y >= 0 && (x as u64) < self.width as u64 && (y as u64) < self.height as u64
    }

    /// Row-major index of cell (x, y), or `None` outside the grid.
    pub fn checked_index(&self, x: i64, y: i64) -> Option<usize> {
        if self.in_bounds(x, y) {
            Some(self.index(x as usize, y as usize))
        } else {
            None
        }
    }

    /// Global point `(gx, gy)` in continuous cell units: `(g - origin) / res` per axis, so that
    /// cell (x, y) covers `[x, x + 1) x [y, y + 1)`.
    pub fn world_to_grid(&self, gx: f64, gy: f64) -> (f64, f64) {
        (
            (gx - self.origin_x_m) / self.resolution_m,
            (gy - self.origin_y_m) / self.resolution_m,
        )
    }

    /// Cell containing global point (gx, gy): `trunc((g - origin) / res)` per axis, or `None` when the
    /// point is outside the grid (or NaN). The bounds check is done on the float, so points just left of
    /// or below the origin (offset in (-1, 0) cells) are outside, not truncated into cell 0.
    pub fn cell_of(&self, gx: f64, gy: f64) -> Option<(i64, i64)> {
        let (fx, fy) = self.world_to_grid(gx, gy);
        // Written so that NaN fails the test.
        let inside = fx >= 0.0 && fy >= 0.0 && fx < self.width as f64 && fy < self.height as f64;
        if !inside {
            return None;
        }
        let (x, y) = (fx.trunc() as i64, fy.trunc() as i64);
        self.in_bounds(x, y).then_some((x, y))
    }

    /// Global coordinates of the lower-left corner of cell (x, y): `origin + (x, y) * res`.
    pub fn cell_lower_left(&self, x: i64, y: i64) -> (f64, f64) {
        (
            self.origin_x_m + x as f64 * self.resolution_m,
            self.origin_y_m + y as f64 * self.resolution_m,
        )
    }

    /// Global coordinates of the centre of cell (x, y).
    pub fn cell_center(&self, x: i64, y: i64) -> (f64, f64) {
        (
            self.origin_x_m + (x as f64 + 0.5) * self.resolution_m,
            self.origin_y_m + (y as f64 + 0.5) * self.resolution_m,
        )
    }

    /// Width of the grid in metres.
    pub fn width_m(&self) -> f64 {
        self.width as f64 * self.resolution_m
    }

    /// Height of the grid in metres.
    pub fn height_m(&self) -> f64 {
        self.height as f64 * self.resolution_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn index_and_cell_at_are_inverse() {
        let g = GridGeometry::new(0.0, 0.0, 7, 5, 0.1);
        assert_eq!(g.cell_count(), 35);
        for i in 0..35 {
            let (x, y) = g.cell_at(i);
            assert_eq!(g.index(x, y), i);
            assert_eq!(g.checked_index(x as i64, y as i64), Some(i));
        }
        assert_eq!(g.checked_index(7, 0), None);
        assert_eq!(g.checked_index(0, -1), None);
        assert_eq!(GridGeometry::new(0.0, 0.0, 0, 5, 0.1).cell_at(3), (0, 0));
        assert_eq!(
            GridGeometry::new(0.0, 0.0, usize::MAX, 3, 0.1).cell_count(),
            usize::MAX
        );
    }

    #[test]
    fn world_to_grid_is_in_cell_units() {
        let g = GridGeometry::new(-1.0, 2.0, 10, 10, 0.5);
        assert_eq!(g.world_to_grid(-1.0, 2.0), (0.0, 0.0));
        assert_eq!(g.world_to_grid(0.25, 3.0), (2.5, 2.0));
        let (x, y) = g.cell_center(3, 4);
        let (fx, fy) = g.world_to_grid(x, y);
        assert_eq!((fx.floor(), fy.floor()), (3.0, 4.0));
    }
}
