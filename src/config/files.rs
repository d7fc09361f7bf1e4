//! The configuration file types.

use super::{Checker, ConfigFile};
use crate::algorithms::forklift::ForkliftParams;
use crate::algorithms::kinematics::DiffDriveGeometry;
use crate::algorithms::least_squares::LinearFit;
use crate::algorithms::motion::{RtrParams, VelocityLimits};
use crate::algorithms::pid::PidGains;
use crate::algorithms::pure_pursuit::PurePursuitParams;
use crate::algorithms::wheel_control::{MotorCalibration, WheelCalibration, WheelLoopGains};
use crate::hardware::board::BoardGeneration;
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
    /// Encoder resolution and sign per control-board firmware generation: `botlab run`
    /// takes the section of the board it detects; the simulator models a `current` board.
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

    /// The encoders of a board of generation `board`.
    pub fn encoder(&self, board: BoardGeneration) -> &EncoderSpec {
        match board {
            BoardGeneration::W23 => &self.encoders.w23,
            BoardGeneration::Current => &self.encoders.current,
        }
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

/// `robot.ron` `encoders`: one section per firmware generation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardEncoders {
    /// ROB550 W23 firmware.
    pub w23: EncoderSpec,
    /// Current mbot_firmware.
    pub current: EncoderSpec,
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
    const DEFAULT_TEXT: &'static str = include_str!("../../assets/config/robot.ron");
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
        if let Err((field, message)) = self.forklift.check() {
            c.require(&format!("forklift.{field}"), false, &message);
        }
    }
}

/// `control.ron`: gains and limits of every controller. Hot-reloadable.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Resource)]
#[serde(deny_unknown_fields)]
pub struct ControlConfig {
    /// Wheel-speed loop (runs on the control board; simulated in `sim`).
    pub wheel: WheelLoopGains,
    /// PID on the distance to the target, (m/s) per m.
    pub translation_pid: PidGains,
    /// PID on the heading error, (rad/s) per rad.
    pub rotation_pid: PidGains,
    /// Velocity and acceleration limits of the body command.
    pub limits: VelocityLimits,
    /// Rotate-translate-rotate tolerances.
    pub rtr: RtrParams,
    /// Pure-pursuit tuning.
    pub pursuit: PurePursuitParams,
    /// Gyrodometry: use the gyro's heading change when it differs from the wheels' by more
    /// than this in one control period, rad.
    pub gyrodometry_threshold_rad: f64,
    /// Learning rate of the gyro bias estimate while the robot stands still (0..1 per tick).
    pub gyro_bias_learning_rate: f64,
    /// The mission waits this long at the start (the gyro bias is learned meanwhile), s.
    pub mission_start_delay_s: f64,
    /// Stop when the newest encoder data is older than this, s.
    pub sensor_timeout_s: f64,
}

impl ConfigFile for ControlConfig {
    const FILE_NAME: &'static str = "control.ron";
    const DEFAULT_TEXT: &'static str = include_str!("../../assets/config/control.ron");
    fn check(&self, c: &mut Checker) {
        check_pid(c, "wheel.pid", &self.wheel.pid);
        // Without feed-forward the wheel loop's PID alone drives the motors.
        if !self.wheel.feed_forward {
            check_drives(c, "wheel.pid", &self.wheel.pid);
        }
        c.range(
            "wheel.speed_filter_time_constant_s",
            self.wheel.speed_filter_time_constant_s,
            0.0,
            1.0,
        );
        c.range(
            "wheel.reference_time_constant_s",
            self.wheel.reference_time_constant_s,
            0.0,
            1.0,
        );
        check_pid(c, "translation_pid", &self.translation_pid);
        check_drives(c, "translation_pid", &self.translation_pid);
        check_pid(c, "rotation_pid", &self.rotation_pid);
        check_drives(c, "rotation_pid", &self.rotation_pid);
        c.range(
            "limits.max_linear_m_s",
            self.limits.max_linear_m_s,
            MIN_SPEED,
            2.0,
        );
        c.range(
            "limits.max_angular_rad_s",
            self.limits.max_angular_rad_s,
            MIN_SPEED,
            20.0,
        );
        c.range(
            "limits.max_linear_accel_m_s2",
            self.limits.max_linear_accel_m_s2,
            MIN_SPEED,
            20.0,
        );
        c.range(
            "limits.max_angular_accel_rad_s2",
            self.limits.max_angular_accel_rad_s2,
            MIN_SPEED,
            200.0,
        );
        c.range(
            "rtr.heading_tolerance_rad",
            self.rtr.heading_tolerance_rad,
            1e-4,
            1.0,
        );
        c.range(
            "rtr.position_tolerance_m",
            self.rtr.position_tolerance_m,
            1e-4,
            1.0,
        );
        c.range(
            "rtr.aim_hold_distance_m",
            self.rtr.aim_hold_distance_m,
            0.0,
            1.0,
        );
        c.range("pursuit.lookahead_m", self.pursuit.lookahead_m, 0.01, 5.0);
        c.range(
            "pursuit.cruise_speed_m_s",
            self.pursuit.cruise_speed_m_s,
            MIN_SPEED,
            2.0,
        );
        c.range(
            "pursuit.goal_tolerance_m",
            self.pursuit.goal_tolerance_m,
            1e-3,
            1.0,
        );
        c.range(
            "pursuit.slow_down_radius_m",
            self.pursuit.slow_down_radius_m,
            0.0,
            5.0,
        );
        c.range(
            "pursuit.curvature_speed_gain",
            self.pursuit.curvature_speed_gain,
            0.0,
            10.0,
        );
        c.range(
            "pursuit.rotate_in_place_angle_rad",
            self.pursuit.rotate_in_place_angle_rad,
            0.0,
            std::f64::consts::PI,
        );
        // Beyond `rotate_in_place_angle_rad` the robot only turns, at this gain: 0 never turns.
        c.range(
            "pursuit.rotate_gain",
            self.pursuit.rotate_gain,
            MIN_GAIN,
            20.0,
        );
        c.range(
            "gyrodometry_threshold_rad",
            self.gyrodometry_threshold_rad,
            0.0,
            1.0,
        );
        c.range(
            "gyro_bias_learning_rate",
            self.gyro_bias_learning_rate,
            0.0,
            1.0,
        );
        c.range(
            "mission_start_delay_s",
            self.mission_start_delay_s,
            0.0,
            60.0,
        );
        c.range("sensor_timeout_s", self.sensor_timeout_s, 0.01, 5.0);
    }
}

/// The smallest speed, acceleration or speed limit accepted, (m or rad)/s(^2): at 0 the robot
/// never moves and every mission times out.
const MIN_SPEED: f64 = 0.01;

/// The smallest gain accepted where a gain of 0 would leave the robot standing.
const MIN_GAIN: f64 = 0.01;

/// A PID whose proportional and integral gains are both 0 outputs nothing on a standing robot
/// (the derivative of a constant error is 0), so the robot would never move.
fn check_drives(c: &mut Checker, name: &str, pid: &PidGains) {
    c.require(
        &format!("{name}.kp"),
        pid.kp >= MIN_GAIN || pid.ki >= MIN_GAIN,
        &format!(
            "kp {} and ki {}: one of them must be at least {MIN_GAIN}, or the robot never moves",
            pid.kp, pid.ki
        ),
    );
}

fn check_pid(c: &mut Checker, name: &str, pid: &PidGains) {
    c.range(&format!("{name}.kp"), pid.kp, 0.0, 1e3);
    c.range(&format!("{name}.ki"), pid.ki, 0.0, 1e3);
    c.range(&format!("{name}.kd"), pid.kd, 0.0, 1e3);
    c.require(
        &format!("{name}.integral_limit"),
        pid.integral_limit >= 0.0,
        "must be >= 0",
    );
    c.require(
        &format!("{name}.output_limit"),
        pid.output_limit > 0.0,
        "must be > 0",
    );
}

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
}

impl ConfigFile for SimConfig {
    const FILE_NAME: &'static str = "sim.ron";
    const DEFAULT_TEXT: &'static str = include_str!("../../assets/config/sim.ron");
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
    }
}

/// Correction of one wheel's commanded speed on a robot whose control board runs its own
/// wheel loop: `corrected = gain * commanded + offset` (rad/s), per direction.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WheelCommandCorrection {
    /// Forward direction.
    pub forward: LinearFit,
    /// Reverse direction.
    pub reverse: LinearFit,
}

impl WheelCommandCorrection {
    /// The wheel speed to command (rad/s) so that the wheel turns at `target_rad_s`.
    pub fn apply(&self, target_rad_s: f64) -> f64 {
        if target_rad_s > 0.0 {
            self.forward.eval(target_rad_s).max(0.0)
        } else if target_rad_s < 0.0 {
            self.reverse.eval(target_rad_s).min(0.0)
        } else {
            0.0
        }
    }
}

impl Default for WheelCommandCorrection {
    fn default() -> Self {
        let identity = LinearFit {
            slope: 1.0,
            intercept: 0.0,
        };
        Self {
            forward: identity,
            reverse: identity,
        }
    }
}

/// `calibration.ron`: the motion calibration written by `botlab calibrate`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Resource)]
#[serde(deny_unknown_fields)]
pub struct CalibrationConfig {
    /// Duty feed-forward per motor and direction (used by the wheel-speed loop).
    pub motors: MotorCalibration,
    /// Left wheel command correction (identity unless calibrated).
    #[serde(default)]
    pub left_command: WheelCommandCorrection,
    /// Right wheel command correction.
    #[serde(default)]
    pub right_command: WheelCommandCorrection,
}

impl ConfigFile for CalibrationConfig {
    const FILE_NAME: &'static str = "calibration.ron";
    const DEFAULT_TEXT: &'static str = include_str!("../../assets/config/calibration.ron");
    fn check(&self, c: &mut Checker) {
        for (name, w) in [
            ("motors.left", &self.motors.left),
            ("motors.right", &self.motors.right),
        ] {
            check_wheel(c, name, w);
        }
        for (name, w) in [
            ("left_command", &self.left_command),
            ("right_command", &self.right_command),
        ] {
            c.range(&format!("{name}.forward.slope"), w.forward.slope, 0.5, 2.0);
            c.range(
                &format!("{name}.forward.intercept"),
                w.forward.intercept,
                -5.0,
                5.0,
            );
            c.range(&format!("{name}.reverse.slope"), w.reverse.slope, 0.5, 2.0);
            c.range(
                &format!("{name}.reverse.intercept"),
                w.reverse.intercept,
                -5.0,
                5.0,
            );
        }
    }
}

fn check_wheel(c: &mut Checker, name: &str, w: &WheelCalibration) {
    c.range(
        &format!("{name}.forward.slope"),
        w.forward.slope,
        1e-4,
        10.0,
    );
    c.range(
        &format!("{name}.forward.intercept"),
        w.forward.intercept,
        -0.5,
        0.9,
    );
    c.range(
        &format!("{name}.reverse.slope"),
        w.reverse.slope,
        1e-4,
        10.0,
    );
    c.range(
        &format!("{name}.reverse.intercept"),
        w.reverse.intercept,
        -0.9,
        0.5,
    );
}

/// How the particle filter starts under `--estimator mcl`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LocalizationParams {
    /// Particles of a filter started at a known pose (SLAM, `--init pose`).
    pub tracking_particles: usize,
    /// Spread of a filter started at a known pose: position, m.
    pub start_std_xy_m: f64,
    /// ... and heading, rad.
    pub start_std_theta_rad: f64,
    /// Particles spread over the free cells by `--init global`.
    pub global_particles: usize,
    /// Converged: the best cluster's position standard deviation below this, m.
    pub converged_std_xy_m: f64,
    /// ... its heading standard deviation below this, rad.
    pub converged_std_theta_rad: f64,
    /// ... and at least this share of the weight in the best cluster.
    pub converged_cluster_weight: f64,
    /// On a known map the filter counts as lost (not converged), however tight its cluster,
    /// while augmented MCL's injection probability (1 - w_fast / w_slow: the scans fit worse
    /// than they used to) is above this: a kidnapped robot stops and turns instead of
    /// driving on a confident wrong pose.
    pub lost_injection_probability: f64,
    /// A filter that has not converged this long after the start ends the run, s.
    pub convergence_timeout_s: f64,
    /// Turn rate while waiting for convergence (the robot turns in place to gather scans), rad/s.
    pub localize_turn_rate_rad_s: f64,
    /// Map cells with log-odds above this are obstacles for the likelihood field.
    pub obstacle_log_odds: i8,
    /// `sigma_hit_m` of the likelihood field of a known map (`--estimator mcl --map`), m;
    /// SLAM's own map uses `filter.sensor.sigma_hit_m`.
    pub known_map_sigma_hit_m: f64,
    /// Use the rayon-parallel sensor model (identical results whatever the thread count).
    pub parallel_sensor_model: bool,
    /// The likelihood field splits each map cell this many times per side (1: the map's
    /// cells), so that a particle's score varies within a cell.
    pub likelihood_upsample: u32,
}

/// The map SLAM builds when there is no world to copy the geometry from (on the robot).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlamMapGeometry {
    /// Width, m (centred on the start pose).
    pub width_m: f64,
    /// Height, m (centred on the start pose).
    pub height_m: f64,
    /// Cell side, m.
    pub resolution_m: f64,
}

/// `slam.ron`: occupancy mapping, the particle filter, SLAM and MCL.
#[derive(Resource, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlamConfig {
    /// Log-odds mapping.
    pub mapping: crate::algorithms::mapping::MappingParams,
    /// The particle filter.
    pub filter: crate::algorithms::particle_filter::ParticleFilterParams,
    /// Starting, convergence and the likelihood field's obstacles.
    pub localization: LocalizationParams,
    /// The map SLAM builds on the robot (in simulation: the world's geometry).
    pub map: SlamMapGeometry,
}

impl ConfigFile for SlamConfig {
    const FILE_NAME: &'static str = "slam.ron";
    const DEFAULT_TEXT: &'static str = include_str!("../../assets/config/slam.ron");
    fn check(&self, c: &mut Checker) {
        if let Err(message) = self.mapping.validate() {
            c.require("mapping", false, &message);
        }
        self.filter.check(c, "filter");
        let l = &self.localization;
        c.range(
            "localization.tracking_particles",
            l.tracking_particles as f64,
            1.0,
            1e6,
        );
        c.range(
            "localization.global_particles",
            l.global_particles as f64,
            1.0,
            1e6,
        );
        c.range("localization.start_std_xy_m", l.start_std_xy_m, 0.0, 10.0);
        c.range(
            "localization.start_std_theta_rad",
            l.start_std_theta_rad,
            0.0,
            std::f64::consts::PI,
        );
        c.range(
            "localization.converged_std_xy_m",
            l.converged_std_xy_m,
            1e-4,
            10.0,
        );
        c.range(
            "localization.converged_std_theta_rad",
            l.converged_std_theta_rad,
            1e-4,
            std::f64::consts::PI,
        );
        c.range(
            "localization.converged_cluster_weight",
            l.converged_cluster_weight,
            0.0,
            1.0,
        );
        c.range(
            "localization.known_map_sigma_hit_m",
            l.known_map_sigma_hit_m,
            1e-4,
            10.0,
        );
        c.range(
            "localization.lost_injection_probability",
            l.lost_injection_probability,
            0.0,
            1.0,
        );
        c.range(
            "localization.convergence_timeout_s",
            l.convergence_timeout_s,
            0.1,
            1e5,
        );
        c.range(
            "localization.localize_turn_rate_rad_s",
            l.localize_turn_rate_rad_s,
            0.05,
            10.0,
        );
        c.range(
            "localization.likelihood_upsample",
            f64::from(l.likelihood_upsample),
            1.0,
            8.0,
        );
        c.range("map.width_m", self.map.width_m, 0.5, 1000.0);
        c.range("map.height_m", self.map.height_m, 0.5, 1000.0);
        c.range("map.resolution_m", self.map.resolution_m, 0.005, 1.0);
    }
}

/// `planner.ron`: the A* planner's costs and obstacle rule. The robot radius comes from
/// `robot.ron` for missions and from `--robot-radius` for `botlab plan` and `astar-test`.
#[derive(Resource, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannerConfig {
    /// Room beyond the robot radius that paths keep where there is some, m.
    pub clearance_m: f64,
    /// Extra cost of a step right at the robot radius, as a share of its length.
    pub clearance_cost: f64,
    /// Unknown cells and the outside of the map are obstacles.
    pub unknown_is_obstacle: bool,
    /// Missions plan for robot.ron's radius plus this margin, m.
    pub mission_safety_margin_m: f64,
    /// How `goto` and `explore` replan.
    pub replan: crate::missions::ReplanParams,
    /// How `explore` chooses frontiers.
    pub exploration: crate::missions::ExploreParams,
}

impl PlannerConfig {
    /// The planner's parameters for a robot of `robot_radius_m`.
    pub fn params(&self, robot_radius_m: f64) -> crate::algorithms::planning::PlannerParams {
        crate::algorithms::planning::PlannerParams {
            robot_radius_m,
            clearance_m: self.clearance_m,
            clearance_cost: self.clearance_cost,
            unknown_is_obstacle: self.unknown_is_obstacle,
        }
    }
}

impl ConfigFile for PlannerConfig {
    const FILE_NAME: &'static str = "planner.ron";
    const DEFAULT_TEXT: &'static str = include_str!("../../assets/config/planner.ron");
    fn check(&self, c: &mut Checker) {
        c.range("clearance_m", self.clearance_m, 0.0, 5.0);
        c.range("clearance_cost", self.clearance_cost, 0.0, 1.0);
        c.range(
            "mission_safety_margin_m",
            self.mission_safety_margin_m,
            0.0,
            1.0,
        );
        c.range("replan.period_s", self.replan.period_s, 0.02, 60.0);
        c.range("replan.start_reach_m", self.replan.start_reach_m, 0.0, 2.0);
        c.range(
            "replan.progress_timeout_s",
            self.replan.progress_timeout_s,
            1.0,
            3600.0,
        );
        let e = &self.exploration;
        c.range(
            "exploration.min_frontier_cells",
            e.min_frontier_cells as f64,
            1.0,
            1e6,
        );
        c.range("exploration.goal_reach_m", e.goal_reach_m, 0.0, 5.0);
        c.range("exploration.gain_m_per_cell", e.gain_m_per_cell, 0.0, 10.0);
        c.range(
            "exploration.max_candidates",
            e.max_candidates as f64,
            1.0,
            1000.0,
        );
        c.range(
            "exploration.blacklist_radius_m",
            e.blacklist_radius_m,
            0.0,
            5.0,
        );
    }
}
