//! `botlab run` against the emulated MBot and an emulated RPLidar casting its ranges into the
//! rooms world records a `run.mcap` that `botlab replay` reproduces: the replayed `/pose`
//! stream equals the recorded one bit for bit (log times and bytes), with SLAM consuming
//! every lidar revolution. The run is real time, its inputs arrive from link threads at
//! whatever tick they land on, and the sensor data pauses once mid-run (the core's safe stop):
//! the raw channels must hold every input the core saw, at its tick.

use crate::{common, support};

use std::path::Path;
use std::process::Command;
use std::sync::Arc;
use std::time::Duration;

use botlab::geometry::Pose2;
use common::{estimates, stream};
use support::{
    A1_MAX_RANGE_M, EmulatedLidar, EmulatedMbot, LidarEmulatorConfig, MbotEmulatorConfig,
    WorldLidar, spawn_run, stderr_of, wait_exit, wait_until,
};

const BIN: &str = env!("CARGO_BIN_EXE_botlab");

/// `botlab replay FILE EXTRA --out OUT`, which must exit with one of `codes` (3: the mission
/// did not end before the recording did).
fn replay(file: &Path, out: &Path, extra: &[&str], codes: &[i32]) {
    let output = Command::new(BIN)
        .arg("replay")
        .arg(file)
        .args(extra)
        .arg("--out")
        .arg(out)
        .output()
        .expect("run botlab replay");
    assert!(
        output.status.code().is_some_and(|c| codes.contains(&c)),
        "botlab replay {extra:?}: {:?}\n{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
}

#[test]
fn a_slam_run_on_the_emulated_robot_replays_to_the_same_pose_stream() {
    let world = botlab::map::load_map_file(&common::repo_path("maps/rooms.map")).expect("rooms");
    let configs = botlab::config::ConfigSet::load(None).expect("embedded config");
    let mbot = Arc::new(EmulatedMbot::spawn(MbotEmulatorConfig::default()).expect("mbot"));
    let seen = WorldLidar::new(
        world,
        Pose2::default(),
        configs.robot.lidar_mount,
        A1_MAX_RANGE_M,
    );
    let lidar = EmulatedLidar::spawn(LidarEmulatorConfig {
        range: seen.range_model_for(&mbot),
        ..LidarEmulatorConfig::default()
    })
    .expect("lidar");
    let dir = common::temp_dir("robot-replay");
    let (recorded, replayed, odometry) = (dir.join("run"), dir.join("replay"), dir.join("odo"));

    let mut child = spawn_run(
        &mbot,
        Some(&lidar),
        &recorded,
        &[
            "--mission",
            "square",
            "--estimator",
            "slam",
            "--max-time",
            "90",
        ],
    );
    let moving = || {
        mbot.last_command()
            .and_then(|c| c.velocity())
            .is_some_and(|(v, w)| v.abs() > 0.01 || w.abs() > 0.01)
    };
    if !wait_until(Duration::from_secs(15), moving) {
        let _ = child.kill();
        panic!("the robot never moved");
    }
    // Half a second without sensor data while driving: stale-data stops at wall-clock ticks.
    std::thread::sleep(Duration::from_secs(2));
    mbot.set_sensor_output(false);
    std::thread::sleep(Duration::from_millis(500));
    mbot.set_sensor_output(true);
    let status = wait_exit(&mut child, Duration::from_secs(120));
    let stderr = stderr_of(&mut child);
    assert!(status.success(), "botlab run failed: {status}\n{stderr}");
    lidar.stop();
    let summary = common::summary(&recorded);
    assert_eq!(summary["outcome"], "succeeded", "{summary}");
    assert!(
        common::number(&summary, &["stale_sensor_stops"]) > 0.0,
        "the pause stopped the robot: {summary}"
    );
    assert!(
        common::number(&summary, &["lidar_scans"]) > 100.0,
        "{summary}"
    );

    let file = recorded.join("run.mcap");
    // The links' health is an input too: the first report is recorded.
    let links = stream(&file, "/raw/link");
    let first: serde_json::Value = serde_json::from_slice(&links[0].1).expect("JSON");
    assert_eq!(first["health"]["mbot"]["state"], "connected", "{first}");
    assert!(first["health"]["lidar"].is_object(), "{first}");

    replay(&file, &replayed, &[], &[0]);
    let original = stream(&file, "/pose");
    let again = stream(&replayed.join("run.mcap"), "/pose");
    assert!(
        original.len() > 1000,
        "one pose per tick: {}",
        original.len()
    );
    assert_eq!(again.len(), original.len(), "as many ticks");
    let first_difference = original.iter().zip(&again).position(|(a, b)| a != b);
    assert_eq!(first_difference, None, "the /pose streams differ");
    assert_eq!(estimates(&recorded), estimates(&replayed));
    assert_eq!(common::summary(&replayed)["outcome"], "succeeded");

    // The comparison can fail: odometry alone on the same inputs gives another stream.
    replay(&file, &odometry, &["--estimator", "odometry"], &[0, 3]);
    let other = stream(&odometry.join("run.mcap"), "/pose");
    assert_ne!(other, original);
    let _ = std::fs::remove_dir_all(&dir);
}
