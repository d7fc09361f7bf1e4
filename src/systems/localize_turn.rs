//! Control stage, after the path follower: while the estimator localizes, turn in place; while
//! it is ambiguous, drive short straight moves to where its candidates would see different
//! things.

use crate::algorithms::particle_filter::{DistanceMap, choose_disambiguating_move};
use crate::components::*;
use crate::config::SlamConfig;
use crate::geometry::{Pose2, wrap_angle};
use crate::resources::Clock;
use bevy_ecs::prelude::*;

/// A disambiguating move being driven, in the odometry frame.
#[derive(Clone, Copy, Debug)]
pub struct MoveInProgress {
    /// Odometry pose where it started.
    start: Pose2,
    /// Direction to drive, odometry frame, rad.
    heading_rad: f64,
    /// Length, m.
    length_m: f64,
    /// Give up after this time (a move that cannot be finished), s.
    deadline_s: f64,
}

/// The system's memory: its own last command (to ramp from) and the move it drives.
#[derive(Default)]
pub struct LocalizeDrive {
    last_command: Option<(f64, f64)>,
    current: Option<MoveInProgress>,
    /// No new move is chosen before this time, s ...
    next_choice_s: f64,
    /// ... and meanwhile the robot stands (after a move, to let scans in) rather than turns
    /// (when no move told the candidates apart).
    standing: bool,
}

/// Gain of the heading correction while driving a move, 1/s.
const HEADING_GAIN: f64 = 2.0;
/// Heading error below which the move's straight part starts, rad.
const ALIGNED_RAD: f64 = 0.08;

/// Control stage, after the path follower: while the mission waits for the estimator
/// (`Localizing`), or a robot that must know where it is has lost its lock, gather scans
/// instead of driving on a guess: turn in place, or, when the filter is ambiguous, drive the
/// short straight move whose end point tells its candidates apart best (free for every
/// candidate on the map; the collision guard filters the command after this system).
#[allow(clippy::too_many_arguments)]
pub fn localize_turn_system(
    clock: Res<Clock>,
    control: Res<crate::config::ControlConfig>,
    slam: Option<Res<SlamConfig>>,
    mission: Res<crate::systems::Mission>,
    mut drive: Local<LocalizeDrive>,
    mut query: Query<
        (
            &LocalizationStatus,
            &OdometryPose,
            Option<&RobotMap>,
            Option<&MapLikelihood>,
            &mut VelocityCommand,
        ),
        With<Robot>,
    >,
) {
    use crate::systems::MissionStatus;
    for (status, odometry, map, likelihood, mut command) in &mut query {
        let lost = status.required && !status.converged;
        let active = match mission.status {
            MissionStatus::Localizing => true,
            MissionStatus::Running => lost,
            _ => false,
        };
        if !active {
            *drive = LocalizeDrive::default();
            continue;
        }
        let l = slam.as_ref().map(|s| s.localization);
        let rate = l.map_or(0.8, |l| l.localize_turn_rate_rad_s);
        let ambiguous =
            status.state == LocalizationState::Ambiguous && status.candidates.len() >= 2;
        if !ambiguous {
            drive.current = None;
        }
        let now = clock.now_s;
        if ambiguous
            && drive.current.is_none()
            && now >= drive.next_choice_s
            && let (Some(l), Some(map), Some(likelihood)) = (l, map, likelihood)
            && let Some(distances) = &likelihood.distances
        {
            let poses: Vec<Pose2> = status.candidates.iter().map(|c| c.pose).collect();
            let field = DistanceMap {
                distances_m: &distances.cells,
                geometry: distances.geometry(),
            };
            match choose_disambiguating_move(
                &map.grid,
                &field,
                &poses,
                l.disambiguate_clearance_m,
                &l.global_match,
            ) {
                Some(m) => {
                    tracing::info!(
                        "localization ambiguous: driving {:.1} m at {:+.0} deg (robot frame) \
                         to tell {} candidates apart (the others leave {:.0} % of each one's scan there unexplained)",
                        m.length_m,
                        m.direction_rad.to_degrees(),
                        poses.len(),
                        m.unexplained_share * 1e2
                    );
                    drive.current = Some(MoveInProgress {
                        start: odometry.0,
                        heading_rad: wrap_angle(odometry.0.theta_rad + m.direction_rad),
                        length_m: m.length_m,
                        deadline_s: now
                            + m.length_m / l.disambiguate_speed_m_s
                            + std::f64::consts::PI / rate
                            + 5.0,
                    });
                }
                // Nothing tells them apart from here: turn and look again in a while.
                None => {
                    drive.next_choice_s = now + 3.0;
                    drive.standing = false;
                }
            }
        }
        let speed = l.map_or(0.12, |l| l.disambiguate_speed_m_s);
        let target = match drive.current {
            Some(m) => {
                let done_m = {
                    let (dx, dy) = (odometry.0.x_m - m.start.x_m, odometry.0.y_m - m.start.y_m);
                    dx * m.heading_rad.cos() + dy * m.heading_rad.sin()
                };
                let error = wrap_angle(m.heading_rad - odometry.0.theta_rad);
                if done_m >= m.length_m || now >= m.deadline_s {
                    // Stop, and let a few scans in before the next choice.
                    drive.current = None;
                    drive.next_choice_s = now + 1.0;
                    drive.standing = true;
                    (0.0, 0.0)
                } else if done_m <= 0.0 && error.abs() > ALIGNED_RAD {
                    (0.0, rate.copysign(error).clamp(-rate, rate))
                } else {
                    let omega = (HEADING_GAIN * error).clamp(-rate, rate);
                    (speed, omega)
                }
            }
            None if ambiguous && drive.standing && now < drive.next_choice_s => (0.0, 0.0),
            None => (0.0, rate),
        };
        // Ramp from this system's own last command: the follower writes a fresh (often zero)
        // command every tick, and ramping from that would never get past one tick's
        // acceleration.
        let from = drive
            .last_command
            .unwrap_or((command.linear_m_s, command.angular_rad_s));
        let (linear_m_s, angular_rad_s) = crate::algorithms::motion::limit_velocity(
            from,
            target,
            &control.limits,
            clock.period_s,
        );
        drive.last_command = Some((linear_m_s, angular_rad_s));
        *command = VelocityCommand {
            linear_m_s,
            angular_rad_s,
            time_s: now,
        };
    }
}
