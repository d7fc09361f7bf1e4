//! [`SubmapSlam`]'s map as the robot's log-odds [`OccupancyGrid`]: what the planner, the
//! outputs and the recording read.
//!
//! - **Values:** a probability `p` (Cartographer's 0.1..0.9) becomes its log-odds
//!   `ln(p / (1 - p))` scaled so that 0.9 is +127 and 0.1 is -127 ([`log_odds_of`]); a seen
//!   cell is never 0 (unknown): `p >= 0.5` is at least +1, so an undecided cell counts as an
//!   obstacle for the planner. Never seen is 0.
//! - **Geometry:** the grid keeps the lattice of the platform's map (`base`: the world's in
//!   simulation, slam.ron's around the start elsewhere) and always covers it, so that in
//!   simulation it compares cell for cell with the world; it grows by whole cells wherever the
//!   SLAM saw beyond it (a building larger than slam.ron's map).
//! - **Cost:** new nodes' scans are inserted into a probability grid of the renderer's own,
//!   at their global poses, and only the cells their beams span are converted: the cost is
//!   the scans', not the map area's. An optimisation moves every node, and drawing them all
//!   again ([`SubmapSlam::map`]) costs the whole log so far: it is done after an optimisation
//!   once the nodes have grown by half (at least [`REDRAW_MIN_NODES`]) since the last
//!   redraw ([`redraw_due`]), so that all the redraws of a run cost about three whole maps. Until
//!   then the older nodes stay where the previous redraw put them.

use super::submap_slam::SubmapSlam;
use super::submap_slam::probability_grid::{
    InsertionTables, P_MAX, ProbabilityGrid, probability_of,
};
use crate::map::{GridGeometry, OccupancyGrid};

/// When the grid grows, it grows this much more on the side that grew, m (so that it is
/// re-allocated rarely); [`OccupancyRenderer::finish`] drops the margin.
pub const GROWTH_MARGIN_M: f64 = 5.0;

/// An optimised graph is drawn again once this many nodes came since the last redraw, at
/// least (the SLAM's optimisation period, `SubmapSlamParams::optimise_every_nodes`).
pub const REDRAW_MIN_NODES: usize = 90;

/// Whether a graph of `nodes` nodes, optimised since the last whole drawing at
/// `nodes_at_redraw` nodes, is due to be drawn again: after [`REDRAW_MIN_NODES`] new nodes and
/// half as many more as it had (redraws at geometrically growing sizes: their total cost is
/// about three times the last one's).
pub fn redraw_due(nodes: usize, nodes_at_redraw: usize) -> bool {
    nodes >= nodes_at_redraw + REDRAW_MIN_NODES.max(nodes_at_redraw / 2)
}

/// The log-odds cell of a stored probability value (0: never seen).
pub fn log_odds_of(value: u16) -> i8 {
    if value == 0 {
        return 0;
    }
    let p = f64::from(probability_of(value));
    let full = (f64::from(P_MAX) / (1.0 - f64::from(P_MAX))).ln();
    let scaled = ((p / (1.0 - p)).ln() / full * 127.0)
        .round()
        .clamp(-127.0, 127.0) as i8;
    match scaled {
        0 if p >= 0.5 => 1,
        0 => -1,
        v => v,
    }
}

/// Keeps the robot's map up to date with a [`SubmapSlam`] (see the module).
pub struct OccupancyRenderer {
    base: GridGeometry,
    tables: InsertionTables,
    probabilities: ProbabilityGrid,
    nodes_drawn: usize,
    /// Nodes and optimisations at the last whole drawing.
    nodes_redrawn: usize,
    optimisations_drawn: usize,
    /// Value (15 bits) → log-odds.
    table: Vec<i8>,
    hits: Vec<[f64; 2]>,
    misses: Vec<[f64; 2]>,
}

/// An axis-aligned box, m: (min x, min y), (max x, max y).
type Bounds = ([f64; 2], [f64; 2]);

fn extend(bounds: &mut Option<Bounds>, p: [f64; 2]) {
    let b = bounds.get_or_insert((p, p));
    b.0 = [b.0[0].min(p[0]), b.0[1].min(p[1])];
    b.1 = [b.1[0].max(p[0]), b.1[1].max(p[1])];
}

impl OccupancyRenderer {
    /// A renderer for `slam`'s maps onto grids on the lattice of `base`, covering it.
    pub fn new(slam: &SubmapSlam, base: GridGeometry) -> Self {
        let params = slam.params();
        Self {
            base,
            tables: InsertionTables::new(params.hit_probability, params.miss_probability),
            probabilities: ProbabilityGrid::new(params.resolution_m),
            nodes_drawn: 0,
            nodes_redrawn: 0,
            optimisations_drawn: 0,
            table: (0..=0x7fffu16).map(log_odds_of).collect(),
            hits: Vec::new(),
            misses: Vec::new(),
        }
    }

    /// Nodes drawn so far.
    pub fn nodes_drawn(&self) -> usize {
        self.nodes_drawn
    }

    /// Whether `slam` optimised its graph since the last whole drawing and is due to be
    /// drawn again ([`redraw_due`]).
    pub fn redraw_due(&self, slam: &SubmapSlam) -> bool {
        slam.stats.optimisations != self.optimisations_drawn
            && redraw_due(slam.nodes.len(), self.nodes_redrawn)
    }

    /// Bring `map` up to date with `slam`: the new nodes drawn, or everything when a redraw
    /// is due; `map` grows (with [`GROWTH_MARGIN_M`]) to hold what they saw. Returns whether
    /// `map` changed.
    pub fn update(&mut self, slam: &SubmapSlam, map: &mut OccupancyGrid) -> bool {
        if self.redraw_due(slam) {
            self.redraw(slam);
            let bounds = self.known_bounds();
            self.grow(map, bounds, GROWTH_MARGIN_M);
            self.convert(map, None);
            return true;
        }
        if self.nodes_drawn >= slam.nodes.len() {
            return false;
        }
        let mut bounds = None;
        for node in &slam.nodes[self.nodes_drawn..] {
            let place = |p: &[f32; 2]| {
                let (x, y) = node
                    .global
                    .transform_point(f64::from(p[0]), f64::from(p[1]));
                [x, y]
            };
            self.hits.clear();
            self.hits.extend(node.hits.iter().map(place));
            self.misses.clear();
            self.misses.extend(node.misses.iter().map(place));
            let origin = place(&node.sensor_origin);
            extend(&mut bounds, origin);
            for &p in self.hits.iter().chain(&self.misses) {
                extend(&mut bounds, p);
            }
            self.probabilities
                .insert(&self.tables, origin, &self.hits, &self.misses);
        }
        self.nodes_drawn = slam.nodes.len();
        // One lattice cell of slack: a ray's cells are those its points fall in.
        let r = self.probabilities.resolution_m;
        let bounds = bounds.map(|(lo, hi)| ([lo[0] - r, lo[1] - r], [hi[0] + r, hi[1] + r]));
        if self.grow(map, bounds, GROWTH_MARGIN_M) {
            self.convert(map, None);
        } else {
            self.convert(map, bounds);
        }
        true
    }

    /// The whole map drawn afresh from `slam` on a grid covering `base` and what was seen,
    /// without margin (the run's map at its end).
    pub fn finish(&mut self, slam: &SubmapSlam) -> OccupancyGrid {
        self.redraw(slam);
        let mut map = OccupancyGrid::filled(self.base, 0);
        let bounds = self.known_bounds();
        self.grow(&mut map, bounds, 0.0);
        self.convert(&mut map, None);
        map
    }

    fn redraw(&mut self, slam: &SubmapSlam) {
        self.probabilities = slam.map();
        self.nodes_drawn = slam.nodes.len();
        self.nodes_redrawn = slam.nodes.len();
        self.optimisations_drawn = slam.stats.optimisations;
    }

    /// The box of the seen cells.
    fn known_bounds(&self) -> Option<Bounds> {
        let p = &self.probabilities;
        let (mut lo, mut hi) = ([i64::MAX; 2], [i64::MIN; 2]);
        for (row, cells) in p.cells.chunks(p.width.max(1)).enumerate() {
            let Some(first) = cells.iter().position(|&v| v != 0) else {
                continue;
            };
            let last = cells.iter().rposition(|&v| v != 0).unwrap_or(first);
            lo = [lo[0].min(first as i64), lo[1].min(row as i64)];
            hi = [hi[0].max(last as i64), hi[1].max(row as i64)];
        }
        if lo[0] > hi[0] {
            return None;
        }
        let r = p.resolution_m;
        let metres = |cell: i64, origin: i32| (cell + i64::from(origin)) as f64 * r;
        // Cell centres: inside the cells whatever the lattices' rounding.
        Some((
            [
                metres(lo[0], p.origin[0]) + 0.5 * r,
                metres(lo[1], p.origin[1]) + 0.5 * r,
            ],
            [
                metres(hi[0], p.origin[0]) + 0.5 * r,
                metres(hi[1], p.origin[1]) + 0.5 * r,
            ],
        ))
    }

    /// Make `map` cover `bounds` (and at least `base`), on `base`'s lattice, `margin_m` more
    /// on each side that grows. Returns whether it was re-allocated (its cells all unknown).
    fn grow(&self, map: &mut OccupancyGrid, bounds: Option<Bounds>, margin_m: f64) -> bool {
        let b = self.base;
        let r = b.resolution_m;
        let g = *map.geometry();
        let same_lattice = g.resolution_m == r;
        // Columns and rows relative to base's cell (0, 0).
        let column = |x: f64| ((x - b.origin_x_m) / r).floor() as i64;
        let row = |y: f64| ((y - b.origin_y_m) / r).floor() as i64;
        let (mut lo, mut hi) = if same_lattice {
            let lo = [
                ((g.origin_x_m - b.origin_x_m) / r).round() as i64,
                ((g.origin_y_m - b.origin_y_m) / r).round() as i64,
            ];
            (
                lo,
                [lo[0] + g.width as i64 - 1, lo[1] + g.height as i64 - 1],
            )
        } else {
            ([0, 0], [b.width as i64 - 1, b.height as i64 - 1])
        };
        let mut grew = !same_lattice;
        if let Some((want_lo, want_hi)) = bounds {
            let margin = (margin_m / r).ceil() as i64;
            let want_lo = [column(want_lo[0]), row(want_lo[1])];
            let want_hi = [column(want_hi[0]), row(want_hi[1])];
            for k in 0..2 {
                if want_lo[k] < lo[k] {
                    lo[k] = want_lo[k] - margin;
                    grew = true;
                }
                if want_hi[k] > hi[k] {
                    hi[k] = want_hi[k] + margin;
                    grew = true;
                }
            }
        }
        if grew {
            let geometry = GridGeometry::new(
                b.origin_x_m + lo[0] as f64 * r,
                b.origin_y_m + lo[1] as f64 * r,
                (hi[0] - lo[0] + 1) as usize,
                (hi[1] - lo[1] + 1) as usize,
                r,
            );
            map.reshape(geometry, 0);
        }
        grew
    }

    /// Convert the probabilities into `map`'s cells within `bounds` (all of them for `None`).
    fn convert(&self, map: &mut OccupancyGrid, bounds: Option<Bounds>) {
        let g = *map.geometry();
        let (x0, y0, x1, y1) = match bounds {
            None => (0, 0, g.width as i64 - 1, g.height as i64 - 1),
            Some((lo, hi)) => {
                let column = |x: f64| ((x - g.origin_x_m) / g.resolution_m).floor() as i64;
                let row = |y: f64| ((y - g.origin_y_m) / g.resolution_m).floor() as i64;
                (
                    column(lo[0]).max(0),
                    row(lo[1]).max(0),
                    column(hi[0]).min(g.width as i64 - 1),
                    row(hi[1]).min(g.height as i64 - 1),
                )
            }
        };
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (cx, cy) = g.cell_center(x, y);
                let cell = self.probabilities.lattice_cell(cx, cy);
                let v = self.probabilities.value(cell);
                map.set(x, y, self.table[usize::from(v & 0x7fff)]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algorithms::submap_slam::{ScanInput, SubmapSlamParams};
    use crate::geometry::Pose2;
    use crate::map::CellClass;

    #[test]
    fn redraws_come_at_growing_sizes() {
        assert!(!redraw_due(89, 0));
        assert!(redraw_due(90, 0));
        assert!(!redraw_due(189, 100));
        assert!(redraw_due(190, 100));
        assert!(!redraw_due(5999, 4000));
        assert!(redraw_due(6000, 4000));
        // Redrawing as soon as due from 0 to 7,000 nodes (Intel's) draws 20,000 nodes: three
        // whole maps (11 redraws).
        let (mut at, mut drawn, mut redraws) = (0, 0, 0);
        for n in 0..=7000 {
            if redraw_due(n, at) {
                at = n;
                drawn += n;
                redraws += 1;
            }
        }
        assert!(drawn < 3 * 7000, "{drawn}");
        assert_eq!(redraws, 11);
    }

    #[test]
    fn probabilities_map_to_log_odds_by_their_side_of_one_half() {
        assert_eq!(log_odds_of(0), 0);
        assert_eq!(log_odds_of(1), -127, "P_MIN");
        assert_eq!(log_odds_of(0x7fff), 127, "P_MAX");
        // Just either side of 0.5, and 0.5 itself (seen, undecided: an obstacle).
        let half = (1..=0x7fffu16)
            .find(|&v| probability_of(v) >= 0.5)
            .expect("0.5 is in range");
        assert_eq!(log_odds_of(half), 1);
        assert_eq!(log_odds_of(half - 1), -1);
        // Monotone.
        let all: Vec<i8> = (1..=0x7fffu16).map(log_odds_of).collect();
        assert!(all.windows(2).all(|w| w[0] <= w[1]));
        assert!(all.iter().all(|&v| v != 0));
    }

    /// A robot in a 6 m square room, driving along x: scans of its four walls.
    fn room_scan(pose: &Pose2) -> Vec<[f32; 2]> {
        let mut hits = Vec::new();
        for k in 0..360 {
            let a = f64::from(k).to_radians();
            let (s, c) = (pose.theta_rad + a).sin_cos();
            // Walls at x = ±3, y = ±3 in the world.
            let tx = if c > 0.0 {
                3.0 - pose.x_m
            } else {
                -3.0 - pose.x_m
            } / c;
            let ty = if s > 0.0 {
                3.0 - pose.y_m
            } else {
                -3.0 - pose.y_m
            } / s;
            let r = tx.abs().min(ty.abs());
            hits.push([(r * a.cos()) as f32, (r * a.sin()) as f32]);
        }
        hits
    }

    fn drive(slam: &mut SubmapSlam, steps: usize) {
        for k in 0..steps {
            let pose = Pose2::new(-1.0 + 0.05 * k as f64, 0.2, 0.0);
            let hits = room_scan(&pose);
            slam.add_scan(ScanInput {
                time_s: k as f64 * 0.2,
                odometry: pose,
                sensor_origin: [0.0, 0.0],
                hits: &hits,
                misses: &[],
            });
        }
    }

    #[test]
    fn incremental_drawing_is_the_whole_map_and_the_grid_grows_on_the_base_lattice() {
        let mut slam = SubmapSlam::new(SubmapSlamParams::default());
        // A base map 2 x 2 m off-centre, not on the SLAM's lattice by a quarter cell: the room
        // reaches past it on every side.
        let base = GridGeometry::new(-0.5125, -1.0125, 40, 40, 0.05);
        let mut renderer = OccupancyRenderer::new(&slam, base);
        let mut map = OccupancyGrid::filled(base, 0);
        drive(&mut slam, 20);
        assert!(renderer.update(&slam, &mut map));
        drive(&mut slam, 20);
        assert!(renderer.update(&slam, &mut map));
        assert!(!renderer.update(&slam, &mut map), "nothing new");
        assert_eq!(renderer.nodes_drawn(), slam.nodes.len());
        // On base's lattice, covering base and the room, with the margin.
        let g = *map.geometry();
        let offset = (g.origin_x_m - base.origin_x_m) / base.resolution_m;
        assert!((offset - offset.round()).abs() < 1e-6, "{g:?}");
        assert!(g.origin_x_m <= -3.0 - GROWTH_MARGIN_M + 0.1, "{g:?}");
        assert!(
            g.origin_x_m + g.width_m() >= 3.0 + GROWTH_MARGIN_M - 0.1,
            "{g:?}"
        );
        // The incremental map is the whole map drawn at once, cell for cell.
        let whole = OccupancyRenderer::new(&slam, base).finish(&slam);
        let mut compared = 0;
        for ((x, y), &v) in whole.iter_cells() {
            let (cx, cy) = whole.cell_center(x as i64, y as i64);
            let (mx, my) = map.cell_of(cx, cy).expect("inside the grown map");
            assert_eq!(map.get(mx, my), v, "cell at ({cx:.3}, {cy:.3})");
            compared += 1;
        }
        assert_eq!(compared, whole.cells.len());
        // The finished map has no margin: it ends at the walls (plus a cell or two).
        let w = *whole.geometry();
        assert!(w.origin_x_m > -3.0 - 0.15 && w.origin_x_m < -3.0, "{w:?}");
        assert!(w.width_m() < 6.0 + 0.3, "{w:?}");
        // Walls occupied, the room's middle free, outside unknown.
        let class = |x: f64, y: f64| {
            let (i, j) = whole.cell_of(x, y).expect("inside");
            whole.class(i, j)
        };
        assert_eq!(class(0.0, 3.0 - 0.025), CellClass::Occupied);
        assert_eq!(class(-3.0 + 0.025, 0.0), CellClass::Occupied);
        assert_eq!(class(0.0, 1.0), CellClass::Free);
        let (i, j) = map.cell_of(-4.0, 0.0).expect("in the margin");
        assert_eq!(map.get(i, j), 0, "outside the walls");
    }
}
