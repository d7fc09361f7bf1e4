//! `path`: follow the waypoints of `--waypoints` with pure pursuit.

use super::plan_request::{PlanAnswer, PlanGoal, PlanOutcome, PointGoal};
use super::{MissionBehaviour, MissionInputs, MissionStep};
use crate::components::{FollowMode, Waypoint};
use crate::geometry::Pose2;
use crate::map::OccupancyGrid;

/// Follows its waypoints from wherever the robot starts; succeeds when the follower is done.
/// A mission that started only once the robot was localized (it may have driven off to do so)
/// first gets to the first waypoint: planned when the map shows a wall near the straight leg,
/// else turning to it and driving there straight.
#[derive(Clone, Debug)]
pub struct PathMission {
    waypoints: Vec<Waypoint>,
    start: Option<Pose2>,
    leg: FirstLeg,
}

/// How the robot gets to the first waypoint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum FirstLeg {
    /// Not looked at yet (the map comes with the first update).
    Unchecked,
    /// Straight, as part of the path.
    Straight,
    /// Planned: asked for, not yet driven.
    Asked,
    /// Driven on its own before the path (planned, or turned to and driven straight).
    Driving,
}

impl PathMission {
    /// A mission over `waypoints` (estimator frame).
    pub fn new(waypoints: Vec<Waypoint>) -> Self {
        Self {
            waypoints,
            start: None,
            leg: FirstLeg::Unchecked,
        }
    }

    /// The waypoints as a path from the robot at `from`: the first waypoint is a segment to
    /// follow rather than a point to cut towards.
    fn path_from(&self, from: &Pose2) -> MissionStep {
        let mut waypoints = vec![Waypoint {
            x_m: from.x_m,
            y_m: from.y_m,
            heading_rad: None,
        }];
        waypoints.extend(self.waypoints.iter().copied());
        MissionStep::Follow {
            waypoints,
            mode: FollowMode::PurePursuit,
        }
    }
}

/// Whether a disc of `radius_m` swept from `a` to `b` touches an occupied cell of `map`
/// (a cell whose centre is within `radius_m` of the segment).
fn sweep_touches_an_obstacle(map: &OccupancyGrid, a: [f64; 2], b: [f64; 2], radius_m: f64) -> bool {
    let g = map.geometry();
    let res = g.resolution_m;
    let (lo_x, hi_x) = (a[0].min(b[0]) - radius_m, a[0].max(b[0]) + radius_m);
    let (lo_y, hi_y) = (a[1].min(b[1]) - radius_m, a[1].max(b[1]) + radius_m);
    let column = |x: f64| {
        ((x - g.origin_x_m) / res)
            .floor()
            .clamp(0.0, g.width as f64 - 1.0)
    };
    let row = |y: f64| {
        ((y - g.origin_y_m) / res)
            .floor()
            .clamp(0.0, g.height as f64 - 1.0)
    };
    if g.width == 0 || g.height == 0 || ![lo_x, hi_x, lo_y, hi_y].iter().all(|v| v.is_finite()) {
        return false;
    }
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let length2 = dx * dx + dy * dy;
    for y in row(lo_y) as usize..=row(hi_y) as usize {
        for x in column(lo_x) as usize..=column(hi_x) as usize {
            if map.cells.get(g.index(x, y)).is_none_or(|&c| c <= 0) {
                continue;
            }
            let (cx, cy) = g.cell_center(x as i64, y as i64);
            let t = if length2 > 0.0 {
                (((cx - a[0]) * dx + (cy - a[1]) * dy) / length2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let (px, py) = (a[0] + t * dx, a[1] + t * dy);
            if (cx - px).hypot(cy - py) <= radius_m {
                return true;
            }
        }
    }
    false
}

impl MissionBehaviour for PathMission {
    fn start(&mut self, start: Pose2) -> MissionStep {
        self.start = Some(start);
        if self.waypoints.is_empty() {
            return MissionStep::Failed("no waypoints to follow".into());
        }
        self.path_from(&start)
    }

    fn update(&mut self, inputs: &MissionInputs) -> MissionStep {
        match self.leg {
            FirstLeg::Unchecked => {
                self.leg = FirstLeg::Straight;
                let robot = [inputs.estimate.x_m, inputs.estimate.y_m];
                let Some(first) = self.waypoints.first() else {
                    return MissionStep::Continue;
                };
                let first = [first.x_m, first.y_m];
                // A robot that starts where the path begins follows it as it is. One that
                // was localized first stands wherever localizing left it, facing anywhere.
                if !inputs.started_after_localizing {
                    return MissionStep::Continue;
                }
                // The room the planner keeps from walls.
                let radius = inputs.safe_radius_m;
                if inputs
                    .map
                    .is_some_and(|map| sweep_touches_an_obstacle(map, robot, first, radius))
                {
                    tracing::info!(
                        "path: a wall is within {radius:.2} m of the line from the robot ({:+.2}, \
                         {:+.2}) to the first waypoint ({:+.2}, {:+.2}): planning that leg",
                        robot[0],
                        robot[1],
                        first[0],
                        first[1]
                    );
                    self.leg = FirstLeg::Asked;
                    return MissionStep::Plan(PlanGoal::Point(PointGoal {
                        point_m: first,
                        heading_rad: None,
                        through_unknown: true,
                    }));
                }
                // Turn to it and drive there straight: pure pursuit from an arbitrary heading
                // swings wide, towards the next corners.
                if (first[0] - robot[0]).hypot(first[1] - robot[1]) > 0.05 {
                    self.leg = FirstLeg::Driving;
                    return MissionStep::Follow {
                        waypoints: vec![
                            Waypoint {
                                x_m: robot[0],
                                y_m: robot[1],
                                heading_rad: None,
                            },
                            Waypoint {
                                x_m: first[0],
                                y_m: first[1],
                                heading_rad: None,
                            },
                        ],
                        mode: FollowMode::PointToPoint,
                    };
                }
                MissionStep::Continue
            }
            FirstLeg::Asked => MissionStep::Continue,
            FirstLeg::Driving if inputs.path_finished() => {
                self.leg = FirstLeg::Straight;
                self.path_from(&inputs.estimate)
            }
            FirstLeg::Driving => MissionStep::Continue,
            FirstLeg::Straight if inputs.path_finished() => MissionStep::Succeeded,
            FirstLeg::Straight => MissionStep::Continue,
        }
    }

    fn answer(&mut self, answer: &PlanAnswer, _now_s: f64) -> MissionStep {
        match &answer.outcome {
            PlanOutcome::Planned { .. } => {
                self.leg = FirstLeg::Driving;
                MissionStep::Continue
            }
            PlanOutcome::Failed { error, .. } => {
                MissionStep::Failed(format!("no path to the first waypoint: {error}"))
            }
        }
    }

    fn goal(&self) -> Option<Waypoint> {
        let start = self.start?;
        Some(self.waypoints.last().copied().unwrap_or(Waypoint {
            x_m: start.x_m,
            y_m: start.y_m,
            heading_rad: None,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_from_the_robot_and_ends_at_the_last_waypoint() {
        let last = Waypoint {
            x_m: 3.0,
            y_m: -1.0,
            heading_rad: None,
        };
        let mut m = PathMission::new(vec![
            Waypoint {
                x_m: 0.0,
                y_m: 0.0,
                heading_rad: Some(1.0),
            },
            last,
        ]);
        assert_eq!(m.goal(), None);
        let MissionStep::Follow { waypoints, mode } = m.start(Pose2::new(1.0, 2.0, 0.5)) else {
            panic!("a path mission starts with a path");
        };
        assert_eq!(mode, FollowMode::PurePursuit);
        assert_eq!(waypoints.len(), 3);
        assert_eq!((waypoints[0].x_m, waypoints[0].y_m), (1.0, 2.0));
        assert_eq!(m.goal(), Some(last));
    }

    #[test]
    fn a_wall_across_the_first_leg_gets_that_leg_planned_then_the_path_follows() {
        use crate::components::PathStatus;
        use crate::config::{ConfigFile, PlannerConfig};
        use crate::map::GridGeometry;
        let planner = PlannerConfig::embedded().expect("embedded planner.ron");
        // A 4 m x 2 m room with a wall across it at x = 2 m.
        let g = GridGeometry::new(0.0, 0.0, 80, 40, 0.05);
        let mut map = OccupancyGrid::filled(g, -10);
        for y in 0..40 {
            map.cells[y * 80 + 40] = 10;
        }
        let first = Waypoint {
            x_m: 3.0,
            y_m: 1.0,
            heading_rad: None,
        };
        let inputs_of = |at: Pose2, status: Option<PathStatus>, localized: bool| MissionInputs {
            now_s: 1.0,
            estimate: at,
            path_status: status,
            path_waypoint: 0,
            map: Some(&map),
            planner: &planner,
            plan: Default::default(),
            remaining_path_m: None,
            path_id: 1,
            safe_radius_m: 0.18,
            started_after_localizing: localized,
            tags: &[],
            warehouse: None,
        };
        // A mission that started once the robot was localized.
        let inputs = |at: Pose2, status: Option<PathStatus>| inputs_of(at, status, true);
        // From the far side of the wall: the leg is planned.
        let mut m = PathMission::new(vec![first]);
        let behind = Pose2::new(1.0, 1.0, 0.0);
        assert!(matches!(m.start(behind), MissionStep::Follow { .. }));
        let MissionStep::Plan(PlanGoal::Point(goal)) = m.update(&inputs(behind, None)) else {
            panic!("the leg through the wall is planned");
        };
        assert_eq!(goal.point_m, [3.0, 1.0]);
        let planned = PlanAnswer {
            request_id: 1,
            outcome: PlanOutcome::Planned {
                goal_m: [3.0, 1.0],
                candidate_m: None,
                otherwise: false,
                reason: super::super::plan_request::PlanReason::NewRequest,
            },
            unreachable_m: Vec::new(),
        };
        assert_eq!(m.answer(&planned, 1.0), MissionStep::Continue);
        let there = Pose2::new(3.0, 1.0, 0.0);
        assert_eq!(
            m.update(&inputs(there, Some(PathStatus::Following))),
            MissionStep::Continue
        );
        // At its end, the waypoints are followed from there; then the mission is done.
        let MissionStep::Follow { waypoints, .. } =
            m.update(&inputs(there, Some(PathStatus::Finished)))
        else {
            panic!("the waypoints follow the planned leg");
        };
        assert_eq!((waypoints[0].x_m, waypoints[1].x_m), (3.0, 3.0));
        assert_eq!(
            m.update(&inputs(there, Some(PathStatus::Finished))),
            MissionStep::Succeeded
        );
        // Along the wall, closer than the robot's radius and margin: planned too.
        let along = Pose2::new(2.15, 0.2, 0.0);
        let to = Waypoint {
            x_m: 2.15,
            y_m: 1.8,
            heading_rad: None,
        };
        let mut m2 = PathMission::new(vec![to]);
        m2.start(along);
        assert!(matches!(
            m2.update(&inputs(along, None)),
            MissionStep::Plan(_)
        ));
        // Clear of the wall but facing away: turned and driven point to point first.
        let mut m = PathMission::new(vec![first]);
        let away = Pose2::new(2.5, 0.5, -2.5);
        m.start(away);
        let MissionStep::Follow { waypoints, mode } = m.update(&inputs(away, None)) else {
            panic!("a leg to turn and drive first");
        };
        assert_eq!(mode, FollowMode::PointToPoint);
        assert_eq!((waypoints[1].x_m, waypoints[1].y_m), (3.0, 1.0));
        assert!(matches!(
            m.update(&inputs(there, Some(PathStatus::Finished))),
            MissionStep::Follow { .. }
        ));
        // A mission that started where its path begins follows it as it is, even through
        // the wall (its author's path).
        let mut m = PathMission::new(vec![first]);
        m.start(behind);
        assert_eq!(
            m.update(&inputs_of(behind, None, false)),
            MissionStep::Continue
        );
        assert_eq!(
            m.update(&inputs_of(behind, Some(PathStatus::Finished), false)),
            MissionStep::Succeeded
        );
    }

    #[test]
    fn no_waypoints_fails() {
        let mut m = PathMission::new(Vec::new());
        assert!(matches!(m.start(Pose2::default()), MissionStep::Failed(_)));
    }
}
