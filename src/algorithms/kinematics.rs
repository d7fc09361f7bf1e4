//! Differential-drive kinematics.

/// Wheel geometry of a differential-drive robot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DiffDriveGeometry {
    /// Wheel radius, metres.
    pub wheel_radius_m: f64,
    /// Distance between the wheel contact points, metres.
    pub track_width_m: f64,
}

/// Wheel angular speeds, rad/s, positive drives the robot forward.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WheelSpeeds {
    /// Left wheel, rad/s.
    pub left_rad_s: f64,
    /// Right wheel, rad/s.
    pub right_rad_s: f64,
}

impl DiffDriveGeometry {
    /// Body velocity (m/s forward, rad/s CCW) to wheel speeds.
    pub fn body_to_wheels(&self, linear_m_s: f64, angular_rad_s: f64) -> WheelSpeeds {
        let half_track = 0.5 * self.track_width_m;
        WheelSpeeds {
            left_rad_s: (linear_m_s - angular_rad_s * half_track) / self.wheel_radius_m,
            right_rad_s: (linear_m_s + angular_rad_s * half_track) / self.wheel_radius_m,
        }
    }

    /// Wheel speeds to body velocity (m/s, rad/s).
    pub fn wheels_to_body(&self, wheels: WheelSpeeds) -> (f64, f64) {
        let left = wheels.left_rad_s * self.wheel_radius_m;
        let right = wheels.right_rad_s * self.wheel_radius_m;
        (0.5 * (left + right), (right - left) / self.track_width_m)
    }

    /// Metres of travel per encoder count for `counts_per_revolution` counts per wheel turn.
    pub fn metres_per_count(&self, counts_per_revolution: f64) -> f64 {
        std::f64::consts::TAU * self.wheel_radius_m / counts_per_revolution
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MBOT: DiffDriveGeometry = DiffDriveGeometry {
        wheel_radius_m: 0.04185,
        track_width_m: 0.15572,
    };

    #[test]
    fn straight_and_spin_in_place() {
        let w = MBOT.body_to_wheels(0.25, 0.0);
        assert!((w.left_rad_s - 0.25 / 0.04185).abs() < 1e-12);
        assert_eq!(w.left_rad_s, w.right_rad_s);
        let spin = MBOT.body_to_wheels(0.0, 1.0);
        assert!((spin.left_rad_s + spin.right_rad_s).abs() < 1e-12);
        assert!(
            spin.right_rad_s > 0.0,
            "CCW turn drives the right wheel forward"
        );
    }

    #[test]
    fn inverse_kinematics_round_trips() {
        let (v, w) = MBOT.wheels_to_body(MBOT.body_to_wheels(0.3, -1.2));
        assert!((v - 0.3).abs() < 1e-12 && (w + 1.2).abs() < 1e-12);
    }

    #[test]
    fn mbot_classic_counts() {
        // 78:1 gearbox, 48-count encoder: 3744 counts per wheel revolution.
        let m = MBOT.metres_per_count(3744.0);
        assert!((m - 2.0 * std::f64::consts::PI * 0.04185 / 3744.0).abs() < 1e-15);
    }
}
