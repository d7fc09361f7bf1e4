//! `calibration.ron`: the measured motor fits and wheel-command corrections.

use crate::algorithms::least_squares::LinearFit;
use crate::algorithms::wheel_control::{MotorCalibration, WheelCalibration};
use crate::config::{Checker, ConfigFile};
use bevy_ecs::prelude::Resource;
use serde::{Deserialize, Serialize};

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
    const DEFAULT_TEXT: &'static str = include_str!("../../../assets/config/calibration.ron");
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
