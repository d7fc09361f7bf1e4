//! Ray casting through an occupancy grid (Amanatides & Woo voxel traversal).

use crate::map::OccupancyGrid;

/// Distance (m) from `(x_m, y_m)` along `angle_rad` to the first occupied cell, if one lies
/// within `max_range_m`. Cells outside the grid are free space (no return).
pub fn cast_ray(
    grid: &OccupancyGrid,
    x_m: f64,
    y_m: f64,
    angle_rad: f64,
    max_range_m: f64,
) -> Option<f64> {
    let res = grid.resolution_m;
    // Work in cell units.
    let gx = (x_m - grid.origin_x_m) / res;
    let gy = (y_m - grid.origin_y_m) / res;
    let (dy, dx) = angle_rad.sin_cos();
    let max_t = max_range_m / res;
    let mut cx = gx.floor() as i64;
    let mut cy = gy.floor() as i64;
    if grid.is_occupied(cx, cy) {
        return Some(0.0);
    }
    let step_x: i64 = if dx > 0.0 { 1 } else { -1 };
    let step_y: i64 = if dy > 0.0 { 1 } else { -1 };
    let t_delta_x = if dx != 0.0 {
        (1.0 / dx).abs()
    } else {
        f64::INFINITY
    };
    let t_delta_y = if dy != 0.0 {
        (1.0 / dy).abs()
    } else {
        f64::INFINITY
    };
    let mut t_max_x = if dx > 0.0 {
        (cx as f64 + 1.0 - gx) * t_delta_x
    } else if dx < 0.0 {
        (gx - cx as f64) * t_delta_x
    } else {
        f64::INFINITY
    };
    let mut t_max_y = if dy > 0.0 {
        (cy as f64 + 1.0 - gy) * t_delta_y
    } else if dy < 0.0 {
        (gy - cy as f64) * t_delta_y
    } else {
        f64::INFINITY
    };
    let (w, h) = (grid.width as i64, grid.height as i64);
    loop {
        let t = if t_max_x < t_max_y {
            cx += step_x;
            let t = t_max_x;
            t_max_x += t_delta_x;
            t
        } else {
            cy += step_y;
            let t = t_max_y;
            t_max_y += t_delta_y;
            t
        };
        if t > max_t {
            return None;
        }
        // Leaving the grid moving away from it: nothing more to hit.
        if (cx < 0 && step_x < 0)
            || (cx >= w && step_x > 0)
            || (cy < 0 && step_y < 0)
            || (cy >= h && step_y > 0)
        {
            return None;
        }
        if grid.is_occupied(cx, cy) {
            return Some(t * res);
        }
    }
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
