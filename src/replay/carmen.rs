//! CARMEN logs (`.clf`, `.log`, `.gfs.log`, and any of them bzip2-compressed as `.bz2`): the
//! text format of the Radish data sets and the Freiburg SLAM benchmark, one message a line.
//! The front laser's scans and the odometry become [`ReplayTick`]s, as a ROS 2 bag's do
//! ([`super::bag`]): scans in the [`LidarScan`] contract, odometry as poses.
//!
//! Messages read (anything else, and `#` comments, is skipped and counted by name):
//! - `FLASER n r1..rn x y theta odom_x odom_y odom_theta ipc_timestamp host logger_timestamp`:
//!   n beams over 180° from -90°, counter-clockwise (181 or 361 beams: both ends included,
//!   as GMapping reads them); the odometry pose is the robot's at the scan; the laser sits
//!   `robot_frontlaser_offset` ahead of the robot's centre (a `PARAM`, default 0);
//! - `ROBOTLASER1 type start_angle fov resolution max_range accuracy remission_mode n r1..rn
//!   m e1..em laser_x laser_y laser_theta robot_x robot_y robot_theta tv rv fsd ssd
//!   turn_axis ipc_timestamp host logger_timestamp`: the laser's offset is its pose in the
//!   robot pose's frame (one offset a log: a scan whose offset differs is an error);
//! - `RAWLASER1 type start_angle fov resolution max_range accuracy remission_mode n r1..rn m
//!   e1..em ipc_timestamp host logger_timestamp`: no pose; its beams take the odometry the
//!   history interpolates at its time from the `ODOM` lines around it, and a scan before the
//!   first `ODOM` is dropped (counted);
//! - `ODOM x y theta tv rv accel ipc_timestamp host logger_timestamp`;
//! - `PARAM name value ...`: `robot_frontlaser_offset` (m) and `robot_front_laser_max` (m).
//!
//! A log's scans come from one message type, the first of ROBOTLASER1, FLASER, RAWLASER1
//! that it holds (CARMEN's logger may write the same scan as two of them); the others are
//! counted as skipped.
//!
//! Ranges: a reading at or beyond the sensor's maximum is no return (0.0 in the scan
//! contract). The maximum is the message's own `max_range` (ROBOTLASER1, RAWLASER1); for
//! FLASER, which carries none, `robot_front_laser_max` if the log sets it, else the largest
//! reading of the log's scans when it recurs (a SICK reports its maximum for every beam
//! that saw nothing: 81.83 m thousands of times on Intel; a true return at exactly the
//! longest distance twice is not to be expected). Readings <= 0 or not finite measured
//! nothing and are left out.
//!
//! Time. The timestamp of a message is its `ipc_timestamp`, kept exactly as written for
//! each scan ([`CarmenLog::scan_stamps`]: the Kümmerle relations name scans by it). Those
//! stamps are not monotone (Intel steps back 631 times, by up to 0.9 s), and the order of
//! the lines is the true order: the replay clock clamps each stamp to at least the one
//! before it, in line order ([`CLOCK_STEP_S`] after it, so that no two messages share a
//! time), and starts at the first. Every beam of a scan is at its
//! scan's time (the log gives no per-beam times). Ticks are of the control period, tick k
//! at k periods; an input goes to the first tick not before it, and a second scan within
//! one period to the next free tick, as for a bag.

use super::{ReplayError, ReplayTick};
use crate::components::{EstimatedPose, LidarScan, OdometryHistory, OdometryPose, Robot};
use crate::config::LidarMount;
use crate::geometry::{Pose2, wrap_angle};
use crate::recording::raw::RawClock;
use bevy_ecs::prelude::*;
use std::collections::BTreeMap;
use std::io::Read as _;
use std::path::Path;

/// How far after the previous message a message whose stamp is not later is put on the
/// replay clock, s.
pub const CLOCK_STEP_S: f64 = 1e-6;

/// The longest log replayed, s: ticks are kept in memory, one per control period.
pub const MAX_LOG_DURATION_S: f64 = 3.0 * 3600.0;

/// Whether `path` names a CARMEN log by its extension: `.clf`, `.log` (so `.gfs.log`), each
/// optionally followed by `.bz2`.
pub fn is_carmen_log(path: &Path) -> bool {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    let name = name.strip_suffix(".bz2").unwrap_or(&name);
    name.ends_with(".clf") || name.ends_with(".log")
}

/// The laser message type a log's scans were read from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum LaserKind {
    /// `ROBOTLASER1`: with the laser's and the robot's poses.
    RobotLaser1,
    /// `FLASER`: the old front-laser message, with the odometry pose.
    Flaser,
    /// `RAWLASER1`: no pose.
    RawLaser1,
}

impl LaserKind {
    /// The message's name in the log.
    pub fn name(self) -> &'static str {
        match self {
            LaserKind::RobotLaser1 => "ROBOTLASER1",
            LaserKind::Flaser => "FLASER",
            LaserKind::RawLaser1 => "RAWLASER1",
        }
    }
}

/// A CARMEN log read back: its ticks and what they hold.
#[derive(Clone, Debug)]
pub struct CarmenLog {
    /// One tick per control period from the first message to the last.
    pub ticks: Vec<ReplayTick>,
    /// The first odometry pose: where the robot starts, in the odometry frame.
    pub start: Pose2,
    /// Which message the scans were read from (None: the log has no scans).
    pub laser: Option<LaserKind>,
    /// Scans in the ticks.
    pub scans: usize,
    /// Each scan's own `ipc_timestamp`, as written in the log: scan k (its `sequence`,
    /// from 1) is at index k - 1.
    pub scan_stamps: Vec<f64>,
    /// `ODOM` messages read.
    pub odometry: usize,
    /// Scans dropped: RAWLASER1 scans before the first odometry.
    pub unpaired_scans: usize,
    /// Lines skipped, by message name (unknown types, and the laser types not used).
    pub skipped: BTreeMap<String, usize>,
    /// Messages whose stamp was before the previous message's (clamped on the replay clock).
    pub stamps_stepping_back: usize,
    /// Seconds from the first message to the last, on the replay clock.
    pub duration_s: f64,
    /// The sensor's maximum range, m (the smallest over the scans): how far a no-return
    /// beam saw nothing. Infinite without scans.
    pub range_max_m: f64,
    /// The laser's pose in the robot frame (`robot_frontlaser_offset`, or ROBOTLASER1's).
    pub mount: LidarMount,
}

/// Read the CARMEN log at `path` (decompressed first when its name ends in `.bz2`), as
/// ticks of `period_s`. Errors name the file and, for its content, the line.
pub fn load_log(path: &Path, period_s: f64) -> Result<CarmenLog, ReplayError> {
    let bad = |message: String| ReplayError {
        file: path.display().to_string(),
        message,
    };
    let bytes = std::fs::read(path).map_err(|e| bad(e.to_string()))?;
    let is_bz2 = path
        .extension()
        .is_some_and(|x| x.eq_ignore_ascii_case("bz2"));
    let bytes = if is_bz2 {
        let mut text = Vec::new();
        bzip2::read::MultiBzDecoder::new(bytes.as_slice())
            .read_to_end(&mut text)
            .map_err(|e| bad(format!("not a readable bzip2 file: {e}")))?;
        text
    } else {
        bytes
    };
    let text = match std::str::from_utf8(&bytes) {
        Ok(text) => text,
        Err(e) => {
            let line = bytes[..e.valid_up_to()]
                .iter()
                .filter(|&&b| b == b'\n')
                .count()
                + 1;
            return Err(ReplayError {
                file: format!("{}:{line}", path.display()),
                message: "not text (invalid UTF-8)".into(),
            });
        }
    };
    parse_log(text, path, period_s)
}

/// One laser scan as read from its line.
#[derive(Clone, Debug, PartialEq)]
struct LaserLine {
    kind: LaserKind,
    /// The sensor's readings, m.
    ranges: Vec<f64>,
    /// First beam's angle in the laser frame, rad.
    start_angle_rad: f64,
    /// Angle between beams, rad.
    increment_rad: f64,
    /// The message's own maximum range, m (FLASER has none).
    max_range_m: Option<f64>,
    /// The robot's odometry pose at the scan (RAWLASER1 has none).
    odometry: Option<Pose2>,
    /// The laser's pose in the robot's frame (ROBOTLASER1 only).
    laser_offset: Option<Pose2>,
}

/// What one line says.
#[derive(Clone, Debug, PartialEq)]
enum Line {
    Laser(Box<LaserLine>, f64),
    Odometry(Pose2, f64),
    Param(String, String),
    Skipped(String),
}

/// The whitespace-separated fields of a line, read in order; errors say which field.
struct Fields<'a> {
    words: std::iter::Peekable<std::str::SplitWhitespace<'a>>,
    index: usize,
}

impl<'a> Fields<'a> {
    fn new(text: &'a str) -> Self {
        Self {
            words: text.split_whitespace().peekable(),
            index: 0,
        }
    }

    fn word(&mut self, what: &str) -> Result<&'a str, String> {
        self.index += 1;
        self.words
            .next()
            .ok_or_else(|| format!("field {} ({what}) is missing", self.index))
    }

    fn number(&mut self, what: &str) -> Result<f64, String> {
        let word = self.word(what)?;
        match word.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(format!(
                "field {} ({what}) `{word}` is not a finite number",
                self.index
            )),
        }
    }

    fn count(&mut self, what: &str) -> Result<usize, String> {
        let word = self.word(what)?;
        match word.parse::<usize>() {
            // More readings than any laser makes is a damaged count, not a scan to allocate.
            Ok(n) if n <= MAX_BEAMS => Ok(n),
            _ => Err(format!(
                "field {} ({what}) `{word}` is not a count of at most {MAX_BEAMS}",
                self.index
            )),
        }
    }

    fn numbers(&mut self, n: usize, what: &str) -> Result<Vec<f64>, String> {
        (0..n).map(|_| self.number(what)).collect()
    }

    fn pose(&mut self, what: &str) -> Result<Pose2, String> {
        let x = self.number(&format!("{what} x"))?;
        let y = self.number(&format!("{what} y"))?;
        let theta = self.number(&format!("{what} theta"))?;
        Ok(Pose2::new(x, y, theta))
    }

    /// `ipc_timestamp ipc_hostname logger_timestamp`: the first.
    fn stamp(&mut self) -> Result<f64, String> {
        let stamp = self.number("ipc_timestamp")?;
        self.word("ipc_hostname")?;
        self.number("logger_timestamp")?;
        Ok(stamp)
    }
}

/// The most readings one scan may hold (a 0.25° scan over a full turn has 1440).
const MAX_BEAMS: usize = 10_000;

/// Read one line; `Ok(None)` for a blank line or a comment.
fn parse_line(text: &str) -> Result<Option<Line>, String> {
    let mut f = Fields::new(text);
    let Some(&name) = f.words.peek() else {
        return Ok(None);
    };
    if name.starts_with('#') {
        return Ok(None);
    }
    f.word("message name")?;
    let line = match name {
        "FLASER" => {
            let n = f.count("num_readings")?;
            let ranges = f.numbers(n, "range")?;
            f.pose("laser pose")?;
            let odometry = f.pose("odometry pose")?;
            let stamp = f.stamp()?;
            // 180° from -90°: 181 (361) beams include both ends, 180 (360) stop one step
            // short, as GMapping's reader places them.
            let steps = (2 * (n / 2)).max(1);
            Line::Laser(
                Box::new(LaserLine {
                    kind: LaserKind::Flaser,
                    ranges,
                    start_angle_rad: -std::f64::consts::FRAC_PI_2,
                    increment_rad: std::f64::consts::PI / steps as f64,
                    max_range_m: None,
                    odometry: Some(odometry),
                    laser_offset: None,
                }),
                stamp,
            )
        }
        "ROBOTLASER1" | "RAWLASER1" => {
            let kind = if name == "RAWLASER1" {
                LaserKind::RawLaser1
            } else {
                LaserKind::RobotLaser1
            };
            f.word("laser_type")?;
            let start_angle_rad = f.number("start_angle")?;
            f.number("field_of_view")?;
            let increment_rad = f.number("angular_resolution")?;
            let max_range_m = f.number("maximum_range")?;
            f.number("accuracy")?;
            f.word("remission_mode")?;
            let n = f.count("num_readings")?;
            let ranges = f.numbers(n, "range")?;
            let m = f.count("num_remissions")?;
            f.numbers(m, "remission")?;
            let (mut odometry, mut laser_offset) = (None, None);
            if kind == LaserKind::RobotLaser1 {
                let laser = f.pose("laser pose")?;
                let robot = f.pose("robot pose")?;
                for what in [
                    "laser_tv",
                    "laser_rv",
                    "forward_safety_dist",
                    "side_safety_dist",
                    "turn_axis",
                ] {
                    f.number(what)?;
                }
                laser_offset = Some(robot.between(&laser));
                odometry = Some(robot);
            }
            let stamp = f.stamp()?;
            if max_range_m <= 0.0 {
                return Err(format!("maximum_range {max_range_m} m is not positive"));
            }
            Line::Laser(
                Box::new(LaserLine {
                    kind,
                    ranges,
                    start_angle_rad,
                    increment_rad,
                    max_range_m: Some(max_range_m),
                    odometry,
                    laser_offset,
                }),
                stamp,
            )
        }
        "ODOM" => {
            let pose = f.pose("pose")?;
            for what in ["tv", "rv", "accel"] {
                f.number(what)?;
            }
            Line::Odometry(pose, f.stamp()?)
        }
        "PARAM" => {
            let param = f.word("param_name")?.to_string();
            let value = f.word("param_value")?.to_string();
            Line::Param(param, value)
        }
        other => Line::Skipped(other.to_string()),
    };
    Ok(Some(line))
}

/// [`load_log`] of text in memory (`file` names it in errors).
pub fn parse_log(text: &str, file: &Path, period_s: f64) -> Result<CarmenLog, ReplayError> {
    let at_line = |line: usize, message: String| ReplayError {
        file: format!("{}:{line}", file.display()),
        message,
    };
    if !(period_s.is_finite() && period_s > 0.0) {
        return Err(ReplayError {
            file: file.display().to_string(),
            message: format!("control period {period_s} s is not positive"),
        });
    }
    let mut lines: Vec<(usize, Line)> = Vec::new();
    let mut params: BTreeMap<String, (usize, String)> = BTreeMap::new();
    let mut skipped: BTreeMap<String, usize> = BTreeMap::new();
    for (i, text) in text.lines().enumerate() {
        let number = i + 1;
        let Some(line) = parse_line(text).map_err(|e| at_line(number, e))? else {
            continue;
        };
        match line {
            Line::Param(name, value) => {
                params.entry(name).or_insert((number, value));
            }
            Line::Skipped(name) => *skipped.entry(name).or_default() += 1,
            other => lines.push((number, other)),
        }
    }
    let param_m = |name: &str| -> Result<Option<f64>, ReplayError> {
        let Some((line, value)) = params.get(name) else {
            return Ok(None);
        };
        match value.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(Some(v)),
            _ => Err(at_line(
                *line,
                format!("PARAM {name} `{value}` is not a finite number of metres"),
            )),
        }
    };
    let frontlaser_offset_m = param_m("robot_frontlaser_offset")?.unwrap_or(0.0);
    let front_laser_max_m = param_m("robot_front_laser_max")?;
    if front_laser_max_m.is_some_and(|m| m <= 0.0) {
        let line = params.get("robot_front_laser_max").map_or(0, |p| p.0);
        return Err(at_line(
            line,
            "PARAM robot_front_laser_max is not positive".into(),
        ));
    }

    // One laser message type a log (see the module doc).
    let laser = lines
        .iter()
        .filter_map(|(_, l)| match l {
            Line::Laser(scan, _) => Some(scan.kind),
            _ => None,
        })
        .min();
    lines.retain(|(_, l)| match l {
        Line::Laser(scan, _) if Some(scan.kind) != laser => {
            *skipped.entry(scan.kind.name().to_string()).or_default() += 1;
            false
        }
        _ => true,
    });

    // The mount: ROBOTLASER1's own offset (the same for every scan), else the PARAM.
    let mut mount = LidarMount {
        x_m: frontlaser_offset_m,
        y_m: 0.0,
        yaw_rad: 0.0,
    };
    if laser == Some(LaserKind::RobotLaser1) {
        let mut first: Option<Pose2> = None;
        for (number, l) in &lines {
            let Line::Laser(scan, _) = l else { continue };
            let Some(offset) = scan.laser_offset else {
                continue;
            };
            match first {
                None => first = Some(offset),
                Some(f) => {
                    let moved = f.distance_to(&offset);
                    let turned = f.heading_error_to(&offset).abs();
                    // The poses are printed to 1e-6: far from that, the laser moved on the
                    // robot, which one mount cannot describe.
                    if moved > 0.01 || turned > 0.01 {
                        return Err(at_line(
                            *number,
                            format!(
                                "the laser's offset ({:.3}, {:.3}, {:.3}) differs from the \
                                 first scan's ({:.3}, {:.3}, {:.3}): one mount a log is read",
                                offset.x_m, offset.y_m, offset.theta_rad, f.x_m, f.y_m, f.theta_rad
                            ),
                        ));
                    }
                }
            }
        }
        if let Some(f) = first {
            mount = LidarMount {
                x_m: f.x_m,
                y_m: f.y_m,
                yaw_rad: wrap_angle(f.theta_rad),
            };
        }
    }

    // FLASER's maximum (see the module doc).
    let flaser_max_m = if laser == Some(LaserKind::Flaser) {
        front_laser_max_m.or_else(|| {
            let mut largest = f64::NEG_INFINITY;
            let mut times = 0usize;
            for (_, l) in &lines {
                let Line::Laser(scan, _) = l else { continue };
                for &r in &scan.ranges {
                    if r > largest {
                        (largest, times) = (r, 1);
                    } else if r == largest {
                        times += 1;
                    }
                }
            }
            (times >= 2).then_some(largest)
        })
    } else {
        None
    };

    // The replay clock from line order.
    let mut log = CarmenLog {
        ticks: Vec::new(),
        start: Pose2::default(),
        laser,
        scans: 0,
        scan_stamps: Vec::new(),
        odometry: 0,
        unpaired_scans: 0,
        skipped,
        stamps_stepping_back: 0,
        duration_s: 0.0,
        range_max_m: f64::INFINITY,
        mount,
    };
    let mut t0: Option<f64> = None;
    let mut previous = f64::NEG_INFINITY;
    let mut start: Option<Pose2> = None;
    for (number, line) in lines {
        let stamp = match &line {
            Line::Laser(_, s) | Line::Odometry(_, s) => *s,
            _ => continue,
        };
        if stamp < previous {
            log.stamps_stepping_back += 1;
        }
        // Strictly after the previous message, so that a scan's odometry pose is the only
        // sample at its time in the odometry history.
        let clamped = if stamp > previous {
            stamp
        } else {
            previous + CLOCK_STEP_S
        };
        previous = clamped;
        let t = clamped - *t0.get_or_insert(clamped);
        if t > MAX_LOG_DURATION_S {
            return Err(at_line(
                number,
                format!(
                    "stamp {stamp}: the messages span {t:.0} s, over the {MAX_LOG_DURATION_S:.0} \
                     s replayed (a stamp far from the others?)"
                ),
            ));
        }
        log.duration_s = log.duration_s.max(t);
        // Tick k (from 1) is at k periods; an input goes to the first tick not before it.
        let mut k = ((t / period_s) - 1e-9).ceil().max(1.0) as usize;
        match line {
            Line::Odometry(pose, _) => {
                start.get_or_insert(pose);
                log.odometry += 1;
                grow(&mut log.ticks, k, period_s);
                log.ticks[k - 1].odometry.push((t, pose));
            }
            Line::Laser(scan, _) => {
                if let Some(pose) = scan.odometry {
                    start.get_or_insert(pose);
                } else if start.is_none() {
                    log.unpaired_scans += 1;
                    continue;
                }
                let max_m = scan.max_range_m.or(flaser_max_m).unwrap_or(f64::INFINITY);
                let sequence = log.scans as u64 + 1;
                let lidar = scan_to_lidar(&scan, max_m, &log.mount, t, sequence)
                    .map_err(|e| at_line(number, e))?;
                log.range_max_m = log.range_max_m.min(max_m);
                if let Some(pose) = scan.odometry {
                    grow(&mut log.ticks, k, period_s);
                    log.ticks[k - 1].odometry.push((t, pose));
                }
                // Two scans within one period: the later waits for the next free tick.
                loop {
                    grow(&mut log.ticks, k, period_s);
                    if log.ticks[k - 1].scan.is_none() {
                        break;
                    }
                    k += 1;
                }
                log.ticks[k - 1].scan = Some(lidar);
                log.scans += 1;
                log.scan_stamps.push(stamp);
            }
            _ => {}
        }
    }
    log.start = start.unwrap_or_default();
    if log.odometry == 0 && log.scans == 0 {
        return Err(ReplayError {
            file: file.display().to_string(),
            message: format!(
                "no ODOM, FLASER, ROBOTLASER1 or RAWLASER1 message: nothing to replay{}",
                if log.skipped.is_empty() {
                    String::new()
                } else {
                    let names: Vec<String> = log
                        .skipped
                        .iter()
                        .map(|(name, n)| format!("{n} {name}"))
                        .collect();
                    format!(" (skipped: {})", names.join(", "))
                }
            ),
        });
    }
    Ok(log)
}

/// A scan in the [`LidarScan`] contract at time `t_s`: angles in the robot frame (the
/// mount's yaw added), readings at or beyond `max_range_m` as no return (0.0), readings that
/// measured nothing left out.
fn scan_to_lidar(
    scan: &LaserLine,
    max_range_m: f64,
    mount: &LidarMount,
    t_s: f64,
    sequence: u64,
) -> Result<LidarScan, String> {
    let n = scan.ranges.len();
    let increment = scan.increment_rad;
    super::check_one_sweep(n, increment)?;
    let mut lidar = LidarScan {
        sequence,
        ..LidarScan::default()
    };
    for (i, &range) in scan.ranges.iter().enumerate() {
        let kept = if range >= max_range_m {
            0.0
        } else if range > 0.0 {
            range as f32
        } else {
            continue;
        };
        let mut angle =
            wrap_angle(scan.start_angle_rad + i as f64 * increment + mount.yaw_rad) as f32;
        // An f64 just under pi can round up to f32's pi, outside [-pi, pi).
        if angle >= std::f32::consts::PI {
            angle = -std::f32::consts::PI;
        }
        lidar.ranges_m.push(kept);
        lidar.angles_rad.push(angle);
        lidar.quality.push(0);
        lidar.times_s.push(t_s);
    }
    Ok(lidar)
}

/// The estimated pose at each scan of a log with scan timestamps, by the scan's own log
/// timestamp (what `scan_poses.csv` holds and the relation metric reads).
#[derive(Resource, Clone, Debug, Default)]
pub struct ScanPoses {
    /// Scan k's log timestamp at k - 1.
    stamps: Vec<f64>,
    /// (log timestamp, estimated pose at the scan), in scan order.
    pub poses: Vec<(f64, Pose2)>,
    /// Each entry's scan (its `LidarScan::sequence`).
    sequences: Vec<u64>,
    last_sequence: u64,
}

impl ScanPoses {
    /// Empty, for scans with `stamps`.
    pub fn new(stamps: Vec<f64>) -> Self {
        Self {
            poses: Vec::with_capacity(stamps.len()),
            sequences: Vec::with_capacity(stamps.len()),
            stamps,
            last_sequence: 0,
        }
    }

    /// Give each recorded scan the pose `pose_of` has for its sequence (an estimator's
    /// final, optimised trajectory); scans it has none for keep theirs.
    pub fn rewrite(&mut self, mut pose_of: impl FnMut(u64) -> Option<Pose2>) {
        for ((_, pose), &sequence) in self.poses.iter_mut().zip(&self.sequences) {
            if let Some(p) = pose_of(sequence) {
                *pose = p;
            }
        }
    }
}

/// Record: on a new scan, the estimate at the scan's own time. The estimate is published at
/// the tick's odometry; the odometry's motion from the scan's time to now is taken back off
/// (the estimate's correction of the odometry, applied at the scan), so the pose is the
/// scan's even when the tick is a little later than it.
pub fn scan_pose_system(
    mut poses: ResMut<ScanPoses>,
    query: Query<(&LidarScan, &EstimatedPose, &OdometryPose, &OdometryHistory), With<Robot>>,
) {
    for (scan, estimate, odometry, history) in &query {
        if scan.sequence == 0 || scan.sequence == poses.last_sequence {
            continue;
        }
        poses.last_sequence = scan.sequence;
        let Some(stamp) = usize::try_from(scan.sequence - 1)
            .ok()
            .and_then(|i| poses.stamps.get(i).copied())
        else {
            continue;
        };
        let at_scan = scan
            .times_s
            .last()
            .and_then(|&t| history.pose_at_clamped(t))
            .map_or(odometry.0, |(pose, _)| pose);
        let pose = estimate.0.compose(&odometry.0.between(&at_scan));
        poses.poses.push((stamp, pose));
        poses.sequences.push(scan.sequence);
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const PERIOD: f64 = 0.02;

    fn parse(text: &str) -> Result<CarmenLog, ReplayError> {
        parse_log(text, Path::new("t.clf"), PERIOD)
    }

    fn flaser(ranges: &[f64], odom: (f64, f64, f64), stamp: &str) -> String {
        let r: Vec<String> = ranges.iter().map(|r| r.to_string()).collect();
        format!(
            "FLASER {} {} {} {} {} {} {} {} {stamp} host 0.5",
            ranges.len(),
            r.join(" "),
            odom.0,
            odom.1,
            odom.2,
            odom.0,
            odom.1,
            odom.2
        )
    }

    fn scans(log: &CarmenLog) -> Vec<&LidarScan> {
        log.ticks.iter().filter_map(|t| t.scan.as_ref()).collect()
    }

    #[test]
    fn rewrite_replaces_the_poses_of_the_scans_it_is_given() {
        let mut poses = ScanPoses::new(vec![10.0, 20.0, 30.0]);
        // Scan 2 was not recorded.
        poses.poses = vec![(10.0, Pose2::default()), (30.0, Pose2::default())];
        poses.sequences = vec![1, 3];
        let moved = Pose2::new(1.0, 2.0, 0.5);
        poses.rewrite(|sequence| (sequence == 3).then_some(moved));
        assert_eq!(poses.poses, vec![(10.0, Pose2::default()), (30.0, moved)]);
    }

    #[test]
    fn flaser_beams_odometry_and_no_returns() {
        let text = format!(
            "# a comment\nPARAM robot_frontlaser_offset 0.12 nohost 0\n\
             ODOM 1.0 2.0 0.5 0 0 0 100.0 nohost 0.0\n{}\n{}\nSYNC tag\nTRUEPOS 1 2 3 4 5 6 \
             100.2 h 0.2\n",
            flaser(&[1.5, 81.83, 2.0, 0.0], (1.1, 2.0, 0.5), "100.05"),
            flaser(&[1.0, 81.83, 3.0, 4.0], (1.2, 2.0, 0.5), "100.1"),
        );
        let log = parse(&text).unwrap();
        assert_eq!(log.laser, Some(LaserKind::Flaser));
        assert_eq!((log.scans, log.odometry), (2, 1));
        assert_eq!(log.scan_stamps, vec![100.05, 100.1]);
        assert_eq!(log.start, Pose2::new(1.0, 2.0, 0.5));
        assert_eq!(log.mount.x_m, 0.12);
        assert_eq!(log.range_max_m, 81.83);
        assert_eq!(log.skipped.get("SYNC"), Some(&1));
        assert_eq!(log.skipped.get("TRUEPOS"), Some(&1));
        let s = scans(&log);
        // 81.83 recurs: the sensor's maximum, no return; 0.0 measured nothing: left out.
        assert_eq!(s[0].ranges_m, vec![1.5, 0.0, 2.0]);
        assert_eq!(s[1].ranges_m, vec![1.0, 0.0, 3.0, 4.0]);
        assert_eq!((s[0].sequence, s[1].sequence), (1, 2));
        // Four beams over 180° from -90°, 45° apart, counter-clockwise.
        let expected = [-90.0f64, -45.0, 0.0, 45.0];
        for (a, e) in s[1].angles_rad.iter().zip(expected) {
            assert!((f64::from(*a) - e.to_radians()).abs() < 1e-6, "{a} vs {e}");
        }
        assert_eq!(s[1].check_contract(), Ok(()));
        // Times from the first stamp; the scan's odometry is in its tick with it.
        assert!((s[1].times_s[0] - 0.1).abs() < 1e-9);
        let scan_tick = log
            .ticks
            .iter()
            .find(|t| t.scan.as_ref().is_some_and(|s| s.sequence == 2))
            .unwrap();
        assert_eq!(scan_tick.odometry.len(), 1);
        assert!((scan_tick.odometry[0].0 - 0.1).abs() < 1e-9);
        assert_eq!(scan_tick.odometry[0].1, Pose2::new(1.2, 2.0, 0.5));
        assert!((log.duration_s - 0.1).abs() < 1e-9);
    }

    #[test]
    fn odd_beam_counts_span_both_ends() {
        let ranges = vec![1.0; 181];
        let log = parse(&flaser(&ranges, (0.0, 0.0, 0.0), "5.0")).unwrap();
        let s = scans(&log);
        let a = &s[0].angles_rad;
        assert!((f64::from(a[0]) + 90f64.to_radians()).abs() < 1e-6);
        assert!((f64::from(a[1] - a[0]) - 1f64.to_radians()).abs() < 1e-6);
        // +90° is the last beam (f32 rounding of pi/2 aside).
        assert!((f64::from(a[180]) - 90f64.to_radians()).abs() < 1e-6);
        // The largest reading recurs: it is the sensor's maximum, and every beam is a no
        // return. A log whose largest reading is alone keeps every reading as a return.
        assert!(s[0].ranges_m.iter().all(|&r| r == 0.0));
        let distinct: Vec<f64> = (0..180).map(|i| 1.0 + i as f64 * 0.01).collect();
        let log = parse(&flaser(&distinct, (0.0, 0.0, 0.0), "5.0")).unwrap();
        assert!(scans(&log)[0].ranges_m.iter().all(|&r| r > 0.0));
        assert_eq!(log.range_max_m, f64::INFINITY);
    }

    #[test]
    fn front_laser_max_param_sets_the_no_return_range() {
        let text = format!(
            "PARAM robot_front_laser_max 80.99 1.0 h 1.0\n{}",
            flaser(&[81.91, 5.0, 80.99, 3.0], (0.0, 0.0, 0.0), "7.0")
        );
        let log = parse(&text).unwrap();
        assert_eq!(scans(&log)[0].ranges_m, vec![0.0, 5.0, 0.0, 3.0]);
        assert_eq!(log.range_max_m, 80.99);
    }

    #[test]
    fn stamps_stepping_back_are_clamped_and_kept_for_relations() {
        let text = [
            flaser(&[1.0, 2.0], (0.0, 0.0, 0.0), "10.0"),
            flaser(&[1.0, 2.0], (0.1, 0.0, 0.0), "10.5"),
            // Steps back 0.3 s: replayed just after 10.5, its own stamp kept.
            flaser(&[1.0, 2.0], (0.2, 0.0, 0.0), "10.2"),
            flaser(&[1.0, 2.0], (0.3, 0.0, 0.0), "11.0"),
        ]
        .join("\n");
        let log = parse(&text).unwrap();
        assert_eq!(log.stamps_stepping_back, 1);
        assert_eq!(log.scan_stamps, vec![10.0, 10.5, 10.2, 11.0]);
        let s = scans(&log);
        let times: Vec<f64> = s.iter().map(|s| s.times_s[0]).collect();
        assert_eq!(times[..2], [0.0, 0.5]);
        assert!((times[2] - (0.5 + CLOCK_STEP_S)).abs() < 1e-9, "{times:?}");
        assert_eq!(times[3], 1.0);
        // Line order is the order of the scans, and the clock never goes back.
        let seqs: Vec<u64> = s.iter().map(|s| s.sequence).collect();
        assert_eq!(seqs, vec![1, 2, 3, 4]);
        let mut last = f64::NEG_INFINITY;
        for tick in &log.ticks {
            for (t, _) in &tick.odometry {
                assert!(*t >= last);
                last = *t;
            }
        }
    }

    #[test]
    fn robotlaser1_offset_and_rawlaser_pairing() {
        // Laser 0.2 m ahead of the robot, turned by 0.1 rad; the robot at (1, 1, pi/2).
        let robot = Pose2::new(1.0, 1.0, std::f64::consts::FRAC_PI_2);
        let laser = robot.compose(&Pose2::new(0.2, 0.0, 0.1));
        let robotlaser = |laser: Pose2| {
            format!(
                "ROBOTLASER1 0 -1.5 3.0 1.0 20.0 0.01 0 4 1.0 20.0 25.0 2.0 0 {} {} {} {} {} {} \
                 0 0 0 0 0 50.0 h 50.0",
                laser.x_m, laser.y_m, laser.theta_rad, robot.x_m, robot.y_m, robot.theta_rad
            )
        };
        let line = robotlaser(laser);
        let log = parse(&format!(
            "{line}\n{}",
            flaser(&[1.0], (0.0, 0.0, 0.0), "50.1")
        ))
        .unwrap();
        assert_eq!(log.laser, Some(LaserKind::RobotLaser1));
        assert_eq!(log.skipped.get("FLASER"), Some(&1));
        assert!((log.mount.x_m - 0.2).abs() < 1e-9 && log.mount.y_m.abs() < 1e-9);
        assert!((log.mount.yaw_rad - 0.1).abs() < 1e-9);
        let s = scans(&log);
        // Readings at or beyond max_range (20) are no returns.
        assert_eq!(s[0].ranges_m, vec![1.0, 0.0, 0.0, 2.0]);
        assert!((f64::from(s[0].angles_rad[0]) - (-1.5 + 0.1)).abs() < 1e-6);
        assert_eq!(log.start, robot);

        // A second scan whose laser sits elsewhere on the robot is an error naming its line.
        let moved = robotlaser(robot.compose(&Pose2::new(0.3, 0.0, 0.1)));
        let err = parse(&format!("{line}\n{moved}")).unwrap_err();
        assert_eq!(err.file, "t.clf:2");
        assert!(err.message.contains("offset"), "{}", err.message);

        // RAWLASER1: none before the first ODOM; then paired with the odometry history.
        let raw =
            |stamp: &str| format!("RAWLASER1 0 -1.5 3.0 1.0 20.0 0.01 0 2 1.0 2.0 0 {stamp} h 0");
        let text = [
            raw("1.0"),
            "ODOM 0.5 0 0 0 0 0 1.1 h 0".to_string(),
            raw("1.2"),
        ]
        .join("\n");
        let log = parse(&text).unwrap();
        assert_eq!((log.scans, log.unpaired_scans), (1, 1));
        assert_eq!(log.scan_stamps, vec![1.2]);
        assert_eq!(log.start, Pose2::new(0.5, 0.0, 0.0));
    }

    #[test]
    fn errors_name_the_line_and_field() {
        let good = flaser(&[1.0, 2.0], (0.0, 0.0, 0.0), "1.0");
        for (text, line, needle) in [
            (
                format!("{good}\nFLASER 2 1.0 x 0 0 0 0 0 0 1 h 1"),
                2,
                "field 4 (range)",
            ),
            (format!("{good}\n\nFLASER 3 1.0 2.0"), 3, "missing"),
            (format!("ODOM 1 2 nan 0 0 0 1 h 1\n{good}"), 1, "theta"),
            ("FLASER 99999999 1".to_string(), 1, "count"),
            (
                "PARAM robot_frontlaser_offset abc\n".to_string() + &good,
                1,
                "offset",
            ),
        ] {
            let err = parse(&text).unwrap_err();
            assert_eq!(err.file, format!("t.clf:{line}"), "{text}");
            assert!(err.message.contains(needle), "{needle}: {}", err.message);
        }
        let err = parse("# nothing\nSYNC a\n").unwrap_err();
        assert!(err.message.contains("nothing to replay") && err.message.contains("1 SYNC"));
        // A stamp far from the others.
        let text = format!("{good}\n{}", flaser(&[1.0], (0.0, 0.0, 0.0), "1e7"));
        let err = parse(&text).unwrap_err();
        assert_eq!(err.file, "t.clf:2");
    }

    #[test]
    fn file_names_and_bzip2() {
        for (name, yes) in [
            ("intel.clf", true),
            ("intel.clf.bz2", true),
            ("run.gfs.log", true),
            ("a.LOG", true),
            ("run.mcap", false),
            ("bag", false),
            ("x.bz2", false),
        ] {
            assert_eq!(is_carmen_log(Path::new(name)), yes, "{name}");
        }
        let dir = std::env::temp_dir().join(format!("botlab-carmen-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let text = flaser(&[1.0, 2.0], (0.0, 0.0, 0.0), "3.0");
        let mut packed = Vec::new();
        {
            use std::io::Write as _;
            let mut w = bzip2::write::BzEncoder::new(&mut packed, bzip2::Compression::fast());
            w.write_all(text.as_bytes()).unwrap();
            w.finish().unwrap();
        }
        let path = dir.join("a.clf.bz2");
        std::fs::write(&path, &packed).unwrap();
        let log = load_log(&path, PERIOD).unwrap();
        assert_eq!(log.scan_stamps, vec![3.0]);
        std::fs::write(&path, b"not bzip2").unwrap();
        let err = load_log(&path, PERIOD).unwrap_err();
        assert!(err.message.contains("bzip2"), "{}", err.message);
        let plain = dir.join("b.clf");
        std::fs::write(&plain, [text.as_bytes(), b"\n\xff\xfe\n"].concat()).unwrap();
        let err = load_log(&plain, PERIOD).unwrap_err();
        assert_eq!(err.file, format!("{}:2", plain.display()));
        let _ = std::fs::remove_dir_all(&dir);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]

        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
            let text = String::from_utf8_lossy(&bytes);
            let _ = parse(&text);
        }

        #[test]
        fn corrupted_real_lines_never_panic(
            flips in proptest::collection::vec((0usize..400, 0usize..12), 1..6),
        ) {
            let words = ["FLASER", "ODOM", "ROBOTLASER1", "RAWLASER1", "PARAM", "1e308",
                "-5", "nan", "3", "0", "\n", "#"];
            let mut text = format!(
                "PARAM robot_front_laser_max 8\n{}\nODOM 1 2 3 0 0 0 1.05 h 0\n",
                flaser(&[1.0, 9.0, 2.0], (0.0, 0.0, 0.0), "1.0"));
            for &(at, w) in &flips {
                let mut i = at % text.len();
                while !text.is_char_boundary(i) { i -= 1; }
                text.insert_str(i, &format!(" {} ", words[w]));
            }
            let _ = parse(&text);
        }
    }
}
