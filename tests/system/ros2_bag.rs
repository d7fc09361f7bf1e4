//! `botlab replay BAG` on a ROS 2 bag written here the way `ros2 bag record -s mcap` writes
//! one: `metadata.yaml` beside an uncompressed `.mcap` whose channels carry CDR
//! (little-endian, 4-byte encapsulation header) `sensor_msgs/msg/LaserScan` and
//! `nav_msgs/msg/Odometry` in their real field layouts, encoded by hand below (independent of
//! the reader's serde codec). The scans are cast in a known room along a known path; the
//! bag's odometry drifts from that path as wheel odometry does (a scale error and a heading
//! bias). The map SLAM builds must agree with the room, and its estimate must stay on the path
//! far closer than the odometry does.

use crate::common::temp_dir;
use std::collections::BTreeMap;
use std::f64::consts::PI;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_botlab");

/// A 4 m x 3 m room centred on the origin, with a 0.8 m doorway in its east wall (x0, y0, x1,
/// y1 per wall segment).
const WALLS: [[f64; 4]; 5] = [
    [-2.0, -1.5, 2.0, -1.5],
    [-2.0, 1.5, 2.0, 1.5],
    [-2.0, -1.5, -2.0, 1.5],
    [2.0, -1.5, 2.0, -0.4],
    [2.0, 0.4, 2.0, 1.5],
];
const RANGE_MIN_M: f32 = 0.12;
const RANGE_MAX_M: f32 = 3.5;
const BEAMS: usize = 360;
const SCAN_PERIOD_S: f64 = 0.1;
const ODOM_PERIOD_S: f64 = 0.02;
const DURATION_S: f64 = 8.0;
/// The bag's clock: ROS time of its first message.
const T0_SEC: i32 = 1_700_000_000;

/// The robot's true path in the room's frame (which the odometry frame shares at t = 0): east
/// along the room's middle, weaving a little and turning its nose.
fn path(t: f64) -> (f64, f64, f64) {
    (-1.0 + 0.2 * t, 0.2 * (0.5 * t).sin(), 0.3 * (0.4 * t).sin())
}

/// The odometry's scale error: it reports every move this much longer than it was.
const ODOM_SCALE_ERROR: f64 = 0.04;
/// The odometry's heading bias, rad/s (a gyro bias of about 1.1 degrees a second).
const ODOM_HEADING_BIAS_RAD_S: f64 = 0.02;

/// The bag's odometry, one pose per [`ODOM_PERIOD_S`] from t = 0: dead reckoning of the true
/// path's moves with the scale error, each move turned by the heading error accumulated so
/// far (at the move's midpoint), so the position error grows with the distance and the square
/// of the time.
fn drifting_odometry() -> Vec<(f64, f64, f64)> {
    let count = (DURATION_S / ODOM_PERIOD_S).round() as usize + 1;
    let mut poses = Vec::with_capacity(count);
    let (mut x, mut y, theta) = path(0.0);
    poses.push((x, y, theta));
    for k in 1..count {
        let (t0, t1) = ((k - 1) as f64 * ODOM_PERIOD_S, k as f64 * ODOM_PERIOD_S);
        let (a, b) = (path(t0), path(t1));
        let heading_error = ODOM_HEADING_BIAS_RAD_S * 0.5 * (t0 + t1);
        let (sin, cos) = heading_error.sin_cos();
        let (dx, dy) = (
            (1.0 + ODOM_SCALE_ERROR) * (b.0 - a.0),
            (1.0 + ODOM_SCALE_ERROR) * (b.1 - a.1),
        );
        x += cos * dx - sin * dy;
        y += sin * dx + cos * dy;
        poses.push((x, y, b.2 + ODOM_HEADING_BIAS_RAD_S * t1));
    }
    poses
}

/// Distance from `(x, y)` along `heading` to the nearest wall, if any.
fn cast(x: f64, y: f64, heading: f64) -> Option<f64> {
    let (dy, dx) = heading.sin_cos();
    WALLS
        .iter()
        .filter_map(|&[x0, y0, x1, y1]| {
            let (ex, ey) = (x1 - x0, y1 - y0);
            let denom = dx * ey - dy * ex;
            if denom.abs() < 1e-12 {
                return None;
            }
            let (wx, wy) = (x0 - x, y0 - y);
            let along_ray = (wx * ey - wy * ex) / denom;
            let along_wall = (wx * dy - wy * dx) / denom;
            (along_ray > 0.0 && (0.0..=1.0).contains(&along_wall)).then_some(along_ray)
        })
        .min_by(f64::total_cmp)
}

/// CDR, little-endian, with the encapsulation header; alignment counts from after it.
struct Cdr(Vec<u8>);

impl Cdr {
    fn new() -> Self {
        Self(vec![0x00, 0x01, 0x00, 0x00])
    }
    fn align(&mut self, n: usize) {
        while !(self.0.len() - 4).is_multiple_of(n) {
            self.0.push(0);
        }
    }
    fn u32(&mut self, v: u32) {
        self.align(4);
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn i32(&mut self, v: i32) {
        self.align(4);
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f32(&mut self, v: f32) {
        self.align(4);
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.align(8);
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.0.extend_from_slice(s.as_bytes());
        self.0.push(0);
    }
    /// std_msgs/Header: builtin_interfaces/Time (int32 sec, uint32 nanosec), frame_id.
    fn header(&mut self, t: f64, frame_id: &str) {
        let ns = (t * 1e9).round() as i64;
        self.i32(T0_SEC + (ns / 1_000_000_000) as i32);
        self.u32((ns % 1_000_000_000) as u32);
        self.string(frame_id);
    }
}

/// sensor_msgs/msg/LaserScan at `t`: counter-clockwise from -pi, each beam cast from the
/// pose at its own time. Every 37th beam failed (NaN), every 53rd was too close (-inf);
/// beams through the doorway see nothing in range (+inf).
fn laser_scan(t: f64) -> Vec<u8> {
    laser_scan_from(t, path)
}

/// [`laser_scan`] along the true path `pose_at` (the pose at a time).
fn laser_scan_from(t: f64, pose_at: impl Fn(f64) -> (f64, f64, f64)) -> Vec<u8> {
    let increment = 2.0 * PI / BEAMS as f64;
    let time_increment = SCAN_PERIOD_S / BEAMS as f64;
    let mut c = Cdr::new();
    c.header(t, "laser");
    c.f32(-PI as f32);
    c.f32((-PI + increment * (BEAMS - 1) as f64) as f32);
    c.f32(increment as f32);
    c.f32(time_increment as f32);
    c.f32(SCAN_PERIOD_S as f32);
    c.f32(RANGE_MIN_M);
    c.f32(RANGE_MAX_M);
    c.u32(BEAMS as u32);
    for i in 0..BEAMS {
        let (x, y, theta) = pose_at(t + i as f64 * f64::from(time_increment as f32));
        let angle = -PI + i as f64 * f64::from(increment as f32);
        let range = match cast(x, y, theta + angle) {
            _ if i % 37 == 5 => f32::NAN,
            _ if i % 53 == 7 => f32::NEG_INFINITY,
            Some(r) if r <= f64::from(RANGE_MAX_M) => r as f32,
            _ => f32::INFINITY,
        };
        c.f32(range);
    }
    c.u32(BEAMS as u32);
    for _ in 0..BEAMS {
        c.f32(47.0);
    }
    c.0
}

/// nav_msgs/msg/Odometry at `t` reporting `pose`: header, child_frame_id, PoseWithCovariance
/// (Point, Quaternion, float64[36]), TwistWithCovariance (two Vector3, float64[36]).
fn odometry(t: f64, (x, y, theta): (f64, f64, f64)) -> Vec<u8> {
    let mut c = Cdr::new();
    c.header(t, "odom");
    c.string("base_link");
    for v in [
        x,
        y,
        0.0,
        0.0,
        0.0,
        (theta / 2.0).sin(),
        (theta / 2.0).cos(),
    ] {
        c.f64(v);
    }
    for i in 0..36 {
        c.f64(if i % 7 == 0 { 1e-3 } else { 0.0 });
    }
    for v in [0.2, 0.0, 0.0, 0.0, 0.0, 0.12 * (0.4 * t).cos()] {
        c.f64(v);
    }
    for i in 0..36 {
        c.f64(if i % 7 == 0 { 1e-2 } else { 0.0 });
    }
    c.0
}

const LASER_SCAN_DEFINITION: &str = "std_msgs/Header header\nfloat32 angle_min\nfloat32 \
    angle_max\nfloat32 angle_increment\nfloat32 time_increment\nfloat32 scan_time\nfloat32 \
    range_min\nfloat32 range_max\nfloat32[] ranges\nfloat32[] intensities\n\
    ================================================================================\n\
    MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n";
const ODOMETRY_DEFINITION: &str = "std_msgs/Header header\nstring child_frame_id\n\
    geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n";

/// One message of the bag: topic, time since the first, CDR bytes.
type Message = (&'static str, f64, Vec<u8>);

/// The room's messages, in time order: odometry at 50 Hz from t = 0, scans at 10 Hz.
fn room_messages() -> Vec<Message> {
    let mut messages: Vec<Message> = Vec::new();
    for (k, pose) in drifting_odometry().into_iter().enumerate() {
        let t = k as f64 * ODOM_PERIOD_S;
        messages.push(("/odom", t, odometry(t, pose)));
    }
    let scan_count = (DURATION_S / SCAN_PERIOD_S).round() as usize;
    for k in 0..scan_count {
        let t = 0.05 + k as f64 * SCAN_PERIOD_S;
        messages.push(("/scan", t, laser_scan(t)));
    }
    messages.sort_by(|a, b| a.1.total_cmp(&b.1));
    messages
}

/// A bag whose robot stands still for `still_s` before it drives the room's path (exact
/// odometry): odometry at 50 Hz and scans at 10 Hz throughout.
fn standing_then_driving_messages(still_s: f64) -> Vec<Message> {
    let pose_at = move |t: f64| path((t - still_s).max(0.0));
    let duration_s = still_s + DURATION_S;
    let mut messages: Vec<Message> = Vec::new();
    let odometry_count = (duration_s / ODOM_PERIOD_S).round() as usize + 1;
    for k in 0..odometry_count {
        let t = k as f64 * ODOM_PERIOD_S;
        messages.push(("/odom", t, odometry(t, pose_at(t))));
    }
    let scan_count = (duration_s / SCAN_PERIOD_S).round() as usize;
    for k in 0..scan_count {
        let t = 0.05 + k as f64 * SCAN_PERIOD_S;
        messages.push(("/scan", t, laser_scan_from(t, pose_at)));
    }
    messages.sort_by(|a, b| a.1.total_cmp(&b.1));
    messages
}

/// Write `messages` as the MCAP file `file`.
fn write_mcap(file: &Path, messages: &[Message]) {
    let out = std::io::BufWriter::new(std::fs::File::create(file).expect("create the mcap"));
    let mut writer = mcap::WriteOptions::new()
        .compression(None)
        .profile("ros2")
        .create(out)
        .expect("mcap writer");
    let scan_schema = writer
        .add_schema(
            "sensor_msgs/msg/LaserScan",
            "ros2msg",
            LASER_SCAN_DEFINITION.as_bytes(),
        )
        .expect("schema");
    let odom_schema = writer
        .add_schema(
            "nav_msgs/msg/Odometry",
            "ros2msg",
            ODOMETRY_DEFINITION.as_bytes(),
        )
        .expect("schema");
    let no_metadata = BTreeMap::new();
    let scan_channel = writer
        .add_channel(scan_schema, "/scan", "cdr", &no_metadata)
        .expect("channel");
    let odom_channel = writer
        .add_channel(odom_schema, "/odom", "cdr", &no_metadata)
        .expect("channel");
    for (sequence, (topic, t, data)) in messages.iter().enumerate() {
        let time_ns = T0_SEC as u64 * 1_000_000_000 + (t * 1e9).round() as u64;
        let header = mcap::records::MessageHeader {
            channel_id: if *topic == "/scan" {
                scan_channel
            } else {
                odom_channel
            },
            sequence: sequence as u32,
            log_time: time_ns,
            publish_time: time_ns,
        };
        writer
            .write_to_known_channel(&header, data)
            .expect("write a message");
    }
    writer.finish().expect("finish the mcap");
}

/// rosbag2's `metadata.yaml` for a one-file MCAP bag (storage `storage`).
fn metadata(storage: &str, file: &str, scans: usize, odoms: usize) -> String {
    format!(
        "rosbag2_bagfile_information:\n  version: 8\n  storage_identifier: {storage}\n  \
         duration:\n    nanoseconds: {duration}\n  starting_time:\n    \
         nanoseconds_since_epoch: {start}\n  message_count: {total}\n  \
         topics_with_message_count:\n    - topic_metadata:\n        name: /scan\n        \
         type: sensor_msgs/msg/LaserScan\n        serialization_format: cdr\n        \
         offered_qos_profiles: \"\"\n      message_count: {scans}\n    - topic_metadata:\n        \
         name: /odom\n        type: nav_msgs/msg/Odometry\n        serialization_format: cdr\n        \
         offered_qos_profiles: \"\"\n      message_count: {odoms}\n  compression_format: \"\"\n  \
         compression_mode: \"\"\n  relative_file_paths:\n    - {file}\n  files:\n    - path: \
         {file}\n      message_count: {total}\n",
        duration = (DURATION_S * 1e9) as u64,
        start = T0_SEC as u64 * 1_000_000_000,
        total = scans + odoms,
    )
}

/// A bag folder `dir/name` holding `messages` and its metadata; returns the folder.
fn write_bag(dir: &Path, name: &str, messages: &[Message], storage: &str) -> PathBuf {
    let bag = dir.join(name);
    std::fs::create_dir_all(&bag).expect("bag folder");
    let file = format!("{name}_0.mcap");
    write_mcap(&bag.join(&file), messages);
    let scans = messages.iter().filter(|m| m.0 == "/scan").count();
    let text = metadata(storage, &file, scans, messages.len() - scans);
    std::fs::write(bag.join("metadata.yaml"), text).expect("metadata");
    bag
}

fn replay(bag: &Path, out: &Path, extra: &[&str]) -> Output {
    Command::new(BIN)
        .arg("replay")
        .arg(bag)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .expect("run botlab")
}

/// The SLAM estimate's RMS distance from the true path over the bag, m.
const SLAM_RMS_BOUND_M: f64 = 0.03;

/// The built map's class at a point: `Some(log-odds)` inside the map.
fn log_odds_at(map: &botlab::map::OccupancyGrid, x: f64, y: f64) -> Option<i8> {
    map.cell_of(x, y).map(|(cx, cy)| map.get(cx, cy))
}

#[test]
fn a_bag_whose_robot_stands_still_for_half_a_minute_replays_to_its_end() {
    // Whoever recorded the bag drove its robot: a stop longer than the progress watchdog's
    // 20 s is theirs, not a stall to recover from (the CARMEN replay's rule too).
    let dir = temp_dir("standing");
    let bag = write_bag(
        &dir,
        "standing",
        &standing_then_driving_messages(30.0),
        "mcap",
    );
    let out = dir.join("out");
    let output = replay(&bag, &out, &[]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "botlab replay failed:\n{stderr}");
    let summary = crate::common::summary(&out);
    assert_eq!(summary["outcome"], "succeeded", "{summary}");
    assert_eq!(
        summary["watchdog"]["recoveries"], 0,
        "{}",
        summary["watchdog"]
    );
    let sim_time = summary["sim_time_s"].as_f64().unwrap_or(0.0);
    assert!(sim_time > 37.0, "replayed {sim_time} s of 38 s");
}

#[test]
fn slam_on_a_ros2_bag_maps_the_room_it_was_recorded_in() {
    let dir = temp_dir("room");
    let messages = room_messages();
    let bag = write_bag(&dir, "room", &messages, "mcap");
    let out = dir.join("out");
    let output = replay(&bag, &out, &[]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "botlab replay failed:\n{stderr}");
    // Nothing drives a bag's robot from encoders: figures of the controller and the gyro do
    // not apply, and are left out rather than reported as every tick.
    let summary = crate::common::summary(&out);
    for figure in ["stale_sensor_stops", "gyro_heading_steps"] {
        assert!(summary.get(figure).is_none(), "{figure} in {summary}");
    }
    assert!(summary["ticks"].as_u64().unwrap_or(0) > 100, "{summary}");
    if let Ok(keep) = std::env::var("BOTLAB_KEEP_BAG") {
        // For scripts/determinism-fixtures.sh: the bag as input to compare two binaries on.
        std::fs::create_dir_all(&keep).expect("BOTLAB_KEEP_BAG folder");
        for entry in std::fs::read_dir(&bag).expect("bag folder").flatten() {
            std::fs::copy(entry.path(), Path::new(&keep).join(entry.file_name()))
                .expect("copy the bag");
        }
    }
    for file in [
        "map.map",
        "map.pgm",
        "map.yaml",
        "map.png",
        "trajectory.csv",
    ] {
        assert!(out.join(file).is_file(), "no {file} in {}", out.display());
    }

    // The walls the lidar saw are occupied: points every 2 cm along each wall, but not the
    // doorway's edges or the corners (where a cell holds two walls' ends).
    let map = botlab::map::load_map_file(&out.join("map.map")).expect("map.map loads");
    let (mut wall_points, mut wall_occupied) = (0u32, 0u32);
    for [x0, y0, x1, y1] in WALLS {
        let length = (x1 - x0).hypot(y1 - y0);
        let steps = (length / 0.02) as usize;
        for k in 0..=steps {
            let f = k as f64 / steps as f64;
            let along = f * length;
            if along < 0.1 || along > length - 0.1 {
                continue;
            }
            // A hit is marked 2 cm beyond the range (slam.ron's hit_depth_m): look 1 cm
            // outside the room, in the cell a wall on a cell boundary marks.
            let (x, y) = (x0 + f * (x1 - x0), y0 + f * (y1 - y0));
            let (x, y) = if y0 == y1 {
                (x, y + 0.01 * y.signum())
            } else {
                (x + 0.01 * x.signum(), y)
            };
            wall_points += 1;
            if log_odds_at(&map, x, y).is_some_and(|v| v > 0) {
                wall_occupied += 1;
            }
        }
    }
    let walls = f64::from(wall_occupied) / f64::from(wall_points);
    assert!(wall_points > 500, "{wall_points} wall points");
    assert!(
        walls >= 0.95,
        "{wall_occupied} of {wall_points} wall points occupied"
    );

    // The room's inside (10 cm from the walls) is free, nothing of it occupied.
    let (mut inside, mut inside_free, mut inside_occupied) = (0u32, 0u32, 0u32);
    for i in 0..38 {
        for j in 0..28 {
            let (x, y) = (-1.85 + 0.1 * f64::from(i), -1.35 + 0.1 * f64::from(j));
            inside += 1;
            match log_odds_at(&map, x, y) {
                Some(v) if v < 0 => inside_free += 1,
                Some(v) if v > 0 => inside_occupied += 1,
                _ => {}
            }
        }
    }
    let free = f64::from(inside_free) / f64::from(inside);
    assert!(free >= 0.98, "{inside_free} of {inside} inside points free");
    assert_eq!(inside_occupied, 0, "occupied points inside the room");

    // REP 117: the doorway's +inf beams saw nothing up to range_max, so the cells beyond
    // the doorway are free; behind the west wall nothing was seen.
    for (x, y) in [(2.2, 0.0), (2.4, 0.1), (2.4, -0.1)] {
        let v = log_odds_at(&map, x, y);
        assert!(
            v.is_some_and(|v| v < 0),
            "({x}, {y}) beyond the doorway: {v:?}"
        );
    }
    for (x, y) in [(-2.3, 0.0), (-2.4, 0.5)] {
        assert_eq!(
            log_odds_at(&map, x, y),
            Some(0),
            "({x}, {y}) behind the west wall"
        );
    }

    // trajectory.csv: sim's header, one row per 20 ms tick over the bag, odometry from the
    // bag at the row's time since the first message, no truth, the estimate on the path.
    let csv = std::fs::read_to_string(out.join("trajectory.csv")).expect("trajectory.csv");
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some("t,true_x,true_y,true_theta,est_x,est_y,est_theta,odom_x,odom_y,odom_theta")
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    // The last scan's last beam is the bag's end.
    let last_scan_s = 0.05 + SCAN_PERIOD_S * ((DURATION_S / SCAN_PERIOD_S).round() - 1.0);
    let end_s = last_scan_s + (BEAMS - 1) as f64 * SCAN_PERIOD_S / BEAMS as f64;
    let expected_rows = (end_s / ODOM_PERIOD_S).ceil() as usize;
    assert_eq!(rows.len(), expected_rows, "rows of trajectory.csv");
    let number = |row: &[&str], i: usize| -> f64 {
        row[i]
            .parse()
            .unwrap_or_else(|e| panic!("column {i} of {row:?}: {e}"))
    };
    let odometry = drifting_odometry();
    let (mut estimate_squared, mut odometry_squared) = (0.0, 0.0);
    for row in &rows {
        assert_eq!(row.len(), 10, "{row:?}");
        assert!(row[1..4].iter().all(|v| v.is_empty()), "truth in {row:?}");
        let t = number(row, 0);
        // The odometry sample of the row's tick: the latest at or before it.
        let k = ((t / ODOM_PERIOD_S + 1e-6).floor() as usize).min(odometry.len() - 1);
        let (odom_x, odom_y, odom_theta) = odometry[k];
        assert!(
            (number(row, 7) - odom_x).abs() < 1e-6,
            "odom_x at {t}: {row:?}"
        );
        assert!(
            (number(row, 8) - odom_y).abs() < 1e-6,
            "odom_y at {t}: {row:?}"
        );
        assert!(
            (number(row, 9) - odom_theta).abs() < 1e-6,
            "odom_theta at {t}: {row:?}"
        );
        let (x, y, _) = path(k as f64 * ODOM_PERIOD_S);
        estimate_squared += (number(row, 4) - x).powi(2) + (number(row, 5) - y).powi(2);
        odometry_squared += (odom_x - x).powi(2) + (odom_y - y).powi(2);
    }
    let estimate_rms = (estimate_squared / rows.len() as f64).sqrt();
    let odometry_rms = (odometry_squared / rows.len() as f64).sqrt();
    println!(
        "walls {wall_occupied}/{wall_points} occupied, inside {inside_free}/{inside} free; \
         over {} rows the SLAM estimate is {estimate_rms:.4} m RMS from the path, the \
         odometry {odometry_rms:.4} m",
        rows.len()
    );
    // The drift is large enough to matter: odometry alone would miss the bound below.
    assert!(
        odometry_rms > 2.0 * SLAM_RMS_BOUND_M,
        "the bag's odometry drifts only {odometry_rms} m RMS"
    );
    assert!(
        estimate_rms < SLAM_RMS_BOUND_M,
        "SLAM estimate {estimate_rms} m RMS from the path (bound {SLAM_RMS_BOUND_M} m)"
    );
    // SLAM corrects the drift with the scans: at most half the odometry's error.
    assert!(
        estimate_rms <= 0.5 * odometry_rms,
        "SLAM estimate {estimate_rms} m RMS, odometry {odometry_rms} m RMS"
    );

    // The bag's .mcap file alone replays the same: the same map, cell for cell.
    let from_file = dir.join("out_file");
    let output = replay(&bag.join("room_0.mcap"), &from_file, &[]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success(),
        "replay of the .mcap failed:\n{stderr}"
    );
    let read = |dir: &Path| std::fs::read(dir.join("map.map")).expect("map.map");
    assert!(
        read(&from_file) == read(&out),
        "the .mcap's map differs from the folder's"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Exit code 1 (an error, not a panic: that is 101) and stderr naming all of `needles`.
fn assert_clear_error(output: &Output, needles: &[&str]) {
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    for needle in needles {
        assert!(stderr.contains(needle), "no `{needle}` in:\n{stderr}");
    }
}

#[test]
fn malformed_bags_are_clear_errors() {
    let dir = temp_dir("malformed");
    // A short bag: the first second.
    let messages: Vec<Message> = room_messages().into_iter().filter(|m| m.1 < 1.0).collect();

    // A topic that is not in the bag.
    let bag = write_bag(&dir, "good", &messages, "mcap");
    let output = replay(&bag, &dir.join("out1"), &["--odom-topic", "/wheel_odom"]);
    assert_clear_error(&output, &["no messages on /wheel_odom", "/scan", "/odom"]);
    // The same bag with the topics swapped: the odometry is no LaserScan.
    let output = replay(
        &bag,
        &dir.join("out2"),
        &["--scan-topic", "/odom", "--odom-topic", "/scan"],
    );
    assert_clear_error(&output, &["/odom message 0", "sensor_msgs/msg/LaserScan"]);

    // A scan cut short: CDR runs out inside its ranges.
    let mut truncated = messages.clone();
    let third_scan = truncated
        .iter()
        .enumerate()
        .filter(|(_, m)| m.0 == "/scan")
        .nth(2)
        .map(|(i, _)| i)
        .expect("three scans");
    truncated[third_scan].2.truncate(600);
    let bag = write_bag(&dir, "truncated", &truncated, "mcap");
    let output = replay(&bag, &dir.join("out3"), &[]);
    assert_clear_error(&output, &["truncated_0.mcap", "/scan message 2", "CDR"]);

    // metadata.yaml of a bag in another storage.
    let bag = write_bag(&dir, "sqlite", &messages, "sqlite3");
    let output = replay(&bag, &dir.join("out4"), &[]);
    assert_clear_error(&output, &["metadata.yaml", "sqlite3"]);

    // metadata.yaml naming a file that is not there.
    let bag = write_bag(&dir, "missing", &messages, "mcap");
    std::fs::remove_file(bag.join("missing_0.mcap")).expect("remove");
    let output = replay(&bag, &dir.join("out5"), &[]);
    assert_clear_error(&output, &["missing_0.mcap"]);

    // The .mcap file cut in half.
    let bag = write_bag(&dir, "cut", &messages, "mcap");
    let file = bag.join("cut_0.mcap");
    let bytes = std::fs::read(&file).expect("read");
    std::fs::write(&file, &bytes[..bytes.len() / 2]).expect("write");
    let output = replay(&file, &dir.join("out6"), &[]);
    assert_clear_error(&output, &["cut_0.mcap"]);
    let _ = std::fs::remove_dir_all(&dir);
}
