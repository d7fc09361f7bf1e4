//! The log-odds occupancy grid: a [`Grid`] of `i8` cells, `> 0` occupied, `< 0` free, `0` unknown.

use super::grid::Grid;

/// Log-odds value written for an occupied cell loaded from a ROS map.
pub const LOG_ODDS_OCCUPIED: i8 = 127;
/// Log-odds value written for a free cell loaded from a ROS map.
pub const LOG_ODDS_FREE: i8 = -127;
/// Log-odds value of an unknown (never observed) cell.
pub const LOG_ODDS_UNKNOWN: i8 = 0;

/// PGM pixel written for an occupied cell (black).
pub const PIXEL_OCCUPIED: u8 = 0;
/// PGM pixel written for a free cell (near white, as Nav2's map_saver writes).
pub const PIXEL_FREE: u8 = 254;
/// PGM pixel written for an unknown cell (grey).
pub const PIXEL_UNKNOWN: u8 = 205;

/// Occupancy class of a log-odds cell (the sign of the value).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CellClass {
    /// log-odds < 0
    Free,
    /// log-odds == 0
    Unknown,
    /// log-odds > 0
    Occupied,
}

impl CellClass {
    /// Class of a log-odds value: `> 0` occupied, `< 0` free, `0` unknown.
    pub fn of(log_odds: i8) -> Self {
        match log_odds {
            v if v > 0 => CellClass::Occupied,
            v if v < 0 => CellClass::Free,
            _ => CellClass::Unknown,
        }
    }

    /// Canonical log-odds of this class: +127, -127 or 0.
    pub fn log_odds(self) -> i8 {
        match self {
            CellClass::Occupied => LOG_ODDS_OCCUPIED,
            CellClass::Free => LOG_ODDS_FREE,
            CellClass::Unknown => LOG_ODDS_UNKNOWN,
        }
    }

    /// PGM pixel written for this class: 0, 254 or 205.
    pub fn pixel(self) -> u8 {
        match self {
            CellClass::Occupied => PIXEL_OCCUPIED,
            CellClass::Free => PIXEL_FREE,
            CellClass::Unknown => PIXEL_UNKNOWN,
        }
    }
}

/// Log-odds occupancy grid: cells are i8 log-odds, `> 0` occupied, `< 0` free, `0` unknown;
/// row-major, x fastest, row 0 = bottom (smallest y). Out-of-grid cells read as unknown.
pub type OccupancyGrid = Grid<i8>;

impl Grid<i8> {
    /// Whether cell (x, y) is occupied (log-odds > 0); false outside the grid.
    pub fn is_occupied(&self, x: i64, y: i64) -> bool {
        self.get(x, y) > 0
    }

    /// Occupancy class of cell (x, y); unknown outside the grid.
    pub fn class(&self, x: i64, y: i64) -> CellClass {
        CellClass::of(self.get(x, y))
    }

    /// Adds `delta` to the log-odds of the cell at row-major `index`, saturating at i8's range
    /// (-128..=127), so that repeated evidence never wraps; ignored past the end.
    pub fn add_log_odds(&mut self, index: usize, delta: i8) {
        if let Some(c) = self.cells.get_mut(index) {
            *c = c.saturating_add(delta);
        }
    }

    /// [`Grid::add_log_odds`] for cell (x, y); ignored outside the grid.
    pub fn add_log_odds_at(&mut self, x: i64, y: i64, delta: i8) {
        if let Some(i) = self.geometry.checked_index(x, y) {
            self.add_log_odds(i, delta);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::test_support::*;
    use crate::map::*;
    #[allow(unused_imports)]
    use std::path::{Path, PathBuf};

    // --- grid ----------------------------------------------------------------------------------

    #[test]
    fn first_data_line_is_bottom_row() {
        let g = parse_map(SMALL, "small.map").unwrap();
        assert_eq!((g.width, g.height), (3, 2));
        assert_eq!(
            (g.origin_x_m, g.origin_y_m, g.resolution_m),
            (-1.0, -0.5, 0.5)
        );
        assert_eq!(g.cells, vec![1, 2, 3, -4, 0, 127]);
        // Row y = 0 is the first data line, x fastest.
        assert_eq!(g.get(0, 0), 1);
        assert_eq!(g.get(2, 0), 3);
        assert_eq!(g.get(0, 1), -4);
        assert_eq!(g.get(2, 1), 127);
        assert_eq!(g.index(2, 1), 5);
        // The bottom row is at the smallest global y.
        assert_eq!(g.cell_of(-0.9, -0.4), Some((0, 0)));
        assert_eq!(g.cell_of(0.4, 0.4), Some((2, 1)));
        assert!(g.is_occupied(2, 1));
        assert!(g.is_occupied(0, 0));
        assert!(!g.is_occupied(1, 1));
        assert_eq!(g.class(0, 1), CellClass::Free);
        assert_eq!(g.width_m(), 1.5);
        assert_eq!(g.height_m(), 1.0);
    }

    #[test]
    fn get_set_outside_grid() {
        let mut g = OccupancyGrid::new(0.0, 0.0, 4, 3, 0.1);
        assert_eq!(g.cells.len(), 12);
        assert!(g.cells.iter().all(|&c| c == 0));
        g.set(3, 2, 9);
        assert_eq!(g.get(3, 2), 9);
        assert_eq!(g.cells[11], 9);
        for (x, y) in [(-1, 0), (0, -1), (4, 0), (0, 3), (i64::MIN, i64::MAX)] {
            assert!(!g.in_bounds(x, y));
            g.set(x, y, 5);
            assert_eq!(g.get(x, y), 0);
            assert!(!g.is_occupied(x, y));
        }
        assert_eq!(g.cells.iter().filter(|&&c| c != 0).count(), 1);
        // Inconsistent cells vector: no panic.
        g.cells.truncate(2);
        assert_eq!(g.get(3, 2), 0);
        g.set(3, 2, 1);
        let _ = write_map(&g);
        let _ = write_ros_map(&g, "x.pgm");
    }

    #[test]
    fn cell_of_truncates_and_rejects_negative_offsets() {
        let g = OccupancyGrid::new(-5.0, -5.0, 200, 200, 0.05);
        assert_eq!(g.cell_of(-5.0, -5.0), Some((0, 0)));
        assert_eq!(g.cell_of(-4.951, -4.999), Some((0, 0)));
        assert_eq!(g.cell_of(0.0, 0.0), Some((100, 100)));
        assert_eq!(g.cell_of(0.074, 0.026), Some((101, 100)));
        assert_eq!(g.cell_of(4.999, 4.999), Some((199, 199)));
        // Just outside on the low side: C++ truncation would give 0, we say outside.
        assert_eq!(g.cell_of(-5.01, 0.0), None);
        assert_eq!(g.cell_of(0.0, -5.0001), None);
        assert_eq!(g.cell_of(-5.049, -5.049), None);
        // High side.
        assert_eq!(g.cell_of(5.0, 0.0), None);
        assert_eq!(g.cell_of(0.0, 5.2), None);
        assert_eq!(g.cell_of(f64::NAN, 0.0), None);
        assert_eq!(g.cell_of(0.0, f64::INFINITY), None);
        assert_eq!(g.cell_of(f64::NEG_INFINITY, 0.0), None);
    }

    #[test]
    fn cell_geometry() {
        let g = OccupancyGrid::new(-5.0, -7.5, 200, 300, 0.05);
        assert_eq!(g.cell_lower_left(0, 0), (-5.0, -7.5));
        let (x, y) = g.cell_lower_left(100, 150);
        assert!((x - 0.0).abs() < 1e-12 && (y - 0.0).abs() < 1e-12);
        let (cx, cy) = g.cell_center(0, 0);
        assert!((cx + 4.975).abs() < 1e-12 && (cy + 7.475).abs() < 1e-12);
        let (cx, cy) = g.cell_center(7, 11);
        assert_eq!(g.cell_of(cx, cy), Some((7, 11)));
        assert!((g.width_m() - 10.0).abs() < 1e-12 && (g.height_m() - 15.0).abs() < 1e-12);
    }
}
