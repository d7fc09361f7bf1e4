//! Control stage: drive the `Path` from the `EstimatedPose`, ending in a `VelocityCommand`.

use crate::algorithms::motion::{RotateTranslateRotate, RtrPhase, limit_velocity};
use crate::algorithms::pure_pursuit::{PursuitProgress, pure_pursuit};
use crate::components::*;
use crate::config::ControlConfig;
use crate::resources::Clock;
use crate::systems::guard::Guard;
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
    /// A fork move's line (heading at its start, rad) and direction (ahead: true).
    fork_line: Option<(f64, bool)>,
    /// Ticks in which the command was zeroed because sensor data was stale.
    pub stale_sensor_stops: u64,
    /// Ticks in which the command was zeroed because the MBot link was lost (`LinkHealth`).
    pub link_loss_stops: u64,
}

/// Follow the path. With stale encoder data, or while `LinkHealth` says the MBot link is lost,
/// the command is zero at once (a safe stop), and the follower resumes, ramping up from
/// standstill, when data and link are back. A point the collision guard holds the robot short
/// of, within `pursuit.goal_tolerance_m`, counts as reached ([`point_to_drive_to`]).
pub fn follow_path_system(
    clock: Res<Clock>,
    control: Res<ControlConfig>,
    guard: Option<Res<Guard>>,
    mut query: Query<
        (
            &EstimatedPose,
            &Path,
            &WheelEncoders,
            &mut PathProgress,
            &mut FollowerState,
            &mut VelocityCommand,
            Option<&LinkHealth>,
        ),
        With<Robot>,
    >,
) {
    let dt = clock.period_s;
    for (estimate, path, encoders, mut progress, mut state, mut command, link) in &mut query {
        if state.path_id != path.id {
            *state = FollowerState {
                path_id: path.id,
                stale_sensor_stops: state.stale_sensor_stops,
                link_loss_stops: state.link_loss_stops,
                points: path.waypoints.iter().map(|w| (w.x_m, w.y_m)).collect(),
                ..FollowerState::default()
            };
        }
        let stale =
            encoders.sequence == 0 || clock.now_s - encoders.time_s > control.sensor_timeout_s;
        let link_lost = link.is_some_and(LinkHealth::motors_unreachable);
        if stale || link_lost {
            if link_lost {
                state.link_loss_stops += 1;
            } else {
                state.stale_sensor_stops += 1;
            }
            *command = VelocityCommand {
                linear_m_s: 0.0,
                angular_rad_s: 0.0,
                time_s: clock.now_s,
            };
            continue;
        }
        let held = guard.as_ref().is_some_and(|g| g.is_blocked());
        let desired = step(&mut state, path, &estimate.0, &control, held, dt);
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

/// Where rotate-translate-rotate drives to for `target` from `pose`: the target itself, or,
/// while the collision guard holds the robot still (`held`) within `tolerance_m` of it, the
/// robot's own place, so that the point counts as reached and the move goes on (its final
/// turn, the next point). A planned point next to a wall (a goal at the edge of the safe cells,
/// a corner by a post) can lie a few millimetres inside the guard's disc once the lidar's
/// noise is counted; waiting there would only end in a back-off and the same point again.
pub fn point_to_drive_to(
    pose: &crate::geometry::Pose2,
    target: (f64, f64),
    held: bool,
    tolerance_m: f64,
) -> (f64, f64) {
    let near = (target.0 - pose.x_m).hypot(target.1 - pose.y_m) <= tolerance_m;
    if held && near {
        (pose.x_m, pose.y_m)
    } else {
        target
    }
}

/// One controller step; advances `state.waypoint` past reached waypoints.
fn step(
    state: &mut FollowerState,
    path: &Path,
    pose: &crate::geometry::Pose2,
    control: &ControlConfig,
    held: bool,
    dt: f64,
) -> (f64, f64) {
    let tolerance_m = control.pursuit.goal_tolerance_m;
    let Some(last) = path.waypoints.last().copied() else {
        return (0.0, 0.0);
    };
    match path.mode {
        FollowMode::ForkMove => {
            while let Some(target) = path.waypoints.get(state.waypoint).copied() {
                let (heading, forward) = *state.fork_line.get_or_insert_with(|| {
                    let (s, c) = pose.theta_rad.sin_cos();
                    let along = (target.x_m - pose.x_m) * c + (target.y_m - pose.y_m) * s;
                    (pose.theta_rad, along >= 0.0)
                });
                if let Some(desired) = crate::algorithms::motion::fork_move_command(
                    pose,
                    (target.x_m, target.y_m),
                    heading,
                    forward,
                    control.fork_move.speed_m_s,
                    control.fork_move.tolerance_m,
                ) {
                    return desired;
                }
                state.fork_line = None;
                state.waypoint += 1;
            }
            (0.0, 0.0)
        }
        FollowMode::PointToPoint => {
            while let Some(target) = path.waypoints.get(state.waypoint).copied() {
                let desired = state.rtr.update(
                    pose,
                    point_to_drive_to(pose, (target.x_m, target.y_m), held, tolerance_m),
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
                point_to_drive_to(pose, (last.x_m, last.y_m), held, tolerance_m),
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ConfigFile;
    use crate::geometry::Pose2;

    /// One second of following a 1 m straight path with fresh encoder readings every tick,
    /// the MBot link lost from `lost.0` to `lost.1` s; the commands of every tick.
    fn follow(lost: (f64, f64)) -> (Vec<VelocityCommand>, FollowerState) {
        let mut world = World::new();
        world.insert_resource(ControlConfig::embedded().expect("control"));
        world.insert_resource(Clock::new(0.02));
        let robot = crate::systems::spawn_robot(&mut world, Pose2::default());
        *world.get_mut::<Path>(robot).expect("path") = Path {
            waypoints: vec![Waypoint {
                x_m: 1.0,
                y_m: 0.0,
                heading_rad: None,
            }],
            mode: FollowMode::PointToPoint,
            id: 1,
        };
        let mut schedule = Schedule::default();
        schedule.add_systems(follow_path_system);
        let mut commands = Vec::new();
        for k in 1..=50u64 {
            let now_s = k as f64 * 0.02;
            world.resource_mut::<Clock>().now_s = now_s;
            let mut e = world.entity_mut(robot);
            *e.get_mut::<WheelEncoders>().expect("encoders") = WheelEncoders {
                time_s: now_s,
                sequence: k,
                ..WheelEncoders::default()
            };
            let state = if (lost.0..lost.1).contains(&now_s) {
                LinkState::Lost { since_s: lost.0 }
            } else {
                LinkState::Connected
            };
            *e.get_mut::<LinkHealth>().expect("health") = LinkHealth {
                mbot: Some(DeviceLink {
                    state,
                    generation: 0,
                }),
                ..LinkHealth::default()
            };
            schedule.run(&mut world);
            commands.push(*world.get::<VelocityCommand>(robot).expect("command"));
        }
        let state = world.get::<FollowerState>(robot).expect("state").clone();
        (commands, state)
    }

    #[test]
    fn a_lost_mbot_link_zeroes_the_command_until_it_is_back() {
        let (healthy, state) = follow((f64::INFINITY, f64::INFINITY));
        assert_eq!(state.link_loss_stops, 0);
        assert!(
            healthy[20..].iter().all(|c| c.linear_m_s > 0.0),
            "drives the path: {:?}",
            &healthy[20..]
        );
        // Lost over ticks 20..=29 (0.40 s to 0.58 s).
        let (commands, state) = follow((0.39, 0.59));
        assert_eq!(state.link_loss_stops, 10);
        assert_eq!(commands[..19], healthy[..19], "the same before the loss");
        for c in &commands[19..29] {
            assert_eq!((c.linear_m_s, c.angular_rad_s), (0.0, 0.0), "{c:?}");
        }
        assert!(
            commands[29..].iter().all(|c| c.linear_m_s > 0.0),
            "drives again once the link is back: {:?}",
            &commands[29..]
        );
        // Ramping up from standstill again, not jumping back to the speed before the loss.
        assert!(commands[29].linear_m_s < healthy[29].linear_m_s);
    }

    #[test]
    fn a_point_is_reached_where_the_guard_holds_the_robot_within_the_tolerance() {
        let pose = Pose2::new(1.0, 2.0, 0.3);
        let target = (1.015, 2.0);
        assert_eq!(point_to_drive_to(&pose, target, true, 0.02), (1.0, 2.0));
        assert_eq!(point_to_drive_to(&pose, target, false, 0.02), target);
        assert_eq!(point_to_drive_to(&pose, target, true, 0.01), target);
    }

    /// The follower's path status after one tick, 1.5 cm short of the path's one point, with
    /// the guard holding the robot (`held`) or not.
    fn status_short_of_the_point(held: bool) -> PathStatus {
        let mut world = World::new();
        world.insert_resource(ControlConfig::embedded().expect("control"));
        world.insert_resource(Clock::new(0.02));
        let mut guard = Guard::default();
        guard.blocked_since_s = held.then_some(0.0);
        world.insert_resource(guard);
        let robot = crate::systems::spawn_robot(&mut world, Pose2::new(0.985, 0.0, 0.0));
        world.get_mut::<EstimatedPose>(robot).expect("estimate").0 = Pose2::new(0.985, 0.0, 0.0);
        *world.get_mut::<Path>(robot).expect("path") = Path {
            waypoints: vec![Waypoint {
                x_m: 1.0,
                y_m: 0.0,
                heading_rad: None,
            }],
            mode: FollowMode::PointToPoint,
            id: 1,
        };
        world.resource_mut::<Clock>().now_s = 0.02;
        *world.get_mut::<WheelEncoders>(robot).expect("encoders") = WheelEncoders {
            time_s: 0.02,
            sequence: 1,
            ..WheelEncoders::default()
        };
        let mut schedule = Schedule::default();
        schedule.add_systems(follow_path_system);
        schedule.run(&mut world);
        world.get::<PathProgress>(robot).expect("progress").status
    }

    #[test]
    fn a_guard_held_robot_near_its_point_finishes_the_path() {
        assert_eq!(status_short_of_the_point(true), PathStatus::Finished);
        assert_eq!(status_short_of_the_point(false), PathStatus::Following);
    }
}
