//! The free space the robot can reach from its start: every cell whose centre is farther than
//! the robot's radius from any solid world cell (a wall, an unknown cell or the outside: see
//! [`crate::sim::collision`]), joined to the start's cell through such cells. A goal or kidnap
//! pose outside it could only be reached through a wall.

use crate::algorithms::planning::ObstacleDistanceGrid;
use crate::map::{Grid, OccupancyGrid};
use std::collections::VecDeque;

/// The cells reachable from a start, for checking a place before the run.
#[derive(Clone, Debug)]
pub struct Reachable {
    reached: Grid<bool>,
}

impl Reachable {
    /// The cells the robot's disc of `radius_m` can reach in `world` from `(x_m, y_m)` (a
    /// place its disc fits, [`crate::sim::collision::disc_collides`] false), 8-connected.
    pub fn from_start(world: &OccupancyGrid, x_m: f64, y_m: f64, radius_m: f64) -> Self {
        // Unknown cells and the outside are obstacles, as they are solid for the simulator.
        let distance = ObstacleDistanceGrid::from_map(world, true);
        let mut reached = Grid::filled(*world.geometry(), false);
        let mut queue = VecDeque::new();
        // The start's own cell centre may lie nearer a wall than the start itself: the start
        // was checked exactly, so its cell counts whatever its centre's distance.
        if let Some((x, y)) = world.cell_of(x_m, y_m)
            && let Some(cell) = reached.cell_mut(x, y)
        {
            *cell = true;
            queue.push_back((x, y));
        }
        // Compared in the grid's f32: a distance of exactly the radius is not passable.
        let limit = radius_m as f32;
        let passable = |x: i64, y: i64| distance.get(x, y).is_some_and(|d| d > limit);
        while let Some((x, y)) = queue.pop_front() {
            for (dx, dy) in crate::map::NEIGHBOURS_8 {
                let (nx, ny) = (x + dx, y + dy);
                if !passable(nx, ny) {
                    continue;
                }
                if let Some(cell) = reached.cell_mut(nx, ny)
                    && !*cell
                {
                    *cell = true;
                    queue.push_back((nx, ny));
                }
            }
        }
        Self { reached }
    }

    /// Whether the robot can get to `(x_m, y_m)`: its cell or one next to it is reached (the
    /// place itself is checked exactly by the caller, so a cell centre a little nearer a wall
    /// than the place does not refuse it).
    pub fn contains(&self, x_m: f64, y_m: f64) -> bool {
        let Some((x, y)) = self.reached.geometry().cell_of(x_m, y_m) else {
            return false;
        };
        std::iter::once((0, 0))
            .chain(crate::map::NEIGHBOURS_8)
            .any(|(dx, dy)| self.reached.cell(x + dx, y + dy).copied().unwrap_or(false))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two 1 m x 1 m rooms side by side, walled, with a wall between them at x 1.0..1.05
    /// that has a doorway of `door_cells` cells.
    fn two_rooms(door_cells: i64) -> OccupancyGrid {
        let mut w = OccupancyGrid::new(0.0, 0.0, 42, 22, 0.05);
        w.cells.fill(-127);
        for x in 0..42 {
            w.set(x, 0, 127);
            w.set(x, 21, 127);
        }
        for y in 0..22 {
            w.set(0, y, 127);
            w.set(41, y, 127);
            if !(8..8 + door_cells).contains(&y) {
                w.set(20, y, 127);
            }
        }
        w
    }

    #[test]
    fn a_room_behind_a_door_too_narrow_for_the_robot_is_not_reached() {
        let open = Reachable::from_start(&two_rooms(8), 0.5, 0.5, 0.1);
        assert!(open.contains(1.5, 0.5), "0.4 m door");
        assert!(open.contains(0.3, 0.3));
        let shut = Reachable::from_start(&two_rooms(3), 0.5, 0.5, 0.1);
        assert!(!shut.contains(1.5, 0.5), "0.15 m door");
        assert!(shut.contains(0.8, 0.8));
        assert!(!shut.contains(5.0, 0.5), "outside the world");
        let mut unknown = two_rooms(8);
        for y in 8..16 {
            unknown.set(20, y, 0); // the doorway unknown: shut for the simulator
        }
        let shut = Reachable::from_start(&unknown, 0.5, 0.5, 0.1);
        assert!(!shut.contains(1.7, 0.5));
    }
}
