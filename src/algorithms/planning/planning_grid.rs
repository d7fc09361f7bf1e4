//! What the planner precomputes once per map: which cells are safe for the robot, what it costs
//! to enter each, and which safe cells can reach which (connected-region labels).

use super::obstacle_distance::ObstacleDistanceGrid;
use crate::map::{GridGeometry, OccupancyGrid};
use std::sync::atomic::{AtomicU64, Ordering};

/// The next grid version ([`PlanningGrid::version`]); 0 is never given out.
static NEXT_VERSION: AtomicU64 = AtomicU64::new(1);

/// The planner's parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlannerParams {
    /// A cell is safe only if no obstacle cell centre lies within this distance of its centre, m.
    pub robot_radius_m: f64,
    /// Paths keep this much room beyond the robot radius where there is some: entering a cell
    /// closer than `robot_radius_m + clearance_m` to an obstacle costs more, m.
    pub clearance_m: f64,
    /// Extra cost of a step into a cell right at the robot radius, as a share of the step's
    /// length, falling to 0 at `clearance_m` beyond ([`clearance_extra`]). A path then costs
    /// at most `1 + clearance_cost` times its length, so the cheapest path is at most that
    /// many times longer than the shortest.
    pub clearance_cost: f64,
    /// How fast the extra cost falls with the room beyond the radius, 1/m: exponentially, as
    /// Nav2's inflation layer (`cost_scaling_factor`), shifted to reach 0 at `clearance_m`;
    /// 0 falls linearly. A slow decay over a long `clearance_m` keeps a gradient across a
    /// whole doorway or corridor, so paths pass their middle.
    pub clearance_decay_per_m: f64,
    /// Unknown cells (and the outside of the map) are obstacles ([`super::is_obstacle`]).
    pub unknown_is_obstacle: bool,
    /// With `unknown_is_obstacle`, an unknown cell makes a cell unsafe only within this
    /// distance, m (None: `robot_radius_m`, as an occupied cell). Missions keep their safety
    /// margin from walls but not from the unknown: a corridor's mouth whose far part is still
    /// in a corner's shadow has no cell the margin's width from that shadow, and the robot
    /// could never go and look (the collision guard covers a wall hidden in the unknown).
    pub unknown_radius_m: Option<f64>,
}

impl Default for PlannerParams {
    /// The reference A* test's radius (0.1 m) and `planner.ron`'s defaults.
    fn default() -> Self {
        Self {
            robot_radius_m: 0.1,
            clearance_m: 0.8,
            clearance_cost: 1.5,
            clearance_decay_per_m: 6.0,
            unknown_is_obstacle: true,
            unknown_radius_m: None,
        }
    }
}

/// Cell of the padded grid that marks "not traversable" in [`PlanningGrid::step_cost`].
pub(crate) const BLOCKED: f32 = 0.0;
/// Region label of an unsafe cell.
const NO_REGION: u32 = 0;

/// A map prepared for planning: the obstacle distance grid, safety, step costs and
/// connected-region labels. Rebuild it (reusing its buffers) whenever the map changes; plan on
/// it as often as needed with a [`super::Planner`].
///
/// The per-cell arrays are padded with one blocked cell on every side, so that the search
/// reads neighbours without bounds checks: padded index `(y + 1) * stride + (x + 1)`.
#[derive(Clone, Debug, Default)]
pub struct PlanningGrid {
    params: PlannerParams,
    obstacles: ObstacleDistanceGrid,
    /// Distances to occupied cells alone, when unknown cells have their own radius.
    occupied: ObstacleDistanceGrid,
    /// Safe iff the obstacle distance is above this, m (see [`unsafe_distance_limit_m`]).
    safe_above_m: f32,
    /// With a smaller radius for unknown cells: safe iff the distance to occupied cells is
    /// above `safe_above_m` and the distance to any obstacle above this, m.
    safe_above_unknown_m: Option<f32>,
    /// Per padded cell: the cost multiplier of entering it (>= 1), or [`BLOCKED`].
    step_cost: Vec<f32>,
    /// Per padded cell: its connected region (1, 2, ...), or [`NO_REGION`] if unsafe.
    region: Vec<u32>,
    /// Padded row length, `width + 2`.
    stride: usize,
    /// Number of regions.
    regions: u32,
    /// The largest region and its cell count (None without safe cells).
    largest_region: Option<(u32, usize)>,
    /// Breadth-first queue of the labelling, kept for the next rebuild.
    queue: Vec<u32>,
    /// Identifies the step costs: a rebuild that changes any (or the row length) takes a new
    /// version, one that leaves them all as they were keeps it. Tables computed from a grid
    /// (the planner's landmarks) are valid exactly while the version is theirs.
    version: u64,
    /// The step costs before the last rebuild, to tell whether it changed them.
    previous_step_cost: Vec<f32>,
}

impl PlanningGrid {
    /// `map` prepared for planning with `params`.
    pub fn new(map: &OccupancyGrid, params: &PlannerParams) -> Self {
        let mut grid = Self::default();
        grid.rebuild(map, params);
        grid
    }

    /// Prepares `map` with `params`, reusing this grid's buffers (no allocation once they are
    /// large enough).
    pub fn rebuild(&mut self, map: &OccupancyGrid, params: &PlannerParams) {
        self.params = *params;
        self.obstacles.compute(map, params.unknown_is_obstacle);
        self.safe_above_m = unsafe_distance_limit_m(params.robot_radius_m, map.resolution_m);
        self.safe_above_unknown_m = params
            .unknown_radius_m
            .filter(|&r| params.unknown_is_obstacle && r < params.robot_radius_m)
            .map(|r| unsafe_distance_limit_m(r, map.resolution_m));
        if self.safe_above_unknown_m.is_some() {
            self.occupied.compute(map, false);
        }
        let previous_stride = self.stride;
        std::mem::swap(&mut self.step_cost, &mut self.previous_step_cost);
        self.fill_step_costs();
        // Region labels follow from the step costs alone, so equal costs keep the version.
        let unchanged = self.version != 0
            && previous_stride == self.stride
            && self.previous_step_cost == self.step_cost;
        if !unchanged {
            self.version = NEXT_VERSION.fetch_add(1, Ordering::Relaxed);
        }
        self.label_regions();
    }

    fn fill_step_costs(&mut self) {
        let distance = &self.obstacles.distance_m;
        let (width, height) = (distance.width, distance.height);
        self.stride = width + 2;
        self.step_cost.clear();
        self.step_cost.resize(self.stride * (height + 2), BLOCKED);
        let safe_above = self.safe_above_m;
        let radius = self.params.robot_radius_m;
        let params = self.params;
        let cost_of = |d: f32| {
            let room = (f64::from(d) - radius).max(0.0);
            (1.0 + clearance_extra(&params, room)) as f32
        };
        let rows = distance.cells.chunks(width.max(1)).enumerate().take(height);
        match self.safe_above_unknown_m {
            None => {
                for (y, row) in rows {
                    let start = (y + 1) * self.stride + 1;
                    for (cost, &d) in self.step_cost[start..start + width].iter_mut().zip(row) {
                        *cost = if d > safe_above { cost_of(d) } else { BLOCKED };
                    }
                }
            }
            Some(safe_above_unknown) => {
                let occupied = &self.occupied.distance_m.cells;
                for (y, row) in rows {
                    let start = (y + 1) * self.stride + 1;
                    let occupied_row = &occupied[y * width..(y + 1) * width];
                    let cells = self.step_cost[start..start + width].iter_mut();
                    for ((cost, &d), &d_occupied) in cells.zip(row).zip(occupied_row) {
                        // The cost still falls with the room from the unknown too: paths
                        // keep to known space where there is some.
                        *cost = if d > safe_above_unknown && d_occupied > safe_above {
                            cost_of(d)
                        } else {
                            BLOCKED
                        };
                    }
                }
            }
        }
    }

    /// Labels the 4-connected components of the safe cells. 8-connected moves without corner
    /// cutting connect exactly the same cells: a diagonal step needs both cells beside it safe,
    /// and those are a 4-connected detour.
    fn label_regions(&mut self) {
        self.region.clear();
        self.region.resize(self.step_cost.len(), NO_REGION);
        self.regions = 0;
        self.largest_region = None;
        let stride = self.stride;
        for seed in 0..self.step_cost.len() {
            if self.step_cost[seed] == BLOCKED || self.region[seed] != NO_REGION {
                continue;
            }
            self.regions += 1;
            let label = self.regions;
            self.region[seed] = label;
            self.queue.clear();
            self.queue.push(seed as u32);
            let mut next = 0;
            while let Some(&cell) = self.queue.get(next) {
                next += 1;
                let cell = cell as usize;
                // The padding is blocked, so the neighbours of a safe cell are all in range.
                for n in [cell - 1, cell + 1, cell - stride, cell + stride] {
                    if self.step_cost[n] != BLOCKED && self.region[n] == NO_REGION {
                        self.region[n] = label;
                        self.queue.push(n as u32);
                    }
                }
            }
            if self
                .largest_region
                .is_none_or(|(_, size)| self.queue.len() > size)
            {
                self.largest_region = Some((label, self.queue.len()));
            }
        }
    }

    /// The parameters this grid was built with.
    pub fn params(&self) -> &PlannerParams {
        &self.params
    }

    /// The map's geometry.
    pub fn geometry(&self) -> &GridGeometry {
        self.obstacles.distance_m.geometry()
    }

    /// The obstacle distance grid.
    pub fn obstacles(&self) -> &ObstacleDistanceGrid {
        &self.obstacles
    }

    /// Whether cell (x, y) is safe (false outside the map).
    pub fn is_safe(&self, x: i64, y: i64) -> bool {
        self.padded(x, y)
            .is_some_and(|i| self.step_cost[i] != BLOCKED)
    }

    /// The connected region of cell (x, y): `Some(label)` for a safe cell (cells with the same
    /// label reach each other), `None` for an unsafe cell or outside the map.
    pub fn region(&self, x: i64, y: i64) -> Option<u32> {
        self.padded(x, y)
            .map(|i| self.region[i])
            .filter(|&r| r != NO_REGION)
    }

    /// Number of connected regions of safe cells.
    pub fn region_count(&self) -> u32 {
        self.regions
    }

    /// The largest connected region (the first of equal ones), None without safe cells.
    pub fn largest_region(&self) -> Option<u32> {
        self.largest_region.map(|(label, _)| label)
    }

    /// Cells of the largest connected region (0 without safe cells).
    pub fn largest_region_cells(&self) -> usize {
        self.largest_region.map_or(0, |(_, size)| size)
    }

    /// The version of the step costs: equal versions mean equal costs (see the field).
    pub fn version(&self) -> u64 {
        self.version
    }

    /// Region labels of the padded cells (0: unsafe).
    pub(crate) fn region_labels(&self) -> &[u32] {
        &self.region
    }

    /// Padded index of cell (x, y), or `None` outside the map.
    pub(crate) fn padded(&self, x: i64, y: i64) -> Option<usize> {
        self.geometry()
            .in_bounds(x, y)
            .then(|| (y as usize + 1) * self.stride + x as usize + 1)
    }

    /// Padded row length.
    pub(crate) fn stride(&self) -> usize {
        self.stride
    }

    /// Step cost multipliers of the padded cells ([`BLOCKED`] where not traversable).
    pub(crate) fn step_costs(&self) -> &[f32] {
        &self.step_cost
    }
}

/// The extra step cost, as a share of the step's length, of a cell with `room_m` beyond the
/// robot radius to its nearest obstacle: `clearance_cost` at no room, falling to 0 at
/// `clearance_m` and beyond. With decay k = `clearance_decay_per_m` and C = `clearance_m`:
/// `clearance_cost * (exp(-k room) - exp(-k C)) / (1 - exp(-k C))` (Nav2's exponential
/// inflation, shifted and scaled to run from the full cost to 0 without a step); k = 0 is
/// the linear `clearance_cost * (1 - room / C)`.
pub fn clearance_extra(params: &PlannerParams, room_m: f64) -> f64 {
    let (c, w, k) = (
        params.clearance_m,
        params.clearance_cost,
        params.clearance_decay_per_m,
    );
    if !(c > 0.0 && w > 0.0 && room_m < c) {
        return 0.0;
    }
    let room = room_m.max(0.0);
    // k C below this is a linear fall to rounding (and avoids 0 / 0).
    if k * c < 1e-6 {
        return w * (1.0 - room / c);
    }
    let floor = (-k * c).exp();
    (w * ((-k * room).exp() - floor) / (1.0 - floor)).clamp(0.0, w)
}

/// The obstacle distance, m, at or below which a cell is unsafe for `robot_radius_m` on cells
/// of `resolution_m`, placed between two possible cell distances so that no rounding can move
/// a cell across it.
///
/// The reference test calls a cell unsafe when an obstacle cell at offset (dx, dy) has
/// `sqrt(dx^2 + dy^2) * res <= radius`, in f64. Distances between cell centres are square
/// roots of integers `n`; the largest `n` meeting that test is found with the test's own
/// arithmetic, and the limit is the midpoint between `sqrt(n)` and `sqrt(n + 1)` cells (the
/// distance grid stores f32, which would put a distance of exactly the radius, 0.1 m, just
/// above 0.1).
pub fn unsafe_distance_limit_m(robot_radius_m: f64, resolution_m: f64) -> f32 {
    let within = |n: u64| (n as f64).sqrt() * resolution_m <= robot_radius_m;
    if !within(0) {
        // A negative or NaN radius: only obstacle cells themselves are unsafe.
        return (0.5 * resolution_m) as f32;
    }
    let ratio = robot_radius_m / resolution_m;
    // Start near the answer and step to it exactly (the estimate is off by rounding only).
    let mut n = if ratio.is_finite() {
        (ratio * ratio).min(1e15) as u64
    } else {
        return f32::INFINITY;
    };
    while n > 0 && !within(n) {
        n -= 1;
    }
    while within(n + 1) {
        n += 1;
    }
    (((n as f64).sqrt() + ((n + 1) as f64).sqrt()) * 0.5 * resolution_m) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The reference test's safety rule (spec section 2, step 4), with the obstacle rule of
    /// the planner: no obstacle cell within the radius.
    /// With `unknown_radius_m`, unknown cells and the outside count only within that radius.
    fn reference_safe(map: &OccupancyGrid, params: &PlannerParams, x: i64, y: i64) -> bool {
        let res = map.resolution_m;
        let unknown_radius = params
            .unknown_radius_m
            .filter(|&r| params.unknown_is_obstacle && r < params.robot_radius_m)
            .unwrap_or(params.robot_radius_m);
        let k = (params.robot_radius_m / res).ceil() as i64;
        for dy in -k..=k {
            for dx in -k..=k {
                let distance = ((dx * dx + dy * dy) as f64).sqrt() * res;
                if distance > params.robot_radius_m {
                    continue;
                }
                let (cx, cy) = (x + dx, y + dy);
                let (occupied, unknown) = if map.in_bounds(cx, cy) {
                    let v = map.get(cx, cy);
                    (
                        super::super::is_obstacle(v, false),
                        params.unknown_is_obstacle && v == 0,
                    )
                } else {
                    (false, params.unknown_is_obstacle)
                };
                if occupied || (unknown && distance <= unknown_radius) {
                    return false;
                }
            }
        }
        true
    }

    #[test]
    fn limit_sits_between_cell_distances() {
        // 0.1 m on 5 cm cells: 2 cells is unsafe, sqrt(5) cells is safe.
        let limit = unsafe_distance_limit_m(0.1, 0.05);
        assert!(
            limit > 0.1f32 && limit < (5f64.sqrt() * 0.05) as f32,
            "{limit}"
        );
        assert!(unsafe_distance_limit_m(0.0, 0.05) < 0.05);
        assert!(unsafe_distance_limit_m(-1.0, 0.05) < 0.05);
        assert!(unsafe_distance_limit_m(f64::NAN, 0.05) < 0.05);
        assert_eq!(unsafe_distance_limit_m(1.0, 0.0), f32::INFINITY);
        // 0.12 m: sqrt(5) * 0.05 = 0.1118 is within, sqrt(8) * 0.05 = 0.141 is not.
        let limit = unsafe_distance_limit_m(0.12, 0.05);
        assert!(limit > 0.1118 && limit < 0.12, "{limit}");
    }

    /// The number of 4-connected components of the reference rule's safe cells.
    fn reference_region_count(map: &OccupancyGrid, params: &PlannerParams) -> u32 {
        let (w, h) = (map.width as i64, map.height as i64);
        let mut seen = vec![false; (w * h) as usize];
        let mut count = 0;
        for start in 0..w * h {
            if seen[start as usize] || !reference_safe(map, params, start % w, start / w) {
                continue;
            }
            count += 1;
            let mut stack = vec![start];
            seen[start as usize] = true;
            while let Some(i) = stack.pop() {
                let (x, y) = (i % w, i / w);
                for (nx, ny) in [(x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)] {
                    let j = ny * w + nx;
                    if map.in_bounds(nx, ny)
                        && !seen[j as usize]
                        && reference_safe(map, params, nx, ny)
                    {
                        seen[j as usize] = true;
                        stack.push(j);
                    }
                }
            }
        }
        count
    }

    #[test]
    fn safety_matches_the_reference_rule_and_regions_split() {
        // A wall across the middle with a gap of `gap` cells.
        for (gap, connected) in [(3, false), (5, true)] {
            let mut map = OccupancyGrid::new(0.0, 0.0, 21, 15, 0.05);
            map.fill(-100);
            for x in 0..21 {
                if !(8..8 + gap).contains(&x) {
                    map.set(x, 7, 100);
                }
            }
            map.set(2, 12, 0); // one unknown cell
            for (unknown_is_obstacle, unknown_radius_m) in [
                (true, None),
                (false, None),
                (true, Some(0.05)),
                (false, Some(0.05)),
            ] {
                let params = PlannerParams {
                    unknown_is_obstacle,
                    unknown_radius_m,
                    ..PlannerParams::default()
                };
                let grid = PlanningGrid::new(&map, &params);
                for y in -1..16 {
                    for x in -1..22 {
                        let want = map.in_bounds(x, y) && reference_safe(&map, &params, x, y);
                        assert_eq!(grid.is_safe(x, y), want, "gap {gap} ({x}, {y})");
                        assert_eq!(grid.region(x, y).is_some(), want);
                    }
                }
                let (below, above) = (grid.region(10, 2), grid.region(10, 12));
                assert!(below.is_some() && above.is_some());
                assert_eq!(below == above, connected, "gap {gap}");
                // The reference's 4-connected components of its safe cells: with the
                // unknown's smaller radius a pocket beside the unknown cell is safe too.
                let want = reference_region_count(&map, &params);
                assert_eq!(grid.region_count(), want, "gap {gap}");
                if unknown_radius_m.is_none() {
                    assert_eq!(want, if connected { 1 } else { 2 });
                }
            }
        }
    }

    #[test]
    fn unknown_cells_block_only_within_their_own_radius() {
        // Free space, one unknown cell and one wall cell 12 cells apart.
        let mut map = OccupancyGrid::new(0.0, 0.0, 30, 15, 0.05);
        map.fill(-100);
        map.set(8, 7, 0);
        map.set(20, 7, 100);
        let full = PlannerParams {
            robot_radius_m: 0.18,
            ..PlannerParams::default()
        };
        let split = PlannerParams {
            unknown_radius_m: Some(0.1),
            ..full
        };
        let (full_grid, split_grid) = (
            PlanningGrid::new(&map, &full),
            PlanningGrid::new(&map, &split),
        );
        // 3 cells (0.15 m) from the unknown cell: unsafe for 0.18 m, safe for 0.1 m ...
        assert!(!full_grid.is_safe(11, 7));
        assert!(split_grid.is_safe(11, 7));
        // ... 2 cells is unsafe for both; and the wall keeps its full 0.18 m.
        assert!(!split_grid.is_safe(10, 7));
        assert!(!split_grid.is_safe(17, 7) && !full_grid.is_safe(17, 7));
        assert!(split_grid.is_safe(16, 7) == full_grid.is_safe(16, 7));
        // The outside (unknown) also blocks only within 0.1 m: 3 cells from the edge.
        assert!(split_grid.is_safe(2, 7) && !full_grid.is_safe(2, 7));
        // A larger unknown radius than the robot's changes nothing.
        let wider = PlannerParams {
            unknown_radius_m: Some(0.3),
            ..full
        };
        let wider_grid = PlanningGrid::new(&map, &wider);
        for y in 0..15 {
            for x in 0..30 {
                assert_eq!(
                    wider_grid.is_safe(x, y),
                    full_grid.is_safe(x, y),
                    "({x}, {y})"
                );
            }
        }
    }

    #[test]
    fn clearance_extra_runs_from_the_full_cost_to_zero_without_a_step() {
        for k in [0.0, 1e-9, 3.0, 10.0] {
            let params = PlannerParams {
                clearance_decay_per_m: k,
                ..PlannerParams::default()
            };
            let (w, c) = (params.clearance_cost, params.clearance_m);
            assert!((clearance_extra(&params, 0.0) - w).abs() < 1e-9, "k {k}");
            assert!(clearance_extra(&params, c - 1e-9) < 1e-6, "k {k}");
            assert_eq!(clearance_extra(&params, c), 0.0);
            assert_eq!(clearance_extra(&params, 5.0), 0.0);
            // Falls all the way, and for k > 0 faster near the wall than far out.
            let steps: Vec<f64> = (0..=12)
                .map(|i| clearance_extra(&params, c * f64::from(i) / 12.0))
                .collect();
            assert!(steps.windows(2).all(|s| s[0] > s[1]), "k {k}: {steps:?}");
            if k >= 3.0 {
                assert!(steps[0] - steps[1] > steps[10] - steps[11], "k {k}");
            }
        }
        // k = 0 is the linear rule.
        let linear = PlannerParams {
            clearance_decay_per_m: 0.0,
            ..PlannerParams::default()
        };
        let half = clearance_extra(&linear, 0.5 * linear.clearance_m);
        assert!((half - 0.5 * linear.clearance_cost).abs() < 1e-12);
        let none = PlannerParams {
            clearance_m: 0.0,
            ..PlannerParams::default()
        };
        assert_eq!(clearance_extra(&none, 0.0), 0.0);
    }

    #[test]
    fn step_costs_grow_near_obstacles() {
        let mut map = OccupancyGrid::new(0.0, 0.0, 30, 5, 0.05);
        map.fill(-100);
        for y in 0..5 {
            map.set(0, y, 100);
        }
        let params = PlannerParams {
            unknown_is_obstacle: false,
            ..PlannerParams::default()
        };
        let grid = PlanningGrid::new(&map, &params);
        let cost = |x: i64| grid.step_costs()[grid.padded(x, 2).unwrap()];
        assert_eq!(cost(2), BLOCKED);
        // 3 cells = 0.15 m from the wall: 0.05 m of room, exponential decay.
        let (k, c) = (params.clearance_decay_per_m, params.clearance_m);
        let want = 1.0
            + params.clearance_cost * ((-k * 0.05f64).exp() - (-k * c).exp())
                / (1.0 - (-k * c).exp());
        assert!(
            (f64::from(cost(3)) - want).abs() < 1e-6,
            "{} {want}",
            cost(3)
        );
        // Radius + clearance_m = 0.9 m = 18 cells: all the room it wants.
        assert!(
            (3..18).all(|x| cost(x) > cost(x + 1)),
            "falls all the way out"
        );
        assert_eq!(cost(18), 1.0);
        assert_eq!(cost(29), 1.0);
        // Rebuilding for a smaller map reuses the grid.
        let small = OccupancyGrid::new(0.0, 0.0, 2, 2, 0.05);
        let mut grid = grid;
        grid.rebuild(&small, &PlannerParams::default());
        assert_eq!(grid.region_count(), 0);
        assert!(!grid.is_safe(0, 0));
    }
}
