//! PID controller and first-order low-pass filter.

use serde::{Deserialize, Serialize};

/// PID gains and limits. Units depend on the loop: the output unit per unit of error.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PidGains {
    /// Proportional gain.
    pub kp: f64,
    /// Integral gain (per second).
    pub ki: f64,
    /// Derivative gain (seconds).
    pub kd: f64,
    /// Bound on |ki * integral| so the integrator cannot wind up past this output.
    #[serde(default = "unbounded")]
    pub integral_limit: f64,
    /// Bound on |output|.
    #[serde(default = "unbounded")]
    pub output_limit: f64,
}

fn unbounded() -> f64 {
    f64::INFINITY
}

impl PidGains {
    /// Gains with no limits.
    pub fn new(kp: f64, ki: f64, kd: f64) -> Self {
        Self {
            kp,
            ki,
            kd,
            integral_limit: f64::INFINITY,
            output_limit: f64::INFINITY,
        }
    }
}

/// PID state. Gains are passed on every update so a hot-reloaded gain applies at once.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Pid {
    integral: f64,
    previous_error: Option<f64>,
}

impl Pid {
    /// One update with `error` over `dt_s` seconds; returns the bounded output.
    pub fn update(&mut self, gains: &PidGains, error: f64, dt_s: f64) -> f64 {
        if !error.is_finite() || dt_s <= 0.0 {
            return 0.0;
        }
        self.integral += error * dt_s;
        if gains.ki != 0.0 && gains.integral_limit.is_finite() {
            let bound = (gains.integral_limit / gains.ki).abs();
            self.integral = self.integral.clamp(-bound, bound);
        }
        let derivative = match self.previous_error {
            Some(previous) => (error - previous) / dt_s,
            None => 0.0,
        };
        self.previous_error = Some(error);
        let output = gains.kp * error + gains.ki * self.integral + gains.kd * derivative;
        output.clamp(-gains.output_limit, gains.output_limit)
    }

    /// Forget the integral and the derivative history.
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// Current integral of the error (error-seconds).
    pub fn integral(&self) -> f64 {
        self.integral
    }
}

/// First-order low-pass filter `y += (1 - exp(-dt/tau)) (x - y)`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LowPass {
    value: Option<f64>,
}

impl LowPass {
    /// Filter `input` over `dt_s`; a time constant <= 0 passes the input through.
    pub fn update(&mut self, input: f64, time_constant_s: f64, dt_s: f64) -> f64 {
        let next = match self.value {
            Some(previous) if time_constant_s > 0.0 => {
                let alpha = 1.0 - (-dt_s / time_constant_s).exp();
                previous + alpha * (input - previous)
            }
            _ => input,
        };
        self.value = Some(next);
        next
    }

    /// Last output, 0 before the first update.
    pub fn value(&self) -> f64 {
        self.value.unwrap_or(0.0)
    }

    /// Forget the state.
    pub fn reset(&mut self) {
        self.value = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn proportional_only_scales_error() {
        let mut pid = Pid::default();
        assert_eq!(pid.update(&PidGains::new(2.0, 0.0, 0.0), 0.5, 0.02), 1.0);
    }

    #[test]
    fn integral_accumulates_and_is_bounded() {
        let gains = PidGains {
            integral_limit: 0.1,
            ..PidGains::new(0.0, 1.0, 0.0)
        };
        let mut pid = Pid::default();
        let mut out = 0.0;
        for _ in 0..1000 {
            out = pid.update(&gains, 1.0, 0.01);
        }
        assert!(
            (out - 0.1).abs() < 1e-12,
            "integral term bounded at 0.1, got {out}"
        );
    }

    #[test]
    fn derivative_reacts_to_change_not_level() {
        let gains = PidGains::new(0.0, 0.0, 1.0);
        let mut pid = Pid::default();
        assert_eq!(
            pid.update(&gains, 1.0, 0.1),
            0.0,
            "no history, no derivative kick"
        );
        assert!((pid.update(&gains, 1.5, 0.1) - 5.0).abs() < 1e-12);
        assert!(pid.update(&gains, 1.5, 0.1).abs() < 1e-12);
    }

    #[test]
    fn output_limit_and_bad_input() {
        let gains = PidGains {
            output_limit: 0.3,
            ..PidGains::new(10.0, 0.0, 0.0)
        };
        let mut pid = Pid::default();
        assert_eq!(pid.update(&gains, 1.0, 0.02), 0.3);
        assert_eq!(pid.update(&gains, f64::NAN, 0.02), 0.0);
        assert_eq!(pid.update(&gains, 1.0, 0.0), 0.0);
    }

    #[test]
    fn closed_loop_first_order_plant_converges_without_steady_state_error() {
        // plant: dy/dt = (u - y) / 0.1 with a constant disturbance; PI must remove the offset.
        let gains = PidGains::new(2.0, 10.0, 0.0);
        let mut pid = Pid::default();
        let (mut y, dt) = (0.0, 0.001);
        for _ in 0..5000 {
            let u = pid.update(&gains, 1.0 - y, dt) - 0.2;
            y += (u - y) / 0.1 * dt;
        }
        assert!((y - 1.0).abs() < 1e-3, "y = {y}");
    }

    #[test]
    fn low_pass_step_reaches_63_percent_after_one_time_constant() {
        let mut lp = LowPass::default();
        lp.update(0.0, 0.1, 0.001);
        let mut y = 0.0;
        for _ in 0..100 {
            y = lp.update(1.0, 0.1, 0.001);
        }
        assert!((y - (1.0 - (-1.0f64).exp())).abs() < 1e-9, "y = {y}");
        lp.reset();
        assert_eq!(lp.update(5.0, 0.1, 0.001), 5.0);
    }
}
