//! A probability grid that grows as scans are inserted (Cartographer's `ProbabilityGrid` and
//! `RangeDataInserter2D`, after their lookup tables): cells on a fixed lattice of the local
//! frame, 0 for never seen, otherwise a 15-bit probability between `P_MIN` and `P_MAX`.
//!
//! An insertion marks each beam's endpoint a hit and the cells its ray crosses misses, each
//! cell at most once per scan (hits win), by table look-up on the 15-bit value: no float maths
//! and no allocation per cell. The grid re-allocates with a margin when a scan reaches past
//! its edge, so it covers what was seen and nothing is configured.

/// Lowest probability a seen cell can hold (Cartographer's `kMinProbability`).
pub const P_MIN: f32 = 0.1;
/// Highest probability a seen cell can hold.
pub const P_MAX: f32 = 0.9;
/// Largest stored value; 0 is "never seen".
const VALUE_MAX: u16 = 32767;
/// Added to a cell's value while it is updated in this insertion (so it is updated once).
const UPDATE_MARKER: u16 = 1 << 15;

/// The probability stored as `value` (1..=32767); unknown cells read as `P_MIN`, which is
/// what a match scores where nothing was seen (Cartographer's unknown correspondence cost).
pub fn probability_of(value: u16) -> f32 {
    if value == 0 {
        P_MIN
    } else {
        P_MIN + (P_MAX - P_MIN) * f32::from(value - 1) / f32::from(VALUE_MAX - 1)
    }
}

fn value_of(probability: f32) -> u16 {
    let p = probability.clamp(P_MIN, P_MAX);
    1 + ((p - P_MIN) / (P_MAX - P_MIN) * f32::from(VALUE_MAX - 1)).round() as u16
}

fn odds(p: f32) -> f32 {
    p / (1.0 - p)
}

fn probability_from_odds(o: f32) -> f32 {
    o / (1.0 + o)
}

/// Value → value after one observation of odds `update`, with the update marker set.
fn update_table(update_odds: f32) -> Vec<u16> {
    let mut table = Vec::with_capacity(usize::from(VALUE_MAX) + 1);
    table.push(value_of(probability_from_odds(update_odds)) + UPDATE_MARKER);
    for value in 1..=VALUE_MAX {
        let p = probability_of(value);
        table.push(value_of(probability_from_odds(odds(p) * update_odds)) + UPDATE_MARKER);
    }
    table
}

/// The hit and miss tables of an inserter.
#[derive(Clone, Debug)]
pub struct InsertionTables {
    hit: Vec<u16>,
    miss: Vec<u16>,
}

impl InsertionTables {
    /// Tables for a hit of probability `hit_probability` and a miss of `miss_probability`
    /// (Cartographer: 0.55 and 0.49).
    pub fn new(hit_probability: f32, miss_probability: f32) -> Self {
        Self {
            hit: update_table(odds(hit_probability)),
            miss: update_table(odds(miss_probability)),
        }
    }
}

/// The probability grid (see the module).
#[derive(Clone, Debug)]
pub struct ProbabilityGrid {
    /// Side of a cell, m.
    pub resolution_m: f64,
    /// Lattice index of cell 0 of the storage, x and y (cell i spans [i, i + 1) × resolution).
    pub origin: [i32; 2],
    /// Cells along x.
    pub width: usize,
    /// Cells along y.
    pub height: usize,
    /// Row-major values (see the module).
    pub cells: Vec<u16>,
    /// Cells updated by the current insertion (reused buffer).
    touched: Vec<u32>,
}

/// Extra cells added on each side when the grid grows, so that it re-allocates rarely.
const GROWTH_MARGIN_CELLS: i32 = 64;

impl ProbabilityGrid {
    /// An empty grid of `resolution_m` (it grows on the first insertion).
    pub fn new(resolution_m: f64) -> Self {
        Self {
            resolution_m,
            origin: [0, 0],
            width: 0,
            height: 0,
            cells: Vec::new(),
            touched: Vec::new(),
        }
    }

    /// The lattice cell holding the local point (x, y), m.
    #[inline]
    pub fn lattice_cell(&self, x_m: f64, y_m: f64) -> [i32; 2] {
        [
            super::scan_matching::floor_i32(x_m / self.resolution_m),
            super::scan_matching::floor_i32(y_m / self.resolution_m),
        ]
    }

    /// The stored value of lattice cell `c` (0 outside the grid).
    #[inline]
    pub fn value(&self, c: [i32; 2]) -> u16 {
        let x = i64::from(c[0]) - i64::from(self.origin[0]);
        let y = i64::from(c[1]) - i64::from(self.origin[1]);
        if x < 0 || y < 0 || x as usize >= self.width || y as usize >= self.height {
            0
        } else {
            self.cells[y as usize * self.width + x as usize]
        }
    }

    /// Cells that have been seen.
    pub fn known_cells(&self) -> usize {
        self.cells.iter().filter(|&&v| v != 0).count()
    }

    /// Make the grid cover lattice cells `lo..=hi` (inclusive), keeping its values.
    pub fn cover(&mut self, lo: [i32; 2], hi: [i32; 2]) {
        let (old_lo, old_hi) = (
            self.origin,
            [
                self.origin[0] + self.width as i32 - 1,
                self.origin[1] + self.height as i32 - 1,
            ],
        );
        if self.width > 0
            && lo[0] >= old_lo[0]
            && lo[1] >= old_lo[1]
            && hi[0] <= old_hi[0]
            && hi[1] <= old_hi[1]
        {
            return;
        }
        let (new_lo, new_hi) = if self.width == 0 {
            (
                [lo[0] - GROWTH_MARGIN_CELLS, lo[1] - GROWTH_MARGIN_CELLS],
                [hi[0] + GROWTH_MARGIN_CELLS, hi[1] + GROWTH_MARGIN_CELLS],
            )
        } else {
            let grow = |want_lo: i32, have_lo: i32| {
                if want_lo < have_lo {
                    want_lo - GROWTH_MARGIN_CELLS
                } else {
                    have_lo
                }
            };
            let grow_hi = |want_hi: i32, have_hi: i32| {
                if want_hi > have_hi {
                    want_hi + GROWTH_MARGIN_CELLS
                } else {
                    have_hi
                }
            };
            (
                [grow(lo[0], old_lo[0]), grow(lo[1], old_lo[1])],
                [grow_hi(hi[0], old_hi[0]), grow_hi(hi[1], old_hi[1])],
            )
        };
        let width = (new_hi[0] - new_lo[0] + 1) as usize;
        let height = (new_hi[1] - new_lo[1] + 1) as usize;
        let mut cells = vec![0u16; width * height];
        if self.width > 0 {
            let dx = (old_lo[0] - new_lo[0]) as usize;
            let dy = (old_lo[1] - new_lo[1]) as usize;
            for row in 0..self.height {
                let from = row * self.width;
                let to = (row + dy) * width + dx;
                cells[to..to + self.width].copy_from_slice(&self.cells[from..from + self.width]);
            }
        }
        self.origin = new_lo;
        self.width = width;
        self.height = height;
        self.cells = cells;
    }

    /// Insert one scan: the sensor at `origin` (local frame, m), beam endpoints `hits` (local
    /// frame, m) and the far ends of no-return rays `misses` (free up to there, no hit).
    pub fn insert(
        &mut self,
        tables: &InsertionTables,
        origin: [f64; 2],
        hits: &[[f64; 2]],
        misses: &[[f64; 2]],
    ) {
        let start = self.lattice_cell(origin[0], origin[1]);
        let (mut lo, mut hi) = (start, start);
        for p in hits.iter().chain(misses) {
            let c = self.lattice_cell(p[0], p[1]);
            lo = [lo[0].min(c[0]), lo[1].min(c[1])];
            hi = [hi[0].max(c[0]), hi[1].max(c[1])];
        }
        self.cover(lo, hi);
        self.touched.clear();
        for p in hits {
            let c = self.lattice_cell(p[0], p[1]);
            self.apply(c, &tables.hit);
        }
        for (k, p) in hits.iter().chain(misses).enumerate() {
            let end = self.lattice_cell(p[0], p[1]);
            let is_hit = k < hits.len();
            self.walk(start, end, is_hit, &tables.miss);
        }
        for &i in &self.touched {
            self.cells[i as usize] -= UPDATE_MARKER;
        }
    }

    #[inline]
    fn apply(&mut self, c: [i32; 2], table: &[u16]) {
        let x = (c[0] - self.origin[0]) as usize;
        let y = (c[1] - self.origin[1]) as usize;
        let i = y * self.width + x;
        let v = self.cells[i];
        if v < UPDATE_MARKER {
            self.cells[i] = table[usize::from(v)];
            self.touched.push(i as u32);
        }
    }

    /// Misses along the cells from `start` to `end` (Bresenham), the end cell excluded for a
    /// hit (it was marked a hit) and included for a no-return ray.
    fn walk(&mut self, start: [i32; 2], end: [i32; 2], is_hit: bool, table: &[u16]) {
        let (dx, dy) = ((end[0] - start[0]).abs(), -(end[1] - start[1]).abs());
        let (sx, sy) = (
            if start[0] < end[0] { 1 } else { -1 },
            if start[1] < end[1] { 1 } else { -1 },
        );
        let (mut x, mut y) = (start[0], start[1]);
        let mut error = dx + dy;
        loop {
            if x == end[0] && y == end[1] {
                if !is_hit {
                    self.apply([x, y], table);
                }
                return;
            }
            self.apply([x, y], table);
            let e2 = 2 * error;
            if e2 >= dy {
                error += dy;
                x += sx;
            }
            if e2 <= dx {
                error += dx;
                y += sy;
            }
        }
    }

    /// The smallest sub-grid holding every seen cell, as probabilities quantised to 0..=255
    /// (0 for never seen and for `P_MIN`): what a finished submap keeps for loop closure.
    pub fn cropped_u8(&self) -> ByteGrid {
        let (mut lo, mut hi) = ([usize::MAX; 2], [0usize; 2]);
        for y in 0..self.height {
            for x in 0..self.width {
                if self.cells[y * self.width + x] != 0 {
                    lo = [lo[0].min(x), lo[1].min(y)];
                    hi = [hi[0].max(x), hi[1].max(y)];
                }
            }
        }
        if lo[0] == usize::MAX {
            return ByteGrid {
                resolution_m: self.resolution_m,
                origin: self.origin,
                width: 0,
                height: 0,
                cells: Vec::new(),
            };
        }
        let (width, height) = (hi[0] - lo[0] + 1, hi[1] - lo[1] + 1);
        let mut cells = Vec::with_capacity(width * height);
        for y in lo[1]..=hi[1] {
            for x in lo[0]..=hi[0] {
                cells.push(byte_of(self.cells[y * self.width + x]));
            }
        }
        ByteGrid {
            resolution_m: self.resolution_m,
            origin: [self.origin[0] + lo[0] as i32, self.origin[1] + lo[1] as i32],
            width,
            height,
            cells,
        }
    }
}

/// A 15-bit value as 0..=255 over `P_MIN..=P_MAX` (unknown reads 0).
fn byte_of(value: u16) -> u8 {
    if value == 0 {
        0
    } else {
        ((u32::from(value - 1) * 255 + u32::from(VALUE_MAX - 1) / 2) / u32::from(VALUE_MAX - 1))
            as u8
    }
}

/// A grid of bytes on the same lattice (a finished submap's probabilities, or a
/// branch-and-bound level).
#[derive(Clone, Debug, Default)]
pub struct ByteGrid {
    /// Side of a cell, m.
    pub resolution_m: f64,
    /// Lattice index of cell 0.
    pub origin: [i32; 2],
    /// Cells along x.
    pub width: usize,
    /// Cells along y.
    pub height: usize,
    /// Row-major values.
    pub cells: Vec<u8>,
}

impl ByteGrid {
    /// Value at lattice cell `c` (0 outside).
    #[inline]
    pub fn value(&self, c: [i32; 2]) -> u8 {
        let x = i64::from(c[0]) - i64::from(self.origin[0]);
        let y = i64::from(c[1]) - i64::from(self.origin[1]);
        if x < 0 || y < 0 || x as usize >= self.width || y as usize >= self.height {
            0
        } else {
            self.cells[y as usize * self.width + x as usize]
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_round_trip_and_unknown_reads_lowest() {
        assert_eq!(probability_of(0), P_MIN);
        for p in [0.1f32, 0.3, 0.5, 0.77, 0.9] {
            assert!((probability_of(value_of(p)) - p).abs() < 1e-4);
        }
    }

    #[test]
    fn a_wall_seen_repeatedly_turns_occupied_and_the_ray_free() {
        let tables = InsertionTables::new(0.55, 0.49);
        let mut grid = ProbabilityGrid::new(0.05);
        let hits: Vec<[f64; 2]> = (0..21).map(|k| [2.02, -0.5 + 0.05 * k as f64]).collect();
        for _ in 0..20 {
            grid.insert(&tables, [0.01, 0.01], &hits, &[]);
        }
        let wall = grid.value(grid.lattice_cell(2.02, 0.01));
        let ray = grid.value(grid.lattice_cell(1.0, 0.01));
        assert!(probability_of(wall) > 0.85, "{}", probability_of(wall));
        // Cartographer's misses are weak (0.49): 20 of them bring an unknown cell to 0.31.
        assert!(probability_of(ray) < 0.35, "{}", probability_of(ray));
        // Behind the wall nothing was seen.
        assert_eq!(grid.value(grid.lattice_cell(2.5, 0.01)), 0);
        // No marker is left behind.
        assert!(grid.cells.iter().all(|&v| v <= VALUE_MAX));
    }

    #[test]
    fn the_grid_grows_and_keeps_what_it_held() {
        let tables = InsertionTables::new(0.55, 0.49);
        let mut grid = ProbabilityGrid::new(0.05);
        grid.insert(&tables, [0.0, 0.0], &[[1.0, 0.0]], &[]);
        let before = grid.value(grid.lattice_cell(1.0, 0.0));
        grid.insert(&tables, [30.0, -20.0], &[[31.0, -20.0]], &[]);
        assert_eq!(grid.value(grid.lattice_cell(1.0, 0.0)), before);
        assert!(grid.value(grid.lattice_cell(31.0, -20.0)) > 0);
        let cropped = grid.cropped_u8();
        assert!(cropped.width * cropped.height < grid.width * grid.height);
        assert!(cropped.value(grid.lattice_cell(31.0, -20.0)) > 127);
    }
}
