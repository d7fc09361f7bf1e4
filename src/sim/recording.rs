//! The simulator's own outputs: `/true_pose` of the recording, the truth in the world frame,
//! and the truth columns of `trajectory.csv`. They live here because only the simulator (and
//! the outputs) may read the truth.

use super::TruePose;
use crate::components::Robot;
use crate::recording::messages::{WORLD_FRAME, pose_in_frame};
use crate::recording::{Recorder, Topics};
use crate::resources::Clock;
use crate::systems::TrajectoryRecorder;
use bevy_ecs::prelude::*;

/// Record, before the trajectory row is written: this tick's true pose for its truth columns
/// (when a [`TrajectoryRecorder`] is in the world).
pub fn trajectory_truth_system(
    mut recorder: ResMut<TrajectoryRecorder>,
    query: Query<&TruePose, With<Robot>>,
) {
    for truth in &query {
        recorder.truth_columns(truth.0);
    }
}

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
