//! The simulated MBot control board: the wheel-speed loop the real Pico runs, on the
//! simulated motors. Takes the body `VelocityCommand`, like the real board over serial.

use crate::algorithms::wheel_control::WheelSpeedLoop;
use crate::components::*;
use crate::config::{CalibrationConfig, ControlConfig, RobotConfig};
use crate::resources::Clock;
use bevy_ecs::prelude::*;

/// Wheel loops and the encoder counts they last saw.
#[derive(Resource, Clone, Debug, Default)]
pub struct SimControlBoard {
    left: WheelSpeedLoop,
    right: WheelSpeedLoop,
    last_counts: Option<(i64, i64)>,
}

impl SimControlBoard {
    /// Filtered measured wheel speeds, rad/s.
    pub fn measured_speeds_rad_s(&self) -> (f64, f64) {
        (
            self.left.filtered_speed_rad_s(),
            self.right.filtered_speed_rad_s(),
        )
    }
}

/// Actuate: velocity command → wheel targets → PID + feed-forward → motor duty.
pub fn sim_control_board_system(
    clock: Res<Clock>,
    robot: Res<RobotConfig>,
    control: Res<ControlConfig>,
    calibration: Res<CalibrationConfig>,
    mut board: ResMut<SimControlBoard>,
    mut query: Query<
        (
            &VelocityCommand,
            &WheelEncoders,
            &mut WheelSpeedCommand,
            &mut MotorDuty,
        ),
        With<Robot>,
    >,
) {
    let dt = clock.period_s;
    let board = &mut *board;
    for (command, encoders, mut wheel_command, mut duty) in &mut query {
        let counts = (encoders.left_counts, encoders.right_counts);
        let last = board.last_counts.replace(counts).unwrap_or(counts);
        let (measured_left, measured_right) = encoders.speeds_from(last, dt);
        let targets = robot
            .geometry()
            .body_to_wheels(command.linear_m_s, command.angular_rad_s);
        *wheel_command = WheelSpeedCommand {
            left_rad_s: targets.left_rad_s,
            right_rad_s: targets.right_rad_s,
        };
        *duty = MotorDuty {
            left: board.left.update(
                &control.wheel,
                &calibration.motors.left,
                targets.left_rad_s,
                measured_left,
                dt,
            ),
            right: board.right.update(
                &control.wheel,
                &calibration.motors.right,
                targets.right_rad_s,
                measured_right,
                dt,
            ),
        };
    }
}
