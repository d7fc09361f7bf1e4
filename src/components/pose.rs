use crate::geometry::Pose2;
use bevy_ecs::prelude::Component;

/// Marks the robot entity.
#[derive(Component, Clone, Copy, Debug, Default)]
pub struct Robot;

/// Gyro-fused odometry (gyrodometry) pose: the dead-reckoning input of every estimator.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub struct OdometryPose(pub Pose2);

/// Wheel-only odometry pose, kept for diagnostics.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub struct WheelOdometryPose(pub Pose2);

/// The pose the chosen estimator publishes; planners and controllers read only this.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub struct EstimatedPose(pub Pose2);
