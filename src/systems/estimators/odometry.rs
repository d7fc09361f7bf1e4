//! The `odometry` estimator: the gyrodometry pose is the estimate.

use super::{
    EstimateSteps, EstimatorCapabilities, EstimatorNeeds, EstimatorPlugin, EstimatorSetup,
};
use crate::components::*;
use bevy_ecs::prelude::*;

/// Gyrodometry dead reckoning.
pub struct Odometry;

impl EstimatorPlugin for Odometry {
    fn name(&self) -> &'static str {
        "odometry"
    }

    fn about(&self) -> &'static str {
        "Gyrodometry dead reckoning"
    }

    fn needs(&self) -> EstimatorNeeds {
        EstimatorNeeds {
            known_map: false,
            global_init: false,
        }
    }

    fn capabilities(&self) -> EstimatorCapabilities {
        EstimatorCapabilities {
            builds_map: false,
            has_map: false,
            particle_filter: false,
        }
    }

    fn build(&self, _world: &mut World, schedule: &mut Schedule, _setup: &EstimatorSetup) {
        schedule.add_systems(odometry_estimator_system.in_set(EstimateSteps::Estimator));
    }
}

/// The odometry estimator: the gyrodometry pose is the estimate.
pub fn odometry_estimator_system(
    mut query: Query<(&OdometryPose, &mut EstimatedPose), With<Robot>>,
) {
    for (odometry, mut estimate) in &mut query {
        estimate.0 = odometry.0;
    }
}
