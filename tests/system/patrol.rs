//! Issue 22's `patrol`: on generated worlds with six wall tags each (three kinds, three
//! seeds), MCL on the known map visits every tag in ascending id order, the true pose at each
//! visit within 0.5 m of the tag and facing it, then turns a full circle; summary.json's
//! `mission_report` gives each visit's time and distance; nothing is hit.
//!
//! The mission plans on the robot's maps only (the `.map` and the world file's tags); the
//! test judges it on the simulator's truth (trajectory.csv).

use crate::common::{self, temp_dir};
use std::f64::consts::{PI, TAU};
use std::path::Path;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_botlab");

/// True poses by time: (t, x, y, theta).
fn true_poses(csv: &Path) -> Vec<[f64; 4]> {
    let text = std::fs::read_to_string(csv).expect("trajectory.csv");
    text.lines()
        .skip(1)
        .map(|line| {
            let v: Vec<f64> = line
                .split(',')
                .take(4)
                .map(|f| f.parse().expect("a number"))
                .collect();
            [v[0], v[1], v[2], v[3]]
        })
        .collect()
}

fn pose_at(poses: &[[f64; 4]], t: f64) -> [f64; 4] {
    let i = poses.partition_point(|p| p[0] < t - 1e-6);
    poses[i.min(poses.len() - 1)]
}

fn patrol(kind: &str, seed: u64, dir: &Path) {
    let world = dir.join(format!("{kind}-{seed}"));
    common::generate_world(&[kind, "--seed", &seed.to_string(), "--tags", "6"], &world);
    let config = dir.join(format!("config-{kind}-{seed}"));
    // The mission drives on the lidar and the maps; the camera only adds tag updates to MCL.
    common::camera::config_with_camera_rate(&config, "2.0");
    let start = std::fs::read_to_string(world.join("start.txt")).expect("start.txt");
    let out = world.join("run");
    let output = Command::new(BIN)
        .args(["sim", "--estimator", "mcl", "--mission", "patrol"])
        .arg("--world")
        .arg(world.join("world.ron"))
        .arg("--map")
        .arg(world.join("world.map"))
        .arg(format!("--start={}", start.trim()))
        .args(["--seed", &seed.to_string(), "--max-sim-time", "900"])
        .arg("--config")
        .arg(&config)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run botlab sim");
    let stderr = String::from_utf8_lossy(&output.stderr);
    let s = common::summary(&out);
    assert_eq!(s["outcome"], "succeeded", "{kind} {seed}: {stderr}");
    common::assert_no_collision_under_the_guard(&s, &out);
    let (_, objects) =
        botlab::worlds::load_world(&world.join("world.ron")).expect("world.ron loads");
    let mut tags = objects.tags.clone();
    tags.sort_by_key(|t| t.id);
    assert_eq!(tags.len(), 6);
    let report = &s["mission_report"];
    let order: Vec<u64> = report["order"]
        .as_array()
        .expect("order")
        .iter()
        .filter_map(|v| v.as_u64())
        .collect();
    let ids: Vec<u64> = tags.iter().map(|t| u64::from(t.id)).collect();
    assert_eq!(order, ids, "{kind} {seed}: ascending ids");
    let visits = report["visits"].as_array().expect("visits");
    assert_eq!(visits.len(), 6, "{kind} {seed}: {report}");
    let poses = true_poses(&out.join("trajectory.csv"));
    let mut worst_range: f64 = 0.0;
    let mut worst_facing: f64 = 0.0;
    for (visit, tag) in visits.iter().zip(&tags) {
        assert_eq!(visit["tag"].as_u64(), Some(u64::from(tag.id)));
        let arrived = visit["arrived_s"].as_f64().expect("arrived_s");
        let circled = visit["circled_s"].as_f64().expect("circled_s");
        assert!(visit["leg_time_s"].as_f64().expect("leg time") > 0.0);
        assert!(visit["leg_distance_m"].as_f64().expect("leg distance") >= 0.0);
        let [_, x, y, theta] = pose_at(&poses, arrived);
        let range = (tag.x - x).hypot(tag.y - y);
        let facing = ((tag.y - y).atan2(tag.x - x) - theta + PI).rem_euclid(TAU) - PI;
        worst_range = worst_range.max(range);
        worst_facing = worst_facing.max(facing.abs());
        assert!(
            range < 0.5,
            "{kind} {seed}: tag {} visited {range:.3} m away",
            tag.id
        );
        // The camera's half field of view is some 32 degrees; 5 keeps the tag near the
        // middle of the image.
        assert!(
            facing.abs() < 5f64.to_radians(),
            "{kind} {seed}: tag {} visited {:.1} deg off facing it",
            tag.id,
            facing.to_degrees()
        );
        // The full circle: the true heading turned through at least one whole turn between
        // the arrival and the circle's end, the same way round.
        let turn: f64 = poses
            .windows(2)
            .filter(|w| w[0][0] >= arrived && w[1][0] <= circled)
            .map(|w| (w[1][3] - w[0][3] + PI).rem_euclid(TAU) - PI)
            .sum();
        assert!(
            turn > TAU - 0.05,
            "{kind} {seed}: tag {}: turned {:.2} rad between {arrived:.1} and {circled:.1} s",
            tag.id,
            turn
        );
    }
    println!(
        "patrol {kind} seed {seed}: 6 tags in {:.1} s, {:.1} m; true range at the visits at most {worst_range:.3} m, facing within {:.2} deg",
        s["sim_time_s"].as_f64().unwrap_or(0.0),
        report["distance_m"].as_f64().unwrap_or(0.0),
        worst_facing.to_degrees()
    );
}

#[test]
fn patrol_visits_six_tags_in_id_order_on_three_generated_worlds() {
    let dir = temp_dir("patrol");
    let worlds = [("rooms", 1), ("office", 2), ("cluttered", 3)];
    common::run_each_at_once(&worlds, |kind, seed| patrol(kind, seed, &dir));
}
