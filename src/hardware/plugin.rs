//! The hardware plugin: the real robot behind the same components as the simulator.
//! Sense copies what the link threads received into the sensor components (never blocking on
//! a port); Actuate hands the velocity command to the MBot link.

use super::board::BoardGeneration;
use super::gripper_link::GripperHandle;
use super::lidar_link::{LidarHandle, revolution_scan};
use super::mbot_link::MbotHandle;
use crate::components::*;
use crate::config::{CalibrationConfig, RobotConfig};
use crate::resources::Clock;
use crate::schedule::{RobotPlugin, RobotSystems};
use crate::systems::odometry::OdometryState;
use crate::systems::{Mission, MissionStatus};
use bevy_ecs::prelude::*;
use std::time::Instant;

/// The links the schedule talks to, and what it has already copied from them.
#[derive(Resource, Clone)]
pub struct HardwareLinks {
    /// MBot control board.
    pub mbot: MbotHandle,
    /// RPLidar, if connected.
    pub lidar: Option<LidarHandle>,
    /// Forklift servo, if connected.
    pub gripper: Option<GripperHandle>,
    /// The control board's firmware generation, detected at connect.
    pub board: BoardGeneration,
    /// Time zero of the schedule clock.
    pub started: Instant,
    /// Lidar rotation period for per-beam timestamps, s: measured between revolutions
    /// (starts at the RPLidar A1's nominal 5.5 Hz).
    pub lidar_period_s: f64,
    last_lidar_received: Option<Instant>,
    seen_encoder_frames: u64,
    seen_imu_frames: u64,
    seen_lidar_sequence: u64,
    seen_disconnects: u64,
}

impl HardwareLinks {
    /// Links with nothing copied yet.
    pub fn new(
        mbot: MbotHandle,
        lidar: Option<LidarHandle>,
        gripper: Option<GripperHandle>,
        board: BoardGeneration,
        started: Instant,
    ) -> Self {
        Self {
            mbot,
            lidar,
            gripper,
            board,
            started,
            lidar_period_s: 1.0 / 5.5,
            last_lidar_received: None,
            seen_encoder_frames: 0,
            seen_imu_frames: 0,
            seen_lidar_sequence: 0,
            seen_disconnects: 0,
        }
    }
}

/// The real robot.
pub struct HardwarePlugin {
    /// Its links.
    pub links: HardwareLinks,
}

impl RobotPlugin for HardwarePlugin {
    fn build(&self, world: &mut World, schedule: &mut Schedule) {
        world.insert_resource(self.links.clone());
        world.insert_resource(self.links.board);
        if self.links.gripper.is_some() {
            let params = world.resource::<RobotConfig>().forklift;
            let robots: Vec<Entity> = world
                .query_filtered::<Entity, With<Robot>>()
                .iter(world)
                .collect();
            for robot in robots {
                world.entity_mut(robot).insert(ForkliftBundle::new(&params));
            }
        }
        schedule.add_systems((
            (hardware_sense_system, hardware_forklift_sense_system)
                .chain()
                .in_set(RobotSystems::Sense),
            (hardware_actuate_system, hardware_forklift_actuate_system)
                .chain()
                .in_set(RobotSystems::Actuate),
        ));
    }
}

/// Sense: wall clock, then the newest encoder, IMU and lidar data from the link threads.
pub fn hardware_sense_system(
    mut clock: ResMut<Clock>,
    mut links: ResMut<HardwareLinks>,
    mission: Option<ResMut<Mission>>,
    mut query: Query<
        (
            &mut WheelEncoders,
            &mut Imu,
            &mut LidarScan,
            &mut OdometryState,
        ),
        With<Robot>,
    >,
) {
    clock.tick += 1;
    clock.now_s = links.started.elapsed().as_secs_f64();
    let status = links.mbot.status();
    if !status.running
        && let Some(mut mission) = mission
        && !mission.status.is_finished()
    {
        tracing::error!("mbot: the link thread stopped; failing the mission");
        mission.status = MissionStatus::Failed("the MBot link thread stopped".into());
    }
    let since_start = |t: Instant| t.saturating_duration_since(links.started).as_secs_f64();
    let lidar = links.lidar.as_ref().and_then(|l| l.status().latest);
    for (mut encoders, mut imu, mut scan, mut odometry) in &mut query {
        if status.disconnects != links.seen_disconnects {
            // A reconnected board may have restarted its counters: take a new reference.
            odometry.forget_reference();
        }
        if let Some((e, received)) = status.encoders
            && status.encoder_frames != links.seen_encoder_frames
        {
            *encoders = WheelEncoders {
                left_ticks: e.left_ticks,
                right_ticks: e.right_ticks,
                time_s: since_start(received),
                sequence: encoders.sequence + 1,
            };
        }
        if let Some((i, received)) = status.imu
            && status.imu_frames != links.seen_imu_frames
            && i.gyro_z_rad_s.is_finite()
        {
            *imu = Imu {
                gyro_z_rad_s: f64::from(i.gyro_z_rad_s),
                time_s: since_start(received),
                sequence: imu.sequence + 1,
            };
        }
        if let Some(rev) = &lidar
            && rev.sequence != links.seen_lidar_sequence
        {
            let end = since_start(rev.received);
            *scan = revolution_scan(
                &rev.revolution,
                end,
                links.lidar_period_s,
                scan.sequence + 1,
            );
        }
    }
    links.seen_encoder_frames = status.encoder_frames;
    links.seen_imu_frames = status.imu_frames;
    links.seen_disconnects = status.disconnects;
    if let Some(rev) = lidar
        && rev.sequence != links.seen_lidar_sequence
    {
        if let Some(last) = links.last_lidar_received {
            let measured = rev.received.saturating_duration_since(last).as_secs_f64();
            // One revolution apart (not a gap after a restart): follow the real spin rate.
            if (0.05..1.0).contains(&measured) && rev.sequence == links.seen_lidar_sequence + 1 {
                links.lidar_period_s += 0.2 * (measured - links.lidar_period_s);
            }
        }
        links.last_lidar_received = Some(rev.received);
        links.seen_lidar_sequence = rev.sequence;
    }
}

/// Sense: the forklift servo's newest reading (none while the servo does not answer, which
/// the state machine turns into a fault after its timeout).
pub fn hardware_forklift_sense_system(
    links: Res<HardwareLinks>,
    mut query: Query<&mut ForkliftFeedback, With<Robot>>,
) {
    let Some(gripper) = &links.gripper else {
        return;
    };
    let status = gripper.status();
    for mut feedback in &mut query {
        if feedback.sequence != status.readings {
            feedback.latest = status.feedback;
            feedback.sequence = status.readings;
        }
    }
}

/// Actuate: goal and torque to the forklift link.
pub fn hardware_forklift_actuate_system(
    links: Res<HardwareLinks>,
    query: Query<&ForkliftServoCommand, With<Robot>>,
) {
    if let Some(gripper) = &links.gripper {
        for command in &query {
            gripper.set_output(command.0);
        }
    }
}

/// Actuate: apply the calibrated per-wheel command correction and hand the body velocity to
/// the MBot link (which sends it at the board's rate, or zero when stale).
pub fn hardware_actuate_system(
    links: Res<HardwareLinks>,
    robot: Res<RobotConfig>,
    calibration: Res<CalibrationConfig>,
    query: Query<&VelocityCommand, With<Robot>>,
) {
    for command in &query {
        let (v, w) = corrected_body_velocity(
            &robot,
            &calibration,
            command.linear_m_s,
            command.angular_rad_s,
        );
        links.mbot.set_velocity(v as f32, w as f32);
    }
}

/// The body velocity to send so that the wheels turn as `linear, angular` asks, given the
/// calibrated per-wheel gain and offset of the board's own wheel loop.
pub fn corrected_body_velocity(
    robot: &RobotConfig,
    calibration: &CalibrationConfig,
    linear_m_s: f64,
    angular_rad_s: f64,
) -> (f64, f64) {
    let geometry = robot.geometry();
    let wheels = geometry.body_to_wheels(linear_m_s, angular_rad_s);
    let corrected = crate::algorithms::kinematics::WheelSpeeds {
        left_rad_s: calibration.left_command.apply(wheels.left_rad_s),
        right_rad_s: calibration.right_command.apply(wheels.right_rad_s),
    };
    geometry.wheels_to_body(corrected)
}
