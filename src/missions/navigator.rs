//! Planning on the robot's own map: one planning grid, one A* planner and the path being
//! driven. The planning system (`crate::systems::planning`) owns them and answers the
//! missions' requests with them.

use super::plan_request::Choice;
use crate::algorithms::planning::{
    NoPath, PlannedPath, Planner, PlannerParams, PlanningGrid, path_is_safe,
};
use crate::algorithms::ray_walk::walk_segment;
use crate::components::{FollowMode, Waypoint};
use crate::geometry::Pose2;
use crate::map::{CellClass, OccupancyGrid};
use std::ops::ControlFlow;

/// Why no path could be given.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum NavigationError {
    /// The robot is not on a safe cell and none is near.
    #[error("the robot is not on a safe cell and no safe cell is within reach")]
    NoSafeStart,
    /// The planner found no path.
    #[error("{0}")]
    NoPath(NoPath),
    /// None of a choice's candidates can be reached.
    #[error("no candidate goal can be reached")]
    NoCandidate,
}

/// One planning grid and one planner with their buffers, and the path being driven.
#[derive(Clone, Debug, Default)]
pub struct Navigator {
    grid: PlanningGrid,
    planner: Planner,
    /// The path given to the follower (map frame), if any.
    path: Option<Vec<[f64; 2]>>,
    /// A map has been given.
    has_grid: bool,
    /// Per map cell of the grid's map: known free. A choice's goal must see its point
    /// through these.
    known_free: Vec<bool>,
    /// Safe cells near a candidate, nearest first (kept between choices).
    near_cells: Vec<(i64, i64, i64)>,
}

impl Navigator {
    /// Rebuild the planning grid from `map` for `params` (reusing its buffers).
    pub fn update_map(&mut self, map: &OccupancyGrid, params: &PlannerParams) {
        self.grid.rebuild(map, params);
        self.known_free.clear();
        self.known_free.extend(
            map.cells
                .iter()
                .map(|&c| CellClass::of(c) == CellClass::Free),
        );
        self.has_grid = true;
    }

    /// The current planning grid (None before the first map).
    pub fn grid(&self) -> Option<&PlanningGrid> {
        self.has_grid.then_some(&self.grid)
    }

    /// Whether the path being driven still stays in safe cells on the current grid.
    pub fn path_still_safe(&self) -> bool {
        let Some(path) = &self.path else {
            return false;
        };
        let mut points = Vec::with_capacity(path.len());
        // The robot itself may stand on a cell that became unsafe (it drove close to a wall
        // the map only now shows): judge the path from its next waypoint on.
        points.extend(path.iter().skip(1).copied());
        if points.is_empty() {
            return true;
        }
        path_is_safe(&self.grid, &points)
    }

    /// The nearest safe cell centre to `point` within `reach_m`, in `region` when given.
    pub fn nearest_safe_point(
        &self,
        point: [f64; 2],
        reach_m: f64,
        region: Option<u32>,
    ) -> Option<[f64; 2]> {
        let g = self.grid.geometry();
        let (cx, cy) = g.cell_of(point[0], point[1]).or_else(|| {
            // A point just outside the map still has a nearest cell inside it.
            let (fx, fy) = g.world_to_grid(point[0], point[1]);
            let x = (fx.floor() as i64).clamp(0, g.width as i64 - 1);
            let y = (fy.floor() as i64).clamp(0, g.height as i64 - 1);
            fx.is_finite().then_some((x, y))
        })?;
        let r = (reach_m / g.resolution_m).ceil() as i64;
        let mut best: Option<(i64, (i64, i64))> = None;
        for dy in -r..=r {
            for dx in -r..=r {
                let d2 = dx * dx + dy * dy;
                if d2 > r * r || best.is_some_and(|(b, _)| b <= d2) {
                    continue;
                }
                let (x, y) = (cx + dx, cy + dy);
                match self.grid.region(x, y) {
                    Some(found) if region.is_none_or(|want| want == found) => {
                        best = Some((d2, (x, y)));
                    }
                    _ => {}
                }
            }
        }
        best.map(|(_, (x, y))| {
            let (px, py) = g.cell_center(x, y);
            [px, py]
        })
    }

    /// The nearest safe cell centre to `point` within `reach_m`, in `region`, that is not
    /// `avoided` and from which `point` is in sight: the segment between the two centres
    /// crosses known free cells only. A goal is there to see its frontier from: the nearest
    /// safe cell alone can lie across a wall from it (a corridor whose far wall is still
    /// unknown has no safe cell of its own, and the room beside it has), and reaching it
    /// reveals nothing.
    pub fn nearest_safe_point_in_sight(
        &mut self,
        point: [f64; 2],
        reach_m: f64,
        region: u32,
        avoided: impl Fn([f64; 2]) -> bool,
    ) -> Option<[f64; 2]> {
        let g = *self.grid.geometry();
        let (cx, cy) = g.cell_of(point[0], point[1])?;
        let r = (reach_m / g.resolution_m).ceil() as i64;
        self.near_cells.clear();
        for dy in -r..=r {
            for dx in -r..=r {
                let d2 = dx * dx + dy * dy;
                if d2 <= r * r && self.grid.region(cx + dx, cy + dy) == Some(region) {
                    self.near_cells.push((d2, cy + dy, cx + dx));
                }
            }
        }
        // Nearest first; ties by row and column, so the choice is the same on every machine.
        self.near_cells.sort_unstable();
        self.near_cells.iter().find_map(|&(_, y, x)| {
            let (px, py) = g.cell_center(x, y);
            let goal = [px, py];
            let seen = walk_segment(&g, (px, py), (point[0], point[1]), |cell| {
                if self.known_free.get(cell.index).copied().unwrap_or(false) {
                    ControlFlow::Continue(())
                } else {
                    ControlFlow::Break(())
                }
            })
            .is_continue();
            (seen && !avoided(goal)).then_some(goal)
        })
    }

    /// The region of the cell under `point` (None: unsafe or outside).
    pub fn region_at(&self, point: [f64; 2]) -> Option<u32> {
        let g = self.grid.geometry();
        let (x, y) = g.cell_of(point[0], point[1])?;
        self.grid.region(x, y)
    }

    /// Where planning starts from the robot at `robot`: its own cell when safe, else the
    /// nearest safe cell within `reach_m` (the robot first backs onto it).
    pub fn safe_start(&self, robot: [f64; 2], reach_m: f64) -> Option<[f64; 2]> {
        if self.region_at(robot).is_some() {
            return Some(robot);
        }
        self.nearest_safe_point(robot, reach_m, None)
    }

    /// Plan from `robot` to `goal` (map frame) without giving the path to the follower.
    pub fn plan(
        &mut self,
        robot: [f64; 2],
        goal: [f64; 2],
        start_reach_m: f64,
    ) -> Result<PlannedPath, NavigationError> {
        let start = self
            .safe_start(robot, start_reach_m)
            .ok_or(NavigationError::NoSafeStart)?;
        let mut path = self
            .planner
            .plan(&self.grid, start, goal)
            .map_err(NavigationError::NoPath)?;
        if start != robot {
            path.waypoints.insert(0, robot);
        }
        Ok(path)
    }

    /// The best reachable candidate of `choice` from `robot`: its index, its goal and the path
    /// there (None: none can be reached). Candidates without a safe goal near them and goals
    /// without a path are pushed to `unreachable` (and avoided for the rest of the choice).
    /// Fails when the robot is not near any safe cell.
    pub fn choose(
        &mut self,
        choice: &Choice,
        robot: [f64; 2],
        heading_rad: f64,
        start_reach_m: f64,
        unreachable: &mut Vec<[f64; 2]>,
    ) -> Result<Option<(usize, [f64; 2], PlannedPath)>, NavigationError> {
        let region = self
            .safe_start(robot, start_reach_m)
            .and_then(|p| self.region_at(p))
            .ok_or(NavigationError::NoSafeStart)?;
        let avoided = |p: [f64; 2], found: &[[f64; 2]]| {
            let r = choice.avoid_radius_m;
            choice
                .avoid_m
                .iter()
                .chain(found)
                .any(|b| (b[0] - p[0]).hypot(b[1] - p[1]) < r)
        };
        let mut best: Option<(f64, usize, [f64; 2], PlannedPath)> = None;
        let mut tried = 0;
        for (index, candidate) in choice.candidates.iter().enumerate() {
            if tried >= choice.max_tried {
                break;
            }
            // Goals given up (or unreachable at this choice) are skipped, not the candidate: a
            // safe cell a little further along may still see it.
            let Some(goal_m) = self.nearest_safe_point_in_sight(
                candidate.point_m,
                choice.goal_reach_m,
                region,
                |p| avoided(p, unreachable),
            ) else {
                tracing::debug!(
                    "choice: no safe goal within {:.2} m that sees ({:.2}, {:.2})",
                    choice.goal_reach_m,
                    candidate.point_m[0],
                    candidate.point_m[1]
                );
                unreachable.push(candidate.point_m);
                continue;
            };
            tried += 1;
            let planned = self.plan(robot, goal_m, start_reach_m);
            if let Err(e) = &planned {
                tracing::debug!("choice: goal ({:.2}, {:.2}): {e}", goal_m[0], goal_m[1]);
            }
            match planned {
                Ok(path) => {
                    let score = path.length_m()
                        + choice.turn_cost_m_per_rad * turning_rad(&path, heading_rad)
                        - candidate.bonus_m;
                    if best.as_ref().is_none_or(|(s, ..)| score < *s) {
                        best = Some((score, index, goal_m, path));
                    }
                }
                Err(_) => unreachable.push(goal_m),
            }
        }
        Ok(best.map(|(_, index, goal_m, path)| (index, goal_m, path)))
    }

    /// Remember `path` as the one being driven and turn it into the follower's waypoints,
    /// ending with `final_heading_rad` when given. The follower drives them point to point
    /// (turning in place at each corner): the planner checked the straight segments, and pure
    /// pursuit would round the corners, cutting them by up to its lookahead, towards the very
    /// walls the corners go around.
    pub fn follow(
        &mut self,
        path: &PlannedPath,
        robot: &Pose2,
        final_heading_rad: Option<f64>,
    ) -> (Vec<Waypoint>, FollowMode) {
        let mut points = path.waypoints.clone();
        if points.first() != Some(&[robot.x_m, robot.y_m]) {
            points.insert(0, [robot.x_m, robot.y_m]);
        }
        let n = points.len();
        let waypoints = points
            .iter()
            .enumerate()
            .map(|(i, p)| Waypoint {
                x_m: p[0],
                y_m: p[1],
                heading_rad: if i + 1 == n { final_heading_rad } else { None },
            })
            .collect();
        self.path = Some(points);
        (waypoints, FollowMode::PointToPoint)
    }

    /// Forget the path being driven.
    pub fn clear_path(&mut self) {
        self.path = None;
    }

    /// The path being driven (map frame), if any.
    pub fn path(&self) -> Option<&[[f64; 2]]> {
        self.path.as_deref()
    }
}

/// The turning in place a point-to-point drive of `path` takes from `heading_rad`: the first
/// turn onto the first segment and every corner's, rad.
pub fn turning_rad(path: &PlannedPath, heading_rad: f64) -> f64 {
    let mut heading = heading_rad;
    let mut total = 0.0;
    for segment in path.waypoints.windows(2) {
        let (dx, dy) = (segment[1][0] - segment[0][0], segment[1][1] - segment[0][1]);
        if dx.hypot(dy) < 1e-9 {
            continue;
        }
        let direction = dy.atan2(dx);
        total += crate::geometry::wrap_angle(direction - heading).abs();
        heading = direction;
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 3 m x 2 m room of 5 cm cells. A wall at y = 1.0-1.05 m runs from x = 0 to 2 m. Above
    /// it, a 0.2 m strip (y = 1.05-1.25 m) is known free and everything above is unknown,
    /// like a corridor whose far wall has not been seen: it has no safe cell. The strip opens
    /// onto the room beyond the wall's end (x > 2 m).
    fn strip_behind_a_wall() -> Navigator {
        let mut map = OccupancyGrid::new(0.0, 0.0, 60, 40, 0.05);
        for y in 0..40 {
            for x in 0..60 {
                let border = x == 0 || x == 59 || y == 0;
                let value = if border || (y == 20 && x < 40) {
                    100
                } else if y <= 24 {
                    -100
                } else {
                    0
                };
                map.set(x, y, value);
            }
        }
        let mut navigator = Navigator::default();
        // The missions' radius: the robot's and the safety margin.
        let params = PlannerParams {
            robot_radius_m: 0.18,
            ..PlannerParams::default()
        };
        navigator.update_map(&map, &params);
        navigator
    }

    #[test]
    fn a_choice_goal_sees_its_point_and_is_not_across_a_wall() {
        let mut navigator = strip_behind_a_wall();
        let region = navigator.region_at([2.5, 0.5]).expect("the room is safe");
        // Near the strip's closed end, the nearest safe cell is in the room below the wall,
        // from where the strip cannot be seen; no safe cell within reach sees it.
        let closed_end = [1.0, 1.15];
        let nearest = navigator
            .nearest_safe_point(closed_end, 0.6, Some(region))
            .expect("the room below is within reach");
        assert!(nearest[1] < 1.0, "{nearest:?}");
        assert_eq!(
            navigator.nearest_safe_point_in_sight(closed_end, 0.6, region, |_| false),
            None
        );
        // Near its open end, the goal is beyond the wall's end, with the strip in sight.
        let open_end = [1.9, 1.15];
        let goal = navigator
            .nearest_safe_point_in_sight(open_end, 0.6, region, |_| false)
            .expect("a safe cell beyond the wall's end sees the strip");
        assert!(goal[0] > 2.0, "{goal:?}");
        // In the open room the goal is the nearest safe cell; one avoided gives the next.
        let in_room = [2.6, 0.6];
        let goal = navigator
            .nearest_safe_point_in_sight(in_room, 0.6, region, |_| false)
            .expect("the point is a safe cell");
        assert!((goal[0] - in_room[0]).abs() < 0.05 && (goal[1] - in_room[1]).abs() < 0.05);
        let next = navigator
            .nearest_safe_point_in_sight(in_room, 0.6, region, |p| p == goal)
            .expect("another safe cell is near");
        assert_ne!(next, goal);
        assert!(
            (next[0] - goal[0]).hypot(next[1] - goal[1]) < 0.075,
            "{next:?}"
        );
    }
}
