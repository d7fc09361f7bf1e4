//! The hardware plugin: the real robot behind the same components as the simulator.
//! Sense copies what the link threads received into the sensor components (never blocking on
//! a port), the encoder counts turned by the board's encoder section into forward-positive
//! counts with their resolution, and the wheel speeds they measure; Actuate hands the velocity
//! command to the MBot link and writes the wheel speeds it asks the board for.

use super::board::BoardGeneration;
use super::gripper_link::GripperHandle;
use super::lidar_link::{LidarHandle, revolution_scan};
use super::mbot_link::MbotHandle;
use crate::components::*;
use crate::config::{CalibrationConfig, EncoderSpec, RobotConfig};
use crate::resources::Clock;
use crate::schedule::{RobotPlugin, RobotSystems};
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
            // The clock first: a camera's frames are stamped on it.
            (hardware_sense_system, hardware_forklift_sense_system)
                .chain()
                .in_set(RobotSystems::Sense)
                .before(crate::systems::camera::camera_feed_system),
            (hardware_actuate_system, hardware_forklift_actuate_system)
                .chain()
                .in_set(RobotSystems::Actuate),
        ));
    }
}

/// Sense: wall clock, each link's health (`LinkHealth`: the core decides what a loss means),
/// then the newest encoder, IMU and lidar data from the link threads.
pub fn hardware_sense_system(
    mut clock: ResMut<Clock>,
    robot: Res<RobotConfig>,
    mut links: ResMut<HardwareLinks>,
    mut query: Query<
        (
            &mut WheelEncoders,
            &mut MeasuredWheelSpeeds,
            &mut Imu,
            &mut LidarScan,
            &mut LinkHealth,
        ),
        With<Robot>,
    >,
) {
    clock.tick += 1;
    clock.now_s = links.started.elapsed().as_secs_f64();
    let status = links.mbot.status();
    let since_start = |t: Instant| t.saturating_duration_since(links.started).as_secs_f64();
    let mut lidar_status = links.lidar.as_ref().map(LidarHandle::status);
    let lidar = lidar_status.as_mut().and_then(|l| l.latest.take());
    let gripper_status = links.gripper.as_ref().map(GripperHandle::status);
    for (mut encoders, mut measured, mut imu, mut scan, mut health) in &mut query {
        let now_s = clock.now_s;
        let mbot = device_link(
            health.mbot.as_ref(),
            now_s,
            LinkReport {
                running: status.running,
                connected: status.connected,
                generation: status.disconnects,
                last_error: status.last_error.as_deref(),
            },
        );
        let lidar_link = lidar_status.as_ref().map(|l| {
            device_link(
                health.lidar.as_ref(),
                now_s,
                LinkReport {
                    running: l.running,
                    // Spinning up on the first connection is not a loss.
                    connected: l.scanning || (l.restarts == 0 && l.last_error.is_none()),
                    generation: l.restarts,
                    last_error: l.last_error.as_deref(),
                },
            )
        });
        let forklift = gripper_status.as_ref().map(|g| {
            device_link(
                health.forklift.as_ref(),
                now_s,
                LinkReport {
                    running: g.running,
                    connected: g.connected || (g.reopens == 0 && g.last_error.is_none()),
                    generation: g.reopens,
                    last_error: g.last_error.as_deref(),
                },
            )
        });
        let next = LinkHealth {
            mbot: Some(mbot),
            lidar: lidar_link,
            forklift,
        };
        // Written only on a change, so that change detection means a new report.
        if *health != next {
            *health = next;
        }
        if let Some((e, received)) = status.encoders
            && status.encoder_frames != links.seen_encoder_frames
        {
            // `encoders` is restart-only: the section stays the one the run started with.
            let encoder: &EncoderSpec = links.board.encoder(&robot.encoders);
            let (left_counts, right_counts) = encoder.signed_ticks(e.left_ticks, e.right_ticks);
            let reading = WheelEncoders {
                left_counts,
                right_counts,
                counts_per_revolution: encoder.counts_per_revolution,
                time_s: since_start(received),
                sequence: encoders.sequence + 1,
            };
            measured.update(&encoders, &reading);
            *encoders = reading;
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

/// What a link thread says of its port.
#[derive(Clone, Copy, Debug)]
pub struct LinkReport<'a> {
    /// The thread runs.
    pub running: bool,
    /// The port is open (or still opening for the first time).
    pub connected: bool,
    /// Losses so far: the connection's generation.
    pub generation: u64,
    /// The link's last error.
    pub last_error: Option<&'a str>,
}

/// A link's health from its thread's report, keeping when a loss began from `previous`.
pub fn device_link(previous: Option<&DeviceLink>, now_s: f64, report: LinkReport) -> DeviceLink {
    let state = if !report.running {
        LinkState::Stopped(match report.last_error {
            Some(e) => format!("its thread ended (last error: {e})"),
            None => "its thread ended".into(),
        })
    } else if report.connected {
        LinkState::Connected
    } else {
        let since_s = match previous.map(|p| &p.state) {
            Some(LinkState::Lost { since_s }) => *since_s,
            _ => now_s,
        };
        LinkState::Lost { since_s }
    };
    DeviceLink {
        state,
        generation: report.generation,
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

/// Actuate: apply the calibrated per-wheel command correction, hand the body velocity of the
/// corrected wheel speeds to the MBot link (which sends it at the board's rate, or zero when
/// stale) and write those wheel speeds as the board's targets (`WheelSpeedCommand`).
pub fn hardware_actuate_system(
    links: Res<HardwareLinks>,
    robot: Res<RobotConfig>,
    calibration: Res<CalibrationConfig>,
    mut query: Query<(&VelocityCommand, &mut WheelSpeedCommand), With<Robot>>,
) {
    for (command, mut wheels) in &mut query {
        let corrected = corrected_wheel_speeds(
            &robot,
            &calibration,
            command.linear_m_s,
            command.angular_rad_s,
        );
        *wheels = WheelSpeedCommand {
            left_rad_s: corrected.left_rad_s,
            right_rad_s: corrected.right_rad_s,
        };
        let (v, w) = robot.geometry().wheels_to_body(corrected);
        links.mbot.set_velocity(v as f32, w as f32);
    }
}

/// The wheel speeds to ask the board for so that the wheels turn as `linear, angular` asks,
/// given the calibrated per-wheel gain and offset of the board's own wheel loop.
pub fn corrected_wheel_speeds(
    robot: &RobotConfig,
    calibration: &CalibrationConfig,
    linear_m_s: f64,
    angular_rad_s: f64,
) -> crate::algorithms::kinematics::WheelSpeeds {
    let wheels = robot.geometry().body_to_wheels(linear_m_s, angular_rad_s);
    crate::algorithms::kinematics::WheelSpeeds {
        left_rad_s: calibration.left_command.apply(wheels.left_rad_s),
        right_rad_s: calibration.right_command.apply(wheels.right_rad_s),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(running: bool, connected: bool, generation: u64) -> LinkReport<'static> {
        LinkReport {
            running,
            connected,
            generation,
            last_error: Some("port gone"),
        }
    }

    #[test]
    fn a_loss_keeps_its_start_and_a_reconnect_its_generation() {
        let up = device_link(None, 0.0, report(true, true, 0));
        assert_eq!(up, DeviceLink::connected());
        let lost = device_link(Some(&up), 2.0, report(true, false, 1));
        assert_eq!(lost.state, LinkState::Lost { since_s: 2.0 });
        let still = device_link(Some(&lost), 3.5, report(true, false, 1));
        assert_eq!(
            still.state,
            LinkState::Lost { since_s: 2.0 },
            "since the loss"
        );
        let back = device_link(Some(&still), 4.0, report(true, true, 1));
        assert_eq!((back.state, back.generation), (LinkState::Connected, 1));
        let ended = device_link(Some(&up), 5.0, report(false, false, 1));
        assert_eq!(
            ended.stopped(),
            Some("its thread ended (last error: port gone)")
        );
    }
}
