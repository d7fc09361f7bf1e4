//! System test of frontier exploration (`botlab sim --mission explore --estimator slam`), the
//! issue's bounds, seeds 1 to 3: the mission ends by itself (succeeded) within 10 simulated
//! minutes; at least 97 % of the world's free area reachable from the start is explored (known
//! in the built map); the true robot never comes closer to a wall than the robot radius plus
//! 1 cm (centre to the nearest point of a wall cell); the true pose at the end is within 3 cm
//! and 3 degrees of the start pose. (How well the built map agrees with the world is SLAM's
//! test, tests/slam.rs.) The truth is read from `summary.json`, which the simulator writes; the mission
//! itself sees only its estimate and the map it builds.

use crate::common;
use common::{number, summary, temp_dir};
use std::path::Path;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_botlab");
/// robot.ron's `robot_radius_m`.
const ROBOT_RADIUS_M: f64 = 0.1;

/// Explore `world` (None: the embedded default) with seeds 1 to 3 and check the bounds.
fn explore(world: Option<&str>, label: &str) {
    for seed in 1..=3u64 {
        let dir = temp_dir(&format!("{label}-seed{seed}"));
        let mut command = Command::new(BIN);
        command.args(["sim", "--mission", "explore", "--estimator", "slam"]);
        if let Some(world) = world {
            let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(world);
            command.arg("--world").arg(path);
        }
        let output = command
            .args(["--seed", &seed.to_string(), "--max-sim-time", "600"])
            .arg("--out")
            .arg(&dir)
            .arg("--force")
            .output()
            .expect("run botlab");
        let stderr = String::from_utf8_lossy(&output.stderr);
        let s = summary(&dir);
        let what = format!("{label} seed {seed}");
        assert_eq!(s["outcome"], "succeeded", "{what}:\n{stderr}");
        assert_eq!(output.status.code(), Some(0), "{what}:\n{stderr}");
        assert!(number(&s, &["sim_time_s"]) <= 600.0, "{what}");
        let explored = number(
            &s,
            &["exploration_coverage", "reachable_free_known_fraction"],
        );
        assert!(explored >= 0.97, "{what}: explored {explored}");
        // None: the robot was never within half a metre of a wall.
        if !s["wall_clearance"].is_null() {
            let clearance = number(&s, &["wall_clearance", "min_distance_m"]);
            assert!(
                clearance >= ROBOT_RADIUS_M + 0.01,
                "{what}: the true robot came {clearance:.4} m from a wall: {}",
                s["wall_clearance"]
            );
        }
        let end_m = number(&s, &["truth_check", "true_end_error_m"]);
        let end_rad = number(&s, &["truth_check", "true_end_heading_error_rad"]);
        assert!(
            end_m <= 0.03,
            "{what}: true end {end_m:.4} m from the start"
        );
        assert!(
            end_rad.to_degrees() <= 3.0,
            "{what}: true end heading {:.2} deg off",
            end_rad.to_degrees()
        );
        assert_eq!(s["collisions"], 0, "{what}");
        let report = &s["mission_report"];
        assert!(report["exploration_done_s"].is_number(), "{what}: {report}");
        assert!(dir.join("map.map").is_file(), "{what}: no map.map");
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn explores_the_convex_world() {
    explore(Some("maps/convex_10mx10m_5cm.map"), "convex");
}

#[test]
fn explores_the_obstacle_slam_world() {
    explore(Some("maps/obstacle_slam_10mx10m_5cm.map"), "obstacle_slam");
}

#[test]
fn explores_the_embedded_default_world() {
    explore(None, "rooms");
}
