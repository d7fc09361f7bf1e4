//! Landmark (ALT) lower bounds for A* on a [`PlanningGrid`] (Goldberg and Harrelson, "Computing
//! the shortest path: A* search meets graph theory", 2005): distance tables from a few cells
//! chosen far apart, which bound the cost between any two cells by the triangle inequality,
//! `d(n, g) >= |d(L, g) - d(L, n)|`.
//!
//! A step's cost depends on the cell it enters, so the grid's costs are not symmetric. The
//! tables are distances over the symmetric lower bound of each step, its length times the
//! smaller step cost of its two cells: every path costs at least that in either direction, so
//! the bound stays admissible, and a bound from a distance is consistent (for a step n -> m,
//! `h(n) <= w_sym(n, m) + h(m) <= w(n, m) + h(m)`): A* with it stays optimal.
//!
//! The tables are built for one grid version ([`PlanningGrid::version`]) and the largest
//! connected region of safe cells, and are used only on that version: a rebuilt map (where free
//! cells may have grown, making old distances overestimate) gets new tables or none.

use super::planning_grid::{BLOCKED, PlanningGrid};
use std::collections::BinaryHeap;
use std::f32::consts::SQRT_2;

/// Landmarks per table set. Sixteen f32 distances are one 64-byte cache line per cell, and
/// fixed-size rows let the bound's max compile to vector instructions.
pub(crate) const LANDMARKS: usize = 16;

/// Cells, subtracted from the landmark bound: the tables and the search add step costs in
/// floating point along different paths, so an exact bound could come out a rounding above the
/// search's own cost; this keeps it below (far above any such rounding, far below a step).
const ROUNDING_MARGIN_CELLS: f32 = 1e-3;

/// Distance tables from [`LANDMARKS`] cells of one region of one grid version.
#[derive(Clone, Debug, Default)]
pub struct Landmarks {
    /// The grid version the tables were built on.
    version: u64,
    /// The region they cover; cells elsewhere hold 0 (no bound).
    region: u32,
    /// Per padded cell: the symmetric-cost distance from each landmark, cells.
    distances: Vec<[f32; LANDMARKS]>,
    /// The landmarks' padded cells.
    cells: Vec<u32>,
}

impl Landmarks {
    /// Tables for the largest region of `grid` (None when the grid has no safe cell), with
    /// landmarks chosen by farthest-point selection: each the cell farthest from those chosen.
    pub fn build(grid: &PlanningGrid) -> Option<Self> {
        let region = grid.largest_region()?;
        let costs = grid.step_costs();
        let regions = grid.region_labels();
        let seed = regions.iter().position(|&r| r == region)?;
        let mut search = Dijkstra::new(costs.len());
        let mut out = Self {
            version: grid.version(),
            region,
            distances: vec![[0.0; LANDMARKS]; costs.len()],
            cells: Vec::with_capacity(LANDMARKS),
        };
        // Distance from the nearest chosen landmark (from the seed before the first).
        search.run(grid, seed);
        let mut nearest: Vec<f64> = search.distance.clone();
        for k in 0..LANDMARKS {
            let far = nearest
                .iter()
                .enumerate()
                .filter(|&(_, d)| d.is_finite())
                .max_by(|a, b| a.1.total_cmp(b.1))
                .map_or(seed, |(i, _)| i);
            out.cells.push(far as u32);
            search.run(grid, far);
            for (i, &d) in search.distance.iter().enumerate() {
                if d.is_finite() {
                    out.distances[i][k] = d as f32;
                    nearest[i] = if k == 0 { d } else { d.min(nearest[i]) };
                }
            }
        }
        Some(out)
    }

    /// The grid version the tables belong to.
    pub fn version(&self) -> u64 {
        self.version
    }

    /// The region the tables cover.
    pub fn region(&self) -> u32 {
        self.region
    }

    /// The landmarks' padded cells.
    pub fn cells(&self) -> &[u32] {
        &self.cells
    }

    /// The distance row of padded cell `cell`.
    #[inline(always)]
    pub(crate) fn row(&self, cell: usize) -> &[f32; LANDMARKS] {
        &self.distances[cell]
    }

    /// The lower bound from `row` to the goal whose row is `goal`, cells.
    #[inline(always)]
    pub(crate) fn bound(row: &[f32; LANDMARKS], goal: &[f32; LANDMARKS]) -> f32 {
        // Lane-wise differences and a halving tree of maxima, which compile to vector
        // instructions (a running `f32::max` stays scalar: its NaN rule is not a vector max).
        // The values are finite, and a maximum is exact in any order: the same bound.
        let mut lanes = [0.0f32; LANDMARKS];
        for k in 0..LANDMARKS {
            lanes[k] = (goal[k] - row[k]).abs();
        }
        let mut width = LANDMARKS / 2;
        while width > 0 {
            for k in 0..width {
                let other = lanes[k + width];
                if other > lanes[k] {
                    lanes[k] = other;
                }
            }
            width /= 2;
        }
        lanes[0] - ROUNDING_MARGIN_CELLS
    }
}

/// Dijkstra over the symmetric step costs, f64, with its buffers.
struct Dijkstra {
    distance: Vec<f64>,
    heap: BinaryHeap<(u64, u32)>,
}

impl Dijkstra {
    fn new(cells: usize) -> Self {
        Self {
            distance: vec![f64::INFINITY; cells],
            heap: BinaryHeap::new(),
        }
    }

    /// Distances from padded cell `source` to every cell of its region (others infinite).
    fn run(&mut self, grid: &PlanningGrid, source: usize) {
        let costs = grid.step_costs();
        let stride = grid.stride();
        self.distance.fill(f64::INFINITY);
        self.heap.clear();
        self.distance[source] = 0.0;
        // Max-heap of inverted bits: for non-negative floats the bits order as the values.
        self.heap.push((!0.0f64.to_bits(), source as u32));
        while let Some((key, cell)) = self.heap.pop() {
            let cell = cell as usize;
            let d = f64::from_bits(!key);
            if d > self.distance[cell] {
                continue;
            }
            let here = costs[cell];
            let (left, right, down, up) = (cell - 1, cell + 1, cell - stride, cell + stride);
            let open = [left, right, down, up].map(|n| costs[n] != BLOCKED);
            let mut relax = |n: usize, length: f32| {
                let step = costs[n];
                if step == BLOCKED {
                    return;
                }
                let nd = d + f64::from(length * here.min(step));
                if nd < self.distance[n] {
                    self.distance[n] = nd;
                    self.heap.push((!nd.to_bits(), n as u32));
                }
            };
            relax(left, 1.0);
            relax(right, 1.0);
            relax(down, 1.0);
            relax(up, 1.0);
            // The search's rule: a diagonal step needs both cells beside it open.
            if open[0] && open[2] {
                relax(down - 1, SQRT_2);
            }
            if open[1] && open[2] {
                relax(down + 1, SQRT_2);
            }
            if open[0] && open[3] {
                relax(up - 1, SQRT_2);
            }
            if open[1] && open[3] {
                relax(up + 1, SQRT_2);
            }
        }
    }
}
