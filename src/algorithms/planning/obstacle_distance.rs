//! The obstacle distance grid: the exact Euclidean distance, m, from every cell centre of an
//! occupancy grid to the nearest obstacle cell centre, from the linear-time distance transform.

use crate::algorithms::distance_transform::DistanceTransform;
use crate::map::{Grid, GridGeometry, OccupancyGrid};

/// Whether a log-odds cell is an obstacle for planning: occupied (`> 0`) always; unknown (`0`)
/// too when `unknown_is_obstacle` (the reference planner's `is_cell_occupied`, log-odds `>= 0`:
/// a robot does not drive where nobody has looked).
pub fn is_obstacle(log_odds: i8, unknown_is_obstacle: bool) -> bool {
    log_odds > obstacle_above(unknown_is_obstacle)
}

/// Log-odds above which a cell is an obstacle: one comparison per cell, no branch.
fn obstacle_above(unknown_is_obstacle: bool) -> i8 {
    if unknown_is_obstacle { -1 } else { 0 }
}

/// Distance from every cell centre of a map to the nearest obstacle cell centre, m
/// ([`is_obstacle`]). When unknown cells are obstacles, so is everything outside the map (it
/// reads as unknown): a cell next to the map's edge is one cell from an obstacle. Otherwise
/// the outside is free, as in the reference A* test. `f32::INFINITY` where there is no
/// obstacle at all.
#[derive(Clone, Debug)]
pub struct ObstacleDistanceGrid {
    /// The distances, m, on the map's geometry.
    pub distance_m: Grid<f32>,
    /// Whether unknown cells (and the outside) counted as obstacles.
    pub unknown_is_obstacle: bool,
    /// Buffers of the transform, kept for the next recompute.
    transform: DistanceTransform,
    /// Distance of each column to the left or right edge, m (see [`clamp_to_border`]).
    column_edge_m: Vec<f32>,
}

impl Default for ObstacleDistanceGrid {
    /// An empty grid (no cells); [`ObstacleDistanceGrid::compute`] sizes it.
    fn default() -> Self {
        Self {
            distance_m: Grid::filled(GridGeometry::new(0.0, 0.0, 0, 0, 1.0), 0.0),
            unknown_is_obstacle: false,
            transform: DistanceTransform::new(),
            column_edge_m: Vec::new(),
        }
    }
}

impl ObstacleDistanceGrid {
    /// The distance grid of `map`.
    pub fn from_map(map: &OccupancyGrid, unknown_is_obstacle: bool) -> Self {
        let mut grid = Self::default();
        grid.compute(map, unknown_is_obstacle);
        grid
    }

    /// Recomputes the distances for `map` (after the map changed), reusing the buffers:
    /// once grown to the map's size this allocates nothing.
    pub fn compute(&mut self, map: &OccupancyGrid, unknown_is_obstacle: bool) {
        self.unknown_is_obstacle = unknown_is_obstacle;
        let above = obstacle_above(unknown_is_obstacle);
        self.transform
            .compute(map, |&v| v > above, &mut self.distance_m);
        if unknown_is_obstacle {
            clamp_to_border(&mut self.distance_m, &mut self.column_edge_m);
        }
    }

    /// Distance of cell (x, y) to the nearest obstacle, m; `None` outside the grid.
    pub fn get(&self, x: i64, y: i64) -> Option<f32> {
        self.distance_m.cell(x, y).copied()
    }
}

/// Caps every distance at the distance to the nearest cell outside the grid: the cell beside
/// it on the nearest side, straight across the edge. `column_edge_m` is a reused buffer.
fn clamp_to_border(distance: &mut Grid<f32>, column_edge_m: &mut Vec<f32>) {
    let (width, height, res) = (distance.width, distance.height, distance.resolution_m);
    if width == 0 {
        return;
    }
    // The same arithmetic as the transform's, so that equal cell distances give equal metres.
    let metres = |cells: usize| (cells as f64 * res) as f32;
    column_edge_m.clear();
    column_edge_m.extend((0..width).map(|x| metres((x + 1).min(width - x))));
    for (y, row) in distance.cells.chunks_mut(width).enumerate() {
        let row_edge = metres((y + 1).min(height - y));
        // A plain min per cell: vectorised.
        for (d, &column_edge) in row.iter_mut().zip(column_edge_m.iter()) {
            *d = d.min(column_edge.min(row_edge));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute_force(map: &OccupancyGrid, unknown_is_obstacle: bool, x: i64, y: i64) -> f32 {
        let (w, h) = (map.width as i64, map.height as i64);
        let mut best = f64::INFINITY;
        // Outside cells within a margin of one cell are enough: the nearest outside cell is
        // always adjacent to the edge.
        for oy in -1..=h {
            for ox in -1..=w {
                let inside = map.in_bounds(ox, oy);
                let obstacle = if inside {
                    is_obstacle(map.get(ox, oy), unknown_is_obstacle)
                } else {
                    unknown_is_obstacle
                };
                if obstacle {
                    let (dx, dy) = ((ox - x) as f64, (oy - y) as f64);
                    best = best.min((dx * dx + dy * dy).sqrt() * map.resolution_m);
                }
            }
        }
        best as f32
    }

    #[test]
    fn unknown_and_outside_count_as_the_rule_says() {
        let mut map = OccupancyGrid::new(-1.0, -1.0, 7, 5, 0.05);
        map.fill(-100);
        map.set(3, 2, 0); // unknown
        map.set(6, 0, 40); // occupied
        for unknown_is_obstacle in [false, true] {
            let grid = ObstacleDistanceGrid::from_map(&map, unknown_is_obstacle);
            assert_eq!(grid.distance_m.geometry, map.geometry);
            for y in 0..5 {
                for x in 0..7 {
                    let want = brute_force(&map, unknown_is_obstacle, x, y);
                    assert_eq!(
                        grid.get(x, y),
                        Some(want),
                        "({x}, {y}) {unknown_is_obstacle}"
                    );
                }
            }
        }
        let free_outside = ObstacleDistanceGrid::from_map(&map, false);
        assert_eq!(free_outside.get(3, 2), Some((13.0f64.sqrt() * 0.05) as f32));
        assert_eq!(free_outside.get(-1, 0), None);
        let unknown_blocks = ObstacleDistanceGrid::from_map(&map, true);
        assert_eq!(unknown_blocks.get(3, 2), Some(0.0));
        assert_eq!(unknown_blocks.get(0, 4), Some(0.05f32));
        // No obstacle at all: infinite, unless the outside is one.
        let mut open = OccupancyGrid::new(0.0, 0.0, 3, 3, 0.1);
        open.fill(-1);
        let grid = ObstacleDistanceGrid::from_map(&open, false);
        assert!(grid.distance_m.iter().all(|d| d.is_infinite()));
        let grid = ObstacleDistanceGrid::from_map(&open, true);
        assert_eq!(grid.get(1, 1), Some((2.0 * 0.1) as f32));
    }

    #[test]
    fn recompute_reuses_and_follows_the_new_map() {
        let mut map = OccupancyGrid::new(0.0, 0.0, 6, 6, 0.05);
        map.fill(-5);
        let mut grid = ObstacleDistanceGrid::from_map(&map, true);
        map.set(2, 2, 100);
        grid.compute(&map, false);
        assert_eq!(grid.get(2, 2), Some(0.0));
        assert_eq!(grid.get(5, 2), Some((3.0 * 0.05) as f32));
        assert!(!grid.unknown_is_obstacle);
        let empty = OccupancyGrid::new(0.0, 0.0, 0, 0, 0.05);
        grid.compute(&empty, true);
        assert!(grid.distance_m.cells.is_empty());
    }
}
