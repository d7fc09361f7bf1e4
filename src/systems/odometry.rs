//! Estimate stage: wheel odometry and gyrodometry from the encoder and gyro components.

use crate::algorithms::odometry::{gyrodometry_step, wheel_odometry_step};
use crate::components::*;
use crate::config::{ControlConfig, RobotConfig};
use bevy_ecs::prelude::*;

/// Odometry bookkeeping between readings.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub struct OdometryState {
    last: Option<(i64, i64, f64)>,
    last_sequence: u64,
    /// Gyro bias learned while standing still, rad/s.
    pub gyro_bias_rad_s: f64,
    /// Steps in which the gyro's heading was used.
    pub gyro_steps: u64,
}

impl OdometryState {
    /// Take the next encoder reading as a new reference (the counters may have restarted).
    pub fn forget_reference(&mut self) {
        self.last = None;
    }
}

/// Integrate every new encoder reading into `WheelOdometryPose` and `OdometryPose`.
/// Runs in `Estimate`, before any estimator.
pub fn odometry_system(
    robot: Res<RobotConfig>,
    control: Res<ControlConfig>,
    mut query: Query<
        (
            &WheelEncoders,
            &Imu,
            &VelocityCommand,
            &mut OdometryState,
            &mut WheelOdometryPose,
            &mut OdometryPose,
        ),
        With<Robot>,
    >,
) {
    let metres_per_count = robot
        .geometry()
        .metres_per_count(robot.encoder_counts_per_revolution);
    for (encoders, imu, command, mut state, mut wheel_pose, mut pose) in &mut query {
        if encoders.sequence == state.last_sequence {
            continue;
        }
        state.last_sequence = encoders.sequence;
        let left = encoders.left_ticks * i64::from(robot.left_encoder_polarity);
        let right = encoders.right_ticks * i64::from(robot.right_encoder_polarity);
        let Some((last_left, last_right, last_time)) =
            state.last.replace((left, right, encoders.time_s))
        else {
            continue; // first reading: the reference point
        };
        let (dl_counts, dr_counts) = (left - last_left, right - last_right);
        let dt = (encoders.time_s - last_time).max(0.0);
        let standing_still = dl_counts == 0
            && dr_counts == 0
            && command.linear_m_s == 0.0
            && command.angular_rad_s == 0.0;
        if standing_still && imu.sequence > 0 {
            state.gyro_bias_rad_s +=
                control.gyro_bias_learning_rate * (imu.gyro_z_rad_s - state.gyro_bias_rad_s);
        }
        let dl = dl_counts as f64 * metres_per_count;
        let dr = dr_counts as f64 * metres_per_count;
        wheel_pose.0 = wheel_odometry_step(wheel_pose.0, dl, dr, robot.track_width_m);
        let gyro_dtheta = if imu.sequence > 0 {
            (imu.gyro_z_rad_s - state.gyro_bias_rad_s) * dt
        } else {
            f64::NAN
        };
        let (next, source) = gyrodometry_step(
            pose.0,
            dl,
            dr,
            robot.track_width_m,
            gyro_dtheta,
            control.gyrodometry_threshold_rad,
        );
        if source == crate::algorithms::odometry::HeadingSource::Gyro {
            state.gyro_steps += 1;
        }
        pose.0 = next;
    }
}
