//! Robot footprint (a disc) against the world's solid cells.
//!
//! For the simulator a world cell is solid unless it is known free: an occupied cell is a
//! wall, and so is an unknown one (log-odds 0) and everything outside the grid. A world map
//! built by SLAM leaves unknown what no lidar ever reached: the inside of walls and furniture
//! and what lies beyond the outer walls, all of it places a real robot can neither drive into
//! nor see through.

use crate::map::OccupancyGrid;

/// What a solid world cell is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Solid {
    /// An occupied cell: a wall.
    Wall,
    /// An unknown cell (log-odds 0).
    Unknown,
    /// Outside the grid.
    Outside,
}

/// Whether a world cell's log-odds is solid for the simulator: anything not known free.
pub fn is_solid(log_odds: i8) -> bool {
    log_odds >= 0
}

/// What cell (cx, cy) of `world` is, when solid; None when it is free.
pub fn solid_cell(world: &OccupancyGrid, cx: i64, cy: i64) -> Option<Solid> {
    match world.cell(cx, cy) {
        None => Some(Solid::Outside),
        Some(&v) if v > 0 => Some(Solid::Wall),
        Some(&v) if is_solid(v) => Some(Solid::Unknown),
        Some(_) => None,
    }
}

/// What a disc of `radius_m` at `(x_m, y_m)` overlaps: a wall cell when it overlaps any,
/// else an unknown cell, else the outside; None when it lies in free cells only.
pub fn disc_contact(grid: &OccupancyGrid, x_m: f64, y_m: f64, radius_m: f64) -> Option<Solid> {
    let res = grid.resolution_m;
    let min_x = ((x_m - radius_m - grid.origin_x_m) / res).floor() as i64;
    let max_x = ((x_m + radius_m - grid.origin_x_m) / res).floor() as i64;
    let min_y = ((y_m - radius_m - grid.origin_y_m) / res).floor() as i64;
    let max_y = ((y_m + radius_m - grid.origin_y_m) / res).floor() as i64;
    let mut contact = None;
    for cy in min_y..=max_y {
        for cx in min_x..=max_x {
            let Some(solid) = solid_cell(grid, cx, cy) else {
                continue;
            };
            // Closest point of the cell square to the disc centre.
            let x0 = grid.origin_x_m + cx as f64 * res;
            let y0 = grid.origin_y_m + cy as f64 * res;
            let nx = x_m.clamp(x0, x0 + res);
            let ny = y_m.clamp(y0, y0 + res);
            if (nx - x_m).powi(2) + (ny - y_m).powi(2) < radius_m * radius_m {
                if solid == Solid::Wall {
                    return Some(Solid::Wall);
                }
                contact = match (contact, solid) {
                    (Some(Solid::Unknown), _) | (_, Solid::Unknown) => Some(Solid::Unknown),
                    _ => Some(solid),
                };
            }
        }
    }
    contact
}

/// True when a disc of `radius_m` at `(x_m, y_m)` overlaps any solid cell ([`solid_cell`]).
pub fn disc_collides(grid: &OccupancyGrid, x_m: f64, y_m: f64, radius_m: f64) -> bool {
    disc_contact(grid, x_m, y_m, radius_m).is_some()
}

/// At most one collision message per this much sim time, s.
pub const COLLISION_LOG_INTERVAL_S: f64 = 1.0;

/// Collisions logged as they happen, rate-limited: at most one message per
/// [`COLLISION_LOG_INTERVAL_S`] of sim time; the ones in between are counted and the count
/// goes with the next message.
#[derive(Clone, Debug, Default)]
pub struct CollisionLog {
    last_logged_s: Option<f64>,
    suppressed: u64,
}

impl CollisionLog {
    /// Count a collision at `time_s`: Some(n) when it is to be logged now, `n` being the
    /// collisions left unlogged since the last message; None when it is held back.
    pub fn admit(&mut self, time_s: f64) -> Option<u64> {
        match self.last_logged_s {
            Some(last) if time_s - last < COLLISION_LOG_INTERVAL_S => {
                self.suppressed += 1;
                None
            }
            _ => {
                self.last_logged_s = Some(time_s);
                Some(std::mem::take(&mut self.suppressed))
            }
        }
    }

    /// Count a collision at sim time `time_s` with the robot at `(x_m, y_m)`, and warn of it
    /// unless one was logged less than the interval ago.
    pub fn record(&mut self, time_s: f64, x_m: f64, y_m: f64) {
        if let Some(held_back) = self.admit(time_s) {
            if held_back > 0 {
                tracing::warn!(
                    "collision at t = {time_s:.2} s, robot at ({x_m:.3}, {y_m:.3}) m ({held_back} more since the last message)"
                );
            } else {
                tracing::warn!("collision at t = {time_s:.2} s, robot at ({x_m:.3}, {y_m:.3}) m");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn collision_messages_are_rate_limited_and_count_the_rest() {
        let mut log = CollisionLog::default();
        assert_eq!(log.admit(2.0), Some(0), "the first is logged");
        assert_eq!(log.admit(2.3), None);
        assert_eq!(log.admit(2.9), None);
        assert_eq!(
            log.admit(3.0),
            Some(2),
            "a second later, with the two held back"
        );
        assert_eq!(log.admit(10.0), Some(0));
    }

    #[test]
    fn touches_a_wall_only_within_the_radius() {
        let mut grid = OccupancyGrid::new(0.0, 0.0, 20, 20, 0.05);
        grid.cells.fill(-127);
        for y in 0..20 {
            grid.set(10, y, 127); // wall face at x = 0.5
        }
        assert!(!disc_collides(&grid, 0.39, 0.5, 0.1));
        assert!(disc_collides(&grid, 0.41, 0.5, 0.1));
        assert!(
            disc_collides(&grid, 0.52, 0.5, 0.1),
            "centre inside the wall"
        );
        assert_eq!(
            disc_contact(&grid, 5.0, 5.0, 0.1),
            Some(Solid::Outside),
            "outside the grid is solid"
        );
        assert_eq!(disc_contact(&grid, 0.05, 0.5, 0.1), Some(Solid::Outside));
    }

    #[test]
    fn unknown_cells_are_solid_and_walls_named_first() {
        let mut grid = OccupancyGrid::new(0.0, 0.0, 20, 20, 0.05);
        grid.cells.fill(-127);
        grid.set(5, 10, 0); // unknown cell at x 0.25..0.30, y 0.50..0.55
        grid.set(14, 10, 127); // wall at x 0.70..0.75
        assert_eq!(disc_contact(&grid, 0.5, 0.52, 0.1), None);
        assert_eq!(
            disc_contact(&grid, 0.36, 0.52, 0.1),
            Some(Solid::Unknown),
            "0.06 m from the unknown cell"
        );
        assert_eq!(disc_contact(&grid, 0.5, 0.52, 0.25), Some(Solid::Wall));
        assert!(is_solid(0) && is_solid(1) && !is_solid(-1));
    }
}
