//! Thin systems: move data between components and call the pure algorithms.

pub mod camera;
pub mod console;
pub mod estimators;
pub mod follower;
pub mod forklift;
pub mod guard;
pub mod localize_turn;
pub mod map_save;
pub mod mission;
pub mod odometry;
pub mod planning;
pub mod record;
pub mod recording;
pub mod run_series;
pub mod teleop;
pub mod watchdog;

use crate::components::*;
use crate::geometry::Pose2;
use crate::resources::RunSeed;
use crate::schedule::{ControlSteps, RobotPlugin, RobotSystems};
use bevy_ecs::prelude::*;

pub use estimators::{EstimateSteps, EstimatorKind, EstimatorSetup};
pub use mission::{Mission, MissionKind, MissionStatus};
pub use record::{RunStats, TRAJECTORY_HEADER, TrajectoryRecorder};

/// Spawn the robot entity with every core component, at `start` in the estimator's frame.
pub fn spawn_robot(world: &mut World, start: Pose2) -> Entity {
    world
        .spawn((
            Robot,
            OdometryPose(start),
            WheelOdometryPose(start),
            EstimatedPose(start),
            WheelEncoders::default(),
            MeasuredWheelSpeeds::default(),
            Imu::default(),
            LidarScan::default(),
            (
                VelocityCommand::default(),
                WheelSpeedCommand::default(),
                MotorDuty::default(),
                Path::default(),
                PathProgress::default(),
                odometry::OdometryState::default(),
                OdometryHistory::default(),
                follower::FollowerState::default(),
                LinkHealth::default(),
            ),
        ))
        .id()
}

/// The stack that is the same on the simulated and the real robot: estimation, missions,
/// path following and recording. Needs the config resources, a `Clock`, a `Mission`, a
/// `TrajectoryRecorder` and the `RunSeed` (0 when absent), from which it derives the
/// estimator's own random stream (`EstimatorRng`).
pub struct CorePlugin<'a> {
    /// Which estimator publishes `EstimatedPose`.
    pub estimator: EstimatorKind,
    /// What its set-up needs.
    pub setup: EstimatorSetup<'a>,
}

impl RobotPlugin for CorePlugin<'_> {
    fn build(&self, world: &mut World, schedule: &mut Schedule) {
        let seed = world.get_resource::<RunSeed>().map_or(0, |s| s.0);
        world.init_resource::<RunStats>();
        world.init_resource::<run_series::RunSeries>();
        world.init_resource::<planning::Planning>();
        world.init_resource::<watchdog::Watchdog>();
        world.init_resource::<guard::Guard>();
        world.init_resource::<crate::missions::PlanRequest>();
        world.init_resource::<crate::missions::PlanReply>();
        estimators::configure_estimate_steps(schedule);
        estimators::add_estimator(self.estimator, seed, world, schedule, &self.setup);
        camera::add_camera(world, schedule, self.setup.robot);
        schedule.add_systems((
            odometry::odometry_system.in_set(EstimateSteps::Odometry),
            teleop::teleop_keys_system.in_set(RobotSystems::Sense),
            mission::link_health_mission_system.in_set(RobotSystems::Estimate),
            (
                planning::planning_refresh_system,
                mission::mission_system,
                planning::planning_system,
                mission::mission_answer_system,
                watchdog::watchdog_system,
            )
                .chain()
                .in_set(RobotSystems::Plan),
            (
                follower::follow_path_system,
                localize_turn::localize_turn_system,
                teleop::teleop_control_system,
                forklift::forklift_control_system,
            )
                .chain()
                .in_set(ControlSteps::Command),
            guard::guard_system.in_set(ControlSteps::Guard),
            (record::record_system, run_series::run_series_system).in_set(RobotSystems::Record),
        ));
    }
}
