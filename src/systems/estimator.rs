//! Estimate stage: the chosen estimator publishes `EstimatedPose`.
//!
//! Every estimator is its own system (or chain of systems), gated by a run condition on the
//! [`EstimatorKind`] resource, and publishes `EstimatedPose`. Adding one is a variant here and
//! its systems in [`add_estimator_systems`]; nothing else changes.

use crate::components::*;
use crate::resources::{EstimatorRng, stream_rng};
use crate::schedule::RobotSystems;
use bevy_ecs::prelude::*;
use bevy_ecs::schedule::SystemSet;

/// Which estimator publishes the pose. One list for every command (`sim`, `run`).
#[derive(Resource, Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum EstimatorKind {
    /// Gyrodometry dead reckoning.
    Odometry,
    /// Particle-filter SLAM: localize against the map being built, then update it.
    Slam,
    /// Monte Carlo localization on a known map (`--map`).
    Mcl,
}

impl EstimatorKind {
    /// The name on the command line and in the outputs.
    pub fn name(self) -> &'static str {
        match self {
            EstimatorKind::Odometry => "odometry",
            EstimatorKind::Slam => "slam",
            EstimatorKind::Mcl => "mcl",
        }
    }

    /// Name of this estimator's random stream: each estimator draws from its own, derived
    /// from the run seed (see [`stream_rng`]).
    pub fn stream_name(self) -> String {
        format!("estimator/{}", self.name())
    }

    /// This estimator's random stream for a run seeded with `seed`.
    pub fn rng(self, seed: u64) -> EstimatorRng {
        EstimatorRng(stream_rng(seed, &self.stream_name()))
    }
}

/// The steps of the Estimate stage, in order.
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EstimateSteps {
    /// Odometry integrates the encoders and the gyro (and fills the pose history).
    Odometry,
    /// The selected estimator publishes `EstimatedPose`.
    Estimator,
}

/// Order the Estimate steps and add every estimator, each running only when selected.
pub fn add_estimator_systems(schedule: &mut Schedule) {
    schedule.configure_sets(
        (EstimateSteps::Odometry, EstimateSteps::Estimator)
            .chain()
            .in_set(RobotSystems::Estimate),
    );
    use super::localization::*;
    schedule.add_systems((
        odometry_estimator_system
            .run_if(resource_equals(EstimatorKind::Odometry))
            .in_set(EstimateSteps::Estimator),
        (
            pf_action_system,
            pf_sensor_system,
            pf_resample_system,
            pf_publish_system,
        )
            .chain()
            .run_if(particle_filter_selected)
            .in_set(EstimateSteps::Estimator),
        slam_mapping_system
            .run_if(slam_selected)
            .in_set(RobotSystems::Map),
    ));
}

/// The odometry estimator: the gyrodometry pose is the estimate.
pub fn odometry_estimator_system(
    mut query: Query<(&OdometryPose, &mut EstimatedPose), With<Robot>>,
) {
    for (odometry, mut estimate) in &mut query {
        estimate.0 = odometry.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Pose2;

    #[test]
    fn the_selected_estimator_publishes() {
        let mut world = World::new();
        let robot = crate::systems::spawn_robot(&mut world, Pose2::default());
        world
            .entity_mut(robot)
            .insert(OdometryPose(Pose2::new(1.0, 2.0, 0.5)));
        let mut schedule = Schedule::default();
        schedule.configure_sets(RobotSystems::Estimate);
        add_estimator_systems(&mut schedule);
        world.insert_resource(EstimatorKind::Odometry);
        schedule.run(&mut world);
        assert_eq!(
            world.get::<EstimatedPose>(robot).map(|p| p.0),
            Some(Pose2::new(1.0, 2.0, 0.5))
        );
    }

    #[test]
    fn estimator_streams_are_named_apart() {
        assert_eq!(EstimatorKind::Odometry.stream_name(), "estimator/odometry");
        assert_ne!(
            EstimatorKind::Odometry.stream_name(),
            crate::sim::SIM_STREAM
        );
    }
}
