//! The simulator's own channel of the recording: `/true_pose`, the truth, in the world frame.
//! It lives here because only the simulator (and the outputs) may read the truth.

use super::TruePose;
use crate::components::Robot;
use crate::recording::messages::{WORLD_FRAME, pose_in_frame};
use crate::recording::{Recorder, Topics};
use crate::resources::Clock;
use bevy_ecs::prelude::*;

/// Record: the true pose, every tick (when a [`Recorder`] is in the world).
pub fn record_true_pose_system(
    clock: Res<Clock>,
    mut recorder: ResMut<Recorder>,
    query: Query<&TruePose, With<Robot>>,
) {
    for truth in &query {
        recorder.log(
            |t: &Topics| &t.true_pose,
            &pose_in_frame(clock.now_s, WORLD_FRAME, &truth.0),
            clock.now_s,
        );
    }
}
