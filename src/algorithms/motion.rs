//! Point-to-point motion (rotate, translate, rotate) and acceleration limits.

use super::pid::{Pid, PidGains};
use crate::geometry::{Pose2, wrap_angle};
use serde::{Deserialize, Serialize};

/// Speed and acceleration bounds on the body velocity command.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VelocityLimits {
    /// |forward speed|, m/s.
    pub max_linear_m_s: f64,
    /// |turn rate|, rad/s.
    pub max_angular_rad_s: f64,
    /// |forward acceleration|, m/s^2.
    pub max_linear_accel_m_s2: f64,
    /// |angular acceleration|, rad/s^2.
    pub max_angular_accel_rad_s2: f64,
}

/// Clamp `desired` (m/s, rad/s) to the speed limits and to what the accelerations allow
/// from `previous` over `dt_s`.
pub fn limit_velocity(
    previous: (f64, f64),
    desired: (f64, f64),
    limits: &VelocityLimits,
    dt_s: f64,
) -> (f64, f64) {
    let clamp_step = |prev: f64, want: f64, max: f64, accel: f64| {
        let want = if want.is_finite() {
            want.clamp(-max, max)
        } else {
            0.0
        };
        let step = accel * dt_s;
        want.clamp(prev - step, prev + step)
    };
    (
        clamp_step(
            previous.0,
            desired.0,
            limits.max_linear_m_s,
            limits.max_linear_accel_m_s2,
        ),
        clamp_step(
            previous.1,
            desired.1,
            limits.max_angular_rad_s,
            limits.max_angular_accel_rad_s2,
        ),
    )
}

/// Tolerances of the rotate-translate-rotate controller.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RtrParams {
    /// A rotation is done within this heading error, rad.
    pub heading_tolerance_rad: f64,
    /// A translation is done within this along-track distance, m.
    pub position_tolerance_m: f64,
    /// Closer than this to the target, hold the segment heading instead of aiming at the point, m.
    pub aim_hold_distance_m: f64,
    /// Braking deceleration onto the target point, m/s^2: the forward speed is at least
    /// `sqrt(2 * braking_decel_m_s2 * d)` for the distance `d` left, the quickest approach
    /// that can still stop on the point. A proportional law alone decays exponentially and
    /// creeps through the last centimetres (2.5 s from 0.2 m to 5 mm at kp 1.5, at every
    /// corner of a planned path). 0: the PID alone.
    #[serde(default)]
    pub braking_decel_m_s2: f64,
    /// The same for the turns in place, rad/s^2: the turn rate is at least
    /// `sqrt(2 * braking_decel_rad_s2 * |error|)`. 0: the PID alone.
    #[serde(default)]
    pub braking_decel_rad_s2: f64,
}

/// The PID's output, raised to the braking curve `sqrt(2 * decel * (|error| - tolerance))`
/// when that is faster in the same direction. The curve reaches zero at the tolerance, so
/// the robot arrives at the PID's own slow speed there rather than overshooting by what the
/// wheels' lag carries on (the curve never reverses or exceeds what braking allows).
fn at_least_braking_curve(pid_output: f64, error: f64, decel: f64, tolerance: f64) -> f64 {
    if decel <= 0.0 || pid_output * error < 0.0 {
        return pid_output;
    }
    let braking = (2.0 * decel * (error.abs() - tolerance).max(0.0))
        .sqrt()
        .copysign(error);
    if braking.abs() > pid_output.abs() {
        braking
    } else {
        pid_output
    }
}

/// Where the rotate-translate-rotate controller is.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum RtrPhase {
    /// Turning in place to face the target.
    #[default]
    Rotate,
    /// Driving to the target.
    Translate,
    /// Turning in place to the target heading.
    FinalRotate,
    /// Arrived.
    Done,
}

/// One straight move of the fork, in under a crate or out again: along the line through the
/// start heading `line_heading_rad`, ahead when `forward` or backwards, to `target`'s foot on
/// that line, without turning in place. Ahead it steers at the target (a crate's face
/// measured a little to one side is met square enough; the fork takes a skew); backwards it
/// steers its back at the target. Within 3 cm it holds the line's heading. The speed is at
/// most `speed_m_s`, slowing down over the last few centimetres (1/s gain). None once the
/// target's foot is within `tolerance_m` (or behind the robot's direction of travel).
pub fn fork_move_command(
    pose: &Pose2,
    target: (f64, f64),
    line_heading_rad: f64,
    forward: bool,
    speed_m_s: f64,
    tolerance_m: f64,
) -> Option<(f64, f64)> {
    const TURN_GAIN_PER_S: f64 = 2.0;
    const MAX_TURN_RAD_S: f64 = 0.6;
    const HOLD_WITHIN_M: f64 = 0.03;
    const MIN_SPEED_M_S: f64 = 0.01;
    let (dx, dy) = (target.0 - pose.x_m, target.1 - pose.y_m);
    let (s, c) = line_heading_rad.sin_cos();
    let sign = if forward { 1.0 } else { -1.0 };
    let to_go = sign * (dx * c + dy * s);
    if !to_go.is_finite() || to_go <= tolerance_m {
        return None;
    }
    let aim = if dx.hypot(dy) > HOLD_WITHIN_M {
        if forward {
            dy.atan2(dx)
        } else {
            wrap_angle(dy.atan2(dx) + std::f64::consts::PI)
        }
    } else {
        line_heading_rad
    };
    let w =
        (TURN_GAIN_PER_S * wrap_angle(aim - pose.theta_rad)).clamp(-MAX_TURN_RAD_S, MAX_TURN_RAD_S);
    let v = (2.0 * to_go).clamp(MIN_SPEED_M_S, speed_m_s.max(MIN_SPEED_M_S));
    Some((sign * v, w))
}

/// A point-to-point move: turn to face the target, drive straight to it, turn to its heading.
#[derive(Clone, Debug, Default)]
pub struct RotateTranslateRotate {
    phase: RtrPhase,
    translation: Pid,
    rotation: Pid,
    segment_heading_rad: f64,
}

impl RotateTranslateRotate {
    /// Current phase.
    pub fn phase(&self) -> RtrPhase {
        self.phase
    }

    /// Start over (for a new target).
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// One control step toward `(target_x, target_y)` with optional final heading.
    /// Returns the desired body velocity (m/s, rad/s), before acceleration limits.
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &mut self,
        pose: &Pose2,
        target: (f64, f64),
        target_heading_rad: Option<f64>,
        translation_gains: &PidGains,
        rotation_gains: &PidGains,
        params: &RtrParams,
        dt_s: f64,
    ) -> (f64, f64) {
        let (dx, dy) = (target.0 - pose.x_m, target.1 - pose.y_m);
        let distance = dx.hypot(dy);
        if self.phase == RtrPhase::Rotate {
            if distance <= params.position_tolerance_m {
                self.enter(RtrPhase::FinalRotate);
            } else {
                let error = wrap_angle(dy.atan2(dx) - pose.theta_rad);
                if error.abs() <= params.heading_tolerance_rad {
                    self.segment_heading_rad = dy.atan2(dx);
                    self.enter(RtrPhase::Translate);
                } else {
                    let w = self.rotation.update(rotation_gains, error, dt_s);
                    return (
                        0.0,
                        at_least_braking_curve(
                            w,
                            error,
                            params.braking_decel_rad_s2,
                            params.heading_tolerance_rad,
                        ),
                    );
                }
            }
        }
        if self.phase == RtrPhase::Translate {
            let (s, c) = self.segment_heading_rad.sin_cos();
            let along = dx * c + dy * s;
            if along <= params.position_tolerance_m {
                self.enter(RtrPhase::FinalRotate);
            } else {
                let aim = if distance > params.aim_hold_distance_m {
                    dy.atan2(dx)
                } else {
                    self.segment_heading_rad
                };
                let heading_error = wrap_angle(aim - pose.theta_rad);
                let v = self.translation.update(translation_gains, along, dt_s);
                let v = at_least_braking_curve(
                    v,
                    along,
                    params.braking_decel_m_s2,
                    params.position_tolerance_m,
                )
                .max(0.0);
                let w = self.rotation.update(rotation_gains, heading_error, dt_s);
                return (v, w);
            }
        }
        if self.phase == RtrPhase::FinalRotate {
            match target_heading_rad {
                Some(heading) => {
                    let error = wrap_angle(heading - pose.theta_rad);
                    if error.abs() <= params.heading_tolerance_rad {
                        self.enter(RtrPhase::Done);
                    } else {
                        let w = self.rotation.update(rotation_gains, error, dt_s);
                        return (
                            0.0,
                            at_least_braking_curve(
                                w,
                                error,
                                params.braking_decel_rad_s2,
                                params.heading_tolerance_rad,
                            ),
                        );
                    }
                }
                None => self.enter(RtrPhase::Done),
            }
        }
        (0.0, 0.0)
    }

    fn enter(&mut self, phase: RtrPhase) {
        self.phase = phase;
        self.translation.reset();
        self.rotation.reset();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: VelocityLimits = VelocityLimits {
        max_linear_m_s: 0.3,
        max_angular_rad_s: 2.0,
        max_linear_accel_m_s2: 1.0,
        max_angular_accel_rad_s2: 5.0,
    };

    #[test]
    fn acceleration_is_limited_per_step() {
        let (v, w) = limit_velocity((0.0, 0.0), (1.0, -3.0), &LIMITS, 0.02);
        assert!((v - 0.02).abs() < 1e-12 && (w + 0.1).abs() < 1e-12);
        let (v, _) = limit_velocity((0.29, 0.0), (1.0, 0.0), &LIMITS, 0.02);
        assert!((v - 0.3).abs() < 1e-12, "speed cap");
        let (v, w) = limit_velocity((0.1, 0.0), (f64::NAN, f64::NAN), &LIMITS, 0.02);
        assert!(
            (v - 0.08).abs() < 1e-12 && w == 0.0,
            "NaN means stop, gently"
        );
    }

    /// Integrate the unicycle under the controller and return the final pose.
    fn drive(start: Pose2, target: (f64, f64), heading: Option<f64>) -> (Pose2, usize) {
        drive_with(start, target, heading, &PID_ONLY)
    }

    const PID_ONLY: RtrParams = RtrParams {
        heading_tolerance_rad: 0.01,
        position_tolerance_m: 0.005,
        aim_hold_distance_m: 0.05,
        braking_decel_m_s2: 0.0,
        braking_decel_rad_s2: 0.0,
    };

    fn drive_with(
        start: Pose2,
        target: (f64, f64),
        heading: Option<f64>,
        params: &RtrParams,
    ) -> (Pose2, usize) {
        let mut rtr = RotateTranslateRotate::default();
        let (mut pose, dt) = (start, 0.02);
        let mut command = (0.0, 0.0);
        for step in 0..5000 {
            let desired = rtr.update(
                &pose,
                target,
                heading,
                &PidGains::new(1.5, 0.0, 0.0),
                &PidGains::new(3.0, 0.0, 0.0),
                params,
                dt,
            );
            if rtr.phase() == RtrPhase::Done {
                return (pose, step);
            }
            command = limit_velocity(command, desired, &LIMITS, dt);
            let mid = pose.theta_rad + 0.5 * command.1 * dt;
            pose = Pose2::new(
                pose.x_m + command.0 * dt * mid.cos(),
                pose.y_m + command.0 * dt * mid.sin(),
                pose.theta_rad + command.1 * dt,
            );
        }
        panic!("controller did not finish: {pose:?}");
    }

    #[test]
    fn reaches_a_point_behind_and_turns_to_the_final_heading() {
        let (pose, _) = drive(Pose2::new(0.0, 0.0, 0.0), (-1.0, 0.5), Some(1.0));
        assert!(
            pose.distance_to(&Pose2::new(-1.0, 0.5, 0.0)) < 0.02,
            "{pose:?}"
        );
        assert!((pose.theta_rad - 1.0).abs() < 0.02);
    }

    #[test]
    fn already_there_only_rotates() {
        let (pose, _) = drive(Pose2::new(1.0, 1.0, 0.0), (1.0, 1.0), Some(-2.0));
        assert!(pose.distance_to(&Pose2::new(1.0, 1.0, 0.0)) < 1e-9);
        assert!((pose.theta_rad + 2.0).abs() < 0.02);
    }

    #[test]
    fn the_braking_curves_arrive_as_precisely_and_sooner() {
        // Half of LIMITS' accelerations: a curve the acceleration limit can always follow.
        let braking = RtrParams {
            braking_decel_m_s2: 0.5,
            braking_decel_rad_s2: 2.5,
            ..PID_ONLY
        };
        for (start, target, heading) in [
            (Pose2::new(0.0, 0.0, 0.0), (0.5, 0.0), Some(1.57)),
            (Pose2::new(0.0, 0.0, 0.0), (-1.0, 0.5), Some(1.0)),
            (Pose2::new(0.2, -0.3, 2.0), (0.2, 0.2), None),
        ] {
            let (pid_pose, pid_steps) = drive_with(start, target, heading, &PID_ONLY);
            let (pose, steps) = drive_with(start, target, heading, &braking);
            let goal = Pose2::new(target.0, target.1, 0.0);
            assert!(pose.distance_to(&goal) < 0.01, "{pose:?}");
            if let Some(h) = heading {
                assert!(wrap_angle(pose.theta_rad - h).abs() < 0.02, "{pose:?}");
            }
            assert!(pid_pose.distance_to(&goal) < 0.01);
            // At least a second sooner: the proportional law's exponential tails are gone.
            assert!(steps + 50 <= pid_steps, "{steps} against {pid_steps} steps");
        }
    }
    #[test]
    fn a_fork_move_drives_straight_in_and_back_out_without_turning_in_place() {
        // Ahead 0.15 m to a point 1 cm left of the line: it drives, steering a little left.
        let start = Pose2::new(0.0, 0.0, 0.0);
        let (v, w) =
            fork_move_command(&start, (0.15, 0.01), 0.0, true, 0.06, 0.004).expect("to go");
        assert!((v - 0.06).abs() < 1e-12 && w > 0.0 && w < 0.2, "{v} {w}");
        // Simulate it: it ends within the tolerance, the heading never far from the line.
        let mut pose = start;
        let dt = 0.02;
        let mut ticks = 0;
        while let Some((v, w)) = fork_move_command(&pose, (0.15, 0.01), 0.0, true, 0.06, 0.004) {
            pose = Pose2::new(
                pose.x_m + v * dt * pose.theta_rad.cos(),
                pose.y_m + v * dt * pose.theta_rad.sin(),
                pose.theta_rad + w * dt,
            );
            assert!(pose.theta_rad.abs() < 0.2);
            ticks += 1;
            assert!(ticks < 1000, "never arrives");
        }
        assert!((pose.x_m - 0.15).abs() <= 0.005, "{pose:?}");
        assert!((pose.y_m - 0.01).abs() < 0.006, "{pose:?}");
        // Back out to the start: negative speed, ends there.
        let back = fork_move_command(&pose, (0.0, 0.0), 0.0, false, 0.06, 0.004).expect("to go");
        assert!(back.0 < 0.0);
        let mut ticks = 0;
        while let Some((v, w)) = fork_move_command(&pose, (0.0, 0.0), 0.0, false, 0.06, 0.004) {
            pose = Pose2::new(
                pose.x_m + v * dt * pose.theta_rad.cos(),
                pose.y_m + v * dt * pose.theta_rad.sin(),
                pose.theta_rad + w * dt,
            );
            ticks += 1;
            assert!(ticks < 1000, "never arrives");
        }
        assert!(pose.x_m.abs() <= 0.005 && pose.y_m.abs() < 0.01, "{pose:?}");
        // A target behind a forward move, or a bad number: nothing to do.
        assert_eq!(
            fork_move_command(&start, (-0.1, 0.0), 0.0, true, 0.06, 0.004),
            None
        );
        assert_eq!(
            fork_move_command(&start, (f64::NAN, 0.0), 0.0, true, 0.06, 0.004),
            None
        );
    }
}
