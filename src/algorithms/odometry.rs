//! Wheel odometry and gyrodometry (Borenstein & Feng, 1996).

use crate::geometry::{Pose2, wrap_angle};

/// Advance `pose` by the wheel travel since the last step, using the midpoint heading.
pub fn wheel_odometry_step(pose: Pose2, left_m: f64, right_m: f64, track_width_m: f64) -> Pose2 {
    let distance = 0.5 * (left_m + right_m);
    let dtheta = (right_m - left_m) / track_width_m;
    advance(pose, distance, dtheta)
}

/// Which heading source a gyrodometry step used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HeadingSource {
    /// The wheels agreed with the gyro within the threshold.
    Wheels,
    /// The wheels disagreed (slip, bump): the gyro's heading change was used.
    Gyro,
}

/// Gyrodometry: translate with the wheels, but take the gyro's heading change whenever the two
/// disagree by more than `threshold_rad` in this step (wheel slip shows up as disagreement).
pub fn gyrodometry_step(
    pose: Pose2,
    left_m: f64,
    right_m: f64,
    track_width_m: f64,
    gyro_dtheta_rad: f64,
    threshold_rad: f64,
) -> (Pose2, HeadingSource) {
    let distance = 0.5 * (left_m + right_m);
    let wheel_dtheta = (right_m - left_m) / track_width_m;
    if gyro_dtheta_rad.is_finite() && (gyro_dtheta_rad - wheel_dtheta).abs() > threshold_rad {
        (
            advance(pose, distance, gyro_dtheta_rad),
            HeadingSource::Gyro,
        )
    } else {
        (advance(pose, distance, wheel_dtheta), HeadingSource::Wheels)
    }
}

fn advance(pose: Pose2, distance_m: f64, dtheta_rad: f64) -> Pose2 {
    let mid = pose.theta_rad + 0.5 * dtheta_rad;
    Pose2 {
        x_m: pose.x_m + distance_m * mid.cos(),
        y_m: pose.y_m + distance_m * mid.sin(),
        theta_rad: wrap_angle(pose.theta_rad + dtheta_rad),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    const TRACK: f64 = 0.15572;

    #[test]
    fn straight_line() {
        let p = wheel_odometry_step(Pose2::default(), 0.1, 0.1, TRACK);
        assert!((p.x_m - 0.1).abs() < 1e-12 && p.y_m.abs() < 1e-12 && p.theta_rad == 0.0);
    }

    #[test]
    fn spin_in_place_quarter_turn() {
        let arc = 0.25 * PI * TRACK; // each wheel travels a quarter of the track circle
        let p = wheel_odometry_step(Pose2::default(), -0.5 * arc, 0.5 * arc, TRACK);
        assert!((p.theta_rad - PI / 4.0).abs() < 1e-12);
        assert!(p.x_m.abs() < 1e-12 && p.y_m.abs() < 1e-12);
    }

    #[test]
    fn many_small_steps_on_a_circle_close_the_loop() {
        // Drive a full circle of radius 0.5 m in 1000 steps: must return to the start.
        let radius = 0.5;
        let steps = 1000;
        let dtheta = 2.0 * PI / steps as f64;
        let left = (radius - TRACK / 2.0) * dtheta;
        let right = (radius + TRACK / 2.0) * dtheta;
        let mut p = Pose2::default();
        for _ in 0..steps {
            p = wheel_odometry_step(p, left, right, TRACK);
        }
        assert!(p.distance_to(&Pose2::default()) < 1e-9, "{p:?}");
        assert!(p.theta_rad.abs() < 1e-9);
    }

    #[test]
    fn gyro_overrides_when_wheels_slip() {
        // Left wheel slipped: the wheels claim a turn the gyro did not see.
        let (p, source) = gyrodometry_step(Pose2::default(), 0.0, 0.01, TRACK, 0.0, 0.001);
        assert_eq!(source, HeadingSource::Gyro);
        assert_eq!(p.theta_rad, 0.0);
        let (p, source) = gyrodometry_step(Pose2::default(), 0.01, 0.01, TRACK, 0.0005, 0.001);
        assert_eq!(source, HeadingSource::Wheels);
        assert_eq!(p.theta_rad, 0.0);
    }

    #[test]
    fn non_finite_gyro_falls_back_to_wheels() {
        let (_, source) = gyrodometry_step(Pose2::default(), 0.0, 0.01, TRACK, f64::NAN, 0.001);
        assert_eq!(source, HeadingSource::Wheels);
    }
}
