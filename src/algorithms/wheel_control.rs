//! Wheel-speed control: feed-forward from the motor calibration plus PID on the filtered
//! measured speed. On the real MBot this loop runs on the control board; the simulator runs the
//! same code on its simulated control board.

use super::least_squares::LinearFit;
use super::pid::{LowPass, Pid, PidGains};
use serde::{Deserialize, Serialize};

/// One wheel's calibration: `duty = slope * speed_rad_s + intercept`, fitted separately for each
/// direction (the intercept is the duty needed to overcome friction).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WheelCalibration {
    /// Fit for positive (forward) wheel speeds; intercept >= 0.
    pub forward: LinearFit,
    /// Fit for negative (reverse) wheel speeds; intercept <= 0.
    pub reverse: LinearFit,
}

/// Calibration of both drive motors, as written by `botlab calibrate`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorCalibration {
    /// Left motor.
    pub left: WheelCalibration,
    /// Right motor.
    pub right: WheelCalibration,
}

/// The duty that should hold `target_rad_s` in steady state, clamped to [-1, 1].
pub fn feed_forward_duty(calibration: &WheelCalibration, target_rad_s: f64) -> f64 {
    let duty = if target_rad_s > 0.0 {
        calibration.forward.eval(target_rad_s)
    } else if target_rad_s < 0.0 {
        calibration.reverse.eval(target_rad_s)
    } else {
        0.0
    };
    duty.clamp(-1.0, 1.0)
}

/// Gains of the wheel-speed loop.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WheelLoopGains {
    /// PID on the wheel speed error, duty per rad/s.
    pub pid: PidGains,
    /// Time constant of the low-pass filter on the measured speed, seconds.
    pub speed_filter_time_constant_s: f64,
    /// Use the calibration feed-forward (off only to study the loop).
    pub feed_forward: bool,
    /// The PID tracks the target through a first-order reference with this time constant
    /// (about the motor lag), so the integrator does not wind up while the wheel spins up and
    /// push it past the target; the feed-forward still acts on the step at once. 0: off.
    pub reference_time_constant_s: f64,
}

/// State of one wheel's speed loop.
#[derive(Clone, Copy, Debug, Default)]
pub struct WheelSpeedLoop {
    pid: Pid,
    filter: LowPass,
    reference: Option<f64>,
}

impl WheelSpeedLoop {
    /// One control tick: returns the motor duty in [-1, 1].
    pub fn update(
        &mut self,
        gains: &WheelLoopGains,
        calibration: &WheelCalibration,
        target_rad_s: f64,
        measured_rad_s: f64,
        dt_s: f64,
    ) -> f64 {
        let filtered = self
            .filter
            .update(measured_rad_s, gains.speed_filter_time_constant_s, dt_s);
        if target_rad_s == 0.0 || !target_rad_s.is_finite() {
            // A zero command is a stop: no feed-forward, no integrator creep.
            self.pid.reset();
            self.reference = None;
            return 0.0;
        }
        let ff = if gains.feed_forward {
            feed_forward_duty(calibration, target_rad_s)
        } else {
            0.0
        };
        let previous = self.reference.unwrap_or(filtered);
        let reference = if gains.reference_time_constant_s > 0.0 {
            let alpha = 1.0 - (-dt_s / gains.reference_time_constant_s).exp();
            previous + alpha * (target_rad_s - previous)
        } else {
            target_rad_s
        };
        self.reference = Some(reference);
        (ff + self.pid.update(&gains.pid, reference - filtered, dt_s)).clamp(-1.0, 1.0)
    }

    /// The filtered measured speed, rad/s.
    pub fn filtered_speed_rad_s(&self) -> f64 {
        self.filter.value()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cal() -> WheelCalibration {
        WheelCalibration {
            forward: LinearFit {
                slope: 0.06,
                intercept: 0.05,
            },
            reverse: LinearFit {
                slope: 0.065,
                intercept: -0.04,
            },
        }
    }

    #[test]
    fn feed_forward_uses_the_fit_of_each_direction() {
        assert!((feed_forward_duty(&cal(), 10.0) - 0.65).abs() < 1e-12);
        assert!((feed_forward_duty(&cal(), -10.0) - (-0.69)).abs() < 1e-12);
        assert_eq!(feed_forward_duty(&cal(), 0.0), 0.0);
        assert_eq!(feed_forward_duty(&cal(), 100.0), 1.0);
    }

    #[test]
    fn zero_target_stops_and_resets() {
        let gains = WheelLoopGains {
            pid: PidGains::new(0.02, 0.5, 0.0),
            speed_filter_time_constant_s: 0.0,
            feed_forward: true,
            reference_time_constant_s: 0.05,
        };
        let mut wheel = WheelSpeedLoop::default();
        wheel.update(&gains, &cal(), 5.0, 0.0, 0.02);
        assert_eq!(wheel.update(&gains, &cal(), 0.0, 3.0, 0.02), 0.0);
    }

    #[test]
    fn loop_on_an_ideal_motor_tracks_the_target() {
        // Motor whose truth differs from the calibration by 20 %: feedback must close the gap.
        let gains = WheelLoopGains {
            pid: PidGains::new(0.03, 0.4, 0.0),
            speed_filter_time_constant_s: 0.02,
            feed_forward: true,
            reference_time_constant_s: 0.05,
        };
        let mut wheel = WheelSpeedLoop::default();
        let (mut speed, dt) = (0.0, 0.02);
        for _ in 0..200 {
            let duty = wheel.update(&gains, &cal(), 8.0, speed, dt);
            let steady = ((duty - 0.05) / (0.06 * 1.2)).max(0.0);
            speed += (steady - speed) * (1.0 - (-dt / 0.05f64).exp());
        }
        assert!((speed - 8.0).abs() < 0.05, "speed {speed}");
    }
}
