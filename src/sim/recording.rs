//! The simulator's own outputs: `/true_pose` and `/true_crates` of the recording, the truth in
//! the world frame, and the truth columns of `trajectory.csv`. They live here because only the simulator (and
//! the outputs) may read the truth.

use super::TruePose;
use super::crates::SimCrates;
use crate::components::Robot;
use crate::geometry::Pose2;
use crate::recording::messages::{WORLD_FRAME, pose_in_frame};
use crate::recording::objects::{CrateBox, CrateSource, crate_scene};
use crate::recording::{Recorder, Topics};
use crate::resources::Clock;
use crate::systems::TrajectoryRecorder;
use crate::systems::recording::{CRATES_PERIOD_S, SCENE_REFRESH_PERIOD_S};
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

/// Record: `/true_crates`, the crates where they are (on the floor, stacked or on the fork), at
/// the first tick, then at most every [`CRATES_PERIOD_S`] when one moved, and every
/// [`SCENE_REFRESH_PERIOD_S`] (when a [`Recorder`] is in the world and the world has crates).
pub fn record_true_crates_system(
    clock: Res<Clock>,
    crates: Res<SimCrates>,
    mut recorder: ResMut<Recorder>,
    mut written: Local<Vec<(Pose2, f64, bool)>>,
) {
    if crates.crates.is_empty() {
        return;
    }
    let t = clock.now_s;
    let moved = written.len() != crates.crates.len()
        || written
            .iter()
            .zip(&crates.crates)
            .any(|(w, c)| *w != (c.pose, c.z_m, c.carried));
    let due = recorder.last_written.true_crates_s.is_none_or(|last| {
        (moved && t - last >= CRATES_PERIOD_S - 1e-9) || t - last >= SCENE_REFRESH_PERIOD_S - 1e-9
    });
    if !due || !recorder.wants(Topics::true_crates) {
        return;
    }
    recorder.last_written.true_crates_s = Some(t);
    written.clear();
    written.extend(crates.crates.iter().map(|c| (c.pose, c.z_m, c.carried)));
    let boxes: Vec<CrateBox> = crates
        .crates
        .iter()
        .map(|c| CrateBox {
            id: c.placement.id,
            pose: c.pose,
            bottom_z_m: c.z_m,
            side_m: c.placement.size_m,
            carried: c.carried,
        })
        .collect();
    recorder.log(
        Topics::true_crates,
        &crate_scene(t, WORLD_FRAME, &boxes, CrateSource::True),
        t,
    );
}
