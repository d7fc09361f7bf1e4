//! `path`: follow the waypoints of `--waypoints` with pure pursuit.

use super::{MissionBehaviour, MissionInputs, MissionStep};
use crate::components::{FollowMode, Waypoint};
use crate::geometry::Pose2;

/// Follows its waypoints from wherever the robot starts; succeeds when the follower is done.
#[derive(Clone, Debug)]
pub struct PathMission {
    waypoints: Vec<Waypoint>,
    start: Option<Pose2>,
}

impl PathMission {
    /// A mission over `waypoints` (estimator frame).
    pub fn new(waypoints: Vec<Waypoint>) -> Self {
        Self {
            waypoints,
            start: None,
        }
    }
}

impl MissionBehaviour for PathMission {
    fn start(&mut self, start: Pose2) -> MissionStep {
        self.start = Some(start);
        if self.waypoints.is_empty() {
            return MissionStep::Failed("no waypoints to follow".into());
        }
        // The path starts where the robot is, so the first waypoint is a segment to follow
        // rather than a point to cut towards.
        let mut waypoints = vec![Waypoint {
            x_m: start.x_m,
            y_m: start.y_m,
            heading_rad: None,
        }];
        waypoints.extend(self.waypoints.iter().copied());
        MissionStep::Follow {
            waypoints,
            mode: FollowMode::PurePursuit,
        }
    }

    fn update(&mut self, inputs: &MissionInputs) -> MissionStep {
        if inputs.path_finished() {
            MissionStep::Succeeded
        } else {
            MissionStep::Continue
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
    fn no_waypoints_fails() {
        let mut m = PathMission::new(Vec::new());
        assert!(matches!(m.start(Pose2::default()), MissionStep::Failed(_)));
    }
}
