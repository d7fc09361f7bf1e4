//! ROS 2 bags: a folder holding `metadata.yaml` and its `.mcap` file(s), as `ros2 bag record
//! -s mcap` writes it, or one such `.mcap` file. The scan topic's `sensor_msgs/msg/LaserScan`
//! and the odometry topic's `nav_msgs/msg/Odometry` messages, CDR-encoded, become
//! [`ReplayTick`]s: scans in the [`LidarScan`] contract, odometry as poses (the bag's platform
//! has no encoders that botlab could integrate).
//!
//! Times are the messages' header stamps (the sensor's clock, which a bag recorded with
//! simulated time shares with nothing else), in seconds since the earliest stamp of the two
//! topics. Ranges follow REP 117: +inf is "nothing within range" (a no-return beam, 0.0 in the
//! scan contract), -inf "too close to measure" and NaN a failed measurement; those, and
//! finite ranges outside the message's `[range_min, range_max]` (which REP 117 and the
//! message's own documentation say to discard), carry no measurement and are left out.

use super::{ReplayError, ReplayTick};
use crate::components::LidarScan;
use crate::config::LidarMount;
use crate::geometry::{Pose2, wrap_angle};
use crate::recording::raw::RawClock;
use byteorder::{BigEndian, LittleEndian};
use serde::Deserialize;
use serde::de::DeserializeOwned;
use std::path::{Path, PathBuf};

/// The ROS 2 type of the scan topic.
pub const LASER_SCAN_TYPE: &str = "sensor_msgs/msg/LaserScan";
/// The ROS 2 type of the odometry topic.
pub const ODOMETRY_TYPE: &str = "nav_msgs/msg/Odometry";
/// The longest bag replayed, s: ticks are kept in memory, one per control period.
pub const MAX_BAG_DURATION_S: f64 = 3.0 * 3600.0;

/// Which topics hold the scans and the odometry (`--scan-topic`, `--odom-topic`).
#[derive(clap::Args, Clone, Debug, PartialEq, Eq)]
pub struct BagTopics {
    /// A ROS 2 bag's `sensor_msgs/msg/LaserScan` topic.
    #[arg(long = "scan-topic", default_value = "/scan")]
    pub scan: String,
    /// A ROS 2 bag's `nav_msgs/msg/Odometry` topic.
    #[arg(long = "odom-topic", default_value = "/odom")]
    pub odom: String,
}

impl Default for BagTopics {
    fn default() -> Self {
        Self {
            scan: "/scan".into(),
            odom: "/odom".into(),
        }
    }
}

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds, < 1e9.
    pub nanosec: u32,
}

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
pub struct Header {
    /// Acquisition time (a scan's: its first beam's).
    pub stamp: Time,
    /// The data's frame.
    pub frame_id: String,
}

/// `sensor_msgs/msg/LaserScan`, field for field.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
pub struct LaserScanMessage {
    /// Header; the stamp is the first beam's time.
    pub header: Header,
    /// First beam's angle in the laser frame, rad.
    pub angle_min: f32,
    /// Last beam's angle, rad.
    pub angle_max: f32,
    /// Angle between beams, rad (positive: counter-clockwise).
    pub angle_increment: f32,
    /// Time between beams, s.
    pub time_increment: f32,
    /// Time between scans, s.
    pub scan_time: f32,
    /// Shortest valid range, m.
    pub range_min: f32,
    /// Longest valid range, m.
    pub range_max: f32,
    /// Ranges, m (REP 117 for the non-finite ones).
    pub ranges: Vec<f32>,
    /// Intensities (device units), empty or one per range.
    pub intensities: Vec<f32>,
}

/// `geometry_msgs/msg/Point`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Deserialize)]
pub struct Point {
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// z, m.
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

/// `geometry_msgs/msg/Pose`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Deserialize)]
pub struct Pose {
    /// Position.
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

/// A row-major 6x6 covariance (`float64[36]`: CDR writes a fixed array without a length).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Covariance(pub [f64; 36]);

impl Default for Covariance {
    fn default() -> Self {
        Self([0.0; 36])
    }
}

impl<'de> Deserialize<'de> for Covariance {
    // serde derives arrays up to 32 elements only: read the 36 as a fixed-length tuple.
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl<'de> serde::de::Visitor<'de> for Visitor {
            type Value = Covariance;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("36 float64 values")
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut seq: A,
            ) -> Result<Covariance, A::Error> {
                let mut values = [0.0; 36];
                for (i, value) in values.iter_mut().enumerate() {
                    *value = seq
                        .next_element()?
                        .ok_or_else(|| serde::de::Error::invalid_length(i, &self))?;
                }
                Ok(Covariance(values))
            }
        }
        deserializer.deserialize_tuple(36, Visitor)
    }
}

/// `geometry_msgs/msg/PoseWithCovariance`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Deserialize)]
pub struct PoseWithCovariance {
    /// Pose.
    pub pose: Pose,
    /// Its covariance (x, y, z, rotations about x, y, z).
    pub covariance: Covariance,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/msg/Twist`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Deserialize)]
pub struct Twist {
    /// Linear velocity, m/s.
    pub linear: Vector3,
    /// Angular velocity, rad/s.
    pub angular: Vector3,
}

/// `geometry_msgs/msg/TwistWithCovariance`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Deserialize)]
pub struct TwistWithCovariance {
    /// Twist.
    pub twist: Twist,
    /// Its covariance.
    pub covariance: Covariance,
}

/// `nav_msgs/msg/Odometry`, field for field.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
pub struct OdometryMessage {
    /// Header (frame: the odometry frame).
    pub header: Header,
    /// The robot's frame.
    pub child_frame_id: String,
    /// The robot's pose in the odometry frame.
    pub pose: PoseWithCovariance,
    /// Its velocity in the child frame.
    pub twist: TwistWithCovariance,
}

/// Decode one CDR-encoded message: the 4-byte encapsulation header (`00 01` little-endian
/// CDR, `00 00` big-endian, then two option bytes), then the body, aligned from the byte
/// after the header. Trailing bytes (padding) are allowed.
pub fn decode_cdr<T: DeserializeOwned>(data: &[u8]) -> Result<T, String> {
    let Some((header, body)) = data.split_first_chunk::<4>() else {
        return Err(format!(
            "{} bytes: shorter than the 4-byte CDR encapsulation header",
            data.len()
        ));
    };
    let decoded = match [header[0], header[1]] {
        [0x00, 0x01] => cdr_encoding::from_bytes::<T, LittleEndian>(body),
        [0x00, 0x00] => cdr_encoding::from_bytes::<T, BigEndian>(body),
        [a, b] => {
            return Err(format!(
                "encapsulation {a:02x} {b:02x}: not plain CDR (00 00 big-endian or 00 01 \
                 little-endian; ROS 2 writes plain CDR)"
            ));
        }
    };
    decoded
        .map(|(value, _consumed)| value)
        .map_err(|e| format!("CDR: {e}"))
}

/// The yaw (rotation about z) of a quaternion, rad; None for a zero or non-finite one.
pub fn quaternion_yaw(q: &Quaternion) -> Option<f64> {
    let norm2 = q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w;
    if !(norm2.is_finite() && norm2 > 1e-12) {
        return None;
    }
    // The w^2 + x^2 - y^2 - z^2 form is the same for a quaternion and any multiple of it.
    let yaw = f64::atan2(
        2.0 * (q.w * q.z + q.x * q.y),
        q.w * q.w + q.x * q.x - q.y * q.y - q.z * q.z,
    );
    Some(wrap_angle(yaw))
}

/// A stamp in nanoseconds: integer, because an f64 of seconds since 1970 resolves only
/// about 0.2 us, enough to move a message across a tick boundary.
fn stamp_ns(stamp: &Time) -> Result<i64, String> {
    if stamp.nanosec >= 1_000_000_000 {
        return Err(format!(
            "header.stamp.nanosec = {} is not below 1e9",
            stamp.nanosec
        ));
    }
    Ok(i64::from(stamp.sec) * 1_000_000_000 + i64::from(stamp.nanosec))
}

/// Seconds from `t0_ns` to `ns`.
fn seconds_since(ns: i64, t0_ns: i64) -> f64 {
    (ns - t0_ns) as f64 * 1e-9
}

/// An odometry message's time (its stamp, ns) and planar pose (heading from the quaternion's
/// yaw), or what is wrong with it.
pub fn odometry_pose(message: &OdometryMessage) -> Result<(i64, Pose2), String> {
    let t = stamp_ns(&message.header.stamp)?;
    let p = &message.pose.pose;
    if !(p.position.x.is_finite() && p.position.y.is_finite()) {
        return Err(format!(
            "pose.pose.position ({}, {}) is not finite",
            p.position.x, p.position.y
        ));
    }
    let yaw = quaternion_yaw(&p.orientation).ok_or_else(|| {
        format!(
            "pose.pose.orientation ({}, {}, {}, {}) is not a rotation",
            p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w
        )
    })?;
    Ok((t, Pose2::new(p.position.x, p.position.y, yaw)))
}

/// A scan message in the [`LidarScan`] contract, its beams at `stamp - t0_ns + i *
/// time_increment` on the replay clock: angles in the robot frame (the mount's yaw added),
/// +inf as no return (0.0), beams without a measurement left out (see the module doc).
/// `sequence` numbers the scan.
pub fn scan_to_lidar(
    message: &LaserScanMessage,
    t0_ns: i64,
    mount: &LidarMount,
    sequence: u64,
) -> Result<LidarScan, String> {
    let t_first = seconds_since(stamp_ns(&message.header.stamp)?, t0_ns);
    let check = |name: &str, v: f32| {
        if v.is_finite() {
            Ok(f64::from(v))
        } else {
            Err(format!("{name} = {v} is not finite"))
        }
    };
    let angle_min = check("angle_min", message.angle_min)?;
    let increment = check("angle_increment", message.angle_increment)?;
    let time_increment = check("time_increment", message.time_increment)?;
    let range_min = check("range_min", message.range_min)?;
    let range_max = check("range_max", message.range_max)?;
    if time_increment < 0.0 {
        return Err(format!("time_increment = {time_increment} s is negative"));
    }
    if !(range_min >= 0.0 && range_max > range_min) {
        return Err(format!(
            "range_min = {range_min} m, range_max = {range_max} m: need 0 <= range_min < range_max"
        ));
    }
    let n = message.ranges.len();
    super::check_one_sweep(n, increment)?;
    let mut scan = LidarScan {
        sequence,
        ..LidarScan::default()
    };
    for (i, &range) in message.ranges.iter().enumerate() {
        let kept = if range == f32::INFINITY {
            0.0
        } else if range.is_finite()
            && f64::from(range) >= range_min
            && f64::from(range) <= range_max
            && range > 0.0
        {
            range
        } else {
            continue;
        };
        let mut angle = wrap_angle(angle_min + i as f64 * increment + mount.yaw_rad) as f32;
        // An f64 just under pi can round up to f32's pi, outside [-pi, pi).
        if angle >= std::f32::consts::PI {
            angle = -std::f32::consts::PI;
        }
        let quality = if kept == 0.0 {
            0
        } else {
            message
                .intensities
                .get(i)
                .filter(|v| v.is_finite())
                .map_or(0, |v| v.round().clamp(0.0, 63.0) as u8)
        };
        scan.ranges_m.push(kept);
        scan.angles_rad.push(angle);
        scan.quality.push(quality);
        scan.times_s.push(t_first + i as f64 * time_increment);
    }
    Ok(scan)
}

/// A bag read back: its ticks and what they hold.
#[derive(Clone, Debug)]
pub struct Bag {
    /// The `.mcap` files read, in order.
    pub files: Vec<PathBuf>,
    /// One tick per control period from the first message to the last.
    pub ticks: Vec<ReplayTick>,
    /// The first odometry pose: where the robot starts, in the odometry frame.
    pub start: Pose2,
    /// Scans read.
    pub scans: usize,
    /// Odometry messages read.
    pub odometry: usize,
    /// Seconds from the first message to the last.
    pub duration_s: f64,
    /// The smallest `range_max` of the scans, m: how far a +inf beam saw nothing (REP 117).
    pub range_max_m: f64,
}

fn error(file: &Path, message: impl Into<String>) -> ReplayError {
    ReplayError {
        file: file.display().to_string(),
        message: message.into(),
    }
}

/// Whether `path` is a ROS 2 bag: a folder with `metadata.yaml`, an `.mcap` file with a
/// `metadata.yaml` beside it, or an MCAP file whose channels carry CDR / whose schemas are
/// `ros2msg`. Unreadable files are not bags (the recording reader reports them).
pub fn is_ros2_bag(path: &Path) -> bool {
    if path.is_dir() {
        return path.join("metadata.yaml").is_file();
    }
    if path
        .parent()
        .is_some_and(|dir| dir.join("metadata.yaml").is_file())
    {
        return true;
    }
    let Ok(bytes) = std::fs::read(path) else {
        return false;
    };
    let ros2 = |channel: &mcap::Channel| {
        channel.message_encoding == "cdr"
            || channel
                .schema
                .as_ref()
                .is_some_and(|s| s.encoding == "ros2msg")
    };
    match mcap::read::Summary::read(&bytes) {
        Ok(Some(summary)) => summary.channels.values().any(|c| ros2(c)),
        _ => mcap::MessageStream::new(&bytes).is_ok_and(|mut stream| {
            stream
                .next()
                .is_some_and(|m| m.is_ok_and(|m| ros2(&m.channel)))
        }),
    }
}

/// The `.mcap` files of the bag at `path` (a folder or one of its files), in recording
/// order: `metadata.yaml`'s `relative_file_paths` where it lists them, else the folder's
/// `.mcap` files by name.
pub fn bag_files(path: &Path) -> Result<Vec<PathBuf>, ReplayError> {
    if !path.is_dir() {
        if !path.is_file() {
            return Err(error(path, "no such file or folder"));
        }
        return Ok(vec![path.to_path_buf()]);
    }
    let metadata_path = path.join("metadata.yaml");
    let text = std::fs::read_to_string(&metadata_path)
        .map_err(|e| error(&metadata_path, e.to_string()))?;
    let metadata = scan_metadata(&text);
    if let Some(storage) = &metadata.storage_identifier
        && storage != "mcap"
    {
        return Err(error(
            &metadata_path,
            format!(
                "storage_identifier: {storage}: this botlab reads MCAP bags (`ros2 bag convert` \
                 makes one)"
            ),
        ));
    }
    if let Some(mode) = &metadata.compression_mode
        && !mode.is_empty()
        && mode != "NONE"
    {
        return Err(error(
            &metadata_path,
            format!("compression_mode: {mode}: compressed bags are not read"),
        ));
    }
    let mut files: Vec<PathBuf> = metadata
        .relative_file_paths
        .iter()
        .map(|name| path.join(name))
        .collect();
    if files.is_empty() {
        let entries = std::fs::read_dir(path).map_err(|e| error(path, e.to_string()))?;
        files = entries
            .filter_map(Result::ok)
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
            .collect();
        files.sort();
    }
    if files.is_empty() {
        return Err(error(path, "the bag folder holds no .mcap file"));
    }
    Ok(files)
}

/// What `bag_files` needs of `metadata.yaml` (rosbag2's `rosbag2_bagfile_information`).
#[derive(Debug, Default, PartialEq)]
struct BagMetadata {
    storage_identifier: Option<String>,
    compression_mode: Option<String>,
    relative_file_paths: Vec<String>,
}

/// The few scalar keys and the one list this reader needs, line by line (rosbag2 writes them
/// in block style, one per line).
fn scan_metadata(text: &str) -> BagMetadata {
    let unquote = |v: &str| v.trim().trim_matches(|c| c == '"' || c == '\'').to_string();
    let mut out = BagMetadata::default();
    let mut list_indent: Option<usize> = None;
    for line in text.lines() {
        let indent = line.len() - line.trim_start().len();
        let content = line.trim();
        if let Some(key_indent) = list_indent {
            if let Some(item) = content.strip_prefix("- ")
                && indent >= key_indent
            {
                out.relative_file_paths.push(unquote(item));
                continue;
            }
            if !content.is_empty() {
                list_indent = None;
            }
        }
        if let Some(value) = content.strip_prefix("storage_identifier:") {
            out.storage_identifier = Some(unquote(value));
        } else if let Some(value) = content.strip_prefix("compression_mode:") {
            out.compression_mode = Some(unquote(value));
        } else if let Some(value) = content.strip_prefix("relative_file_paths:") {
            let value = value.trim();
            if let Some(flow) = value.strip_prefix('[').and_then(|v| v.strip_suffix(']')) {
                out.relative_file_paths
                    .extend(flow.split(',').map(unquote).filter(|s| !s.is_empty()));
            } else {
                list_indent = Some(indent);
            }
        }
    }
    out
}

/// One decoded message of either topic, at its stamp.
enum BagMessage {
    Scan(Box<LaserScanMessage>),
    Odometry(Pose2),
}

/// Read the bag at `path` (folder or `.mcap`): every message of `topics`, CDR-decoded, as
/// ticks of `period_s` (tick k at k periods) on a clock starting at the earliest stamp;
/// scans with the lidar on `mount`. Errors name the file and the topic's message index.
pub fn load_bag(
    path: &Path,
    topics: &BagTopics,
    mount: &LidarMount,
    period_s: f64,
) -> Result<Bag, ReplayError> {
    if !(period_s.is_finite() && period_s > 0.0) {
        return Err(error(
            path,
            format!("control period {period_s} s is not positive"),
        ));
    }
    let files = bag_files(path)?;
    let mut messages: Vec<(i64, BagMessage)> = Vec::new();
    let (mut scan_count, mut odom_count) = (0usize, 0usize);
    let mut range_max_m = f64::INFINITY;
    let mut topics_seen: Vec<String> = Vec::new();
    for file in &files {
        let bytes = std::fs::read(file).map_err(|e| error(file, e.to_string()))?;
        let stream = mcap::MessageStream::new(&bytes)
            .map_err(|e| error(file, format!("not a readable MCAP file: {e}")))?;
        for (n, message) in stream.enumerate() {
            let message = message.map_err(|e| {
                error(
                    file,
                    format!("record of message {n}: {e}{}", compression_hint(&e)),
                )
            })?;
            let channel = &message.channel;
            if !topics_seen.contains(&channel.topic) {
                topics_seen.push(channel.topic.clone());
            }
            let is_scan = channel.topic == topics.scan;
            if !is_scan && channel.topic != topics.odom {
                continue;
            }
            let index = if is_scan { scan_count } else { odom_count };
            let bad =
                |what: String| error(file, format!("{} message {index}: {what}", channel.topic));
            if channel.message_encoding != "cdr" {
                return Err(bad(format!(
                    "message encoding `{}`, not `cdr`",
                    channel.message_encoding
                )));
            }
            let expected = if is_scan {
                LASER_SCAN_TYPE
            } else {
                ODOMETRY_TYPE
            };
            if let Some(schema) = &channel.schema
                && schema.name != expected
            {
                return Err(bad(format!("type `{}`, not `{expected}`", schema.name)));
            }
            if is_scan {
                let scan: LaserScanMessage = decode_cdr(&message.data).map_err(&bad)?;
                let t = stamp_ns(&scan.header.stamp).map_err(&bad)?;
                // The scan's fields are checked here, where the message index is known.
                scan_to_lidar(&scan, 0, mount, 0).map_err(&bad)?;
                range_max_m = range_max_m.min(f64::from(scan.range_max));
                messages.push((t, BagMessage::Scan(Box::new(scan))));
                scan_count += 1;
            } else {
                let odom: OdometryMessage = decode_cdr(&message.data).map_err(&bad)?;
                let (t, pose) = odometry_pose(&odom).map_err(&bad)?;
                messages.push((t, BagMessage::Odometry(pose)));
                odom_count += 1;
            }
        }
    }
    let bag_name = files.first().map_or(path, PathBuf::as_path);
    for (topic, count) in [(&topics.scan, scan_count), (&topics.odom, odom_count)] {
        if count == 0 {
            return Err(error(
                bag_name,
                format!(
                    "no messages on {topic} (the bag's topics: {}; --scan-topic and \
                     --odom-topic choose others)",
                    if topics_seen.is_empty() {
                        "none".to_string()
                    } else {
                        topics_seen.join(", ")
                    }
                ),
            ));
        }
    }
    // Stamps decide the order, whatever order the recorder wrote them in.
    messages.sort_by_key(|m| m.0);
    let t0 = messages.first().map_or(0, |m| m.0);
    let start = messages
        .iter()
        .find_map(|(_, m)| match m {
            BagMessage::Odometry(pose) => Some(*pose),
            BagMessage::Scan(_) => None,
        })
        .unwrap_or_default();
    let mut ticks: Vec<ReplayTick> = Vec::new();
    let mut duration_s = 0.0f64;
    let mut sequence = 0u64;
    for (t, message) in messages {
        let t = seconds_since(t, t0);
        let (ready_s, input) = match message {
            BagMessage::Odometry(pose) => (t, Ok((t, pose))),
            BagMessage::Scan(scan) => {
                sequence += 1;
                let lidar = scan_to_lidar(&scan, t0, mount, sequence).map_err(|e| {
                    error(bag_name, format!("{} scan {sequence}: {e}", topics.scan))
                })?;
                // A scan is complete at its last beam.
                let n = scan.ranges.len().saturating_sub(1) as f64;
                (t + n * f64::from(scan.time_increment), Err(lidar))
            }
        };
        duration_s = duration_s.max(ready_s);
        if duration_s > MAX_BAG_DURATION_S {
            return Err(error(
                bag_name,
                format!(
                    "the messages' stamps span {duration_s:.0} s, over the {MAX_BAG_DURATION_S:.0} s \
                     replayed (a stamp far from the others?)"
                ),
            ));
        }
        // Tick k (from 1) is at k periods; an input goes to the first tick not before it.
        let mut k = ((ready_s / period_s) - 1e-9).ceil().max(1.0) as usize;
        match input {
            Ok(sample) => {
                grow(&mut ticks, k, period_s);
                ticks[k - 1].odometry.push(sample);
            }
            Err(lidar) => {
                // Two scans within one period: the later waits for the next free tick.
                loop {
                    grow(&mut ticks, k, period_s);
                    if ticks[k - 1].scan.is_none() {
                        break;
                    }
                    k += 1;
                }
                ticks[k - 1].scan = Some(lidar);
            }
        }
    }
    Ok(Bag {
        files,
        ticks,
        start,
        scans: scan_count,
        odometry: odom_count,
        duration_s,
        range_max_m,
    })
}

/// Ticks up to `k` (from 1), each with its clock.
fn grow(ticks: &mut Vec<ReplayTick>, k: usize, period_s: f64) {
    while ticks.len() < k {
        let tick = ticks.len() as u64 + 1;
        ticks.push(ReplayTick {
            clock: Some(RawClock {
                tick,
                now_s: tick as f64 * period_s,
            }),
            ..ReplayTick::default()
        });
    }
}

fn compression_hint(e: &mcap::McapError) -> &'static str {
    if matches!(e, mcap::McapError::UnsupportedCompression(_)) {
        " (this botlab reads uncompressed MCAP: record with `--storage-preset-profile none`, \
         or convert the bag with `mcap compress --compression none`)"
    } else {
        ""
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Hand-written CDR with explicit alignment (independent of the decoder).
    struct Cdr {
        buf: Vec<u8>,
        big: bool,
    }

    impl Cdr {
        fn new(big: bool) -> Self {
            Self {
                buf: vec![0x00, if big { 0x00 } else { 0x01 }, 0, 0],
                big,
            }
        }
        fn align(&mut self, n: usize) {
            while !(self.buf.len() - 4).is_multiple_of(n) {
                self.buf.push(0);
            }
        }
        fn bytes<const N: usize>(&mut self, le: [u8; N], be: [u8; N]) {
            self.align(N);
            self.buf.extend_from_slice(if self.big { &be } else { &le });
        }
        fn u32(&mut self, v: u32) {
            self.bytes(v.to_le_bytes(), v.to_be_bytes());
        }
        fn i32(&mut self, v: i32) {
            self.bytes(v.to_le_bytes(), v.to_be_bytes());
        }
        fn f32(&mut self, v: f32) {
            self.bytes(v.to_le_bytes(), v.to_be_bytes());
        }
        fn f64(&mut self, v: f64) {
            self.bytes(v.to_le_bytes(), v.to_be_bytes());
        }
        fn string(&mut self, s: &str) {
            self.u32(s.len() as u32 + 1);
            self.buf.extend_from_slice(s.as_bytes());
            self.buf.push(0);
        }
        fn header(&mut self, sec: i32, nanosec: u32, frame: &str) {
            self.i32(sec);
            self.u32(nanosec);
            self.string(frame);
        }
    }

    fn scan_bytes(big: bool, ranges: &[f32]) -> Vec<u8> {
        let mut c = Cdr::new(big);
        c.header(12, 500_000_000, "laser");
        for v in [-1.5f32, 1.5, 0.5, 0.001, 0.1, 0.15, 8.0] {
            c.f32(v);
        }
        c.u32(ranges.len() as u32);
        for &r in ranges {
            c.f32(r);
        }
        c.u32(0);
        c.buf
    }

    fn odom_bytes(big: bool) -> Vec<u8> {
        let mut c = Cdr::new(big);
        // A frame id of odd length puts the next f64 off an 8-byte boundary: padding follows.
        c.header(3, 7, "odom");
        c.string("base_link");
        let yaw = 0.75f64;
        for v in [
            1.25,
            -2.5,
            0.0,
            0.0,
            0.0,
            (yaw / 2.0).sin(),
            (yaw / 2.0).cos(),
        ] {
            c.f64(v);
        }
        for i in 0..36 {
            c.f64(i as f64);
        }
        for v in [0.2, 0.0, 0.0, 0.0, 0.0, 0.1] {
            c.f64(v);
        }
        for _ in 0..36 {
            c.f64(0.5);
        }
        c.buf
    }

    #[test]
    fn scans_and_odometry_decode_in_both_byte_orders() {
        for big in [false, true] {
            let scan: LaserScanMessage =
                decode_cdr(&scan_bytes(big, &[1.0, 2.5, 3.0, 4.0])).unwrap();
            assert_eq!(
                scan.header.stamp,
                Time {
                    sec: 12,
                    nanosec: 500_000_000
                }
            );
            assert_eq!(scan.header.frame_id, "laser");
            assert_eq!((scan.angle_min, scan.angle_increment), (-1.5, 0.5));
            assert_eq!((scan.range_min, scan.range_max), (0.15, 8.0));
            assert_eq!(scan.ranges, vec![1.0, 2.5, 3.0, 4.0]);
            assert!(scan.intensities.is_empty());
            let odom: OdometryMessage = decode_cdr(&odom_bytes(big)).unwrap();
            assert_eq!(odom.header.frame_id, "odom");
            assert_eq!(odom.child_frame_id, "base_link");
            assert_eq!(odom.pose.covariance.0[35], 35.0);
            assert_eq!(odom.twist.twist.angular.z, 0.1);
            let (t, pose) = odometry_pose(&odom).unwrap();
            assert_eq!(t, 3_000_000_007);
            assert_eq!((pose.x_m, pose.y_m), (1.25, -2.5));
            assert!((pose.theta_rad - 0.75).abs() < 1e-12, "{pose:?}");
        }
    }

    #[test]
    fn the_encapsulation_header_is_honoured() {
        let mut swapped = scan_bytes(true, &[1.0]);
        swapped[1] = 0x01; // big-endian body labelled little-endian
        let decoded: Result<LaserScanMessage, _> = decode_cdr(&swapped);
        assert!(decoded.map_or(true, |s| s.header.stamp.sec != 12));
        let mut pl = scan_bytes(false, &[1.0]);
        pl[1] = 0x03;
        let err = decode_cdr::<LaserScanMessage>(&pl).unwrap_err();
        assert!(err.contains("encapsulation 00 03"), "{err}");
        let err = decode_cdr::<LaserScanMessage>(&[0, 1]).unwrap_err();
        assert!(err.contains("encapsulation header"), "{err}");
        let full = scan_bytes(false, &[1.0, 2.0]);
        let err = decode_cdr::<LaserScanMessage>(&full[..full.len() - 3]).unwrap_err();
        assert!(err.starts_with("CDR"), "{err}");
    }

    #[test]
    fn rep_117_ranges_and_the_contract() {
        let message = LaserScanMessage {
            header: Header {
                stamp: Time {
                    sec: 10,
                    nanosec: 0,
                },
                frame_id: "laser".into(),
            },
            angle_min: -3.0,
            angle_max: 3.0,
            // Five left-out beams between two kept ones stay under half a turn apart.
            angle_increment: 0.5,
            time_increment: 0.01,
            range_min: 0.2,
            range_max: 6.0,
            ranges: vec![
                1.0,
                f32::INFINITY,
                f32::NAN,
                f32::NEG_INFINITY,
                0.1,
                7.0,
                6.0,
            ],
            intensities: vec![40.0, 0.0, 0.0, 0.0, 0.0, 0.0, 99.0],
            ..LaserScanMessage::default()
        };
        let mount = LidarMount {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: 0.5,
        };
        let scan = scan_to_lidar(&message, 9_000_000_000, &mount, 4).unwrap();
        // Kept: the return, +inf as no return, the return at range_max; NaN, -inf and the
        // ranges outside [range_min, range_max] carry no measurement.
        assert_eq!(scan.ranges_m, vec![1.0, 0.0, 6.0]);
        assert_eq!(scan.quality, vec![40, 0, 63]);
        let expected_angles = [-2.5f32, -2.0, 0.5];
        for (a, e) in scan.angles_rad.iter().zip(expected_angles) {
            assert!((a - e).abs() < 1e-6, "{a} vs {e}");
        }
        let expected_times = [1.0, 1.01, 1.06];
        for (t, e) in scan.times_s.iter().zip(expected_times) {
            assert!((t - e).abs() < 1e-6, "{t} vs {e}");
        }
        assert_eq!(scan.sequence, 4);
        // Counter-clockwise acquisition is within the contract.
        assert_eq!(scan.check_contract(), Ok(()));
        for (field, broken) in [
            (
                "angle_increment",
                LaserScanMessage {
                    angle_increment: f32::NAN,
                    ..message.clone()
                },
            ),
            (
                "time_increment",
                LaserScanMessage {
                    time_increment: -1.0,
                    ..message.clone()
                },
            ),
            (
                "range_max",
                LaserScanMessage {
                    range_max: 0.1,
                    ..message.clone()
                },
            ),
            (
                "full turn",
                LaserScanMessage {
                    angle_increment: 1.1,
                    ..message.clone()
                },
            ),
        ] {
            let err = scan_to_lidar(&broken, 0, &mount, 1).unwrap_err();
            assert!(err.contains(field), "{field}: {err}");
        }
    }

    #[test]
    fn yaw_of_quaternions() {
        let q = |yaw: f64, s: f64| Quaternion {
            x: 0.0,
            y: 0.0,
            z: s * (yaw / 2.0).sin(),
            w: s * (yaw / 2.0).cos(),
        };
        for yaw in [-3.0, -1.0, 0.0, 0.4, 2.9] {
            for scale in [1.0, 0.5, -2.0] {
                let got = quaternion_yaw(&q(yaw, scale)).unwrap();
                assert!((got - yaw).abs() < 1e-12, "{yaw} x {scale}: {got}");
            }
        }
        assert_eq!(quaternion_yaw(&Quaternion::default()), None);
    }

    #[test]
    fn metadata_lists_files_in_block_and_flow_style() {
        let text = "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n  \
                    relative_file_paths:\n    - bag_0.mcap\n    - \"bag_1.mcap\"\n  \
                    compression_format: \"\"\n  compression_mode: \"\"\n";
        let m = scan_metadata(text);
        assert_eq!(m.storage_identifier.as_deref(), Some("mcap"));
        assert_eq!(m.relative_file_paths, vec!["bag_0.mcap", "bag_1.mcap"]);
        assert_eq!(m.compression_mode.as_deref(), Some(""));
        let m = scan_metadata("  relative_file_paths: [a.mcap, 'b.mcap']\n");
        assert_eq!(m.relative_file_paths, vec!["a.mcap", "b.mcap"]);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]

        #[test]
        fn arbitrary_bytes_never_panic_the_decoders(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
            let _ = decode_cdr::<LaserScanMessage>(&bytes);
            let _ = decode_cdr::<OdometryMessage>(&bytes);
            let mount = LidarMount { x_m: 0.0, y_m: 0.0, yaw_rad: 0.0 };
            if let Ok(scan) = decode_cdr::<LaserScanMessage>(&bytes) {
                let _ = scan_to_lidar(&scan, 0, &mount, 1);
            }
            if let Ok(odom) = decode_cdr::<OdometryMessage>(&bytes) {
                let _ = odometry_pose(&odom);
            }
        }

        #[test]
        fn corrupted_real_messages_never_panic(
            big in any::<bool>(),
            flips in proptest::collection::vec((0usize..2000, any::<u8>()), 1..8),
            cut in 0usize..2000,
        ) {
            for mut bytes in [scan_bytes(big, &[1.0, f32::INFINITY, 2.0]), odom_bytes(big)] {
                for &(at, value) in &flips {
                    let i = at % bytes.len();
                    bytes[i] = value;
                }
                bytes.truncate(cut.max(1));
                let mount = LidarMount { x_m: 0.0, y_m: 0.0, yaw_rad: 0.0 };
                if let Ok(scan) = decode_cdr::<LaserScanMessage>(&bytes) {
                    let _ = scan_to_lidar(&scan, 0, &mount, 1);
                }
                if let Ok(odom) = decode_cdr::<OdometryMessage>(&bytes) {
                    let _ = odometry_pose(&odom);
                }
            }
        }
    }
}
