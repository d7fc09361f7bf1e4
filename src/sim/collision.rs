//! Robot footprint (a disc) against the world's occupied cells.

use crate::map::OccupancyGrid;

/// True when a disc of `radius_m` at `(x_m, y_m)` overlaps any occupied cell.
pub fn disc_collides(grid: &OccupancyGrid, x_m: f64, y_m: f64, radius_m: f64) -> bool {
    let res = grid.resolution_m;
    let min_x = ((x_m - radius_m - grid.origin_x_m) / res).floor() as i64;
    let max_x = ((x_m + radius_m - grid.origin_x_m) / res).floor() as i64;
    let min_y = ((y_m - radius_m - grid.origin_y_m) / res).floor() as i64;
    let max_y = ((y_m + radius_m - grid.origin_y_m) / res).floor() as i64;
    for cy in min_y..=max_y {
        for cx in min_x..=max_x {
            if !grid.is_occupied(cx, cy) {
                continue;
            }
            // Closest point of the cell square to the disc centre.
            let x0 = grid.origin_x_m + cx as f64 * res;
            let y0 = grid.origin_y_m + cy as f64 * res;
            let nx = x_m.clamp(x0, x0 + res);
            let ny = y_m.clamp(y0, y0 + res);
            if (nx - x_m).powi(2) + (ny - y_m).powi(2) < radius_m * radius_m {
                return true;
            }
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn touches_a_wall_only_within_the_radius() {
        let mut grid = OccupancyGrid::new(0.0, 0.0, 20, 20, 0.05);
        for y in 0..20 {
            grid.set(10, y, 127); // wall face at x = 0.5
        }
        assert!(!disc_collides(&grid, 0.39, 0.5, 0.1));
        assert!(disc_collides(&grid, 0.41, 0.5, 0.1));
        assert!(
            disc_collides(&grid, 0.52, 0.5, 0.1),
            "centre inside the wall"
        );
        assert!(
            !disc_collides(&grid, 5.0, 5.0, 0.1),
            "outside the grid is free"
        );
    }
}
