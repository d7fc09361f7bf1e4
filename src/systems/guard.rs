//! Control stage, last step ([`ControlSteps::Guard`]): the collision guard scales the
//! velocity command down so that the robot's disc keeps clear of every recent lidar return
//! (`crate::algorithms::collision_guard`), and backs a blocked mission off.
//!
//! It reads odometry, the odometry history and the scan, never an estimate: a wrong
//! estimator cannot drive the robot into what its lidar sees.
//!
//! [`ControlSteps::Guard`]: crate::schedule::ControlSteps::Guard

use crate::algorithms::collision_guard::{
    CollisionGuard, ForkBox, GuardParams, GuardVerdict, ScanBeams,
};
use crate::algorithms::motion::limit_velocity;
use crate::components::*;
use crate::config::{ControlConfig, RobotConfig};
use crate::geometry::Pose2;
use crate::resources::Clock;
use crate::systems::{Mission, MissionStatus};
use bevy_ecs::prelude::*;
use serde::Serialize;

/// Present when the guard is switched off (`botlab run --no-guard`): the command passes
/// unchanged.
#[derive(Resource, Clone, Copy, Debug, Default)]
pub struct GuardOff;

/// Backing off a blocked mission: this far by odometry (m), at this speed (m/s), for at most
/// this long (s).
const BACK_OFF_DISTANCE_M: f64 = 0.15;
const BACK_OFF_SPEED_M_S: f64 = 0.1;
const BACK_OFF_TIMEOUT_S: f64 = 3.0;
/// The free direction is taken from the returns this near, m.
const FREE_DIRECTION_RADIUS_M: f64 = 0.5;
/// The log line repeats at most this often, s.
const LOG_PERIOD_S: f64 = 1.0;

/// What the guard did, for `summary.json`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct GuardReport {
    /// Times it began to slow the command (0 < fraction < 1 after an unscaled tick).
    pub slowdowns: u64,
    /// Times it began to stop a command that asked to drive.
    pub stops: u64,
    /// The closest return to the robot's centre over the run, m (None: never any).
    pub closest_return_m: Option<f64>,
    /// Time the mission was held still by the guard, s.
    pub time_blocked_s: f64,
    /// Back-offs of a blocked mission.
    pub recoveries: u32,
}

/// What the guard asks of the mission (taken by the mission system in the Plan stage).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GuardRequest {
    /// The robot backed off: plan again, or drive the rest of the path again, from here.
    Replan,
    /// Blocked after `max_recoveries` back-offs: fail the mission.
    GiveUp,
}

/// The guard's last decision, for the `/guard` channel.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GuardFrame {
    /// Run time, s.
    pub time_s: f64,
    /// The command before the guard (m/s, rad/s).
    pub commanded: (f64, f64),
    /// The command after it.
    pub guarded: (f64, f64),
    /// The share of the command let through.
    pub fraction: f64,
    /// Radius of the disc kept clear, m.
    pub guard_radius_m: f64,
    /// Arc length the guarded command reaches (held, then braked), m.
    pub reach_m: f64,
}

/// A back-off in progress.
#[derive(Clone, Copy, Debug, PartialEq)]
struct BackOff {
    from: Pose2,
    since_s: f64,
    speed_m_s: f64,
}

/// The guard's state: the memory, the counters, whether it holds the mission still.
/// `blocked_since_s` is what other parts (a progress watchdog, the localization) read to know
/// that the robot stands because of the guard.
#[derive(Resource, Debug, Default)]
pub struct Guard {
    guard: CollisionGuard,
    scan_sequence: u64,
    /// Since when a command to drive has been stopped by the guard (None: not blocked).
    pub blocked_since_s: Option<f64>,
    /// The run's figures.
    pub report: GuardReport,
    /// A request for the mission, taken by the mission system.
    pub request: Option<GuardRequest>,
    /// The last decision.
    pub last: Option<GuardFrame>,
    back_off: Option<BackOff>,
    /// Back-offs of a blocked mission since it last reached a waypoint (or finished a path):
    /// `max_recoveries` of them in a row fail it. Counted over the whole run instead, a long
    /// exploration failed on its third block, each at a different wall end minutes apart.
    recoveries_in_a_row: u32,
    /// The path and waypoint driven to when last looked (a later waypoint of the same path is
    /// progress; a new path, as a replan makes, is not by itself).
    progress_mark: Option<(u64, usize)>,
    /// The progress watchdog asks for a back-off (then a replan) of a stalled mission.
    pub back_off_requested: bool,
    previous_fraction: f64,
    previous_stopped: bool,
    last_log_s: Option<f64>,
}

impl Guard {
    /// Whether the guard stops the robot from driving now (turning is never stopped).
    pub fn is_blocked(&self) -> bool {
        self.blocked_since_s.is_some()
    }

    /// Whether a back-off is driving the robot now.
    pub fn is_backing_off(&self) -> bool {
        self.back_off.is_some()
    }
}

/// The guard's parameters from the config resources.
pub fn guard_params(control: &ControlConfig, robot: &RobotConfig) -> GuardParams {
    GuardParams {
        robot_radius_m: robot.robot_radius_m,
        margin_m: control.guard.margin_m,
        horizon_s: control.guard.horizon_s,
        limits: control.limits,
    }
}

/// Guard the velocity command: take a new scan into the memory, back off a mission blocked
/// for `blocked_timeout_s`, scale the command to its safe fraction, count and log.
#[allow(clippy::too_many_arguments)]
pub fn guard_system(
    clock: Res<Clock>,
    control: Res<ControlConfig>,
    robot_config: Res<RobotConfig>,
    off: Option<Res<GuardOff>>,
    mission: Option<Res<Mission>>,
    mut guard: ResMut<Guard>,
    mut query: Query<
        (
            &OdometryPose,
            &OdometryHistory,
            &LidarScan,
            &mut VelocityCommand,
            Option<&PathProgress>,
            Option<&Path>,
        ),
        With<Robot>,
    >,
) {
    if off.is_some() {
        return;
    }
    let params = guard_params(&control, &robot_config);
    let settings = &control.guard;
    let now_s = clock.now_s;
    let running = mission
        .as_ref()
        .is_some_and(|m| m.status == MissionStatus::Running);
    let guard = &mut *guard;
    for (odometry, history, scan, mut command, progress, path) in &mut query {
        let robot = odometry.0;
        if let Some(p) = progress {
            let reached = match guard.progress_mark {
                Some((path, waypoint)) if path == p.path_id => p.waypoint > waypoint,
                _ => false,
            } || p.status == PathStatus::Finished;
            if reached {
                guard.recoveries_in_a_row = 0;
            }
            guard.progress_mark = Some((p.path_id, p.waypoint));
        }
        if scan.sequence != guard.scan_sequence {
            guard.scan_sequence = scan.sequence;
            let n = scan.common_len();
            let beams = ScanBeams {
                ranges_m: &scan.ranges_m[..n],
                angles_rad: &scan.angles_rad[..n],
                times_s: &scan.times_s[..n],
                mount_m: (robot_config.lidar_mount.x_m, robot_config.lidar_mount.y_m),
            };
            guard
                .guard
                .add_scan(beams, now_s, settings.memory_s, &robot, &params, |t| {
                    history.pose_at_clamped(t).map(|(pose, _)| pose)
                });
        }
        if !running {
            guard.back_off = None;
        }
        // A mission held still too long backs off along the free direction; so does one the
        // progress watchdog found stalled (it counts its own recoveries).
        let requested = std::mem::take(&mut guard.back_off_requested);
        let blocked_long = guard
            .blocked_since_s
            .is_some_and(|since| now_s - since >= settings.blocked_timeout_s);
        if running && guard.back_off.is_none() && (blocked_long || requested) {
            guard.blocked_since_s = None;
            if blocked_long && guard.recoveries_in_a_row >= settings.max_recoveries {
                guard.request = Some(GuardRequest::GiveUp);
            } else {
                if blocked_long {
                    guard.report.recoveries += 1;
                    guard.recoveries_in_a_row += 1;
                }
                let away = guard
                    .guard
                    .memory()
                    .free_direction(&robot, FREE_DIRECTION_RADIUS_M);
                // Straight forward or back, whichever leads away (back when the returns are
                // beside the robot: undo what it drove), unless that way is stopped at once
                // and the other is freer (a back-off into the wall burns a recovery).
                let forward = guard.guard.back_off_forward(
                    &robot,
                    away.is_some_and(|(x, _)| x > 0.3),
                    BACK_OFF_DISTANCE_M,
                    &params,
                );
                let speed_m_s = if forward {
                    BACK_OFF_SPEED_M_S
                } else {
                    -BACK_OFF_SPEED_M_S
                };
                let direction = if forward { "forward" } else { "backwards" };
                if blocked_long {
                    tracing::info!(
                        "guard: blocked for {:.1} s, backing off {direction} ({} of {} in a row)",
                        settings.blocked_timeout_s,
                        guard.recoveries_in_a_row,
                        settings.max_recoveries
                    );
                } else {
                    tracing::info!("guard: backing off {direction} for the progress watchdog");
                }
                guard.back_off = Some(BackOff {
                    from: robot,
                    since_s: now_s,
                    speed_m_s,
                });
            }
        }
        if let Some(back_off) = guard.back_off {
            let done = robot.distance_to(&back_off.from) >= BACK_OFF_DISTANCE_M
                || now_s - back_off.since_s >= BACK_OFF_TIMEOUT_S;
            if done {
                guard.back_off = None;
                guard.request = Some(GuardRequest::Replan);
                *command = VelocityCommand {
                    linear_m_s: 0.0,
                    angular_rad_s: 0.0,
                    time_s: now_s,
                };
            } else {
                let previous = guard.last.map_or((0.0, 0.0), |f| f.guarded);
                let (linear_m_s, angular_rad_s) = limit_velocity(
                    previous,
                    (back_off.speed_m_s, 0.0),
                    &control.limits,
                    clock.period_s,
                );
                *command = VelocityCommand {
                    linear_m_s,
                    angular_rad_s,
                    time_s: now_s,
                };
            }
        }
        let commanded = (command.linear_m_s, command.angular_rad_s);
        // The fork moving in under a crate, or out again, meets it on purpose: the box
        // ahead is let be (never during a back-off, which is the guard's own move).
        let fork_box = (guard.back_off.is_none()
            && path.is_some_and(|p| p.mode == FollowMode::ForkMove))
        .then_some(ForkBox {
            length_m: robot_config.fork.guard_box_length_m,
            half_width_m: robot_config.fork.guard_box_half_width_m,
        });
        let verdict = guard.guard.check(&robot, commanded, &params, fork_box);
        apply(guard, &mut command, commanded, verdict, &params, now_s);
        let stopped = verdict.fraction == 0.0 && commanded.0 != 0.0;
        // Blocked: the mission wants to drive and the guard holds it (a back-off that is
        // itself stopped counts too, so that it ends in the next recovery or the failure).
        if stopped && running {
            guard.blocked_since_s.get_or_insert(now_s);
            guard.report.time_blocked_s += clock.period_s;
        } else {
            guard.blocked_since_s = None;
        }
    }
}

/// Scale the command, keep the counters and the frame, log at most once a second.
fn apply(
    guard: &mut Guard,
    command: &mut VelocityCommand,
    commanded: (f64, f64),
    verdict: GuardVerdict,
    params: &GuardParams,
    now_s: f64,
) {
    let s = verdict.fraction;
    let guarded = if s >= 1.0 {
        commanded
    } else if s > 0.0 && commanded.0.is_finite() && commanded.1.is_finite() {
        (commanded.0 * s, commanded.1 * s)
    } else {
        (0.0, 0.0)
    };
    if guarded != commanded {
        *command = VelocityCommand {
            linear_m_s: guarded.0,
            angular_rad_s: guarded.1,
            time_s: now_s,
        };
    }
    let stopped = s == 0.0 && commanded.0 != 0.0;
    let slowed = s > 0.0 && s < 1.0;
    if slowed && guard.previous_fraction >= 1.0 {
        guard.report.slowdowns += 1;
    }
    if stopped && !guard.previous_stopped {
        guard.report.stops += 1;
    }
    guard.previous_fraction = if stopped || slowed { s } else { 1.0 };
    guard.previous_stopped = stopped;
    if verdict.closest_return_m.is_finite() {
        let closest = guard.report.closest_return_m.get_or_insert(f64::INFINITY);
        *closest = closest.min(verdict.closest_return_m);
    }
    if (stopped || slowed) && guard.last_log_s.is_none_or(|t| now_s - t >= LOG_PERIOD_S) {
        guard.last_log_s = Some(now_s);
        if stopped {
            tracing::info!(
                "guard: stopped ({:.2} m/s, {:.2} rad/s): a return {:.2} m from the centre, \
                 {:.2} m of free arc",
                commanded.0,
                commanded.1,
                verdict.closest_return_m,
                verdict.safe_arc_m
            );
        } else {
            tracing::info!(
                "guard: slowed to {:.0} % ({:.2} m/s, {:.2} rad/s): {:.2} m of free arc",
                100.0 * s,
                commanded.0,
                commanded.1,
                verdict.safe_arc_m
            );
        }
    }
    guard.last = Some(GuardFrame {
        time_s: now_s,
        commanded,
        guarded,
        fraction: s,
        guard_radius_m: params.guard_radius_m(),
        reach_m: params.reach_m(guarded),
    });
}
