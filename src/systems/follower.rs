//! Control stage: drive the `Path` from the `EstimatedPose`, ending in a `VelocityCommand`.

use crate::algorithms::motion::{RotateTranslateRotate, RtrPhase, limit_velocity};
use crate::algorithms::pure_pursuit::{PursuitProgress, pure_pursuit};
use crate::components::*;
use crate::config::ControlConfig;
use crate::resources::Clock;
use bevy_ecs::prelude::*;

/// Follower state between ticks.
#[derive(Component, Clone, Debug, Default)]
pub struct FollowerState {
    path_id: u64,
    waypoint: usize,
    rtr: RotateTranslateRotate,
    pursuit: PursuitProgress,
    /// The path's points for pure pursuit, filled once per path (no allocation per tick).
    points: Vec<(f64, f64)>,
    /// Pure pursuit is done; a final point-to-point approach is running.
    final_approach: bool,
    /// Ticks in which the command was zeroed because sensor data was stale.
    pub stale_sensor_stops: u64,
}

/// Follow the path. With stale encoder data the command is zero at once (a safe stop), and the
/// follower resumes when data returns.
pub fn follow_path_system(
    clock: Res<Clock>,
    control: Res<ControlConfig>,
    mut query: Query<
        (
            &EstimatedPose,
            &Path,
            &WheelEncoders,
            &mut PathProgress,
            &mut FollowerState,
            &mut VelocityCommand,
        ),
        With<Robot>,
    >,
) {
    let dt = clock.period_s;
    for (estimate, path, encoders, mut progress, mut state, mut command) in &mut query {
        if state.path_id != path.id {
            *state = FollowerState {
                path_id: path.id,
                stale_sensor_stops: state.stale_sensor_stops,
                points: path.waypoints.iter().map(|w| (w.x_m, w.y_m)).collect(),
                ..FollowerState::default()
            };
        }
        let stale =
            encoders.sequence == 0 || clock.now_s - encoders.time_s > control.sensor_timeout_s;
        if stale {
            state.stale_sensor_stops += 1;
            *command = VelocityCommand {
                linear_m_s: 0.0,
                angular_rad_s: 0.0,
                time_s: clock.now_s,
            };
            continue;
        }
        let desired = step(&mut state, path, &estimate.0, &control, dt);
        progress.path_id = path.id;
        progress.waypoint = state.waypoint;
        progress.status = if path.waypoints.is_empty() {
            PathStatus::Idle
        } else if state.waypoint >= path.waypoints.len() {
            PathStatus::Finished
        } else {
            PathStatus::Following
        };
        let (linear_m_s, angular_rad_s) = match progress.status {
            // Arrived or idle: stop now rather than coast down an acceleration ramp.
            PathStatus::Finished | PathStatus::Idle => (0.0, 0.0),
            PathStatus::Following => limit_velocity(
                (command.linear_m_s, command.angular_rad_s),
                desired,
                &control.limits,
                dt,
            ),
        };
        *command = VelocityCommand {
            linear_m_s,
            angular_rad_s,
            time_s: clock.now_s,
        };
    }
}

/// One controller step; advances `state.waypoint` past reached waypoints.
fn step(
    state: &mut FollowerState,
    path: &Path,
    pose: &crate::geometry::Pose2,
    control: &ControlConfig,
    dt: f64,
) -> (f64, f64) {
    let Some(last) = path.waypoints.last().copied() else {
        return (0.0, 0.0);
    };
    match path.mode {
        FollowMode::PointToPoint => {
            while let Some(target) = path.waypoints.get(state.waypoint).copied() {
                let desired = state.rtr.update(
                    pose,
                    (target.x_m, target.y_m),
                    target.heading_rad,
                    &control.translation_pid,
                    &control.rotation_pid,
                    &control.rtr,
                    dt,
                );
                if state.rtr.phase() != RtrPhase::Done {
                    return desired;
                }
                state.rtr.reset();
                state.waypoint += 1;
            }
            (0.0, 0.0)
        }
        FollowMode::PurePursuit => {
            if state.waypoint >= path.waypoints.len() {
                return (0.0, 0.0);
            }
            if !state.final_approach {
                let cmd = pure_pursuit(pose, &state.points, &mut state.pursuit, &control.pursuit);
                // The waypoint being driven to is the end of the current segment.
                state.waypoint = (state.pursuit.segment + 1).min(path.waypoints.len() - 1);
                if !cmd.finished {
                    return (cmd.linear_m_s, cmd.angular_rad_s);
                }
                state.final_approach = true;
            }
            // Close in on the last point precisely and turn to its heading.
            let desired = state.rtr.update(
                pose,
                (last.x_m, last.y_m),
                last.heading_rad,
                &control.translation_pid,
                &control.rotation_pid,
                &control.rtr,
                dt,
            );
            if state.rtr.phase() == RtrPhase::Done {
                state.waypoint = path.waypoints.len();
                return (0.0, 0.0);
            }
            state.waypoint = path.waypoints.len() - 1;
            desired
        }
    }
}
