//! Ray casting through an occupancy grid, for the simulated lidar: the shared ray walker
//! ([`crate::algorithms::ray_walk`]) up to the first occupied cell.

use crate::algorithms::ray_walk::walk_segment;
use crate::map::OccupancyGrid;
use std::ops::ControlFlow;

/// Distance (m) from `(x_m, y_m)` along `angle_rad` to the first occupied cell, if one lies
/// within `max_range_m`: where the ray enters that cell (0 when it starts inside one). Cells
/// outside the grid are free space (no return).
pub fn cast_ray(
    grid: &OccupancyGrid,
    x_m: f64,
    y_m: f64,
    angle_rad: f64,
    max_range_m: f64,
) -> Option<f64> {
    let (dy, dx) = angle_rad.sin_cos();
    let end = (x_m + max_range_m * dx, y_m + max_range_m * dy);
    let mut hit = None;
    let _ = walk_segment(grid.geometry(), (x_m, y_m), end, |cell| {
        if grid.cells.get(cell.index).is_some_and(|&v| v > 0) {
            hit = Some(cell.entry_m);
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    });
    hit
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// 2 m x 2 m room of 0.05 m cells, origin (-1, -1), one-cell walls on the border.
    pub(crate) fn room() -> OccupancyGrid {
        let mut grid = OccupancyGrid::new(-1.0, -1.0, 40, 40, 0.05);
        for i in 0..40 {
            grid.set(i, 0, 127);
            grid.set(i, 39, 127);
            grid.set(0, i, 127);
            grid.set(39, i, 127);
        }
        grid
    }

    #[test]
    fn hits_walls_at_the_right_distance() {
        let grid = room();
        // Inner faces of the walls are at +-0.95 m.
        for (angle, expected) in [(0.0, 0.95), (PI / 2.0, 0.95), (PI, 0.95), (-PI / 2.0, 0.95)] {
            let r = cast_ray(&grid, 0.0, 0.0, angle, 5.0).expect("hit");
            assert!((r - expected).abs() < 1e-9, "angle {angle}: {r}");
        }
        let diagonal = cast_ray(&grid, 0.0, 0.0, PI / 4.0, 5.0).expect("hit");
        assert!((diagonal - 0.95 * 2f64.sqrt()).abs() < 1e-9, "{diagonal}");
        let off = cast_ray(&grid, 0.12, -0.3, 0.0, 5.0).expect("hit");
        assert!((off - 0.83).abs() < 1e-9, "{off}");
    }

    #[test]
    fn max_range_and_outside_the_grid_give_no_return() {
        let grid = room();
        assert!(cast_ray(&grid, 0.0, 0.0, 0.0, 0.5).is_none());
        assert!(cast_ray(&grid, 5.0, 5.0, 0.0, 50.0).is_none());
        assert_eq!(
            cast_ray(&grid, -0.98, 0.0, 0.0, 5.0),
            Some(0.0),
            "inside a wall"
        );
    }

    #[test]
    fn ray_from_outside_enters_the_grid() {
        let grid = room();
        let r = cast_ray(&grid, -2.0, 0.0, 0.0, 5.0).expect("hit outer wall face");
        assert!((r - 1.0).abs() < 1e-9, "{r}");
    }
}
