//! `sim.ron`: the simulated robot's true geometry, motors, gyro and lidar.

use super::robot::LidarMount;
use crate::algorithms::least_squares::LinearFit;
use crate::config::{Checker, ConfigFile};
use bevy_ecs::prelude::Resource;
use serde::{Deserialize, Serialize};

/// A simulated DC motor with gearbox, as seen from the duty command.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorModel {
    /// Steady state forward: `duty = slope * speed_rad_s + intercept`.
    pub forward: LinearFit,
    /// Steady state reverse (negative speeds and duties).
    pub reverse: LinearFit,
    /// |duty| at or below this does not move the wheel at all.
    pub deadband_duty: f64,
    /// First-order lag of the wheel speed, s.
    pub time_constant_s: f64,
    /// No-load top speed, rad/s.
    pub max_speed_rad_s: f64,
}

/// Simulated gyro (z axis).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GyroModel {
    /// Constant bias, rad/s.
    pub bias_rad_s: f64,
    /// White noise per sample, rad/s (1 sigma).
    pub noise_std_rad_s: f64,
}

/// Simulated RPLidar.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LidarModel {
    /// Revolutions per second.
    pub rotation_rate_hz: f64,
    /// Beams per revolution.
    pub beams_per_revolution: u32,
    /// Range noise, m (1 sigma).
    pub range_noise_std_m: f64,
    /// Probability that a beam returns nothing.
    pub dropout_probability: f64,
    /// Longest range, m.
    pub max_range_m: f64,
    /// Shortest range, m.
    pub min_range_m: f64,
}

/// The simulated fork's tines and what a crate weighs on them (see `src/sim/crates.rs`).
/// A crate whose near face's middle lies in the box `tines_start_m..tines_start_m +
/// pickup_depth_m` ahead of the robot's centre and within `width_m / 2` of its axis, square
/// to the fork, while the fork is down, is lifted when the fork rises.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ForkModel {
    /// Where the tines begin, ahead of the robot's centre, m.
    pub tines_start_m: f64,
    /// How deep past the tines' start a crate's near face may lie and still be lifted, m.
    pub pickup_depth_m: f64,
    /// Width of the box the near face's middle must lie in, m.
    pub width_m: f64,
    /// The tines' height at robot.ron's `raised_position`, m (0 at `lowered_position`,
    /// linear between).
    pub lift_height_m: f64,
    /// What one crate adds to the servo's Present Load, per-mille of max torque.
    pub crate_load_permille: u16,
}

impl Default for ForkModel {
    /// The shipped `sim.ron`'s fork, for a `sim.ron` written before the fork was modelled.
    fn default() -> Self {
        Self {
            tines_start_m: 0.09,
            pickup_depth_m: 0.05,
            width_m: 0.10,
            lift_height_m: 0.15,
            crate_load_permille: 150,
        }
    }
}

/// The simulated robot's true geometry. It differs from the nominal `robot.ron` as a real
/// MBot's does (wheels a little unequal, the track not quite as measured, the lidar a few mm
/// off), so that odometry computed with the nominal values drifts.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrueGeometry {
    /// True left wheel radius, m.
    pub left_wheel_radius_m: f64,
    /// True right wheel radius, m.
    pub right_wheel_radius_m: f64,
    /// True distance between the wheels' contact points, m.
    pub track_width_m: f64,
    /// True lidar mounting pose.
    pub lidar_mount: LidarMount,
}

/// `sim.ron`: the simulated robot's physics and sensor noise.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Resource)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// Physics sub-steps per second.
    pub physics_rate_hz: f64,
    /// The simulated robot's wheels, track and lidar mount. The simulator uses these, never
    /// `robot.ron`'s geometry, for the physics and the lidar.
    pub true_geometry: TrueGeometry,
    /// Left drive motor.
    pub left_motor: MotorModel,
    /// Right drive motor.
    pub right_motor: MotorModel,
    /// Wheel slip: relative ground-speed noise per control period (1 sigma).
    pub slip_noise_std: f64,
    /// Gyro model.
    pub gyro: GyroModel,
    /// Lidar model.
    pub lidar: LidarModel,
    /// The fork's tines and the crates' weight on them.
    #[serde(default)]
    pub fork: ForkModel,
}

impl ConfigFile for SimConfig {
    const FILE_NAME: &'static str = "sim.ron";
    const DEFAULT_TEXT: &'static str = include_str!("../../../assets/config/sim.ron");
    fn check(&self, c: &mut Checker) {
        c.range("physics_rate_hz", self.physics_rate_hz, 50.0, 100_000.0);
        for (name, m) in [
            ("left_motor", &self.left_motor),
            ("right_motor", &self.right_motor),
        ] {
            c.range(
                &format!("{name}.forward.slope"),
                m.forward.slope,
                1e-4,
                10.0,
            );
            c.range(
                &format!("{name}.forward.intercept"),
                m.forward.intercept,
                0.0,
                0.9,
            );
            c.range(
                &format!("{name}.reverse.slope"),
                m.reverse.slope,
                1e-4,
                10.0,
            );
            c.range(
                &format!("{name}.reverse.intercept"),
                m.reverse.intercept,
                -0.9,
                0.0,
            );
            c.range(&format!("{name}.deadband_duty"), m.deadband_duty, 0.0, 0.9);
            c.range(
                &format!("{name}.time_constant_s"),
                m.time_constant_s,
                1e-4,
                5.0,
            );
            c.range(
                &format!("{name}.max_speed_rad_s"),
                m.max_speed_rad_s,
                0.1,
                1000.0,
            );
        }
        let g = &self.true_geometry;
        c.range(
            "true_geometry.left_wheel_radius_m",
            g.left_wheel_radius_m,
            0.005,
            0.5,
        );
        c.range(
            "true_geometry.right_wheel_radius_m",
            g.right_wheel_radius_m,
            0.005,
            0.5,
        );
        c.range("true_geometry.track_width_m", g.track_width_m, 0.02, 2.0);
        c.range(
            "true_geometry.lidar_mount.x_m",
            g.lidar_mount.x_m,
            -1.0,
            1.0,
        );
        c.range(
            "true_geometry.lidar_mount.y_m",
            g.lidar_mount.y_m,
            -1.0,
            1.0,
        );
        c.range(
            "true_geometry.lidar_mount.yaw_rad",
            g.lidar_mount.yaw_rad,
            -7.0,
            7.0,
        );
        c.range("slip_noise_std", self.slip_noise_std, 0.0, 1.0);
        c.range("gyro.bias_rad_s", self.gyro.bias_rad_s, -1.0, 1.0);
        c.range("gyro.noise_std_rad_s", self.gyro.noise_std_rad_s, 0.0, 1.0);
        c.range(
            "lidar.rotation_rate_hz",
            self.lidar.rotation_rate_hz,
            0.5,
            50.0,
        );
        c.range(
            "lidar.beams_per_revolution",
            f64::from(self.lidar.beams_per_revolution),
            8.0,
            10_000.0,
        );
        c.range(
            "lidar.range_noise_std_m",
            self.lidar.range_noise_std_m,
            0.0,
            1.0,
        );
        c.range(
            "lidar.dropout_probability",
            self.lidar.dropout_probability,
            0.0,
            1.0,
        );
        c.range("lidar.max_range_m", self.lidar.max_range_m, 0.1, 100.0);
        c.range(
            "lidar.min_range_m",
            self.lidar.min_range_m,
            0.0,
            self.lidar.max_range_m,
        );
        let f = &self.fork;
        c.range("fork.tines_start_m", f.tines_start_m, 0.0, 1.0);
        c.range("fork.pickup_depth_m", f.pickup_depth_m, 0.001, 0.5);
        c.range("fork.width_m", f.width_m, 0.01, 1.0);
        c.range("fork.lift_height_m", f.lift_height_m, 0.01, 1.0);
        c.range(
            "fork.crate_load_permille",
            f64::from(f.crate_load_permille),
            0.0,
            500.0,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fork_default_is_the_shipped_sim_ron() {
        let shipped = SimConfig::embedded().expect("embedded sim.ron");
        assert_eq!(shipped.fork, ForkModel::default());
    }
}
