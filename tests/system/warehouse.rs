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

/// `botlab sim --mission warehouse` with SLAM in the generated `world` from its start, with
/// `config`: the summary and the log.
fn run_warehouse(
    world: &Path,
    config: &Path,
    seed: u64,
    max_sim_time: &str,
) -> (serde_json::Value, String) {
    let start = std::fs::read_to_string(world.join("start.txt")).expect("start.txt");
    let out = world.join("run");
    let output = Command::new(BIN)
        .args(["sim", "--estimator", "slam", "--mission", "warehouse"])
        .arg("--world")
        .arg(world.join("world.ron"))
        .arg(format!("--start={}", start.trim()))
        .args(["--seed", &seed.to_string(), "--max-sim-time", max_sim_time])
        .arg("--config")
        .arg(config)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run botlab sim");
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    (common::summary(&out), stderr)
}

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
    let (s, stderr) = run_warehouse(&world, &config, seed, "400");
    assert_eq!(s["outcome"], "succeeded", "seed {seed}: {stderr}");
    assert_eq!(s["collisions"].as_u64(), Some(0), "seed {seed}: collisions");
    common::assert_no_collision_under_the_guard(&s, &world.join("run"));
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

/// The fork misses: sim.ron's true tines start 0.2 m ahead where robot.ron says 0.09, so the
/// crate is never on them. Each raise finds the empty fork's load; the mission lowers, backs
/// out and tries a new approach, and fails after three saying so.
#[test]
fn a_pick_the_servo_load_says_failed_is_retried_from_new_approaches_then_given_up() {
    let dir = temp_dir("warehouse-miss");
    let world = dir.join("rooms");
    common::generate_world(
        &[
            "rooms",
            "--rooms-x",
            "2",
            "--rooms-y",
            "1",
            "--seed",
            "7",
            "--crates",
            "1",
            "--goal-zone",
        ],
        &world,
    );
    let config = dir.join("config");
    common::camera::config_with_camera_rate(&config, "5.0");
    let sim = std::fs::read_to_string(config.join("sim.ron")).expect("sim.ron");
    let missing = sim.replacen("tines_start_m: 0.09,", "tines_start_m: 0.2,", 1);
    assert_ne!(sim, missing, "sim.ron's tines line changed");
    std::fs::write(config.join("sim.ron"), missing).expect("write sim.ron");
    let (s, stderr) = run_warehouse(&world, &config, 7, "300");
    let reason = s["outcome"]["failed"].as_str().unwrap_or_default();
    assert!(
        reason.contains("crate 1: the crate was not lifted, 3 approaches tried"),
        "{}\n{stderr}",
        s["outcome"]
    );
    let report = &s["mission_report"];
    assert_eq!(report["failed_picks"].as_u64(), Some(3), "{report}");
    assert_eq!(
        report["crates"][0]["attempts"].as_u64(),
        Some(3),
        "{report}"
    );
    assert!(report["crates"][0]["picked_s"].is_null());
    let retries = report["steps"]
        .as_array()
        .expect("steps")
        .iter()
        .filter(|step| {
            step[1]
                .as_str()
                .is_some_and(|t| t.contains("trying a new approach"))
        })
        .count();
    assert_eq!(retries, 2, "{report}");
    assert_eq!(s["collisions"].as_u64(), Some(0));
    // The crate never left the floor.
    assert_eq!(s["crates"][0]["z_m"].as_f64(), Some(0.0));
    assert_eq!(s["crates"][0]["carried"], false);
}
