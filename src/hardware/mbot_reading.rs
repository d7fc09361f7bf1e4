//! What botlab takes from the MBot control board, in one vocabulary for both firmware
//! generations: each codec ([`super::mbot_serial`], [`super::mbot_serial_current`]) turns its
//! own messages and units into a [`BoardReading`], so that the link keeps one set of
//! bookkeeping for whichever board it talks to.

/// Encoder counts as the board sent them (raw: before the configured polarity).
/// Current generation: slot 0 is left, slot 1 right.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EncoderReading {
    /// Board clock plus sync offset, us.
    pub utime_us: u64,
    pub left_ticks: i64,
    pub right_ticks: i64,
    /// Counts since the board's previous tick.
    pub left_delta: i32,
    pub right_delta: i32,
}

/// The IMU value botlab uses.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ImuReading {
    pub utime_us: u64,
    /// Yaw rate, rad/s, counter-clockwise positive (W23 sends deg/s: converted).
    pub gyro_z_rad_s: f32,
}

/// The board's own odometry (for display only).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct OdometryReading {
    pub x_m: f32,
    pub y_m: f32,
    pub theta_rad: f32,
}

/// A board message botlab uses, whichever generation sent it (the others, such as commands
/// echoed or the current board's analog inputs, have none).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BoardReading {
    Encoders(EncoderReading),
    Imu(ImuReading),
    Odometry(OdometryReading),
}
