//! Replay: a recorded run's sensor inputs (`/raw/*` of `run.mcap`) supplied as Sense, tick by
//! tick, so the core runs unchanged on what the robot sensed. With the configuration, seed,
//! start pose and mission the recording holds, the core computes exactly what it computed
//! then (the determinism contract, `tests/system/replay.rs`). A ROS 2 bag ([`bag`]) plays
//! through the same feed, with odometry poses in place of encoder readings.

pub mod bag;

use crate::components::*;
use crate::recording::raw::{
    CLOCK_TOPIC, ENCODERS_TOPIC, IMU_TOPIC, LINK_TOPIC, RawClock, RawEncoders, RawImu, RawLink,
    RawScan, SCAN_TOPIC,
};
use crate::recording::{CONFIG_METADATA, FORMAT, RUN_METADATA};
use crate::resources::Clock;
use crate::schedule::{RobotPlugin, RobotSystems};
use bevy_ecs::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;

/// Why a recording cannot be replayed.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {message}")]
pub struct ReplayError {
    /// The recording.
    pub file: String,
    /// What is wrong with it.
    pub message: String,
}

/// Sense inputs of one recorded tick.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReplayTick {
    /// The clock after Sense.
    pub clock: Option<RawClock>,
    /// A new encoder reading.
    pub encoders: Option<RawEncoders>,
    /// A new gyro reading.
    pub imu: Option<RawImu>,
    /// A new lidar revolution.
    pub scan: Option<LidarScan>,
    /// New odometry poses (time s, pose), oldest first, from a platform without encoders (a
    /// bag's `/odom`); empty for botlab's own recordings.
    pub odometry: Vec<(f64, crate::geometry::Pose2)>,
    /// A new link health report.
    pub link: Option<LinkHealth>,
}

/// A recording read back: its metadata and its ticks.
#[derive(Clone, Debug, Default)]
pub struct Recording {
    /// The run's labels ([`RUN_METADATA`]).
    pub run: BTreeMap<String, String>,
    /// Config file name → text ([`CONFIG_METADATA`]).
    pub configs: BTreeMap<String, String>,
    /// Ticks in order, each with its clock.
    pub ticks: Vec<ReplayTick>,
}

impl Recording {
    /// A run label, or an error naming it.
    pub fn label(&self, file: &Path, key: &str) -> Result<&str, ReplayError> {
        self.run
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| error(file, format!("metadata `{RUN_METADATA}` has no `{key}`")))
    }

    /// A run label parsed as a number (or anything `FromStr`), or an error naming it.
    pub fn parsed<T: std::str::FromStr>(&self, file: &Path, key: &str) -> Result<T, ReplayError> {
        let text = self.label(file, key)?;
        text.parse().map_err(|_| {
            error(
                file,
                format!("metadata `{RUN_METADATA}`: `{key}` = `{text}` is not valid"),
            )
        })
    }
}

fn error(file: &Path, message: impl Into<String>) -> ReplayError {
    ReplayError {
        file: file.display().to_string(),
        message: message.into(),
    }
}

/// Read `file`: its metadata and every `/raw/*` message, grouped by tick.
pub fn load_recording(file: &Path) -> Result<Recording, ReplayError> {
    let bytes = std::fs::read(file).map_err(|e| error(file, e.to_string()))?;
    parse_recording(&bytes, file)
}

/// The summary section of a recording in memory, or why there is none (shared by replay and
/// `botlab render`).
pub fn read_summary(bytes: &[u8]) -> Result<mcap::read::Summary, String> {
    mcap::read::Summary::read(bytes)
        .map_err(|e| format!("not a readable MCAP file: {e}"))?
        .ok_or_else(|| {
            "the MCAP file has no summary section (was the run killed before it finished?)".into()
        })
}

/// [`load_recording`] of bytes in memory (`file` names them in errors).
pub fn parse_recording(bytes: &[u8], file: &Path) -> Result<Recording, ReplayError> {
    let summary = read_summary(bytes).map_err(|message| error(file, message))?;
    let mut recording = Recording::default();
    for index in &summary.metadata_indexes {
        let metadata = mcap::read::metadata(bytes, index)
            .map_err(|e| error(file, format!("metadata `{}`: {e}", index.name)))?;
        match metadata.name.as_str() {
            RUN_METADATA => recording.run = metadata.metadata,
            CONFIG_METADATA => recording.configs = metadata.metadata,
            _ => {}
        }
    }
    match recording.run.get("format") {
        Some(format) if format == FORMAT => {}
        Some(other) => {
            return Err(error(
                file,
                format!("recording format `{other}`, this botlab reads `{FORMAT}`"),
            ));
        }
        None => {
            return Err(error(
                file,
                format!("no `{RUN_METADATA}` metadata: not a botlab recording"),
            ));
        }
    }
    let mut ticks: BTreeMap<u64, ReplayTick> = BTreeMap::new();
    let stream = mcap::MessageStream::new(bytes)
        .map_err(|e| error(file, format!("not a readable MCAP file: {e}")))?;
    for (n, message) in stream.enumerate() {
        let message = message.map_err(|e| error(file, format!("message {n}: {e}")))?;
        let topic = message.channel.topic.as_str();
        let bad = |e: serde_json::Error| error(file, format!("{topic} message {n}: {e}"));
        match topic {
            CLOCK_TOPIC => {
                let clock: RawClock = serde_json::from_slice(&message.data).map_err(bad)?;
                ticks.entry(clock.tick).or_default().clock = Some(clock);
            }
            ENCODERS_TOPIC => {
                let reading: RawEncoders = serde_json::from_slice(&message.data).map_err(bad)?;
                ticks.entry(reading.tick).or_default().encoders = Some(reading);
            }
            IMU_TOPIC => {
                let reading: RawImu = serde_json::from_slice(&message.data).map_err(bad)?;
                ticks.entry(reading.tick).or_default().imu = Some(reading);
            }
            SCAN_TOPIC => {
                let scan: RawScan = serde_json::from_slice(&message.data).map_err(bad)?;
                ticks.entry(scan.tick).or_default().scan = Some(LidarScan {
                    ranges_m: scan.ranges_m.into_owned(),
                    angles_rad: scan.angles_rad.into_owned(),
                    quality: scan.quality.into_owned(),
                    times_s: scan.times_s.into_owned(),
                    sequence: scan.sequence,
                });
            }
            LINK_TOPIC => {
                let report: RawLink = serde_json::from_slice(&message.data).map_err(bad)?;
                ticks.entry(report.tick).or_default().link = Some(report.health);
            }
            _ => {}
        }
    }
    for (tick, inputs) in &ticks {
        if inputs.clock.is_none() {
            return Err(error(
                file,
                format!("tick {tick} has sensor data but no {CLOCK_TOPIC} message"),
            ));
        }
    }
    recording.ticks = ticks.into_values().collect();
    if recording.ticks.is_empty() {
        return Err(error(
            file,
            format!("no {CLOCK_TOPIC} messages: nothing to replay"),
        ));
    }
    Ok(recording)
}

/// The recorded ticks still to play.
#[derive(Resource, Debug, Default)]
pub struct ReplayFeed {
    ticks: Vec<ReplayTick>,
    next: usize,
    pose_odometry: bool,
    odometry_batches: u64,
}

impl ReplayFeed {
    /// A feed of `ticks`, from the first.
    pub fn new(ticks: Vec<ReplayTick>) -> Self {
        Self {
            ticks,
            next: 0,
            pose_odometry: false,
            odometry_batches: 0,
        }
    }

    /// A feed whose odometry comes as poses (the ticks' `odometry`), not encoder counts: the
    /// robot gets an [`OdometryInput`] that the odometry system takes instead.
    pub fn with_pose_odometry(ticks: Vec<ReplayTick>) -> Self {
        Self {
            pose_odometry: true,
            ..Self::new(ticks)
        }
    }

    /// The clock of the last tick (where a replay ends), s.
    pub fn end_s(&self) -> f64 {
        self.ticks
            .last()
            .and_then(|t| t.clock)
            .map_or(0.0, |c| c.now_s)
    }

    /// Ticks not yet played.
    pub fn remaining(&self) -> usize {
        self.ticks.len() - self.next
    }
}

/// Supplies Sense (clock, encoders, gyro, lidar, link health) from the [`ReplayFeed`] in the world (an
/// empty one if none); Actuate goes nowhere.
pub struct ReplayPlugin;

impl RobotPlugin for ReplayPlugin {
    fn build(&self, world: &mut World, schedule: &mut Schedule) {
        world.init_resource::<ReplayFeed>();
        if world.resource::<ReplayFeed>().pose_odometry {
            let robots: Vec<Entity> = world
                .query_filtered::<Entity, With<Robot>>()
                .iter(world)
                .collect();
            for robot in robots {
                world.entity_mut(robot).insert(OdometryInput::default());
            }
        }
        schedule.add_systems(replay_sense_system.in_set(RobotSystems::Sense));
    }
}

/// Sense: the next recorded tick's clock and readings. After the last tick the clock stops.
pub fn replay_sense_system(
    mut clock: ResMut<Clock>,
    mut feed: ResMut<ReplayFeed>,
    mut query: Query<
        (
            &mut WheelEncoders,
            &mut Imu,
            &mut LidarScan,
            Option<&mut OdometryInput>,
            Option<&mut LinkHealth>,
        ),
        With<Robot>,
    >,
) {
    let feed = &mut *feed;
    let Some(tick) = feed.ticks.get_mut(feed.next) else {
        return;
    };
    feed.next += 1;
    if let Some(c) = tick.clock {
        clock.tick = c.tick;
        clock.now_s = c.now_s;
    }
    if !tick.odometry.is_empty() {
        feed.odometry_batches += 1;
    }
    for (mut encoders, mut imu, mut scan, input, health) in &mut query {
        if let (Some(report), Some(mut health)) = (tick.link.take(), health) {
            *health = report;
        }
        if let Some(e) = tick.encoders {
            *encoders = WheelEncoders {
                left_ticks: e.left_ticks,
                right_ticks: e.right_ticks,
                time_s: e.time_s,
                sequence: e.sequence,
            };
        }
        if let Some(i) = tick.imu {
            *imu = Imu {
                gyro_z_rad_s: i.gyro_z_rad_s,
                time_s: i.time_s,
                sequence: i.sequence,
            };
        }
        if let Some(s) = tick.scan.take() {
            *scan = s;
        }
        if let Some(mut input) = input
            && !tick.odometry.is_empty()
        {
            input.poses = std::mem::take(&mut tick.odometry);
            input.sequence = feed.odometry_batches;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn garbage_and_truncated_files_are_errors_naming_the_file() {
        let file = Path::new("bad.mcap");
        let err = parse_recording(b"not an mcap file", file).unwrap_err();
        assert_eq!(err.file, "bad.mcap");
        assert!(err.message.contains("MCAP"), "{}", err.message);
        let err = parse_recording(b"\x89MCAP0\r\n", file).unwrap_err();
        assert!(!err.message.is_empty());
    }
}
