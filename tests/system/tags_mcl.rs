//! Issue 22: known AprilTags in the particle filter. MCL with the lidar's beams cut to a
//! quarter (slam.ron's `filter.sensor.beam_stride` 2 -> 8: 45 of the 360 beams, the
//! simulated lidar and so the simulated world unchanged) along a long featureless corridor
//! (its ends beyond the lidar's 8 m for most of the drive, so the scans barely tell where
//! along it the robot is) localizes at least 30 % better (position RMS against the truth)
//! with tags on the walls than without them, on each of three seeds.
//!
//! The two runs of a seed are the same corridor (`botlab world corridor --tags 30` leaves
//! the walls as they are without tags): one on the world file with its tags (the camera
//! renders, the detector finds them, the filter weighs the particles by them), one on the
//! bare `.map` (no camera frames, no landmarks).

use crate::common::{self, temp_dir};
use std::path::Path;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_botlab");
/// Simulated seconds per run: the camera costs some 25 ms of CPU a frame at 10 Hz.
const SIM_TIME_S: &str = "40";

/// The position RMS (m), the detections of known tags the filter used and its updates.
fn mcl_run(world: &Path, map: &Path, dir: &Path, config: &Path, seed: u64) -> (f64, u64, u64) {
    let start = std::fs::read_to_string(dir.join("start.txt")).expect("start.txt");
    let out = dir.join(format!(
        "out-{seed}-{}",
        world.extension().and_then(|e| e.to_str()).unwrap_or("")
    ));
    let output = Command::new(BIN)
        .args(["sim", "--estimator", "mcl", "--mission", "path"])
        .arg("--world")
        .arg(world)
        .arg("--map")
        .arg(map)
        .arg(format!("--start={}", start.trim()))
        .arg("--waypoints")
        .arg(dir.join("tour.txt"))
        .args(["--seed", &seed.to_string(), "--max-sim-time", SIM_TIME_S])
        .arg("--config")
        .arg(config)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run botlab sim");
    let stderr = String::from_utf8_lossy(&output.stderr);
    let s = common::summary(&out);
    assert_eq!(s["outcome"], "timed-out", "seed {seed}: {stderr}");
    let l = &s["localization"];
    (
        common::number(&s, &["truth_metrics", "estimate", "position_rms_m"]),
        l["tag_detections_used"].as_u64().expect("tag detections"),
        l["updates"].as_u64().expect("updates"),
    )
}

#[test]
fn tags_on_the_walls_localize_a_quarter_beam_mcl_at_least_30_percent_better() {
    let dir = temp_dir("tags-mcl");
    common::generate_world(
        &[
            "corridor",
            "--seed",
            "1",
            "--legs",
            "2",
            "--length-m",
            "24",
            "--corridor-m",
            "1.0",
            "--tags",
            "30",
        ],
        &dir,
    );
    let config = dir.join("config");
    let init = Command::new(BIN)
        .args(["config", "init"])
        .arg(&config)
        .output()
        .expect("run botlab config init");
    assert_eq!(init.status.code(), Some(0));
    let slam = std::fs::read_to_string(config.join("slam.ron")).expect("slam.ron");
    assert_eq!(
        slam.matches("beam_stride: 2,").count(),
        1,
        "one beam_stride of 2"
    );
    std::fs::write(
        config.join("slam.ron"),
        slam.replace("beam_stride: 2,", "beam_stride: 8,"),
    )
    .expect("write slam.ron");
    let (world, map) = (dir.join("world.ron"), dir.join("world.map"));
    for seed in 1..=3 {
        let (with_tags, used, updates) = mcl_run(&world, &map, &dir, &config, seed);
        let (without, none, _) = mcl_run(&map, &map, &dir, &config, seed);
        println!(
            "seed {seed}: position RMS {:.2} mm with tags ({used} detections in {updates} \
             updates), {:.2} mm without: {:.0} % better",
            with_tags * 1e3,
            without * 1e3,
            100.0 * (1.0 - with_tags / without)
        );
        assert_eq!(none, 0, "seed {seed}: no tags, no detections");
        assert!(
            used * 4 >= updates,
            "seed {seed}: tags seen in too few updates ({used} in {updates})"
        );
        assert!(
            with_tags <= 0.7 * without,
            "seed {seed}: {with_tags} m RMS with tags, {without} m without"
        );
    }
}

/// Tags the landmark map lacks are learned during a run: with `--no-landmarks` the robot is
/// told of none of the world file's tags; exploring with SLAM, the camera learns the ones it
/// passes near, each within 3 cm and 2 degrees of the world file's pose, no tag that is not
/// there, and the filter then uses them (it could use no tag otherwise).
#[test]
fn tags_seen_during_a_run_are_learned_into_the_landmark_map_and_used() {
    let dir = temp_dir("learn-tags");
    let world = dir.join("rooms");
    common::generate_world(&["rooms", "--seed", "1", "--tags", "6"], &world);
    let start = std::fs::read_to_string(world.join("start.txt")).expect("start.txt");
    let out = world.join("run");
    let output = Command::new(BIN)
        .args([
            "sim",
            "--estimator",
            "slam",
            "--mission",
            "explore",
            "--no-landmarks",
        ])
        .arg("--world")
        .arg(world.join("world.ron"))
        .arg(format!("--start={}", start.trim()))
        .args(["--seed", "1", "--no-record", "--out"])
        .arg(&out)
        .output()
        .expect("run botlab sim");
    let stderr = String::from_utf8_lossy(&output.stderr);
    let s = common::summary(&out);
    assert_eq!(s["outcome"], "succeeded", "{stderr}");
    let (_, objects) =
        botlab::worlds::load_world(&world.join("world.ron")).expect("world.ron loads");
    let learned = s["learned_tags"].as_array().expect("learned tags");
    assert!(learned.len() >= 2, "{learned:?}");
    for t in learned {
        let id = t["id"].as_u64().expect("id");
        let truth = objects
            .tags
            .iter()
            .find(|w| u64::from(w.id) == id)
            .unwrap_or_else(|| panic!("tag {id} learned but not in the world"));
        let (x, y, yaw) = (
            t["x"].as_f64().expect("x"),
            t["y"].as_f64().expect("y"),
            t["yaw"].as_f64().expect("yaw"),
        );
        let error_m = (x - truth.x).hypot(y - truth.y);
        let yaw_error = (yaw - truth.yaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        println!(
            "tag {id} learned {:.1} mm, {:.2} deg from the world file's",
            error_m * 1000.0,
            yaw_error.to_degrees()
        );
        assert!(error_m < 0.03, "tag {id}: {error_m:.3} m off");
        assert!(
            yaw_error.abs() < 2f64.to_radians(),
            "tag {id}: {yaw_error:.3} rad off"
        );
    }
    let used = s["localization"]["tag_detections_used"]
        .as_u64()
        .unwrap_or(0);
    assert!(used > 0, "the filter used no learned tag");
}
