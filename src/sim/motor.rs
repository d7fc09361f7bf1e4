//! Simulated DC gear motor: duty to wheel speed.

use crate::config::MotorModel;

/// Steady-state wheel speed (rad/s) the motor settles to at `duty`.
pub fn steady_state_speed(model: &MotorModel, duty: f64) -> f64 {
    let duty = if duty.is_finite() {
        duty.clamp(-1.0, 1.0)
    } else {
        0.0
    };
    if duty.abs() <= model.deadband_duty {
        return 0.0;
    }
    let speed = if duty > 0.0 {
        ((duty - model.forward.intercept) / model.forward.slope).max(0.0)
    } else {
        ((duty - model.reverse.intercept) / model.reverse.slope).min(0.0)
    };
    speed.clamp(-model.max_speed_rad_s, model.max_speed_rad_s)
}

/// Advance a wheel speed by `dt_s` toward the steady state of `duty` (exact first-order lag).
pub fn step_speed(model: &MotorModel, speed_rad_s: f64, duty: f64, dt_s: f64) -> f64 {
    let target = steady_state_speed(model, duty);
    speed_rad_s + (target - speed_rad_s) * (1.0 - (-dt_s / model.time_constant_s).exp())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algorithms::least_squares::LinearFit;

    fn motor() -> MotorModel {
        MotorModel {
            forward: LinearFit {
                slope: 0.0646,
                intercept: 0.0388,
            },
            reverse: LinearFit {
                slope: 0.0575,
                intercept: -0.0574,
            },
            deadband_duty: 0.02,
            time_constant_s: 0.05,
            max_speed_rad_s: 14.0,
        }
    }

    #[test]
    fn steady_state_follows_the_lines_deadband_and_saturation() {
        let m = motor();
        assert!((steady_state_speed(&m, 0.5) - (0.5 - 0.0388) / 0.0646).abs() < 1e-12);
        assert!((steady_state_speed(&m, -0.5) - (-0.5 + 0.0574) / 0.0575).abs() < 1e-12);
        assert_eq!(
            steady_state_speed(&m, 0.03),
            0.0,
            "below the intercept: no motion"
        );
        assert_eq!(steady_state_speed(&m, 0.01), 0.0, "deadband");
        assert_eq!(steady_state_speed(&m, 1.0), 14.0, "saturation");
        assert_eq!(steady_state_speed(&m, f64::NAN), 0.0);
    }

    #[test]
    fn lag_reaches_63_percent_in_one_time_constant() {
        let m = motor();
        let mut speed = 0.0;
        for _ in 0..50 {
            speed = step_speed(&m, speed, 0.5, 0.001);
        }
        let target = steady_state_speed(&m, 0.5);
        assert!((speed / target - (1.0 - (-1.0f64).exp())).abs() < 1e-9);
    }
}
