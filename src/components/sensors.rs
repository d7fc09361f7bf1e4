use bevy_ecs::prelude::Component;

/// Cumulative wheel encoder counts, as the control board reports them (polarity not yet
/// applied).
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub struct WheelEncoders {
    /// Left wheel, counts.
    pub left_ticks: i64,
    /// Right wheel, counts.
    pub right_ticks: i64,
    /// Time of the reading on the schedule clock, s.
    pub time_s: f64,
    /// Increments with every new reading (0: none yet).
    pub sequence: u64,
}

/// Inertial measurement: the z-axis gyro is what odometry uses.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub struct Imu {
    /// Turn rate about z, rad/s, CCW positive.
    pub gyro_z_rad_s: f64,
    /// Time of the reading, s.
    pub time_s: f64,
    /// Increments with every new reading (0: none yet).
    pub sequence: u64,
}

/// One lidar revolution in the robot frame. Beam i has `angles_rad[i]` (CCW from the
/// robot's nose), `ranges_m[i]` (<= 0: no return) and `times_s[i]`, its own acquisition time:
/// a moving robot's scan is skewed, and consumers that care can undo it.
#[derive(Component, Clone, Debug, Default, PartialEq)]
pub struct LidarScan {
    /// Range per beam, m; 0 means no return.
    pub ranges_m: Vec<f32>,
    /// Beam angle in the robot frame, rad, CCW.
    pub angles_rad: Vec<f32>,
    /// Acquisition time per beam on the schedule clock, s.
    pub times_s: Vec<f64>,
    /// Increments with every completed revolution (0: none yet).
    pub sequence: u64,
}

impl LidarScan {
    /// Number of beams.
    pub fn len(&self) -> usize {
        self.ranges_m.len()
    }

    /// No beams.
    pub fn is_empty(&self) -> bool {
        self.ranges_m.is_empty()
    }
}
