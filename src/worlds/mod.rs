//! Generated worlds (issue 20): deterministic functions from a seed and a few parameters to a
//! world map, a start pose and a waypoint tour through all of it, for trying the stack on
//! worlds it was never tuned on.
//!
//! * [`maze`]: a maze of square cells (recursive backtracker, then loops knocked through);
//! * [`rooms`]: a grid of rooms joined by doors, with boxes, optionally all identical.
//!
//! Every world is drawn at [`RESOLUTION_M`]: walls occupied (log-odds 127), the inside free
//! (-127), the outside of the building unknown (0), the outer wall closed. All random draws come
//! from one ChaCha stream of the seed ([`crate::resources::stream_rng`], named per kind), so a
//! seed gives the same world on every machine. [`leak_from`] and [`check_tour`] are the checks
//! every world passes (the unit tests run them; `botlab world` runs them before writing).

pub mod maze;
pub mod rooms;

use crate::algorithms::planning::{PlannerParams, PlanningGrid, segment_is_safe};
use crate::geometry::Pose2;
use crate::map::{LOG_ODDS_FREE, LOG_ODDS_OCCUPIED, OccupancyGrid};
use thiserror::Error;

pub use maze::{MazeParams, generate_maze};
pub use rooms::{RoomsParams, generate_rooms};

/// Cell side of every generated world, m (the shipped worlds' resolution).
pub const RESOLUTION_M: f64 = 0.05;
/// Largest width or height of a generated world, m.
pub const MAX_SIZE_M: f64 = 50.0;
/// Unknown cells around the building on every side, so that its outside is unknown.
const MARGIN_CELLS: usize = 5;

/// A generated world: the map, where the robot starts, and a tour through all of it.
#[derive(Clone, Debug, PartialEq)]
pub struct GeneratedWorld {
    /// The world's map: walls occupied, free space free, the outside unknown.
    pub grid: OccupancyGrid,
    /// The start pose, at the centre of a free region, facing the tour's first point.
    pub start: Pose2,
    /// Waypoints (m) that visit every room or corridor, from the start and back to it; each
    /// straight segment between consecutive points (and from the start to the first) stays
    /// in cells the planner calls safe, since `--mission path` drives straight lines.
    pub tour: Vec<[f64; 2]>,
    /// One line saying what was generated (the command line's parameters, in words).
    pub description: String,
}

impl GeneratedWorld {
    /// The tour's length from the start, m.
    pub fn tour_length_m(&self) -> f64 {
        std::iter::once([self.start.x_m, self.start.y_m])
            .chain(self.tour.iter().copied())
            .collect::<Vec<_>>()
            .windows(2)
            .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
            .sum()
    }
}

/// A generator parameter that cannot work, named as `botlab world`'s option.
#[derive(Clone, Debug, Error, PartialEq)]
#[error("{option}: {message}")]
pub struct WorldError {
    /// The option, e.g. `--cell-size-m`.
    pub option: &'static str,
    /// What is wrong with its value.
    pub message: String,
}

impl WorldError {
    fn new(option: &'static str, message: impl Into<String>) -> Self {
        Self {
            option,
            message: message.into(),
        }
    }
}

/// A metre length as a whole number of [`RESOLUTION_M`] cells, or an error naming `option`
/// when it is not one (to 1e-6 of a cell).
fn whole_cells(option: &'static str, length_m: f64) -> Result<usize, WorldError> {
    let cells = length_m / RESOLUTION_M;
    if cells.is_finite() && cells >= 0.5 && (cells - cells.round()).abs() < 1e-6 {
        Ok(cells.round() as usize)
    } else {
        Err(WorldError::new(
            option,
            format!("{length_m} m is not a whole number of {RESOLUTION_M} m cells"),
        ))
    }
}

/// Checks that `value` is finite and in `lo..=hi`.
fn check_range(option: &'static str, value: f64, lo: f64, hi: f64) -> Result<(), WorldError> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(WorldError::new(
            option,
            format!("{value} is not in {lo}..={hi}"),
        ))
    }
}

/// A canvas of `width` x `height` cells with the building at cell offset ([`MARGIN_CELLS`],
/// [`MARGIN_CELLS`]) inside an unknown margin, the whole grid centred near the origin (on a
/// whole cell, so that coordinates stay short decimals).
struct Canvas {
    grid: OccupancyGrid,
}

impl Canvas {
    /// A canvas for a building of `width` x `height` cells, all unknown.
    fn new(width: usize, height: usize) -> Self {
        let (w, h) = (width + 2 * MARGIN_CELLS, height + 2 * MARGIN_CELLS);
        let origin = |cells: usize| -((cells / 2) as f64) * RESOLUTION_M;
        Self {
            grid: OccupancyGrid::new(origin(w), origin(h), w, h, RESOLUTION_M),
        }
    }

    /// Sets the building's cells x in `x0..x1`, y in `y0..y1` (building cells) to `value`.
    fn fill(&mut self, (x0, x1): (usize, usize), (y0, y1): (usize, usize), value: i8) {
        for y in y0..y1 {
            for x in x0..x1 {
                self.grid
                    .set((x + MARGIN_CELLS) as i64, (y + MARGIN_CELLS) as i64, value);
            }
        }
    }

    fn wall(&mut self, xs: (usize, usize), ys: (usize, usize)) {
        self.fill(xs, ys, LOG_ODDS_OCCUPIED);
    }

    fn free(&mut self, xs: (usize, usize), ys: (usize, usize)) {
        self.fill(xs, ys, LOG_ODDS_FREE);
    }

    /// The point (m) at `half_x`, `half_y` half cells from the building's lower-left corner,
    /// rounded to 0.1 mm so that it is written and read back as the same number.
    fn point(&self, half_x: usize, half_y: usize) -> [f64; 2] {
        let g = &self.grid;
        let at = |origin: f64, half: usize| {
            let m = origin + (MARGIN_CELLS as f64 + 0.5 * half as f64) * RESOLUTION_M;
            (m * 1e4).round() / 1e4
        };
        [at(g.origin_x_m, half_x), at(g.origin_y_m, half_y)]
    }
}

/// Where an 8-connected flood fill through the cells of `grid` that are not occupied, from the
/// point `start` (m), first reaches an unknown cell or the map's edge: `None` when the world
/// is closed around the start (a lidar ray from inside never leaves it either). A start
/// outside the map or not in a free cell is its own leak.
pub fn leak_from(grid: &OccupancyGrid, start: [f64; 2]) -> Option<(i64, i64)> {
    let geometry = *grid.geometry();
    let Some(seed) = geometry.cell_of(start[0], start[1]) else {
        return Some((-1, -1));
    };
    if grid.get(seed.0, seed.1) >= 0 {
        return Some(seed);
    }
    let (w, h) = (geometry.width as i64, geometry.height as i64);
    let mut seen = vec![false; geometry.cell_count()];
    let mut stack = vec![seed];
    seen[geometry.index(seed.0 as usize, seed.1 as usize)] = true;
    while let Some((x, y)) = stack.pop() {
        let on_edge = x == 0 || y == 0 || x == w - 1 || y == h - 1;
        if on_edge || grid.get(x, y) == 0 {
            return Some((x, y));
        }
        for (dx, dy) in [
            (1, 0),
            (-1, 0),
            (0, 1),
            (0, -1),
            (1, 1),
            (1, -1),
            (-1, 1),
            (-1, -1),
        ] {
            let (nx, ny) = (x + dx, y + dy);
            let Some(i) = geometry.checked_index(nx, ny) else {
                continue;
            };
            if !seen[i] && !grid.is_occupied(nx, ny) {
                seen[i] = true;
                stack.push((nx, ny));
            }
        }
    }
    None
}

/// Checks `world`'s tour by the planner's rule for `params` (use the missions' parameters,
/// `PlannerConfig::mission_params`): the start and every tour point in a safe cell of the
/// start's connected region (what A* needs to find a path), and every straight segment of the
/// tour, from the start on, through safe cells only ([`segment_is_safe`], what `--mission
/// path` drives). The error names the first point or segment that fails.
pub fn check_tour(world: &GeneratedWorld, params: &PlannerParams) -> Result<(), String> {
    let grid = PlanningGrid::new(&world.grid, params);
    let region = |p: [f64; 2]| {
        let (x, y) = grid.geometry().cell_of(p[0], p[1])?;
        grid.region(x, y)
    };
    let start = [world.start.x_m, world.start.y_m];
    let Some(home) = region(start) else {
        return Err(format!(
            "the start ({:.3}, {:.3}) is not in a safe cell for radius {} m",
            start[0], start[1], params.robot_radius_m
        ));
    };
    if world.tour.is_empty() {
        return Err("the tour is empty".into());
    }
    let mut from = start;
    for (i, &p) in world.tour.iter().enumerate() {
        if region(p) != Some(home) {
            return Err(format!(
                "tour point {} ({:.3}, {:.3}) is not reachable from the start",
                i + 1,
                p[0],
                p[1]
            ));
        }
        if !segment_is_safe(&grid, from, p) {
            return Err(format!(
                "the tour's segment to point {} ({:.3}, {:.3}) passes an unsafe cell",
                i + 1,
                p[0],
                p[1]
            ));
        }
        from = p;
    }
    Ok(())
}
