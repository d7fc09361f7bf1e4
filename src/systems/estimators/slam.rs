//! The `slam` estimator: the particle filter localizes against the map being built, then
//! the mapper integrates the scan from each beam's localized pose (Map stage).

use super::particle_filter::{ParticleFilterRole, add_particle_filter, refresh_likelihood};
use super::{EstimatorCapabilities, EstimatorNeeds, EstimatorPlugin, EstimatorSetup};
use crate::algorithms::mapping::{BeamDirections, BeamPoses, integrate_scan};
use crate::components::*;
use crate::config::{RobotConfig, SlamConfig};
use crate::geometry::Pose2;
use crate::schedule::RobotSystems;
use bevy_ecs::prelude::*;

/// Particle-filter SLAM.
pub struct Slam;

impl EstimatorPlugin for Slam {
    fn name(&self) -> &'static str {
        "slam"
    }

    fn about(&self) -> &'static str {
        "Particle-filter SLAM: localize against the map being built, then update it"
    }

    fn needs(&self) -> EstimatorNeeds {
        EstimatorNeeds {
            known_map: false,
            global_init: false,
        }
    }

    fn capabilities(&self) -> EstimatorCapabilities {
        EstimatorCapabilities {
            builds_map: true,
            has_map: true,
            particle_filter: true,
        }
    }

    fn build(&self, world: &mut World, schedule: &mut Schedule, setup: &EstimatorSetup) {
        // SLAM starts where the robot is: its map's frame is the start frame.
        add_particle_filter(
            world,
            schedule,
            setup,
            ParticleFilterRole::Mapping,
            None,
            FilterInit::AtStart,
        );
        schedule.add_systems(slam_mapping_system.in_set(RobotSystems::Map));
    }
}

/// SLAM's Map stage: integrate each new scan into the robot's map from the localized pose of
/// each beam (moving-scan correction), then refresh the likelihood field.
pub fn slam_mapping_system(
    config: Res<SlamConfig>,
    robot: Res<RobotConfig>,
    mut directions: Local<BeamDirections>,
    mut query: Query<
        (
            &LidarScan,
            &mut ParticleFilter,
            &mut RobotMap,
            &mut MapLikelihood,
        ),
        With<Robot>,
    >,
) {
    for (scan, mut filter, mut map, mut likelihood) in &mut query {
        let filter = &mut *filter;
        if filter.step == FilterStep::NoScan || filter.estimate.is_none() {
            continue;
        }
        filter.beam_map_poses.clear();
        for i in 0..filter.beam_odometry.len() {
            let odometry = filter.beam_odometry[i];
            let pose = filter.map_pose_of(&odometry).unwrap_or(odometry);
            filter.beam_map_poses.push(pose);
        }
        let n = scan.common_len().min(filter.beam_map_poses.len());
        directions.update(&scan.angles_rad[..n]);
        integrate_scan(
            &mut map.grid,
            &scan.ranges_m[..n],
            &directions,
            &robot.lidar_mount,
            BeamPoses::PerBeam(&filter.beam_map_poses[..n]),
            &config.mapping,
        );
        map.revision += 1;
        refresh_likelihood(&mut likelihood, &map, &config, &config.filter.sensor);
    }
}

/// The geometry of the map SLAM builds on the robot: `slam.ron`'s size, centred on `start`.
pub fn slam_map_geometry(config: &SlamConfig, start: &Pose2) -> crate::map::GridGeometry {
    let m = &config.map;
    let width = (m.width_m / m.resolution_m).round().max(1.0) as usize;
    let height = (m.height_m / m.resolution_m).round().max(1.0) as usize;
    crate::map::GridGeometry::new(
        start.x_m - 0.5 * width as f64 * m.resolution_m,
        start.y_m - 0.5 * height as f64 * m.resolution_m,
        width,
        height,
        m.resolution_m,
    )
}
