//! Replay: a recorded run's sensor inputs (`/raw/*` of `run.mcap`) supplied as Sense, tick by
//! tick, so the core runs unchanged on what the robot sensed. With the configuration, seed,
//! start pose and mission the recording holds, the core computes exactly what it computed
//! then (the determinism contract, `tests/system/replay.rs`). A ROS 2 bag ([`bag`]) plays
//! through the same feed, with odometry poses in place of encoder readings. Like the other
//! platforms, replay writes the measured wheel speeds with each encoder reading and, in
//! Actuate, the wheel targets of the body command (what a control board would be asked).

pub mod bag;
pub mod camera;
pub mod carmen;

use crate::components::*;
use crate::config::{EncoderSpec, RobotConfig};
use crate::recording::camera::CAMERA_TOPIC;
use crate::recording::raw::{
    CLOCK_TOPIC, ENCODERS_TOPIC, IMU_TOPIC, LINK_TOPIC, RawClock, RawEncoders, RawImu, RawLink,
    RawScan, RawScanMessage, RawTickMessage, SCAN_TOPIC, TICK_TOPIC,
};
use crate::recording::{BOARD_COUNT_FORMATS, CONFIG_METADATA, READABLE_FORMATS, RUN_METADATA};
use crate::resources::Clock;
use crate::schedule::{RobotPlugin, RobotSystems};
use bevy_ecs::prelude::*;
use prost::Message as _;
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
    /// A new encoder reading, as Sense hands it to the core (until
    /// [`Recording::resolve_board_counts`], formats 1 and 2's hold the board's own counts).
    pub encoders: Option<WheelEncoders>,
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
    /// Formats 1 and 2 recorded the control board's own counts (its polarity) without their
    /// resolution: the ticks' readings hold them as recorded, with no resolution, until
    /// [`Recording::resolve_board_counts`] turns them with the recorded board's encoders.
    pub board_counts: bool,
    /// For a file without its summary (a run cut off): how much of it was read.
    pub recovered: Option<Recovered>,
    /// The camera's recorded frames (`/camera`), in file order.
    pub frames: Vec<camera::RecordedFrame>,
}

impl Recording {
    /// A run label, or an error naming it.
    pub fn label(&self, file: &Path, key: &str) -> Result<&str, ReplayError> {
        self.run
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| error(file, format!("metadata `{RUN_METADATA}` has no `{key}`")))
    }

    /// Turn the board counts of a format 1 or 2 recording into the readings the core got,
    /// with `board`, the encoder section of the board the recording names (`board` label).
    /// Nothing to do for format 3, whose readings are already the core's.
    pub fn resolve_board_counts(&mut self, board: &EncoderSpec) {
        if !self.board_counts {
            return;
        }
        for reading in self.ticks.iter_mut().filter_map(|t| t.encoders.as_mut()) {
            let (left, right) = board.signed_ticks(reading.left_counts, reading.right_counts);
            reading.left_counts = left;
            reading.right_counts = right;
            reading.counts_per_revolution = board.counts_per_revolution;
        }
        self.board_counts = false;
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

/// `n` beams `increment_rad` apart must make one sweep of under a full turn: past a full turn
/// beams would fold onto each other (a scan of a bag or a log that says otherwise is refused).
pub(crate) fn check_one_sweep(n: usize, increment_rad: f64) -> Result<(), String> {
    if n > 1
        && (increment_rad == 0.0 || increment_rad.abs() * (n - 1) as f64 >= std::f64::consts::TAU)
    {
        return Err(format!(
            "{n} beams {increment_rad} rad apart do not make one sweep of under a full turn"
        ));
    }
    Ok(())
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

/// The bytes an MCAP file starts and ends with.
pub const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// An MCAP file in memory, opened for reading (shared by replay and `botlab render`): its
/// metadata records, and whether it is whole. A file without its summary (a run killed, or
/// its power cut, before it closed the recording) is read from its start: every complete
/// record up to where it was cut off.
pub struct McapFile<'a> {
    bytes: &'a [u8],
    /// The metadata records, by name.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Whether the file has its summary and footer.
    pub complete: bool,
}

/// What a file without its summary held.
#[derive(Clone, Debug, PartialEq)]
pub struct Recovered {
    /// Messages read, those of its complete chunks.
    pub messages: usize,
    /// Log time of the last of them, s (0 if none).
    pub end_s: f64,
}

impl Recovered {
    /// The log line that says so.
    pub fn describe(&self, file: &Path) -> String {
        format!(
            "{}: the file has no summary (the run was cut off before it closed the recording): \
             recovered {:.2} s, {} messages, from its complete chunks",
            file.display(),
            self.end_s,
            self.messages
        )
    }
}

impl<'a> McapFile<'a> {
    /// Open `bytes`: a whole file through its summary, one without a footer by reading it
    /// from the start.
    pub fn open(bytes: &'a [u8]) -> Result<Self, String> {
        if !bytes.starts_with(MCAP_MAGIC) {
            return Err("not an MCAP file (it does not start with the MCAP magic)".into());
        }
        let complete = bytes.len() >= 2 * MCAP_MAGIC.len() && bytes.ends_with(MCAP_MAGIC);
        let mut metadata = BTreeMap::new();
        if complete {
            let summary = mcap::read::Summary::read(bytes)
                .map_err(|e| format!("not a readable MCAP file: {e}"))?
                .ok_or("the MCAP file has no summary section")?;
            for index in &summary.metadata_indexes {
                let record = mcap::read::metadata(bytes, index)
                    .map_err(|e| format!("metadata `{}`: {e}", index.name))?;
                metadata.insert(record.name, record.metadata);
            }
        } else {
            // Up to the first record that was not written whole.
            for record in Self::records(bytes).map_while(Result::ok) {
                if let mcap::records::Record::Metadata(record) = record {
                    metadata.insert(record.name, record.metadata);
                }
            }
        }
        Ok(Self {
            bytes,
            metadata,
            complete,
        })
    }

    /// The top-level records of a file whose end may be missing.
    fn records(bytes: &[u8]) -> mcap::read::LinearReader<'_> {
        mcap::read::LinearReader::new_with_options(
            bytes,
            mcap::read::Options::IgnoreEndMagic.into(),
        )
        .expect("a linear reader of bytes in memory is built without reading")
    }

    /// Hand every message, in file order, with its index, to `on_message` (its error ends
    /// the reading). For a file without its summary, the messages of its complete chunks
    /// and what they add up to.
    pub fn for_each_message(
        &self,
        mut on_message: impl FnMut(usize, &mcap::Message) -> Result<(), String>,
    ) -> Result<Option<Recovered>, String> {
        if self.complete {
            let stream = mcap::MessageStream::new(self.bytes)
                .map_err(|e| format!("not a readable MCAP file: {e}"))?;
            for (n, message) in stream.enumerate() {
                let message = message.map_err(|e| format!("message {n}: {e}"))?;
                on_message(n, &message)?;
            }
            return Ok(None);
        }
        let mut channels = mcap::read::ChannelAccumulator::default();
        let mut recovered = Recovered {
            messages: 0,
            end_s: 0.0,
        };
        let mut on_record = |record: mcap::records::Record, recovered: &mut Recovered| {
            use mcap::records::Record;
            match record {
                Record::Schema { header, data } => channels
                    .add_schema(header, std::borrow::Cow::Owned(data.into_owned()))
                    .map_err(|e| e.to_string()),
                Record::Channel(channel) => {
                    channels.add_channel(channel).map_err(|e| e.to_string())
                }
                Record::Message { header, data } => {
                    let n = recovered.messages;
                    let channel = channels.get(header.channel_id).ok_or_else(|| {
                        format!("message {n}: channel {} is not defined", header.channel_id)
                    })?;
                    let message = mcap::Message {
                        channel,
                        sequence: header.sequence,
                        log_time: header.log_time,
                        publish_time: header.publish_time,
                        data,
                    };
                    on_message(n, &message)?;
                    recovered.messages += 1;
                    recovered.end_s = header.log_time as f64 * 1e-9;
                    Ok(())
                }
                _ => Ok(()),
            }
        };
        // Stops at the first record not written whole: the cut.
        for record in Self::records(self.bytes).map_while(Result::ok) {
            match record {
                mcap::records::Record::Chunk { header, data } => {
                    // A chunk read whole was written whole: an error in it is damage, not
                    // the cut.
                    let inner = mcap::read::ChunkReader::new(header, &data)
                        .map_err(|e| format!("chunk: {e}"))?;
                    for record in inner {
                        on_record(record.map_err(|e| format!("chunk: {e}"))?, &mut recovered)?;
                    }
                }
                mcap::records::Record::DataEnd(_) => break,
                other => on_record(other, &mut recovered)?,
            }
        }
        if recovered.messages == 0 {
            return Err(
                "the MCAP file is truncated (no footer) before its first complete chunk: \
                 no message to read"
                    .into(),
            );
        }
        Ok(Some(recovered))
    }
}

/// [`load_recording`] of bytes in memory (`file` names them in errors).
pub fn parse_recording(bytes: &[u8], file: &Path) -> Result<Recording, ReplayError> {
    let mcap = McapFile::open(bytes).map_err(|message| error(file, message))?;
    let mut recording = Recording::default();
    if let Some(run) = mcap.metadata.get(RUN_METADATA) {
        recording.run = run.clone();
    }
    if let Some(configs) = mcap.metadata.get(CONFIG_METADATA) {
        recording.configs = configs.clone();
    }
    match recording.run.get("format") {
        Some(format) if READABLE_FORMATS.contains(&format.as_str()) => {}
        Some(other) => {
            return Err(error(
                file,
                format!(
                    "recording format `{other}`, this botlab reads {}",
                    READABLE_FORMATS.map(|f| format!("`{f}`")).join(", ")
                ),
            ));
        }
        None => {
            return Err(error(
                file,
                format!("no `{RUN_METADATA}` metadata: not a botlab recording"),
            ));
        }
    }
    recording.board_counts = recording
        .run
        .get("format")
        .is_some_and(|f| BOARD_COUNT_FORMATS.contains(&f.as_str()));
    let mut ticks: BTreeMap<u64, ReplayTick> = BTreeMap::new();
    let board_counts = recording.board_counts;
    let read = mcap.for_each_message(|n, message| {
        let topic = message.channel.topic.as_str();
        let bad = |e: &dyn std::fmt::Display| format!("{topic} message {n}: {e}");
        let data = &message.data[..];
        // Format 2 writes protobuf, format 1 JSON; the channel says which.
        let protobuf = message.channel.message_encoding == "protobuf";
        match topic {
            TICK_TOPIC => {
                let tick = RawTickMessage::decode(data).map_err(|e| bad(&e))?;
                let inputs = ticks.entry(tick.tick).or_default();
                inputs.clock = Some(tick.clock());
                inputs.encoders = match tick.encoders {
                    Some(e) if !board_counts => {
                        let resolution = e.counts_per_revolution;
                        if !(resolution.is_finite() && resolution > 0.0) {
                            return Err(bad(&format!(
                                "encoder counts_per_revolution {resolution} is not a resolution"
                            )));
                        }
                        Some(WheelEncoders {
                            left_counts: e.left_counts,
                            right_counts: e.right_counts,
                            counts_per_revolution: resolution,
                            time_s: e.time_s,
                            sequence: e.sequence,
                        })
                    }
                    // Format 2: the board's counts, resolved later.
                    Some(e) => Some(board_reading(
                        e.left_counts,
                        e.right_counts,
                        e.time_s,
                        e.sequence,
                    )),
                    None => None,
                };
                inputs.imu = tick.raw_imu();
            }
            CLOCK_TOPIC => {
                let clock: RawClock = serde_json::from_slice(data).map_err(|e| bad(&e))?;
                ticks.entry(clock.tick).or_default().clock = Some(clock);
            }
            ENCODERS_TOPIC => {
                let r: RawEncoders = serde_json::from_slice(data).map_err(|e| bad(&e))?;
                ticks.entry(r.tick).or_default().encoders = Some(board_reading(
                    r.left_ticks,
                    r.right_ticks,
                    r.time_s,
                    r.sequence,
                ));
            }
            IMU_TOPIC => {
                let reading: RawImu = serde_json::from_slice(data).map_err(|e| bad(&e))?;
                ticks.entry(reading.tick).or_default().imu = Some(reading);
            }
            SCAN_TOPIC if protobuf => {
                let scan = RawScanMessage::decode(data).map_err(|e| bad(&e))?;
                ticks.entry(scan.tick).or_default().scan = Some(LidarScan {
                    ranges_m: scan.ranges_m,
                    angles_rad: scan.angles_rad,
                    quality: scan.quality,
                    times_s: scan.times_s,
                    sequence: scan.sequence,
                });
            }
            SCAN_TOPIC => {
                let scan: RawScan = serde_json::from_slice(data).map_err(|e| bad(&e))?;
                ticks.entry(scan.tick).or_default().scan = Some(LidarScan {
                    ranges_m: scan.ranges_m.into_owned(),
                    angles_rad: scan.angles_rad.into_owned(),
                    quality: scan.quality.into_owned(),
                    times_s: scan.times_s.into_owned(),
                    sequence: scan.sequence,
                });
            }
            LINK_TOPIC => {
                let report: RawLink = serde_json::from_slice(data).map_err(|e| bad(&e))?;
                ticks.entry(report.tick).or_default().link = Some(report.health);
            }
            CAMERA_TOPIC if protobuf => {
                let raw = foxglove::messages::RawImage::decode(data).map_err(|e| bad(&e))?;
                let frame = camera::decode_frame(&raw, message.log_time).map_err(|e| bad(&e))?;
                recording.frames.push(frame);
            }
            _ => {}
        }
        Ok(())
    });
    recording.recovered = read.map_err(|message| error(file, message))?;
    if recording.recovered.is_some() {
        // The cut may have fallen between a tick's messages (a chunk full before the tick
        // was): its last tick may lack a reading, so it is not replayed.
        ticks.pop_last();
    }
    for (tick, inputs) in &ticks {
        if inputs.clock.is_none() {
            return Err(error(
                file,
                format!("tick {tick} has sensor data but no clock ({TICK_TOPIC} message)"),
            ));
        }
    }
    recording.ticks = ticks.into_values().collect();
    if recording.ticks.is_empty() {
        return Err(error(
            file,
            format!("no {TICK_TOPIC} (or {CLOCK_TOPIC}) messages: nothing to replay"),
        ));
    }
    Ok(recording)
}

/// A reading of the board's own counts (formats 1 and 2), to be resolved with its encoders.
fn board_reading(left: i64, right: i64, time_s: f64, sequence: u64) -> WheelEncoders {
    WheelEncoders {
        left_counts: left,
        right_counts: right,
        counts_per_revolution: 0.0,
        time_s,
        sequence,
    }
}

/// The recorded ticks still to play.
#[derive(Resource, Debug, Default)]
pub struct ReplayFeed {
    ticks: Vec<ReplayTick>,
    next: usize,
    pose_odometry: bool,
    odometry_batches: u64,
    /// Each scan's log timestamp (scan k at k - 1), for a feed whose scans have one (a
    /// CARMEN log): the replay then records the estimated pose at each scan.
    scan_stamps: Option<Vec<f64>>,
}

impl ReplayFeed {
    /// A feed of `ticks`, from the first.
    pub fn new(ticks: Vec<ReplayTick>) -> Self {
        Self {
            ticks,
            next: 0,
            pose_odometry: false,
            odometry_batches: 0,
            scan_stamps: None,
        }
    }

    /// This feed with each scan's log timestamp (scan k, by its `sequence`, at k - 1): the
    /// replay records the estimated pose at each scan ([`carmen::ScanPoses`]).
    pub fn with_scan_stamps(self, stamps: Vec<f64>) -> Self {
        Self {
            scan_stamps: Some(stamps),
            ..self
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

/// Supplies Sense (clock, encoders and the wheel speeds they measure, gyro, lidar, link health)
/// from the [`ReplayFeed`] in the world (an empty one if none); Actuate turns the body command
/// into wheel targets and goes no further.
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
        if let Some(stamps) = world.resource_mut::<ReplayFeed>().scan_stamps.take() {
            world.insert_resource(carmen::ScanPoses::new(stamps));
            schedule.add_systems(carmen::scan_pose_system.in_set(RobotSystems::Record));
        }
        schedule.add_systems((
            // The clock first: recorded camera frames play at their tick's clock.
            replay_sense_system
                .in_set(RobotSystems::Sense)
                .before(crate::systems::camera::camera_feed_system),
            replay_actuate_system.in_set(RobotSystems::Actuate),
        ));
    }
}

/// Sense: the next recorded tick's clock and readings. After the last tick the clock stops.
pub fn replay_sense_system(
    mut clock: ResMut<Clock>,
    mut feed: ResMut<ReplayFeed>,
    mut query: Query<
        (
            &mut WheelEncoders,
            &mut MeasuredWheelSpeeds,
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
    for (mut encoders, mut measured, mut imu, mut scan, input, health) in &mut query {
        if let (Some(report), Some(mut health)) = (tick.link.take(), health) {
            *health = report;
        }
        if let Some(reading) = tick.encoders {
            measured.update(&encoders, &reading);
            *encoders = reading;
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

/// Actuate: the body command's wheel targets, as the simulated board computes them (no
/// calibration correction: there is no board to correct for).
pub fn replay_actuate_system(
    robot: Res<RobotConfig>,
    mut query: Query<(&VelocityCommand, &mut WheelSpeedCommand), With<Robot>>,
) {
    for (command, mut wheels) in &mut query {
        let targets = robot
            .geometry()
            .body_to_wheels(command.linear_m_s, command.angular_rad_s);
        *wheels = WheelSpeedCommand {
            left_rad_s: targets.left_rad_s,
            right_rad_s: targets.right_rad_s,
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recording::raw::{EncoderReading, GyroReading};
    use std::io::Cursor;

    /// A recording of `format` holding `messages` (channel topic, encoding, bytes, tick).
    fn recording_file(format: &str, messages: &[(&str, &str, Vec<u8>)]) -> Vec<u8> {
        let mut writer = mcap::Writer::new(Cursor::new(Vec::new())).expect("writer");
        writer
            .write_metadata(&mcap::records::Metadata {
                name: RUN_METADATA.to_string(),
                metadata: BTreeMap::from([("format".to_string(), format.to_string())]),
            })
            .expect("metadata");
        let mut channels = BTreeMap::new();
        for (n, (topic, encoding, data)) in messages.iter().enumerate() {
            let next = channels.len();
            let channel = *channels.entry(*topic).or_insert_with(|| {
                writer
                    .add_channel(0, topic, encoding, &BTreeMap::new())
                    .unwrap_or_else(|e| panic!("channel {topic} ({next}): {e}"))
            });
            writer
                .write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: channel,
                        sequence: n as u32,
                        log_time: n as u64,
                        publish_time: n as u64,
                    },
                    data,
                )
                .expect("message");
        }
        writer.finish().expect("finish");
        writer.into_inner().into_inner()
    }

    fn json<T: serde::Serialize>(value: &T) -> Vec<u8> {
        serde_json::to_vec(value).expect("serialises")
    }

    #[test]
    fn every_format_reads_back_the_same_ticks() {
        let scan = LidarScan {
            ranges_m: vec![1.25, 0.0, 3.5],
            angles_rad: vec![0.0, 2.1, -2.1],
            quality: vec![47, 0, 12],
            times_s: vec![0.1, 0.1 + 1.0 / 3.0, 0.3],
            sequence: 1,
        };
        let encoders = RawEncoders {
            tick: 2,
            left_ticks: -40,
            right_ticks: 41,
            time_s: 0.039,
            sequence: 2,
        };
        let imu = RawImu {
            tick: 2,
            gyro_z_rad_s: 0.1 + 0.2,
            time_s: 0.038,
            sequence: 5,
        };
        let format_1 = recording_file(
            "botlab-recording/1",
            &[
                (
                    CLOCK_TOPIC,
                    "json",
                    json(&RawClock {
                        tick: 1,
                        now_s: 0.02,
                    }),
                ),
                (
                    CLOCK_TOPIC,
                    "json",
                    json(&RawClock {
                        tick: 2,
                        now_s: 0.04,
                    }),
                ),
                (ENCODERS_TOPIC, "json", json(&encoders)),
                (IMU_TOPIC, "json", json(&imu)),
                (
                    SCAN_TOPIC,
                    "json",
                    json(&RawScan {
                        tick: 2,
                        sequence: 1,
                        ranges_m: scan.ranges_m.as_slice().into(),
                        angles_rad: scan.angles_rad.as_slice().into(),
                        quality: scan.quality.as_slice().into(),
                        times_s: scan.times_s.as_slice().into(),
                    }),
                ),
            ],
        );
        // The board counts of formats 1 and 2 on a board whose right count falls forward,
        // and the reading the core got from them (format 3).
        let board = EncoderSpec {
            counts_per_revolution: 3744.0,
            left_polarity: 1,
            right_polarity: -1,
        };
        let reading = WheelEncoders {
            left_counts: -40,
            right_counts: -41,
            counts_per_revolution: 3744.0,
            time_s: 0.039,
            sequence: 2,
        };
        let tick = |tick: u64, now_s: f64, with_readings: bool, core_counts: bool| RawTickMessage {
            tick,
            now_s,
            encoders: with_readings.then_some(if core_counts {
                EncoderReading {
                    left_counts: reading.left_counts,
                    right_counts: reading.right_counts,
                    time_s: reading.time_s,
                    sequence: reading.sequence,
                    counts_per_revolution: reading.counts_per_revolution,
                }
            } else {
                EncoderReading {
                    left_counts: encoders.left_ticks,
                    right_counts: encoders.right_ticks,
                    time_s: encoders.time_s,
                    sequence: encoders.sequence,
                    counts_per_revolution: 0.0,
                }
            }),
            imu: with_readings.then_some(GyroReading {
                gyro_z_rad_s: imu.gyro_z_rad_s,
                time_s: imu.time_s,
                sequence: imu.sequence,
            }),
        };
        let protobuf_file = |format: &str, core_counts: bool| {
            recording_file(
                format,
                &[
                    (
                        TICK_TOPIC,
                        "protobuf",
                        tick(1, 0.02, false, core_counts).encode_to_vec(),
                    ),
                    (
                        SCAN_TOPIC,
                        "protobuf",
                        RawScanMessage {
                            tick: 2,
                            sequence: 1,
                            ranges_m: scan.ranges_m.clone(),
                            angles_rad: scan.angles_rad.clone(),
                            quality: scan.quality.clone(),
                            times_s: scan.times_s.clone(),
                        }
                        .encode_to_vec(),
                    ),
                    (
                        TICK_TOPIC,
                        "protobuf",
                        tick(2, 0.04, true, core_counts).encode_to_vec(),
                    ),
                ],
            )
        };
        let format_2 = protobuf_file("botlab-recording/2", false);
        let format_3 = protobuf_file(crate::recording::FORMAT, true);
        let file = Path::new("run.mcap");
        let mut one = parse_recording(&format_1, file).expect("format 1 reads");
        let mut two = parse_recording(&format_2, file).expect("format 2 reads");
        let mut three = parse_recording(&format_3, file).expect("format 3 reads");
        assert_eq!(
            (one.board_counts, two.board_counts, three.board_counts),
            (true, true, false)
        );
        for recording in [&mut one, &mut two, &mut three] {
            recording.resolve_board_counts(&board);
        }
        let expected = vec![
            ReplayTick {
                clock: Some(RawClock {
                    tick: 1,
                    now_s: 0.02,
                }),
                ..ReplayTick::default()
            },
            ReplayTick {
                clock: Some(RawClock {
                    tick: 2,
                    now_s: 0.04,
                }),
                encoders: Some(reading),
                imu: Some(imu),
                scan: Some(scan),
                ..ReplayTick::default()
            },
        ];
        assert_eq!(one.ticks, expected);
        assert_eq!(two.ticks, expected);
        assert_eq!(three.ticks, expected);
        assert!(!one.board_counts && !two.board_counts);
        // Resolving twice changes nothing.
        one.resolve_board_counts(&board);
        assert_eq!(one.ticks, expected);

        // A format 3 reading without a resolution is refused, not integrated as infinities.
        let mut bad = tick(2, 0.04, true, true);
        if let Some(e) = bad.encoders.as_mut() {
            e.counts_per_revolution = 0.0;
        }
        let no_resolution = recording_file(
            crate::recording::FORMAT,
            &[(TICK_TOPIC, "protobuf", bad.encode_to_vec())],
        );
        let err = parse_recording(&no_resolution, file).unwrap_err();
        assert!(
            err.message.contains("counts_per_revolution"),
            "{}",
            err.message
        );

        let err = parse_recording(&recording_file("botlab-recording/9", &[]), file).unwrap_err();
        assert!(
            err.message.contains("`botlab-recording/9`")
                && err
                    .message
                    .contains("`botlab-recording/1`, `botlab-recording/2`, `botlab-recording/3`"),
            "{}",
            err.message
        );
        let garbled = recording_file(
            crate::recording::FORMAT,
            &[(TICK_TOPIC, "protobuf", vec![0x0A, 0xFF])],
        );
        let err = parse_recording(&garbled, file).unwrap_err();
        assert!(
            err.message.starts_with("/raw/tick message 0: "),
            "{}",
            err.message
        );
    }

    #[test]
    fn a_file_cut_off_reads_up_to_its_last_complete_chunk() {
        let mut writer = mcap::Writer::new(Cursor::new(Vec::new())).expect("writer");
        writer
            .write_metadata(&mcap::records::Metadata {
                name: RUN_METADATA.to_string(),
                metadata: BTreeMap::from([(
                    "format".to_string(),
                    crate::recording::FORMAT.to_string(),
                )]),
            })
            .expect("metadata");
        let channel = writer
            .add_channel(0, TICK_TOPIC, "protobuf", &BTreeMap::new())
            .expect("channel");
        // One chunk per tick, as a run's chunk period ends them.
        for tick in 1..=5u64 {
            let message = RawTickMessage {
                tick,
                now_s: tick as f64 * 0.02,
                encoders: None,
                imu: None,
            };
            writer
                .write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: channel,
                        sequence: tick as u32,
                        log_time: tick * 20_000_000,
                        publish_time: tick * 20_000_000,
                    },
                    &message.encode_to_vec(),
                )
                .expect("message");
            writer.flush().expect("chunk ends");
        }
        writer.finish().expect("finish");
        let whole = writer.into_inner().into_inner();
        // Where each chunk record ends: records are an opcode, a little-endian u64 length
        // and the body.
        let mut chunk_ends = Vec::new();
        let mut offset = MCAP_MAGIC.len();
        while let Some(length) = whole.get(offset + 1..offset + 9) {
            let opcode = whole[offset];
            let length = u64::from_le_bytes(length.try_into().expect("8 bytes"));
            offset += 9 + usize::try_from(length).expect("fits");
            if opcode == mcap::records::op::CHUNK {
                chunk_ends.push(offset);
            }
        }
        assert_eq!(chunk_ends.len(), 5);
        let file = Path::new("run.mcap");
        let complete = parse_recording(&whole, file).expect("whole");
        assert_eq!((complete.ticks.len(), complete.recovered), (5, None));
        // Cut inside the fourth chunk: three complete chunks, the last tick of which is not
        // replayed (a cut may fall between a tick's messages).
        let cut = &whole[..chunk_ends[3] - 5];
        let recovered = parse_recording(cut, file).expect("the complete chunks read");
        assert_eq!(recovered.run["format"], crate::recording::FORMAT);
        let read = recovered.recovered.clone().expect("recovered");
        assert_eq!(read.messages, 3);
        assert_eq!(read.end_s, 60_000_000.0 * 1e-9);
        let ticks: Vec<u64> = recovered
            .ticks
            .iter()
            .filter_map(|t| t.clock.map(|c| c.tick))
            .collect();
        assert_eq!(ticks, [1, 2]);
        // Cut before the first chunk ends: nothing to replay, and it says why.
        let err = parse_recording(&whole[..chunk_ends[0] - 5], file).unwrap_err();
        assert!(err.message.contains("truncated"), "{}", err.message);
    }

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
