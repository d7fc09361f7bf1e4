//! Issue 22's `warehouse`: on generated worlds of four rooms with three crates and a goal
//! zone (three seeds), SLAM explores until the camera has read every crate's tag, then the
//! forklift picks each and stacks them in the goal zone, within 5 simulated minutes and with
//! no collision.
//!
//! The mission sees the crates only through its camera and its map; the test judges it on
//! the simulator's truth: summary.json's `crates` (where each crate ended, at what height and
//! on which crate).

use crate::common::{self, temp_dir};
use std::path::Path;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_botlab");

fn warehouse(seed: u64, dir: &Path) -> f64 {
    let world = dir.join(format!("rooms-{seed}"));
    common::generate_world(
        &[
            "rooms",
            "--rooms-x",
            "2",
            "--rooms-y",
            "2",
            "--seed",
            &seed.to_string(),
            "--crates",
            "3",
            "--goal-zone",
        ],
        &world,
    );
    let config = dir.join(format!("config-{seed}"));
    // Half the shipped rate: a look takes 3 sightings, a glance at a crate-sized thing 1 s;
    // at 10 Hz the camera is most of the run's CPU.
    common::camera::config_with_camera_rate(&config, "5.0");
    let start = std::fs::read_to_string(world.join("start.txt")).expect("start.txt");
    let out = world.join("run");
    let output = Command::new(BIN)
        .args(["sim", "--estimator", "slam", "--mission", "warehouse"])
        .arg("--world")
        .arg(world.join("world.ron"))
        .arg(format!("--start={}", start.trim()))
        .args(["--seed", &seed.to_string(), "--max-sim-time", "400"])
        .arg("--config")
        .arg(&config)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run botlab sim");
    let stderr = String::from_utf8_lossy(&output.stderr);
    let s = common::summary(&out);
    assert_eq!(s["outcome"], "succeeded", "seed {seed}: {stderr}");
    assert_eq!(s["collisions"].as_u64(), Some(0), "seed {seed}: collisions");
    common::assert_no_collision_under_the_guard(&s, &out);
    let time_s = s["sim_time_s"].as_f64().expect("sim_time_s");
    assert!(time_s <= 300.0, "seed {seed}: {time_s:.1} s simulated");
    let (_, objects) =
        botlab::worlds::load_world(&world.join("world.ron")).expect("world.ron loads");
    let zone = objects.goal_zone.expect("a goal zone");
    let crates = s["crates"].as_array().expect("summary crates");
    assert_eq!(crates.len(), 3);
    let mut stacked = 0;
    for c in crates {
        let (x, y) = (c["x_m"].as_f64().expect("x"), c["y_m"].as_f64().expect("y"));
        assert_eq!(c["carried"], false, "seed {seed}: {c}");
        assert!(
            (x - zone.x).abs() <= 0.5 * zone.size_m && (y - zone.y).abs() <= 0.5 * zone.size_m,
            "seed {seed}: crate {} ended at ({x:.2}, {y:.2}), outside the zone at ({:.2}, {:.2})",
            c["id"],
            zone.x,
            zone.y
        );
        if let Some(below) = c["on"].as_u64() {
            let z = c["z_m"].as_f64().expect("z");
            assert!(z > 0.1, "seed {seed}: on crate {below} at {z} m");
            stacked += 1;
        }
    }
    assert!(stacked >= 1, "seed {seed}: no crate on another");
    let report = &s["mission_report"];
    for c in report["crates"].as_array().expect("report crates") {
        assert!(c["placed_s"].as_f64().is_some(), "seed {seed}: {c}");
        let load = c["load_permille"]
            .as_u64()
            .expect("the load read with it on");
        let empty = report["empty_load_permille"].as_u64().expect("empty load");
        assert!(load > empty, "seed {seed}: {load} vs {empty}");
    }
    println!(
        "warehouse rooms 2x2 seed {seed}: 3 crates stacked in {time_s:.1} s (all found at {:.1} s), {stacked} on another",
        report["all_found_s"].as_f64().unwrap_or(0.0)
    );
    time_s
}

#[test]
fn warehouse_stacks_three_crates_in_the_goal_zone_within_five_minutes_on_three_worlds() {
    let dir = temp_dir("warehouse");
    let seeds = [("rooms", 1), ("rooms", 2), ("rooms", 3)];
    common::run_each_at_once(&seeds, |_, seed| warehouse(seed, &dir));
}
