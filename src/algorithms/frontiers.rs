//! Frontiers of a partly built map: free cells next to unknown ones, grouped into connected
//! clusters. Exploration drives towards them until none is left.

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
}

/// Whether cell `(x, y)` of `map` is a frontier cell: free, with an unknown 4-neighbour inside
/// the map (the map's edge is not a frontier: nothing lies beyond it to explore).
pub fn is_frontier_cell(map: &OccupancyGrid, x: usize, y: usize) -> bool {
    let g = map.geometry();
    let (w, h) = (g.width, g.height);
    if x >= w || y >= h || CellClass::of(map.cells[g.index(x, y)]) != CellClass::Free {
        return false;
    }
    let unknown =
        |nx: usize, ny: usize| CellClass::of(map.cells[g.index(nx, ny)]) == CellClass::Unknown;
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
            if !is_frontier_cell(map, sx, sy) {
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
                        if !self.seen[n] && is_frontier_cell(map, nx, ny) {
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
}
