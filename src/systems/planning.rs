//! Plan stage: the planning system owns the planning grids and the A* planner, and answers the
//! mission's [`PlanRequest`] with a `Path` for the follower and a [`PlanAnswer`] for the
//! mission (the path's goal, or why there is none).
//!
//! It runs in two steps around the mission system, so that a request is answered in the tick
//! it is made:
//! 1. [`planning_refresh_system`], before the mission: at its own rate (`planner.ron`
//!    `replan.period_s`), and when its path has just been driven to the end, it rebuilds the
//!    grids from this tick's map and checks whether its path is still safe ([`PlanView`]).
//! 2. [`planning_system`], after the mission: a new request is planned at once; a standing
//!    point goal is replanned on a rebuilt grid when its path is no longer safe, or, when it
//!    crossed unknown cells, as soon as the known map reaches the goal. It says why it planned,
//!    at most once a second.
//!
//! The parameters are read live from `PlannerConfig` and `RobotConfig` at each rebuild.

use crate::algorithms::planning::{PlannedPath, PlannerParams};
use crate::components::{EstimatedPose, Path, PathProgress, PathStatus, Robot, RobotMap};
use crate::config::{PlannerConfig, RobotConfig};
use crate::map::OccupancyGrid;
use crate::missions::{
    Choice, NavigationError, Navigator, PlanAnswer, PlanGoal, PlanOutcome, PlanReason, PlanReply,
    PlanRequest, PlanView, PointGoal,
};
use crate::resources::Clock;
use bevy_ecs::prelude::*;

/// The planner's state: its grids, its path and its clock.
#[derive(Resource, Debug)]
pub struct Planning {
    /// Plans with `planner.ron`'s obstacle rule.
    known: Navigator,
    /// The same with unknown cells traversable (point goals `through_unknown`).
    optimistic: Navigator,
    /// The path being driven came from `optimistic`.
    driving_optimistic: bool,
    /// The `Path` id of the planner's latest path (0: none).
    path_id: u64,
    /// The request last answered.
    answered: u64,
    /// The point goal the planner keeps replanning (a point request, or a choice's
    /// `otherwise` goal once taken).
    standing: Option<PointGoal>,
    /// When the grids were last rebuilt, s.
    rebuilt_s: f64,
    /// The planner's path is still safe on the grid of `rebuilt_s`.
    path_safe: bool,
    /// When the last "why it planned" line was logged, s, and the plans since.
    logged: (f64, usize),
}

impl Default for Planning {
    fn default() -> Self {
        Self {
            known: Navigator::default(),
            optimistic: Navigator::default(),
            driving_optimistic: false,
            path_id: 0,
            answered: 0,
            standing: None,
            rebuilt_s: f64::NEG_INFINITY,
            path_safe: false,
            logged: (f64::NEG_INFINITY, 0),
        }
    }
}

/// Log lines about plans are at most this often, s.
const LOG_PERIOD_S: f64 = 1.0;

impl Planning {
    /// What the mission sees of the planner at `now_s` (after the refresh step).
    pub fn view(&self, now_s: f64) -> PlanView {
        PlanView {
            refreshed: self.rebuilt_s == now_s,
            path_safe: self.path_safe,
        }
    }

    fn driving(&self) -> &Navigator {
        if self.driving_optimistic {
            &self.optimistic
        } else {
            &self.known
        }
    }

    /// Rebuild the grids from `map` (the optimistic one only when `optimistic` is wanted).
    fn rebuild(
        &mut self,
        map: &OccupancyGrid,
        params: &PlannerParams,
        optimistic: bool,
        now_s: f64,
    ) {
        self.known.update_map(map, params);
        if optimistic {
            let params = PlannerParams {
                unknown_is_obstacle: false,
                ..*params
            };
            self.optimistic.update_map(map, &params);
        }
        self.rebuilt_s = now_s;
        self.path_safe = self.driving().path_still_safe();
    }

    /// Plan to `goal` on the known grid, else (when allowed) through unknown cells.
    fn plan_point(
        &mut self,
        goal: &PointGoal,
        robot: [f64; 2],
        reach_m: f64,
        known_path: Option<PlannedPath>,
    ) -> Result<(PlannedPath, bool), NavigationError> {
        let known = match known_path {
            Some(path) => Ok(path),
            None => self.known.plan(robot, goal.point_m, reach_m),
        };
        match known {
            Ok(path) => Ok((path, false)),
            Err(known) if goal.through_unknown => self
                .optimistic
                .plan(robot, goal.point_m, reach_m)
                .map(|path| (path, true))
                .map_err(|_| known),
            Err(known) => Err(known),
        }
    }

    /// Give `path` to the follower, from the grid it was planned on.
    fn give(
        &mut self,
        planned: &PlannedPath,
        optimistic: bool,
        estimate: &EstimatedPose,
        heading_rad: Option<f64>,
        path: &mut Path,
    ) {
        self.driving_optimistic = optimistic;
        let (driving, other) = if optimistic {
            (&mut self.optimistic, &mut self.known)
        } else {
            (&mut self.known, &mut self.optimistic)
        };
        other.clear_path();
        let (waypoints, mode) = driving.follow(planned, &estimate.0, heading_rad);
        *path = Path {
            waypoints,
            mode,
            id: path.id + 1,
        };
        self.path_id = path.id;
    }

    /// Answer a choice: the best reachable candidate, else its `otherwise` goal.
    fn answer_choice(
        &mut self,
        choice: &Choice,
        robot: [f64; 2],
        reach_m: f64,
        estimate: &EstimatedPose,
        path: &mut Path,
        unreachable: &mut Vec<[f64; 2]>,
    ) -> PlanOutcome {
        let reason = PlanReason::NewRequest;
        match self
            .known
            .choose(choice, robot, estimate.0.theta_rad, reach_m, unreachable)
        {
            Err(error) => PlanOutcome::Failed {
                error,
                otherwise: false,
            },
            Ok(Some((index, goal_m, planned))) => {
                self.give(&planned, false, estimate, None, path);
                PlanOutcome::Planned {
                    goal_m,
                    candidate_m: choice.candidates.get(index).map(|c| c.point_m),
                    otherwise: false,
                    reason,
                }
            }
            Ok(None) => {
                let Some(home) = &choice.otherwise else {
                    return PlanOutcome::Failed {
                        error: NavigationError::NoCandidate,
                        otherwise: false,
                    };
                };
                match self.plan_point(home, robot, reach_m, None) {
                    Ok((planned, optimistic)) => {
                        self.give(&planned, optimistic, estimate, home.heading_rad, path);
                        self.standing = Some(home.clone());
                        PlanOutcome::Planned {
                            goal_m: home.point_m,
                            candidate_m: None,
                            otherwise: true,
                            reason,
                        }
                    }
                    Err(error) => PlanOutcome::Failed {
                        error,
                        otherwise: true,
                    },
                }
            }
        }
    }

    /// Plan to a point goal (a new request, or a standing one's replan for `reason`).
    fn answer_point(
        &mut self,
        goal: &PointGoal,
        reach_m: f64,
        known_path: Option<PlannedPath>,
        reason: PlanReason,
        estimate: &EstimatedPose,
        path: &mut Path,
    ) -> PlanOutcome {
        let robot = [estimate.0.x_m, estimate.0.y_m];
        match self.plan_point(goal, robot, reach_m, known_path) {
            Ok((planned, optimistic)) => {
                self.give(&planned, optimistic, estimate, goal.heading_rad, path);
                self.standing = Some(goal.clone());
                PlanOutcome::Planned {
                    goal_m: goal.point_m,
                    candidate_m: None,
                    otherwise: false,
                    reason,
                }
            }
            Err(error) => {
                self.standing = None;
                PlanOutcome::Failed {
                    error,
                    otherwise: false,
                }
            }
        }
    }

    /// Why a standing goal needs a new path on the freshly rebuilt grid (None: keep the path),
    /// and the known grid's path when that is the reason (the replan is that path).
    fn replan_reason(
        &mut self,
        goal: &PointGoal,
        robot: [f64; 2],
        reach_m: f64,
    ) -> Option<(PlanReason, Option<PlannedPath>)> {
        // A path through unknown cells is replaced as soon as the known map reaches the goal.
        if self.driving_optimistic
            && let Ok(known) = self.known.plan(robot, goal.point_m, reach_m)
        {
            return Some((PlanReason::KnownMapReachesGoal, Some(known)));
        }
        if self.driving().path().is_some() && self.path_safe {
            return None;
        }
        Some((PlanReason::PathUnsafe, None))
    }

    /// Log why a plan was made or why none could be, at most once a second: a mission stuck
    /// on an unreachable goal can ask every tick, and a line per tick would bury the rest.
    /// The line counts the answers it stands for.
    fn log(&mut self, now_s: f64, params: &PlannerParams, outcome: &PlanOutcome) {
        if let Some(line) = self.log_line(now_s, params, outcome) {
            tracing::info!("{line}");
        }
    }

    /// The line [`Self::log`] writes for this answer, or None within a second of the last.
    fn log_line(
        &mut self,
        now_s: f64,
        params: &PlannerParams,
        outcome: &PlanOutcome,
    ) -> Option<String> {
        let (last_s, since) = self.logged;
        if now_s - last_s < LOG_PERIOD_S {
            self.logged.1 += 1;
            return None;
        }
        let more = if since > 0 {
            format!(" ({since} more since the last line)")
        } else {
            String::new()
        };
        self.logged = (now_s, 0);
        Some(match outcome {
            PlanOutcome::Planned { goal_m, reason, .. } => {
                let length_m = self.driving().path().map_or(0.0, path_length_m);
                format!(
                    "planning at {now_s:.1} s: {reason}: a path to ({:.2}, {:.2}), {length_m:.2} \
                     m, for a robot radius of {:.3} m{more}",
                    goal_m[0], goal_m[1], params.robot_radius_m
                )
            }
            PlanOutcome::Failed { error, .. } => format!(
                "planning at {now_s:.1} s: no path for a robot radius of {:.3} m: {error}{more}",
                params.robot_radius_m
            ),
        })
    }
}

fn path_length_m(points: &[[f64; 2]]) -> f64 {
    points
        .windows(2)
        .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
        .sum()
}

fn mission_params(planner: &PlannerConfig, robot: &RobotConfig) -> PlannerParams {
    planner.mission_params(robot.robot_radius_m)
}

fn wants_optimistic(goal: &PlanGoal, standing: Option<&PointGoal>) -> bool {
    matches!(goal, PlanGoal::Point(p) if p.through_unknown)
        || standing.is_some_and(|p| p.through_unknown)
}

/// Plan stage, before the mission: rebuild the planning grids from this tick's map at the
/// planner's rate (`replan.period_s`), and at once when its path has just been driven to the
/// end, while the mission has a request; check whether the planner's path is still safe.
pub fn planning_refresh_system(
    clock: Res<Clock>,
    config: Res<PlannerConfig>,
    robot_config: Res<RobotConfig>,
    request: Res<PlanRequest>,
    mut planning: ResMut<Planning>,
    query: Query<(Option<&RobotMap>, &PathProgress), With<Robot>>,
) {
    let Some(goal) = &request.goal else {
        return;
    };
    for (map, progress) in &query {
        let Some(map) = map else {
            continue;
        };
        let finished = planning.path_id > 0
            && progress.path_id == planning.path_id
            && progress.status == PathStatus::Finished;
        if clock.now_s - planning.rebuilt_s >= config.replan.period_s || finished {
            let params = mission_params(&config, &robot_config);
            let optimistic = wants_optimistic(goal, planning.standing.as_ref());
            planning.rebuild(&map.grid, &params, optimistic, clock.now_s);
        }
    }
}

/// Plan stage, after the mission: answer a new request at once (rebuilding the grids first
/// when the refresh step did not this tick); on a rebuilt grid, replan a standing point goal
/// whose path is no longer safe, or crossed unknown cells the known map now covers. The
/// answer goes to [`PlanReply`] for the mission, the path to the follower.
pub fn planning_system(
    clock: Res<Clock>,
    config: Res<PlannerConfig>,
    robot_config: Res<RobotConfig>,
    request: Res<PlanRequest>,
    mut planning: ResMut<Planning>,
    mut reply: ResMut<PlanReply>,
    mut query: Query<(&EstimatedPose, &mut Path, Option<&RobotMap>), With<Robot>>,
) {
    let Some(goal) = &request.goal else {
        planning.standing = None;
        return;
    };
    let now_s = clock.now_s;
    let params = mission_params(&config, &robot_config);
    let reach_m = config.replan.start_reach_m;
    for (estimate, mut path, map) in &mut query {
        let Some(map) = map else {
            continue;
        };
        let robot = [estimate.0.x_m, estimate.0.y_m];
        let mut unreachable = Vec::new();
        let outcome = if request.id != planning.answered {
            planning.answered = request.id;
            planning.standing = None;
            if planning.rebuilt_s != now_s {
                planning.rebuild(&map.grid, &params, wants_optimistic(goal, None), now_s);
            }
            match goal {
                PlanGoal::Point(point) => planning.answer_point(
                    point,
                    reach_m,
                    None,
                    PlanReason::NewRequest,
                    estimate,
                    &mut path,
                ),
                PlanGoal::Choice(choice) => planning.answer_choice(
                    choice,
                    robot,
                    reach_m,
                    estimate,
                    &mut path,
                    &mut unreachable,
                ),
            }
        } else if planning.rebuilt_s == now_s
            && let Some(standing) = planning.standing.clone()
        {
            let Some((reason, known_path)) = planning.replan_reason(&standing, robot, reach_m)
            else {
                continue;
            };
            planning.answer_point(&standing, reach_m, known_path, reason, estimate, &mut path)
        } else {
            continue;
        };
        planning.log(now_s, &params, &outcome);
        reply.0 = Some(PlanAnswer {
            request_id: request.id,
            outcome,
            unreachable_m: unreachable,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ConfigSet;
    use crate::geometry::Pose2;
    use crate::map::{Grid, GridGeometry};

    /// A 4 m x 2 m free map (5 cm cells), the robot at (0.5, 1.0) with a standing request to
    /// (3.5, 1.0), and the two planning steps.
    fn world() -> (World, Schedule, Entity) {
        let configs = ConfigSet::load(None).expect("embedded defaults");
        let mut world = World::new();
        world.insert_resource(Clock::new(0.02));
        world.insert_resource(configs.planner.clone());
        world.insert_resource(configs.robot.clone());
        world.init_resource::<Planning>();
        world.init_resource::<PlanReply>();
        world.insert_resource(PlanRequest {
            id: 1,
            goal: Some(PlanGoal::Point(PointGoal {
                point_m: [3.5, 1.0],
                heading_rad: None,
                through_unknown: false,
            })),
        });
        let robot = crate::systems::spawn_robot(&mut world, Pose2::new(0.5, 1.0, 0.0));
        let grid = Grid::filled(GridGeometry::new(0.0, 0.0, 80, 40, 0.05), -50i8);
        world
            .entity_mut(robot)
            .insert(RobotMap { grid, revision: 1 });
        let mut schedule = Schedule::default();
        schedule.add_systems((planning_refresh_system, planning_system).chain());
        (world, schedule, robot)
    }

    /// Run one tick at `now_s`; the answer it gave, if any.
    fn tick(world: &mut World, schedule: &mut Schedule, now_s: f64) -> Option<PlanAnswer> {
        world.resource_mut::<Clock>().now_s = now_s;
        schedule.run(world);
        world.resource_mut::<PlanReply>().0.take()
    }

    /// The column at x = 2.0 m: wall cells from `from_m` up to `to_m`, free elsewhere.
    fn wall(world: &mut World, robot: Entity, from_m: f64, to_m: f64) {
        let mut map = world.get_mut::<RobotMap>(robot).expect("map");
        for y in 0..40 {
            let y_m = (y as f64 + 0.5) * 0.05;
            map.grid.set(
                40,
                y,
                if (from_m..to_m).contains(&y_m) {
                    100
                } else {
                    -50
                },
            );
        }
        map.revision += 1;
    }

    fn planned(answer: &Option<PlanAnswer>) -> Option<PlanReason> {
        match answer {
            Some(PlanAnswer {
                outcome: PlanOutcome::Planned { reason, .. },
                ..
            }) => Some(*reason),
            _ => None,
        }
    }

    #[test]
    fn a_standing_goal_is_replanned_at_the_planners_rate_when_its_path_turns_unsafe() {
        let (mut world, mut schedule, robot) = world();
        // A wall with a gap at the top: the path goes round it.
        wall(&mut world, robot, 0.0, 1.4);
        let answer = tick(&mut world, &mut schedule, 1.0);
        assert_eq!(planned(&answer), Some(PlanReason::NewRequest), "{answer:?}");
        let path = world.get::<Path>(robot).expect("path").clone();
        assert_eq!(path.id, 1);
        assert!(path.waypoints.iter().any(|w| w.y_m > 1.4), "{path:?}");
        // The gap moves to the bottom: the path now crosses the wall.
        wall(&mut world, robot, 0.6, 2.0);
        // Within the replan period nothing is rebuilt and the path stays.
        assert_eq!(tick(&mut world, &mut schedule, 1.5), None);
        assert_eq!(world.get::<Path>(robot).expect("path").id, 1);
        // At the period: rebuilt, unsafe, replanned through the new gap.
        let answer = tick(&mut world, &mut schedule, 2.0);
        assert_eq!(planned(&answer), Some(PlanReason::PathUnsafe), "{answer:?}");
        let path = world.get::<Path>(robot).expect("path").clone();
        assert_eq!(path.id, 2);
        assert!(path.waypoints.iter().any(|w| w.y_m < 0.6), "{path:?}");
        // A safe path is kept.
        assert_eq!(tick(&mut world, &mut schedule, 3.0), None);
        // No gap: no path, and why.
        wall(&mut world, robot, 0.0, 2.0);
        let answer = tick(&mut world, &mut schedule, 4.0);
        assert!(
            matches!(
                &answer,
                Some(PlanAnswer {
                    outcome: PlanOutcome::Failed {
                        error: NavigationError::NoPath(_),
                        ..
                    },
                    ..
                })
            ),
            "{answer:?}"
        );
        // A withdrawn request is not planned.
        world.resource_mut::<PlanRequest>().goal = None;
        assert_eq!(tick(&mut world, &mut schedule, 6.0), None);
    }

    #[test]
    fn the_planner_reads_planner_ron_at_each_rebuild() {
        let (mut world, mut schedule, _) = world();
        assert!(planned(&tick(&mut world, &mut schedule, 1.0)).is_some());
        // A margin no cell of a 2 m wide map can keep (from walls and from the unknown beyond
        // the map's edge alike): the next rebuild shows the path unsafe and the robot on no
        // safe cell.
        {
            let mut planner = world.resource_mut::<PlannerConfig>();
            planner.mission_safety_margin_m = 1.0;
            planner.mission_unknown_margin_m = 1.0;
        }
        let answer = tick(&mut world, &mut schedule, 2.0);
        assert!(
            matches!(
                &answer,
                Some(PlanAnswer {
                    outcome: PlanOutcome::Failed {
                        error: NavigationError::NoSafeStart,
                        ..
                    },
                    ..
                })
            ),
            "{answer:?}"
        );
    }
    /// A mission that asks every tick (50 Hz for 10 s, failing and succeeding in turn) gets
    /// at most a line a second, and each line counts the answers it stands for.
    #[test]
    fn plan_lines_come_at_most_once_a_second_even_when_every_plan_fails() {
        let configs = ConfigSet::load(None).expect("embedded defaults");
        let params = mission_params(&configs.planner, &configs.robot);
        let mut planning = Planning::default();
        let failed = PlanOutcome::Failed {
            error: NavigationError::NoSafeStart,
            otherwise: false,
        };
        let planned = PlanOutcome::Planned {
            goal_m: [1.0, 2.0],
            candidate_m: None,
            otherwise: false,
            reason: PlanReason::PathUnsafe,
        };
        let mut lines = Vec::new();
        for tick in 0..500 {
            let now_s = f64::from(tick) * 0.02;
            let outcome = if tick % 3 == 0 { &planned } else { &failed };
            if let Some(line) = planning.log_line(now_s, &params, outcome) {
                lines.push((now_s, line));
            }
        }
        assert!(
            lines.len() <= 10,
            "{} lines in 10 s: {lines:?}",
            lines.len()
        );
        assert!(lines.len() >= 9, "{lines:?}");
        for pair in lines.windows(2) {
            assert!(pair[1].0 - pair[0].0 >= LOG_PERIOD_S - 1e-9, "{pair:?}");
        }
        // After the first, each line says how many answers it stood for (50 a second).
        assert!(
            lines[1].1.contains("(49 more since the last line)"),
            "{lines:?}"
        );
        assert!(
            lines.iter().any(|(_, l)| l.contains("no path")),
            "{lines:?}"
        );
        assert!(
            lines.iter().any(|(_, l)| l.contains("no longer safe")),
            "{lines:?}"
        );
    }
}
