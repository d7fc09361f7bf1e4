//! Estimate stage: the chosen estimator publishes `EstimatedPose`.

use crate::components::*;
use bevy_ecs::prelude::*;

/// Which estimator publishes the pose. One list for every command (`sim`, `run`).
#[derive(Resource, Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum EstimatorKind {
    /// Gyrodometry dead reckoning.
    Odometry,
}

/// Copy the chosen estimator's pose into `EstimatedPose`. Runs after odometry.
pub fn publish_estimate_system(
    kind: Res<EstimatorKind>,
    mut query: Query<(&OdometryPose, &mut EstimatedPose), With<Robot>>,
) {
    for (odometry, mut estimate) in &mut query {
        match *kind {
            EstimatorKind::Odometry => estimate.0 = odometry.0,
        }
    }
}
