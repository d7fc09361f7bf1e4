//! `botlab replay LOG.clf.bz2` on real data: the first 120 s of the Intel Research Lab log
//! (tests/data/carmen/, CC-BY, Radish; relations by Kümmerle et al.), with SLAM and with
//! odometry, measured by the relation metric (`--relations`, `botlab eval relations`).

use crate::common::temp_dir;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_botlab");
/// FLASER lines in the excerpt.
const SCANS: u64 = 611;
/// Relations of intel.relations whose two scans are in the excerpt.
const RELATIONS: u64 = 48;

/// The mean errors of the local relations (all 48 are local: under 10 s apart) that SLAM
/// must stay under. Measured on this excerpt (seed 0, a 30 x 30 m map), mean ± std:
/// - SLAM: 0.026 ± 0.026 m, 0.37 ± 0.66°;
/// - odometry: 0.018 ± 0.028 m, 1.45 ± 0.89°.
///
/// The translational bound leaves SLAM a 35 % margin, and odometry is under it too: on 120 s
/// without a loop SLAM does not beat the log's odometry in position. The rotational bound
/// leaves SLAM a 38 % margin and odometry fails it. What the bounds catch: scan poses taken
/// at the tick instead of at the scan (with a 4° beam error as well: 0.068 m, failed). What
/// they do not: every beam turned by 4° (0.035 m, 0.54°: SLAM absorbs a constant mount
/// error); the beam angles are the unit tests' (src/replay/carmen.rs).
const LOCAL_TRANSLATIONAL_BOUND_M: f64 = 0.04;
/// See [`LOCAL_TRANSLATIONAL_BOUND_M`], degrees.
const LOCAL_ROTATIONAL_BOUND_DEG: f64 = 0.6;

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/carmen")
        .join(name)
}

/// A config folder whose SLAM map holds the excerpt's 8 x 10 m of driving from the start
/// (the default 10 x 10 m map, centred on the start, does not).
fn config_dir(dir: &Path) -> PathBuf {
    let config = dir.join("config");
    botlab::config::ConfigSet::write_defaults(&config, false).expect("config init");
    let slam = config.join("slam.ron");
    let text = std::fs::read_to_string(&slam).expect("slam.ron");
    let enlarged = text
        .replace("width_m: 10.0,", "width_m: 30.0,")
        .replace("height_m: 10.0,", "height_m: 30.0,");
    assert_ne!(
        text, enlarged,
        "slam.ron's map size is where this test expects"
    );
    std::fs::write(&slam, enlarged).expect("write slam.ron");
    config
}

fn botlab(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(BIN).args(args).output().expect("run botlab")
}

fn replay(log: &Path, out: &Path, config: &Path, extra: &[&str]) -> Output {
    let mut args: Vec<&std::ffi::OsStr> = vec![
        "replay".as_ref(),
        log.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
        "--config".as_ref(),
        config.as_os_str(),
    ];
    args.extend(extra.iter().map(std::ffi::OsStr::new));
    botlab(&args)
}

fn json(path: &Path) -> serde_json::Value {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("parse {}: {e}", path.display()))
}

/// The excerpt's FLASER odometry poses by their stamp's text, read here independently of
/// botlab's reader.
fn flaser_odometry() -> HashMap<String, (f64, f64, f64)> {
    let bytes = std::fs::read(data("intel-first-120s.clf.bz2")).expect("excerpt");
    let mut text = String::new();
    use std::io::Read as _;
    bzip2::read::BzDecoder::new(bytes.as_slice())
        .read_to_string(&mut text)
        .expect("bzip2");
    let mut poses = HashMap::new();
    for line in text.lines().filter(|l| l.starts_with("FLASER ")) {
        let w: Vec<&str> = line.split_whitespace().collect();
        let n: usize = w[1].parse().expect("count");
        let f = |i: usize| w[i].parse::<f64>().expect("number");
        // After the readings: the laser pose, the odometry pose, then the ipc_timestamp.
        poses.insert(w[n + 8].to_string(), (f(n + 5), f(n + 6), f(n + 7)));
    }
    poses
}

#[test]
fn slam_on_the_intel_excerpt_meets_the_relation_bound() {
    let dir = temp_dir("carmen-slam");
    let config = config_dir(&dir);
    let out = dir.join("slam");
    let relations = data("intel-first-120s.relations");
    let output = replay(
        &data("intel-first-120s.clf.bz2"),
        &out,
        &config,
        &[
            "--estimator",
            "slam",
            "--relations",
            relations.to_str().unwrap(),
        ],
    );
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "botlab replay failed:\n{stderr}");
    let summary = crate::common::summary(&out);
    // Every FLASER scan reached the core, and every one has its pose in scan_poses.csv.
    assert_eq!(summary["lidar_scans"].as_u64(), Some(SCANS), "{summary}");
    let poses = std::fs::read_to_string(out.join("scan_poses.csv")).expect("scan_poses.csv");
    assert_eq!(
        poses.lines().count() as u64,
        SCANS + 1,
        "header + a row a scan"
    );
    for file in ["map.map", "map.png", "trajectory.csv", "relations.json"] {
        assert!(out.join(file).is_file(), "no {file} in {}", out.display());
    }
    let report = json(&out.join("relations.json"));
    assert_eq!(report["matched"].as_u64(), Some(RELATIONS), "{report}");
    assert_eq!(report["unmatched"].as_u64(), Some(0), "{report}");
    assert_eq!(
        report["local"]["count"].as_u64(),
        Some(RELATIONS),
        "{report}"
    );
    let local_m = report["local"]["translational_m"]["mean"].as_f64().unwrap();
    let local_deg = report["local"]["rotational_deg"]["mean"].as_f64().unwrap();
    assert!(
        local_m < LOCAL_TRANSLATIONAL_BOUND_M,
        "local translational {local_m} m: {report}"
    );
    assert!(
        local_deg < LOCAL_ROTATIONAL_BOUND_DEG,
        "local rotational {local_deg}°: {report}"
    );
    // summary.json carries the headline.
    let headline = &summary["relations"];
    assert_eq!(headline["matched"].as_u64(), Some(RELATIONS), "{summary}");
    assert_eq!(headline["translational_mean_m"].as_f64(), Some(local_m));
}

/// With odometry as the estimate, the metric is that of the log's own odometry, which this
/// test computes from the excerpt's text by itself: reader, scan poses and metric agree.
#[test]
fn odometry_replay_scores_the_logs_own_odometry() {
    let dir = temp_dir("carmen-odometry");
    let config = config_dir(&dir);
    let out = dir.join("odometry");
    let output = replay(
        &data("intel-first-120s.clf.bz2"),
        &out,
        &config,
        &["--estimator", "odometry"],
    );
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "botlab replay failed:\n{stderr}");
    let relations = data("intel-first-120s.relations");
    let output = botlab(&[
        "eval".as_ref(),
        "relations".as_ref(),
        "--relations".as_ref(),
        relations.as_os_str(),
        out.as_os_str(),
    ]);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "botlab eval relations failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(stdout.contains("48 of 48 matched"), "{stdout}");
    let report = json(&out.join("relations.json"));

    let odometry = flaser_odometry();
    assert_eq!(odometry.len() as u64, SCANS);
    let text = std::fs::read_to_string(&relations).expect("relations");
    let (mut sum_m, mut sum_deg, mut n) = (0.0, 0.0, 0usize);
    for line in text.lines() {
        let w: Vec<&str> = line.split_whitespace().collect();
        let (a, b) = (odometry[w[0]], odometry[w[1]]);
        let f = |i: usize| w[i].parse::<f64>().expect("number");
        // δ = a⁻¹ ⊕ b.
        let (s, c) = a.2.sin_cos();
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let (x, y) = (c * dx + s * dy, -s * dx + c * dy);
        let yaw = b.2 - a.2 - f(7);
        let yaw =
            (yaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
        sum_m += (x - f(2)).hypot(y - f(3));
        sum_deg += yaw.abs().to_degrees();
        n += 1;
    }
    assert_eq!(n as u64, RELATIONS);
    let (mean_m, mean_deg) = (sum_m / n as f64, sum_deg / n as f64);
    let got_m = report["all"]["translational_m"]["mean"].as_f64().unwrap();
    let got_deg = report["all"]["rotational_deg"]["mean"].as_f64().unwrap();
    // The odometry poses pass through f64 arithmetic only (no f32): agreement to 1e-9.
    assert!((got_m - mean_m).abs() < 1e-9, "{got_m} vs {mean_m}");
    assert!((got_deg - mean_deg).abs() < 1e-7, "{got_deg} vs {mean_deg}");
}

#[test]
fn bad_logs_and_relations_are_errors_naming_the_line() {
    let dir = temp_dir("carmen-bad");
    let config = config_dir(&dir);
    let log = dir.join("bad.clf");
    std::fs::write(
        &log,
        "# header\nODOM 0 0 0 0 0 0 10.0 h 0\nFLASER 3 1.0 2.0 x 0 0 0 0 0 0 10.1 h 0.1\n",
    )
    .expect("write");
    let output = replay(&log, &dir.join("out1"), &config, &[]);
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("bad.clf:3") && stderr.contains("`x`"),
        "{stderr}"
    );

    let relations = dir.join("bad.relations");
    std::fs::write(&relations, "1 2 3 4 5 6 7 8\n1 2 3\n").expect("write");
    let output = replay(
        &data("intel-first-120s.clf.bz2"),
        &dir.join("out2"),
        &config,
        &["--relations", relations.to_str().unwrap()],
    );
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("--relations") && stderr.contains("bad.relations:2"),
        "{stderr}"
    );
    // Read before the replay: nothing was written.
    assert!(!dir.join("out2").exists());

    // A folder without scan_poses.csv says what writes one.
    let output = botlab(&[
        "eval".as_ref(),
        "relations".as_ref(),
        "--relations".as_ref(),
        data("intel-first-120s.relations").as_os_str(),
        dir.as_os_str(),
    ]);
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("scan_poses.csv"), "{stderr}");
}
