//! A* on a [`PlanningGrid`]: 8-connected, no corner cutting, octile heuristic, step costs that
//! grow near obstacles; the cell path shortened into few safe straight segments.

use super::landmarks::{LANDMARKS, Landmarks};
use super::planning_grid::{BLOCKED, PlanningGrid};
use super::shortening::shorten;
use std::collections::BinaryHeap;
use std::f32::consts::SQRT_2;

/// Why there is no path. Every case but [`NoPath::Unreachable`] is decided from the
/// precomputed grid without a search.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum NoPath {
    /// The start is outside the map (or not a finite point).
    #[error("the start is outside the map")]
    StartOutside,
    /// The goal is outside the map (or not a finite point).
    #[error("the goal is outside the map")]
    GoalOutside,
    /// The start cell is not safe: an obstacle lies within the robot radius.
    #[error("the start is not safe (an obstacle within the robot radius)")]
    StartUnsafe,
    /// The goal cell is not safe.
    #[error("the goal is not safe (an obstacle within the robot radius)")]
    GoalUnsafe,
    /// Start and goal lie in different connected regions of safe cells.
    #[error("the goal cannot be reached: it is in another region of safe cells")]
    Unreachable,
}

/// A planned path.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PlannedPath {
    /// The waypoints, m: the start point, the corners, the goal point. Each straight segment
    /// stays in safe cells.
    pub waypoints: Vec<[f64; 2]>,
    /// Cells of the grid path before shortening (start and goal cells included).
    pub grid_cells: usize,
    /// Cells the search expanded.
    pub expanded: usize,
}

impl PlannedPath {
    /// Length of the polyline, m.
    pub fn length_m(&self) -> f64 {
        self.waypoints
            .windows(2)
            .map(|s| (s[1][0] - s[0][0]).hypot(s[1][1] - s[0][1]))
            .sum()
    }

    /// The waypoints as poses `[x, y, theta]`: each heading along the segment that leaves the
    /// waypoint, the last along the segment that arrives (0 for a single point).
    pub fn poses(&self) -> Vec<[f64; 3]> {
        let heading = |a: [f64; 2], b: [f64; 2]| (b[1] - a[1]).atan2(b[0] - a[0]);
        let n = self.waypoints.len();
        (0..n)
            .map(|i| {
                let p = self.waypoints[i];
                let theta = match (i + 1 < n, i > 0) {
                    (true, _) => heading(p, self.waypoints[i + 1]),
                    (false, true) => heading(self.waypoints[i - 1], p),
                    (false, false) => 0.0,
                };
                [p[0], p[1], theta]
            })
            .collect()
    }
}

/// Search state of one cell; valid only when `stamp` is the planner's current generation.
#[derive(Clone, Copy, Debug, Default)]
struct CellState {
    stamp: u32,
    closed: bool,
    parent: u32,
    /// Cost from the start, cells.
    g: f32,
    /// The heuristic's bound to the goal, cells, computed once when the cell is first reached.
    h: f32,
}

/// When the planner builds landmark tables ([`Landmarks`]) for a grid.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum LandmarkPolicy {
    /// Never: the octile heuristic only.
    Never,
    /// Once the octile searches on one grid version have expanded as many cells as building
    /// the tables would (a Dijkstra per landmark, and one to seed the choice, over the largest
    /// region): the rent-or-buy rule, so the tables never cost more than the searches
    /// already done on that grid. A map rebuilt every replan with few searches on each never
    /// pays for them; a map searched again and again does once.
    #[default]
    WhenWorthIt,
}

/// The per-cell search state, the open list and the last path: what one search fills.
#[derive(Clone, Debug, Default)]
struct Search {
    cells: Vec<CellState>,
    generation: u32,
    /// Open list of [`open_entry`]s.
    open: BinaryHeap<u128>,
    path: Vec<u32>,
    /// Cost from the start to each cell of `path`, m.
    path_costs_m: Vec<f64>,
}

/// The A* planner. It owns its buffers (per-cell search state stamped with a generation, the
/// open list, the cell path, the shortening's candidates), so planning again and again on a
/// map allocates only the returned waypoints (and, once per grid version when
/// [`LandmarkPolicy::WhenWorthIt`] finds them worth it, the landmark tables).
#[derive(Clone, Debug, Default)]
pub struct Planner {
    search: Search,
    candidates: Vec<([f64; 2], f64)>,
    policy: LandmarkPolicy,
    /// Tables of one grid version; used only on a grid of that version.
    landmarks: Option<Landmarks>,
    /// Cells expanded by octile searches on one grid version: (version, cells).
    octile_expanded: (u64, usize),
}

/// Heap key: the lowest f first and, among equal f, the highest g (the node nearest the goal),
/// which keeps A* from widening over the many equally short paths of an open grid. For
/// non-negative floats the bit patterns order as the values.
fn open_key(f: f32, g: f32) -> u64 {
    (u64::from(!f.to_bits()) << 32) | u64::from(g.to_bits())
}

/// Open-list entry of `cell`: [`open_key`] above the cell, so that the heap's largest is the
/// same as of `(key, cell)` pairs but compares in one 128-bit comparison (two instructions)
/// rather than a branch per field.
#[inline(always)]
fn open_entry(f: f32, g: f32, cell: u32) -> u128 {
    (u128::from(open_key(f, g)) << 32) | u128::from(cell)
}

impl Planner {
    /// A planner with empty buffers; they grow on first use. It builds landmark tables when
    /// they are worth it ([`LandmarkPolicy::WhenWorthIt`]).
    pub fn new() -> Self {
        Self::default()
    }

    /// A planner that builds landmark tables by `policy`.
    pub fn with_policy(policy: LandmarkPolicy) -> Self {
        Self {
            policy,
            ..Self::default()
        }
    }

    /// Builds landmark tables for `grid` now (unless it already has them), whatever the
    /// policy: for a caller that knows it will search one map many times.
    pub fn build_landmarks(&mut self, grid: &PlanningGrid) {
        if !self.has_landmarks_for(grid) {
            self.landmarks = Landmarks::build(grid);
        }
    }

    /// Whether the planner holds landmark tables built for `grid`'s version.
    pub fn has_landmarks_for(&self, grid: &PlanningGrid) -> bool {
        grid.version() != 0
            && self
                .landmarks
                .as_ref()
                .is_some_and(|l| l.version() == grid.version())
    }

    /// Plans on `grid` from the point `start` to the point `goal` (m, map frame).
    ///
    /// A start or goal outside the map, in an unsafe cell or in another connected region
    /// answers at once; otherwise A* finds the cheapest grid path (steps of 1 or sqrt 2 cells,
    /// each weighted by the entered cell's step cost, no diagonal past an unsafe cell), which is
    /// then shortened into straight segments that stay in safe cells. With landmark tables for
    /// this grid (and the start's region) the heuristic is the larger of the octile distance
    /// and the landmark bound; either is admissible and consistent, so the path is cheapest.
    pub fn plan(
        &mut self,
        grid: &PlanningGrid,
        start: [f64; 2],
        goal: [f64; 2],
    ) -> Result<PlannedPath, NoPath> {
        let geometry = grid.geometry();
        let start_cell = geometry
            .cell_of(start[0], start[1])
            .ok_or(NoPath::StartOutside)?;
        let goal_cell = geometry
            .cell_of(goal[0], goal[1])
            .ok_or(NoPath::GoalOutside)?;
        let start_region = grid
            .region(start_cell.0, start_cell.1)
            .ok_or(NoPath::StartUnsafe)?;
        let goal_region = grid
            .region(goal_cell.0, goal_cell.1)
            .ok_or(NoPath::GoalUnsafe)?;
        if start_region != goal_region {
            return Err(NoPath::Unreachable);
        }
        let padded = |(x, y): (i64, i64)| grid.padded(x, y).ok_or(NoPath::Unreachable);
        let (start_padded, goal_padded) = (padded(start_cell)?, padded(goal_cell)?);
        let landmarks = self
            .landmarks
            .as_ref()
            .filter(|l| grid.version() != 0 && l.version() == grid.version())
            .filter(|l| l.region() == start_region);
        let expanded = self
            .search
            .run(grid, start_padded, goal_padded, landmarks)?;
        if landmarks.is_none() {
            self.count_octile_search(grid, start_region, expanded);
        }
        let mut path = PlannedPath {
            waypoints: Vec::new(),
            grid_cells: self.search.path.len(),
            expanded,
        };
        shorten(
            grid,
            &self.search.path,
            &self.search.path_costs_m,
            start,
            goal,
            &mut self.candidates,
            &mut path.waypoints,
        );
        Ok(path)
    }

    /// Counts an octile search's expansions on `grid`, building landmark tables for the next
    /// searches once they are worth it (see [`LandmarkPolicy::WhenWorthIt`]).
    fn count_octile_search(&mut self, grid: &PlanningGrid, region: u32, expanded: usize) {
        if self.policy == LandmarkPolicy::Never || grid.version() == 0 {
            return;
        }
        if self.octile_expanded.0 != grid.version() {
            self.octile_expanded = (grid.version(), 0);
        }
        self.octile_expanded.1 += expanded;
        let table_cost = (LANDMARKS + 1) * grid.largest_region_cells();
        if self.octile_expanded.1 >= table_cost
            && grid.largest_region() == Some(region)
            && !self.has_landmarks_for(grid)
        {
            self.landmarks = Landmarks::build(grid);
        }
    }

    /// The cost of the last successful plan's grid path (start cell centre to goal cell
    /// centre, step lengths times step costs), m.
    pub fn last_grid_cost_m(&self) -> f64 {
        self.search.path_costs_m.last().copied().unwrap_or(0.0)
    }

    /// The grid path of the last successful plan, as cells (x, y) from start to goal.
    pub fn last_grid_path(&self, grid: &PlanningGrid) -> Vec<(usize, usize)> {
        let stride = grid.stride().max(1);
        self.search
            .path
            .iter()
            .map(|&p| {
                let p = p as usize;
                (
                    (p % stride).saturating_sub(1),
                    (p / stride).saturating_sub(1),
                )
            })
            .collect()
    }
}

/// A lower bound of the cost from a padded cell (at `x`, `y`, cells) to the search's goal,
/// cells. A trait rather than a closure so that it can be forced inline: the compiler left the
/// closure a call per reached cell.
trait Bound {
    fn bound(&self, cell: usize, x: f32, y: f32) -> f32;
}

/// Octile distance to the goal, cells; from coordinates, so that no neighbour costs a
/// division. Every step costs at least its length, so it is a lower bound.
#[derive(Clone, Copy)]
struct Octile {
    goal_x: f32,
    goal_y: f32,
}

impl Bound for Octile {
    #[inline(always)]
    fn bound(&self, _: usize, x: f32, y: f32) -> f32 {
        let (dx, dy) = ((x - self.goal_x).abs(), (y - self.goal_y).abs());
        dx.max(dy) + (SQRT_2 - 1.0) * dx.min(dy)
    }
}

/// The larger of the octile distance and the landmark bound.
struct WithLandmarks<'a> {
    octile: Octile,
    tables: &'a Landmarks,
    goal_row: [f32; LANDMARKS],
}

impl Bound for WithLandmarks<'_> {
    #[inline(always)]
    fn bound(&self, cell: usize, x: f32, y: f32) -> f32 {
        let landmark = Landmarks::bound(self.tables.row(cell), &self.goal_row);
        self.octile.bound(cell, x, y).max(landmark)
    }
}

impl Search {
    /// A* from padded cell `start` to `goal`, with the landmark bound when `landmarks` (built
    /// for this grid and the start's region) are given; the cell path goes into `self.path`.
    /// Returns the number of expanded cells.
    fn run(
        &mut self,
        grid: &PlanningGrid,
        start: usize,
        goal: usize,
        landmarks: Option<&Landmarks>,
    ) -> Result<usize, NoPath> {
        let stride = grid.stride();
        let octile = Octile {
            goal_x: (goal % stride) as f32,
            goal_y: (goal / stride) as f32,
        };
        match landmarks {
            None => self.astar(grid, start, goal, octile),
            Some(tables) => {
                let bound = WithLandmarks {
                    octile,
                    tables,
                    goal_row: *tables.row(goal),
                };
                self.astar(grid, start, goal, bound)
            }
        }
    }

    /// A* with `heuristic`, a consistent lower bound to `goal`, cells.
    #[inline(always)]
    fn astar(
        &mut self,
        grid: &PlanningGrid,
        start: usize,
        goal: usize,
        heuristic: impl Bound,
    ) -> Result<usize, NoPath> {
        let costs = grid.step_costs();
        let stride = grid.stride();
        if self.cells.len() != costs.len() {
            self.cells.clear();
            self.cells.resize(costs.len(), CellState::default());
            self.generation = 0;
        }
        self.generation = self.generation.wrapping_add(1);
        if self.generation == 0 {
            // Wrapped: old stamps could look current.
            self.cells.fill(CellState::default());
            self.generation = 1;
        }
        let generation = self.generation;
        self.open.clear();
        let start_xy = ((start % stride) as f32, (start / stride) as f32);
        let start_h = heuristic.bound(start, start_xy.0, start_xy.1);
        self.cells[start] = CellState {
            stamp: generation,
            closed: false,
            parent: start as u32,
            g: 0.0,
            h: start_h,
        };
        // The entry to pop next when it is known without the heap: the best new entry of an
        // expansion that beats the heap's top (see below).
        let mut next = Some(open_entry(start_h, 0.0, start as u32));
        let mut expanded = 0;
        while let Some(entry) = next.take().or_else(|| self.open.pop()) {
            let cell = entry as u32 as usize;
            let state = &mut self.cells[cell];
            if state.closed {
                continue; // A stale entry: the cell was reached more cheaply since.
            }
            state.closed = true;
            expanded += 1;
            if cell == goal {
                self.trace_back(start, goal, grid.geometry().resolution_m);
                return Ok(expanded);
            }
            let g = state.g;
            let (x, y) = ((cell % stride) as f32, (cell / stride) as f32);
            // The best entry of this expansion, held back from the heap: under a tight bound
            // it is most often the next to pop (f unchanged, g larger), and then it skips a
            // push and a pop, the heap's whole cost, at the same order of pops.
            let mut best: Option<u128> = None;
            // The padding is blocked, so a safe cell's neighbours are all in range.
            let (left, right, down, up) = (cell - 1, cell + 1, cell - stride, cell + stride);
            let open = [
                costs[left] != BLOCKED,
                costs[right] != BLOCKED,
                costs[down] != BLOCKED,
                costs[up] != BLOCKED,
            ];
            // A macro, not a closure: the compiler kept the closure a call per neighbour
            // (a third of the search's time, perf).
            macro_rules! relax {
                ($n:expr, $nx:expr, $ny:expr, $length:expr) => {
                    'relax: {
                        let n: usize = $n;
                        let step = costs[n];
                        if step == BLOCKED {
                            break 'relax;
                        }
                        let g_new = g + $length * step;
                        let s = &mut self.cells[n];
                        if s.stamp != generation {
                            *s = CellState {
                                stamp: generation,
                                closed: false,
                                parent: cell as u32,
                                g: g_new,
                                h: heuristic.bound(n, $nx, $ny),
                            };
                        } else if s.closed || g_new >= s.g {
                            break 'relax;
                        } else {
                            s.g = g_new;
                            s.parent = cell as u32;
                        }
                        let entry = open_entry(g_new + s.h, g_new, n as u32);
                        match best {
                            Some(held) if held > entry => self.open.push(entry),
                            Some(held) => {
                                self.open.push(held);
                                best = Some(entry);
                            }
                            None => best = Some(entry),
                        }
                    }
                };
            }
            relax!(left, x - 1.0, y, 1.0);
            relax!(right, x + 1.0, y, 1.0);
            relax!(down, x, y - 1.0, 1.0);
            relax!(up, x, y + 1.0, 1.0);
            // No corner cutting: a diagonal step needs both cells beside it open.
            if open[0] && open[2] {
                relax!(down - 1, x - 1.0, y - 1.0, SQRT_2);
            }
            if open[1] && open[2] {
                relax!(down + 1, x + 1.0, y - 1.0, SQRT_2);
            }
            if open[0] && open[3] {
                relax!(up - 1, x - 1.0, y + 1.0, SQRT_2);
            }
            if open[1] && open[3] {
                relax!(up + 1, x + 1.0, y + 1.0, SQRT_2);
            }
            // Entries are distinct (a cell is pushed again only with a lower g), so the held
            // entry beats the top or loses to it: popping it next is the heap's own order.
            if let Some(held) = best {
                if self.open.peek().is_none_or(|&top| held > top) {
                    next = Some(held);
                } else {
                    self.open.push(held);
                }
            }
        }
        // Unreachable within one region; kept as an answer rather than a panic.
        Err(NoPath::Unreachable)
    }

    /// Fills `self.path` with the cells from `start` to `goal` along the parents, and
    /// `self.path_costs_m` with their costs from the start (m, on cells of `resolution_m`).
    fn trace_back(&mut self, start: usize, goal: usize, resolution_m: f64) {
        self.path.clear();
        self.path_costs_m.clear();
        let mut cell = goal;
        loop {
            self.path.push(cell as u32);
            self.path_costs_m
                .push(f64::from(self.cells[cell].g) * resolution_m);
            if cell == start {
                break;
            }
            cell = self.cells[cell].parent as usize;
        }
        self.path.reverse();
        self.path_costs_m.reverse();
    }
}

#[cfg(test)]
mod tests {
    use super::super::{PlannerParams, path_is_safe};
    use super::*;
    use crate::map::OccupancyGrid;
    use std::collections::BinaryHeap;

    fn open_params() -> PlannerParams {
        PlannerParams {
            unknown_is_obstacle: false,
            ..PlannerParams::default()
        }
    }

    /// A 4 m x 2 m room, 5 cm cells, with a wall from the bottom up to y = 1.4 m at x = 2 m.
    fn wall_room() -> OccupancyGrid {
        let mut map = OccupancyGrid::new(0.0, 0.0, 80, 40, 0.05);
        map.fill(-100);
        for y in 0..28 {
            map.set(40, y, 100);
        }
        map
    }

    /// The linear clearance cost of 0.3 m and 25 % (the defaults before issue 18), whose
    /// paths stay within 1.1 times the shortest way over the wall below.
    fn linear_params() -> PlannerParams {
        PlannerParams {
            clearance_m: 0.3,
            clearance_cost: 0.25,
            clearance_decay_per_m: 0.0,
            ..open_params()
        }
    }

    #[test]
    fn plans_around_a_wall_with_few_safe_waypoints() {
        let map = wall_room();
        let grid = PlanningGrid::new(&map, &linear_params());
        let mut planner = Planner::new();
        let (start, goal) = ([0.5, 0.5], [3.5, 0.5]);
        let path = planner
            .plan(&grid, start, goal)
            .expect("a path over the wall");
        assert_eq!(path.waypoints.first(), Some(&start));
        assert_eq!(path.waypoints.last(), Some(&goal));
        assert!(path_is_safe(&grid, &path.waypoints));
        assert!(path.waypoints.len() <= 5, "{:?}", path.waypoints);
        // Every way over the wall crosses the wall's column (x in [2.0, 2.05) m) in a safe
        // cell, at y >= 1.5 m: a polyline's highest point is a vertex, and its length is at
        // least that of the two straight legs over the crossing.
        assert!(
            path.waypoints.iter().any(|p| p[1] >= 1.5),
            "{:?}",
            path.waypoints
        );
        let shortest =
            (2.0 - start[0]).hypot(1.5 - start[1]) + (goal[0] - 2.05).hypot(1.5 - goal[1]);
        assert!(path.length_m() >= shortest);
        assert!(
            path.length_m() <= 1.1 * shortest,
            "{} vs {shortest}",
            path.length_m()
        );
        let poses = path.poses();
        assert_eq!(poses.len(), path.waypoints.len());
        assert!(poses[0][2] > 0.0, "first leg heads up: {poses:?}");
        // Same answer again from the reused buffers.
        assert_eq!(planner.plan(&grid, start, goal), Ok(path.clone()));
        let cells = planner.last_grid_path(&grid);
        assert_eq!(cells.len(), path.grid_cells);
        assert_eq!(cells.first(), Some(&(10, 10)));
        assert_eq!(cells.last(), Some(&(70, 10)));
        // The default cost, which keeps its gradient out to 0.8 m to centre doors, passes the
        // wall's end with more room (the map's edge, not an obstacle here, bounds it), still
        // safe and within its 1 + clearance_cost bound.
        let params = open_params();
        let grid = PlanningGrid::new(&map, &params);
        let wide = planner.plan(&grid, start, goal).expect("a path");
        assert!(path_is_safe(&grid, &wide.waypoints));
        let top = |p: &PlannedPath| p.waypoints.iter().map(|w| w[1]).fold(0.0, f64::max);
        assert!(top(&wide) > top(&path) + 0.1, "{:?}", wide.waypoints);
        assert!(wide.length_m() <= (1.0 + params.clearance_cost) * shortest);
    }

    #[test]
    fn failures_are_answered_without_a_search() {
        let mut map = wall_room();
        for y in 28..40 {
            map.set(40, y, 100); // the wall now closes the room off
        }
        let grid = PlanningGrid::new(&map, &open_params());
        let mut planner = Planner::new();
        let plan = |planner: &mut Planner, s, g| planner.plan(&grid, s, g);
        assert_eq!(
            plan(&mut planner, [0.5, 0.5], [3.5, 0.5]),
            Err(NoPath::Unreachable)
        );
        assert_eq!(
            plan(&mut planner, [-0.5, 0.5], [3.5, 0.5]),
            Err(NoPath::StartOutside)
        );
        assert_eq!(
            plan(&mut planner, [0.5, 0.5], [4.5, 0.5]),
            Err(NoPath::GoalOutside)
        );
        assert_eq!(
            plan(&mut planner, [2.0, 0.5], [0.5, 0.5]),
            Err(NoPath::StartUnsafe)
        );
        assert_eq!(
            plan(&mut planner, [0.5, 0.5], [2.06, 0.5]),
            Err(NoPath::GoalUnsafe)
        );
        assert_eq!(
            plan(&mut planner, [f64::NAN, 0.5], [0.5, 0.5]),
            Err(NoPath::StartOutside)
        );
        assert_eq!(
            plan(&mut planner, [0.5, 0.5], [0.5, f64::INFINITY]),
            Err(NoPath::GoalOutside)
        );
        // Start and goal in one cell: a two-point path.
        let path = plan(&mut planner, [0.5, 0.5], [0.51, 0.52]).expect("same cell");
        assert_eq!(path.waypoints, vec![[0.5, 0.5], [0.51, 0.52]]);
        assert_eq!(path.grid_cells, 1);
    }

    #[test]
    fn clearance_cost_keeps_paths_off_walls_where_there_is_room() {
        // A corridor 1 m wide: a straight run along it, start and goal near one side.
        let mut map = OccupancyGrid::new(0.0, 0.0, 100, 22, 0.05);
        map.fill(-100);
        for x in 0..100 {
            map.set(x, 0, 100);
            map.set(x, 21, 100);
        }
        let (start, goal) = ([0.3, 0.2], [4.7, 0.2]);
        let near_wall = |params: &PlannerParams| {
            let grid = PlanningGrid::new(&map, params);
            let path = Planner::new().plan(&grid, start, goal).expect("a path");
            path.waypoints.iter().map(|p| p[1]).fold(0.0, f64::max)
        };
        // Without clearance cost the straight line along the wall is cheapest; with it the
        // path moves away from the wall on the long run.
        let plain = near_wall(&PlannerParams {
            clearance_cost: 0.0,
            ..open_params()
        });
        let kept = near_wall(&open_params());
        assert!(plain < 0.21, "{plain}");
        assert!(kept > 0.3, "{kept}");
    }

    /// Plain A* with `std`'s heap and every entry pushed: the order of pops (so the expansions
    /// and the path) that the planner's search must keep. Returns the padded cell path and the
    /// cells expanded.
    fn reference_search(
        grid: &PlanningGrid,
        start: usize,
        goal: usize,
        heuristic: &impl Bound,
    ) -> Option<(Vec<u32>, usize)> {
        let (costs, stride) = (grid.step_costs(), grid.stride() as isize);
        let xy = |c: usize| ((c as isize % stride) as f32, (c as isize / stride) as f32);
        let h = |c: usize| heuristic.bound(c, xy(c).0, xy(c).1);
        let mut g = vec![f32::INFINITY; costs.len()];
        let mut h_of = vec![0.0f32; costs.len()];
        let mut parent = vec![0usize; costs.len()];
        let mut closed = vec![false; costs.len()];
        let mut open = BinaryHeap::new();
        (g[start], h_of[start], parent[start]) = (0.0, h(start), start);
        open.push((open_key(h_of[start], 0.0), start as u32));
        let mut expanded = 0;
        let free = |c: isize| costs[c as usize] != BLOCKED;
        while let Some((_, cell)) = open.pop() {
            let cell = cell as usize;
            if std::mem::replace(&mut closed[cell], true) {
                continue;
            }
            expanded += 1;
            if cell == goal {
                let mut path = vec![goal as u32];
                while path.last() != Some(&(start as u32)) {
                    path.push(parent[*path.last()? as usize] as u32);
                }
                path.reverse();
                return Some((path, expanded));
            }
            let c = cell as isize;
            // The search's order: left, right, down, up, then the diagonals.
            for (dx, dy) in [
                (-1, 0),
                (1, 0),
                (0, -1),
                (0, 1),
                (-1, -1),
                (1, -1),
                (-1, 1),
                (1, 1),
            ] {
                let n = c + dx + dy * stride;
                let diagonal = dx != 0 && dy != 0;
                if !free(n) || (diagonal && !(free(c + dx) && free(c + dy * stride))) {
                    continue;
                }
                let n = n as usize;
                let length = if diagonal { SQRT_2 } else { 1.0 };
                let g_new = g[cell] + length * costs[n];
                if g[n] == f32::INFINITY {
                    h_of[n] = h(n);
                } else if closed[n] || g_new >= g[n] {
                    continue;
                }
                (g[n], parent[n]) = (g_new, cell);
                open.push((open_key(g_new + h_of[n], g_new), n as u32));
            }
        }
        None
    }

    #[test]
    fn search_pops_in_the_order_of_a_plain_heap_search() {
        use crate::worlds::{MazeParams, RoomsParams, generate_maze, generate_rooms};
        use rand::{RngExt, SeedableRng};
        let maze = generate_maze(&MazeParams {
            seed: 5,
            width_m: 6.0,
            height_m: 6.0,
            ..MazeParams::default()
        })
        .expect("a maze");
        let rooms = generate_rooms(&RoomsParams {
            seed: 5,
            ..RoomsParams::default()
        })
        .expect("rooms");
        let params = PlannerParams {
            robot_radius_m: 0.18,
            ..PlannerParams::default()
        };
        // Uniform step costs too: long plateaus of equal f, where the tie-break on g decides.
        let uniform = PlannerParams {
            clearance_cost: 0.0,
            ..params
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for (map, params, landmarks) in [
            (&maze.grid, params, false),
            (&maze.grid, params, true),
            (&rooms.grid, params, false),
            (&rooms.grid, params, true),
            (&rooms.grid, uniform, false),
            (&rooms.grid, uniform, true),
        ] {
            let grid = PlanningGrid::new(map, &params);
            let mut planner = Planner::with_policy(LandmarkPolicy::Never);
            if landmarks {
                planner.build_landmarks(&grid);
            }
            let tables = planner.landmarks.clone();
            let geometry = *grid.geometry();
            let region = grid.largest_region();
            let cells: Vec<(i64, i64)> = (0..geometry.height as i64)
                .flat_map(|y| (0..geometry.width as i64).map(move |x| (x, y)))
                .filter(|&(x, y)| region.is_some() && grid.region(x, y) == region)
                .collect();
            assert!(cells.len() > 500, "{} cells", cells.len());
            for _ in 0..30 {
                let (a, b) = (
                    cells[rng.random_range(0..cells.len())],
                    cells[rng.random_range(0..cells.len())],
                );
                let (pa, pb) = (grid.padded(a.0, a.1), grid.padded(b.0, b.1));
                let (Some(pa), Some(pb)) = (pa, pb) else {
                    panic!("{a:?} or {b:?} outside");
                };
                let stride = grid.stride();
                let octile = Octile {
                    goal_x: (pb % stride) as f32,
                    goal_y: (pb / stride) as f32,
                };
                let want = match &tables {
                    Some(tables) => {
                        let bound = WithLandmarks {
                            octile,
                            tables,
                            goal_row: *tables.row(pb),
                        };
                        reference_search(&grid, pa, pb, &bound)
                    }
                    None => reference_search(&grid, pa, pb, &octile),
                };
                let centre = |(x, y): (i64, i64)| {
                    let (cx, cy) = geometry.cell_center(x, y);
                    [cx, cy]
                };
                let got = planner.plan(&grid, centre(a), centre(b)).expect("a path");
                let Some((path, expanded)) = want else {
                    panic!("the reference finds no path {a:?} -> {b:?}");
                };
                assert_eq!(
                    got.expanded, expanded,
                    "{a:?} -> {b:?}, landmarks {landmarks}"
                );
                assert_eq!(planner.search.path, path, "{a:?} -> {b:?}");
            }
        }
    }

    #[test]
    fn generation_wrap_does_not_confuse_the_search() {
        let map = wall_room();
        let grid = PlanningGrid::new(&map, &open_params());
        let mut planner = Planner::new();
        let first = planner.plan(&grid, [0.5, 0.5], [3.5, 0.5]).expect("path");
        planner.search.generation = u32::MAX - 1;
        for _ in 0..3 {
            assert_eq!(
                planner.plan(&grid, [0.5, 0.5], [3.5, 0.5]),
                Ok(first.clone())
            );
        }
        // A different map size resizes the buffers.
        let small = OccupancyGrid::new(0.0, 0.0, 10, 10, 0.05).map(|_| -100i8);
        let small_grid = PlanningGrid::new(&small, &open_params());
        assert!(planner.plan(&small_grid, [0.2, 0.2], [0.3, 0.3]).is_ok());
    }
}
