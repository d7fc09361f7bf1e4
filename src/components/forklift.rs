use crate::algorithms::forklift::{
    Forklift, ForkliftCommand, ForkliftOutput, ForkliftParams, ForkliftState, ServoFeedback,
};
use bevy_ecs::prelude::{Bundle, Component};

/// What is asked of the forklift (by a mission or an operator). `ClearFault` is consumed
/// once applied; `Raise`/`Lower` stay until changed.
#[derive(Component, Clone, Copy, Debug, PartialEq, Eq)]
pub struct ForkliftRequest(pub ForkliftCommand);

impl Default for ForkliftRequest {
    fn default() -> Self {
        Self(ForkliftCommand::Hold)
    }
}

/// The servo's newest reading, from Sense.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub struct ForkliftFeedback {
    /// Position (0..=1023), load (per-mille) and hardware-error flag.
    pub latest: Option<ServoFeedback>,
    /// Increments with every new reading.
    pub sequence: u64,
}

/// Goal and torque for the servo, from Control to Actuate.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub struct ForkliftServoCommand(pub ForkliftOutput);

/// The forklift's state machine (lowered, raising, raised, lowering, fault).
#[derive(Component, Clone, Debug, PartialEq)]
pub struct ForkliftControl {
    /// The state machine.
    pub machine: Forklift,
    /// Feedback sequence last used.
    pub seen_sequence: u64,
}

impl ForkliftControl {
    /// A state machine that has seen no feedback yet.
    pub fn new(params: &ForkliftParams) -> Self {
        Self {
            machine: Forklift::new(None, params),
            seen_sequence: 0,
        }
    }

    /// The current state.
    pub fn state(&self) -> &ForkliftState {
        self.machine.state()
    }
}

/// Everything a robot with a forklift carries.
#[derive(Bundle)]
pub struct ForkliftBundle {
    /// Request.
    pub request: ForkliftRequest,
    /// Feedback.
    pub feedback: ForkliftFeedback,
    /// Servo command.
    pub command: ForkliftServoCommand,
    /// State machine.
    pub control: ForkliftControl,
}

impl ForkliftBundle {
    /// A forklift at rest that has not been read yet.
    pub fn new(params: &ForkliftParams) -> Self {
        Self {
            request: ForkliftRequest::default(),
            feedback: ForkliftFeedback::default(),
            command: ForkliftServoCommand::default(),
            control: ForkliftControl::new(params),
        }
    }
}
