//! `robot.ron`: the robot's nominal geometry, encoders and lidar mount.

use crate::algorithms::forklift::ForkliftParams;
use crate::algorithms::kinematics::DiffDriveGeometry;
use crate::config::{Checker, ConfigFile};
use bevy_ecs::prelude::Resource;
use serde::{Deserialize, Serialize};

/// Where the lidar sits on the robot.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LidarMount {
    /// Forward offset from the wheel axle centre, m.
    pub x_m: f64,
    /// Left offset, m.
    pub y_m: f64,
    /// Direction of the lidar's 0 degree mark in the robot frame, rad (CCW).
    pub yaw_rad: f64,
}

/// `robot.ron`: geometry and sensors of the robot (default: MBot Classic).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Resource)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// Wheel radius, m.
    pub wheel_radius_m: f64,
    /// Distance between the wheels, m.
    pub track_width_m: f64,
    /// Encoder resolution and sign per control-board firmware generation: the hardware plugin
    /// takes the section of the board it detects (and turns its counts into the core's
    /// forward-positive ones); the simulator models a `current` board's resolution.
    pub encoders: BoardEncoders,
    /// Radius of the robot's footprint, m.
    pub robot_radius_m: f64,
    /// Control board loop rate, Hz (the schedule's tick rate).
    pub control_rate_hz: f64,
    /// Lidar mounting pose.
    pub lidar_mount: LidarMount,
    /// Forklift servo positions, timeout and overload limit.
    #[serde(default)]
    pub forklift: ForkliftParams,
    /// The fork's tines as the missions plan with them (the simulator has its own, true,
    /// copy in `sim.ron`).
    #[serde(default)]
    pub fork: ForkGeometry,
}

/// The fork's tines, ahead of the robot's centre: where a crate's near face must be for the
/// fork to lift it, how high it lifts, and what the collision guard lets come close while
/// the fork moves in under a crate or out again.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ForkGeometry {
    /// Where the tines begin, ahead of the robot's centre, m.
    pub tines_start_m: f64,
    /// How far past the tines' start a crate's near face may lie and be lifted, m.
    pub reach_m: f64,
    /// Width of the tines, m: a crate's near face must be centred within half of it.
    pub width_m: f64,
    /// The tines' height when raised, m.
    pub lift_height_m: f64,
    /// While the fork moves in or out, the guard lets returns in the box this long ahead of
    /// the robot's centre and this wide either side of its axis come as close as they are
    /// (the crate the fork meets), m.
    pub guard_box_length_m: f64,
    /// See `guard_box_length_m`.
    pub guard_box_half_width_m: f64,
}

impl Default for ForkGeometry {
    /// The MBot's fork, for a `robot.ron` written before the warehouse mission.
    fn default() -> Self {
        Self {
            tines_start_m: 0.09,
            reach_m: 0.05,
            width_m: 0.10,
            lift_height_m: 0.15,
            guard_box_length_m: 0.32,
            guard_box_half_width_m: 0.09,
        }
    }
}

impl RobotConfig {
    /// The drive geometry.
    pub fn geometry(&self) -> DiffDriveGeometry {
        DiffDriveGeometry {
            wheel_radius_m: self.wheel_radius_m,
            track_width_m: self.track_width_m,
        }
    }

    /// One control period, s.
    pub fn control_period_s(&self) -> f64 {
        1.0 / self.control_rate_hz
    }
}

/// One board generation's encoders.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderSpec {
    /// Counts per wheel revolution (gear ratio x counts per motor revolution).
    pub counts_per_revolution: f64,
    /// +1 or -1: the sign that makes the left count grow when driving forward.
    pub left_polarity: i8,
    /// +1 or -1 for the right encoder.
    pub right_polarity: i8,
}

/// `robot.ron` `encoders`: one section per firmware generation (data only: the hardware
/// plugin's `BoardGeneration::encoder` picks the section of the board it found).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardEncoders {
    /// ROB550 W23 firmware.
    pub w23: EncoderSpec,
    /// Current mbot_firmware.
    pub current: EncoderSpec,
}

impl BoardEncoders {
    /// The sections' names, as `robot.ron` and recordings spell them.
    pub const SECTIONS: [&'static str; 2] = ["w23", "current"];

    /// The section named `name` in `robot.ron` (`w23`, `current`): how a recording that
    /// names its board by its section reads that board's counts.
    pub fn named(&self, name: &str) -> Option<&EncoderSpec> {
        match name {
            "w23" => Some(&self.w23),
            "current" => Some(&self.current),
            _ => None,
        }
    }
}

impl EncoderSpec {
    /// Encoder counts as the board reports them, turned so that forward counts up.
    pub fn signed_ticks(&self, left_ticks: i64, right_ticks: i64) -> (i64, i64) {
        (
            left_ticks.saturating_mul(i64::from(self.left_polarity)),
            right_ticks.saturating_mul(i64::from(self.right_polarity)),
        )
    }

    /// Wheel rotation per encoder count, rad.
    pub fn rad_per_count(&self) -> f64 {
        std::f64::consts::TAU / self.counts_per_revolution
    }

    /// Mean wheel speeds (rad/s, forward positive) between two raw encoder readings `dt_s`
    /// apart.
    pub fn wheel_speeds_rad_s(
        &self,
        before: (i64, i64),
        after: (i64, i64),
        dt_s: f64,
    ) -> (f64, f64) {
        let (l0, r0) = self.signed_ticks(before.0, before.1);
        let (l1, r1) = self.signed_ticks(after.0, after.1);
        let per_count = self.rad_per_count() / dt_s;
        (
            l1.wrapping_sub(l0) as f64 * per_count,
            r1.wrapping_sub(r0) as f64 * per_count,
        )
    }

    fn check(&self, c: &mut Checker, section: &str) {
        c.range(
            &format!("{section}.counts_per_revolution"),
            self.counts_per_revolution,
            1.0,
            1e7,
        );
        c.require(
            &format!("{section}.left_polarity"),
            matches!(self.left_polarity, -1 | 1),
            "must be 1 or -1",
        );
        c.require(
            &format!("{section}.right_polarity"),
            matches!(self.right_polarity, -1 | 1),
            "must be 1 or -1",
        );
    }
}

impl ConfigFile for RobotConfig {
    const FILE_NAME: &'static str = "robot.ron";
    const DEFAULT_TEXT: &'static str = include_str!("../../../assets/config/robot.ron");
    // The clock, the link threads and the odometry reference are built from these.
    const RESTART_ONLY: &'static [&'static str] = &["control_rate_hz", "encoders", "lidar_mount"];
    fn check(&self, c: &mut Checker) {
        c.range("wheel_radius_m", self.wheel_radius_m, 0.005, 0.5);
        c.range("track_width_m", self.track_width_m, 0.02, 2.0);
        self.encoders.w23.check(c, "encoders.w23");
        self.encoders.current.check(c, "encoders.current");
        c.range("robot_radius_m", self.robot_radius_m, 0.01, 2.0);
        c.range("control_rate_hz", self.control_rate_hz, 1.0, 2000.0);
        c.range("lidar_mount.x_m", self.lidar_mount.x_m, -1.0, 1.0);
        c.range("lidar_mount.y_m", self.lidar_mount.y_m, -1.0, 1.0);
        c.range("lidar_mount.yaw_rad", self.lidar_mount.yaw_rad, -7.0, 7.0);
        let f = &self.fork;
        c.range("fork.tines_start_m", f.tines_start_m, 0.0, 1.0);
        c.range("fork.reach_m", f.reach_m, 0.001, 0.5);
        c.range("fork.width_m", f.width_m, 0.001, 1.0);
        c.range("fork.lift_height_m", f.lift_height_m, 0.001, 1.0);
        c.range("fork.guard_box_length_m", f.guard_box_length_m, 0.0, 1.0);
        c.range(
            "fork.guard_box_half_width_m",
            f.guard_box_half_width_m,
            0.0,
            0.5,
        );
        if let Err((field, message)) = self.forklift.check() {
            c.require(&format!("forklift.{field}"), false, &message);
        }
    }
}
