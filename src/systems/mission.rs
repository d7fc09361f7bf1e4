//! Plan stage: missions turn a goal into a `Path` for the follower.

use crate::components::*;
use crate::config::ControlConfig;
use crate::geometry::Pose2;
use crate::resources::Clock;
use bevy_ecs::prelude::*;

/// The missions. One list for every command (`sim`, `run`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum MissionKind {
    /// A 1 m square from the start pose (counter-clockwise), back to the start.
    Square,
    /// Follow the waypoints of `--waypoints` with pure pursuit.
    Path,
}

/// How the mission is doing.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum MissionStatus {
    /// Waiting for the start delay (the gyro bias is learned meanwhile).
    Waiting,
    /// Waiting for the estimator to converge (MCL with `--init global`), turning in place.
    Localizing,
    /// Driving.
    Running,
    /// Done.
    Succeeded,
    /// Could not be done.
    Failed(String),
}

impl MissionStatus {
    /// Succeeded or failed.
    pub fn is_finished(&self) -> bool {
        matches!(self, Self::Succeeded | Self::Failed(_))
    }
}

/// The running mission.
#[derive(Resource, Clone, Debug)]
pub struct Mission {
    /// Which mission.
    pub kind: MissionKind,
    /// Waypoints of a `path` mission, in the estimator's frame.
    pub waypoints: Vec<Waypoint>,
    /// Status.
    pub status: MissionStatus,
    /// The estimated pose when the mission started driving.
    pub start_pose: Option<Pose2>,
    path_id: u64,
}

impl Mission {
    /// A mission that has not started.
    pub fn new(kind: MissionKind, waypoints: Vec<Waypoint>) -> Self {
        Self {
            kind,
            waypoints,
            status: MissionStatus::Waiting,
            start_pose: None,
            path_id: 0,
        }
    }

    /// Where the mission should end, in the estimator's frame: the square's start pose (it
    /// drives back to it), or the path's last waypoint with its heading when given. None until
    /// the mission starts driving.
    pub fn goal(&self) -> Option<Waypoint> {
        let start = self.start_pose?;
        let start_point = Waypoint {
            x_m: start.x_m,
            y_m: start.y_m,
            heading_rad: Some(start.theta_rad),
        };
        Some(match self.kind {
            MissionKind::Square => start_point,
            MissionKind::Path => self.waypoints.last().copied().unwrap_or(Waypoint {
                heading_rad: None,
                ..start_point
            }),
        })
    }

    /// The ideal square from `start` (corners, ending at the start): what `square` drives.
    pub fn square_corners(start: &Pose2) -> Vec<Waypoint> {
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

/// Start the mission after the start delay and watch the follower finish it.
pub fn mission_system(
    clock: Res<Clock>,
    control: Res<ControlConfig>,
    slam: Option<Res<crate::config::SlamConfig>>,
    mut mission: ResMut<Mission>,
    mut query: Query<
        (
            &EstimatedPose,
            &mut Path,
            &PathProgress,
            Option<&LocalizationStatus>,
        ),
        With<Robot>,
    >,
) {
    for (estimate, mut path, progress, localization) in &mut query {
        // A robot that must know where it is first waits for its estimator, never driving
        // on a guess.
        let must_localize = localization.is_some_and(|l| l.required && !l.converged);
        if must_localize
            && matches!(
                mission.status,
                MissionStatus::Waiting | MissionStatus::Localizing
            )
        {
            if clock.now_s >= control.mission_start_delay_s {
                mission.status = MissionStatus::Localizing;
            }
            let timeout = slam
                .as_ref()
                .map_or(60.0, |s| s.localization.convergence_timeout_s);
            if clock.now_s >= timeout {
                let l = localization.copied().unwrap_or_default();
                mission.status = MissionStatus::Failed(format!(
                    "localization did not converge within {timeout:.0} s (best cluster: \
                     position std {:.3} m, heading std {:.3} rad, weight {:.2}; \
                     {} particles): not driving on a guess",
                    l.std_xy_m, l.std_theta_rad, l.cluster_weight, l.particles
                ));
            }
            continue;
        }
        match mission.status {
            MissionStatus::Waiting | MissionStatus::Localizing
                if clock.now_s >= control.mission_start_delay_s =>
            {
                let start = estimate.0;
                let (waypoints, mode) = match mission.kind {
                    MissionKind::Square => {
                        (Mission::square_corners(&start), FollowMode::PointToPoint)
                    }
                    MissionKind::Path => {
                        // The path starts where the robot is, so the first waypoint is a
                        // segment to follow rather than a point to cut towards.
                        let mut waypoints = vec![Waypoint {
                            x_m: start.x_m,
                            y_m: start.y_m,
                            heading_rad: None,
                        }];
                        waypoints.extend(mission.waypoints.iter().copied());
                        (waypoints, FollowMode::PurePursuit)
                    }
                };
                if waypoints.is_empty() {
                    mission.status = MissionStatus::Failed("no waypoints to follow".into());
                    continue;
                }
                mission.path_id += 1;
                *path = Path {
                    waypoints,
                    mode,
                    id: mission.path_id,
                };
                mission.start_pose = Some(start);
                mission.status = MissionStatus::Running;
            }
            MissionStatus::Running
                if progress.path_id == mission.path_id
                    && progress.status == PathStatus::Finished =>
            {
                mission.status = MissionStatus::Succeeded;
            }
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_goal_is_the_square_start_or_the_last_waypoint() {
        let start = Pose2::new(1.0, 2.0, 0.5);
        let mut square = Mission::new(MissionKind::Square, Vec::new());
        assert_eq!(square.goal(), None, "no goal before the start");
        square.start_pose = Some(start);
        assert_eq!(
            square.goal(),
            Some(Waypoint {
                x_m: 1.0,
                y_m: 2.0,
                heading_rad: Some(0.5)
            })
        );
        let last = Waypoint {
            x_m: 3.0,
            y_m: -1.0,
            heading_rad: None,
        };
        let mut path = Mission::new(
            MissionKind::Path,
            vec![
                Waypoint {
                    x_m: 0.0,
                    y_m: 0.0,
                    heading_rad: Some(1.0),
                },
                last,
            ],
        );
        path.start_pose = Some(start);
        assert_eq!(path.goal(), Some(last));
    }
}
