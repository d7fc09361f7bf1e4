//! `control.ron`: the controllers' gains and limits.

use crate::algorithms::motion::{RtrParams, VelocityLimits};
use crate::algorithms::pid::PidGains;
use crate::algorithms::pure_pursuit::PurePursuitParams;
use crate::algorithms::wheel_control::WheelLoopGains;
use crate::config::{Checker, ConfigFile};
use bevy_ecs::prelude::Resource;
use serde::{Deserialize, Serialize};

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
    /// A device link lost for longer than this (`LinkHealth`) fails the mission, s. Shorter
    /// losses are ridden out: the robot stands while the link reopens its port.
    pub link_loss_timeout_s: f64,
    /// The collision guard between the controllers and the motors. Absent from an older
    /// control.ron: the defaults, so that no config folder runs without it.
    #[serde(default)]
    pub guard: GuardConfig,
    /// The progress watchdog of every mission. Absent from an older control.ron: the
    /// defaults.
    #[serde(default)]
    pub watchdog: WatchdogConfig,
    /// The fork's straight moves in under a crate and out again (`FollowMode::ForkMove`).
    /// Absent from an older control.ron: the defaults.
    #[serde(default)]
    pub fork_move: ForkMoveConfig,
}

/// `control.ron` `fork_move`: driving straight ahead or back, slowly, without turning in
/// place (the fork's moves under a crate).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ForkMoveConfig {
    /// Top speed, m/s.
    pub speed_m_s: f64,
    /// The move ends this close to its point along the line, m.
    pub tolerance_m: f64,
}

impl Default for ForkMoveConfig {
    /// The values of the shipped control.ron.
    fn default() -> Self {
        Self {
            speed_m_s: 0.1,
            tolerance_m: 0.004,
        }
    }
}

/// `control.ron` `watchdog`: the progress watchdog (`crate::algorithms::progress_watchdog`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WatchdogConfig {
    /// A running mission without progress this long gets a recovery (a replan), s.
    pub no_progress_timeout_s: f64,
    /// Recoveries in a row, without progress between them, before the mission fails.
    pub max_recoveries: u32,
    /// The distance to the waypoint driven to must shrink this much below its best, m.
    pub min_progress_m: f64,
    /// Newly known cells of a map being built that count as progress.
    pub min_new_cells: usize,
    /// Turning this much while localizing counts as progress, rad.
    pub min_localizing_turn_rad: f64,
}

impl Default for WatchdogConfig {
    /// The values of the shipped control.ron (a unit test keeps them equal).
    fn default() -> Self {
        Self {
            no_progress_timeout_s: 20.0,
            max_recoveries: 3,
            min_progress_m: 0.1,
            min_new_cells: 20,
            min_localizing_turn_rad: 0.5,
        }
    }
}

impl WatchdogConfig {
    /// The limits of the pure watchdog.
    pub fn limits(&self) -> crate::algorithms::progress_watchdog::WatchdogLimits {
        crate::algorithms::progress_watchdog::WatchdogLimits {
            no_progress_timeout_s: self.no_progress_timeout_s,
            min_progress_m: self.min_progress_m,
            min_new_cells: self.min_new_cells,
            min_localizing_turn_rad: self.min_localizing_turn_rad,
        }
    }
}

/// `control.ron` `guard`: the collision guard (`crate::algorithms::collision_guard`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GuardConfig {
    /// Clearance kept beyond robot.ron's `robot_radius_m`, m.
    pub margin_m: f64,
    /// The command is simulated held this long, then braked to a stop at `limits`, s.
    pub horizon_s: f64,
    /// Lidar returns are remembered this long (carried along by odometry), s.
    pub memory_s: f64,
    /// A mission held still by the guard this long gets a recovery (back off, replan), s.
    pub blocked_timeout_s: f64,
    /// Recoveries before the mission fails with "blocked at (x, y)".
    pub max_recoveries: u32,
}

impl Default for GuardConfig {
    /// The values of the shipped control.ron (a unit test keeps them equal).
    fn default() -> Self {
        Self {
            margin_m: 0.03,
            horizon_s: 0.4,
            memory_s: 2.0,
            blocked_timeout_s: 3.0,
            max_recoveries: 3,
        }
    }
}

impl ConfigFile for ControlConfig {
    const FILE_NAME: &'static str = "control.ron";
    const DEFAULT_TEXT: &'static str = include_str!("../../../assets/config/control.ron");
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
        c.range(
            "fork_move.speed_m_s",
            self.fork_move.speed_m_s,
            MIN_SPEED,
            0.5,
        );
        c.range(
            "fork_move.tolerance_m",
            self.fork_move.tolerance_m,
            1e-4,
            0.1,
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
        // The braking curves must be ones the acceleration limits can follow (0: off).
        c.range(
            "rtr.braking_decel_m_s2",
            self.rtr.braking_decel_m_s2,
            0.0,
            self.limits.max_linear_accel_m_s2.max(0.0),
        );
        c.range(
            "rtr.braking_decel_rad_s2",
            self.rtr.braking_decel_rad_s2,
            0.0,
            self.limits.max_angular_accel_rad_s2.max(0.0),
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
        c.range("link_loss_timeout_s", self.link_loss_timeout_s, 0.1, 3600.0);
        c.range("guard.margin_m", self.guard.margin_m, 0.0, 1.0);
        // Shorter than this and the prediction does not cover the motors' lag.
        c.range("guard.horizon_s", self.guard.horizon_s, 0.1, 5.0);
        // Shorter than two revolutions and a wall under the lidar's minimum range is forgotten
        // before the robot has passed it.
        c.range("guard.memory_s", self.guard.memory_s, 0.5, 30.0);
        c.range(
            "guard.blocked_timeout_s",
            self.guard.blocked_timeout_s,
            0.5,
            600.0,
        );
        c.range(
            "guard.max_recoveries",
            f64::from(self.guard.max_recoveries),
            0.0,
            100.0,
        );
        // Shorter than the guard's back-off and a recovery would interrupt the other's.
        c.range(
            "watchdog.no_progress_timeout_s",
            self.watchdog.no_progress_timeout_s,
            5.0,
            3600.0,
        );
        c.range(
            "watchdog.max_recoveries",
            f64::from(self.watchdog.max_recoveries),
            0.0,
            100.0,
        );
        c.range(
            "watchdog.min_progress_m",
            self.watchdog.min_progress_m,
            0.01,
            10.0,
        );
        c.range(
            "watchdog.min_new_cells",
            self.watchdog.min_new_cells as f64,
            1.0,
            1e6,
        );
        c.range(
            "watchdog.min_localizing_turn_rad",
            self.watchdog.min_localizing_turn_rad,
            0.05,
            10.0,
        );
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ConfigError;

    #[test]
    fn the_shipped_guard_is_the_default_and_an_older_file_gets_it() {
        let shipped = ControlConfig::embedded().expect("control.ron");
        assert_eq!(shipped.guard, GuardConfig::default());
        // A control.ron written before the guard existed still runs guarded.
        let start = ControlConfig::DEFAULT_TEXT
            .find("    guard: (")
            .expect("guard");
        let end = start
            + ControlConfig::DEFAULT_TEXT[start..]
                .find("),\n")
                .expect("end")
            + 3;
        let older = format!(
            "{}{}",
            &ControlConfig::DEFAULT_TEXT[..start],
            &ControlConfig::DEFAULT_TEXT[end..]
        );
        assert!(!older.contains("guard: ("), "{older}");
        let parsed = ControlConfig::parse(&older, "control.ron").expect("older file");
        assert_eq!(parsed.guard, GuardConfig::default());
    }

    #[test]
    fn the_shipped_watchdog_is_the_default_and_an_older_file_gets_it() {
        let shipped = ControlConfig::embedded().expect("control.ron");
        assert_eq!(shipped.watchdog, WatchdogConfig::default());
        let text = ControlConfig::DEFAULT_TEXT;
        let start = text.find("    watchdog: (").expect("watchdog");
        let end = start + text[start..].find("),\n").expect("end") + 3;
        let older = format!("{}{}", &text[..start], &text[end..]);
        let parsed = ControlConfig::parse(&older, "control.ron").expect("older file");
        assert_eq!(parsed.watchdog, WatchdogConfig::default());
        // A bad value names its field.
        let bad = text.replace("no_progress_timeout_s: 20.0", "no_progress_timeout_s: 1.0");
        let err = ControlConfig::parse(&bad, "control.ron").expect_err("too short");
        assert!(
            err.to_string().contains("watchdog.no_progress_timeout_s"),
            "{err}"
        );
    }

    #[test]
    fn a_bad_guard_value_names_its_field() {
        let text = ControlConfig::DEFAULT_TEXT.replace("horizon_s: 0.4", "horizon_s: 0.0");
        let err = ControlConfig::parse(&text, "control.ron").expect_err("horizon 0");
        assert!(
            matches!(&err, ConfigError::Range { field, .. } if field == "guard.horizon_s"),
            "{err}"
        );
    }
}
