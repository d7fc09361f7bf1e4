//! Frontiers of a partly built map: free cells next to unknown ones, grouped into connected
//! clusters. Exploration drives towards them until none is left.
//!
//! Only unknown space that could hold a place for the robot is worth a trip: an unknown
//! pocket (4-connected unknown cells) in which no cell lies farther than the planner's radius
//! from every occupied cell would hold no safe cell even if all of it were free. The lidar
//! maps what it can see of such a pocket in passing; what stays unknown (the slot between a
//! box and a wall, the strip behind a gap in a wall's outline) cannot be seen from any place
//! the robot can reach, and driving to it only ends in a goal given up.

use crate::map::{CellClass, OccupancyGrid};

/// One frontier: a connected group (8-neighbourhood) of frontier cells.
#[derive(Clone, Debug, PartialEq)]
pub struct Frontier {
    /// Its cells (x, y).
    pub cells: Vec<(usize, usize)>,
    /// Centroid of the cells' centres, m.
    pub centroid_m: [f64; 2],
}

impl Frontier {
    /// Number of cells.
    pub fn len(&self) -> usize {
        self.cells.len()
    }

    /// Whether it has no cells.
    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }
}

/// Buffers reused between searches (the map is searched every few seconds).
#[derive(Clone, Debug, Default)]
pub struct FrontierSearch {
    /// Per cell: already grouped.
    seen: Vec<bool>,
    queue: Vec<usize>,
    /// Per cell: distance from its centre to the nearest occupied cell's centre or to the
    /// nearest cell centre outside the map, m (chamfer).
    clearance_m: Vec<f32>,
    /// Per cell: an unknown cell of a pocket that could hold a safe cell.
    roomy: Vec<bool>,
}

/// Whether cell `(x, y)` of `map` is a frontier cell: free, with an unknown 4-neighbour inside
/// the map (the map's edge is not a frontier: nothing lies beyond it to explore).
pub fn is_frontier_cell(map: &OccupancyGrid, x: usize, y: usize) -> bool {
    is_frontier_cell_where(map, x, y, |_| true)
}

/// [`is_frontier_cell`] counting only the unknown neighbours (by cell index) `open` accepts.
fn is_frontier_cell_where(
    map: &OccupancyGrid,
    x: usize,
    y: usize,
    open: impl Fn(usize) -> bool,
) -> bool {
    let g = map.geometry();
    let (w, h) = (g.width, g.height);
    if x >= w || y >= h || CellClass::of(map.cells[g.index(x, y)]) != CellClass::Free {
        return false;
    }
    let unknown = |nx: usize, ny: usize| {
        let i = g.index(nx, ny);
        CellClass::of(map.cells[i]) == CellClass::Unknown && open(i)
    };
    (x > 0 && unknown(x - 1, y))
        || (x + 1 < w && unknown(x + 1, y))
        || (y > 0 && unknown(x, y - 1))
        || (y + 1 < h && unknown(x, y + 1))
}

impl FrontierSearch {
    /// A search with empty buffers.
    pub fn new() -> Self {
        Self::default()
    }

    /// The frontiers of `map` with at least `min_cells` cells, largest first.
    pub fn find(&mut self, map: &OccupancyGrid, min_cells: usize) -> Vec<Frontier> {
        self.find_where(map, min_cells, |_| true)
    }

    /// The frontiers of `map` with at least `min_cells` cells, largest first, counting only
    /// the unknown cells of pockets that could hold a safe cell for a robot of
    /// `safe_radius_m`: some cell of the pocket farther than that from every occupied cell
    /// and from the map's edge (the outside of the map is an obstacle to the planner).
    pub fn find_roomy(
        &mut self,
        map: &OccupancyGrid,
        min_cells: usize,
        safe_radius_m: f64,
    ) -> Vec<Frontier> {
        self.mark_roomy_unknown(map, safe_radius_m);
        let roomy = std::mem::take(&mut self.roomy);
        let found = self.find_where(map, min_cells, |i| roomy[i]);
        self.roomy = roomy;
        found
    }

    /// Fill `roomy`: per cell, whether it is an unknown cell of a roomy pocket.
    fn mark_roomy_unknown(&mut self, map: &OccupancyGrid, safe_radius_m: f64) {
        let g = *map.geometry();
        let (w, h) = (g.width, g.height);
        let res = g.resolution_m as f32;
        let class = |i: usize| CellClass::of(map.cells[i]);
        // Two-pass chamfer distance (steps of one cell and of a diagonal), started from the
        // occupied cells (0) and from the cells just outside the map.
        let d = &mut self.clearance_m;
        d.clear();
        d.extend((0..w * h).map(|i| {
            let (x, y) = g.cell_at(i);
            if class(i) == CellClass::Occupied {
                0.0
            } else {
                (x + 1).min(w - x).min(y + 1).min(h - y) as f32 * res
            }
        }));
        let diagonal = res * std::f32::consts::SQRT_2;
        for y in 0..h {
            for x in 0..w {
                let i = g.index(x, y);
                let mut v = d[i];
                if x > 0 {
                    v = v.min(d[i - 1] + res);
                }
                if y > 0 {
                    v = v.min(d[i - w] + res);
                    if x > 0 {
                        v = v.min(d[i - w - 1] + diagonal);
                    }
                    if x + 1 < w {
                        v = v.min(d[i - w + 1] + diagonal);
                    }
                }
                d[i] = v;
            }
        }
        for y in (0..h).rev() {
            for x in (0..w).rev() {
                let i = g.index(x, y);
                let mut v = d[i];
                if x + 1 < w {
                    v = v.min(d[i + 1] + res);
                }
                if y + 1 < h {
                    v = v.min(d[i + w] + res);
                    if x + 1 < w {
                        v = v.min(d[i + w + 1] + diagonal);
                    }
                    if x > 0 {
                        v = v.min(d[i + w - 1] + diagonal);
                    }
                }
                d[i] = v;
            }
        }
        // Each pocket (4-connected unknown cells) is roomy when one of its cells is clear.
        self.roomy.clear();
        self.roomy.resize(w * h, false);
        self.seen.clear();
        self.seen.resize(w * h, false);
        let mut pocket = Vec::new();
        for start in 0..w * h {
            if self.seen[start] || class(start) != CellClass::Unknown {
                continue;
            }
            self.seen[start] = true;
            pocket.clear();
            pocket.push(start);
            let mut head = 0;
            let mut clear = false;
            while head < pocket.len() {
                let i = pocket[head];
                head += 1;
                clear |= f64::from(self.clearance_m[i]) > safe_radius_m;
                let (x, y) = g.cell_at(i);
                let mut visit = |n: usize| {
                    if !self.seen[n] && class(n) == CellClass::Unknown {
                        self.seen[n] = true;
                        pocket.push(n);
                    }
                };
                if x > 0 {
                    visit(i - 1);
                }
                if x + 1 < w {
                    visit(i + 1);
                }
                if y > 0 {
                    visit(i - w);
                }
                if y + 1 < h {
                    visit(i + w);
                }
            }
            if clear {
                for &i in &pocket {
                    self.roomy[i] = true;
                }
            }
        }
    }

    fn find_where(
        &mut self,
        map: &OccupancyGrid,
        min_cells: usize,
        open: impl Fn(usize) -> bool + Copy,
    ) -> Vec<Frontier> {
        let g = *map.geometry();
        let (w, h) = (g.width, g.height);
        self.seen.clear();
        self.seen.resize(w * h, false);
        let mut frontiers = Vec::new();
        for start in 0..w * h {
            if self.seen[start] {
                continue;
            }
            let (sx, sy) = g.cell_at(start);
            if !is_frontier_cell_where(map, sx, sy, open) {
                continue;
            }
            self.seen[start] = true;
            self.queue.clear();
            self.queue.push(start);
            let mut cells = Vec::new();
            let mut head = 0;
            while head < self.queue.len() {
                let index = self.queue[head];
                head += 1;
                let (x, y) = g.cell_at(index);
                cells.push((x, y));
                for dy in -1i64..=1 {
                    for dx in -1i64..=1 {
                        let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                        if (dx, dy) == (0, 0) || !g.in_bounds(nx, ny) {
                            continue;
                        }
                        let (nx, ny) = (nx as usize, ny as usize);
                        let n = g.index(nx, ny);
                        if !self.seen[n] && is_frontier_cell_where(map, nx, ny, open) {
                            self.seen[n] = true;
                            self.queue.push(n);
                        }
                    }
                }
            }
            if cells.len() >= min_cells.max(1) {
                let (mut cx, mut cy) = (0.0, 0.0);
                for &(x, y) in &cells {
                    let (px, py) = g.cell_center(x as i64, y as i64);
                    cx += px;
                    cy += py;
                }
                let n = cells.len() as f64;
                frontiers.push(Frontier {
                    cells,
                    centroid_m: [cx / n, cy / n],
                });
            }
        }
        frontiers.sort_by_key(|f| std::cmp::Reverse(f.len()));
        frontiers
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::{GridGeometry, LOG_ODDS_FREE, LOG_ODDS_OCCUPIED, LOG_ODDS_UNKNOWN};

    /// A map from rows of text, top row first: '.' free, '#' occupied, '?' unknown.
    fn map(rows: &[&str]) -> OccupancyGrid {
        let h = rows.len();
        let w = rows[0].len();
        let mut grid = OccupancyGrid::filled(GridGeometry::new(0.0, 0.0, w, h, 0.1), 0);
        for (r, row) in rows.iter().enumerate() {
            for (x, c) in row.chars().enumerate() {
                let v = match c {
                    '.' => LOG_ODDS_FREE,
                    '#' => LOG_ODDS_OCCUPIED,
                    _ => LOG_ODDS_UNKNOWN,
                };
                grid.set(x as i64, (h - 1 - r) as i64, v);
            }
        }
        grid
    }

    #[test]
    fn free_cells_next_to_unknown_are_grouped() {
        let m = map(&[
            "??????????",
            "..........",
            "....##....",
            "....##....",
            "..........",
            "#########?",
        ]);
        let frontiers = FrontierSearch::new().find(&m, 1);
        assert_eq!(frontiers.len(), 2, "{frontiers:?}");
        // The top row's unknown makes the whole second row a frontier (10 cells).
        assert_eq!(frontiers[0].len(), 10);
        assert!((frontiers[0].centroid_m[1] - 0.45).abs() < 1e-9);
        // The unknown corner at the bottom right: the free cell above it.
        assert_eq!(frontiers[1].cells, vec![(9, 1)]);
        // Too small groups are dropped.
        assert_eq!(FrontierSearch::new().find(&m, 2).len(), 1);
    }

    #[test]
    fn a_closed_map_has_none_and_the_edge_is_not_a_frontier() {
        let m = map(&["#####", "#...#", "#...#", "#####"]);
        assert!(FrontierSearch::new().find(&m, 1).is_empty());
        let open = map(&[".....", ".....", "....."]);
        assert!(FrontierSearch::new().find(&open, 1).is_empty());
        let unknown_behind_wall = map(&["?????", "#####", "....."]);
        assert!(
            FrontierSearch::new()
                .find(&unknown_behind_wall, 1)
                .is_empty()
        );
    }

    #[test]
    fn diagonal_cells_join_one_frontier() {
        let m = map(&["?..", ".?.", "..?"]);
        let frontiers = FrontierSearch::new().find(&m, 1);
        // Free cells with an unknown 4-neighbour: (1,2), (0,1), (2,1), (1,0); they touch only
        // diagonally.
        assert_eq!(frontiers.len(), 1, "{frontiers:?}");
        assert_eq!(frontiers[0].len(), 4);
    }

    #[test]
    fn pockets_too_small_for_a_safe_cell_are_no_frontier() {
        // A slot one cell deep between walls: its unknown cells are 0.1 m from a wall.
        let slot = map(&["#######", "#.....#", "#.....#", "##???##", "#######"]);
        let mut search = FrontierSearch::new();
        assert_eq!(search.find(&slot, 1).len(), 1);
        assert!(search.find_roomy(&slot, 1, 0.15).is_empty());
        // A room behind a door: (4, 4) is 0.22 m from the door's jambs, 0.3 m from the far
        // wall. Roomy for a radius of 0.15 m, not for 0.25 m.
        let room = map(&[
            "#########",
            "#???????#",
            "#???????#",
            "#???????#",
            "#???????#",
            "####.####",
            "#.......#",
            "#########",
        ]);
        let found = search.find_roomy(&room, 1, 0.15);
        assert_eq!(found.len(), 1, "{found:?}");
        assert_eq!(found[0].cells, vec![(4, 2)]);
        assert!(search.find_roomy(&room, 1, 0.25).is_empty());
        assert_eq!(search.find(&room, 1).len(), 1);
    }

    #[test]
    fn the_outside_of_the_map_bounds_a_pocket() {
        // A strip of unknown cells along the map's top edge: 0.1 m from the outside.
        let strip = map(&["???????", ".......", "......."]);
        let mut search = FrontierSearch::new();
        assert_eq!(search.find(&strip, 1).len(), 1);
        assert!(search.find_roomy(&strip, 1, 0.15).is_empty());
        // Three rows deep, the middle row is 0.2 m from the outside and from the free cells'
        // side alike (free cells are no obstacle).
        let deep = map(&["???????", "???????", "???????", ".......", "......."]);
        assert_eq!(search.find_roomy(&deep, 1, 0.15).len(), 1);
    }
}
