//! Control stage: the forklift state machine, for robots that have one.

use crate::algorithms::forklift::ForkliftCommand;
use crate::components::*;
use crate::config::RobotConfig;
use crate::resources::Clock;
use bevy_ecs::prelude::*;

/// Step the state machine with the request and the newest feedback; write the servo command.
pub fn forklift_control_system(
    clock: Res<Clock>,
    robot: Res<RobotConfig>,
    mut query: Query<
        (
            &mut ForkliftRequest,
            &ForkliftFeedback,
            &mut ForkliftControl,
            &mut ForkliftServoCommand,
        ),
        With<Robot>,
    >,
) {
    for (mut request, feedback, mut control, mut command) in &mut query {
        let fresh = (feedback.sequence != control.seen_sequence)
            .then_some(feedback.latest)
            .flatten();
        control.seen_sequence = feedback.sequence;
        let before = control.state().clone();
        let output = control
            .machine
            .step(request.0, fresh, &robot.forklift, clock.period_s);
        if request.0 == ForkliftCommand::ClearFault {
            request.0 = ForkliftCommand::Hold;
        }
        let after = control.state();
        if *after != before {
            if after.is_fault() {
                tracing::error!("forklift: {before:?} -> {after:?}; torque off");
            } else {
                tracing::info!("forklift: {before:?} -> {after:?}");
            }
        }
        command.0 = output;
    }
}
