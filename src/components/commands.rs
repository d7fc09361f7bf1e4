use bevy_ecs::prelude::Component;

/// Body velocity command: where the Pi-side stack ends. The control board (real or
/// simulated) turns it into wheel speeds.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub struct VelocityCommand {
    /// Forward speed, m/s.
    pub linear_m_s: f64,
    /// Turn rate, rad/s, CCW positive.
    pub angular_rad_s: f64,
    /// Schedule time the command was issued, s.
    pub time_s: f64,
}

/// Wheel speed targets of the control board's wheel loop.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub struct WheelSpeedCommand {
    /// Left wheel, rad/s.
    pub left_rad_s: f64,
    /// Right wheel, rad/s.
    pub right_rad_s: f64,
}

/// Motor duty cycles, -1..=1.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub struct MotorDuty {
    /// Left motor.
    pub left: f64,
    /// Right motor.
    pub right: f64,
}
