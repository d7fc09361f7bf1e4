//! Truth metrics: how far the estimate and the odometry are from the simulator's truth, and
//! how well the built map agrees with the world. Outputs only: these read the ground truth,
//! so nothing in the estimation or control stack may read them back.

use crate::components::{EstimatedPose, OdometryPose, Robot};
use crate::geometry::Pose2;
use crate::map::OccupancyGrid;
use crate::resources::Clock;
use crate::sim::TruePose;
use bevy_ecs::prelude::*;
use serde::Serialize;

/// Running position and heading errors of one pose source against the truth.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ErrorAccumulator {
    /// Sum of squared position errors, m^2.
    pub sum_sq_position_m2: f64,
    /// Sum of squared heading errors, rad^2.
    pub sum_sq_heading_rad2: f64,
    /// Finite samples added.
    pub count: u64,
    /// Samples refused because the pose was not finite (an estimator bug, counted apart so
    /// it does not turn every figure into NaN).
    pub non_finite: u64,
    /// Largest position error, m.
    pub max_position_m: f64,
    /// Largest heading error, rad.
    pub max_heading_rad: f64,
}

impl ErrorAccumulator {
    /// Add one sample. Non-finite errors are counted in `non_finite` and otherwise ignored.
    pub fn add(&mut self, position_error_m: f64, heading_error_rad: f64) {
        if !(position_error_m.is_finite() && heading_error_rad.is_finite()) {
            self.non_finite += 1;
            return;
        }
        self.sum_sq_position_m2 += position_error_m * position_error_m;
        self.sum_sq_heading_rad2 += heading_error_rad * heading_error_rad;
        self.count += 1;
        self.max_position_m = self.max_position_m.max(position_error_m);
        self.max_heading_rad = self.max_heading_rad.max(heading_error_rad);
    }

    /// Root mean square position error, m; `None` before the first sample.
    pub fn rms_position_m(&self) -> Option<f64> {
        (self.count > 0).then(|| (self.sum_sq_position_m2 / self.count as f64).sqrt())
    }

    /// Root mean square heading error, rad; `None` before the first sample.
    pub fn rms_heading_rad(&self) -> Option<f64> {
        (self.count > 0).then(|| (self.sum_sq_heading_rad2 / self.count as f64).sqrt())
    }

    /// The figures for the summary.
    pub fn report(&self) -> ErrorReport {
        ErrorReport {
            position_rms_m: self.rms_position_m(),
            heading_rms_rad: self.rms_heading_rad(),
            heading_rms_deg: self.rms_heading_rad().map(f64::to_degrees),
            position_max_m: (self.count > 0).then_some(self.max_position_m),
            heading_max_rad: (self.count > 0).then_some(self.max_heading_rad),
            samples: self.count,
            non_finite_samples: self.non_finite,
        }
    }
}

/// Position and heading error of a pose source over a run (`null` when no sample was taken).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ErrorReport {
    /// RMS position error, m.
    pub position_rms_m: Option<f64>,
    /// RMS heading error, rad.
    pub heading_rms_rad: Option<f64>,
    /// RMS heading error, degrees (the unit of the bounds).
    pub heading_rms_deg: Option<f64>,
    /// Largest position error, m.
    pub position_max_m: Option<f64>,
    /// Largest heading error, rad.
    pub heading_max_rad: Option<f64>,
    /// Ticks measured.
    pub samples: u64,
    /// Ticks whose pose was not finite (not in the figures above).
    pub non_finite_samples: u64,
}

/// Errors of the estimate and of odometry alone against the truth, updated every tick in the
/// Record stage by [`truth_metrics_system`], and the lock times of the estimate.
///
/// The estimate is *locked* on a tick when it is within [`TruthMetrics::lock_position_m`]
/// and [`TruthMetrics::lock_heading_rad`] of the truth. "Stays locked" is measured as the
/// largest error from the first lock to the end, leaving out the interval from a kidnap to
/// the relock after it (all of the rest of the run when it never relocks).
#[derive(Resource, Clone, Debug, PartialEq)]
pub struct TruthMetrics {
    /// Lock bound on the position error, m.
    pub lock_position_m: f64,
    /// Lock bound on the heading error, rad.
    pub lock_heading_rad: f64,
    /// `EstimatedPose` against `TruePose`.
    pub estimate: ErrorAccumulator,
    /// `OdometryPose` against `TruePose`.
    pub odometry: ErrorAccumulator,
    /// Time of the first locked tick, s.
    pub first_lock_s: Option<f64>,
    /// Time the simulator kidnapped the robot, s.
    pub kidnap_s: Option<f64>,
    /// Whether the estimate left the lock bounds at or after the kidnap.
    pub lost_after_kidnap: bool,
    /// First locked tick at or after the kidnap, s.
    pub relock_s: Option<f64>,
    /// Estimate errors from the first lock on, outside the kidnap-to-relock interval.
    pub while_locked: ErrorAccumulator,
    /// Ticks in `while_locked` on which the estimate was outside the lock bounds.
    pub unlocked_ticks_after_lock: u64,
    /// Whether the estimate was locked on the last tick measured.
    pub locked_now: bool,
    /// Where and since when the true robot has stood (within [`Self::STILL_M`] and
    /// [`Self::STILL_RAD`]) while its mission was running.
    pub still_since: Option<(f64, Pose2)>,
    /// The longest such standstill, s: a mission that runs must be doing something.
    pub longest_still_running_s: f64,
    /// Each time the filter reported a lock (its status turned `Locked`): when, and how far
    /// the estimate then was from the truth.
    pub locks: Vec<LockRecord>,
    /// Whether the filter's status was `Locked` on the last tick measured.
    pub reported_locked: bool,
}

/// A lock the filter reported, against the truth.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct LockRecord {
    /// When, s.
    pub time_s: f64,
    /// Estimate against the truth then, m.
    pub position_error_m: f64,
    /// ... and rad.
    pub heading_error_rad: f64,
}

impl LockRecord {
    /// Issue 19's bound for a wrong lock: more than 0.3 m ...
    pub const WRONG_M: f64 = 0.3;
    /// ... or 10 degrees from the truth.
    pub const WRONG_RAD: f64 = 10.0 * std::f64::consts::PI / 180.0;

    /// A lock on a pose the issue calls wrong.
    pub fn is_wrong(&self) -> bool {
        !(self.position_error_m <= Self::WRONG_M && self.heading_error_rad <= Self::WRONG_RAD)
    }
}

impl Default for TruthMetrics {
    fn default() -> Self {
        Self::new(Self::LOCK_POSITION_M, Self::LOCK_HEADING_RAD)
    }
}

impl TruthMetrics {
    /// The lock bound on position: 10 cm.
    pub const LOCK_POSITION_M: f64 = 0.10;
    /// The lock bound on heading: 5 degrees.
    pub const LOCK_HEADING_RAD: f64 = 5.0 * std::f64::consts::PI / 180.0;

    /// Empty metrics with the given lock bounds.
    pub fn new(lock_position_m: f64, lock_heading_rad: f64) -> Self {
        Self {
            lock_position_m,
            lock_heading_rad,
            estimate: ErrorAccumulator::default(),
            odometry: ErrorAccumulator::default(),
            first_lock_s: None,
            kidnap_s: None,
            lost_after_kidnap: false,
            relock_s: None,
            while_locked: ErrorAccumulator::default(),
            unlocked_ticks_after_lock: 0,
            locked_now: false,
            still_since: None,
            longest_still_running_s: 0.0,
            locks: Vec::new(),
            reported_locked: false,
        }
    }

    /// A true robot that moved less than this has stood still, m.
    pub const STILL_M: f64 = 0.01;
    /// ... and turned less than this, rad.
    pub const STILL_RAD: f64 = 0.02;

    /// Add the tick at `time_s` to the standstill measure (`running`: the mission is
    /// `Running`).
    pub fn update_standstill(&mut self, time_s: f64, truth: &Pose2, running: bool) {
        if !running {
            self.still_since = None;
            return;
        }
        match self.still_since {
            Some((_, at))
                if at.distance_to(truth) <= Self::STILL_M
                    && at.heading_error_to(truth) <= Self::STILL_RAD => {}
            _ => self.still_since = Some((time_s, *truth)),
        }
        if let Some((since, _)) = self.still_since {
            self.longest_still_running_s = self.longest_still_running_s.max(time_s - since);
        }
    }

    /// Add the filter's reported state at `time_s` (`locked`: its status is `Locked`): a turn
    /// to locked records the estimate's error against the truth.
    pub fn update_reported_lock(
        &mut self,
        time_s: f64,
        truth: &Pose2,
        estimate: &Pose2,
        locked: bool,
    ) {
        if locked && !self.reported_locked {
            self.locks.push(LockRecord {
                time_s,
                position_error_m: estimate.distance_to(truth),
                heading_error_rad: estimate.heading_error_to(truth),
            });
        }
        self.reported_locked = locked;
    }

    /// The simulator moved the true robot at `time_s`: relock is measured from here.
    /// Only the first kidnap counts.
    pub fn note_kidnap(&mut self, time_s: f64) {
        if self.kidnap_s.is_none() {
            self.kidnap_s = Some(time_s);
        }
    }

    /// Whether errors of this size are within the lock bounds (false for NaN).
    pub fn is_locked(&self, position_error_m: f64, heading_error_rad: f64) -> bool {
        position_error_m <= self.lock_position_m && heading_error_rad <= self.lock_heading_rad
    }

    /// Add the tick at `time_s`.
    pub fn update(&mut self, time_s: f64, truth: &Pose2, estimate: &Pose2, odometry: &Pose2) {
        let (position, heading) = (
            estimate.distance_to(truth),
            estimate.heading_error_to(truth),
        );
        self.estimate.add(position, heading);
        self.odometry.add(
            odometry.distance_to(truth),
            odometry.heading_error_to(truth),
        );
        let locked = self.is_locked(position, heading);
        self.locked_now = locked;
        if locked && self.first_lock_s.is_none() {
            self.first_lock_s = Some(time_s);
        }
        let mut lost_to_kidnap = false;
        if let Some(kidnap_s) = self.kidnap_s
            && time_s >= kidnap_s
            && self.relock_s.is_none()
        {
            if locked {
                self.relock_s = Some(time_s);
            } else {
                self.lost_after_kidnap = true;
                lost_to_kidnap = true;
            }
        }
        if self.first_lock_s.is_some() && !lost_to_kidnap {
            self.while_locked.add(position, heading);
            if !locked {
                self.unlocked_ticks_after_lock += 1;
            }
        }
    }

    /// The figures for `summary.json`.
    pub fn report(&self) -> TruthMetricsReport {
        TruthMetricsReport {
            estimate: self.estimate.report(),
            odometry: self.odometry.report(),
            lock_position_m: self.lock_position_m,
            lock_heading_rad: self.lock_heading_rad,
            first_lock_s: self.first_lock_s,
            kidnap_s: self.kidnap_s,
            lost_after_kidnap: self.lost_after_kidnap,
            relock_s: self.relock_s,
            relock_after_kidnap_s: self.relock_s.zip(self.kidnap_s).map(|(r, k)| r - k),
            locked_position_max_m: (self.while_locked.count > 0)
                .then_some(self.while_locked.max_position_m),
            locked_heading_max_rad: (self.while_locked.count > 0)
                .then_some(self.while_locked.max_heading_rad),
            unlocked_ticks_after_lock: self.unlocked_ticks_after_lock,
            locked_at_end: self.locked_now,
            longest_still_running_s: self.longest_still_running_s,
            reported_locks: self.locks.clone(),
            wrong_locks: self.locks.iter().filter(|l| l.is_wrong()).count(),
        }
    }
}

/// [`TruthMetrics`] for `summary.json` (times in s on the schedule clock; `null` for what did
/// not happen).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TruthMetricsReport {
    /// The estimate against the truth.
    pub estimate: ErrorReport,
    /// Odometry alone against the truth.
    pub odometry: ErrorReport,
    /// Lock bound on position, m.
    pub lock_position_m: f64,
    /// Lock bound on heading, rad.
    pub lock_heading_rad: f64,
    /// First tick the estimate was locked.
    pub first_lock_s: Option<f64>,
    /// When the robot was kidnapped.
    pub kidnap_s: Option<f64>,
    /// Whether the estimate lost the lock at or after the kidnap.
    pub lost_after_kidnap: bool,
    /// First locked tick at or after the kidnap.
    pub relock_s: Option<f64>,
    /// `relock_s - kidnap_s`.
    pub relock_after_kidnap_s: Option<f64>,
    /// Largest position error from the first lock on, leaving out kidnap to relock, m.
    pub locked_position_max_m: Option<f64>,
    /// Largest heading error over the same ticks, rad.
    pub locked_heading_max_rad: Option<f64>,
    /// Ticks over the same span with the estimate outside the lock bounds.
    pub unlocked_ticks_after_lock: u64,
    /// Whether the estimate was locked on the last tick.
    pub locked_at_end: bool,
    /// The longest time the true robot stood still (1 cm, 0.02 rad) while its mission was
    /// `Running`, s: the tests bound it by the watchdog's timeout.
    pub longest_still_running_s: f64,
    /// Every lock the filter reported (its status turned `Locked`), against the truth.
    pub reported_locks: Vec<LockRecord>,
    /// Those more than 0.3 m or 10 degrees from the truth.
    pub wrong_locks: usize,
}

/// Record: add this tick's errors of `EstimatedPose` and `OdometryPose` against `TruePose`.
/// Runs after the estimators (Record is the last stage), so it sees this tick's estimate.
pub fn truth_metrics_system(
    clock: Res<Clock>,
    mut metrics: ResMut<TruthMetrics>,
    mission: Option<Res<crate::systems::Mission>>,
    query: Query<
        (
            &TruePose,
            &EstimatedPose,
            &OdometryPose,
            Option<&crate::components::LocalizationStatus>,
        ),
        With<Robot>,
    >,
) {
    let running = mission.is_some_and(|m| m.status == crate::systems::MissionStatus::Running);
    for (truth, estimate, odometry, status) in &query {
        metrics.update(clock.now_s, &truth.0, &estimate.0, &odometry.0);
        metrics.update_standstill(clock.now_s, &truth.0, running);
        let locked =
            status.is_some_and(|s| s.state == crate::components::LocalizationState::Locked);
        metrics.update_reported_lock(clock.now_s, &truth.0, &estimate.0, locked);
    }
}

/// The world cells that were the endpoint of a true lidar beam (a beam that hit a wall,
/// before noise and dropouts): the walls the lidar could have mapped. One flag per world cell,
/// row-major like the world grid.
#[derive(Resource, Clone, Debug, Default, PartialEq)]
pub struct SimLidarCoverage {
    /// Width of the world grid, cells.
    pub width: usize,
    /// Height of the world grid, cells.
    pub height: usize,
    /// `seen[y * width + x]`: cell (x, y) was a beam endpoint.
    pub seen: Vec<bool>,
}

impl SimLidarCoverage {
    /// Nothing seen yet, over `world`'s cells.
    pub fn for_world(world: &OccupancyGrid) -> Self {
        Self {
            width: world.width,
            height: world.height,
            seen: vec![false; world.width.saturating_mul(world.height)],
        }
    }

    /// Mark cell (x, y); ignored outside the grid.
    pub fn mark(&mut self, x: i64, y: i64) {
        if let Some(flag) = self.index(x, y).and_then(|i| self.seen.get_mut(i)) {
            *flag = true;
        }
    }

    /// Mark the cell containing world point `(x_m, y_m)` of `world`; ignored outside it.
    pub fn mark_point(&mut self, world: &OccupancyGrid, x_m: f64, y_m: f64) {
        if let Some((x, y)) = world.cell_of(x_m, y_m) {
            self.mark(x, y);
        }
    }

    /// Whether cell (x, y) was a beam endpoint (false outside the grid).
    pub fn is_seen(&self, x: i64, y: i64) -> bool {
        self.index(x, y)
            .and_then(|i| self.seen.get(i))
            .copied()
            .unwrap_or(false)
    }

    /// Cells seen.
    pub fn count(&self) -> usize {
        self.seen.iter().filter(|&&s| s).count()
    }

    fn index(&self, x: i64, y: i64) -> Option<usize> {
        let inside =
            x >= 0 && y >= 0 && (x as u64) < self.width as u64 && (y as u64) < self.height as u64;
        inside.then(|| y as usize * self.width + x as usize)
    }
}

/// How a built map agrees with the world (see [`map_agreement`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct MapAgreement {
    /// World wall cells that the lidar saw.
    pub seen_wall_cells: u64,
    /// Of those, cells occupied (log-odds > 0) in the built map.
    pub seen_walls_occupied: u64,
    /// `seen_walls_occupied / seen_wall_cells` (`null` when no wall was seen).
    pub seen_walls_occupied_fraction: Option<f64>,
    /// Cells the built map calls free (log-odds < 0).
    pub built_free_cells: u64,
    /// Of those, cells whose centre lies on a free world cell (not a wall; outside the world
    /// counts as not free).
    pub built_free_truly_free: u64,
    /// `built_free_truly_free / built_free_cells` (`null` when the map calls nothing free).
    pub built_free_truly_free_fraction: Option<f64>,
}

/// How `built` agrees with `world`: of the world's wall cells (log-odds > 0) that the lidar
/// saw (`coverage`, over the world's cells), how many are occupied in `built`; of the cells
/// `built` calls free, how many are free in `world`. The two grids may differ in origin, size
/// and resolution: each cell is looked up in the other grid by its centre.
pub fn map_agreement(
    world: &OccupancyGrid,
    coverage: &SimLidarCoverage,
    built: &OccupancyGrid,
) -> MapAgreement {
    let mut out = MapAgreement::default();
    for y in 0..world.height as i64 {
        for x in 0..world.width as i64 {
            if !(world.is_occupied(x, y) && coverage.is_seen(x, y)) {
                continue;
            }
            out.seen_wall_cells += 1;
            let (cx, cy) = world.cell_center(x, y);
            if built
                .cell_of(cx, cy)
                .is_some_and(|(bx, by)| built.is_occupied(bx, by))
            {
                out.seen_walls_occupied += 1;
            }
        }
    }
    for y in 0..built.height as i64 {
        for x in 0..built.width as i64 {
            if built.get(x, y) >= 0 {
                continue;
            }
            out.built_free_cells += 1;
            let (cx, cy) = built.cell_center(x, y);
            if world
                .cell_of(cx, cy)
                .is_some_and(|(wx, wy)| !world.is_occupied(wx, wy))
            {
                out.built_free_truly_free += 1;
            }
        }
    }
    out.seen_walls_occupied_fraction = fraction(out.seen_walls_occupied, out.seen_wall_cells);
    out.built_free_truly_free_fraction = fraction(out.built_free_truly_free, out.built_free_cells);
    out
}

/// How much of the world's free space a built map has mapped (exploration's measure).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct ExplorationCoverage {
    /// World free cells connected to the start cell through free cells (4-neighbourhood: a
    /// wall drawn as a diagonal line of cells is closed, though an 8-neighbour step would
    /// pass between its cells).
    pub reachable_free_cells: u64,
    /// Of those, cells the built map knows (free or occupied, not unknown): explored.
    pub reachable_free_known: u64,
    /// `reachable_free_known / reachable_free_cells`: exploration's coverage.
    pub reachable_free_known_fraction: Option<f64>,
    /// Of the reachable free cells, those the built map calls free (the rest of the known
    /// ones are mostly cells next to a wall that the wall's beam endpoints marked).
    pub reachable_free_mapped: u64,
    /// `reachable_free_mapped / reachable_free_cells`.
    pub reachable_free_mapped_fraction: Option<f64>,
    /// The reachable free area, m^2.
    pub reachable_free_area_m2: f64,
}

/// Of the world's free cells that can be reached from `start` (m), the share `built` calls
/// free. Reachable means connected through free world cells (4-neighbourhood); a cell counts
/// as mapped when the built map's cell under its centre is free.
pub fn exploration_coverage(
    world: &OccupancyGrid,
    start: [f64; 2],
    built: &OccupancyGrid,
) -> ExplorationCoverage {
    let mut out = ExplorationCoverage::default();
    let Some((sx, sy)) = world.cell_of(start[0], start[1]) else {
        return out;
    };
    let (w, h) = (world.width, world.height);
    let mut seen = vec![false; w * h];
    let mut queue = vec![(sx, sy)];
    if world.is_occupied(sx, sy) {
        return out;
    }
    seen[sy as usize * w + sx as usize] = true;
    while let Some((x, y)) = queue.pop() {
        out.reachable_free_cells += 1;
        let (cx, cy) = world.cell_center(x, y);
        let value = built
            .cell_of(cx, cy)
            .map_or(0, |(bx, by)| built.get(bx, by));
        out.reachable_free_known += u64::from(value != 0);
        out.reachable_free_mapped += u64::from(value < 0);
        for (dx, dy) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
            let (nx, ny) = (x + dx, y + dy);
            if !world.in_bounds(nx, ny) || world.is_occupied(nx, ny) {
                continue;
            }
            let i = ny as usize * w + nx as usize;
            if !seen[i] {
                seen[i] = true;
                queue.push((nx, ny));
            }
        }
    }
    out.reachable_free_mapped_fraction =
        fraction(out.reachable_free_mapped, out.reachable_free_cells);
    out.reachable_free_known_fraction =
        fraction(out.reachable_free_known, out.reachable_free_cells);
    out.reachable_free_area_m2 = out.reachable_free_cells as f64 * world.resolution_m.powi(2);
    out
}

/// The true robot's closest approach to a wall: distance from its centre to the nearest point
/// of a wall cell (a square), over the run.
#[derive(Resource, Clone, Debug)]
pub struct WallClearance {
    /// Per world cell: distance from its centre to the nearest wall cell centre, m.
    centre_distance_m: crate::map::Grid<f32>,
    /// The closest approach so far, m, when and where.
    pub min: Option<WallClearanceReport>,
}

/// The closest approach of the true robot to a wall.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct WallClearanceReport {
    /// Robot centre to the nearest wall point, m.
    pub min_distance_m: f64,
    /// When, s.
    pub time_s: f64,
    /// Where the robot was, m.
    pub x_m: f64,
    /// See `x_m`.
    pub y_m: f64,
}

impl WallClearance {
    /// Distances within this are measured exactly against the wall squares, m; beyond, the
    /// robot is far from every wall and the tick is skipped.
    const EXACT_WITHIN_M: f64 = 0.5;

    /// For `world`.
    pub fn for_world(world: &OccupancyGrid) -> Self {
        Self {
            centre_distance_m: crate::algorithms::distance_transform::distance_transform(
                world,
                |&v| v > 0,
            ),
            min: None,
        }
    }

    /// Exact distance from (x, y) to the nearest wall square of `world` within
    /// [`Self::EXACT_WITHIN_M`] (None: none that near).
    pub fn distance_at(&self, world: &OccupancyGrid, x_m: f64, y_m: f64) -> Option<f64> {
        let (cx, cy) = world.cell_of(x_m, y_m)?;
        let res = world.resolution_m;
        let near = f64::from(self.centre_distance_m.get(cx, cy));
        // A wall square whose centre is more than half a diagonal beyond the limit is beyond it.
        if near > Self::EXACT_WITHIN_M + res {
            return None;
        }
        let r = (Self::EXACT_WITHIN_M / res).ceil() as i64 + 1;
        let mut best: Option<f64> = None;
        for y in cy - r..=cy + r {
            for x in cx - r..=cx + r {
                if !world.is_occupied(x, y) {
                    continue;
                }
                let (lx, ly) = world.cell_lower_left(x, y);
                let dx = (lx - x_m).max(0.0).max(x_m - (lx + res));
                let dy = (ly - y_m).max(0.0).max(y_m - (ly + res));
                let d = dx.hypot(dy);
                if best.is_none_or(|b| d < b) {
                    best = Some(d);
                }
            }
        }
        best
    }

    /// Add the true pose at `time_s`.
    pub fn update(&mut self, world: &OccupancyGrid, time_s: f64, truth: &Pose2) {
        let Some(d) = self.distance_at(world, truth.x_m, truth.y_m) else {
            return;
        };
        if self.min.is_none_or(|m| d < m.min_distance_m) {
            self.min = Some(WallClearanceReport {
                min_distance_m: d,
                time_s,
                x_m: truth.x_m,
                y_m: truth.y_m,
            });
        }
    }
}

/// Record: the true robot's closest approach to a wall.
pub fn wall_clearance_system(
    clock: Res<Clock>,
    world: Res<super::SimWorld>,
    mut clearance: ResMut<WallClearance>,
    query: Query<&TruePose, With<Robot>>,
) {
    for truth in &query {
        clearance.update(&world.0, clock.now_s, &truth.0);
    }
}

fn fraction(part: u64, whole: u64) -> Option<f64> {
    (whole > 0).then(|| part as f64 / whole as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::GridGeometry;
    use std::f64::consts::PI;

    #[test]
    fn rms_and_max_accumulate_over_a_synthetic_sequence() {
        let mut acc = ErrorAccumulator::default();
        assert_eq!(acc.rms_position_m(), None);
        for (p, h) in [(0.3, 0.1), (0.4, -0.0), (0.0, 0.2)] {
            acc.add(p, h);
        }
        acc.add(f64::NAN, 0.0);
        assert_eq!(acc.count, 3);
        assert_eq!(acc.non_finite, 1);
        let rms_p = ((0.09 + 0.16) / 3.0_f64).sqrt();
        let rms_h = ((0.01 + 0.04) / 3.0_f64).sqrt();
        assert!((acc.rms_position_m().unwrap_or(0.0) - rms_p).abs() < 1e-12);
        assert!((acc.rms_heading_rad().unwrap_or(0.0) - rms_h).abs() < 1e-12);
        assert_eq!(acc.max_position_m, 0.4);
        assert_eq!(acc.max_heading_rad, 0.2);
    }

    #[test]
    fn estimate_and_odometry_errors_are_measured_against_the_truth() {
        let mut m = TruthMetrics::default();
        let truth = Pose2::new(1.0, 2.0, PI - 0.01);
        // Heading wraps: -pi + 0.01 is 0.02 rad from pi - 0.01.
        m.update(
            0.02,
            &truth,
            &Pose2::new(1.03, 2.04, -PI + 0.01),
            &Pose2::new(1.0, 1.0, PI - 0.01),
        );
        let r = m.report();
        assert!((r.estimate.position_rms_m.unwrap_or(0.0) - 0.05).abs() < 1e-12);
        assert!((r.estimate.heading_rms_rad.unwrap_or(0.0) - 0.02).abs() < 1e-9);
        assert!((r.odometry.position_max_m.unwrap_or(0.0) - 1.0).abs() < 1e-12);
        assert_eq!(r.first_lock_s, Some(0.02));
        assert!(r.locked_at_end);
    }

    /// A truth at the origin and an estimate `position_m` off in x and `heading_rad` off.
    fn tick(m: &mut TruthMetrics, t: f64, position_m: f64, heading_rad: f64) {
        let truth = Pose2::default();
        m.update(t, &truth, &Pose2::new(position_m, 0.0, heading_rad), &truth);
    }

    #[test]
    fn first_lock_needs_both_bounds() {
        let mut m = TruthMetrics::default();
        tick(&mut m, 1.0, 0.5, 0.0);
        tick(&mut m, 2.0, 0.05, 0.1); // 5.7 deg: still out
        tick(&mut m, 3.0, 0.11, 0.0);
        assert_eq!(m.first_lock_s, None);
        tick(&mut m, 4.0, 0.09, 0.08);
        assert_eq!(m.first_lock_s, Some(4.0));
        // Before the lock nothing counts towards "stays locked".
        let r = m.report();
        assert_eq!(r.locked_position_max_m, Some(0.09));
        assert_eq!(r.unlocked_ticks_after_lock, 0);
    }

    #[test]
    fn kidnap_to_relock_is_left_out_of_stays_locked() {
        let mut m = TruthMetrics::default();
        tick(&mut m, 1.0, 0.02, 0.0);
        tick(&mut m, 2.0, 0.06, 0.0);
        m.note_kidnap(3.0);
        tick(&mut m, 3.0, 2.0, 1.0);
        tick(&mut m, 4.0, 1.0, 0.5);
        assert!(m.lost_after_kidnap);
        assert_eq!(m.relock_s, None);
        tick(&mut m, 5.0, 0.04, 0.01);
        tick(&mut m, 6.0, 0.15, 0.0); // a lapse after the relock counts
        tick(&mut m, 7.0, 0.03, 0.0);
        let r = m.report();
        assert_eq!(r.kidnap_s, Some(3.0));
        assert_eq!(r.relock_s, Some(5.0));
        assert_eq!(r.relock_after_kidnap_s, Some(2.0));
        assert_eq!(r.locked_position_max_m, Some(0.15));
        assert_eq!(r.unlocked_ticks_after_lock, 1);
        assert_eq!(r.estimate.position_max_m, Some(2.0));
        assert!(r.locked_at_end);
    }

    #[test]
    fn a_kidnap_never_recovered_leaves_the_rest_out() {
        let mut m = TruthMetrics::default();
        tick(&mut m, 1.0, 0.0, 0.0);
        m.note_kidnap(2.0);
        m.note_kidnap(9.0); // only the first kidnap counts
        for k in 2..10 {
            tick(&mut m, f64::from(k), 3.0, 0.0);
        }
        let r = m.report();
        assert!(r.lost_after_kidnap);
        assert_eq!(r.relock_s, None);
        assert_eq!(r.locked_position_max_m, Some(0.0));
        assert!(!r.locked_at_end);
        let json = serde_json::to_value(r).unwrap_or_default();
        assert_eq!(json["relock_s"], serde_json::Value::Null);
        assert_eq!(json["kidnap_s"], 2.0);
    }

    /// A 40 x 40 world of 5 cm cells, origin (-1, -1), with a wall column at x = 30.
    fn world() -> OccupancyGrid {
        let mut w = OccupancyGrid::new(-1.0, -1.0, 40, 40, 0.05);
        for y in 0..40 {
            for x in 0..40 {
                w.set(x, y, if x == 30 { 127 } else { -127 });
            }
        }
        w
    }

    fn all_seen(world: &OccupancyGrid) -> SimLidarCoverage {
        let mut c = SimLidarCoverage::for_world(world);
        c.seen.iter_mut().for_each(|s| *s = true);
        c
    }

    #[test]
    fn the_world_agrees_with_itself() {
        let w = world();
        let a = map_agreement(&w, &all_seen(&w), &w);
        assert_eq!(a.seen_wall_cells, 40);
        assert_eq!(a.seen_walls_occupied_fraction, Some(1.0));
        assert_eq!(a.built_free_cells, 39 * 40);
        assert_eq!(a.built_free_truly_free_fraction, Some(1.0));
    }

    #[test]
    fn unseen_walls_do_not_count() {
        let w = world();
        let mut coverage = SimLidarCoverage::for_world(&w);
        coverage.mark(30, 5);
        coverage.mark(30, 6);
        coverage.mark(10, 6); // free: not a wall cell
        coverage.mark(99, 6); // outside: ignored
        let a = map_agreement(&w, &coverage, &w);
        assert_eq!(a.seen_wall_cells, 2);
        assert_eq!(coverage.count(), 3);
    }

    #[test]
    fn a_shifted_map_agrees_less() {
        let w = world();
        // The same picture two cells to the right: the wall lands on free world cells.
        let mut geometry = *w.geometry();
        geometry.origin_x_m += 0.10;
        let shifted =
            OccupancyGrid::from_cells(geometry, w.cells.clone()).expect("same cell count");
        let a = map_agreement(&w, &all_seen(&w), &shifted);
        assert_eq!(a.seen_walls_occupied, 0);
        assert_eq!(a.seen_walls_occupied_fraction, Some(0.0));
        assert!(a.built_free_truly_free < a.built_free_cells);
        let f = a.built_free_truly_free_fraction.unwrap_or(1.0);
        assert!(f < 1.0 && f > 0.9, "{f}");
    }

    #[test]
    fn a_map_of_other_size_and_resolution_is_compared_by_cell_centres() {
        let w = world();
        // 10 cm cells over the same area, from (-1, -1): world wall cells (x = 30, centre
        // x = 0.525) fall in built column 15 ([0.5, 0.6)).
        let mut built = OccupancyGrid::new(-1.0, -1.0, 20, 20, 0.10);
        for y in 0..20 {
            built.set(15, y, 100);
            built.set(3, y, -50);
        }
        let a = map_agreement(&w, &all_seen(&w), &built);
        assert_eq!(a.seen_walls_occupied_fraction, Some(1.0));
        assert_eq!(a.built_free_cells, 20);
        assert_eq!(a.built_free_truly_free_fraction, Some(1.0));
        // A one-column map calling the wall free: its centres (x = 0.525) lie on world
        // column 30, the wall.
        let mut wrong = OccupancyGrid::new(0.5, -1.0, 1, 40, 0.05);
        for y in 0..40 {
            wrong.set(0, y, -10);
        }
        let a = map_agreement(&w, &all_seen(&w), &wrong);
        assert_eq!(a.built_free_truly_free, 0, "{a:?}");
    }

    #[test]
    fn exploration_coverage_counts_the_start_region_only() {
        // Two rooms split by a wall; the built map knows three columns of the left one. The
        // diagonal wall in the right room closes its corner cell (0.95, 0.45).
        let mut world = OccupancyGrid::filled(GridGeometry::new(0.0, 0.0, 10, 5, 0.1), -127);
        for y in 0..5 {
            world.set(5, y, 127);
        }
        world.set(9, 3, 127);
        world.set(8, 4, 127);
        let mut built = OccupancyGrid::filled(*world.geometry(), 0);
        for y in 0..5 {
            for x in 0..3 {
                built.set(x, y, -50);
            }
            built.set(4, y, 20); // next to the wall, marked occupied: known, not free
        }
        let c = exploration_coverage(&world, [0.15, 0.25], &built);
        assert_eq!(c.reachable_free_cells, 25);
        assert_eq!(c.reachable_free_mapped, 15);
        assert_eq!(c.reachable_free_mapped_fraction, Some(0.6));
        assert_eq!(c.reachable_free_known, 20);
        let right = exploration_coverage(&world, [0.65, 0.25], &built);
        // 4 x 5 cells, two of them wall, and the corner (9, 4) they close off.
        assert_eq!(
            right.reachable_free_cells, 17,
            "the closed corner is not reachable"
        );
        assert_eq!(right.reachable_free_known, 0);
    }

    #[test]
    fn wall_clearance_is_the_distance_to_the_wall_square() {
        let mut world = OccupancyGrid::filled(GridGeometry::new(0.0, 0.0, 20, 20, 0.05), -127);
        world.set(10, 10, 127); // the square [0.50, 0.55] x [0.50, 0.55]
        let mut c = WallClearance::for_world(&world);
        let d = c.distance_at(&world, 0.40, 0.52).expect("near");
        assert!((d - 0.10).abs() < 1e-9, "{d}");
        let corner = c.distance_at(&world, 0.62, 0.62).expect("near");
        assert!((corner - 0.07f64.hypot(0.07)).abs() < 1e-9, "{corner}");
        c.update(&world, 1.0, &Pose2::new(0.40, 0.52, 0.0));
        c.update(&world, 2.0, &Pose2::new(0.30, 0.52, 0.0));
        let m = c.min.expect("measured");
        assert!((m.min_distance_m - 0.10).abs() < 1e-9 && m.time_s == 1.0);
    }
}
