//! `square`: a 1 m square from the start pose, counter-clockwise, back to the start.

use super::{MissionBehaviour, MissionInputs, MissionStep};
use crate::components::{FollowMode, Waypoint};
use crate::geometry::Pose2;

/// Drives the square corners point to point and succeeds when the follower is done.
#[derive(Clone, Debug, Default)]
pub struct SquareMission {
    start: Option<Pose2>,
}

impl SquareMission {
    /// The ideal square from `start` (corners, ending at the start with its heading).
    pub fn corners(start: &Pose2) -> Vec<Waypoint> {
        [(1.0, 0.0), (1.0, 1.0), (0.0, 1.0), (0.0, 0.0)]
            .iter()
            .enumerate()
            .map(|(i, &(lx, ly))| {
                let (x_m, y_m) = start.transform_point(lx, ly);
                Waypoint {
                    x_m,
                    y_m,
                    heading_rad: (i == 3).then_some(start.theta_rad),
                }
            })
            .collect()
    }
}

impl MissionBehaviour for SquareMission {
    fn start(&mut self, start: Pose2) -> MissionStep {
        self.start = Some(start);
        MissionStep::Follow {
            waypoints: Self::corners(&start),
            mode: FollowMode::PointToPoint,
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
        self.start.map(|s| Waypoint {
            x_m: s.x_m,
            y_m: s.y_m,
            heading_rad: Some(s.theta_rad),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::components::PathStatus;
    use crate::config::{ConfigFile, PlannerConfig};

    fn inputs(status: Option<PathStatus>, planner: &PlannerConfig) -> MissionInputs<'_> {
        MissionInputs {
            now_s: 1.0,
            estimate: Pose2::default(),
            path_status: status,
            path_waypoint: 0,
            map: None,
            planner,
            plan: Default::default(),
            remaining_path_m: None,
            path_id: 0,
            safe_radius_m: 0.18,
            started_after_localizing: false,
            tags: &[],
            warehouse: None,
        }
    }

    #[test]
    fn drives_the_corners_and_ends_at_the_start() {
        let start = Pose2::new(1.0, 2.0, 0.5);
        let planner = PlannerConfig::embedded().expect("embedded planner.ron");
        let inputs = |status| inputs(status, &planner);
        let mut m = SquareMission::default();
        assert_eq!(m.goal(), None, "no goal before the start");
        let MissionStep::Follow { waypoints, mode } = m.start(start) else {
            panic!("the square starts with a path");
        };
        assert_eq!(mode, FollowMode::PointToPoint);
        assert_eq!(waypoints.len(), 4);
        let last = waypoints[3];
        assert!((last.x_m - 1.0).abs() < 1e-12 && (last.y_m - 2.0).abs() < 1e-12);
        let first = waypoints[0];
        assert!((first.x_m - (1.0 + 0.5f64.cos())).abs() < 1e-12);
        assert_eq!(
            m.goal(),
            Some(Waypoint {
                x_m: 1.0,
                y_m: 2.0,
                heading_rad: Some(0.5)
            })
        );
        assert_eq!(
            m.update(&inputs(Some(PathStatus::Following))),
            MissionStep::Continue
        );
        assert_eq!(m.update(&inputs(None)), MissionStep::Continue);
        assert_eq!(
            m.update(&inputs(Some(PathStatus::Finished))),
            MissionStep::Succeeded
        );
    }
}
