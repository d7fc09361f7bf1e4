//! Generated worlds (issue 20): deterministic functions from a seed and a few parameters to a
//! world map, a start pose and a waypoint tour through all of it, for trying the stack on
//! worlds it was never tuned on.
//!
//! * [`maze`]: a maze of square cells (recursive backtracker, then loops knocked through);
//! * [`rooms`]: a grid of rooms joined by doors, with boxes, optionally all identical;
//! * [`office`]: a corridor with rooms off both sides, each through its own door;
//! * [`cluttered`]: a hall full of boxes and pillars;
//! * [`corridor`]: long featureless corridors (an L, U, S, ...), where scans alias along them;
//! * [`open`]: a large hall with few features, its walls partly beyond the lidar's range;
//! * [`symmetric`]: a hall whose walls and boxes repeat under a half turn or a mirror.
//!
//! Every world is drawn at [`RESOLUTION_M`]: walls occupied (log-odds 127), the inside free
//! (-127), the outside of the building unknown (0), the outer wall closed. All random draws come
//! from one ChaCha stream of the seed ([`crate::resources::stream_rng`], named per kind), so a
//! seed gives the same world on every machine. [`leak_from`] and [`check_tour`] are the checks
//! every world passes (the unit tests run them; `botlab world` runs them before writing).

pub mod cluttered;
pub mod corridor;
pub mod footprint;
pub mod maze;
pub mod objects;
pub mod office;
pub mod open;
pub mod placing;
pub mod rooms;
pub mod symmetric;
pub mod world_file;

use crate::algorithms::planning::{PlannerParams, PlanningGrid, segment_is_safe};
use crate::geometry::Pose2;
use crate::map::{LOG_ODDS_FREE, LOG_ODDS_OCCUPIED, OccupancyGrid};
use rand::RngExt;
use thiserror::Error;

pub use cluttered::{ClutteredParams, generate_cluttered};
pub use corridor::{CorridorParams, generate_corridor};
pub use maze::{MazeParams, generate_maze};
pub use objects::{CratePlacement, GoalZone, StartPose, TagPlacement, WorldObjects};
pub use office::{OfficeParams, generate_office};
pub use open::{OpenParams, generate_open};
pub use rooms::{RoomsParams, generate_rooms};
pub use symmetric::{SymmetricParams, Symmetry, generate_symmetric};
pub use world_file::{WorldLoadError, load_world};

/// Cell side of every generated world, m (the shipped worlds' resolution).
pub const RESOLUTION_M: f64 = 0.05;
/// Largest width or height of a generated world, m.
pub const MAX_SIZE_M: f64 = 50.0;
/// Unknown cells around the building on every side, so that its outside is unknown.
const MARGIN_CELLS: usize = 5;
/// Room an obstacle leaves beyond the planning radius to the tour's segments, m (more than
/// the half-cell diagonal by which a cell the segment crosses can lie off it).
const OBSTACLE_CLEARANCE_M: f64 = 0.1;
/// Tries at placing each obstacle before leaving it out.
const OBSTACLE_TRIES: usize = 60;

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

/// A count option of at most `max`, or an error naming `option`.
fn at_most(option: &'static str, n: u32, max: u32) -> Result<(), WorldError> {
    if n > max {
        return Err(WorldError::new(option, format!("{n} is not in 0..={max}")));
    }
    Ok(())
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

    /// Draws `obstacle` (building cells) as wall.
    fn obstacle(&mut self, obstacle: &Obstacle) {
        match *obstacle {
            Obstacle::Rect { x0, y0, x1, y1 } => self.wall((x0, x1), (y0, y1)),
            Obstacle::Disc { .. } => {
                let (x0, y0, x1, y1) = obstacle.bounds();
                for y in y0..y1 {
                    for x in x0..x1 {
                        if obstacle.covers_cell(x, y) {
                            self.wall((x, x + 1), (y, y + 1));
                        }
                    }
                }
            }
        }
    }

    /// Walls the free space in: every unknown cell of the building within `wall` cells
    /// (Chebyshev) of a free cell becomes a wall, so any union of free rectangles drawn at
    /// least `wall` cells inside the building is closed, its outside left unknown.
    fn enclose(&mut self, wall: usize) {
        let g = &self.grid;
        let (w, h) = (g.width as i64, g.height as i64);
        let reach = wall as i64;
        let mut walls = Vec::new();
        for y in 0..h {
            for x in 0..w {
                if g.get(x, y) != 0 {
                    continue;
                }
                let near_free = (-reach..=reach).any(|dy| {
                    (-reach..=reach).any(|dx| {
                        let (nx, ny) = (x + dx, y + dy);
                        g.geometry().in_bounds(nx, ny) && g.get(nx, ny) < 0
                    })
                });
                if near_free {
                    walls.push((x, y));
                }
            }
        }
        for (x, y) in walls {
            self.grid.set(x, y, LOG_ODDS_OCCUPIED);
        }
    }

    /// The point (m) at building cell coordinates `p` (cell `i` spans `i..i + 1`), rounded
    /// to the half cell.
    fn at(&self, p: [f64; 2]) -> [f64; 2] {
        let half = |v: f64| (2.0 * v).round().max(0.0) as usize;
        self.point(half(p[0]), half(p[1]))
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

/// Something standing in the free space, in building cells (cell `i` spans `i..i + 1`).
#[derive(Clone, Copy, Debug, PartialEq)]
enum Obstacle {
    /// A box of cells x in `x0..x1`, y in `y0..y1`.
    Rect {
        x0: usize,
        y0: usize,
        x1: usize,
        y1: usize,
    },
    /// A round pillar: the cells whose centres lie within `r` of (`cx`, `cy`).
    Disc { cx: f64, cy: f64, r: f64 },
}

impl Obstacle {
    /// The cells it may cover, x in `x0..x1`, y in `y0..y1`.
    fn bounds(&self) -> (usize, usize, usize, usize) {
        match *self {
            Self::Rect { x0, y0, x1, y1 } => (x0, y0, x1, y1),
            Self::Disc { cx, cy, r } => {
                let lo = |c: f64| (c - r).floor().max(0.0) as usize;
                let hi = |c: f64| (c + r).ceil().max(0.0) as usize;
                (lo(cx), lo(cy), hi(cx), hi(cy))
            }
        }
    }

    fn covers_cell(&self, x: usize, y: usize) -> bool {
        match *self {
            Self::Rect { x0, y0, x1, y1 } => (x0..x1).contains(&x) && (y0..y1).contains(&y),
            Self::Disc { cx, cy, r } => (x as f64 + 0.5 - cx).hypot(y as f64 + 0.5 - cy) <= r,
        }
    }

    /// The shortest distance from the obstacle's outline (a disc: its radius plus the half
    /// cell diagonal, the most its cells reach past it) to the segment `a`-`b`, cells.
    fn distance_to_segment(&self, a: [f64; 2], b: [f64; 2]) -> f64 {
        match *self {
            Self::Rect { x0, y0, x1, y1 } => {
                let (lo, hi) = ([x0 as f64, y0 as f64], [x1 as f64, y1 as f64]);
                rect_segment_distance(lo, hi, a, b)
            }
            Self::Disc { cx, cy, r } => {
                (point_segment_distance([cx, cy], a, b) - r - std::f64::consts::FRAC_1_SQRT_2)
                    .max(0.0)
            }
        }
    }

    /// Its bounding box, cells as f64 (lower-left, upper-right).
    fn outline(&self) -> ([f64; 2], [f64; 2]) {
        let (x0, y0, x1, y1) = self.bounds();
        ([x0 as f64, y0 as f64], [x1 as f64, y1 as f64])
    }

    /// Whether its bounding box and `other`'s are at least `gap` cells apart.
    fn apart(&self, other: &Obstacle, gap: f64) -> bool {
        let (a0, a1) = self.outline();
        let (b0, b1) = other.outline();
        a1[0] + gap <= b0[0] || b1[0] + gap <= a0[0] || a1[1] + gap <= b0[1] || b1[1] + gap <= a0[1]
    }

    /// The obstacle mapped by `map`, a symmetry of a building `width` x `height` cells.
    fn mapped(&self, map: CellMap, width: usize, height: usize) -> Obstacle {
        let flip = |lo: usize, hi: usize, n: usize| (n - hi, n - lo);
        match (*self, map) {
            (o, CellMap::Identity) => o,
            (Self::Rect { x0, y0, x1, y1 }, m) => {
                let (x0, x1) = if m.flips_x() {
                    flip(x0, x1, width)
                } else {
                    (x0, x1)
                };
                let (y0, y1) = if m.flips_y() {
                    flip(y0, y1, height)
                } else {
                    (y0, y1)
                };
                Self::Rect { x0, y0, x1, y1 }
            }
            (Self::Disc { cx, cy, r }, m) => Self::Disc {
                cx: if m.flips_x() { width as f64 - cx } else { cx },
                cy: if m.flips_y() { height as f64 - cy } else { cy },
                r,
            },
        }
    }
}

/// A map of a building onto itself: the symmetries [`symmetric`] builds with.
#[derive(Clone, Copy, Debug, PartialEq)]
enum CellMap {
    Identity,
    /// x -> width - x.
    MirrorX,
    /// y -> height - y.
    MirrorY,
    /// The half turn about the centre.
    HalfTurn,
}

impl CellMap {
    fn flips_x(self) -> bool {
        matches!(self, Self::MirrorX | Self::HalfTurn)
    }

    fn flips_y(self) -> bool {
        matches!(self, Self::MirrorY | Self::HalfTurn)
    }

    /// The point `p` (building cells, continuous) mapped.
    fn point(self, p: [f64; 2], width: usize, height: usize) -> [f64; 2] {
        [
            if self.flips_x() {
                width as f64 - p[0]
            } else {
                p[0]
            },
            if self.flips_y() {
                height as f64 - p[1]
            } else {
                p[1]
            },
        ]
    }
}

fn point_segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let length2 = dx * dx + dy * dy;
    let t = if length2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / length2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a[0] + t * dx - p[0]).hypot(a[1] + t * dy - p[1])
}

/// The distance between the box `lo`..`hi` and the segment `a`-`b` (0 when they meet): if
/// they do not meet, the nearest pair has an end of the segment or a corner of the box in it.
fn rect_segment_distance(lo: [f64; 2], hi: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    // Liang-Barsky: does the segment enter the box?
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    let d = [b[0] - a[0], b[1] - a[1]];
    let mut meets = true;
    for k in 0..2 {
        if d[k].abs() < 1e-12 {
            if a[k] < lo[k] || a[k] > hi[k] {
                meets = false;
            }
        } else {
            let (ta, tb) = ((lo[k] - a[k]) / d[k], (hi[k] - a[k]) / d[k]);
            t0 = t0.max(ta.min(tb));
            t1 = t1.min(ta.max(tb));
        }
    }
    if meets && t0 <= t1 {
        return 0.0;
    }
    let to_box = |p: [f64; 2]| {
        let dx = (lo[0] - p[0]).max(p[0] - hi[0]).max(0.0);
        let dy = (lo[1] - p[1]).max(p[1] - hi[1]).max(0.0);
        dx.hypot(dy)
    };
    let corners = [lo, [hi[0], lo[1]], hi, [lo[0], hi[1]]];
    corners
        .iter()
        .map(|&c| point_segment_distance(c, a, b))
        .chain([to_box(a), to_box(b)])
        .fold(f64::INFINITY, f64::min)
}

/// Where obstacles may go: more than `keep_out` cells from every segment of `paths`
/// (building cells) and `gap` cells from each other, also counting every obstacle's images
/// under `maps` (the symmetries of a building `size` cells), so that copying each by `maps`
/// keeps all of this.
struct Placement<'a> {
    paths: &'a [[[f64; 2]; 2]],
    keep_out: f64,
    gap: f64,
    maps: &'a [CellMap],
    size: (usize, usize),
}

impl Placement<'_> {
    /// Adds up to `count` obstacles drawn by `draw` to `placed`, trying [`OBSTACLE_TRIES`]
    /// times for each before leaving it out; returns how many it added.
    fn place<R: RngExt>(
        &self,
        rng: &mut R,
        placed: &mut Vec<Obstacle>,
        count: usize,
        mut draw: impl FnMut(&mut R) -> Obstacle,
    ) -> usize {
        let (width, height) = self.size;
        let images_of = |o: &Obstacle| -> Vec<Obstacle> {
            self.maps
                .iter()
                .map(|&m| o.mapped(m, width, height))
                .collect()
        };
        let before = placed.len();
        for _ in 0..count {
            for _ in 0..OBSTACLE_TRIES {
                let candidate = draw(rng);
                let clear = self
                    .paths
                    .iter()
                    .all(|s| candidate.distance_to_segment(s[0], s[1]) > self.keep_out);
                if !clear {
                    continue;
                }
                let images = images_of(&candidate);
                let apart = images.iter().enumerate().all(|(i, a)| {
                    images[i + 1..].iter().all(|b| a.apart(b, self.gap))
                        && placed
                            .iter()
                            .flat_map(&images_of)
                            .all(|p| a.apart(&p, self.gap))
                });
                if apart {
                    placed.push(candidate);
                    break;
                }
            }
        }
        placed.len() - before
    }
}

/// The segments between consecutive points of `points`.
fn segments(points: &[[f64; 2]]) -> Vec<[[f64; 2]; 2]> {
    points.windows(2).map(|w| [w[0], w[1]]).collect()
}

/// A back-and-forth (boustrophedon) tour of the box `lo`..`hi` (building cells): `lanes`
/// lanes along x, evenly spaced from `lo[1]` to `hi[1]`, from `lo[0]` to `hi[0]` and back
/// alternately, then back to the first lane's start along the side it ended on and the first
/// lane. The first point is the start.
fn serpentine(lo: [f64; 2], hi: [f64; 2], lanes: usize) -> Vec<[f64; 2]> {
    let lanes = lanes.max(1);
    let y = |k: usize| {
        if lanes == 1 {
            0.5 * (lo[1] + hi[1])
        } else {
            lo[1] + (hi[1] - lo[1]) * k as f64 / (lanes - 1) as f64
        }
    };
    let mut points = vec![[lo[0], y(0)]];
    for k in 0..lanes {
        let (from, to) = if k % 2 == 0 {
            (lo[0], hi[0])
        } else {
            (hi[0], lo[0])
        };
        if k > 0 {
            points.push([from, y(k)]);
        }
        points.push([to, y(k)]);
    }
    // Back: down the side it ended on (for an odd count the far side, then along lane 0).
    let end_x = points.last().map_or(lo[0], |p| p[0]);
    if lanes > 1 {
        points.push([end_x, y(0)]);
    }
    if end_x != lo[0] {
        points.push([lo[0], y(0)]);
    }
    points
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
        for (dx, dy) in crate::map::NEIGHBOURS_8 {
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

/// A rectangular hall `width` x `height` cells inside walls `wall` cells thick, and the
/// back-and-forth tour through it: lanes along x about `lane_m` apart, the outer ones half
/// that from the walls, so the tour passes within half a lane of every point of the hall.
struct Hall {
    width: usize,
    height: usize,
    wall: usize,
    /// The serpentine through the hall, building cells, from its start back to it.
    tour: Vec<[f64; 2]>,
    /// Cells an obstacle keeps from the tour's segments.
    keep_out: f64,
}

impl Hall {
    /// The hall of these options, or the first that cannot work (named as `botlab world`'s).
    fn new(
        width_m: f64,
        height_m: f64,
        wall_cells: u32,
        lane_m: f64,
        robot_radius_m: f64,
    ) -> Result<Self, WorldError> {
        if !(1..=4).contains(&wall_cells) {
            return Err(WorldError::new(
                "--wall-cells",
                format!("{wall_cells} is not in 1..=4"),
            ));
        }
        let wall = wall_cells as usize;
        check_range("--lane-m", lane_m, 1.0, 5.0)?;
        let lane = whole_cells("--lane-m", lane_m)?;
        let keep_out = (robot_radius_m + OBSTACLE_CLEARANCE_M) / RESOLUTION_M;
        if 0.5 * lane as f64 <= keep_out {
            return Err(WorldError::new(
                "--lane-m",
                format!(
                    "{lane_m} m lanes come within {:.2} m of the walls, closer than the \
                     missions' radius of {robot_radius_m} m allows",
                    0.5 * lane_m
                ),
            ));
        }
        let size = |option: &'static str, size_m: f64| -> Result<usize, WorldError> {
            let smallest = lane_m + 2.0 * wall as f64 * RESOLUTION_M;
            check_range(option, size_m, smallest, MAX_SIZE_M).map_err(|e| {
                WorldError::new(
                    option,
                    format!("{} (a {lane_m} m lane and the walls)", e.message),
                )
            })?;
            Ok((size_m / RESOLUTION_M + 1e-6).floor() as usize)
        };
        let width = size("--width-m", width_m)?;
        let height = size("--height-m", height_m)?;
        let inset = 0.5 * lane as f64;
        let lo = [(wall as f64 + inset).round(), (wall as f64 + inset).round()];
        let hi = [
            (width - wall) as f64 - lo[0] + wall as f64,
            (height - wall) as f64 - lo[1] + wall as f64,
        ];
        // As many lanes as keep them about `lane` apart (1 when the hall is one lane high).
        let lanes = ((hi[1] - lo[1]) / lane as f64).round() as usize + 1;
        Ok(Self {
            width,
            height,
            wall,
            tour: serpentine(lo, hi, lanes),
            keep_out,
        })
    }

    /// A box with sides `sides` (cells, inclusive) anywhere in the hall.
    fn random_box(&self, rng: &mut impl RngExt, sides: (usize, usize)) -> Obstacle {
        let (w, h) = (
            rng.random_range(sides.0..=sides.1),
            rng.random_range(sides.0..=sides.1),
        );
        let x0 = rng.random_range(self.wall..=self.width - self.wall - w);
        let y0 = rng.random_range(self.wall..=self.height - self.wall - h);
        Obstacle::Rect {
            x0,
            y0,
            x1: x0 + w,
            y1: y0 + h,
        }
    }

    /// A pillar of radius `radius` (cells) anywhere in the hall.
    fn random_pillar(&self, rng: &mut impl RngExt, radius: (f64, f64)) -> Obstacle {
        let r = rng.random_range(radius.0..=radius.1);
        let inner = |n: usize| (self.wall as f64 + r)..=(n - self.wall) as f64 - r;
        Obstacle::Disc {
            cx: rng.random_range(inner(self.width)),
            cy: rng.random_range(inner(self.height)),
            r,
        }
    }

    /// The tour's segments, and their images under `maps`.
    fn keep_clear(&self, maps: &[CellMap]) -> Vec<[[f64; 2]; 2]> {
        let base = segments(&self.tour);
        maps.iter()
            .flat_map(|&m| {
                base.iter().map(move |s| {
                    [
                        m.point(s[0], self.width, self.height),
                        m.point(s[1], self.width, self.height),
                    ]
                })
            })
            .collect()
    }

    /// The hall drawn with `obstacles`.
    fn draw(&self, obstacles: &[Obstacle]) -> Canvas {
        let mut canvas = Canvas::new(self.width, self.height);
        canvas.wall((0, self.width), (0, self.height));
        canvas.free(
            (self.wall, self.width - self.wall),
            (self.wall, self.height - self.wall),
        );
        for o in obstacles {
            canvas.obstacle(o);
        }
        canvas
    }

    /// The hall's inside, m.
    fn inside_m(&self) -> (f64, f64) {
        (
            (self.width - 2 * self.wall) as f64 * RESOLUTION_M,
            (self.height - 2 * self.wall) as f64 * RESOLUTION_M,
        )
    }
}

/// A world from `canvas`, starting at the tour's first point (building cells) and facing
/// the second; the tour is the rest, ending back at the start.
fn world_from_tour(canvas: Canvas, points: &[[f64; 2]], description: String) -> GeneratedWorld {
    let metres: Vec<[f64; 2]> = points.iter().map(|&p| canvas.at(p)).collect();
    let [sx, sy] = metres.first().copied().unwrap_or_default();
    let tour: Vec<[f64; 2]> = metres.iter().skip(1).copied().collect();
    let heading = tour.first().map_or(0.0, |p| (p[1] - sy).atan2(p[0] - sx));
    GeneratedWorld {
        grid: canvas.grid,
        start: Pose2::new(sx, sy, heading),
        tour,
        description,
    }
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

/// What the generators' tests share.
#[cfg(test)]
pub(crate) mod test_support {
    use super::{GeneratedWorld, check_tour, leak_from};
    use crate::algorithms::planning::{Planner, PlannerParams, PlanningGrid};

    /// The missions' planner parameters for the shipped robot (robot.ron 0.1 m + planner.ron's
    /// 0.08 m margin, the rest planner.ron's defaults).
    pub fn mission_params() -> PlannerParams {
        let configs = crate::config::ConfigSet::load(None).expect("embedded defaults");
        configs.planner.mission_params(configs.robot.robot_radius_m)
    }

    /// The checks `botlab world` runs, and A* itself from the start to every `step`th tour
    /// point: the world is closed, the tour reachable by the planner's rule.
    pub fn check_world(world: &GeneratedWorld, step: usize) -> Result<(), String> {
        let params = mission_params();
        let start = [world.start.x_m, world.start.y_m];
        if let Some(cell) = leak_from(&world.grid, start) {
            return Err(format!("open at cell {cell:?}"));
        }
        check_tour(world, &params)?;
        let grid = PlanningGrid::new(&world.grid, &params);
        let mut planner = Planner::new();
        for p in world.tour.iter().step_by(step.max(1)) {
            planner
                .plan(&grid, start, *p)
                .map_err(|e| format!("A* to {p:?}: {e:?}"))?;
        }
        match world.tour.last() {
            Some(&end) if end == start => Ok(()),
            end => Err(format!("the tour ends at {end:?}, not the start {start:?}")),
        }
    }

    /// The free cells of `world`'s map.
    pub fn free_cells(world: &GeneratedWorld) -> usize {
        world.grid.cells.iter().filter(|&&c| c < 0).count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rect_segment_distance_is_zero_through_and_exact_beside() {
        let (lo, hi) = ([2.0, 2.0], [4.0, 4.0]);
        assert_eq!(rect_segment_distance(lo, hi, [0.0, 3.0], [10.0, 3.0]), 0.0);
        assert_eq!(rect_segment_distance(lo, hi, [3.0, 3.0], [3.5, 3.5]), 0.0);
        assert!((rect_segment_distance(lo, hi, [0.0, 5.0], [10.0, 5.0]) - 1.0).abs() < 1e-12);
        // Past the corner: the corner to the segment's end.
        let d = rect_segment_distance(lo, hi, [5.0, 5.0], [8.0, 8.0]);
        assert!((d - 2f64.sqrt()).abs() < 1e-12, "{d}");
        // A diagonal that misses the corner by a little.
        let d = rect_segment_distance(lo, hi, [0.0, 5.0], [5.0, 10.0]);
        assert!((d - point_segment_distance([2.0, 4.0], [0.0, 5.0], [5.0, 10.0])).abs() < 1e-12);
    }

    #[test]
    fn serpentines_cover_every_lane_and_come_back() {
        for lanes in 1..=5 {
            let points = serpentine([1.0, 1.0], [9.0, 7.0], lanes);
            assert_eq!(points.first(), points.last(), "{lanes} lanes");
            for k in 0..lanes {
                let y = if lanes == 1 {
                    4.0
                } else {
                    1.0 + 6.0 * k as f64 / (lanes - 1) as f64
                };
                // Each lane is driven end to end by one segment.
                let driven = points
                    .windows(2)
                    .any(|w| w[0][1] == y && w[1][1] == y && (w[0][0] - w[1][0]).abs() == 8.0);
                assert!(driven, "{lanes} lanes: lane {k} in {points:?}");
            }
            // Only lanes and the two sides: every segment is along x or along y.
            assert!(
                points
                    .windows(2)
                    .all(|w| w[0][0] == w[1][0] || w[0][1] == w[1][1])
            );
        }
    }

    #[test]
    fn enclosing_walls_in_a_union_of_rectangles() {
        let mut canvas = Canvas::new(40, 40);
        canvas.free((2, 20), (2, 8));
        canvas.free((14, 20), (2, 38));
        canvas.enclose(2);
        let start = canvas.at([5.5, 5.5]);
        assert_eq!(leak_from(&canvas.grid, start), None);
        // The L's inside corner stays unknown, outside the building.
        let m = MARGIN_CELLS as i64;
        assert_eq!(canvas.grid.get(m + 5, m + 30), 0);
        assert!(canvas.grid.is_occupied(m + 1, m + 5));
        // A gap in a wall leaks.
        canvas.free((0, 2), (4, 5));
        assert!(leak_from(&canvas.grid, start).is_some());
    }
}
