//! Control stage, after the path follower: while the estimator localizes, turn in place; while
//! it is ambiguous, drive a short path to where its candidates would see different things,
//! and turn there to gather scans of that view.

use crate::algorithms::particle_filter::{DistanceMap, choose_disambiguating_path};
use crate::components::*;
use crate::config::SlamConfig;
use crate::geometry::{Pose2, wrap_angle};
use crate::resources::Clock;
use bevy_ecs::prelude::*;

/// A disambiguating path being driven, in the odometry frame.
#[derive(Clone, Debug)]
pub struct MoveInProgress {
    /// Corners and end, odometry frame, m.
    waypoints: Vec<[f64; 2]>,
    /// The waypoint driven to.
    next: usize,
    /// Where the segment to it started, odometry frame, m.
    segment_start: [f64; 2],
    /// Whether the robot has turned to face the segment (it turns in place first).
    aligned: bool,
    /// Give up after this time (a path that cannot be finished), s.
    deadline_s: f64,
    /// The odometry pose when the robot last moved, and when: a robot that stands still
    /// (the collision guard stopped it: the path is not free where the robot truly is) gives
    /// the path up after `STALL_S`.
    moved_at: (Pose2, f64),
}

/// The system's memory: its own last command (to ramp from) and the path it drives.
#[derive(Default)]
pub struct LocalizeDrive {
    last_command: Option<(f64, f64)>,
    current: Option<MoveInProgress>,
    /// No new path is chosen before this time (the robot turns meanwhile: at a telling view,
    /// so that the keyframes come from it), s.
    next_choice_s: f64,
    /// Where the robot last turned at a view (odometry frame) and how many candidates there
    /// were then: a view that told none of them apart is left for another.
    looked_from: Option<([f64; 2], usize)>,
}

/// Gain of the heading correction while driving a segment, 1/s.
const HEADING_GAIN: f64 = 2.0;
/// Heading error below which a segment's straight part starts, rad ...
const ALIGNED_RAD: f64 = 0.08;
/// ... and above which the robot stops to turn to it again, rad.
const REALIGN_RAD: f64 = 0.5;
/// A waypoint closer than this counts as reached, m.
const REACHED_M: f64 = 0.03;
/// After a look that told no candidate apart, the next view is at least this far along a
/// path, m ...
const MOVE_ON_M: f64 = 0.3;
/// ... when the robot is still within this of where it looked, m.
const SAME_SPOT_M: f64 = 0.1;
/// A move during which the robot has not moved for this long is given up, s.
const STALL_S: f64 = 2.0;
/// Moving: this far or this much turned since the last mark, m and rad.
const MOVED_M: f64 = 0.01;
const MOVED_RAD: f64 = 0.05;
/// A candidate with this much of the filter's weight near it is tracked by the filter.
const TRACKED_WEIGHT: f64 = 0.01;

/// Control stage, after the path follower: while the mission waits for the estimator
/// (`Localizing`), or a robot that must know where it is has lost its lock, gather scans
/// instead of driving on a guess: turn in place, or, when the filter is ambiguous, drive the
/// short path whose end tells its candidates apart best (free for every candidate on the
/// map; the collision guard filters the command after this system), and turn there.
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
        let speed = l.map_or(0.12, |l| l.disambiguate_speed_m_s);
        // Half a turn at a telling view: its scans fill the keyframes (one each 0.4 rad).
        let dwell_s = std::f64::consts::PI / rate;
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
            let o = odometry.0;
            let min_length_m = match drive.looked_from {
                Some((at, count))
                    if (o.x_m - at[0]).hypot(o.y_m - at[1]) < SAME_SPOT_M
                        && poses.len() >= count =>
                {
                    MOVE_ON_M
                }
                _ => 0.0,
            };
            // The candidates the filter still tracks (heaviest first; at least the heaviest):
            // the path must be free for each of them.
            let tracked = status
                .candidates
                .iter()
                .filter(|c| c.weight >= TRACKED_WEIGHT)
                .count()
                .max(1);
            match choose_disambiguating_path(
                &map.grid,
                &field,
                &poses,
                tracked,
                l.disambiguate_clearance_m,
                min_length_m,
                &l.global_match,
            ) {
                Some(path) if !path.waypoints.is_empty() => {
                    tracing::info!(
                        "localization ambiguous at t = {now:.1} s: driving {:.1} m ({} \
                         segments) to a view that tells {:.0} % of the pairs of {} candidates apart",
                        path.length_m,
                        path.waypoints.len(),
                        path.told_apart_share * 1e2,
                        poses.len(),
                    );
                    drive.current = Some(MoveInProgress {
                        waypoints: path
                            .waypoints
                            .iter()
                            .map(|w| {
                                let (x, y) = o.transform_point(w[0], w[1]);
                                [x, y]
                            })
                            .collect(),
                        next: 0,
                        segment_start: [o.x_m, o.y_m],
                        aligned: false,
                        deadline_s: now
                            + path.length_m / speed
                            + (path.waypoints.len() as f64 + 1.0) * std::f64::consts::PI / rate
                            + 5.0,
                        moved_at: (o, now),
                    });
                }
                // Here is the most telling view: turn and look.
                Some(_) => {
                    drive.next_choice_s = now + dwell_s;
                    drive.looked_from = Some(([o.x_m, o.y_m], poses.len()));
                }
                // Nothing tells them apart from here: turn and look again in a while.
                None => drive.next_choice_s = now + 3.0,
            }
        }
        let target = match drive.current.as_mut() {
            Some(m) => match follow(m, &odometry.0, now, speed, rate) {
                Some(target) => target,
                None => {
                    // Arrived (or gave up): turn at the view, so that the keyframes see it.
                    drive.current = None;
                    drive.next_choice_s = now + dwell_s;
                    let o = odometry.0;
                    drive.looked_from = Some(([o.x_m, o.y_m], status.candidates.len()));
                    (0.0, rate)
                }
            },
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

/// The command that drives `m` on from odometry pose `at` (turn to each segment, then drive
/// it with a heading correction), or `None` when the path is done or past its deadline.
fn follow(
    m: &mut MoveInProgress,
    at: &Pose2,
    now_s: f64,
    speed_m_s: f64,
    rate_rad_s: f64,
) -> Option<(f64, f64)> {
    if now_s >= m.deadline_s {
        return None;
    }
    let (mark, since_s) = m.moved_at;
    if mark.distance_to(at) > MOVED_M || wrap_angle(at.theta_rad - mark.theta_rad).abs() > MOVED_RAD
    {
        m.moved_at = (*at, now_s);
    } else if now_s - since_s > STALL_S {
        tracing::info!(
            "localization: the robot has not moved for {STALL_S:.0} s on its way to a view \
             (stopped by the guard): giving that path up"
        );
        return None;
    }
    loop {
        let w = *m.waypoints.get(m.next)?;
        let (sx, sy) = (w[0] - m.segment_start[0], w[1] - m.segment_start[1]);
        let length = sx.hypot(sy);
        // Progress along the segment (the robot may pass a waypoint a little to its side).
        let done = if length > 1e-9 {
            ((at.x_m - m.segment_start[0]) * sx + (at.y_m - m.segment_start[1]) * sy) / length
        } else {
            length
        };
        let (dx, dy) = (w[0] - at.x_m, w[1] - at.y_m);
        if dx.hypot(dy) < REACHED_M || done >= length {
            m.next += 1;
            m.segment_start = w;
            m.aligned = false;
            continue;
        }
        let error = wrap_angle(dy.atan2(dx) - at.theta_rad);
        if m.aligned && error.abs() > REALIGN_RAD {
            m.aligned = false;
        }
        if !m.aligned && error.abs() <= ALIGNED_RAD {
            m.aligned = true;
        }
        return Some(if m.aligned {
            (
                speed_m_s,
                (HEADING_GAIN * error).clamp(-rate_rad_s, rate_rad_s),
            )
        } else {
            (0.0, rate_rad_s.copysign(error))
        });
    }
}
